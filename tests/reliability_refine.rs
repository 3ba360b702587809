//! `tiepoint refine` under bad input and interruption, on a seeded synthetic scene
//! (a COLMAP database and a perturbed model with gross outliers, as
//! `tests/refine_cli.rs` builds them):
//!
//! - bad input: a truncated `images.bin`, a `points3D.bin` of random bytes, a missing
//!   input folder, a database file that is not SQLite, an existing non-empty output
//!   folder without `--overwrite` → exit 2 with a message naming the file, no output
//!   folder made (or the existing one untouched), the input model unchanged.
//! - interruption: SIGKILL at several moments of a run; afterwards the output folder
//!   is absent or a complete model like an uninterrupted run's, the input model and
//!   the database are unchanged byte for byte, and a rerun (with `--overwrite` where a
//!   complete output exists) writes a model like the uninterrupted run's. "Like": the
//!   same images and cameras, every camera centre within 1e-6 of the scene's size,
//!   3D point counts within 1 % (the bundle adjustment sums in parallel, so runs
//!   may differ in the last bits, and a filtering threshold may then flip).
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use support::ba::{add_outliers, refine_command, refine_inputs};
use tiepoint::colmap::model::read_model;
use tiepoint::colmap::Reconstruction;
use tiepoint::synthetic::{Scene, SceneOptions};

fn scene(seed: u64, num_ground_images: usize, points: usize) -> Scene {
    let mut scene = Scene::generate(&SceneOptions {
        seed,
        pixel_noise_std: 0.3,
        points_per_building: points,
        num_ground_points: 2 * points,
        num_ground_images,
        ..SceneOptions::default()
    })
    .unwrap();
    add_outliers(&mut scene.reconstruction, 0.03, seed);
    scene
}

/// Database, image folder (empty files) and perturbed input model of `scene`.
fn inputs(dir: &Path, scene: &Scene) -> (PathBuf, PathBuf, PathBuf) {
    refine_inputs(dir, scene, scene)
}

fn refine_cmd(db: &Path, images: &Path, input: &Path, output: &Path) -> Command {
    let mut cmd = refine_command(db, images, input, output);
    // The image files are placeholders: these cases are about the model, the
    // database and interruption, not about patch track refinement.
    cmd.args(["--track_refinement", "none"]);
    cmd
}

/// Every file below `dir` (relative name, bytes), sorted.
fn tree_bytes(dir: &Path) -> Vec<(String, Vec<u8>)> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, Vec<u8>)>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// `got` is a complete model like `want` (see the module docs).
fn assert_like(got_dir: &Path, want: &Reconstruction, what: &str) {
    let got = read_model(got_dir).unwrap_or_else(|e| panic!("{what}: not a whole model: {e}"));
    assert_eq!(
        got.cameras.keys().collect::<Vec<_>>(),
        want.cameras.keys().collect::<Vec<_>>(),
        "{what}: cameras"
    );
    assert_eq!(got.images.len(), want.images.len(), "{what}: images");
    for (id, w) in &want.images {
        let g = got
            .images
            .get(id)
            .unwrap_or_else(|| panic!("{what}: image {id} missing"));
        assert_eq!(g.name, w.name, "{what}: image {id}");
        let (cg, cw) = (
            g.cam_from_world().camera_center_in_world(),
            w.cam_from_world().camera_center_in_world(),
        );
        assert!(
            (cg - cw).norm() < 1e-6 * (1.0 + cw.norm()),
            "{what}: image {id} centre moved {}",
            (cg - cw).norm()
        );
    }
    let (pg, pw) = (got.points3d.len() as f64, want.points3d.len() as f64);
    assert!(
        (pg - pw).abs() <= 0.01 * pw,
        "{what}: {pg} vs {pw} 3D points"
    );
}

fn assert_refused(out: &Output, expected: &str) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(
        stderr.contains(expected),
        "expected '{expected}' in: {stderr}"
    );
}

#[test]
fn bad_refine_inputs_are_named_and_nothing_is_written() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(51, 4, 120);
    let (db, images, sparse) = inputs(tmp.path(), &scene);
    let output = tmp.path().join("refined");
    let mut tried = Vec::new();

    // A truncated images.bin (copy of the model, cut in half).
    let cut = tmp.path().join("cut");
    std::fs::create_dir(&cut).unwrap();
    for (name, bytes) in tree_bytes(&sparse) {
        let bytes = if name == "images.bin" {
            bytes[..bytes.len() / 2].to_vec()
        } else {
            bytes
        };
        std::fs::write(cut.join(name), bytes).unwrap();
    }
    let before = tree_bytes(&cut);
    assert_refused(
        &refine_cmd(&db, &images, &cut, &output).output().unwrap(),
        "images.bin",
    );
    assert!(!output.exists());
    assert_eq!(tree_bytes(&cut), before);
    tried.push("truncated images.bin");

    // points3D.bin of random bytes.
    let noise = tmp.path().join("noise");
    std::fs::create_dir(&noise).unwrap();
    for (name, bytes) in tree_bytes(&sparse) {
        let bytes = if name == "points3D.bin" {
            let mut rng = tiepoint::util::rng::Rng::new(7);
            (0..bytes.len()).map(|_| rng.below(256) as u8).collect()
        } else {
            bytes
        };
        std::fs::write(noise.join(name), bytes).unwrap();
    }
    assert_refused(
        &refine_cmd(&db, &images, &noise, &output).output().unwrap(),
        "points3D.bin",
    );
    assert!(!output.exists());
    tried.push("random points3D.bin");

    // A missing input folder.
    let missing = tmp.path().join("no_such_model");
    assert_refused(
        &refine_cmd(&db, &images, &missing, &output)
            .output()
            .unwrap(),
        "no_such_model",
    );
    assert!(!output.exists());
    tried.push("missing input folder");

    // A database that is not SQLite.
    let junk_db = tmp.path().join("junk.db");
    std::fs::write(
        &junk_db,
        b"this is not an SQLite database, just text\n".repeat(50),
    )
    .unwrap();
    let junk_before = std::fs::read(&junk_db).unwrap();
    assert_refused(
        &refine_cmd(&junk_db, &images, &sparse, &output)
            .output()
            .unwrap(),
        "junk.db",
    );
    assert!(!output.exists());
    assert_eq!(std::fs::read(&junk_db).unwrap(), junk_before);
    tried.push("database not SQLite");

    // An output folder with other files, without --overwrite.
    std::fs::create_dir(&output).unwrap();
    std::fs::write(output.join("notes.txt"), b"mine").unwrap();
    assert_refused(
        &refine_cmd(&db, &images, &sparse, &output).output().unwrap(),
        "--overwrite",
    );
    assert_eq!(
        tree_bytes(&output),
        vec![("notes.txt".into(), b"mine".to_vec())]
    );
    tried.push("non-empty output folder");
    eprintln!("refused, nothing written: {tried:?}");
}

#[test]
fn killed_refine_leaves_no_partial_output_and_the_input_untouched() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = scene(52, 12, 600);
    let (db, images, sparse) = inputs(tmp.path(), &scene);
    let input_before = tree_bytes(&sparse);
    let db_before = std::fs::read(&db).unwrap();

    // The run's length: the shorter of two (the first also warms the file cache).
    let reference = tmp.path().join("reference");
    let mut full = Duration::MAX;
    for k in 0..2 {
        let dest = tmp.path().join(format!("timing_{k}"));
        let start = Instant::now();
        let out = refine_cmd(&db, &images, &sparse, &dest).output().unwrap();
        full = full.min(start.elapsed());
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        std::fs::rename(&dest, &reference)
            .or_else(|_| std::fs::remove_dir_all(&dest))
            .unwrap();
    }
    let want = read_model(&reference).unwrap();
    eprintln!("uninterrupted refine: {:.2} s", full.as_secs_f64());

    let mut states = Vec::new();
    for (k, fraction) in [0.05f64, 0.25, 0.5, 0.75, 0.95].into_iter().enumerate() {
        let output = tmp.path().join(format!("run_{k}"));
        let mut child = refine_cmd(&db, &images, &sparse, &output)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs_f64(full.as_secs_f64() * fraction));
        let finished = child.try_wait().unwrap().is_some();
        let _ = child.kill();
        let _ = child.wait();
        assert_eq!(tree_bytes(&sparse), input_before, "the input model changed");
        assert_eq!(
            std::fs::read(&db).unwrap(),
            db_before,
            "the database changed"
        );
        let state = if output.exists() {
            assert_like(
                &output,
                &want,
                &format!("killed at {fraction:.2}: the output folder"),
            );
            if finished {
                "finished before the kill"
            } else {
                "killed after the rename"
            }
        } else {
            "killed before writing: no output folder"
        };
        // Hidden temporary folders of a write cut short may stay beside the output;
        // they never carry the output's name.
        let leftovers: Vec<String> = std::fs::read_dir(tmp.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&format!(".run_{k}.")))
            .collect();
        states.push((fraction, state, leftovers.len()));
        let mut rerun = refine_cmd(&db, &images, &sparse, &output);
        if output.exists() {
            rerun.arg("--overwrite");
        }
        let out = rerun.output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_like(
            &output,
            &want,
            &format!("rerun after the kill at {fraction:.2}"),
        );
    }
    eprintln!("SIGKILL at fraction of the run, state found, hidden temp folders: {states:?}");
    assert_eq!(tree_bytes(&sparse), input_before);
}
