//! `tiepoint eval` end to end: a COLMAP database and a model written from a seeded
//! three-camera scene, Strecha ground truth written as the format's documentation
//! says (K with integer pixel centres, R camera-to-world, C), keypoints projected by
//! that documented formula plus COLMAP's half pixel. Expected values by hand: two exact
//! pairs (error ~0) and one pair with 4 inliers (180°) give AUC 2/3 at every threshold;
//! 20 wrong raw matches among 120 give a raw matching accuracy of 100/120.
//!
//! Real data (opt-in, not in the default run): `TIEPOINT_REAL_DATA=1` evaluates the
//! SIFT baseline database/model of `colmap_scripts/bench_baseline.sh`, see there.
use std::path::Path;
use std::process::Command;

use nalgebra::{Matrix3, Rotation3, Vector3};
use tiepoint::colmap::database::{
    CameraRecord, Database, ImageRecord, Keypoints, TwoViewConfig, TwoViewGeometry,
};
use tiepoint::colmap::model::{write_model, ModelFormat};
use tiepoint::colmap::{Camera, CameraModel, Image, Reconstruction};
use tiepoint::geometry::Rigid3;
use tiepoint::util::rng::Rng;

const K: [f64; 9] = [2759.48, 0.0, 1520.69, 0.0, 2764.16, 1006.81, 0.0, 0.0, 1.0];

struct GtView {
    name: &'static str,
    /// Camera-to-world rotation and centre, as a Strecha file stores them.
    world_from_cam: Matrix3<f64>,
    centre: Vector3<f64>,
}

fn views() -> Vec<GtView> {
    [
        ("0000.jpg", -1.0, 6.0),
        ("0001.jpg", 0.0, 0.0),
        ("0002.jpg", 1.2, -7.0),
    ]
    .into_iter()
    .map(|(name, x, yaw): (&str, f64, f64)| GtView {
        name,
        world_from_cam: Rotation3::from_euler_angles(0.02, yaw.to_radians(), 0.01).into_inner(),
        centre: Vector3::new(x, 0.1 * x, 0.3 * x * x),
    })
    .collect()
}

fn write_strecha(dir: &Path, view: &GtView) {
    let r = view.world_from_cam;
    let c = view.centre;
    let text = format!(
        "{} {} {}\n{} {} {}\n{} {} {}\n0 0 0\n{:.17} {:.17} {:.17}\n{:.17} {:.17} {:.17}\n{:.17} {:.17} {:.17}\n{:.17} {:.17} {:.17}\n3072 2048\n",
        K[0], K[1], K[2], K[3], K[4], K[5], K[6], K[7], K[8],
        r[(0, 0)], r[(0, 1)], r[(0, 2)], r[(1, 0)], r[(1, 1)], r[(1, 2)], r[(2, 0)], r[(2, 1)], r[(2, 2)],
        c.x, c.y, c.z
    );
    std::fs::write(dir.join(format!("{}.camera", view.name)), text).unwrap();
}

/// COLMAP pixel of a world point: x ~ K R^T (X - C) (integer centres) + 0.5.
fn colmap_pixel(view: &GtView, point: &Vector3<f64>) -> [f32; 2] {
    let k = Matrix3::from_row_slice(&K);
    let h = k * view.world_from_cam.transpose() * (point - view.centre);
    [(h.x / h.z + 0.5) as f32, (h.y / h.z + 0.5) as f32]
}

struct Fixture {
    _dir: tempfile::TempDir,
    database: std::path::PathBuf,
    gt: std::path::PathBuf,
    model: std::path::PathBuf,
}

fn fixture(extra_image_without_gt: bool) -> Fixture {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("gt");
    std::fs::create_dir(&gt).unwrap();
    let views = views();
    for v in &views {
        write_strecha(&gt, v);
    }
    let mut rng = Rng::new(11);
    // Points 0..100 anywhere; points 100..120 on rows y = -1.9 + 0.2 k, so that the
    // wrong match k -> (k + 10) % 20 is 2 units (~500 px) off the nearly horizontal
    // epipolar lines, far beyond the 5e-4 threshold (about 44 px).
    let points: Vec<Vector3<f64>> = (0..120)
        .map(|i| {
            let y = if i < 100 {
                rng.range(-2.0, 2.0)
            } else {
                -1.9 + 0.2 * (i - 100) as f64
            };
            Vector3::new(rng.range(-3.0, 3.0), y, rng.range(8.0, 13.0))
        })
        .collect();
    let database = dir.path().join("database.db");
    let mut db = Database::create(&database).unwrap();
    {
        let mut w = db.writer(false).unwrap();
        let camera_id = w
            .add_camera(&CameraRecord {
                camera_id: 0,
                model: CameraModel::SimpleRadial,
                width: 3072,
                height: 2048,
                params: vec![3000.0, 1536.0, 1024.0, 0.0],
                prior_focal_length: false,
            })
            .unwrap();
        let mut ids = Vec::new();
        let mut names: Vec<&str> = views.iter().map(|v| v.name).collect();
        if extra_image_without_gt {
            names.push("unknown.jpg");
        }
        for name in &names {
            let (id, _) = w
                .add_image(&ImageRecord {
                    image_id: 0,
                    name: name.to_string(),
                    camera_id,
                    priors: None,
                })
                .unwrap();
            ids.push(id);
        }
        for (i, v) in views.iter().enumerate() {
            let xy: Vec<[f32; 2]> = points.iter().map(|p| colmap_pixel(v, p)).collect();
            w.write_keypoints(ids[i], &Keypoints::from_xy(&xy)).unwrap();
        }
        if extra_image_without_gt {
            w.write_keypoints(ids[3], &Keypoints::from_xy(&[[1.0, 1.0]]))
                .unwrap();
        }
        let exact: Vec<[u32; 2]> = (0..100).map(|i| [i, i]).collect();
        // 20 wrong matches: keypoint 100 + k of image 1 with keypoint 100 + (k + 10) % 20.
        let mut raw = exact.clone();
        raw.extend((0..20).map(|k| [100 + k, 100 + (k + 10) % 20]));
        for (a, b, inliers) in [
            (0, 1, exact.clone()),
            (0, 2, exact.clone()),
            (1, 2, exact[..4].to_vec()),
        ] {
            w.write_matches(ids[a], ids[b], &raw).unwrap();
            w.write_two_view_geometry(
                ids[a],
                ids[b],
                &TwoViewGeometry::from_inliers(TwoViewConfig::Calibrated, inliers),
            )
            .unwrap();
        }
        w.commit().unwrap();
    }
    drop(db);
    // A model: the GT cameras in a frame scaled by 0.5, rotated and shifted.
    let sim_r = Rotation3::from_euler_angles(0.3, -0.2, 1.0).into_inner();
    let sim_t = Vector3::new(2.0, 1.0, -3.0);
    let mut model = Reconstruction::default();
    model.cameras.insert(
        1,
        Camera {
            camera_id: 1,
            model: CameraModel::Pinhole,
            width: 3072,
            height: 2048,
            params: vec![2759.48, 2764.16, 1521.19, 1007.31],
        },
    );
    for (i, v) in views.iter().enumerate() {
        let rot = v.world_from_cam.transpose() * sim_r.transpose();
        let centre = 0.5 * (sim_r * v.centre) + sim_t;
        let (qvec, tvec) = Rigid3::from_rotation_matrix(&rot, -(rot * centre)).to_colmap();
        model.images.insert(
            i as u32 + 1,
            Image {
                image_id: i as u32 + 1,
                qvec,
                tvec,
                camera_id: 1,
                name: v.name.to_string(),
                points2d: Vec::new(),
            },
        );
    }
    let model_dir = dir.path().join("model");
    write_model(&model, &model_dir, ModelFormat::Binary, false).unwrap();
    Fixture {
        database,
        gt,
        model: model_dir,
        _dir: dir,
    }
}

fn run(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(args)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (out.status.code().unwrap_or(-1), json, stderr)
}

#[test]
fn eval_pairs_json_matches_hand_values() {
    let f = fixture(false);
    let (code, v, stderr) = run(&[
        "eval",
        "pairs",
        "--database_path",
        f.database.to_str().unwrap(),
        "--gt_path",
        f.gt.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let s = &v["summary"];
    for key in ["auc_5", "auc_10", "auc_20"] {
        let auc = s[key].as_f64().unwrap();
        assert!((auc - 2.0 / 3.0).abs() < 1e-4, "{key} = {auc}");
    }
    assert_eq!(s["num_pairs"], 3);
    assert_eq!(s["failed_pairs"], 1);
    assert_eq!(s["inliers"], 204);
    assert_eq!(s["initial_matches"], 360);
    assert_eq!(s["matching_accuracy"].as_f64(), Some(1.0));
    assert_eq!(v["gt_format"], "strecha");
    assert_eq!(v["correspondences"], "inliers");
    // The exact pairs are exact only with COLMAP's +0.5 on the Strecha principal point:
    // without it the error would be ~0.01°.
    for pair in v["pairs"].as_array().unwrap() {
        let err = pair["pose_error_deg"].as_f64().unwrap();
        if pair["num_correspondences"] == 100 {
            assert!(err < 1e-3, "{pair}");
        } else {
            assert_eq!(err, 180.0);
        }
    }
    // Raw matches: 100 right of 120 in every pair.
    let (code, v, stderr) = run(&[
        "eval",
        "pairs",
        "--database_path",
        f.database.to_str().unwrap(),
        "--gt_path",
        f.gt.to_str().unwrap(),
        "--format",
        "json",
        "--raw",
    ]);
    assert_eq!(code, 0, "{stderr}");
    let acc = v["summary"]["matching_accuracy"].as_f64().unwrap();
    assert!((acc - 100.0 / 120.0).abs() < 1e-12, "raw accuracy {acc}");
    assert_eq!(v["correspondences"], "raw");
}

#[test]
fn eval_pairs_names_an_image_without_gt_and_exits_1() {
    let f = fixture(true);
    let (code, v, stderr) = run(&[
        "eval",
        "pairs",
        "--database_path",
        f.database.to_str().unwrap(),
        "--gt_path",
        f.gt.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(code, 1);
    assert!(stderr.contains("unknown.jpg"), "{stderr}");
    assert_eq!(v["skipped_images"][0], "unknown.jpg");
    // A missing database is an error naming it, exit 2.
    let (code, _, stderr) = run(&[
        "eval",
        "pairs",
        "--database_path",
        "/nonexistent/x.db",
        "--gt_path",
        f.gt.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(stderr.contains("/nonexistent/x.db"), "{stderr}");
}

#[test]
fn eval_model_json_of_a_similar_model_has_zero_error() {
    let f = fixture(false);
    let (code, v, stderr) = run(&[
        "eval",
        "model",
        "--input_path",
        f.model.to_str().unwrap(),
        "--gt_path",
        f.gt.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(v["matched_images"], 3);
    assert!(v["position_error"]["max"].as_f64().unwrap() < 1e-9, "{v}");
    assert!(
        v["rotation_error_deg"]["max"].as_f64().unwrap() < 1e-6,
        "{v}"
    );
    assert!((v["gt_from_model"]["scale"].as_f64().unwrap() - 2.0).abs() < 1e-9);
    assert_eq!(v["statistics"]["num_registered_images"], 3);
}
