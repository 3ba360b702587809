//! `tiepoint refine` end to end on synthetic scenes written as a COLMAP database plus a
//! perturbed model with gross outliers, and its refusals of bad input (exit 2, no
//! output folder).
mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::ba::{add_outliers, refine_command, refine_inputs};
use tiepoint::colmap::model::read_model;
use tiepoint::refine::filter::observation_error;
use tiepoint::synthetic::{Scene, SceneOptions};

/// A scene whose keypoints carry 0.3 px noise and 3 % gross outliers (20–60 px), as
/// a matcher's would: the database and the model share them.
fn small_scene(seed: u64, num_ground_images: usize) -> Scene {
    let mut scene = Scene::generate(&SceneOptions {
        seed,
        pixel_noise_std: 0.3,
        points_per_building: 200,
        num_ground_points: 400,
        num_ground_images,
        ..SceneOptions::default()
    })
    .unwrap();
    add_outliers(&mut scene.reconstruction, 0.03, seed);
    scene
}

fn inputs(dir: &Path, db_scene: &Scene, model_scene: &Scene) -> (PathBuf, PathBuf, PathBuf) {
    refine_inputs(dir, db_scene, model_scene)
}

fn refine_cmd(db: &Path, images: &Path, input: &Path, output: &Path) -> Command {
    refine_command(db, images, input, output)
}

fn folder_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn refine_writes_a_model_within_the_last_threshold_and_round_statistics() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(21, 8);
    let (db, images, sparse) = inputs(tmp.path(), &scene, &scene);
    let input_before = folder_bytes(&sparse);
    let input = read_model(&sparse).unwrap();
    let output = tmp.path().join("refined");
    let stats = tmp.path().join("stats.json");
    // The image files are empty placeholders: no track refinement.
    let out = refine_cmd(&db, &images, &sparse, &output)
        .args(["--track_refinement", "none"])
        .arg("--stats_path")
        .arg(&stats)
        .arg("--output_type")
        .arg("TXT")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    println!("{stdout}");
    assert!(stdout.contains("round 2"), "{stdout}");
    assert_eq!(folder_bytes(&sparse), input_before, "the input changed");
    assert!(output.join("points3D.txt").is_file());

    let refined = read_model(&output).unwrap();
    assert_eq!(
        refined.images.len(),
        input.images.len(),
        "every image stays registered"
    );
    assert!(refined.points3d.len() * 2 >= input.points3d.len());
    let mut worst = 0.0f64;
    for point in refined.points3d.values() {
        assert!(point.track.len() >= 2);
        let xyz = nalgebra::Vector3::from(point.xyz);
        for el in &point.track {
            let e = observation_error(&refined, el.image_id, el.point2d_idx, &xyz)
                .unwrap()
                .expect("in front of the camera");
            worst = worst.max(e);
            let p2d = &refined.images[&el.image_id].points2d[el.point2d_idx as usize];
            assert_eq!(p2d.point3d_id, Some(point.point3d_id));
        }
    }
    assert!(worst <= 1.0 + 1e-9, "an observation at {worst} px survived");

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let rounds = json["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    assert_eq!(rounds[0]["threshold_px"], 1.5);
    assert_eq!(rounds[1]["threshold_px"], 1.0);
    assert!(rounds[0]["track_refinement"].is_null());
    let last = &rounds[1]["after"];
    assert_eq!(
        last["num_points3d"].as_u64().unwrap() as usize,
        refined.points3d.len()
    );
    let input_error = json["input"]["mean_reprojection_error_px"]
        .as_f64()
        .unwrap();
    let final_error = last["mean_reprojection_error_px"].as_f64().unwrap();
    // Noise 0.3 px per coordinate: the mean 2D error of inliers is about 0.3 * sqrt(pi/2).
    assert!(
        final_error < 0.5 && final_error < input_error,
        "{input_error} -> {final_error}"
    );

    // A second run into the same folder needs --overwrite.
    let again = refine_cmd(&db, &images, &sparse, &output).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
}

fn assert_refused(cmd: &mut Command, output: &Path, expected: &str) {
    let out = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert!(
        stderr.contains(expected),
        "expected '{expected}' in: {stderr}"
    );
    assert!(!output.exists(), "an output folder was left behind");
}

#[test]
fn image_missing_from_the_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(22, 6);
    let (db, images, sparse) = inputs(tmp.path(), &scene, &scene);
    let name = scene
        .reconstruction
        .images
        .values()
        .nth(2)
        .unwrap()
        .name
        .clone();
    std::fs::remove_file(images.join(&name)).unwrap();
    let output = tmp.path().join("refined");
    assert_refused(
        &mut refine_cmd(&db, &images, &sparse, &output),
        &output,
        &name,
    );
}

#[test]
fn images_missing_from_the_database_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // The database has 4 ground images, the model 8.
    let db_scene = small_scene(23, 4);
    let model_scene = small_scene(23, 8);
    let (db, images, sparse) = inputs(tmp.path(), &db_scene, &model_scene);
    let output = tmp.path().join("refined");
    assert_refused(
        &mut refine_cmd(&db, &images, &sparse, &output),
        &output,
        "are not in the database",
    );
}

#[test]
fn model_of_another_dataset_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    // Same image names, other scene: the keypoints differ.
    let db_scene = small_scene(24, 6);
    let model_scene = small_scene(25, 6);
    let (db, images, sparse) = inputs(tmp.path(), &db_scene, &model_scene);
    let output = tmp.path().join("refined");
    assert_refused(
        &mut refine_cmd(&db, &images, &sparse, &output),
        &output,
        "another dataset",
    );
}

#[test]
fn output_into_the_input_folder_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(26, 4);
    let (db, images, sparse) = inputs(tmp.path(), &scene, &scene);
    let before = folder_bytes(&sparse);
    let out = refine_cmd(&db, &images, &sparse, &sparse)
        .arg("--overwrite")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("input model's folder"));
    assert_eq!(folder_bytes(&sparse), before);
}

#[test]
fn images_of_another_size_are_refused_before_track_refinement() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(27, 4);
    let (db, images, sparse) = inputs(tmp.path(), &scene, &scene);
    // Real image files, but not at the cameras' sizes (another dataset's images).
    let mut first = None;
    for image in scene.reconstruction.images.values() {
        let camera = &scene.reconstruction.cameras[&image.camera_id];
        assert_ne!(camera.width, 64);
        image::GrayImage::new(64, 48)
            .save_with_format(images.join(&image.name), image::ImageFormat::Png)
            .unwrap();
        first.get_or_insert(image.name.clone());
    }
    let output = tmp.path().join("refined");
    assert_refused(
        &mut refine_cmd(&db, &images, &sparse, &output),
        &output,
        "not at their camera's size",
    );
    // Unreadable image files are refused as well.
    std::fs::write(images.join(first.unwrap()), b"not an image").unwrap();
    assert_refused(
        &mut refine_cmd(&db, &images, &sparse, &output),
        &output,
        "reading the size of image",
    );
}

/// Turns image `id` of `rec` by `degrees` about its camera's x axis through its centre.
fn turn_image(rec: &mut tiepoint::colmap::Reconstruction, id: u32, degrees: f64) {
    let image = rec.images.get_mut(&id).unwrap();
    let pose = image.cam_from_world();
    let centre = pose.camera_center_in_world();
    let rotation =
        nalgebra::UnitQuaternion::from_scaled_axis(nalgebra::Vector3::x() * degrees.to_radians())
            * pose.rotation;
    let t = -(rotation * centre);
    let q = rotation.quaternion();
    image.qvec = [q.w, q.i, q.j, q.k];
    image.tvec = [t.x, t.y, t.z];
}

#[test]
fn an_image_its_verified_pairs_contradict_is_removed_and_named() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(22, 8);
    let (db, images, sparse) = inputs(tmp.path(), &scene, &scene);
    // One image posed 8 degrees off, as from pairs on repeated structure.
    let mut model = read_model(&sparse).unwrap();
    let wrong = *model.images.keys().nth(3).unwrap();
    let wrong_name = model.images[&wrong].name.clone();
    turn_image(&mut model, wrong, 8.0);
    let turned = tmp.path().join("turned");
    tiepoint::colmap::model::write_model(
        &model,
        &turned,
        tiepoint::colmap::model::ModelFormat::Binary,
        false,
    )
    .unwrap();
    let output = tmp.path().join("refined");
    let stats = tmp.path().join("stats.json");
    let out = refine_cmd(&db, &images, &turned, &output)
        .args(["--track_refinement", "none"])
        .arg("--stats_path")
        .arg(&stats)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("image check: removed {wrong_name}:")),
        "{stderr}"
    );
    let refined = read_model(&output).unwrap();
    let mut expected: Vec<u32> = model
        .images
        .keys()
        .copied()
        .filter(|&i| i != wrong)
        .collect();
    expected.sort();
    assert_eq!(
        refined.images.keys().copied().collect::<Vec<_>>(),
        expected,
        "{stderr}"
    );
    for point in refined.points3d.values() {
        assert!(point.track.iter().all(|t| t.image_id != wrong));
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let removed = json["removed_images"].as_array().unwrap();
    assert_eq!(removed.len(), 1);
    assert_eq!(removed[0]["name"], wrong_name.as_str());
    assert_eq!(removed[0]["agreeing_pairs"], 0);
    assert_eq!(removed[0]["group"], serde_json::json!([wrong_name]));

    // --image_check 0 keeps every image.
    let kept = tmp.path().join("kept");
    let out = refine_cmd(&db, &images, &turned, &kept)
        .args(["--track_refinement", "none", "--image_check", "0"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(read_model(&kept).unwrap().images.len(), model.images.len());

    // Half of the images posed wrong, each its own way: the images kept would be no
    // majority of the model, so nothing is written.
    let mut half = read_model(&sparse).unwrap();
    let ids: Vec<u32> = half.images.keys().copied().collect();
    for (i, &id) in ids.iter().enumerate().filter(|(i, _)| i % 2 == 1) {
        turn_image(&mut half, id, 6.0 + 2.0 * i as f64);
    }
    let halved = tmp.path().join("halved");
    tiepoint::colmap::model::write_model(
        &half,
        &halved,
        tiepoint::colmap::model::ModelFormat::Binary,
        false,
    )
    .unwrap();
    let none = tmp.path().join("none");
    assert_refused(
        refine_cmd(&db, &images, &halved, &none).args(["--track_refinement", "none"]),
        &none,
        "the rest is no majority of the model",
    );

    // A distance that is not a positive number of pixels is refused, nothing written.
    let bad = tmp.path().join("bad");
    assert_refused(
        refine_cmd(&db, &images, &turned, &bad).args(["--image_check_max_error", "0"]),
        &bad,
        "--image_check_max_error 0: must be a positive number of pixels",
    );
    assert_refused(
        refine_cmd(&db, &images, &turned, &bad).args(["--image_check_max_error", "x"]),
        &bad,
        "\"x\" is neither `auto` nor a number of pixels",
    );
}
