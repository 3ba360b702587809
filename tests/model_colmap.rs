//! The model layer against the real COLMAP 3.8 binary (Debian:
//! `apt-get update && apt-get install -y colmap`).
//!
//! Models come from a seeded hand-made scene (`support::model::synthetic_model`:
//! exact projections plus 0.5 px noise) that COLMAP itself then processes:
//! `colmap bundle_adjuster` re-estimates poses, points and intrinsics, and
//! `colmap point_filtering` (with limits that filter nothing) makes COLMAP store its
//! own per-point reprojection errors; `colmap image_undistorter` applies COLMAP's own
//! unprojection to every 2D point. Everything compared below was computed or written
//! by COLMAP, never by the code under test.
//!
//! Tolerances: per-point reprojection errors 1e-6 relative; `model_analyzer` prints 6
//! decimals, so its figures are compared to 5e-7 absolute (+1e-6 relative);
//! undistorted points to 1e-6 px; doubles read or written through files bit-exact.
mod support;

use std::path::Path;

use support::model::synthetic_model;
use support::{colmap, path_str, run_colmap, tiepoint};
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::model::binary::{encode_cameras_bin, encode_images_bin, encode_points3d_bin};
use tiepoint::colmap::model::{read_model, read_model_as, write_model, ModelFormat};
use tiepoint::colmap::stats::{recompute_point_errors, ModelStats};
use tiepoint::colmap::{CameraModel, Reconstruction};

/// The model's bytes in tiepoint's (sorted, deterministic) binary encoding: equal
/// bytes mean bit-identical doubles, ids, names and tracks.
fn bits(rec: &Reconstruction) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
    let p = Path::new("model");
    (
        encode_cameras_bin(p, &rec.cameras).unwrap(),
        encode_images_bin(p, &rec.images).unwrap(),
        encode_points3d_bin(&rec.points3d),
    )
}

fn assert_bit_identical(a: &Reconstruction, b: &Reconstruction, what: &str) {
    let (ca, ia, pa) = bits(a);
    let (cb, ib, pb) = bits(b);
    assert!(ca == cb, "{what}: cameras differ");
    assert!(ia == ib, "{what}: images differ");
    assert!(pa == pb, "{what}: points differ");
}

/// Writes the synthetic scene, runs COLMAP's bundle adjuster and point filtering on
/// it, and returns the folder of COLMAP's final (binary) model.
fn colmap_processed_model(
    colmap: &Path,
    root: &Path,
    models: &[CameraModel],
    images: usize,
    points: usize,
) -> std::path::PathBuf {
    let input = root.join("input");
    let rec = synthetic_model(7, models, images, points, 0.5);
    write_model(&rec, &input, ModelFormat::Binary, false).unwrap();
    let ba = root.join("ba");
    let filtered = root.join("filtered");
    std::fs::create_dir(&ba).unwrap();
    std::fs::create_dir(&filtered).unwrap();
    run_colmap(
        colmap,
        &[
            "bundle_adjuster",
            "--input_path",
            path_str(&input),
            "--output_path",
            path_str(&ba),
        ],
    );
    run_colmap(
        colmap,
        &[
            "point_filtering",
            "--input_path",
            path_str(&ba),
            "--output_path",
            path_str(&filtered),
            "--min_track_len",
            "0",
            "--max_reproj_error",
            "1e9",
            "--min_tri_angle",
            "0",
        ],
    );
    filtered
}

/// Parses `colmap model_analyzer`'s report (it logs to stderr).
fn model_analyzer(colmap: &Path, dir: &Path) -> std::collections::BTreeMap<String, f64> {
    let out = run_colmap(colmap, &["model_analyzer", "--path", path_str(dir)]);
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let mut values = std::collections::BTreeMap::new();
    for line in text.lines() {
        // Lines look like `Mean reprojection error: 0.578140px`, possibly after a
        // glog prefix ending in `] `.
        let line = line.rsplit("] ").next().unwrap_or(line);
        if let Some((key, value)) = line.split_once(": ") {
            let value = value.trim().trim_end_matches("px");
            if let Ok(v) = value.parse::<f64>() {
                values.insert(key.trim().to_string(), v);
            }
        }
    }
    for key in [
        "Cameras",
        "Images",
        "Registered images",
        "Points",
        "Observations",
        "Mean reprojection error",
    ] {
        assert!(
            values.contains_key(key),
            "model_analyzer printed no {key:?}:\n{text}"
        );
    }
    values
}

#[test]
fn colmap_binary_model_equals_its_own_text_conversion() {
    let Some(colmap) = colmap() else { return };
    let root = tempfile::tempdir().unwrap();
    let bin = colmap_processed_model(&colmap, root.path(), &ALL_MODELS[..11], 11, 150);
    let txt = root.path().join("colmap_txt");
    std::fs::create_dir(&txt).unwrap();
    run_colmap(
        &colmap,
        &[
            "model_converter",
            "--input_path",
            path_str(&bin),
            "--output_path",
            path_str(&txt),
            "--output_type",
            "TXT",
        ],
    );
    let from_bin = read_model(&bin).unwrap();
    let from_txt = read_model(&txt).unwrap();
    assert_eq!(from_bin.cameras.len(), 11);
    assert_eq!(from_bin.images.len(), 11);
    assert_eq!(from_bin.points3d.len(), 150);
    assert!(from_bin
        .images
        .values()
        .all(|im| im.points2d.iter().any(|p| p.point3d_id.is_none())));
    // COLMAP prints 17 significant digits, so its text holds the same doubles.
    assert_bit_identical(&from_bin, &from_txt, "colmap bin vs colmap txt");
    // And tiepoint's reading matches COLMAP's own count of everything.
    let stats = ModelStats::compute(&from_bin);
    let analyzer = model_analyzer(&colmap, &bin);
    assert_eq!(stats.num_cameras as f64, analyzer["Cameras"]);
    assert_eq!(stats.num_images as f64, analyzer["Images"]);
    assert_eq!(
        stats.num_registered_images as f64,
        analyzer["Registered images"]
    );
    assert_eq!(stats.num_points3d as f64, analyzer["Points"]);
    assert_eq!(stats.num_observations as f64, analyzer["Observations"]);
    assert!((stats.mean_track_length - analyzer["Mean track length"]).abs() <= 5e-7);
    assert!(
        (stats.mean_observations_per_image - analyzer["Mean observations per image"]).abs() <= 5e-7
    );
    assert!((stats.mean_reprojection_error - analyzer["Mean reprojection error"]).abs() <= 5e-7);
}

#[test]
fn tiepoint_bin_and_txt_read_back_by_colmap_give_the_same_numbers() {
    let Some(colmap) = colmap() else { return };
    let root = tempfile::tempdir().unwrap();
    let source = colmap_processed_model(&colmap, root.path(), &ALL_MODELS[..11], 11, 120);
    let original = read_model(&source).unwrap();
    let ours_bin = root.path().join("ours_bin");
    let ours_txt = root.path().join("ours_txt");
    for (out, ty) in [(&ours_bin, "BIN"), (&ours_txt, "TXT")] {
        let res = tiepoint(&[
            "model_convert",
            "--input_path",
            path_str(&source),
            "--output_path",
            path_str(out),
            "--output_type",
            ty,
        ]);
        assert!(
            res.status.success(),
            "model_convert {ty}: {}",
            String::from_utf8_lossy(&res.stderr)
        );
    }
    // COLMAP reads each of ours and writes the other format.
    for (ours, ty, theirs) in [
        (&ours_bin, "TXT", "colmap_from_our_bin"),
        (&ours_txt, "BIN", "colmap_from_our_txt"),
    ] {
        let theirs = root.path().join(theirs);
        std::fs::create_dir(&theirs).unwrap();
        run_colmap(
            &colmap,
            &[
                "model_converter",
                "--input_path",
                path_str(ours),
                "--output_path",
                path_str(&theirs),
                "--output_type",
                ty,
            ],
        );
        let back = read_model(&theirs).unwrap();
        assert_bit_identical(
            &original,
            &back,
            &format!("colmap's {ty} of tiepoint's output"),
        );
    }
    // COLMAP's BIN of our BIN: bit-exact doubles through the binary format.
    let colmap_bin = root.path().join("colmap_bin_of_ours");
    std::fs::create_dir(&colmap_bin).unwrap();
    run_colmap(
        &colmap,
        &[
            "model_converter",
            "--input_path",
            path_str(&ours_bin),
            "--output_path",
            path_str(&colmap_bin),
            "--output_type",
            "BIN",
        ],
    );
    assert_bit_identical(
        &original,
        &read_model_as(&colmap_bin, ModelFormat::Binary).unwrap(),
        "colmap bin of our bin",
    );
    // COLMAP's statistics of our outputs are those of the source.
    let reference = model_analyzer(&colmap, &source);
    for dir in [&ours_bin, &ours_txt] {
        assert_eq!(model_analyzer(&colmap, dir), reference, "{}", dir.display());
    }
}

#[test]
fn reprojection_error_with_distortion_matches_colmap_for_every_model() {
    let Some(colmap) = colmap() else { return };
    for model in ALL_MODELS
        .iter()
        .copied()
        .filter(|m| m.known_to_colmap_3_8())
    {
        let root = tempfile::tempdir().unwrap();
        let dir = colmap_processed_model(&colmap, root.path(), &[model], 5, 80);
        let rec = read_model(&dir).unwrap();
        assert_eq!(rec.cameras.values().next().unwrap().model, model);
        // Per point: COLMAP's stored error vs tiepoint's projection of COLMAP's geometry.
        let (ours, behind) = recompute_point_errors(&rec).unwrap();
        assert_eq!(behind, 0, "{model}");
        let mut max_rel: f64 = 0.0;
        for (p, e) in rec.points3d.values().zip(&ours) {
            let rel = (p.error - e).abs() / p.error.abs().max(1e-3);
            max_rel = max_rel.max(rel);
        }
        assert!(
            max_rel < 1e-6,
            "{model}: per-point errors differ from COLMAP's by {max_rel:e} (relative)"
        );
        // The mean, as `colmap model_analyzer` prints it (6 decimals).
        let analyzer = model_analyzer(&colmap, &dir);
        let colmap_mean = analyzer["Mean reprojection error"];
        assert!(
            colmap_mean > 0.1,
            "{model}: noise should give a visible error, got {colmap_mean}"
        );
        let res = tiepoint(&[
            "model_stats",
            "--input_path",
            path_str(&dir),
            "--format",
            "json",
        ]);
        assert!(
            res.status.success(),
            "{}",
            String::from_utf8_lossy(&res.stderr)
        );
        let json: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
        let recomputed = json["mean_reprojection_error_recomputed"].as_f64().unwrap();
        let stored = json["mean_reprojection_error"].as_f64().unwrap();
        assert!(
            (recomputed - colmap_mean).abs() <= 5e-7 + 1e-6 * colmap_mean,
            "{model}: tiepoint {recomputed} vs colmap model_analyzer {colmap_mean}"
        );
        assert!(
            (stored - colmap_mean).abs() <= 5e-7,
            "{model}: stored {stored} vs {colmap_mean}"
        );
        assert_eq!(
            json["num_observations"].as_f64().unwrap(),
            analyzer["Observations"],
            "{model}"
        );
    }
}

#[test]
fn unprojection_with_distortion_matches_colmap_image_undistorter() {
    // `colmap image_undistorter` maps every 2D point through COLMAP's own unprojection
    // (iterative undistortion) of the distorted camera and then projects it with the
    // undistorted PINHOLE camera it writes. Doing the same with tiepoint's
    // `cam_from_img` must land on COLMAP's undistorted points.
    let Some(colmap) = colmap() else { return };
    let root = tempfile::tempdir().unwrap();
    // The hand-made model itself, with its moderate distortion: after bundle
    // adjustment a camera seen by one image gets distortion so strong that it is no
    // longer invertible over the image, and no unprojection is well defined there.
    let rec = synthetic_model(9, &ALL_MODELS[..11], 22, 100, 0.5);
    let dir = root.path().join("model");
    write_model(&rec, &dir, ModelFormat::Binary, false).unwrap();
    let images = root.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for im in rec.images.values() {
        let cam = &rec.cameras[&im.camera_id];
        image::RgbImage::from_pixel(
            cam.width as u32,
            cam.height as u32,
            image::Rgb([90, 90, 90]),
        )
        .save(images.join(&im.name))
        .unwrap();
    }
    let out = root.path().join("undistorted");
    run_colmap(
        &colmap,
        &[
            "image_undistorter",
            "--image_path",
            path_str(&images),
            "--input_path",
            path_str(&dir),
            "--output_path",
            path_str(&out),
            "--output_type",
            "COLMAP",
        ],
    );
    let und = read_model(&out.join("sparse")).unwrap();
    let mut checked = 0;
    for im in rec.images.values() {
        let cam = &rec.cameras[&im.camera_id];
        let und_im = &und.images[&im.image_id];
        let und_cam = &und.cameras[&und_im.camera_id];
        assert!(
            matches!(
                und_cam.model,
                CameraModel::Pinhole | CameraModel::SimplePinhole
            ),
            "{}",
            und_cam.model
        );
        assert_eq!(und_im.points2d.len(), im.points2d.len());
        for (p, q) in im.points2d.iter().zip(&und_im.points2d) {
            let uv = cam.model.cam_from_img(&cam.params, p.xy).unwrap();
            let xy = und_cam.model.img_from_cam(&und_cam.params, uv).unwrap();
            let d = ((xy[0] - q.xy[0]).powi(2) + (xy[1] - q.xy[1]).powi(2)).sqrt();
            assert!(
                d < 1e-6,
                "{}: {:?} -> ours {xy:?}, colmap {:?}",
                cam.model,
                p.xy,
                q.xy
            );
            checked += 1;
        }
    }
    assert!(checked > 500, "only {checked} points compared");
}
