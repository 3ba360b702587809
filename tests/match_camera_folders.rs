//! `tiepoint match --single_camera_per_folder` against COLMAP 3.8's own
//! `feature_extractor --ImageReader.single_camera_per_folder 1` on the same folder
//! tree: the same cameras (model, size, parameters, prior flag, ids) and the same
//! camera for each image, an image whose size differs from its folder's camera skipped
//! by both, and COLMAP reads tiepoint's camera rows back (`database_merger`).
//!
//! Needs the weights and `colmap` (the CI rule of `tests/support`).
mod support;

use std::path::Path;

use support::{colmap, path_str, run_colmap, tiepoint, weights};
use tiepoint::colmap::database::Database;

/// The folder tree: two images in `aerial/` and `ground/` each of one size, a third
/// `ground/` image of another size (skipped: its folder's camera is another size), a
/// nested folder and an image at the top (a camera each). Names sort so that each
/// folder's images are listed together, as COLMAP's reader needs for one camera per
/// folder.
const IMAGES: [(&str, u32, u32); 8] = [
    ("aerial/a1.png", 96, 64),
    ("aerial/a2.png", 96, 64),
    ("aerial/a3.png", 96, 64),
    ("ground/g1.png", 80, 60),
    ("ground/g2.png", 80, 60),
    ("ground/h_small.png", 64, 48),
    ("ground/near/n.png", 80, 60),
    ("top.png", 96, 64),
];

/// A seeded noise image (texture for the matcher; the test is about cameras).
fn write_image(path: &Path, width: u32, height: u32, seed: u32) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    image::RgbImage::from_fn(width, height, |x, y| {
        let h = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663) ^ seed)
            .wrapping_mul(2_654_435_761);
        let v = (h >> 24) as u8;
        image::Rgb([v, v, v])
    })
    .save(path)
    .unwrap();
}

/// Cameras (id, model id, size, parameter bits, prior flag) and images (name,
/// camera id) of a database.
type Rows = (
    Vec<(u32, i32, u64, u64, Vec<u64>, bool)>,
    Vec<(String, u32)>,
);

fn rows(db: &Path) -> Rows {
    let db = Database::open_read_only(db).unwrap();
    let cameras = db
        .cameras()
        .unwrap()
        .into_iter()
        .map(|c| {
            let bits = c.params.iter().map(|p| p.to_bits()).collect();
            (
                c.camera_id,
                c.model.id(),
                c.width,
                c.height,
                bits,
                c.prior_focal_length,
            )
        })
        .collect();
    let mut images: Vec<(String, u32)> = db
        .images()
        .unwrap()
        .into_iter()
        .map(|im| (im.name, im.camera_id))
        .collect();
    images.sort();
    (cameras, images)
}

fn camera_of<'a>(images: &'a [(String, u32)], name: &str) -> Option<&'a u32> {
    images.iter().find(|(n, _)| n == name).map(|(_, c)| c)
}

fn tiepoint_match(db: &Path, images: &Path, flags: &[&str]) -> std::process::Output {
    let mut args = vec![
        "match",
        "--database_path",
        path_str(db),
        "--image_path",
        path_str(images),
        "--tracks",
        "none",
        "--rotation",
        "none",
        "--scale",
        "none",
    ];
    args.extend_from_slice(flags);
    tiepoint(&args)
}

#[test]
fn one_camera_per_folder_as_colmap_creates_them() {
    if weights().is_none() {
        return;
    }
    let Some(colmap) = colmap() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    for (i, (name, w, h)) in IMAGES.iter().enumerate() {
        write_image(&images.join(name), *w, *h, i as u32 + 1);
    }

    // COLMAP's reader on the same tree is the reference.
    let sift_db = dir.path().join("sift.db");
    run_colmap(
        &colmap,
        &[
            "feature_extractor",
            "--database_path",
            path_str(&sift_db),
            "--image_path",
            path_str(&images),
            "--ImageReader.single_camera_per_folder",
            "1",
            "--SiftExtraction.use_gpu",
            "0",
        ],
    );
    let expected = rows(&sift_db);

    let db = dir.path().join("db.db");
    let out = tiepoint_match(&db, &images, &["--single_camera_per_folder"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "one image is skipped: {stderr}");
    assert!(
        stderr.contains("skipped image ground/h_small.png: --single_camera_per_folder"),
        "{stderr}"
    );
    let got = rows(&db);
    assert_eq!(
        got, expected,
        "tiepoint's cameras and images against COLMAP's"
    );

    // Stated independently of COLMAP: four cameras, one per folder.
    let (cameras, named) = &got;
    assert_eq!(
        cameras.len(),
        4,
        "aerial, ground, ground/near, top: {cameras:?}"
    );
    let cam = |name| *camera_of(named, name).unwrap_or_else(|| panic!("{name} missing"));
    assert_eq!(cam("aerial/a1.png"), cam("aerial/a2.png"));
    assert_eq!(cam("aerial/a1.png"), cam("aerial/a3.png"));
    assert_eq!(cam("ground/g1.png"), cam("ground/g2.png"));
    let distinct = [
        cam("aerial/a1.png"),
        cam("ground/g1.png"),
        cam("ground/near/n.png"),
        cam("top.png"),
    ];
    for (i, a) in distinct.iter().enumerate() {
        assert!(!distinct[i + 1..].contains(a), "{distinct:?}");
    }
    assert!(camera_of(named, "ground/h_small.png").is_none());

    // With --single_camera as well, still one camera per folder (COLMAP's precedence).
    let both_db = dir.path().join("both.db");
    let out = tiepoint_match(
        &both_db,
        &images,
        &["--single_camera_per_folder", "--single_camera"],
    );
    assert_eq!(out.status.code(), Some(1));
    assert_eq!(rows(&both_db), expected);

    // COLMAP reads tiepoint's rows: a merge with an empty database keeps them.
    let empty = dir.path().join("empty.db");
    let merged = dir.path().join("merged.db");
    run_colmap(
        &colmap,
        &["database_creator", "--database_path", path_str(&empty)],
    );
    run_colmap(
        &colmap,
        &[
            "database_merger",
            "--database_path1",
            path_str(&db),
            "--database_path2",
            path_str(&empty),
            "--merged_database_path",
            path_str(&merged),
        ],
    );
    assert_eq!(
        rows(&merged),
        expected,
        "the rows COLMAP read and wrote back"
    );
}
