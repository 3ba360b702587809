//! Shared helpers of the bundle-adjustment and refinement tests: seeded synthetic
//! scenes, perturbations, and camera-centre errors after similarity alignment.
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{UnitQuaternion, Vector3};
use tiepoint::colmap::database::Database;
use tiepoint::colmap::model::{write_model, ModelFormat};
use tiepoint::colmap::Reconstruction;
use tiepoint::geometry::similarity::umeyama;
use tiepoint::synthetic::database::{write_scene_database, SceneDatabaseOptions};
use tiepoint::synthetic::{Scene, SceneOptions};
use tiepoint::util::rng::Rng;

/// The shared generator's default scene (20 images, 5 camera models) with pixel
/// noise `sigma`, smaller point counts to keep tests fast.
pub fn scene(sigma: f64, seed: u64) -> Scene {
    let options = SceneOptions {
        seed,
        pixel_noise_std: sigma,
        points_per_building: 250,
        num_ground_points: 600,
        ..SceneOptions::default()
    };
    Scene::generate(&options).expect("the default scene generates")
}

/// Rotates every pose by a random angle up to `rot_deg`, moves every camera centre
/// by up to `centre_m` per axis and every point by up to `point_m` per axis.
pub fn perturb(rec: &mut Reconstruction, seed: u64, rot_deg: f64, centre_m: f64, point_m: f64) {
    let mut rng = Rng::new(seed);
    for image in rec.images.values_mut() {
        let pose = image.cam_from_world();
        let centre = pose.camera_center_in_world()
            + Vector3::new(
                rng.range(-centre_m, centre_m),
                rng.range(-centre_m, centre_m),
                rng.range(-centre_m, centre_m),
            );
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        let angle = rng.range(0.0, rot_deg).to_radians();
        let rotation = UnitQuaternion::from_scaled_axis(axis * angle) * pose.rotation;
        let translation = -(rotation * centre);
        let q = rotation.quaternion();
        image.qvec = [q.w, q.i, q.j, q.k];
        image.tvec = [translation.x, translation.y, translation.z];
    }
    for point in rec.points3d.values_mut() {
        for c in &mut point.xyz {
            *c += rng.range(-point_m, point_m);
        }
    }
}

fn centres(rec: &Reconstruction) -> Vec<Vector3<f64>> {
    rec.images
        .values()
        .map(|i| i.cam_from_world().camera_center_in_world())
        .collect()
}

/// Mean and max camera-centre distance (metres) of `model` to `gt` after aligning
/// `model` to `gt` by a least-squares similarity. Images must match id for id.
pub fn aligned_centre_errors(model: &Reconstruction, gt: &Reconstruction) -> (f64, f64) {
    assert_eq!(
        model.images.keys().collect::<Vec<_>>(),
        gt.images.keys().collect::<Vec<_>>()
    );
    let a = centres(model);
    let b = centres(gt);
    let sim = umeyama(&a, &b).expect("centres are not degenerate");
    let errors: Vec<f64> = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (sim.transform_point(x) - y).norm())
        .collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    (mean, errors.iter().cloned().fold(0.0, f64::max))
}

/// Camera-centre distance without alignment, mean and max.
pub fn centre_distances(a: &Reconstruction, b: &Reconstruction) -> (f64, f64) {
    let errors: Vec<f64> = centres(a)
        .iter()
        .zip(&centres(b))
        .map(|(x, y)| (x - y).norm())
        .collect();
    let mean = errors.iter().sum::<f64>() / errors.len() as f64;
    (mean, errors.iter().cloned().fold(0.0, f64::max))
}

/// Replaces a fraction of the observations by gross outliers: the 2D point moved by
/// 20–60 px in a random direction. Returns how many were moved.
pub fn add_outliers(rec: &mut Reconstruction, fraction: f64, seed: u64) -> usize {
    let mut rng = Rng::new(seed);
    let mut moved = 0;
    for image in rec.images.values_mut() {
        for p in &mut image.points2d {
            if p.point3d_id.is_some() && rng.uniform() < fraction {
                let angle = rng.range(0.0, std::f64::consts::TAU);
                let d = rng.range(20.0, 60.0);
                p.xy[0] += d * angle.cos();
                p.xy[1] += d * angle.sin();
                moved += 1;
            }
        }
    }
    moved
}

/// Number of observations of the model.
pub fn num_observations(rec: &Reconstruction) -> usize {
    rec.points3d.values().map(|p| p.track.len()).sum()
}

/// Inputs of a `tiepoint refine` run: `db_scene`'s database, an image folder with an
/// empty placeholder file per image, and `model_scene`'s ground truth with perturbed
/// poses and points as the binary input model. Returns (database, images, model).
pub fn refine_inputs(
    dir: &Path,
    db_scene: &Scene,
    model_scene: &Scene,
) -> (PathBuf, PathBuf, PathBuf) {
    let db_path = dir.join("database.db");
    let mut db = Database::create(&db_path).unwrap();
    write_scene_database(db_scene, &mut db, &SceneDatabaseOptions::default()).unwrap();
    drop(db);
    let images = dir.join("images");
    std::fs::create_dir_all(&images).unwrap();
    for image in db_scene.reconstruction.images.values() {
        std::fs::write(images.join(&image.name), b"").unwrap();
    }
    let mut model = model_scene.reconstruction.clone();
    perturb(&mut model, 3, 0.2, 0.1, 0.05);
    let sparse = dir.join("sparse");
    write_model(&model, &sparse, ModelFormat::Binary, false).unwrap();
    (db_path, images, sparse)
}

/// `tiepoint refine` with its four paths set.
pub fn refine_command(db: &Path, images: &Path, input: &Path, output: &Path) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_tiepoint"));
    cmd.arg("refine")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .arg("--input_path")
        .arg(input)
        .arg("--output_path")
        .arg(output);
    cmd
}
