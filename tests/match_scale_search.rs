//! The scale search (`tiepoint match --scale search`) matches a pair whose ground
//! resolutions differ by 2.5x with the coarser image magnified twice.
//!
//! The images are generated: a procedural texture `T` (value noise, three octaves),
//! A(x, y) = T(x, y) and B(x, y) = T(x / 2.5 + 96, y / 2.5 + 72), so B shows the middle
//! of A 2.5 times closer, as a street-level image shows a facade an oblique aerial
//! image sees from afar. The point at `p` in B is the point at `p / 2.5 + (96, 72)`
//! in A. `--rotation_accept_fraction 2` makes the searches run whatever the plain
//! match looks like, so the test is about the decision. Needs the XFeat weights;
//! when they are missing the test fails under `CI=true` and otherwise prints a
//! notice and returns.
mod support;

use std::path::Path;
use std::process::Command;

use support::texture::value_noise;
use tiepoint::colmap::database::Database;

const WIDTH: u32 = 480;
const HEIGHT: u32 = 360;
const ZOOM: f64 = 2.5;
const OFFSET: [f64; 2] = [96.0, 72.0];

/// Value noise with cells of 24, 12 and 6 px of A.
fn texture(x: f64, y: f64) -> u8 {
    value_noise(x, y, &[24.0, 12.0, 6.0])
}

/// The image showing `T(x / zoom + offset)` at pixel centre `x` (3x3 samples per pixel).
fn write_image(path: &Path, zoom: f64, offset: [f64; 2]) {
    let img = image::GrayImage::from_fn(WIDTH, HEIGHT, |x, y| {
        let mut sum = 0.0;
        for sy in 0..3 {
            for sx in 0..3 {
                let px = f64::from(x) + (f64::from(sx) + 0.5) / 3.0;
                let py = f64::from(y) + (f64::from(sy) + 0.5) / 3.0;
                sum += f64::from(texture(px / zoom + offset[0], py / zoom + offset[1]));
            }
        }
        image::Luma([(sum / 9.0).round() as u8])
    });
    img.save(path).unwrap();
}

/// Runs `tiepoint match` with `--scale scale`; returns (correct, verified) matches and
/// the pair's record from the match store.
fn run(dir: &Path, images: &Path, scale: &str) -> (usize, usize, serde_json::Value) {
    let db_path = dir.join(format!("{scale}.db"));
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(&db_path)
        .arg("--image_path")
        .arg(images)
        .args([
            "--max_image_size",
            "480",
            "--tracks",
            "none",
            "--subpixel",
            "none",
        ])
        .args(["--rotation_accept_fraction", "2", "--scale", scale])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let db = Database::open_read_only(&db_path).unwrap();
    let images = db.images().unwrap();
    let id = |name: &str| images.iter().find(|i| i.name == name).unwrap().image_id;
    let (ia, ib) = (id("a.png"), id("b.png"));
    let (ka, kb) = (
        db.keypoints(ia).unwrap().unwrap(),
        db.keypoints(ib).unwrap().unwrap(),
    );
    let geometry = db.two_view_geometry(ia, ib).unwrap().unwrap();
    let correct = geometry
        .inlier_matches
        .iter()
        .filter(|m| {
            let (pa, pb) = (ka.xy(m[0] as usize).unwrap(), kb.xy(m[1] as usize).unwrap());
            let ex = f64::from(pb[0]) / ZOOM + OFFSET[0];
            let ey = f64::from(pb[1]) / ZOOM + OFFSET[1];
            // 1.5 px of A is 3.75 px of B.
            (f64::from(pa[0]) - ex).hypot(f64::from(pa[1]) - ey) <= 1.5
        })
        .count();
    let record = support::pair_records(&dir.join(format!("{scale}.db.tiepoint")))
        .into_iter()
        .next()
        .expect("one pair record");
    (correct, geometry.inlier_matches.len(), record)
}

#[test]
fn a_pair_two_and_a_half_times_apart_in_scale_is_matched_with_the_coarser_image_magnified() {
    if support::weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    write_image(&images.join("a.png"), 1.0, [0.0, 0.0]);
    write_image(&images.join("b.png"), ZOOM, OFFSET);

    let (plain_correct, plain_verified, plain) = run(dir.path(), &images, "none");
    let (correct, verified, searched) = run(dir.path(), &images, "search");
    eprintln!(
        "scale none: {plain_correct} of {plain_verified} verified matches correct; \
         search: {correct} of {verified} ({searched})"
    );
    assert_eq!(plain["scale_scores"], serde_json::json!([]), "{plain}");
    assert_eq!(plain["upscale_image1"], 1, "{plain}");
    // A, the coarser image, was magnified; B was not.
    assert_eq!(searched["upscale_image1"], 2, "{searched}");
    assert_eq!(searched["upscale_image2"], 1, "{searched}");
    let scores = searched["scale_scores"].as_array().unwrap();
    assert_eq!(scores.len(), 3, "{searched}");
    assert!(scores[1].as_u64() > scores[0].as_u64(), "{searched}");
    assert!(correct >= 100, "{correct} of {verified} correct");
    assert!(
        correct * 10 >= verified * 8,
        "{correct} of {verified} correct"
    );
    assert!(correct > plain_correct, "{correct} vs {plain_correct}");

    // The store keeps the maps as the images are and the scoring size's turns, not the
    // magnified map the search matched with, nor turns at full size.
    let store = dir.path().join("search.db.tiepoint");
    let maps = support::stored_feature_maps(&store);
    assert!(maps.iter().any(|m| m.1 == 480 && m.2 == 0), "{maps:?}");
    assert!(maps.iter().any(|m| m.1 == 256 && m.2 != 0), "{maps:?}");
    for (name, size, k, magnification) in &maps {
        assert_eq!(*magnification, 1, "{name} {size} {k}");
        assert!(*k == 0 || *size == 256, "{name} turned {k} at {size}");
    }
    // A rerun on that store, its pair forgotten, computes the magnified map again and
    // writes the same verified matches.
    std::fs::remove_dir_all(store.join("pairs")).unwrap();
    for file in ["search.db", "search.db-wal", "search.db-shm"] {
        let _ = std::fs::remove_file(dir.path().join(file));
    }
    let (again_correct, again_verified, again) = run(dir.path(), &images, "search");
    assert_eq!(
        (again_correct, again_verified),
        (correct, verified),
        "{again}"
    );
    assert_eq!(again["scale_scores"], searched["scale_scores"]);
}
