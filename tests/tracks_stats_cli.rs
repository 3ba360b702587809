//! `tiepoint match --stats_path`: the paper's Table 6 numbers (inliers, fine matches,
//! mean epipolar error) agree with what the database holds, recomputed here from the
//! `two_view_geometries` rows and keypoints; and switching `--tracks` strategy with the
//! same `--cache_path` reads the match store instead of running the network again.
//!
//! Real photographs: OpenCV's graf1/graf3 (`apt-get install -y opencv-doc`), the real
//! XFeat weights. When one is missing the test fails under `CI=true` and otherwise
//! prints a notice and returns.
mod support;

use std::path::Path;
use std::process::Command;

use support::{opencv_images, weights, OPENCV_DATA as DATA};
use tiepoint::colmap::database::Database;

fn have_requirements() -> bool {
    opencv_images(&["graf1.png", "graf3.png"]).is_some() && weights().is_some()
}

/// Runs `tiepoint match` at 640 px; returns stderr, asserting exit code 0.
fn tiepoint_match(db: &Path, images: &Path, extra: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args(["--max_image_size", "640", "--rotation", "none"])
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    eprintln!("{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    stderr
}

/// (inliers, fine matches, mean epipolar error) recomputed from the database: the
/// mean over inliers of pairs with an F of the mean of the two point-to-line
/// distances, `x2ᵀ F x1 = 0` in pixels.
fn from_database(db: &Path) -> (usize, usize, f64) {
    let db = Database::open_read_only(db).unwrap();
    let (mut inliers, mut fine, mut sum, mut n) = (0, 0, 0.0, 0usize);
    for ((id1, id2), g) in db.all_two_view_geometries().unwrap() {
        let m = g.inlier_matches.len();
        inliers += m;
        if m >= 15 {
            fine += m;
        }
        let Some(f) = g.f else { continue };
        let k1 = db.keypoints(id1).unwrap().unwrap();
        let k2 = db.keypoints(id2).unwrap().unwrap();
        for mm in &g.inlier_matches {
            let a = k1.xy(mm[0] as usize).unwrap();
            let b = k2.xy(mm[1] as usize).unwrap();
            let x1 = [f64::from(a[0]), f64::from(a[1]), 1.0];
            let x2 = [f64::from(b[0]), f64::from(b[1]), 1.0];
            // l2 = F x1 (line in image 2), l1 = Fᵀ x2 (line in image 1).
            let l2: Vec<f64> = (0..3)
                .map(|r| (0..3).map(|c| f[3 * r + c] * x1[c]).sum())
                .collect();
            let l1: Vec<f64> = (0..3)
                .map(|c| (0..3).map(|r| f[3 * r + c] * x2[r]).sum())
                .collect();
            let residual = (0..3).map(|i| x2[i] * l2[i]).sum::<f64>().abs();
            let d2 = residual / l2[0].hypot(l2[1]);
            let d1 = residual / l1[0].hypot(l1[1]);
            sum += 0.5 * (d1 + d2);
            n += 1;
        }
    }
    assert!(n > 0, "no pair has an F");
    (inliers, fine, sum / n as f64)
}

fn read_stats(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn stats_match_the_database_and_switching_strategy_reuses_the_store() {
    if !have_requirements() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for f in ["graf1.png", "graf3.png"] {
        std::fs::copy(Path::new(DATA).join(f), images.join(f)).unwrap();
    }
    let store = dir.path().join("store");
    let store_arg = store.to_str().unwrap();
    let mut numbers = Vec::new();
    for (i, tracks) in ["connect", "none", "grid:4"].iter().enumerate() {
        let db = dir.path().join(format!("{i}.db"));
        let stats_path = dir.path().join(format!("{i}.json"));
        let stderr = tiepoint_match(
            &db,
            &images,
            &[
                "--tracks",
                tracks,
                "--cache_path",
                store_arg,
                "--stats_path",
                stats_path.to_str().unwrap(),
            ],
        );
        if i > 0 {
            assert!(
                stderr.contains("matched 0 pairs, 1 from the match store"),
                "--tracks {tracks} ran the network again: {stderr}"
            );
        }
        assert!(stderr.contains(&format!("Tracks ({tracks})")), "{stderr}");
        let stats = read_stats(&stats_path);
        assert_eq!(stats["strategy"], *tracks);
        // One pair: the view-graph check has no third image and drops nothing.
        assert_eq!(stats["view_graph"]["ran"], false, "{}", stats["view_graph"]);
        assert_eq!(
            stats["view_graph"]["dropped"].as_array().map(Vec::len),
            Some(0)
        );
        assert!(
            stderr.contains("view-graph check: fewer than three images"),
            "{stderr}"
        );
        let (inliers, fine, epipolar) = from_database(&db);
        assert!(
            inliers > 100,
            "graf1/graf3 at 640 px: only {inliers} inliers"
        );
        assert_eq!(stats["inliers"].as_u64(), Some(inliers as u64));
        assert_eq!(stats["fine_matches"].as_u64(), Some(fine as u64));
        let reported = stats["mean_epipolar_error_px"].as_f64().unwrap();
        assert!(
            (reported - epipolar).abs() < 1e-6 * epipolar.max(1.0),
            "--tracks {tracks}: reported {reported} px, recomputed {epipolar} px"
        );
        // Inliers of a 1.0 px RANSAC: on average well inside the threshold.
        assert!(epipolar > 0.0 && epipolar < 1.0, "{epipolar}");
        assert!(stats["matches"].as_u64().unwrap() >= inliers as u64);
        assert!(stats["input_matches"].as_u64().unwrap() >= stats["matches"].as_u64().unwrap());
        numbers.push((tracks, stats));
    }
    // The same store gives every strategy the same input matches.
    let input = numbers[0].1["input_matches"].clone();
    for (tracks, s) in &numbers {
        assert_eq!(s["input_matches"], input, "--tracks {tracks}");
    }
}
