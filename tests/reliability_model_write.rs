//! Interrupted model writes: `tiepoint model_convert` (new output folder) and the
//! library's `write_model` with overwrite (run in a child process: this test binary
//! itself, entry point the ignored test `child_overwrite`) are killed with SIGKILL at
//! several moments while writing a large text model. The destination must always be
//! either absent / the previous model, or the complete new model — never a partial
//! one — and a rerun must succeed despite any hidden temporary sibling left behind.
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use support::model::synthetic_model;
use support::path_str;
use tiepoint::colmap::camera_models::ALL_MODELS;
use tiepoint::colmap::model::{read_model, write_model, ModelFormat};
use tiepoint::colmap::Reconstruction;

/// Large enough that writing it as text takes a noticeable time.
fn big_model() -> Reconstruction {
    synthetic_model(4, &ALL_MODELS[..2], 40, 12000, 0.3)
}

fn same_model(a: &Reconstruction, b: &Reconstruction) -> bool {
    a.cameras.len() == b.cameras.len()
        && a.images.len() == b.images.len()
        && a.points3d.len() == b.points3d.len()
        && a.images
            .values()
            .zip(b.images.values())
            .all(|(x, y)| x.name == y.name && x.points2d.len() == y.points2d.len())
        && a.points3d
            .values()
            .zip(b.points3d.values())
            .all(|(x, y)| x.track == y.track)
}

/// What the destination holds: `None` when absent, else the model read from it
/// (panics on a partial one: that is the failure this test looks for).
fn destination_state(dest: &Path) -> Option<Reconstruction> {
    if !dest.exists() {
        return None;
    }
    Some(read_model(dest).unwrap_or_else(|e| panic!("partial model at {}: {e}", dest.display())))
}

#[test]
fn model_convert_killed_mid_write_leaves_no_partial_output() {
    let root = tempfile::tempdir().unwrap();
    let input = root.path().join("input");
    let rec = big_model();
    write_model(&rec, &input, ModelFormat::Binary, false).unwrap();
    let out_dir = root.path().join("converted");

    // How long an uninterrupted conversion takes, to place the kills inside it.
    let run = |dest: &Path| {
        Command::new(env!("CARGO_BIN_EXE_tiepoint"))
            .args([
                "model_convert",
                "--input_path",
                path_str(&input),
                "--output_path",
            ])
            .arg(dest)
            .args(["--output_type", "TXT"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let start = Instant::now();
    let status = run(&root.path().join("timing")).wait().unwrap();
    assert!(status.success());
    let full = start.elapsed();
    eprintln!("an uninterrupted conversion takes {full:?}");

    let mut outcomes = Vec::new();
    for fraction in [0.1, 0.3, 0.5, 0.7, 0.9] {
        let mut child = run(&out_dir);
        std::thread::sleep(full.mul_f64(fraction));
        let _ = child.kill();
        let _ = child.wait();
        let state = destination_state(&out_dir);
        if let Some(written) = &state {
            assert!(same_model(written, &rec), "a complete but different model");
        }
        outcomes.push((fraction, state.is_some()));
        // Nothing but hidden temporaries may be left beside it.
        for entry in std::fs::read_dir(root.path()).unwrap() {
            let name = entry.unwrap().file_name().to_string_lossy().into_owned();
            assert!(
                ["input", "timing", "converted"].contains(&name.as_str())
                    || name.starts_with(".converted.tmp-"),
                "unexpected entry {name}"
            );
        }
        // A rerun into a fresh name always succeeds; then clear for the next kill.
        if state.is_some() {
            std::fs::remove_dir_all(&out_dir).unwrap();
        }
    }
    eprintln!("killed at fraction of the write time → complete output present: {outcomes:?}");
    let status = run(&out_dir).wait().unwrap();
    assert!(status.success(), "a rerun after the kills failed");
    assert!(same_model(&destination_state(&out_dir).unwrap(), &rec));
}

/// Entry point of the child process (see the module docs).
#[test]
#[ignore = "entry point of the child process of write_model_with_overwrite_killed_keeps_old_or_new"]
fn child_overwrite() {
    let dest = PathBuf::from(std::env::var("RELIAB_DEST").expect("RELIAB_DEST"));
    write_model(&big_model(), &dest, ModelFormat::Text, true).unwrap();
}

#[test]
fn write_model_with_overwrite_killed_keeps_old_or_new() {
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("model");
    let old = synthetic_model(1, &ALL_MODELS[..1], 3, 20, 0.3);
    let new = big_model();
    let spawn = || {
        Command::new(std::env::current_exe().unwrap())
            .args([
                "--ignored",
                "--exact",
                "child_overwrite",
                "--test-threads",
                "1",
            ])
            .env("RELIAB_DEST", &dest)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    write_model(&old, &dest, ModelFormat::Text, false).unwrap();
    let start = Instant::now();
    assert!(spawn().wait().unwrap().success());
    let full = start.elapsed();
    assert!(same_model(&read_model(&dest).unwrap(), &new));

    let mut outcomes = Vec::new();
    for fraction in [0.2, 0.5, 0.8, 0.95] {
        if dest.exists() {
            std::fs::remove_dir_all(&dest).unwrap();
        }
        write_model(&old, &dest, ModelFormat::Text, false).unwrap();
        let mut child = spawn();
        std::thread::sleep(full.mul_f64(fraction));
        let _ = child.kill();
        let _ = child.wait();
        let state = match destination_state(&dest) {
            Some(m) if same_model(&m, &old) => "old",
            Some(m) if same_model(&m, &new) => "new",
            Some(_) => panic!("a complete model that is neither old nor new"),
            None => {
                // Killed between the two renames: the old model is intact in the
                // hidden `.model.old-*` sibling (documented in util::fs).
                let kept = std::fs::read_dir(root.path())
                    .unwrap()
                    .filter_map(|e| e.ok())
                    .find(|e| e.file_name().to_string_lossy().starts_with(".model.old-"))
                    .expect("destination gone and no old copy kept");
                assert!(same_model(
                    &read_model(&kept.path().join("previous")).unwrap(),
                    &old
                ));
                "old kept aside"
            }
        };
        outcomes.push((fraction, state));
    }
    eprintln!("overwrite killed at fraction of the write time → destination holds: {outcomes:?}");
}
