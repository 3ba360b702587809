//! Shared helpers of the `reliability_*` and `gpu_*` tests: database integrity checks
//! (SQLite's own and COLMAP's reader), a row-by-row dump of a COLMAP database for
//! comparing two runs, peak memory of a child, and seeded overlapping test images.
//!
//! Locating `colmap` / `sqlite3` and the CI rule are the parent module's: when one is
//! missing the tests that need it fail under `CI=true` and otherwise print a notice
//! and skip that check.

use std::path::Path;
use std::process::Command;

use image::{ImageBuffer, Rgb, RgbImage};
use rusqlite::types::Value;
use rusqlite::{Connection, OpenFlags};
use tiepoint::util::rng::Rng;

/// Size of the images of [`scene_crops`].
pub const W: u32 = 256;
pub const H: u32 = 192;

use super::{colmap, find_program, run_colmap};

/// `PRAGMA integrity_check` through the `sqlite3` CLI (an SQLite that is not the one
/// tiepoint links) and through rusqlite; both must say `ok`.
pub fn assert_integrity_ok(db: &Path) {
    let conn = Connection::open_with_flags(db, OpenFlags::SQLITE_OPEN_READ_ONLY)
        .unwrap_or_else(|e| panic!("{}: cannot open: {e}", db.display()));
    let result: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(result, "ok", "{}: integrity_check", db.display());
    drop(conn);
    if let Some(sqlite3) = find_program("sqlite3") {
        let out = Command::new(sqlite3)
            .arg(db)
            .arg("PRAGMA integrity_check")
            .output()
            .expect("running sqlite3");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && stdout.trim() == "ok",
            "{}: sqlite3 integrity_check: {stdout} {}",
            db.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// COLMAP 3.8 reads every table of `db` (cameras, images, keypoints, descriptors,
/// matches, two-view geometries) when it merges it with an empty database; the
/// inputs are not modified. Fails when COLMAP cannot load it.
pub fn assert_colmap_reads(db: &Path) {
    let Some(colmap) = colmap() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.db");
    let merged = dir.path().join("merged.db");
    let run = |args: &[&str]| {
        run_colmap(&colmap, args);
    };
    let s = |p: &Path| p.to_str().unwrap().to_string();
    run(&["database_creator", "--database_path", &s(&empty)]);
    run(&[
        "database_merger",
        "--database_path1",
        &s(db),
        "--database_path2",
        &s(&empty),
        "--merged_database_path",
        &s(&merged),
    ]);
    // The merged copy holds what COLMAP read: as many images and pairs.
    let count = |p: &Path, table: &str| -> i64 {
        let c = Connection::open_with_flags(p, OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap();
        c.query_row(&format!("SELECT COUNT(*) FROM {table}"), [], |r| r.get(0))
            .unwrap()
    };
    // `database_merger` copies no geometry without inliers (a pair verification or
    // the view-graph check rejected), so those rows are not counted.
    for table in ["images", "keypoints", "two_view_geometries WHERE rows > 0"] {
        assert_eq!(
            count(db, table),
            count(&merged, table),
            "COLMAP did not read every {table} row of {}",
            db.display()
        );
    }
}

/// Every row of the six COLMAP 3.8 tables, ordered by key, as SQLite values.
pub type TableDump = Vec<(String, Vec<Vec<Value>>)>;

pub fn dump_tables(db: &Path) -> TableDump {
    let conn = Connection::open_with_flags(db, OpenFlags::SQLITE_OPEN_READ_ONLY).unwrap();
    let tables = [
        ("cameras", "camera_id"),
        ("images", "image_id"),
        ("keypoints", "image_id"),
        ("descriptors", "image_id"),
        ("matches", "pair_id"),
        ("two_view_geometries", "pair_id"),
    ];
    tables
        .iter()
        .map(|(table, key)| {
            let mut stmt = conn
                .prepare(&format!("SELECT * FROM {table} ORDER BY {key}"))
                .unwrap();
            let n = stmt.column_count();
            let rows = stmt
                .query_map([], |r| (0..n).map(|i| r.get::<_, Value>(i)).collect())
                .unwrap()
                .collect::<Result<Vec<Vec<Value>>, _>>()
                .unwrap();
            (table.to_string(), rows)
        })
        .collect()
}

/// Asserts two dumps are equal, naming the first table and row that differ.
pub fn assert_same_tables(a: &TableDump, b: &TableDump, what: &str) {
    for ((ta, ra), (_, rb)) in a.iter().zip(b) {
        assert_eq!(
            ra.len(),
            rb.len(),
            "{what}: table {ta} has {} vs {} rows",
            ra.len(),
            rb.len()
        );
        for (i, (x, y)) in ra.iter().zip(rb).enumerate() {
            assert!(x == y, "{what}: table {ta}, row {i} differs");
        }
    }
}

/// Peak resident set size (VmHWM) of a process, in KiB, from /proc.
pub fn vm_hwm_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
}

/// A seeded smooth grey texture (sum of random Gaussian blobs and stripes).
pub fn texture(seed: u64, width: u32, height: u32) -> Vec<f32> {
    let mut rng = Rng::new(seed);
    let mut v = vec![0.0f32; (width * height) as usize];
    let blobs: Vec<(f64, f64, f64, f64)> = (0..(width * height / 900).max(40))
        .map(|_| {
            (
                rng.range(0.0, width as f64),
                rng.range(0.0, height as f64),
                rng.range(3.0, 14.0),
                rng.range(-1.0, 1.0),
            )
        })
        .collect();
    for &(cx, cy, s, a) in &blobs {
        let r = (3.0 * s) as i64;
        for y in (cy as i64 - r).max(0)..(cy as i64 + r).min(height as i64) {
            for x in (cx as i64 - r).max(0)..(cx as i64 + r).min(width as i64) {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                v[(y as u32 * width + x as u32) as usize] +=
                    (a * (-d2 / (2.0 * s * s)).exp()) as f32;
            }
        }
    }
    v
}

/// `count` overlapping W×H crops of one scene texture, as RGB images.
pub fn scene_crops(seed: u64, count: usize) -> Vec<RgbImage> {
    let (sw, sh) = (W * 3, H * 2);
    let tex = texture(seed, sw, sh);
    let mut rng = Rng::new(seed ^ 0x5eed);
    (0..count)
        .map(|_| {
            let ox = rng.below(u64::from(sw - W)) as u32;
            let oy = rng.below(u64::from(sh - H)) as u32;
            ImageBuffer::from_fn(W, H, |x, y| {
                let t = tex[((y + oy) * sw + x + ox) as usize];
                let g = (128.0 + 90.0 * t).clamp(0.0, 255.0) as u8;
                Rgb([g, g.saturating_add(10), g.saturating_sub(10)])
            })
        })
        .collect()
}

pub fn jpeg_bytes(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}
