//! Sharded matching without a batch system (`tiepoint match --shard K/N` in a loop,
//! then `tiepoint merge_shards`): the merged database equals, row for row, the one a
//! single `tiepoint match` over the same images writes; shards never create or write
//! the database; a pair lost from a shard (a killed task) is named by the merge,
//! which writes nothing under `--require_complete` (exit 2) and the rest otherwise
//! (exit 1); rerunning that shard skips, and names, the pairs its store holds and
//! computes only the lost one, after which the merge is again equal to the single run.
//!
//! Needs the weights (the CI rule of `tests/support`).
mod support;

use std::path::{Path, PathBuf};

use support::reliability::{assert_same_tables, dump_tables};
use support::{output_text, path_str, tiepoint, tiepoint_ok, weights};

/// A small rendered aerial-ground scene (8 images, 28 exhaustive pairs).
fn scene(dir: &Path) -> PathBuf {
    support::small_city_scene(dir, [320, 240], 4, 4)
}

/// The options every run of the test gives (the shards, the merge and the single run
/// alike): small images so the test stays short, one camera per folder as the demo.
const MATCH_OPTIONS: [&str; 3] = ["--max_image_size", "320", "--single_camera_per_folder"];

fn match_args<'a>(db: &'a Path, images: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "--database_path",
        path_str(db),
        "--image_path",
        path_str(images),
    ];
    args.extend(MATCH_OPTIONS);
    args.extend(extra);
    args
}

fn run_shard(db: &Path, images: &Path, store: &Path, k: usize) -> String {
    let shard = format!("{k}/4");
    let mut args = vec!["match"];
    args.extend(match_args(
        db,
        images,
        &["--shard", &shard, "--shard_store", path_str(store)],
    ));
    tiepoint_ok(&args)
}

fn merge(db: &Path, images: &Path, store: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["merge_shards"];
    let mut rest = vec!["--shard_store", path_str(store)];
    rest.extend(extra);
    args.extend(match_args(db, images, &rest));
    tiepoint(&args)
}

/// The pair files of one shard's store.
fn pair_files(shard_root: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(shard_root.join("pairs"))
        .expect("shard pairs folder")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "pair"))
        .collect();
    files.sort();
    files
}

#[test]
fn four_shards_merge_into_the_single_run_database() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let images = scene(dir.path());

    let single_db = dir.path().join("single.db");
    let mut args = vec!["match"];
    args.extend(match_args(&single_db, &images, &[]));
    tiepoint_ok(&args);

    let db = dir.path().join("sharded.db");
    let store = dir.path().join("shards");
    let mut in_shards = 0;
    for k in 0..4 {
        let log = run_shard(&db, &images, &store, k);
        assert!(!db.exists(), "shard {k} created the database:\n{log}");
        let root = store.join(format!("shard-{k}-of-4"));
        let manifest: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(root.join("shard.json")).unwrap())
                .unwrap();
        assert_eq!(manifest["pairs_total"], 28);
        let n = manifest["pairs"].as_array().unwrap().len();
        assert!(n > 0, "shard {k} has no pair");
        assert_eq!(pair_files(&root).len(), n, "shard {k}");
        in_shards += n;
    }
    assert_eq!(in_shards, 28, "every pair in exactly one shard");

    let out = merge(&db, &images, &store, &["--require_complete"]);
    assert!(out.status.success(), "merge:\n{}", output_text(&out));
    let single = dump_tables(&single_db);
    assert_same_tables(&single, &dump_tables(&db), "merged vs single run");

    // A shard killed before its last pair: that pair's file is not there.
    let root = store.join("shard-2-of-4");
    let lost = pair_files(&root).pop().expect("shard 2 has pairs");
    let lost_info = lost.with_extension("json");
    let record: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&lost_info).unwrap()).unwrap();
    let lost_pair = format!(
        "{} {}",
        record["image1"].as_str().unwrap(),
        record["image2"].as_str().unwrap()
    );
    std::fs::remove_file(&lost).unwrap();
    std::fs::remove_file(&lost_info).unwrap();

    let db2 = dir.path().join("incomplete.db");
    let out = merge(&db2, &images, &store, &["--require_complete"]);
    let log = output_text(&out);
    assert_eq!(out.status.code(), Some(2), "{log}");
    assert!(log.contains(&format!("missing pair {lost_pair}")), "{log}");
    assert!(
        !db2.exists(),
        "--require_complete wrote the database:\n{log}"
    );

    let out = merge(&db2, &images, &store, &[]);
    let log = output_text(&out);
    assert_eq!(out.status.code(), Some(1), "{log}");
    assert!(log.contains(&format!("missing pair {lost_pair}")), "{log}");
    let partial = dump_tables(&db2);
    let matches_rows = |d: &support::reliability::TableDump| {
        d.iter().find(|(t, _)| t == "matches").unwrap().1.len()
    };
    assert_eq!(matches_rows(&partial), matches_rows(&single) - 1);

    // The shard's rerun names what it skips and computes only the lost pair.
    let log = run_shard(&db, &images, &store, 2);
    let skipped = log
        .lines()
        .filter(|l| l.starts_with("already in the shard store:"))
        .count();
    assert_eq!(skipped, pair_files(&root).len() - 1, "{log}");
    assert!(
        !log.contains(&format!("already in the shard store: {lost_pair}")),
        "{log}"
    );
    let db3 = dir.path().join("resumed.db");
    let out = merge(&db3, &images, &store, &["--require_complete"]);
    assert!(out.status.success(), "merge:\n{}", output_text(&out));
    assert_same_tables(&single, &dump_tables(&db3), "resumed merge vs single run");
}

#[test]
fn merge_refuses_stores_of_other_settings() {
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let images = scene(dir.path());
    let db = dir.path().join("db.db");
    let store = dir.path().join("shards");
    let mut args = vec!["match"];
    args.extend(match_args(
        &db,
        &images,
        &[
            "--shard",
            "0/2",
            "--shard_store",
            path_str(&store),
            "--pairs",
            "sequential:1",
        ],
    ));
    tiepoint_ok(&args);
    // The merge is given another --max_image_size than the shard.
    let out = tiepoint(&[
        "merge_shards",
        "--database_path",
        path_str(&db),
        "--image_path",
        path_str(&images),
        "--single_camera_per_folder",
        "--pairs",
        "sequential:1",
        "--max_image_size",
        "256",
        "--shard_store",
        path_str(&store),
    ]);
    let log = output_text(&out);
    assert_eq!(out.status.code(), Some(2), "{log}");
    assert!(log.contains("shard-0-of-2"), "{log}");
    assert!(log.contains("other settings"), "{log}");
    assert!(!db.exists(), "{log}");
}
