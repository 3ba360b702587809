//! Concurrent use of one COLMAP database: threads with their own connections and
//! separate processes writing at once, a writer that holds the lock longer than the
//! other's busy timeout, a reader during writes, and a writer process killed with
//! SIGKILL mid-batch. The database must never be corrupt (`PRAGMA integrity_check`
//! through rusqlite and the `sqlite3` CLI, and COLMAP 3.8 reading every table), a
//! second writer either waits and succeeds or fails with an error naming the file and
//! the lock, and only whole batches are ever visible.
//!
//! The process cases run this test binary itself as the second program: the ignored
//! test `child_writer` is its entry point (selected with `--ignored --exact`), told
//! what to write by environment variables.
//!
//! Needs `colmap` and `sqlite3` (`apt-get install -y colmap sqlite3`); without them
//! the checks through them fail under `CI=true`, else are skipped with a notice.
mod support;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use support::reliability::{assert_colmap_reads, assert_integrity_ok};
use tiepoint::colmap::database::{
    CameraRecord, Database, DatabaseError, ImageRecord, Keypoints, OpenOptions, TwoViewConfig,
    TwoViewGeometry,
};
use tiepoint::colmap::CameraModel;

const NUM_IMAGES: u32 = 24;
const KEYPOINTS_PER_IMAGE: u32 = 64;
const BATCH: usize = 5;

/// A database with one camera, `NUM_IMAGES` images and their keypoints.
fn seeded_database(dir: &Path) -> PathBuf {
    let path = dir.join("database.db");
    let mut db = Database::create(&path).unwrap();
    let mut w = db.writer(false).unwrap();
    let camera_id = w
        .add_camera(&CameraRecord {
            camera_id: 0,
            model: CameraModel::SimplePinhole,
            width: 256,
            height: 192,
            params: vec![300.0, 128.0, 96.0],
            prior_focal_length: false,
        })
        .unwrap();
    for i in 1..=NUM_IMAGES {
        let (id, _) = w
            .add_image(&ImageRecord {
                image_id: 0,
                name: format!("image_{i:03}.png"),
                camera_id,
                priors: None,
            })
            .unwrap();
        let points: Vec<[f32; 2]> = (0..KEYPOINTS_PER_IMAGE)
            .map(|k| [0.5 + k as f32, 0.5 + (k * i) as f32 % 192.0])
            .collect();
        w.write_keypoints(id, &Keypoints::from_xy(&points)).unwrap();
    }
    w.commit().unwrap();
    path
}

/// All pairs, split into `parts` disjoint shares.
fn pair_share(part: usize, parts: usize) -> Vec<(u32, u32)> {
    let mut pairs = Vec::new();
    for a in 1..=NUM_IMAGES {
        for b in a + 1..=NUM_IMAGES {
            pairs.push((a, b));
        }
    }
    pairs
        .into_iter()
        .enumerate()
        .filter(|(k, _)| k % parts == part)
        .map(|(_, p)| p)
        .collect()
}

/// The matches written for a pair: a deterministic function of its ids.
fn pair_matches(a: u32, b: u32) -> Vec<[u32; 2]> {
    let n = 15 + (a * 7 + b * 3) % 30;
    (0..n)
        .map(|k| [k % KEYPOINTS_PER_IMAGE, (k * 5 + a) % KEYPOINTS_PER_IMAGE])
        .collect()
}

/// Writes each pair's matches and geometry, `BATCH` pairs per transaction, pausing
/// `pause` inside each transaction (so that writers really overlap).
fn write_pairs(path: &Path, pairs: &[(u32, u32)], pause: Duration, options: &OpenOptions) {
    let mut db = Database::open_with(path, options).unwrap();
    let mut w = db.writer(false).unwrap();
    for (k, &(a, b)) in pairs.iter().enumerate() {
        let m = pair_matches(a, b);
        w.write_matches(a, b, &m).unwrap();
        w.write_two_view_geometry(
            a,
            b,
            &TwoViewGeometry::from_inliers(TwoViewConfig::Calibrated, m),
        )
        .unwrap();
        if (k + 1) % BATCH == 0 {
            std::thread::sleep(pause);
            w.commit_batch().unwrap();
        }
    }
    w.commit().unwrap();
}

/// Every pair in the database is complete (matches and geometry, exactly the data
/// written) and belongs to `expected`; returns how many there are.
fn check_pairs(path: &Path, expected: &[(u32, u32)]) -> usize {
    let db = Database::open_read_only(path).unwrap();
    let matches = db.all_matches().unwrap();
    let geometries = db.all_two_view_geometries().unwrap();
    assert_eq!(
        matches.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
        geometries.iter().map(|(p, _)| *p).collect::<Vec<_>>(),
        "a pair has matches without geometry or the reverse"
    );
    for ((pair, m), (_, g)) in matches.iter().zip(&geometries) {
        assert!(expected.contains(pair), "unexpected pair {pair:?}");
        let want = pair_matches(pair.0, pair.1);
        assert_eq!(m, &want, "pair {pair:?}: matches");
        assert_eq!(g.inlier_matches, want, "pair {pair:?}: inliers");
    }
    assert_eq!(db.images().unwrap().len(), NUM_IMAGES as usize);
    matches.len()
}

#[test]
fn two_connections_in_threads_both_finish() {
    let dir = tempfile::tempdir().unwrap();
    let path = seeded_database(dir.path());
    let barrier = Arc::new(Barrier::new(2));
    let handles: Vec<_> = (0..2)
        .map(|part| {
            let path = path.clone();
            let barrier = barrier.clone();
            std::thread::spawn(move || {
                barrier.wait();
                write_pairs(
                    &path,
                    &pair_share(part, 2),
                    Duration::from_millis(3),
                    &OpenOptions::default(),
                );
            })
        })
        .collect();
    for h in handles {
        h.join().expect("a writer thread failed");
    }
    let all: Vec<_> = pair_share(0, 1);
    assert_eq!(check_pairs(&path, &all), all.len());
    assert_integrity_ok(&path);
    assert_colmap_reads(&path);
}

#[test]
fn second_writer_past_its_busy_timeout_fails_naming_the_lock() {
    let dir = tempfile::tempdir().unwrap();
    let path = seeded_database(dir.path());
    let before = check_pairs(&path, &[]);
    assert_eq!(before, 0);

    let mut first = Database::open(&path).unwrap();
    let mut w = first.writer(false).unwrap();
    w.write_matches(1, 2, &pair_matches(1, 2)).unwrap();

    let timeout = Duration::from_millis(300);
    let mut second = Database::open_with(
        &path,
        &OpenOptions {
            busy_timeout: timeout,
        },
    )
    .unwrap();
    let start = Instant::now();
    let err = second.writer(false).expect_err("the lock is held");
    let waited = start.elapsed();
    assert!(matches!(err, DatabaseError::Locked { .. }), "{err}");
    let message = err.to_string();
    assert!(message.contains(path.to_str().unwrap()), "{message}");
    assert!(message.contains("locked"), "{message}");
    assert!(
        waited >= timeout,
        "gave up after {waited:?}, before its busy timeout"
    );
    // The message says how long it really waited (regression: it used to print the
    // busy timeout as the wait, also when SQLite reported the lock at once).
    let reported: f64 = message
        .split("gave up after ")
        .nth(1)
        .and_then(|rest| rest.split(" s").next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no measured wait in: {message}"));
    assert!(
        reported >= 0.25 && reported <= waited.as_secs_f64() + 0.05,
        "reported {reported} s, measured {waited:?}: {message}"
    );
    assert!(message.contains("busy timeout 0.3 s"), "{message}");

    // Reads are not blocked by the writer (WAL) and do not see its open batch.
    assert!(second.matches(1, 2).unwrap().is_none());

    w.commit().unwrap();
    // Once the first is done, the second writes normally.
    let mut w2 = second.writer(false).unwrap();
    w2.write_matches(1, 3, &pair_matches(1, 3)).unwrap();
    w2.commit().unwrap();
    assert!(second.matches(1, 2).unwrap().is_some());
    assert!(first.matches(1, 3).unwrap().is_some());
    assert_integrity_ok(&path);
}

#[test]
fn second_writer_within_its_busy_timeout_waits_and_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let path = seeded_database(dir.path());
    let hold = Duration::from_millis(400);
    let p = path.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let holder = std::thread::spawn(move || {
        let mut db = Database::open(&p).unwrap();
        let mut w = db.writer(false).unwrap();
        w.write_matches(1, 2, &pair_matches(1, 2)).unwrap();
        tx.send(()).unwrap();
        std::thread::sleep(hold);
        w.commit().unwrap();
    });
    rx.recv().unwrap();
    let start = Instant::now();
    let mut db = Database::open_with(
        &path,
        &OpenOptions {
            busy_timeout: Duration::from_secs(10),
        },
    )
    .unwrap();
    let mut w = db.writer(false).unwrap();
    let waited = start.elapsed();
    // The holder's pair is visible to the writer that waited for it.
    assert!(w.database().matches(1, 2).unwrap().is_some());
    w.write_matches(2, 3, &pair_matches(2, 3)).unwrap();
    w.commit().unwrap();
    holder.join().unwrap();
    assert!(waited >= hold / 2, "did not wait: {waited:?}");
    assert_integrity_ok(&path);
}

#[test]
fn reader_during_writes_sees_only_whole_batches() {
    let dir = tempfile::tempdir().unwrap();
    let path = seeded_database(dir.path());
    let pairs = pair_share(0, 1);
    let p = path.clone();
    let writer = {
        let pairs = pairs.clone();
        std::thread::spawn(move || {
            write_pairs(
                &p,
                &pairs,
                Duration::from_millis(2),
                &OpenOptions::default(),
            )
        })
    };
    let db = Database::open_read_only(&path).unwrap();
    let mut seen = Vec::new();
    while !writer.is_finished() {
        let m = db.all_matches().unwrap();
        let g = db.all_two_view_geometries().unwrap();
        // A batch commits matches and geometries together; reads in between see
        // whole batches only (the last one may be shorter when the run ends).
        assert!(
            m.len() % BATCH == 0 || m.len() == pairs.len(),
            "{} matches rows",
            m.len()
        );
        assert!(
            g.len() % BATCH == 0 || g.len() == pairs.len(),
            "{} geometry rows",
            g.len()
        );
        seen.push(m.len());
        std::thread::sleep(Duration::from_millis(1));
    }
    writer.join().unwrap();
    assert_eq!(check_pairs(&path, &pairs), pairs.len());
    assert!(seen.len() > 1, "the reader never ran during the writes");
}

// ---------------------------------------------------------------- processes

/// Entry point of the child processes (see the module docs).
#[test]
#[ignore = "entry point of the child writer processes, run by the tests below"]
fn child_writer() {
    let path = PathBuf::from(std::env::var("RELIAB_DB").expect("RELIAB_DB"));
    let part: usize = std::env::var("RELIAB_PART").unwrap().parse().unwrap();
    let parts: usize = std::env::var("RELIAB_PARTS").unwrap().parse().unwrap();
    let pause_ms: u64 = std::env::var("RELIAB_PAUSE_MS").unwrap().parse().unwrap();
    write_pairs(
        &path,
        &pair_share(part, parts),
        Duration::from_millis(pause_ms),
        &OpenOptions::default(),
    );
}

fn spawn_child(path: &Path, part: usize, parts: usize, pause_ms: u64) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--ignored",
            "--exact",
            "child_writer",
            "--test-threads",
            "1",
        ])
        .env("RELIAB_DB", path)
        .env("RELIAB_PART", part.to_string())
        .env("RELIAB_PARTS", parts.to_string())
        .env("RELIAB_PAUSE_MS", pause_ms.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

#[test]
fn two_processes_write_the_same_database() {
    let dir = tempfile::tempdir().unwrap();
    let path = seeded_database(dir.path());
    let children: Vec<_> = (0..2).map(|part| spawn_child(&path, part, 2, 3)).collect();
    for child in children {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "a writer process failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let all = pair_share(0, 1);
    assert_eq!(check_pairs(&path, &all), all.len());
    assert_integrity_ok(&path);
    assert_colmap_reads(&path);
}

#[test]
fn writer_killed_mid_batch_leaves_whole_batches_and_no_stale_lock() {
    let all = pair_share(0, 1);
    let mut counts = Vec::new();
    for kill_after_ms in [30u64, 120, 350] {
        let dir = tempfile::tempdir().unwrap();
        let path = seeded_database(dir.path());
        let mut child = spawn_child(&path, 0, 1, 15);
        std::thread::sleep(Duration::from_millis(kill_after_ms));
        child.kill().unwrap(); // SIGKILL
        let status = child.wait().unwrap();
        assert!(!status.success(), "the writer finished before being killed");

        assert_integrity_ok(&path);
        let n = check_pairs(&path, &all);
        assert_eq!(
            n % BATCH,
            0,
            "killed after {kill_after_ms} ms: {n} pairs, not whole batches"
        );
        assert!(n < all.len());
        counts.push(n);

        // No stale lock: a new writer starts at once and completes the rest.
        let options = OpenOptions {
            busy_timeout: Duration::from_millis(200),
        };
        write_pairs(&path, &all, Duration::ZERO, &options);
        assert_eq!(check_pairs(&path, &all), all.len());
        assert_integrity_ok(&path);
        if kill_after_ms == 350 {
            assert_colmap_reads(&path);
        }
    }
    eprintln!("pairs committed before SIGKILL at 30/120/350 ms: {counts:?}");
    assert!(
        counts.iter().any(|&n| n > 0),
        "no kill landed after a commit: {counts:?}"
    );
}

#[test]
fn regression_concurrent_open_or_create_races_on_table_creation() {
    // Found by two `tiepoint match` runs started together on a new database: the
    // second saw the file the first had just claimed, still without tables, tried to
    // create them too and failed with "table cameras already exists".
    let mut locked = 0;
    for round in 0..20 {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("new.db");
        let barrier = Arc::new(Barrier::new(4));
        let handles: Vec<_> = (0..4)
            .map(|_| {
                let path = path.clone();
                let barrier = barrier.clone();
                std::thread::spawn(move || {
                    barrier.wait();
                    Database::open_or_create(&path)
                        .map(|_| ())
                        .map_err(|e| e.to_string())
                })
            })
            .collect();
        // Each opener succeeds, or (when SQLite refuses to wait during the switch to
        // WAL of a brand-new file) stops with the lock error naming the file; never
        // "table already exists" or "already exists".
        let mut ok = 0;
        for h in handles {
            match h.join().unwrap() {
                Ok(()) => ok += 1,
                Err(e) => assert!(
                    e.contains("is locked") && e.contains(path.to_str().unwrap()),
                    "round {round}: {e}"
                ),
            }
        }
        assert!(ok >= 1, "round {round}: no opener succeeded");
        locked += 4 - ok;
        assert_integrity_ok(&path);
        let db = Database::open(&path).unwrap();
        assert!(db.images().unwrap().is_empty());
    }
    eprintln!("openers stopped by the lock over 20 rounds of 4: {locked}");
}

#[test]
fn regression_lock_message_reports_the_wait_not_the_timeout() {
    // A lock SQLite reports at once (no busy handler: a snapshot conflict in WAL mode,
    // a deadlock in rollback mode) waited nothing; the message used to say "waited
    // 10s" regardless.
    let err = DatabaseError::Locked {
        path: PathBuf::from("/data/project.db"),
        waited: Some(Duration::from_millis(3)),
        busy_timeout: Duration::from_secs(10),
    };
    let message = err.to_string();
    assert!(
        message.contains("gave up after 0.0 s, busy timeout 10.0 s"),
        "{message}"
    );
    // Where the wait was not measured, only the timeout is named, never as a wait.
    let err = DatabaseError::Locked {
        path: PathBuf::from("/data/project.db"),
        waited: None,
        busy_timeout: Duration::from_secs(10),
    };
    let message = err.to_string();
    assert!(message.contains("(busy timeout 10.0 s)"), "{message}");
    assert!(
        !message.contains("waited") && !message.contains("gave up"),
        "{message}"
    );
}
