//! Shared helpers of the `reliability_*` tests: database integrity checks (SQLite's
//! own and COLMAP's reader), a row-by-row dump of a COLMAP database for comparing two
//! runs, and locating `colmap` / `sqlite3`.
//!
//! `colmap` is Debian's COLMAP 3.8 and `sqlite3` Debian's CLI
//! (`apt-get install -y colmap sqlite3`). When one is missing the tests that need it
//! fail under `CI=true` and otherwise print a notice and skip that check.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use rusqlite::types::Value;
use rusqlite::{Connection, OpenFlags};

/// A program on PATH, or `None` (after a notice) when missing outside CI.
pub fn find_program(name: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|p| p.join(name))
            .find(|p| p.is_file())
    });
    match found {
        Some(p) => Some(p),
        None if std::env::var("CI").as_deref() == Ok("true") => {
            panic!("{name} is not installed (apt-get install -y {name}); CI=true requires it")
        }
        None => {
            eprintln!(
                "notice: {name} not found on PATH; skipping that check (set CI=true to fail)"
            );
            None
        }
    }
}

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
    let Some(colmap) = find_program("colmap") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.db");
    let merged = dir.path().join("merged.db");
    let run = |args: &[&str]| {
        let out = Command::new(&colmap)
            .args(args)
            .env("QT_QPA_PLATFORM", "offscreen")
            .output()
            .expect("running colmap");
        assert!(
            out.status.success(),
            "colmap {args:?}: {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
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
    for table in ["images", "keypoints", "two_view_geometries"] {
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
