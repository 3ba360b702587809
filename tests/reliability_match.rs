//! `tiepoint match` under bad input, interruption and load, on images generated here
//! with the `image` crate (a seeded smooth texture, cropped with overlap so that pairs
//! really match):
//!
//! - bad images: unreadable bytes, a truncated JPEG, a zero-byte file, a 6000×4000
//!   image, 16-bit and 8-bit grayscale PNGs, an EXIF-rotated JPEG (Orientation = 6,
//!   APP1 segment written by hand), a name the database already holds, and an image in
//!   the database whose file is missing. Each broken one is named on stderr, the rest
//!   is processed, exit code 1. A CMYK JPEG (made by Pillow: the `image` crate's
//!   encoder writes no CMYK) is decoded, converted to RGB, and matched like the same
//!   picture as PNG.
//! - interruption: SIGKILL at several moments; the database must pass
//!   `integrity_check`, be readable by COLMAP, hold complete pairs only (matches and
//!   geometries of the same pairs), and a rerun must end with the same rows as an
//!   uninterrupted run (compared table by table, row by row).
//! - adding images: a rerun on a grown folder replaces tiepoint's own keypoints (its
//!   ledger in the match store) without `--overwrite` and ends as one run over all
//!   images; keypoints another program wrote, or changed since, stop the run (exit 2)
//!   naming the image, the database unchanged.
//! - memory: peak RSS (VmHWM of the child) of exhaustive runs over a growing number of
//!   images; `TIEPOINT_MEMORY_IMAGES` (default `12,24`) sets the counts, and
//!   `colmap_scripts/memory_scaling.sh` runs 12, 24, 48 and 100 images.
//!
//! Needs the XFeat weights (`$TIEPOINT_WEIGHTS` or `$TIEPOINT_CACHE/xfeat.pt`), `colmap`,
//! `sqlite3` and (CMYK case) Pillow for `/usr/bin/python3`; without them the tests fail
//! under `CI=true`, else print a notice and return.
mod support;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use support::reliability::{
    assert_colmap_reads, assert_integrity_ok, assert_same_tables, dump_tables, jpeg_bytes,
    scene_crops, texture, vm_hwm_kib, H, W,
};
use support::weights;
use tiepoint::colmap::database::{CameraRecord, Database, ImageRecord, Keypoints};
use tiepoint::colmap::CameraModel;

/// A JPEG with an EXIF APP1 segment holding Orientation = 6 (rotate 90° CW to view),
/// inserted after SOI. TIFF little-endian, one IFD entry: tag 0x0112, SHORT, 1, 6.
fn exif_rotated_jpeg(img: &RgbImage) -> Vec<u8> {
    let jpeg = jpeg_bytes(img);
    let mut tiff = Vec::new();
    tiff.extend_from_slice(b"II*\0");
    tiff.extend_from_slice(&8u32.to_le_bytes());
    tiff.extend_from_slice(&1u16.to_le_bytes());
    tiff.extend_from_slice(&0x0112u16.to_le_bytes());
    tiff.extend_from_slice(&3u16.to_le_bytes());
    tiff.extend_from_slice(&1u32.to_le_bytes());
    tiff.extend_from_slice(&[6, 0, 0, 0]);
    tiff.extend_from_slice(&0u32.to_le_bytes());
    let mut app1 = b"Exif\0\0".to_vec();
    app1.extend_from_slice(&tiff);
    let mut out = jpeg[..2].to_vec();
    out.extend_from_slice(&[0xFF, 0xE1]);
    out.extend_from_slice(&((app1.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(&app1);
    out.extend_from_slice(&jpeg[2..]);
    out
}

fn run_match(db: &Path, images: &Path, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args([
            "--max_image_size",
            "256",
            "--rotation",
            "none",
            "--tracks",
            "none",
        ])
        .args(extra)
        .output()
        .expect("spawning tiepoint")
}

fn image_names_with_keypoints(db: &Path) -> Vec<String> {
    let db = Database::open_read_only(db).unwrap();
    db.images()
        .unwrap()
        .into_iter()
        .filter(|im| {
            db.keypoints(im.image_id)
                .unwrap()
                .is_some_and(|k| k.rows() > 0)
        })
        .map(|im| im.name)
        .collect()
}

/// The pairs of `matches` and of `two_view_geometries` are the same set, and every
/// geometry's inliers index keypoints that exist.
fn assert_complete_pairs(path: &Path) {
    let db = Database::open_read_only(path).unwrap();
    let m: Vec<_> = db
        .all_matches()
        .unwrap()
        .into_iter()
        .map(|(p, _)| p)
        .collect();
    let g = db.all_two_view_geometries().unwrap();
    let gp: Vec<_> = g.iter().map(|(p, _)| *p).collect();
    assert_eq!(
        m, gp,
        "matches and two_view_geometries hold different pairs"
    );
    for ((a, b), geo) in &g {
        let ka = db.keypoints(*a).unwrap().map_or(0, |k| k.rows());
        let kb = db.keypoints(*b).unwrap().map_or(0, |k| k.rows());
        for [i, j] in &geo.inlier_matches {
            assert!(
                (*i as usize) < ka && (*j as usize) < kb,
                "pair ({a}, {b}): inlier beyond keypoints"
            );
        }
    }
}

#[test]
fn bad_images_are_named_and_the_rest_is_processed() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let crops = scene_crops(11, 5);
    for (k, c) in crops.iter().take(3).enumerate() {
        c.save(images.join(format!("good_{k}.png"))).unwrap();
    }
    // Broken files.
    std::fs::write(
        images.join("unreadable.png"),
        b"this is not a PNG at all, just text",
    )
    .unwrap();
    let jpeg = jpeg_bytes(&crops[3]);
    std::fs::write(images.join("truncated.jpg"), &jpeg[..jpeg.len() / 2]).unwrap();
    let mut png = Vec::new();
    crops[3]
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    std::fs::write(images.join("truncated.png"), &png[..png.len() / 2]).unwrap();
    std::fs::write(images.join("zero.png"), b"").unwrap();
    // Unusual but valid files.
    let gray: GrayImage = image::imageops::grayscale(&crops[4]);
    gray.save(images.join("gray8.png")).unwrap();
    let gray16: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(W, H, |x, y| {
        Luma([u16::from(gray.get_pixel(x, y).0[0]) * 257])
    });
    gray16.save(images.join("gray16.png")).unwrap();
    std::fs::write(
        images.join("exif_rotated.jpg"),
        exif_rotated_jpeg(&crops[1]),
    )
    .unwrap();
    let huge_tex = texture(5, 1500, 1000);
    let huge: GrayImage = ImageBuffer::from_fn(6000, 4000, |x, y| {
        let t = huge_tex[((y / 4) * 1500 + x / 4) as usize];
        Luma([(128.0 + 90.0 * t).clamp(0.0, 255.0) as u8])
    });
    huge.save(images.join("huge_6000x4000.png")).unwrap();
    drop(huge);
    // Same name, different case: a distinct file for COLMAP (names are case-sensitive).
    crops[2].save(images.join("GOOD_2.png")).unwrap();

    // A database that already holds good_0.png (same size) and an image whose file
    // is missing from the folder.
    let db_path = dir.path().join("db.db");
    {
        let mut db = Database::create(&db_path).unwrap();
        let mut w = db.writer(false).unwrap();
        let cam = w
            .add_camera(&CameraRecord {
                camera_id: 0,
                model: CameraModel::SimpleRadial,
                width: u64::from(W),
                height: u64::from(H),
                params: vec![300.0, 128.0, 96.0, 0.0],
                prior_focal_length: false,
            })
            .unwrap();
        for name in ["good_0.png", "missing.png"] {
            w.add_image(&ImageRecord {
                image_id: 0,
                name: name.into(),
                camera_id: cam,
                priors: None,
            })
            .unwrap();
        }
        w.commit().unwrap();
    }

    let out = run_match(&db_path, &images, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(
        out.status.code(),
        Some(1),
        "partial run must exit 1: {stderr}"
    );
    for name in ["unreadable.png", "truncated.png", "zero.png", "missing.png"] {
        assert!(
            stderr
                .lines()
                .any(|l| l.contains("skipped") && l.contains(name)),
            "{name} is not named as skipped: {stderr}"
        );
    }
    let with_keypoints = image_names_with_keypoints(&db_path);
    for name in [
        "good_0.png",
        "good_1.png",
        "good_2.png",
        "GOOD_2.png",
        "gray8.png",
        "gray16.png",
        "exif_rotated.jpg",
        "huge_6000x4000.png",
    ] {
        assert!(
            with_keypoints.contains(&name.to_string()),
            "{name} was not processed: {with_keypoints:?}"
        );
    }
    for name in ["unreadable.png", "truncated.png", "zero.png", "missing.png"] {
        assert!(
            !with_keypoints.contains(&name.to_string()),
            "{name} has keypoints"
        );
    }
    // A JPEG cut in half is decoded leniently by the `image` crate (the missing part
    // is filled in, as libjpeg does with a warning): it is either processed or named,
    // never a crash.
    let truncated_jpeg_processed = with_keypoints.contains(&"truncated.jpg".to_string());
    assert!(
        truncated_jpeg_processed || stderr.contains("truncated.jpg"),
        "truncated.jpg neither processed nor named"
    );
    eprintln!("truncated.jpg processed: {truncated_jpeg_processed}");
    let db = Database::open_read_only(&db_path).unwrap();
    // The pre-existing row was reused, not duplicated.
    assert_eq!(
        db.images()
            .unwrap()
            .iter()
            .filter(|i| i.name == "good_0.png")
            .count(),
        1
    );
    // EXIF orientation is not applied (as COLMAP does not): the camera has the stored
    // pixel size.
    let exif = db.image_by_name("exif_rotated.jpg").unwrap().unwrap();
    let cam = db.camera(exif.camera_id).unwrap().unwrap();
    assert_eq!((cam.width, cam.height), (u64::from(W), u64::from(H)));
    let huge = db.image_by_name("huge_6000x4000.png").unwrap().unwrap();
    let cam = db.camera(huge.camera_id).unwrap().unwrap();
    assert_eq!((cam.width, cam.height), (6000, 4000));
    // Keypoints of the huge image are in its original pixels.
    let k = db.keypoints(huge.image_id).unwrap().unwrap();
    let max_x = (0..k.rows())
        .map(|i| k.xy(i).unwrap()[0])
        .fold(0.0f32, f32::max);
    assert!(
        max_x > 1000.0 && max_x <= 6000.0,
        "huge image keypoints not in original pixels: {max_x}"
    );
    drop(db);
    assert_complete_pairs(&db_path);
    assert_integrity_ok(&db_path);
}

#[test]
fn regression_database_image_missing_from_folder_is_named() {
    // Found by the test above: an image the database held but the folder lacked was
    // silently ignored and the run reported full success.
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let crops = scene_crops(21, 3);
    crops[0].save(images.join("im_0.png")).unwrap();
    crops[2].save(images.join("im_2.png")).unwrap();
    let db_path = dir.path().join("db.db");
    {
        let mut db = Database::create(&db_path).unwrap();
        let mut w = db.writer(false).unwrap();
        let cam = w
            .add_camera(&CameraRecord {
                camera_id: 0,
                model: CameraModel::SimpleRadial,
                width: u64::from(W),
                height: u64::from(H),
                params: vec![300.0, 128.0, 96.0, 0.0],
                prior_focal_length: false,
            })
            .unwrap();
        for name in ["im_0.png", "im_1.png"] {
            w.add_image(&ImageRecord {
                image_id: 0,
                name: name.into(),
                camera_id: cam,
                priors: None,
            })
            .unwrap();
        }
        w.commit().unwrap();
    }
    let out = run_match(&db_path, &images, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr
            .lines()
            .any(|l| l.contains("skipped image im_1.png") && l.contains("not in")),
        "{stderr}"
    );
    // The rest was still processed.
    let with_keypoints = image_names_with_keypoints(&db_path);
    assert!(
        with_keypoints.contains(&"im_0.png".to_string()),
        "{with_keypoints:?}"
    );
    assert!(
        with_keypoints.contains(&"im_2.png".to_string()),
        "{with_keypoints:?}"
    );
    assert_integrity_ok(&db_path);
}

#[test]
fn killed_match_resumes_to_the_same_database() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for (k, c) in scene_crops(3, 8).iter().enumerate() {
        c.save(images.join(format!("im_{k:02}.png"))).unwrap();
    }
    // Reference: one uninterrupted run.
    let reference = dir.path().join("reference.db");
    let out = run_match(&reference, &images, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want = dump_tables(&reference);
    assert!(!want[4].1.is_empty(), "the reference run wrote no matches");

    let mut interrupted_states = Vec::new();
    for (k, kill_ms) in [150u64, 600, 1500, 3000].into_iter().enumerate() {
        let db = dir.path().join(format!("run_{k}.db"));
        let mut child = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
            .arg("match")
            .arg("--database_path")
            .arg(&db)
            .arg("--image_path")
            .arg(&images)
            .args([
                "--max_image_size",
                "256",
                "--rotation",
                "none",
                "--tracks",
                "none",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(kill_ms));
        let finished = child.try_wait().unwrap().is_some();
        let _ = child.kill();
        let _ = child.wait();
        let state = if !db.exists() {
            "no database yet"
        } else {
            assert_integrity_ok(&db);
            assert_complete_pairs(&db);
            let pairs = Database::open_read_only(&db)
                .unwrap()
                .all_matches()
                .unwrap()
                .len();
            if finished {
                "finished before the kill"
            } else if pairs == 0 {
                "killed before writing pairs"
            } else {
                "killed after writing pairs"
            }
        };
        interrupted_states.push((kill_ms, state));
        // Resume.
        let out = run_match(&db, &images, &[]);
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_integrity_ok(&db);
        assert_same_tables(
            &want,
            &dump_tables(&db),
            &format!("resumed after SIGKILL at {kill_ms} ms"),
        );
    }
    eprintln!("SIGKILL moments and the state found: {interrupted_states:?}");
    assert_colmap_reads(&reference);
}

#[test]
fn peak_memory_grows_with_images_not_with_all_features() {
    if weights().is_none() {
        return;
    }
    let counts: Vec<usize> = std::env::var("TIEPOINT_MEMORY_IMAGES")
        .unwrap_or_else(|_| "12,24".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let mut rows = Vec::new();
    for &n in &counts {
        let dir = tempfile::tempdir().unwrap();
        let images = dir.path().join("images");
        std::fs::create_dir(&images).unwrap();
        for (k, c) in scene_crops(9, n).iter().enumerate() {
            c.save(images.join(format!("im_{k:03}.png"))).unwrap();
        }
        let db = dir.path().join("db.db");
        let start = std::time::Instant::now();
        let mut child = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
            .arg("match")
            .arg("--database_path")
            .arg(&db)
            .arg("--image_path")
            .arg(&images)
            .args([
                "--max_image_size",
                "256",
                "--rotation",
                "none",
                "--tracks",
                "none",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // VmHWM is read while the child lives (it is gone after wait).
        let mut peak = 0;
        loop {
            if let Some(kib) = vm_hwm_kib(child.id()) {
                peak = peak.max(kib);
            }
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let status = child.wait().unwrap();
        assert!(status.success(), "{n} images: match failed");
        let pairs = n * (n - 1) / 2;
        rows.push((n, pairs, peak, start.elapsed().as_secs_f64()));
    }
    eprintln!("images  pairs  peak RSS (MiB)  time (s)");
    for (n, p, kib, t) in &rows {
        eprintln!("{n:6} {p:6} {:15.1} {t:9.1}", *kib as f64 / 1024.0);
    }
    // The bound: peak RSS may grow at most linearly in the image count (features per
    // image), never with the pair count. From the first to the last size, pairs grow
    // by (n2/n1)^2; the memory growth must stay well below that.
    if rows.len() >= 2 {
        let (n1, p1, m1, _) = rows[0];
        let (n2, p2, m2, _) = rows[rows.len() - 1];
        let image_ratio = n2 as f64 / n1 as f64;
        let pair_ratio = p2 as f64 / p1 as f64;
        let mem_ratio = m2 as f64 / m1 as f64;
        assert!(
            mem_ratio <= 1.0 + 1.5 * (image_ratio - 1.0),
            "peak RSS grew {mem_ratio:.2}× for {image_ratio:.2}× images ({pair_ratio:.2}× pairs)"
        );
    }
}

#[test]
fn two_match_processes_on_one_database() {
    // Two `tiepoint match` runs started together on the same database and folder:
    // each finishes (the second waits for the first's transactions) or stops with an
    // error naming the lock; the database ends as one uninterrupted run leaves it.
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for (k, c) in scene_crops(17, 6).iter().enumerate() {
        c.save(images.join(format!("im_{k:02}.png"))).unwrap();
    }
    let reference = dir.path().join("reference.db");
    let out = run_match(&reference, &images, &[]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let db = dir.path().join("shared.db");
    let spawn = || {
        Command::new(env!("CARGO_BIN_EXE_tiepoint"))
            .arg("match")
            .arg("--database_path")
            .arg(&db)
            .arg("--image_path")
            .arg(&images)
            .args([
                "--max_image_size",
                "256",
                "--rotation",
                "none",
                "--tracks",
                "none",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (spawn(), spawn());
    let mut codes = Vec::new();
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(!stderr.contains("panicked"), "{stderr}");
        let code = out.status.code();
        // Exit 2 is allowed only with a message naming the database and why it
        // stopped: the lock, or rows the other run wrote first (not replaced
        // without --overwrite).
        assert!(
            code == Some(0)
                || (code == Some(2)
                    && stderr.contains(db.to_str().unwrap())
                    && (stderr.contains("locked")
                        || stderr.contains("exist")
                        || stderr.contains("did not write"))),
            "exit {code:?}: {stderr}"
        );
        if code == Some(2) {
            eprintln!("second run stopped with: {}", stderr.trim());
        }
        codes.push(code);
    }
    eprintln!("exit codes of the two concurrent runs: {codes:?}");
    assert!(codes.contains(&Some(0)));
    assert_integrity_ok(&db);
    assert_same_tables(
        &dump_tables(&reference),
        &dump_tables(&db),
        "two concurrent runs",
    );
}

#[test]
fn regression_skip_messages_reach_a_non_terminal_stderr() {
    // Found by the bad-images test: an image that failed while matching (a PNG cut in
    // half: its header reads, its pixels do not) was reported through the progress
    // bar, which prints nothing when stderr is not a terminal (CI, logs, pipes), so the
    // run exited 1 without naming it.
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let crops = scene_crops(23, 3);
    crops[0].save(images.join("a.png")).unwrap();
    crops[1].save(images.join("b.png")).unwrap();
    let mut png = Vec::new();
    crops[2]
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    std::fs::write(images.join("cut.png"), &png[..png.len() / 2]).unwrap();
    let out = run_match(&dir.path().join("db.db"), &images, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.lines().any(|l| l.contains("skipped image cut.png")),
        "{stderr}"
    );
}

/// `tiepoint match` with the given track strategy (the other settings as `run_match`).
fn run_match_tracks(db: &Path, images: &Path, tracks: &str, extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .arg("match")
        .arg("--database_path")
        .arg(db)
        .arg("--image_path")
        .arg(images)
        .args(["--max_image_size", "256", "--rotation", "none"])
        .args(["--tracks", tracks])
        .args(extra)
        .output()
        .expect("spawning tiepoint")
}

fn assert_exit(out: &Output, code: i32) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(code), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    stderr
}

#[test]
fn adding_images_to_a_matched_database_needs_no_overwrite() {
    // Images are added to a folder tiepoint already matched (track connection: the
    // old images' keypoints change too). The rerun replaces tiepoint's own keypoints
    // in one transaction and ends with what one run over all the images writes.
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let crops = scene_crops(41, 5);
    let (grown, all) = (dir.path().join("grown"), dir.path().join("all"));
    std::fs::create_dir(&grown).unwrap();
    std::fs::create_dir(&all).unwrap();
    for (k, c) in crops.iter().enumerate() {
        c.save(all.join(format!("im_{k:02}.png"))).unwrap();
        if k < 3 {
            c.save(grown.join(format!("im_{k:02}.png"))).unwrap();
        }
    }
    let db = dir.path().join("grown.db");
    assert_exit(&run_match_tracks(&db, &grown, "connect", &[]), 0);
    assert_eq!(image_names_with_keypoints(&db).len(), 3);
    for k in 3..5 {
        crops[k].save(grown.join(format!("im_{k:02}.png"))).unwrap();
    }
    let stderr = assert_exit(&run_match_tracks(&db, &grown, "connect", &[]), 0);
    assert!(stderr.contains("3 from the match store"), "{stderr}");

    let reference = dir.path().join("all.db");
    assert_exit(&run_match_tracks(&reference, &all, "connect", &[]), 0);
    assert_integrity_ok(&db);
    assert_complete_pairs(&db);
    assert_same_tables(
        &dump_tables(&reference),
        &dump_tables(&db),
        "3 images then 2 more vs 5 at once",
    );
    assert_colmap_reads(&db);
}

#[test]
fn keypoints_tiepoint_did_not_write_stop_the_run_and_change_nothing() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    for (k, c) in scene_crops(43, 3).iter().enumerate() {
        c.save(images.join(format!("im_{k:02}.png"))).unwrap();
    }

    // (1) A database whose image im_01.png has keypoints of another program (as
    // COLMAP's feature extractor leaves them).
    let foreign = dir.path().join("foreign.db");
    {
        let mut db = Database::create(&foreign).unwrap();
        let mut w = db.writer(false).unwrap();
        for k in 0..3 {
            let camera_id = w
                .add_camera(&CameraRecord {
                    camera_id: 0,
                    model: CameraModel::SimpleRadial,
                    width: u64::from(W),
                    height: u64::from(H),
                    params: vec![307.2, 128.0, 96.0, 0.0],
                    prior_focal_length: false,
                })
                .unwrap();
            let (id, _) = w
                .add_image(&ImageRecord {
                    image_id: 0,
                    name: format!("im_{k:02}.png"),
                    camera_id,
                    priors: None,
                })
                .unwrap();
            if k == 1 {
                w.write_keypoints(
                    id,
                    &Keypoints::from_xy(&[[10.5, 20.5], [30.5, 40.5], [50.5, 60.5]]),
                )
                .unwrap();
            }
        }
        w.commit().unwrap();
    }
    let before = dump_tables(&foreign);
    let stderr = assert_exit(&run_match(&foreign, &images, &[]), 2);
    assert!(
        stderr.contains("im_01.png")
            && stderr.contains("did not write")
            && stderr.contains("--overwrite")
            && stderr.contains(foreign.to_str().unwrap()),
        "{stderr}"
    );
    assert_same_tables(&before, &dump_tables(&foreign), "refused run");
    // With --overwrite the user's choice is done.
    assert_exit(&run_match(&foreign, &images, &["--overwrite"]), 0);
    assert_eq!(image_names_with_keypoints(&foreign).len(), 3);

    // (2) A database tiepoint matched whose keypoints of im_02.png another program
    // changed since: refused too, naming that image only.
    let edited = dir.path().join("edited.db");
    assert_exit(&run_match(&edited, &images, &[]), 0);
    {
        let mut db = Database::open(&edited).unwrap();
        let id = db.image_by_name("im_02.png").unwrap().unwrap().image_id;
        let old = db.keypoints(id).unwrap().unwrap();
        let moved: Vec<[f32; 2]> = (0..old.rows())
            .map(|i| {
                let p = old.xy(i).unwrap();
                [p[0] + 0.25, p[1]]
            })
            .collect();
        let mut w = db.writer(true).unwrap();
        w.write_keypoints(id, &Keypoints::from_xy(&moved)).unwrap();
        w.commit().unwrap();
    }
    // A new image makes the rerun write.
    scene_crops(43, 4)[3]
        .save(images.join("im_03.png"))
        .unwrap();
    let before = dump_tables(&edited);
    let stderr = assert_exit(&run_match(&edited, &images, &[]), 2);
    assert!(
        stderr.contains("image im_02.png") && !stderr.contains("im_00.png"),
        "{stderr}"
    );
    assert_same_tables(&before, &dump_tables(&edited), "refused rerun");
    assert_integrity_ok(&edited);
}

/// `src` (any image file) converted to a CMYK JPEG at `dst` by Pillow (Debian's
/// python3-pil under /usr/bin/python3: the `image` crate writes no CMYK). `None` when
/// Pillow is missing outside CI.
fn cmyk_jpeg(src: &Path, dst: &Path) -> Option<()> {
    let script = "import sys\nfrom PIL import Image\n\
                  im = Image.open(sys.argv[1]).convert('CMYK')\n\
                  assert im.mode == 'CMYK'\n\
                  im.save(sys.argv[2], 'JPEG', quality=95)\n";
    match Command::new("/usr/bin/python3")
        .arg("-c")
        .arg(script)
        .arg(src)
        .arg(dst)
        .output()
    {
        Ok(out) if out.status.success() => Some(()),
        Ok(out) => {
            support::missing(
                &format!(
                    "Pillow under /usr/bin/python3 ({})",
                    String::from_utf8_lossy(&out.stderr).trim()
                ),
                "apt-get install -y python3-pil",
            );
            None
        }
        Err(e) => {
            support::missing(
                &format!("/usr/bin/python3 ({e})"),
                "apt-get install -y python3 python3-pil",
            );
            None
        }
    }
}

#[test]
fn cmyk_jpeg_is_decoded_like_its_rgb_twin() {
    // The `image` crate (zune-jpeg) converts a 4-component JPEG to RGB. Checked two
    // ways: its grey equals the RGB source's within JPEG loss (an inverted or
    // channel-swapped conversion would not), and `tiepoint match` matches it against
    // the same picture as PNG with the identity (median offset below 0.5 px).
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let crops = scene_crops(47, 2);
    crops[0].save(images.join("twin.png")).unwrap();
    crops[1].save(images.join("other.png")).unwrap();
    if cmyk_jpeg(&images.join("twin.png"), &images.join("cmyk.jpg")).is_none() {
        return;
    }
    let bytes = std::fs::read(images.join("cmyk.jpg")).unwrap();
    // SOF0 with 4 components: the file really is CMYK.
    let sof = bytes
        .windows(2)
        .position(|w| w == [0xFF, 0xC0])
        .expect("a baseline JPEG");
    assert_eq!(bytes[sof + 9], 4, "components of the JPEG");

    let decoded = image::open(images.join("cmyk.jpg"))
        .expect("the image crate decodes CMYK")
        .to_luma8();
    let source = image::DynamicImage::ImageRgb8(crops[0].clone()).to_luma8();
    let mean_diff = decoded
        .pixels()
        .zip(source.pixels())
        .map(|(a, b)| (f64::from(a[0]) - f64::from(b[0])).abs())
        .sum::<f64>()
        / f64::from(W * H);
    eprintln!("CMYK JPEG: mean |grey - source grey| = {mean_diff:.2} levels");
    assert!(
        mean_diff < 6.0,
        "CMYK decoded wrong: mean grey difference {mean_diff}"
    );

    let db = dir.path().join("db.db");
    let out = run_match(&db, &images, &[]);
    assert_exit(&out, 0);
    let dbr = Database::open_read_only(&db).unwrap();
    let id = |n: &str| dbr.image_by_name(n).unwrap().unwrap().image_id;
    let (twin, cmyk) = (id("twin.png"), id("cmyk.jpg"));
    let geo = dbr
        .all_two_view_geometries()
        .unwrap()
        .into_iter()
        .find(|(p, _)| *p == (twin.min(cmyk), twin.max(cmyk)))
        .expect("the twin pair is written")
        .1;
    let (ka, kb) = (
        dbr.keypoints(twin.min(cmyk)).unwrap().unwrap(),
        dbr.keypoints(twin.max(cmyk)).unwrap().unwrap(),
    );
    let mut offsets: Vec<f32> = geo
        .inlier_matches
        .iter()
        .map(|[i, j]| {
            let (a, b) = (ka.xy(*i as usize).unwrap(), kb.xy(*j as usize).unwrap());
            ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
        })
        .collect();
    offsets.sort_by(f32::total_cmp);
    let median = offsets
        .get(offsets.len() / 2)
        .copied()
        .unwrap_or(f32::INFINITY);
    eprintln!(
        "twin pair: {} inliers, median offset {median:.3} px",
        offsets.len()
    );
    assert!(offsets.len() >= 100, "{} inliers", offsets.len());
    assert!(median < 0.5, "median offset {median} px");
}
