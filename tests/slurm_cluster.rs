//! Sharded matching on a real Slurm cluster: a single-node Slurm 22.05 (munged,
//! slurmctld, slurmd as root on localhost, `colmap_scripts/slurm/local_cluster.sh`)
//! runs `colmap_scripts/slurm/submit.sh`'s jobs on a small rendered scene:
//! 1. a 4-task match array, the merge after it and the map job (mapper and refine)
//!    after that: the database equals, row for row, one `tiepoint match` over the
//!    same images, and the mapper model and the refined model equal, byte for byte,
//!    the ones `pipeline.sh --from_database` builds from that single-run database
//!    with the map job's one thread;
//! 2. one array task cancelled (`scancel`) after its first pairs, which cancels the
//!    merge waiting on it; that task resubmitted alone (`submit.sh --tasks 2`) skips
//!    the pairs its store holds, naming each in its log, and the merge then writes
//!    the single run's database again.
//!
//! The cluster is stopped at the end, when the test fails too. Needs the weights,
//! `colmap`, Debian's `slurm-wlm` and `munge` and root (the CI rule of
//! `tests/support`; `colmap_scripts/setup.sh` installs the packages).
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use support::reliability::{assert_same_tables, dump_tables};
use support::{colmap, find_program, output_text, path_str, tiepoint_ok, weights};
use tiepoint::synthetic::export::write_rendered_scene;

const SLURM_DIR: &str = "colmap_scripts/slurm";
/// The match options of every run: the test's small images, one camera per folder.
const MATCH_OPTIONS: [&str; 3] = ["--max_image_size", "480", "--single_camera_per_folder"];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The running test cluster; stopped when dropped (a failing test included).
struct Cluster {
    state: PathBuf,
}

impl Cluster {
    fn command(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("TIEPOINT_SLURM_DIR", &self.state)
            .env("SLURM_CONF", self.state.join("slurm.conf"))
            .env("TIEPOINT", env!("CARGO_BIN_EXE_tiepoint"))
            .env("TIEPOINT_REPO", repo())
            .current_dir(repo());
        c
    }

    fn start(state: &Path) -> Cluster {
        let cluster = Cluster {
            state: state.to_path_buf(),
        };
        let out = cluster
            .command("bash")
            .arg(format!("{SLURM_DIR}/local_cluster.sh"))
            .arg("start")
            .output()
            .expect("running local_cluster.sh");
        assert!(
            out.status.success(),
            "local_cluster.sh start:\n{}",
            output_text(&out)
        );
        cluster
    }

    fn run(&self, program: &str, args: &[&str]) -> Output {
        self.command(program)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("running {program}: {e}"))
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let out = self.run("bash", &[&format!("{SLURM_DIR}/local_cluster.sh"), "stop"]);
        eprintln!("local_cluster.sh stop: {}", output_text(&out));
    }
}

/// Whether Slurm and munge are here (the CI rule when they are not).
fn slurm_available() -> bool {
    for program in [
        "sbatch",
        "slurmctld",
        "slurmd",
        "munged",
        "scancel",
        "squeue",
    ] {
        if find_program(program).is_none() {
            support::missing(
                program,
                "bash colmap_scripts/setup.sh installs slurm-wlm and munge",
            );
            return false;
        }
    }
    let uid = Command::new("id").arg("-u").output().expect("id -u");
    if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
        support::unavailable("the test cluster's slurmd runs as root, and this is not root");
        return false;
    }
    true
}

/// The job ids submit.sh printed (`array ID`, `merge ID`, `map ID`).
fn job_id(stdout: &str, label: &str) -> String {
    stdout
        .lines()
        .find_map(|l| l.strip_prefix(label).map(|id| id.trim().to_string()))
        .unwrap_or_else(|| panic!("no `{label}` id in submit.sh's output:\n{stdout}"))
}

fn submit(cluster: &Cluster, db: &Path, images: &Path, store: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        format!("{SLURM_DIR}/submit.sh"),
        "--shards".into(),
        "4".into(),
        "--database_path".into(),
        path_str(db).into(),
        "--image_path".into(),
        path_str(images).into(),
        "--shard_store".into(),
        path_str(store).into(),
        "--poll_seconds".into(),
        "1".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    args.push("--".into());
    args.extend(MATCH_OPTIONS.iter().map(|s| s.to_string()));
    let refs: Vec<&str> = args.iter().map(String::as_str).collect();
    cluster.run("bash", &refs)
}

fn pair_files(root: &Path) -> usize {
    std::fs::read_dir(root.join("pairs")).map_or(0, |d| {
        d.filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.path().extension().is_some_and(|x| x == "pair"))
        })
        .count()
    })
}

/// The model files of the largest model of `workspace/sparse` and of
/// `workspace/refined`, as pipeline.sh leaves them.
fn model_bytes(workspace: &Path) -> Vec<(String, Vec<u8>)> {
    let sparse = workspace.join("sparse");
    let largest = Command::new("bash")
        .arg(repo().join("colmap_scripts/largest_model.sh"))
        .arg(&sparse)
        .output()
        .expect("largest_model.sh");
    let largest = PathBuf::from(String::from_utf8_lossy(&largest.stdout).trim());
    let mut files = Vec::new();
    for (label, dir) in [("sparse", largest), ("refined", workspace.join("refined"))] {
        for name in ["cameras.bin", "images.bin", "points3D.bin"] {
            let path = dir.join(name);
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            files.push((format!("{label}/{name}"), bytes));
        }
    }
    files
}

#[test]
fn sharded_slurm_runs_equal_the_single_run() {
    if weights().is_none() || colmap().is_none() || !slurm_available() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    // 14 images (91 pairs) the mapper reconstructs; each shard runs long enough to be
    // cancelled midway.
    let scene_dir = dir.path().join("scene");
    write_rendered_scene(
        &scene_dir,
        &support::mappable_scene_options(),
        false,
        |_, _, _| {},
    )
    .expect("scene");
    let images = scene_dir.join("images");
    let single_db = dir.path().join("single.db");
    let mut args = vec![
        "match",
        "--database_path",
        path_str(&single_db),
        "--image_path",
        path_str(&images),
    ];
    args.extend(MATCH_OPTIONS);
    tiepoint_ok(&args);
    let single = dump_tables(&single_db);

    let cluster = Cluster::start(&dir.path().join("slurm"));

    // 1. The array, the merge and the map job.
    let db = dir.path().join("sharded.db");
    let store = dir.path().join("shards");
    let map_ws = dir.path().join("sharded-map");
    let out = submit(
        &cluster,
        &db,
        &images,
        &store,
        &[
            "--workspace_path",
            path_str(&map_ws),
            "--wait",
            "--timeout",
            "900",
        ],
    );
    assert!(out.status.success(), "submit.sh:\n{}", output_text(&out));
    assert_same_tables(&single, &dump_tables(&db), "Slurm shards vs single run");
    for (table, rows) in &single {
        println!(
            "{table}: {} rows, equal in the Slurm run's database",
            rows.len()
        );
    }

    // The single run's database through the same mapping, with the map job's one
    // thread (mapper and refine).
    let single_ws = dir.path().join("single-map");
    let out = Command::new("bash")
        .arg(repo().join("colmap_scripts/pipeline.sh"))
        .args(["--from_database", path_str(&single_db)])
        .arg(&images)
        .arg(&single_ws)
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .env("MAPPER_ARGS", "--Mapper.num_threads 1")
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("pipeline.sh");
    assert!(
        out.status.code().is_some_and(|c| c <= 1),
        "pipeline.sh:\n{}",
        output_text(&out)
    );
    let (a, b) = (model_bytes(&single_ws), model_bytes(&map_ws));
    for ((name, x), (_, y)) in a.iter().zip(&b) {
        assert!(
            x == y,
            "{name} differs between the single run and the Slurm run"
        );
        println!(
            "{name}: {} bytes, equal in the Slurm run's map job",
            x.len()
        );
    }

    // 2. Task 2 of a new array cancelled after its first pairs.
    let db2 = dir.path().join("resumed.db");
    let store2 = dir.path().join("shards2");
    let out = submit(&cluster, &db2, &images, &store2, &["--no_map"]);
    assert!(out.status.success(), "submit.sh:\n{}", output_text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let (array, merge) = (job_id(&stdout, "array"), job_id(&stdout, "merge"));
    let shard2 = store2.join("shard-2-of-4");
    let started = Instant::now();
    while pair_files(&shard2) == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "task 2 wrote no pair in 600 s"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = cluster.run("scancel", &[&format!("{array}_2")]);
    assert!(out.status.success(), "scancel:\n{}", output_text(&out));
    // Wait until neither the task nor the merge waiting on it is queued any more.
    let started = Instant::now();
    loop {
        let out = cluster.run(
            "squeue",
            &[
                "--noheader",
                "--format",
                "%i %T",
                "--jobs",
                &format!("{array},{merge}"),
            ],
        );
        let queued = String::from_utf8_lossy(&out.stdout).into_owned();
        let left: Vec<&str> = queued
            .lines()
            .filter(|l| {
                l.starts_with(&format!("{array}_2 ")) || l.starts_with(&format!("{merge} "))
            })
            .collect();
        if left.is_empty() {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "still queued 600 s after scancel: {left:?}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    assert!(!db2.exists(), "the merge ran although task 2 was cancelled");
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shard2.join("shard.json")).unwrap()).unwrap();
    let planned = manifest["pairs"].as_array().unwrap().len();
    let kept = pair_files(&shard2);
    assert!(
        kept < planned,
        "task 2 finished all {planned} pairs before it was cancelled"
    );

    // Task 2 resubmitted alone, then the merge.
    let log_dir = dir.path().join("resubmit-logs");
    let out = submit(
        &cluster,
        &db2,
        &images,
        &store2,
        &[
            "--tasks",
            "2",
            "--no_map",
            "--log_dir",
            path_str(&log_dir),
            "--wait",
            "--timeout",
            "900",
        ],
    );
    assert!(
        out.status.success(),
        "submit.sh --tasks 2:\n{}",
        output_text(&out)
    );
    let array = job_id(&String::from_utf8_lossy(&out.stdout), "array");
    let log_path = log_dir.join(format!("match-{array}_2.out"));
    let log = std::fs::read_to_string(&log_path)
        .unwrap_or_else(|e| panic!("{}: {e}", log_path.display()));
    let skipped = log
        .lines()
        .filter(|l| l.starts_with("already in the shard store:"))
        .count();
    assert_eq!(skipped, kept, "the rerun's log:\n{log}");
    assert_eq!(pair_files(&shard2), planned);
    println!("task 2 cancelled after {kept} of its {planned} pairs; its rerun skipped {skipped}");
    assert_same_tables(
        &single,
        &dump_tables(&db2),
        "resubmitted shard vs single run",
    );
    drop(cluster);
}
