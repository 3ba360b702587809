//! `colmap_scripts/throughput_bench.sh`: help, usage errors, and the refusals that keep
//! earlier results: a scene rendered with other arguments, and a method whose folder
//! exists (both left as they were). The full run renders the large city and takes
//! hours on 2 cores; it is not part of the default tests.
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("colmap_scripts/throughput_bench.sh")
}

fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o: Output = Command::new("bash")
        .arg(script())
        .args(args)
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .output()
        .unwrap();
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn help_and_usage_errors() {
    let (code, out, _) = run(&["--help"]);
    assert_eq!(code, Some(0));
    assert!(
        out.contains("Usage: colmap_scripts/throughput_bench.sh [options] WORKSPACE"),
        "{out}"
    );
    assert!(out.contains("--vocab_tree F"), "{out}");

    let (code, _, _) = run(&[]);
    assert_eq!(code, Some(2));
    let (code, _, err) = run(&["--no_such_option", "ws"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("unknown option --no_such_option"), "{err}");
    let (code, _, err) = run(&["a", "b"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("one WORKSPACE only"), "{err}");
}

#[test]
fn earlier_results_are_never_overwritten() {
    if support::colmap().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let ws = dir.path().join("ws");
    let missing_tree = dir.path().join("no_tree.bin");
    let (code, _, err) = run(&[
        "--vocab_tree",
        missing_tree.to_str().unwrap(),
        ws.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2));
    assert!(err.contains("no_tree.bin does not exist"), "{err}");
    assert!(!ws.exists(), "a failed check created the workspace");

    // A scene folder made with other arguments is refused, and left alone.
    std::fs::create_dir_all(ws.join("scene/images")).unwrap();
    std::fs::write(ws.join("scene.args"), "--scene city --seed 7\n").unwrap();
    std::fs::write(ws.join("scene/images/keep.png"), b"not touched").unwrap();
    let (code, _, err) = run(&["--seed", "0", ws.to_str().unwrap()]);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("was rendered with other arguments (--scene city --seed 7)"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(ws.join("scene/images/keep.png")).unwrap(),
        b"not touched"
    );

    // The same arguments reuse the scene; an existing method folder is refused before
    // anything runs in it.
    std::fs::write(ws.join("scene.args"), "--scene city_large --seed 0\n").unwrap();
    std::fs::create_dir_all(ws.join("sift_exhaustive")).unwrap();
    std::fs::write(ws.join("sift_exhaustive/database.db"), b"earlier").unwrap();
    let (code, out, err) = run(&[ws.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{out}\n{err}");
    assert!(out.contains("scene: reusing"), "{out}");
    assert!(
        err.contains("sift_exhaustive exists; remove it to rerun sift_exhaustive"),
        "{err}"
    );
    assert_eq!(
        std::fs::read(ws.join("sift_exhaustive/database.db")).unwrap(),
        b"earlier"
    );
    assert!(!ws.join("tiepoint").exists());
}
