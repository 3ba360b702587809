//! `tiepoint prune_pairs` on the synthetic database with exact matches (five camera
//! models, distortion included): the ground truth model keeps every exact pair, a pair
//! whose matches are shuffled is dropped, re-verification (`--reverify_max_error`)
//! gives a contradicted or missing pair its exact raw matches back, and nothing the
//! user had is changed.
mod support;

use std::path::{Path, PathBuf};
use std::process::Output;

use rusqlite::Connection;
use support::{output_text, path_str, tiepoint, tiepoint_ok};

fn synth(dir: &Path) {
    tiepoint_ok(&["synth", "--output_path", path_str(dir), "--database_only"]);
}

/// A temporary folder with the exact synthetic scene: (folder, database, GT model).
fn scene() -> (tempfile::TempDir, PathBuf, PathBuf) {
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = dir.path().join("scene");
    synth(&scene);
    (dir, scene.join("database.db"), scene.join("gt"))
}

/// `tiepoint prune_pairs` of `db` against `model` into `out`, plus `extra` arguments.
fn prune(db: &Path, model: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "prune_pairs",
        "--database_path",
        path_str(db),
        "--input_path",
        path_str(model),
        "--output_path",
        path_str(out),
    ];
    args.extend_from_slice(extra);
    tiepoint(&args)
}

fn assert_unchanged(db: &Path, before: &[u8]) {
    assert_eq!(std::fs::read(db).expect("read db"), before, "input changed");
}

fn geometry_rows(db: &Path) -> Vec<(i64, i64)> {
    let conn = Connection::open(db).expect("open");
    let mut stmt = conn
        .prepare("SELECT pair_id, rows FROM two_view_geometries ORDER BY pair_id")
        .expect("prepare");
    stmt.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .expect("query")
        .map(|r| r.expect("row"))
        .collect()
}

/// The pair with most verified matches: (pair_id, rows).
fn largest_pair(db: &Path) -> (i64, i64) {
    Connection::open(db)
        .expect("open")
        .query_row(
            "SELECT pair_id, rows FROM two_view_geometries ORDER BY rows DESC LIMIT 1",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .expect("largest pair")
}

/// Rotates the image-2 keypoints of `pair_id`'s rows in `table` (`matches` or
/// `two_view_geometries`) by 7 places: the same keypoints, each matched to another
/// one's partner.
fn shuffle(db: &Path, table: &str, pair_id: i64) {
    let conn = Connection::open(db).expect("open");
    let (n, data): (i64, Vec<u8>) = conn
        .query_row(
            &format!("SELECT rows, data FROM {table} WHERE pair_id = ?1"),
            [pair_id],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .expect("pair");
    let m: Vec<u32> = data
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let n = n as usize;
    let mut shuffled = Vec::with_capacity(m.len());
    for i in 0..n {
        shuffled.push(m[2 * i]);
        shuffled.push(m[2 * ((i + 7) % n) + 1]);
    }
    let blob: Vec<u8> = shuffled.iter().flat_map(|v| v.to_le_bytes()).collect();
    conn.execute(
        &format!("UPDATE {table} SET data = ?1 WHERE pair_id = ?2"),
        rusqlite::params![blob, pair_id],
    )
    .expect("update");
}

/// `(rows, config, data)` of `pair_id` in `table` of `db`, if there is a row.
fn pair_row(db: &Path, table: &str, pair_id: i64) -> Option<(i64, Option<i64>, Vec<u8>)> {
    let conn = Connection::open(db).expect("open");
    let config = if table == "matches" { "NULL" } else { "config" };
    conn.query_row(
        &format!("SELECT rows, {config}, data FROM {table} WHERE pair_id = ?1"),
        [pair_id],
        |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
    )
    .ok()
}

#[test]
fn the_ground_truth_model_keeps_every_exact_pair() {
    let (dir, db, gt) = scene();
    let before = std::fs::read(&db).expect("read db");
    let out = dir.path().join("pruned.db");
    let output = prune(&db, &gt, &out, &[]);
    let text = output_text(&output);
    assert!(output.status.success(), "{text}");
    let rows = geometry_rows(&db);
    let checked = rows.iter().filter(|(_, n)| *n > 0).count();
    assert!(checked > 100, "{checked} pairs with matches");
    assert!(
        text.contains(&format!("{checked} pairs checked, 0 dropped")),
        "{text}"
    );
    assert_eq!(geometry_rows(&out), rows);
    assert_unchanged(&db, &before);
}

#[test]
fn a_pair_with_shuffled_matches_is_dropped_and_only_that_one() {
    let (dir, db, gt) = scene();
    // The pair with most matches gets its image-2 keypoints rotated by 7 places: the
    // same keypoints, each matched to another one's partner.
    let (pair_id, n) = largest_pair(&db);
    shuffle(&db, "two_view_geometries", pair_id);
    assert!(n > 50, "largest pair has {n} matches");
    let before = std::fs::read(&db).expect("read db");
    let out = dir.path().join("pruned.db");
    let output = prune(&db, &gt, &out, &[]);
    let text = output_text(&output);
    assert!(output.status.success(), "{text}");
    assert!(text.contains(", 1 dropped"), "{text}");
    let kept = geometry_rows(&out);
    let all = geometry_rows(&db);
    assert_eq!(kept.len() + 1, all.len());
    assert!(kept.iter().all(|(p, _)| *p != pair_id), "pair still there");
    assert!(all.iter().any(|(p, _)| *p == pair_id));
    // The raw matches of the dropped pair stay.
    let conn = Connection::open(&out).expect("open");
    let raw: i64 = conn
        .query_row(
            "SELECT COUNT(*) FROM matches WHERE pair_id = ?1",
            [pair_id],
            |r| r.get(0),
        )
        .expect("count");
    assert_eq!(raw, 1);
    assert_unchanged(&db, &before);
}

#[test]
fn an_existing_output_is_refused_and_the_input_is_never_the_output() {
    let (dir, db, gt) = scene();
    let out = dir.path().join("pruned.db");
    std::fs::write(&out, b"mine").expect("write");
    let refused = prune(&db, &gt, &out, &[]);
    assert_eq!(refused.status.code(), Some(2));
    assert!(
        output_text(&refused).contains("--overwrite"),
        "{}",
        output_text(&refused)
    );
    assert_eq!(std::fs::read(&out).expect("read"), b"mine");

    let before = std::fs::read(&db).expect("read db");
    let same = prune(&db, &gt, &db, &["--overwrite"]);
    assert_eq!(same.status.code(), Some(2));
    assert!(
        output_text(&same).contains("is the input database"),
        "{}",
        output_text(&same)
    );
    assert_unchanged(&db, &before);

    let missing = prune(
        &db,
        &dir.path().join("no_model"),
        &dir.path().join("other.db"),
        &[],
    );
    assert_eq!(missing.status.code(), Some(2));
    assert!(output_text(&missing).contains("no_model"));

    let replaced = prune(&db, &gt, &out, &["--overwrite"]);
    assert!(replaced.status.success(), "{}", output_text(&replaced));
    assert_eq!(geometry_rows(&out), geometry_rows(&db));
}

#[test]
fn reverification_gives_a_contradicted_or_missing_pair_its_raw_matches_on_the_model() {
    let (dir, db, gt) = scene();
    let pairs = geometry_rows(&db);
    // Three pairs: the largest one's verified matches shuffled (its raw matches are
    // exact), the second's row deleted, and the third's verified and raw matches both
    // shuffled (no raw match is on the model's epipolar lines).
    let mut by_size = pairs.clone();
    by_size.sort_by_key(|(_, n)| -n);
    let (shuffled, deleted, hopeless) = (by_size[0].0, by_size[1].0, by_size[2].0);
    assert_eq!(shuffled, largest_pair(&db).0);
    shuffle(&db, "two_view_geometries", shuffled);
    Connection::open(&db)
        .expect("open")
        .execute(
            "DELETE FROM two_view_geometries WHERE pair_id = ?1",
            [deleted],
        )
        .expect("delete");
    shuffle(&db, "two_view_geometries", hopeless);
    shuffle(&db, "matches", hopeless);
    let before = std::fs::read(&db).expect("read db");
    let out = dir.path().join("reverified.db");
    let output = prune(&db, &gt, &out, &["--reverify_max_error", "2"]);
    let text = output_text(&output);
    assert!(output.status.success(), "{text}");
    assert!(text.contains(", 2 dropped"), "{text}");
    assert!(
        text.contains(", 2 re-verified (raw matches within 2 px)"),
        "{text}"
    );
    for pair in [shuffled, deleted] {
        let (rows, config, data) = pair_row(&out, "two_view_geometries", pair).expect("row");
        let (raw_rows, _, raw_data) = pair_row(&db, "matches", pair).expect("raw");
        // Every exact raw match lies on the GT epipolar lines: all come back, as a
        // calibrated geometry.
        assert_eq!((rows, data), (raw_rows, raw_data), "pair {pair}");
        assert_eq!(config, Some(2), "pair {pair}");
    }
    assert!(pair_row(&out, "two_view_geometries", hopeless).is_none());
    // Every other pair is as it was.
    let others = |rows: Vec<(i64, i64)>| -> Vec<(i64, i64)> {
        rows.into_iter()
            .filter(|(p, _)| ![shuffled, deleted, hopeless].contains(p))
            .collect()
    };
    assert_eq!(others(geometry_rows(&out)), others(pairs));
    assert_unchanged(&db, &before);

    let bad = prune(
        &db,
        &gt,
        &dir.path().join("bad.db"),
        &["--reverify_max_error", "0"],
    );
    assert_eq!(bad.status.code(), Some(2));
    assert!(output_text(&bad).contains("--reverify_max_error"));
    assert!(!dir.path().join("bad.db").exists());
}
