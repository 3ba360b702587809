//! A 6000×4000 input (the paper's cameras) is matched by resizing it to
//! `--max_image_size`, and its matches come back in original pixels.
//!
//! The images are generated: a smooth procedural texture `T` and a second image
//! `B(x, y) = T(x + 240, y + 160)`, so the point at `p` in A is the point at
//! `p − (240, 160)` in B. Needs the XFeat weights (`$TIEPOINT_WEIGHTS` or
//! `$TIEPOINT_CACHE/xfeat.pt`); when they are missing the test fails under `CI=true`
//! and otherwise prints a notice and returns.
mod support;

use std::path::Path;
use std::process::Command;

use support::texture::value_noise;
use support::weights;
use tiepoint::colmap::database::Database;

const WIDTH: u32 = 6000;
const HEIGHT: u32 = 4000;
const SHIFT: [f64; 2] = [240.0, 160.0];
/// Network size: 6000 px become 512 (ratio ≈ 11.7 original pixels per network pixel).
const SIZE: &str = "512";

/// Value noise, three octaves with cells of 160, 80 and 40 px (coarse enough to
/// survive the 11.7× reduction).
fn texture(x: f64, y: f64) -> u8 {
    value_noise(x, y, &[160.0, 80.0, 40.0])
}

fn write_image(path: &Path, shift: [f64; 2]) {
    let img = image::GrayImage::from_fn(WIDTH, HEIGHT, |x, y| {
        image::Luma([texture(
            f64::from(x) + 0.5 + shift[0],
            f64::from(y) + 0.5 + shift[1],
        )])
    });
    img.save(path).unwrap();
}

#[test]
fn a_6000_by_4000_pair_is_resized_and_matched_in_original_pixels() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    write_image(&images.join("a.jpg"), [0.0, 0.0]);
    write_image(&images.join("b.jpg"), SHIFT);
    let db_path = dir.path().join("db.db");
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(&db_path)
        .arg("--image_path")
        .arg(&images)
        .args(["--max_image_size", SIZE, "--tracks", "none"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");

    let db = Database::open_read_only(&db_path).unwrap();
    let cameras = db.cameras().unwrap();
    assert_eq!(cameras.len(), 2);
    assert!(cameras
        .iter()
        .all(|c| (c.width, c.height) == (u64::from(WIDTH), u64::from(HEIGHT))));
    let ids: Vec<u32> = db.images().unwrap().iter().map(|i| i.image_id).collect();
    let (ka, kb) = (
        db.keypoints(ids[0]).unwrap().unwrap(),
        db.keypoints(ids[1]).unwrap().unwrap(),
    );
    let geometry = db.two_view_geometry(ids[0], ids[1]).unwrap().unwrap();
    assert!(
        geometry.inlier_matches.len() >= 200,
        "{} verified matches",
        geometry.inlier_matches.len()
    );
    let mut dx = Vec::new();
    let mut dy = Vec::new();
    for m in &geometry.inlier_matches {
        let (pa, pb) = (ka.xy(m[0] as usize).unwrap(), kb.xy(m[1] as usize).unwrap());
        for p in [pa, pb] {
            assert!(p[0] >= 0.0 && p[0] <= WIDTH as f32 && p[1] >= 0.0 && p[1] <= HEIGHT as f32);
        }
        dx.push(f64::from(pa[0] - pb[0]));
        dy.push(f64::from(pa[1] - pb[1]));
    }
    dx.sort_by(f64::total_cmp);
    dy.sort_by(f64::total_cmp);
    let (mx, my) = (dx[dx.len() / 2], dy[dy.len() / 2]);
    // One network pixel is about 11.7 original pixels: the fine stage is precise to
    // about a network pixel (measured here: 7–9 px, 0.6–0.8 network px, of bias),
    // while a point left in network pixels or a wrong per-axis ratio would be off by
    // tens to hundreds of pixels.
    eprintln!("median shift ({mx:.1}, {my:.1}), expected {SHIFT:?}");
    assert!(
        (mx - SHIFT[0]).abs() < 11.7 && (my - SHIFT[1]).abs() < 11.7,
        "median shift ({mx:.1}, {my:.1}), expected {SHIFT:?}"
    );
    // A shifted copy is no rotation: the orientation search was skipped.
    let info = support::pair_records(&dir.path().join("db.db.tiepoint"));
    assert_eq!(info.len(), 1);
    assert_eq!(info[0]["identity_accepted"], true, "{}", info[0]);
    assert_eq!(info[0]["rotation_of_image2_deg"], 0.0, "{}", info[0]);
}
