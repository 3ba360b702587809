//! `tiepoint prune_pairs` on the synthetic database with exact matches (five camera
//! models, distortion included): the ground truth model keeps every exact pair, a pair
//! whose matches are shuffled is dropped, and nothing the user had is changed.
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
    let (pair_id, n) = {
        let conn = Connection::open(&db).expect("open");
        let (pair_id, n, data): (i64, i64, Vec<u8>) = conn
            .query_row(
                "SELECT pair_id, rows, data FROM two_view_geometries ORDER BY rows DESC LIMIT 1",
                [],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .expect("largest pair");
        let m: Vec<u32> = data
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let n_us = n as usize;
        let mut shuffled = Vec::with_capacity(m.len());
        for i in 0..n_us {
            shuffled.push(m[2 * i]);
            shuffled.push(m[2 * ((i + 7) % n_us) + 1]);
        }
        let blob: Vec<u8> = shuffled.iter().flat_map(|v| v.to_le_bytes()).collect();
        conn.execute(
            "UPDATE two_view_geometries SET data = ?1 WHERE pair_id = ?2",
            rusqlite::params![blob, pair_id],
        )
        .expect("update");
        (pair_id, n)
    };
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
