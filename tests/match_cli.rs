//! `tiepoint match` end to end on real photographs: OpenCV's graf1/graf3 (Debian
//! package `opencv-doc`: `apt-get install -y opencv-doc`, files in
//! /usr/share/doc/opencv-doc/examples/data), the real XFeat weights and COLMAP 3.8.
//!
//! Needs the images, the weights (`$TIEPOINT_WEIGHTS` or `$TIEPOINT_CACHE/xfeat.pt`)
//! and `colmap`; when one is missing the test fails under `CI=true` and otherwise prints
//! a notice and returns.
mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use support::{colmap, opencv_images, weights, OPENCV_DATA as DATA};
use tiepoint::colmap::database::Database;

/// Network size used by these tests (graf is 800×640).
const SIZE: &str = "640";

/// Everything the tests need (the graf images, the weights, `colmap`), or `None`
/// after the notice.
fn requirements() -> Option<PathBuf> {
    opencv_images(&["graf1.png", "graf3.png"])?;
    let weights = weights()?;
    colmap()?;
    Some(weights)
}

struct Run {
    code: i32,
    stderr: String,
}

fn tiepoint_match(db: &Path, images: &Path, extra: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args(["--max_image_size", SIZE])
        .args(extra)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    eprintln!("{stderr}");
    Run {
        code: out.status.code().unwrap_or(-1),
        stderr,
    }
}

fn copy(name: &str, to: &Path) {
    std::fs::copy(Path::new(DATA).join(name), to.join(name)).unwrap();
}

/// Rotates an image by +`degrees` (x right, y down, i.e. clockwise on screen) about its
/// centre onto a canvas holding all of it, nearest neighbour, black outside. Written
/// independently of the matcher's own rotation.
fn rotated(img: &image::RgbImage, degrees: f64) -> image::RgbImage {
    let (w, h) = (img.width() as f64, img.height() as f64);
    let (s, c) = degrees.to_radians().sin_cos();
    let cw = (w * c.abs() + h * s.abs()).ceil();
    let ch = (w * s.abs() + h * c.abs()).ceil();
    image::RgbImage::from_fn(cw as u32, ch as u32, |x, y| {
        let (qx, qy) = (x as f64 + 0.5 - cw / 2.0, y as f64 + 0.5 - ch / 2.0);
        // Inverse rotation.
        let px = c * qx + s * qy + w / 2.0;
        let py = -s * qx + c * qy + h / 2.0;
        if px < 0.0 || py < 0.0 || px >= w || py >= h {
            image::Rgb([0, 0, 0])
        } else {
            *img.get_pixel(px as u32, py as u32)
        }
    })
}

/// Verified inliers of the only pair in the database.
/// A temporary folder with `images/graf1.png` and `images/turned.png`, the image
/// `name` of the data folder turned by `degrees`.
fn graf1_and_turned(name: &str, degrees: f64) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    copy("graf1.png", &images);
    let img = image::open(Path::new(DATA).join(name)).unwrap().to_rgb8();
    rotated(&img, degrees)
        .save(images.join("turned.png"))
        .unwrap();
    (dir, images)
}

fn single_pair_inliers(db: &Path) -> usize {
    let db = Database::open_read_only(db).unwrap();
    let geometries = db.all_two_view_geometries().unwrap();
    assert_eq!(geometries.len(), 1, "{geometries:?}");
    geometries[0].1.inlier_matches.len()
}

/// Everything `match` wrote, for comparing runs.
fn snapshot(db: &Path) -> String {
    let db = Database::open_read_only(db).unwrap();
    let mut out = format!("{:?}\n{:?}\n", db.cameras().unwrap(), db.images().unwrap());
    for im in db.images().unwrap() {
        out.push_str(&format!("{:?}\n", db.keypoints(im.image_id).unwrap()));
    }
    out.push_str(&format!(
        "{:?}\n{:?}\n",
        db.all_matches().unwrap(),
        db.all_two_view_geometries().unwrap()
    ));
    out
}

#[test]
fn graf_pair_end_to_end_with_resume_and_an_unreadable_image() {
    if requirements().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    copy("graf1.png", &images);
    copy("graf3.png", &images);
    std::fs::write(
        images.join("notes.txt"),
        "not an image, skipped without a word",
    )
    .unwrap();
    std::fs::write(images.join("broken.jpg"), b"\xff\xd8 this is no JPEG").unwrap();
    let db = dir.path().join("db.db");

    let first = tiepoint_match(&db, &images, &["--single_camera", "--tracks", "none"]);
    // The unreadable image is named and skipped: exit 1, the good pair still written.
    assert_eq!(first.code, 1, "{}", first.stderr);
    assert!(first.stderr.contains("broken.jpg"), "{}", first.stderr);
    assert!(!first.stderr.contains("notes.txt"));
    let inliers = single_pair_inliers(&db);
    // graf1 → graf3 is a ~40° viewpoint change of a planar scene; SIFT keeps about 400
    // verified matches at full size.
    assert!(inliers >= 200, "only {inliers} verified matches");
    let names: Vec<String> = Database::open_read_only(&db)
        .unwrap()
        .images()
        .unwrap()
        .into_iter()
        .map(|i| i.name)
        .collect();
    assert_eq!(names, ["graf1.png", "graf3.png"]);
    let cameras = Database::open_read_only(&db).unwrap().cameras().unwrap();
    assert_eq!(cameras.len(), 1);
    assert_eq!((cameras[0].width, cameras[0].height), (800, 640));
    assert_eq!(cameras[0].params, vec![960.0, 400.0, 320.0, 0.0]);
    let before = snapshot(&db);

    // Resume: nothing recomputed, the database unchanged.
    let second = tiepoint_match(&db, &images, &["--single_camera", "--tracks", "none"]);
    assert_eq!(second.code, 1);
    assert!(
        second
            .stderr
            .contains("matched 0 pairs, 1 from the match store"),
        "{}",
        second.stderr
    );
    assert!(
        second.stderr.contains("0 network runs"),
        "{}",
        second.stderr
    );
    assert_eq!(snapshot(&db), before);

    // COLMAP accepts the database: its own verification of the raw matches (graf is a
    // planar scene, so a two-view mapper run would test COLMAP's initialiser, not us).
    let third = tiepoint_match(
        &db,
        &images,
        &[
            "--single_camera",
            "--tracks",
            "none",
            "--verify",
            "colmap",
            "--overwrite",
        ],
    );
    assert_eq!(third.code, 1, "{}", third.stderr);
    let colmap_inliers = single_pair_inliers(&db);
    assert!(
        colmap_inliers >= 200,
        "COLMAP verified only {colmap_inliers}"
    );
}

#[test]
fn rotation_search_recovers_a_135_degree_rotation() {
    if requirements().is_none() {
        return;
    }
    let (dir, images) = graf1_and_turned("graf3.png", 135.0);

    let db_none = dir.path().join("none.db");
    let none = tiepoint_match(
        &db_none,
        &images,
        &["--tracks", "none", "--rotation", "none"],
    );
    assert_eq!(none.code, 0, "{}", none.stderr);
    let inliers_none = single_pair_inliers(&db_none);

    let db_search = dir.path().join("search.db");
    let search = tiepoint_match(&db_search, &images, &["--tracks", "none"]);
    assert_eq!(search.code, 0, "{}", search.stderr);
    let inliers_search = single_pair_inliers(&db_search);
    eprintln!("135°: {inliers_none} verified matches without search, {inliers_search} with");
    assert!(inliers_search >= 200, "search kept {inliers_search}");
    assert!(
        inliers_none < 50,
        "without search {inliers_none}: the test is not testing"
    );

    // The orientation chosen undoes the 135° turn: 225° (= −135°) in the same convention.
    let info = support::pair_records(&dir.path().join("search.db.tiepoint"));
    assert_eq!(info.len(), 1);
    assert_eq!(info[0]["rotation_of_image2_deg"], 225.0, "{}", info[0]);
}

#[test]
fn a_rotation_that_makes_the_match_clear_skips_the_scale_search() {
    // An image against its own copy turned by 90°: the identity is not clear, the
    // rotation search finds the turn, and the match is then clear, so the two
    // magnified candidates of the scale search are not tried (`scale_scores` empty).
    if requirements().is_none() {
        return;
    }
    let (dir, images) = graf1_and_turned("graf1.png", 90.0);
    let db = dir.path().join("search.db");
    let out = tiepoint_match(&db, &images, &["--tracks", "none"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let inliers = single_pair_inliers(&db);
    assert!(inliers >= 200, "kept {inliers}");
    let info = support::pair_records(&dir.path().join("search.db.tiepoint"));
    assert_eq!(info.len(), 1);
    assert_eq!(info[0]["identity_accepted"], false, "{}", info[0]);
    assert_eq!(info[0]["rotation_of_image2_deg"], 270.0, "{}", info[0]);
    assert_eq!(
        info[0]["scale_scores"],
        serde_json::json!([]),
        "{}",
        info[0]
    );
}
