//! `tiepoint demo`.
//!
//! - `demo_refuses_a_non_empty_workspace`: quick, in the default suite; nothing in the
//!   workspace is touched.
//! - `demo_full_run` (opt-in: `TIEPOINT_DEMO_TEST=1`, about 10 minutes on 2 cores):
//!   the whole demo on the default scene; checks the report, the pictures and that
//!   tiepoint's refined model holds every aerial and ground image. Needs `colmap` and
//!   the XFeat weights.
use std::process::Command;

#[test]
fn demo_refuses_a_non_empty_workspace() {
    let dir = tempfile::tempdir().expect("temp dir");
    let ws = dir.path().join("ws");
    std::fs::create_dir(&ws).expect("mkdir");
    std::fs::write(ws.join("notes.txt"), "mine").expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(["demo", "--workspace_path"])
        .arg(&ws)
        .output()
        .expect("spawning tiepoint");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("--overwrite"), "{stderr}");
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
