//! `tiepoint demo`.
//!
//! - `demo_refuses_a_non_empty_workspace`: quick, in the default suite; nothing in the
//!   workspace is touched.
//! - `demo_full_run` (opt-in: `TIEPOINT_DEMO_TEST=1`, about 10 minutes on 2 cores):
//!   the whole demo on the default scene; checks the report, the pictures and that
//!   tiepoint's refined model holds every aerial and ground image. Needs `colmap` and
//!   the XFeat weights.
//! - `tiepoint_side_runs_the_readme_pipeline_on_a_small_scene`: the demo's tiepoint
//!   steps ([`tiepoint::demo::workflow`]) on a small rendered scene (12 aerial
//!   images at 480x360, 20° from nadir, and 2 street-level ones: COLMAP 3.8's mapper
//!   keeps no model of fewer than 10 images; about 2 minutes on 2 cores): `match
//!   --single_camera_per_folder` with the extra match arguments, one mapper pass with
//!   `pipeline.sh`'s options, `refine` of the largest model. Needs `colmap` and the
//!   weights (the CI rule of `tests/support`).
mod support;

use std::path::Path;
use std::process::Command;

use tiepoint::colmap::database::Database;
use tiepoint::colmap::model::read_model;
use tiepoint::demo::evaluate::Truth;
use tiepoint::demo::workflow::{
    create_method_dir, run_refine, run_tiepoint, Tools, Workspace, PIPELINE_MAPPER_OPTIONS,
};
use tiepoint::synthetic::export::write_rendered_scene;

#[test]
fn demo_refuses_a_non_empty_workspace() {
    let dir = tempfile::tempdir().expect("temp dir");
    let ws = dir.path().join("ws");
    std::fs::create_dir(&ws).expect("mkdir");
    std::fs::write(ws.join("notes.txt"), "mine").expect("write");
    // Also with extra match arguments after `--`, which parse as the demo's.
    for extra in [&[][..], &["--", "--tracks", "grid:4"][..]] {
        let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
            .args(["demo", "--workspace_path"])
            .arg(&ws)
            .args(extra)
            .output()
            .expect("spawning tiepoint");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains("--overwrite"), "{extra:?}: {stderr}");
    }
    let entries: Vec<_> = std::fs::read_dir(&ws).expect("read").collect();
    assert_eq!(
        entries.len(),
        1,
        "the demo wrote into a workspace it refused"
    );
    assert_eq!(std::fs::read(ws.join("notes.txt")).expect("read"), b"mine");
}

#[test]
fn demo_full_run() {
    if std::env::var("TIEPOINT_DEMO_TEST").as_deref() != Ok("1") {
        eprintln!("notice: the full demo runs only with TIEPOINT_DEMO_TEST=1 (about 10 minutes)");
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let ws = dir.path().join("ws");
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(["demo", "--workspace_path"])
        .arg(&ws)
        .output()
        .expect("spawning tiepoint");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    for step in ["[1/5]", "[2/5]", "[3/5]", "[4/5]", "[5/5]"] {
        assert!(
            stderr.contains(step),
            "progress line {step} missing:\n{stderr}"
        );
    }
    let report = std::fs::read_to_string(ws.join("report.md")).expect("report.md");
    assert!(
        report.contains("| metric | COLMAP SIFT | tiepoint (mapper) | tiepoint (refined) |"),
        "{report}"
    );
    // The report states the README's pipeline as run.
    assert!(report.contains("## Commands"), "{report}");
    assert!(report.contains(" match --database_path "), "{report}");
    assert!(report.contains("--single_camera_per_folder"), "{report}");
    assert!(!report.contains("prune_pairs"), "{report}");
    for png in ["matches.png", "cameras_top.png"] {
        let img = image::open(ws.join(png)).unwrap_or_else(|e| panic!("{png}: {e}"));
        assert!(
            img.width() >= 600 && img.height() >= 600,
            "{png} is {}x{}",
            img.width(),
            img.height()
        );
    }
    // Every image in tiepoint's refined model (one model).
    let model =
        tiepoint::colmap::model::read_model(&ws.join("tiepoint/refined")).expect("refined model");
    let gt = tiepoint::colmap::model::read_model(&ws.join("scene/gt")).expect("gt");
    assert_eq!(model.images.len(), gt.images.len(), "{stdout}");
}

/// The model folder under `sparse` with the most images (ties: the lowest index),
/// found here by reading every model.
fn largest(sparse: &Path) -> Option<std::path::PathBuf> {
    let mut best: Option<(usize, u32, std::path::PathBuf)> = None;
    for entry in std::fs::read_dir(sparse).ok()? {
        let path = entry.ok()?.path();
        let Some(index) = path
            .file_name()
            .and_then(|n| n.to_str()?.parse::<u32>().ok())
        else {
            continue;
        };
        let n = read_model(&path).ok()?.images.len();
        let better = match &best {
            None => true,
            Some((bn, bi, _)) => n > *bn || (n == *bn && index < *bi),
        };
        if better {
            best = Some((n, index, path));
        }
    }
    best.map(|(_, _, p)| p)
}

/// Largest camera position error (scene metres) of a right image: the line
/// `colmap_scripts/demo_seeds.sh` draws between an imprecise and a wrongly placed image,
/// some twenty times a right model's median on the demo scene.
const WRONG_POSITION_M: f64 = 1.0;

/// Largest rotation error (degrees) of a right image: a wrongly placed image of the
/// demo scene is off by tens of degrees, a right one by under one.
const WRONG_ROTATION_DEG: f64 = 5.0;

/// The README pipeline on a small rendered scene with repeated facades, judged on the
/// camera poses. `TIEPOINT_TEST_MATCH_ARGS` replaces the match arguments (default
/// `--tracks connect`), e.g. `--tracks connect --view_graph none` to see the test
/// without the view-graph check.
#[test]
fn tiepoint_side_runs_the_readme_pipeline_on_a_small_scene() {
    if support::weights().is_none() {
        return;
    }
    let Some(colmap) = support::colmap() else {
        return;
    };
    let match_args: Vec<String> = std::env::var("TIEPOINT_TEST_MATCH_ARGS")
        .unwrap_or_else(|_| "--tracks connect".into())
        .split_whitespace()
        .map(String::from)
        .collect();
    let dir = tempfile::tempdir().expect("temp dir");
    let ws = Workspace::new(&dir.path().join("ws"));
    let options = support::mappable_scene_options();
    let scene = write_rendered_scene(&ws.scene, &options, false, |_, _, _| {}).expect("scene");
    let truth = Truth::read(&ws).expect("truth");
    create_method_dir(&ws.tiepoint).expect("mkdir");
    let tools = Tools {
        colmap,
        tiepoint: env!("CARGO_BIN_EXE_tiepoint").into(),
        weights: None,
        match_args: match_args.clone(),
        progress: |line| eprintln!("{line}"),
    };
    let tp = run_tiepoint(&ws, &tools, &truth);
    if tp.mapper.failure.is_some() {
        let log = std::fs::read_to_string(&ws.tiepoint_log).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(30).collect();
        eprintln!("{}", tail.into_iter().rev().collect::<Vec<_>>().join("\n"));
    }
    let refined = run_refine(&ws, &tools, &tp, &truth);
    assert!(tp.mapper.failure.is_none(), "{:?}", tp.mapper.failure);

    // Poses, not counts: every image of the refined model near its ground-truth pose
    // after the similarity alignment (fewer images would be acceptable, a wrong one not).
    let evaluated = refined
        .evaluated
        .as_ref()
        .unwrap_or_else(|| panic!("no refined model: {:?}", refined.failure));
    let wrong: Vec<String> = evaluated
        .report
        .images
        .iter()
        .filter(|e| {
            e.position_error > WRONG_POSITION_M || e.rotation_error_deg > WRONG_ROTATION_DEG
        })
        .map(|e| {
            format!(
                "{} {:.2} m {:.1} deg",
                e.name, e.position_error, e.rotation_error_deg
            )
        })
        .collect();
    assert!(
        wrong.is_empty(),
        "{} of {} registered images wrongly placed: {wrong:?}",
        wrong.len(),
        evaluated.report.images.len()
    );
    assert!(evaluated.report.images.len() >= 3);

    // One camera per folder: the aerial images share one, the street-level another.
    let db = Database::open_read_only(&ws.tiepoint_db).expect("database");
    assert_eq!(db.cameras().expect("cameras").len(), 2);
    let images = db.images().expect("images");
    assert_eq!(images.len(), scene.cameras.len());
    for im in &images {
        let aerial = scene
            .cameras
            .iter()
            .find(|c| c.name == im.name)
            .expect("name")
            .aerial;
        let same_folder = images
            .iter()
            .filter(|o| o.name.starts_with("aerial/") == aerial);
        for other in same_folder {
            assert_eq!(
                im.camera_id, other.camera_id,
                "{} and {}",
                im.name, other.name
            );
        }
    }

    // The commands: match with the extra arguments, one mapper pass with the
    // script's options, refine of the largest model.
    let commands = &refined.commands;
    assert_eq!(commands.len(), 3, "{commands:#?}");
    assert!(commands[0].contains(" match "), "{}", commands[0]);
    assert!(
        commands[0].ends_with(&format!(
            "--single_camera_per_folder {}",
            match_args.join(" ")
        )),
        "{}",
        commands[0]
    );
    assert!(commands[1].contains(" mapper "), "{}", commands[1]);
    for (option, value) in PIPELINE_MAPPER_OPTIONS {
        assert!(
            commands[1].contains(&format!("{option} {value}")),
            "{}",
            commands[1]
        );
    }
    let model = largest(&ws.tiepoint.join("sparse")).expect("the mapper built a model");
    assert!(
        commands[2].contains(&format!("--input_path {} ", model.display())),
        "{} does not refine {}",
        commands[2],
        model.display()
    );
    assert_eq!(
        evaluated.report.statistics.num_registered_images,
        read_model(&model).expect("model").images.len()
    );
}
