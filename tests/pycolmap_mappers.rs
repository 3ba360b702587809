//! COLMAP 4's mappers (pycolmap 4.2.1's `incremental_mapping` and `global_mapping`,
//! run by `colmap_scripts/pycolmap_mapper.py`) on the databases tiepoint writes:
//! - the COLMAP 3.8 database of `tiepoint synth --database_only` (keypoints with
//!   0.5 px noise): each mapper registers every image in one model, the camera poses
//!   agree with the ground truth after a similarity alignment, the database stays
//!   byte for byte as it was (the mappers read a copy), and `tiepoint refine` reads
//!   both models;
//! - a database pycolmap itself created for a small rendered scene (images, cameras,
//!   rigs, frames, and a pose prior per image; no keypoints): `tiepoint match` writes
//!   keypoints, matches and two-view geometries into it and leaves the rigs, frames
//!   and pose priors as they were, and pycolmap's incremental mapper registers every
//!   image from it, poses checked against the ground truth; images tiepoint adds to
//!   such a database have no frame, and `pycolmap_mapper.py` refuses it naming them;
//! - `colmap_scripts/pipeline.sh --mapper pycolmap` on that rendered scene: match,
//!   the incremental mapper on a copy, `tiepoint refine` with patch track refinement
//!   on its model; every image registered, poses checked before and after refinement.
//!
//! Set-up: the cached virtual environment with pycolmap 4.2.1 of `support::pycolmap`
//! (made on first use) and, for matching, the XFeat weights. Without them the tests
//! fail under `CI=true` and otherwise print a notice and return.
mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use support::pycolmap::pycolmap_python;
use support::{output_text, path_str as s, tiepoint_ok, weights};
use tiepoint::colmap::model::read_model;
use tiepoint::eval::gt::read_ground_truth;
use tiepoint::eval::model::{evaluate_model, ModelEvalReport};
use tiepoint::synthetic::render::{write_scene_files, RenderOptions, RenderScene};

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("colmap_scripts")
        .join(name)
}

/// `pycolmap_mapper.py KIND` on `database`; panics with its log unless it exits 0.
fn pycolmap_mapper(
    python: &Path,
    kind: &str,
    database: &Path,
    images: &Path,
    out: &Path,
) -> String {
    let run = Command::new(python)
        .arg(script("pycolmap_mapper.py"))
        .arg(kind)
        .args(["--database_path", s(database)])
        .args(["--image_path", s(images)])
        .args(["--output_path", s(out)])
        // Seeded: the same model on every run.
        .args(["--set", "random_seed=0"])
        .output()
        .expect("spawning python");
    assert!(
        run.status.success(),
        "pycolmap_mapper.py {kind} failed ({}):\n{}",
        run.status,
        output_text(&run)
    );
    String::from_utf8_lossy(&run.stdout).into_owned()
}

/// The model in `sparse/0` against the ground truth in `gt`, after checking that it is
/// the only model and registers all `num_images` images.
fn evaluate_only_model(sparse: &Path, gt: &Path, num_images: usize) -> ModelEvalReport {
    assert!(
        !sparse.join("1").exists(),
        "{}: the mapper split the scene into several models",
        sparse.display()
    );
    evaluate(&sparse.join("0"), gt, num_images)
}

fn evaluate(model: &Path, gt: &Path, num_images: usize) -> ModelEvalReport {
    let rec =
        read_model(model).unwrap_or_else(|e| panic!("tiepoint reads {}: {e}", model.display()));
    let truth = read_ground_truth(gt).expect("ground truth");
    let report = evaluate_model(&rec, &truth).expect("evaluation");
    assert_eq!(truth.cameras.len(), num_images);
    assert_eq!(
        report.matched_images,
        num_images,
        "{}: unregistered {:?}",
        model.display(),
        report.unregistered
    );
    assert!(report.unregistered.is_empty() && report.without_gt.is_empty());
    report
}

/// The camera pose errors of `report` are within `max_position` (GT units, largest
/// image) and `max_rotation_deg`.
fn assert_poses(report: &ModelEvalReport, what: &str, max_position: f64, max_rotation_deg: f64) {
    eprintln!(
        "{what}: position error mean {:.4} max {:.4}, rotation error mean {:.4} max {:.4} deg, {} points",
        report.position_error.mean,
        report.position_error.max,
        report.rotation_error_deg.mean,
        report.rotation_error_deg.max,
        report.statistics.num_points3d,
    );
    assert!(
        report.position_error.max < max_position,
        "{what}: position error {:?} (limit {max_position})",
        report.position_error
    );
    assert!(
        report.rotation_error_deg.max < max_rotation_deg,
        "{what}: rotation error {:?} deg (limit {max_rotation_deg})",
        report.rotation_error_deg
    );
}

/// Both pycolmap mappers on tiepoint's 3.8 database of the geometric scene: 20
/// images, noise 0.5 px. Measured: position error max 0.018–0.019 m (scene about
/// 100 m across, cameras 60 m up), 0.031 m after refine; rotation max 0.05–0.08°.
#[test]
fn both_pycolmap_mappers_map_tiepoints_3_8_database_and_refine_reads_their_models() {
    let Some(python) = pycolmap_python() else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = dir.path().join("scene");
    tiepoint_ok(&[
        "synth",
        "--database_only",
        "--output_path",
        s(&scene),
        "--seed",
        "0",
        "--pixel_noise",
        "0.5",
    ]);
    let database = scene.join("database.db");
    let gt = scene.join("gt");
    let original = std::fs::read(&database).expect("database");
    let images = scene.join("images");
    // refine checks that each image of the model is a file of the image folder; with
    // --track_refinement none it reads no pixels, so empty files stand for them.
    let truth = read_ground_truth(&gt).expect("ground truth");
    for name in truth.cameras.keys() {
        std::fs::write(images.join(name), b"").expect("placeholder image");
    }
    let n = truth.cameras.len();
    assert_eq!(n, 20);
    for kind in ["incremental", "global"] {
        let sparse = dir.path().join(format!("sparse_{kind}"));
        let stdout = pycolmap_mapper(&python, kind, &database, &images, &sparse);
        assert!(
            stdout.contains(&format!("model 0: {n} registered images")),
            "{stdout}"
        );
        let report = evaluate_only_model(&sparse, &gt, n);
        assert_poses(&report, kind, 0.06, 0.2);
        // COLMAP 4 writes its rigs and frames beside the 3.8 files tiepoint reads.
        assert!(sparse.join("0").join("frames.bin").is_file());

        let refined = dir.path().join(format!("refined_{kind}"));
        tiepoint_ok(&[
            "refine",
            "--database_path",
            s(&database),
            "--image_path",
            s(&images),
            "--input_path",
            s(&sparse.join("0")),
            "--output_path",
            s(&refined),
            "--track_refinement",
            "none",
        ]);
        let after = evaluate(&refined, &gt, n);
        assert_poses(&after, &format!("{kind}, refined"), 0.1, 0.25);
        assert!(
            after.statistics.num_points3d > report.statistics.num_points3d * 9 / 10,
            "refine kept {} of {} points",
            after.statistics.num_points3d,
            report.statistics.num_points3d
        );
    }
    assert!(
        std::fs::read(&database).expect("database") == original,
        "the mappers changed tiepoint's database"
    );
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .expect("read_dir")
        .map(|e| e.expect("entry").file_name())
        .filter(|n| n.to_string_lossy().starts_with(".pycolmap-db-"))
        .collect();
    assert!(leftovers.is_empty(), "copies left behind: {leftovers:?}");
}

/// A small rendered scene: 6 aerial images at 640x480 around the block, 20° from
/// nadir, rolled up to 10° (tiepoint match takes about 15 s on 2 cores). Measured on
/// it (seed 0): pycolmap's incremental mapper places every camera within 0.22 m
/// (0.36°). Its global mapper does not (errors of metres): the nearly planar view
/// of the ground gives relative poses 15–35° off to pairs whose matches are right,
/// so the global mapper is checked on the geometric scene above instead.
fn render_small_scene(dir: &Path) -> PathBuf {
    let scene_dir = dir.join("scene");
    let options = RenderOptions {
        seed: 0,
        width: 640,
        height: 480,
        supersampling: 2,
        num_aerial: 6,
        num_ground: 0,
        aerial_focal: 640.0,
        aerial_tilt_deg: 20.0,
        aerial_max_roll_deg: 10.0,
        ..RenderOptions::default()
    };
    let scene = RenderScene::generate(&options).expect("scene");
    write_scene_files(&scene, &scene_dir, |_, _| {}).expect("rendering");
    scene_dir
}

/// Every row of each table, as text, in rowid order.
fn dump(database: &Path, tables: &[&str]) -> Vec<(String, Vec<String>)> {
    let conn =
        rusqlite::Connection::open_with_flags(database, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("opening the database");
    tables
        .iter()
        .map(|table| {
            let mut stmt = conn
                .prepare(&format!("SELECT * FROM {table} ORDER BY rowid"))
                .unwrap_or_else(|e| panic!("{table}: {e}"));
            let columns = stmt.column_count();
            let rows = stmt
                .query_map([], |row| {
                    let values: Vec<String> = (0..columns)
                        .map(|i| format!("{:?}", row.get_ref(i).expect("value")))
                        .collect();
                    Ok(values.join("|"))
                })
                .expect("query")
                .collect::<Result<Vec<_>, _>>()
                .expect("rows");
            (table.to_string(), rows)
        })
        .collect()
}

fn count(database: &Path, sql: &str) -> i64 {
    let conn =
        rusqlite::Connection::open_with_flags(database, rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .expect("opening the database");
    conn.query_row(sql, [], |r| r.get(0)).expect(sql)
}

/// Creates a database with pycolmap 4.2.1 as a COLMAP 4 user does before matching:
/// `import_images` (one camera per folder, a rig and a frame per image), and one
/// pose prior per image (its ground-truth centre, 0.5 m standard deviation).
const CREATE_DATABASE: &str = r#"
import json, sys
import numpy as np
import pycolmap

req = json.load(open(sys.argv[1]))
path = req["database"]
pycolmap.Database.open(path).close()
pycolmap.import_images(path, req["images"], camera_mode=pycolmap.CameraMode.PER_FOLDER)
db = pycolmap.Database.open(path)
for image in db.read_all_images():
    prior = pycolmap.PosePrior()
    prior.corr_data_id = pycolmap.data_t(
        sensor_id=pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=image.camera_id),
        id=image.image_id)
    prior.position = np.array(req["centres"][image.name], dtype=float)
    prior.position_covariance = np.eye(3) * 0.25
    prior.coordinate_system = pycolmap.PosePriorCoordinateSystem.CARTESIAN
    db.write_pose_prior(prior)
print(json.dumps({"images": db.num_images(), "cameras": db.num_cameras(), "rigs": db.num_rigs(),
                  "frames": db.num_frames(), "pose_priors": db.num_pose_priors(),
                  "keypoints": db.num_keypoints()}))
db.close()
"#;

/// COLMAP 4's own tables and the images and cameras pycolmap made, which tiepoint
/// must leave as they were.
const KEPT_TABLES: [&str; 7] = [
    "cameras",
    "images",
    "rigs",
    "rig_sensors",
    "frames",
    "frame_data",
    "pose_priors",
];

#[test]
fn tiepoint_matches_into_a_database_pycolmap_created_and_pycolmap_maps_it() {
    let Some(python) = pycolmap_python() else {
        return;
    };
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = render_small_scene(dir.path());
    let images = scene.join("images");
    let gt = scene.join("gt");
    let truth = read_ground_truth(&gt).expect("ground truth");
    let n = truth.cameras.len();
    let centres: serde_json::Map<String, serde_json::Value> = truth
        .cameras
        .iter()
        .map(|(name, c)| {
            let centre = c.center_in_world();
            (
                name.clone(),
                serde_json::json!([centre.x, centre.y, centre.z]),
            )
        })
        .collect();
    let database = dir.path().join("colmap4.db");
    let request = dir.path().join("request.json");
    std::fs::write(
        &request,
        serde_json::json!({"database": s(&database), "images": s(&images), "centres": centres})
            .to_string(),
    )
    .expect("request");
    let creator = dir.path().join("create.py");
    std::fs::write(&creator, CREATE_DATABASE).expect("script");
    let made: Output = Command::new(&python)
        .arg(&creator)
        .arg(&request)
        .output()
        .expect("spawning python");
    assert!(made.status.success(), "{}", output_text(&made));
    let made: serde_json::Value = serde_json::from_slice(&made.stdout).expect("JSON");
    assert_eq!(
        made,
        serde_json::json!({"images": n, "cameras": 1, "rigs": 1, "frames": n,
                           "pose_priors": n, "keypoints": 0})
    );
    let before = dump(&database, &KEPT_TABLES);

    let log = tiepoint_ok(&[
        "match",
        "--database_path",
        s(&database),
        "--image_path",
        s(&images),
    ]);
    assert_eq!(
        dump(&database, &KEPT_TABLES),
        before,
        "tiepoint match changed COLMAP 4's rows:\n{log}"
    );
    assert_eq!(count(&database, "SELECT COUNT(*) FROM keypoints"), n as i64);
    let pairs = (n * (n - 1) / 2) as i64;
    assert_eq!(count(&database, "SELECT COUNT(*) FROM matches"), pairs);
    let verified = count(
        &database,
        "SELECT COUNT(*) FROM two_view_geometries WHERE rows >= 15",
    );
    assert!(verified >= n as i64, "{verified} verified pairs:\n{log}");

    let sparse = dir.path().join("sparse");
    let stdout = pycolmap_mapper(&python, "incremental", &database, &images, &sparse);
    assert!(
        stdout.contains(&format!("model 0: {n} registered images")),
        "{stdout}"
    );
    let report = evaluate_only_model(&sparse, &gt, n);
    // The cameras stand 45 m up; a wrong model is metres and tens of degrees off.
    assert_poses(&report, "incremental, COLMAP 4 database", 0.6, 1.5);

    // Images tiepoint adds to a COLMAP 4 database get no frame, which COLMAP 4's
    // mappers need: pycolmap_mapper.py names them instead of failing inside COLMAP.
    let partial = dir.path().join("partial.db");
    let subset = dir.path().join("subset");
    let names: Vec<&String> = truth.cameras.keys().collect();
    for name in &names[..n - 2] {
        let to = subset.join(name.as_str());
        std::fs::create_dir_all(to.parent().expect("folder")).expect("mkdir");
        std::fs::copy(images.join(name.as_str()), &to).expect("copy");
    }
    std::fs::write(
        &request,
        serde_json::json!({"database": s(&partial), "images": s(&subset), "centres": centres})
            .to_string(),
    )
    .expect("request");
    let made = Command::new(&python)
        .arg(&creator)
        .arg(&request)
        .output()
        .expect("spawning python");
    assert!(made.status.success(), "{}", output_text(&made));
    tiepoint_ok(&[
        "match",
        "--database_path",
        s(&partial),
        "--image_path",
        s(&images),
    ]);
    let out = dir.path().join("sparse_partial");
    let run = Command::new(&python)
        .arg(script("pycolmap_mapper.py"))
        .args(["incremental", "--database_path", s(&partial)])
        .args(["--image_path", s(&images), "--output_path", s(&out)])
        .output()
        .expect("spawning python");
    let text = output_text(&run);
    assert_eq!(run.status.code(), Some(2), "{text}");
    assert!(text.contains("2 images have no frame"), "{text}");
    for name in &names[n - 2..] {
        assert!(text.contains(name.as_str()), "{name} not named: {text}");
    }
    assert!(!out.exists(), "the refused run made {}", out.display());
}

#[test]
fn pipeline_with_the_pycolmap_mapper_maps_and_refines_a_rendered_scene() {
    let Some(python) = pycolmap_python() else {
        return;
    };
    if weights().is_none() {
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = render_small_scene(dir.path());
    let images = scene.join("images");
    let gt = scene.join("gt");
    let n = read_ground_truth(&gt).expect("ground truth").cameras.len();
    let workspace = dir.path().join("ws");
    let run = Command::new("bash")
        .arg(script("pipeline.sh"))
        .args(["--mapper", "pycolmap"])
        .arg(&images)
        .arg(&workspace)
        .args(["--", "--single_camera"])
        .env("TIEPOINT_BIN", env!("CARGO_BIN_EXE_tiepoint"))
        .env("PYCOLMAP_PYTHON", &python)
        .env("MAPPER_ARGS", "--set random_seed=0")
        .output()
        .expect("spawning pipeline.sh");
    let text = output_text(&run);
    assert_eq!(run.status.code(), Some(0), "{text}");
    for step in ["time match:", "time mapper:", "time refine:"] {
        assert!(text.contains(step), "no `{step}` in:\n{text}");
    }
    assert!(
        text.contains(&format!("model 0: {n} registered images")),
        "{text}"
    );
    // The workspace's database is still tiepoint's COLMAP 3.8 database.
    assert_eq!(
        count(&workspace.join("database.db"), "PRAGMA user_version"),
        tiepoint::colmap::database::COLMAP_3_8_USER_VERSION
    );
    let mapped = evaluate_only_model(&workspace.join("sparse"), &gt, n);
    assert_poses(&mapped, "pipeline.sh --mapper pycolmap", 0.6, 1.5);
    // refine reads COLMAP 4's model and the images (patch track refinement).
    let refined = evaluate(&workspace.join("refined"), &gt, n);
    assert_poses(&refined, "pipeline.sh --mapper pycolmap, refined", 0.6, 1.5);
}
