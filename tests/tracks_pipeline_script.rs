//! `colmap_scripts/pipeline.sh` and `colmap_scripts/strecha_table.sh`: help, usage
//! errors (an unknown `--mapper`, a missing `--from_database` included), and the
//! refusal to touch an existing workspace (the database is left byte for byte as it
//! was); `colmap_scripts/largest_model.sh`, which chooses the model pipeline.sh
//! refines, on mapper output folders written by hand; `colmap_scripts/demo_seeds.sh`'s
//! row for a finished demo workspace written by hand. The full runs need real data and take minutes; they are not part of the
//! default tests (run the scripts themselves; `pycolmap_mappers` runs `pipeline.sh
//! --mapper pycolmap` on a small rendered scene).
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use support::model::synthetic_model;
use tiepoint::colmap::model::{write_model, ModelFormat};
use tiepoint::colmap::CameraModel;

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("colmap_scripts")
        .join(name)
}

fn run(name: &str, args: &[&Path]) -> Output {
    Command::new("bash")
        .arg(script(name))
        .args(args)
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .output()
        .unwrap()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn pipeline_help_and_usage_errors() {
    let o = run("pipeline.sh", &[Path::new("--help")]);
    let (out, _) = text(&o);
    assert_eq!(o.status.code(), Some(0));
    assert!(
        out.contains(
            "Usage: colmap_scripts/pipeline.sh [--mapper colmap|pycolmap|pycolmap-global] IMAGES WORKSPACE"
        ),
        "{out}"
    );
    assert!(out.contains("tri_ignore_two_view_tracks"), "{out}");

    let o = run("pipeline.sh", &[]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("usage"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_images");
    let o = run("pipeline.sh", &[&missing, &dir.path().join("ws")]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("does not exist"), "{err}");
    assert!(
        !dir.path().join("ws").exists(),
        "a failed start created the workspace"
    );

    // A mapper that does not exist, or none named, is refused before anything runs.
    let images = dir.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for args in [
        vec![
            Path::new("--mapper"),
            Path::new("glomap"),
            &images,
            &dir.path().join("ws"),
        ],
        vec![&images, &dir.path().join("ws"), Path::new("--mapper")],
    ] {
        let o = run("pipeline.sh", &args);
        let (_, err) = text(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("colmap, pycolmap or pycolmap-global"), "{err}");
        assert!(
            !dir.path().join("ws").exists(),
            "{args:?} created the workspace"
        );
    }

    // --from_database: a missing database is named; match args are refused with it.
    let no_db = dir.path().join("no_such.db");
    let o = run(
        "pipeline.sh",
        &[
            Path::new("--from_database"),
            &no_db,
            &images,
            &dir.path().join("ws"),
        ],
    );
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("{} does not exist", no_db.display())),
        "{err}"
    );
    let db = dir.path().join("tiepoint.db");
    std::fs::write(&db, b"a database").unwrap();
    let o = run(
        "pipeline.sh",
        &[
            Path::new("--from_database"),
            &db,
            &images,
            &dir.path().join("ws"),
            Path::new("--"),
            Path::new("--single_camera"),
        ],
    );
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("nothing is matched"), "{err}");
    assert!(!dir.path().join("ws").exists());
    assert_eq!(std::fs::read(&db).unwrap(), b"a database");
}

#[test]
fn pipeline_refuses_an_existing_database() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    let workspace = dir.path().join("ws");
    std::fs::create_dir_all(&images).unwrap();
    std::fs::create_dir_all(&workspace).unwrap();
    let database = workspace.join("database.db");
    std::fs::write(&database, b"user data, not to be touched").unwrap();
    let o = run("pipeline.sh", &[&images, &workspace]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{out}{err}");
    assert!(err.contains("already exists"), "{err}");
    assert_eq!(
        std::fs::read(&database).unwrap(),
        b"user data, not to be touched"
    );
    let entries: Vec<_> = std::fs::read_dir(&workspace).unwrap().collect();
    assert_eq!(entries.len(), 1, "the refused run wrote into the workspace");
}

#[test]
fn strecha_table_help_and_missing_scene() {
    let o = run("strecha_table.sh", &[Path::new("--help")]);
    let (out, _) = text(&o);
    assert_eq!(o.status.code(), Some(0));
    assert!(
        out.contains("Usage: colmap_scripts/strecha_table.sh WORKSPACE"),
        "{out}"
    );

    let dir = tempfile::tempdir().unwrap();
    let o = Command::new("bash")
        .arg(script("strecha_table.sh"))
        .arg(dir.path().join("ws"))
        .arg("no-such-scene")
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .env("STRECHA_ROOT", dir.path())
        .output()
        .unwrap();
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2));
    assert!(err.contains("no-such-scene"), "{err}");
}

/// A mapper output folder holding, for each `(index, images, points)`, a model with
/// that many images (all registered) and 3D points at `sparse/index` (BIN, or TXT
/// for odd indices: the choice reads both).
fn mapper_output(sparse: &Path, models: &[(u32, usize, usize)]) {
    for &(index, images, points) in models {
        let rec = synthetic_model(
            u64::from(index),
            &[CameraModel::SimpleRadial],
            images,
            points,
            0.0,
        );
        let format = if index % 2 == 0 {
            ModelFormat::Binary
        } else {
            ModelFormat::Text
        };
        write_model(&rec, &sparse.join(index.to_string()), format, false).unwrap();
    }
}

#[test]
fn largest_model_is_the_one_with_most_registered_images() {
    let dir = tempfile::tempdir().unwrap();
    // sparse/0 is the smallest by images (the most points, which do not count);
    // sparse/2 and sparse/10 tie with the most images: the lower index, 2, as a
    // number (a text sort would put 10 first).
    let sparse = dir.path().join("sparse");
    mapper_output(&sparse, &[(0, 3, 300), (1, 4, 40), (2, 5, 30), (10, 5, 50)]);
    std::fs::create_dir_all(sparse.join("notes")).unwrap();
    let o = run("largest_model.sh", &[&sparse]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert_eq!(out.trim(), sparse.join("2").to_str().unwrap(), "{err}");
    for line in [
        "model 0: 3 registered images",
        "model 1: 4 registered images",
        "model 10: 5 registered images",
    ] {
        assert!(err.contains(line), "{line} missing: {err}");
    }

    // Only sparse/0 and a larger sparse/1.
    let two = dir.path().join("two");
    mapper_output(&two, &[(0, 3, 100), (1, 6, 10)]);
    let o = run("largest_model.sh", &[&two]);
    assert_eq!(text(&o).0.trim(), two.join("1").to_str().unwrap());

    // No model: exit 3; no folder: exit 2.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_eq!(run("largest_model.sh", &[&empty]).status.code(), Some(3));
    let missing = dir.path().join("missing");
    assert_eq!(run("largest_model.sh", &[&missing]).status.code(), Some(2));

    // pipeline.sh refines the model the script chose, not sparse/0.
    let pipeline = std::fs::read_to_string(script("pipeline.sh")).unwrap();
    assert!(
        pipeline.contains("largest_model.sh\" \"$sparse\""),
        "pipeline.sh"
    );
    assert!(pipeline.contains("--input_path \"$model\""), "pipeline.sh");
    assert!(
        !pipeline.contains("sparse/0\""),
        "pipeline.sh still names sparse/0"
    );
}

/// The rows `demo_seeds.sh` prints for a finished demo workspace it reuses (written by
/// hand: ground truth, SIFT's two models, tiepoint's mapper and refined models), and
/// its refusal of a workspace made with other match arguments.
#[test]
fn demo_seeds_table_from_a_finished_workspace() {
    if support::colmap().is_none() {
        return;
    }
    let o = run("demo_seeds.sh", &[Path::new("--help")]);
    assert_eq!(o.status.code(), Some(0));
    assert!(text(&o).0.contains("Usage: colmap_scripts/demo_seeds.sh"));
    assert_eq!(
        run("demo_seeds.sh", &[Path::new("3")]).status.code(),
        Some(2)
    );

    let root = tempfile::tempdir().unwrap();
    let ws = root.path().join("seed0");
    let write = |rec: &tiepoint::colmap::Reconstruction, dir: &str| {
        write_model(rec, &ws.join(dir), ModelFormat::Text, false).unwrap();
    };
    let model = |images| synthetic_model(1, &[CameraModel::SimpleRadial], images, 30, 0.0);
    write(&model(20), "scene/gt");
    // SIFT: the first 15 of the 20 images, exact; a smaller second model.
    write(&model(15), "sift/sparse/0");
    write(&model(3), "sift/sparse/1");
    write(&model(20), "tiepoint/sparse/0");
    // tiepoint refined: every image, img_005.png 3 units off (the scene is 12 across),
    // the others off by what the alignment spreads of it (about 3/20).
    let mut refined = model(20);
    let image = refined.images.get_mut(&5).unwrap();
    let r = tiepoint::geometry::rigid3::rotation_from_colmap_qvec(image.qvec);
    let shift = r * nalgebra::Vector3::new(3.0, 0.0, 0.0);
    for k in 0..3 {
        image.tvec[k] -= shift[k];
    }
    write(&refined, "tiepoint/refined");
    std::fs::write(
        ws.join("report.md"),
        format!(
            "# tiepoint demo\n\nCommand: `tiepoint demo --workspace_path {} --seed 0`. Scene: made by hand.\n",
            ws.display()
        ),
    )
    .unwrap();

    let seeds = |extra: &[&str]| {
        let mut c = Command::new("bash");
        c.arg(script("demo_seeds.sh"))
            .arg("--root")
            .arg(root.path())
            .args(["0", "0"])
            .args(extra)
            .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"));
        c.output().unwrap()
    };
    let o = seeds(&[]);
    let (out, err) = text(&o);
    assert_eq!(o.status.code(), Some(0), "{out}{err}");
    assert!(err.contains("seed 0: reusing"), "{err}");
    let row = out
        .lines()
        .find(|l| l.starts_with("| 0 |"))
        .unwrap_or_else(|| panic!("no row for seed 0: {out}"));
    let cells: Vec<&str> = row.trim_matches('|').split('|').map(str::trim).collect();
    assert_eq!(cells.len(), 8, "{row}");
    assert_eq!(cells[1], "15 / 20", "{row}");
    assert_eq!(cells[2], "0.000 / 0.000", "{row}");
    assert_eq!(cells[3], "0", "{row}");
    assert_eq!(cells[4], "20 / 20", "{row}");
    assert_eq!(cells[5], "0.000", "{row}");
    let max: f64 = cells[6].split(" / ").nth(1).unwrap().parse().unwrap();
    assert!(max > 1.0, "{row}");
    assert_eq!(cells[7], "1: img_005.png", "{row}");

    // Made without these match args: refused, nothing rerun.
    let o = seeds(&["--", "--tracks", "grid:4"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("was made with match args"), "{err}");
}
