//! tiepoint's bundle adjustment against `colmap bundle_adjuster` (COLMAP 3.8, Ceres)
//! on the same input model: a seeded synthetic scene from the shared generator with
//! Gaussian pixel noise, poses and points perturbed. Prints final mean reprojection
//! error, camera-centre error against the ground truth and wall time of each, and
//! the ratios ours / COLMAP's.
//!
//! Run: `cargo bench --bench ba` (needs `colmap` on PATH, or `COLMAP=/path`).
//! Scale with `BA_BENCH_AERIAL`, `BA_BENCH_GROUND` (images), `BA_BENCH_POINTS` (points
//! per building; ground points are 2.5x that), `BA_BENCH_SIGMA` (px),
//! `BA_BENCH_MODEL=DIR` to use an existing model instead (e.g. a real one), perturbed
//! by `BA_BENCH_PERTURB` (default 0.005) times the spread of its camera centres
//! (0.3 degree rotations too unless the fraction is 0); centre errors are then
//! against the unperturbed model.
//!
//! Both sides: intrinsics either held constant (COLMAP:
//! `--BundleAdjustment.refine_focal_length 0 --BundleAdjustment.refine_extra_params 0`)
//! or refined (focal length and distortion, COLMAP's defaults; ours:
//! `refine_intrinsics`), plain least squares (COLMAP's bundle_adjuster has no robust
//! loss), all cores. COLMAP runs with its defaults (tolerances 0, so up to 100
//! iterations) and once with `function_tolerance 1e-6`, ours' default. Wall times
//! include reading and writing the model on both sides; COLMAP's also the process
//! start.
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use tiepoint::colmap::model::{read_model, write_model, ModelFormat};
use tiepoint::colmap::Reconstruction;
use tiepoint::geometry::similarity::umeyama;
use tiepoint::refine::ba::{bundle_adjust, BaOptions, LossFunction};
use tiepoint::refine::ModelFigures;
use tiepoint::synthetic::{Scene, SceneOptions};
use tiepoint::util::rng::Rng;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Rotates every pose by 0.3 degrees about a random axis, moves camera centres and
/// points by up to `extent` per axis.
fn perturb(rec: &mut Reconstruction, seed: u64, extent: f64) {
    let mut rng = Rng::new(seed);
    for image in rec.images.values_mut() {
        let pose = image.cam_from_world();
        let centre = pose.camera_center_in_world()
            + nalgebra::Vector3::new(
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
            );
        let axis = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        let rotation =
            nalgebra::UnitQuaternion::from_scaled_axis(axis * 0.3f64.to_radians()) * pose.rotation;
        let t = -(rotation * centre);
        let q = rotation.quaternion();
        image.qvec = [q.w, q.i, q.j, q.k];
        image.tvec = [t.x, t.y, t.z];
    }
    for point in rec.points3d.values_mut() {
        for c in &mut point.xyz {
            *c += rng.range(-extent / 2.0, extent / 2.0);
        }
    }
}

fn centre_error(model: &Reconstruction, gt: &Reconstruction) -> f64 {
    let centre = |i: &tiepoint::colmap::Image| i.cam_from_world().camera_center_in_world();
    let (a, b): (Vec<_>, Vec<_>) = model
        .images
        .values()
        .filter_map(|i| gt.images.get(&i.image_id).map(|g| (centre(i), centre(g))))
        .unzip();
    let sim = umeyama(&a, &b).expect("centres not degenerate");
    a.iter()
        .zip(&b)
        .map(|(x, y)| (sim.transform_point(x) - y).norm())
        .sum::<f64>()
        / a.len() as f64
}

struct Run {
    label: String,
    seconds: f64,
    figures: ModelFigures,
    centre_error: Option<f64>,
}

fn ours(input: &Path, output: &Path, refine_intrinsics: bool, gt: Option<&Reconstruction>) -> Run {
    let start = Instant::now();
    let mut rec = read_model(input).expect("input model");
    let options = BaOptions {
        loss: LossFunction::Trivial,
        refine_intrinsics,
        ..BaOptions::default()
    };
    let summary = bundle_adjust(&mut rec, &options).expect("bundle adjustment");
    write_model(&rec, output, ModelFormat::Binary, true).expect("write");
    let seconds = start.elapsed().as_secs_f64();
    eprintln!(
        "  ours: {} iterations ({} accepted, {:?}), {:?}, {} reduced unknowns, rms {:.4} -> {:.4} px",
        summary.iterations, summary.successful_steps, summary.termination, summary.linear_solver,
        summary.num_reduced_unknowns, summary.initial_rms_px, summary.final_rms_px
    );
    let mut back = read_model(output).expect("read back");
    Run {
        label: "tiepoint".into(),
        seconds,
        figures: ModelFigures::of(&mut back).expect("figures"),
        centre_error: gt.map(|g| centre_error(&back, g)),
    }
}

fn colmap(
    colmap: &str,
    input: &Path,
    output: &Path,
    refine_intrinsics: bool,
    function_tolerance: f64,
    gt: Option<&Reconstruction>,
) -> Option<Run> {
    let _ = std::fs::remove_dir_all(output);
    std::fs::create_dir_all(output).ok()?;
    let flag = if refine_intrinsics { "1" } else { "0" };
    let start = Instant::now();
    let status = Command::new(colmap)
        .env("QT_QPA_PLATFORM", "offscreen")
        .arg("bundle_adjuster")
        .arg("--input_path")
        .arg(input)
        .arg("--output_path")
        .arg(output)
        .args(["--BundleAdjustment.refine_focal_length", flag])
        .args(["--BundleAdjustment.refine_extra_params", flag])
        .args(["--BundleAdjustment.refine_principal_point", "0"])
        .args([
            "--BundleAdjustment.function_tolerance",
            &function_tolerance.to_string(),
        ])
        .output();
    let seconds = start.elapsed().as_secs_f64();
    match status {
        Ok(out) if out.status.success() => {
            let mut rec = read_model(output).ok()?;
            Some(Run {
                label: format!("colmap (function_tolerance {function_tolerance})"),
                seconds,
                figures: ModelFigures::of(&mut rec).ok()?,
                centre_error: gt.map(|g| centre_error(&rec, g)),
            })
        }
        Ok(out) => {
            eprintln!(
                "colmap bundle_adjuster failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            None
        }
        Err(e) => {
            eprintln!("cannot run {colmap}: {e}");
            None
        }
    }
}

fn print(run: &Run) {
    println!(
        "  {:<38} mean reproj {:.5} px  centre error (model units) {}  wall {:.3} s",
        run.label,
        run.figures.mean_reprojection_error_px,
        run.centre_error
            .map_or("-".to_string(), |e| format!("{e:.3e}")),
        run.seconds
    );
}

fn main() {
    let colmap_bin = std::env::var("COLMAP").unwrap_or_else(|_| "colmap".into());
    let tmp = tempfile::tempdir().expect("temp dir");
    let input = tmp.path().join("input");
    let (gt, description) = match std::env::var("BA_BENCH_MODEL") {
        Ok(dir) => {
            let reference = read_model(Path::new(&dir)).expect("BA_BENCH_MODEL is a model");
            let mut rec = reference.clone();
            // Perturbation relative to the spread of the camera centres.
            let fraction = env_or("BA_BENCH_PERTURB", 0.005);
            let centres: Vec<_> = rec
                .images
                .values()
                .map(|i| i.cam_from_world().camera_center_in_world())
                .collect();
            let mean = centres
                .iter()
                .fold(nalgebra::Vector3::zeros(), |a, c| a + c)
                / centres.len() as f64;
            let spread = (centres
                .iter()
                .map(|c| (c - mean).norm_squared())
                .sum::<f64>()
                / centres.len() as f64)
                .sqrt();
            if fraction > 0.0 {
                perturb(&mut rec, 7, fraction * spread);
            }
            write_model(&rec, &input, ModelFormat::Binary, false).expect("copy");
            (
                Some(reference),
                format!("model {dir}, perturbed by {fraction} x the camera spread; centre errors against the unperturbed model"),
            )
        }
        Err(_) => {
            let sigma = env_or("BA_BENCH_SIGMA", 0.5);
            let points = env_or("BA_BENCH_POINTS", 1500usize);
            let options = SceneOptions {
                seed: 2024,
                pixel_noise_std: sigma,
                num_aerial_images: env_or("BA_BENCH_AERIAL", 24),
                num_ground_images: env_or("BA_BENCH_GROUND", 36),
                points_per_building: points,
                num_ground_points: points * 5 / 2,
                ..SceneOptions::default()
            };
            let scene = Scene::generate(&options).expect("scene");
            let mut rec = scene.reconstruction.clone();
            perturb(&mut rec, 7, 0.2);
            write_model(&rec, &input, ModelFormat::Binary, false).expect("write input");
            (
                Some(scene.reconstruction),
                format!("synthetic scene, sigma {sigma} px, perturbed start"),
            )
        }
    };
    let mut rec = read_model(&input).expect("input");
    let figures = ModelFigures::of(&mut rec).expect("figures");
    println!(
        "ba bench: {description}: {} images, {} points, {} observations; input mean reproj {:.4} px",
        figures.num_registered_images, figures.num_points3d, figures.num_observations, figures.mean_reprojection_error_px
    );
    for refine_intrinsics in [false, true] {
        println!(
            "intrinsics {}:",
            if refine_intrinsics {
                "refined (focal, distortion)"
            } else {
                "constant"
            }
        );
        let mine = ours(
            &input,
            &tmp.path().join("ours"),
            refine_intrinsics,
            gt.as_ref(),
        );
        print(&mine);
        for tolerance in [0.0, 1e-6] {
            let Some(theirs) = colmap(
                &colmap_bin,
                &input,
                &tmp.path().join("colmap"),
                refine_intrinsics,
                tolerance,
                gt.as_ref(),
            ) else {
                println!("  colmap bundle_adjuster unavailable: no comparison");
                continue;
            };
            print(&theirs);
            println!(
                "  ratio ours / colmap (function_tolerance {tolerance}): mean reproj {:.4}, wall time {:.3}{}",
                mine.figures.mean_reprojection_error_px / theirs.figures.mean_reprojection_error_px,
                mine.seconds / theirs.seconds,
                match (mine.centre_error, theirs.centre_error) {
                    (Some(a), Some(b)) => format!(", centre error {:.4}", a / b),
                    _ => String::new(),
                }
            );
        }
    }
}
