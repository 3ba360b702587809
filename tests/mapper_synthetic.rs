//! `colmap mapper` (Debian's COLMAP 3.8, unmodified, default options) on databases
//! written by `tiepoint synth`: exact matches as two-view geometries, no descriptors,
//! no image files (the mapper needs an existing `--image_path` folder, and only warns
//! that it cannot read the images for the point colours).
//!
//! Checks, each against what COLMAP itself reports or against the ground truth:
//! every image is registered, `colmap model_analyzer`'s mean reprojection error is
//! below 0.5 px, and the reconstruction agrees with the ground truth up to a
//! similarity (relative rotations and ratios of camera distances, which a similarity
//! does not change).
//!
//! Needs `colmap` (`apt-get install -y colmap`, or `bash colmap_scripts/setup.sh`):
//! when it is missing these tests fail under `CI=true` and otherwise print a notice
//! and return.
mod support;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use support::{
    analyzer_value, colmap, path_str as s, run_colmap_text as colmap_run, tiepoint_ok as tiepoint,
};
use tiepoint::colmap::model::read_model;
use tiepoint::colmap::Reconstruction;

fn rotation(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn matmul_t(a: &[[f64; 3]; 3], b: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    // a * b^T
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| a[i][k] * b[j][k]).sum()))
}

fn angle_deg(r: &[[f64; 3]; 3]) -> f64 {
    let trace = r[0][0] + r[1][1] + r[2][2];
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn center(q: [f64; 4], t: [f64; 3]) -> [f64; 3] {
    let r = rotation(q);
    std::array::from_fn(|j| -(0..3).map(|i| r[i][j] * t[i]).sum::<f64>())
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

/// Largest errors of the estimated model against the ground truth, gauge-free:
/// relative rotations `R_i R_j^T` (degrees), and camera distances `|C_i - C_j|`
/// relative to the scene's (scale taken from the median ratio).
fn compare_to_truth(estimated: &Reconstruction, truth: &Reconstruction) -> (f64, f64) {
    let by_name: BTreeMap<&str, _> = estimated
        .images
        .values()
        .map(|i| (i.name.as_str(), i))
        .collect();
    let pairs: Vec<_> = truth
        .images
        .values()
        .map(|gt| {
            (
                gt,
                *by_name
                    .get(gt.name.as_str())
                    .unwrap_or_else(|| panic!("{} not registered", gt.name)),
            )
        })
        .collect();
    let mut max_rot: f64 = 0.0;
    let mut ratios = Vec::new();
    for (a, (gt_a, est_a)) in pairs.iter().enumerate() {
        for (gt_b, est_b) in &pairs[a + 1..] {
            let rel_gt = matmul_t(&rotation(gt_a.qvec), &rotation(gt_b.qvec));
            let rel_est = matmul_t(&rotation(est_a.qvec), &rotation(est_b.qvec));
            max_rot = max_rot.max(angle_deg(&matmul_t(&rel_gt, &rel_est)));
            let d_gt = dist(center(gt_a.qvec, gt_a.tvec), center(gt_b.qvec, gt_b.tvec));
            let d_est = dist(
                center(est_a.qvec, est_a.tvec),
                center(est_b.qvec, est_b.tvec),
            );
            ratios.push((d_est / d_gt, d_gt));
        }
    }
    let mut sorted: Vec<f64> = ratios.iter().map(|r| r.0).collect();
    sorted.sort_by(f64::total_cmp);
    let scale = sorted[sorted.len() / 2];
    let max_rel_dist = ratios
        .iter()
        .map(|(r, _)| (r / scale - 1.0).abs())
        .fold(0.0, f64::max);
    (max_rot, max_rel_dist)
}

struct MapperRun {
    dir: tempfile::TempDir,
    analyzer: String,
    model: Reconstruction,
    truth: Reconstruction,
}

fn synth_and_map(colmap: &Path, synth_args: &[&str]) -> MapperRun {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = dir.path().join("scene");
    let mut args = vec!["synth", "--database_only", "--output_path", s(&scene)];
    args.extend_from_slice(synth_args);
    tiepoint(&args);
    let sparse = dir.path().join("sparse");
    std::fs::create_dir(&sparse).expect("sparse folder");
    let db = scene.join("database.db");
    let images = scene.join("images");
    assert!(
        images.is_dir(),
        "synth writes an (empty) images folder for --image_path"
    );
    colmap_run(
        colmap,
        &[
            "mapper",
            "--database_path",
            s(&db),
            "--image_path",
            s(&images),
            "--output_path",
            s(&sparse),
        ],
    );
    let model_dir = sparse.join("0");
    assert!(
        !sparse.join("1").exists(),
        "the mapper split the scene into several models"
    );
    let analyzer = colmap_run(colmap, &["model_analyzer", "--path", s(&model_dir)]);
    let model = read_model(&model_dir).expect("reading the mapper's model with tiepoint");
    let truth = read_model(&scene.join("gt")).expect("reading the ground truth");
    MapperRun {
        dir,
        analyzer,
        model,
        truth,
    }
}

/// Exact matches, CALIBRATED geometries: all 20 images in one model, sub-0.5 px error
/// (in fact close to zero), the poses equal to the truth up to a similarity.
#[test]
fn mapper_registers_every_image_of_the_exact_synthetic_scene() {
    let Some(colmap) = colmap() else { return };
    let run = synth_and_map(&colmap, &["--seed", "0"]);
    let n = run.truth.images.len();
    assert_eq!(n, 20);
    assert_eq!(
        analyzer_value(&run.analyzer, "Registered images:") as usize,
        n,
        "{}",
        run.analyzer
    );
    assert_eq!(run.model.images.len(), n);
    let error = analyzer_value(&run.analyzer, "Mean reprojection error:");
    assert!(error < 0.5, "mean reprojection error {error} px");
    // Exact data: the error is numerical only.
    assert!(
        error < 0.01,
        "mean reprojection error {error} px on exact matches"
    );
    let points = analyzer_value(&run.analyzer, "Points:") as usize;
    assert!(
        points > run.truth.points3d.len() * 9 / 10,
        "{points} of {} points",
        run.truth.points3d.len()
    );
    // tiepoint reads COLMAP's binary model as COLMAP itself converts it to text.
    let txt = run.dir.path().join("sparse_txt");
    std::fs::create_dir(&txt).expect("txt folder");
    let bin = run.dir.path().join("sparse").join("0");
    colmap_run(
        &colmap,
        &[
            "model_converter",
            "--input_path",
            s(&bin),
            "--output_path",
            s(&txt),
            "--output_type",
            "TXT",
        ],
    );
    let from_txt = read_model(&txt).expect("reading COLMAP's text model");
    assert_eq!(
        from_txt, run.model,
        "COLMAP's BIN and its own TXT conversion read differently"
    );
    let (max_rot_deg, max_rel_dist) = compare_to_truth(&run.model, &run.truth);
    assert!(
        max_rot_deg < 0.01,
        "relative rotation off by {max_rot_deg} deg"
    );
    assert!(
        max_rel_dist < 1e-3,
        "camera distances off by {max_rel_dist}"
    );
}

/// Noisy keypoints (0.3 px) and UNCALIBRATED geometries: still all images, error
/// below 0.5 px, poses close to the truth.
#[test]
fn mapper_registers_every_image_with_pixel_noise_and_uncalibrated_pairs() {
    let Some(colmap) = colmap() else { return };
    let run = synth_and_map(
        &colmap,
        &[
            "--seed",
            "3",
            "--pixel_noise",
            "0.3",
            "--two_view_config",
            "uncalibrated",
        ],
    );
    let n = run.truth.images.len();
    assert_eq!(
        analyzer_value(&run.analyzer, "Registered images:") as usize,
        n,
        "{}",
        run.analyzer
    );
    let error = analyzer_value(&run.analyzer, "Mean reprojection error:");
    assert!(error < 0.5, "mean reprojection error {error} px");
    // Noise of 0.3 px per coordinate leaves a visible residual: the noise reached COLMAP.
    assert!(
        error > 0.1,
        "mean reprojection error {error} px is too small for 0.3 px noise"
    );
    let (max_rot_deg, max_rel_dist) = compare_to_truth(&run.model, &run.truth);
    assert!(
        max_rot_deg < 0.2,
        "relative rotation off by {max_rot_deg} deg"
    );
    assert!(
        max_rel_dist < 0.02,
        "camera distances off by {max_rel_dist}"
    );
}

fn tiepoint_status(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(args)
        .output()
        .expect("spawning tiepoint");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

/// `tiepoint synth` never replaces what exists without `--overwrite`, never deletes a
/// user's other files even with it, and is deterministic for a seed. No colmap needed.
#[test]
fn synth_output_is_deterministic_and_never_overwritten_silently() {
    let dir = tempfile::tempdir().expect("temp dir");
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    tiepoint(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&a),
        "--seed",
        "4",
    ]);
    tiepoint(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&b),
        "--seed",
        "4",
    ]);
    for f in ["cameras.txt", "images.txt", "points3D.txt"] {
        assert_eq!(
            read(&a.join("gt").join(f)),
            read(&b.join("gt").join(f)),
            "{f} differs for one seed"
        );
    }
    let images_before = read(&a.join("gt/images.txt"));
    let db_before = read(&a.join("database.db"));

    let (code, stderr) = tiepoint_status(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&a),
        "--seed",
        "5",
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--overwrite"), "{stderr}");
    assert_eq!(read(&a.join("gt/images.txt")), images_before);
    assert_eq!(read(&a.join("database.db")), db_before);

    tiepoint(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&a),
        "--seed",
        "5",
        "--overwrite",
    ]);
    assert_ne!(
        read(&a.join("gt/images.txt")),
        images_before,
        "--overwrite did not replace"
    );

    // A folder holding something else is never replaced, even with --overwrite.
    std::fs::write(b.join("notes.txt"), "mine").expect("write");
    let (code, stderr) = tiepoint_status(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&b),
        "--seed",
        "5",
        "--overwrite",
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert_eq!(read(&b.join("notes.txt")), b"mine");
    assert_eq!(read(&b.join("gt/images.txt")), images_before);
}
