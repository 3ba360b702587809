//! The COLMAP SIFT baseline of docs/conventions.md reproduced on real data, opt-in:
//! `TIEPOINT_REAL_DATA=1 cargo test --release --test eval_real_data` (about 80 s of
//! COLMAP on 2 cores). It runs `colmap_scripts/sift_baseline.sh` on
//! `../shared/data/strecha/Herz-Jesus-P8` and the evaluators on the result, and
//! compares with the baseline table there (SIFT is not bit-deterministic, hence the
//! tolerances). Without the opt-in the test prints a
//! notice and returns; with it, missing data or a missing `colmap` fail under `CI=true`.
mod support;

use std::path::Path;
use std::process::Command;

use support::missing;

fn json(args: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn within(value: f64, reference: f64, relative: f64) -> bool {
    (value - reference).abs() <= relative * reference.abs()
}

#[test]
fn sift_baseline_on_herz_jesus_matches_baseline_table() {
    if std::env::var("TIEPOINT_REAL_DATA").as_deref() != Ok("1") {
        eprintln!("notice: set TIEPOINT_REAL_DATA=1 to run the real-data baseline");
        return;
    }
    let scene = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/strecha/Herz-Jesus-P8"
    ));
    if !scene.join("images").is_dir() {
        return missing(
            &scene.display().to_string(),
            "the Strecha scenes under ../shared/data",
        );
    }
    if support::colmap().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let workspace = dir.path().join("hj");
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/colmap_scripts/sift_baseline.sh"
    );
    let out = Command::new(script)
        .arg(scene.join("images"))
        .arg(&workspace)
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for step in [
        "feature_extractor",
        "exhaustive_matcher",
        "mapper",
        "Registered images",
    ] {
        assert!(
            stdout.contains(step),
            "script output lacks {step}: {stdout}"
        );
    }
    let gt = scene.join("gt_dense_cameras");
    let model = json(&[
        "eval",
        "model",
        "--input_path",
        workspace.join("sparse/0").to_str().unwrap(),
        "--gt_path",
        gt.to_str().unwrap(),
        "--format",
        "json",
    ]);
    // docs/conventions.md: 8/8, 7,553 points, track length 4.15, 0.45 px, 7.9 mm.
    let stats = &model["statistics"];
    assert_eq!(stats["num_registered_images"], 8, "{model}");
    assert!(
        within(stats["num_points3d"].as_f64().unwrap(), 7553.0, 0.05),
        "{stats}"
    );
    assert!(
        within(stats["mean_track_length"].as_f64().unwrap(), 4.15, 0.05),
        "{stats}"
    );
    assert!(
        within(
            stats["mean_reprojection_error"].as_f64().unwrap(),
            0.45,
            0.1
        ),
        "{stats}"
    );
    assert!(
        model["position_error"]["mean"].as_f64().unwrap() < 0.0079 * 1.5,
        "{model}"
    );
    let pairs = json(&[
        "eval",
        "pairs",
        "--database_path",
        workspace.join("database.db").to_str().unwrap(),
        "--gt_path",
        gt.to_str().unwrap(),
        "--format",
        "json",
    ]);
    // docs/conventions.md: AUC 0.946 / 0.973 / 0.986, 1,671 verified matches per pair.
    let s = &pairs["summary"];
    assert_eq!(s["num_pairs"], 28);
    assert!((s["auc_5"].as_f64().unwrap() - 0.946).abs() < 0.03, "{s}");
    assert!((s["auc_10"].as_f64().unwrap() - 0.973).abs() < 0.02, "{s}");
    assert!((s["auc_20"].as_f64().unwrap() - 0.986).abs() < 0.01, "{s}");
    assert!(
        within(s["inliers_per_pair"].as_f64().unwrap(), 1671.0, 0.05),
        "{s}"
    );
}
