//! pycolmap 4.2.1 (PyPI, the bindings of COLMAP 4.x) reads what tiepoint writes: the
//! ground-truth model of `tiepoint synth` as TXT and, through `tiepoint
//! model_convert`, as BIN, and the COLMAP 3.8 database it wrote. Counts and values
//! (camera parameters, poses, keypoints, 3D points, matches, two-view geometries)
//! must equal the scene tiepoint generated.
//!
//! pycolmap opens a 3.8 database by upgrading its schema, so it reads copies; the
//! test checks that the originals stay byte for byte as they were.
//!
//! Set-up: the cached virtual environment with `pycolmap==4.2.1` of
//! `support::pycolmap` (made on first use). Without Python or PyPI the test fails
//! under `CI=true` and otherwise prints a notice and returns.
mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;
use support::pycolmap::{pycolmap_python, PYCOLMAP_VERSION};
use support::tiepoint_ok;
use tiepoint::synthetic::{Scene, SceneOptions};

const SEED: u64 = 5;

const READER: &str = r#"
import json, sys
import numpy as np
import pycolmap

# Doubles as Python's shortest round-trip text, parsed back exactly on the Rust side.
def F(v):
    return repr(float(v))

def model(path):
    r = pycolmap.Reconstruction(path)
    out = {"num_cameras": r.num_cameras(), "num_images": r.num_images(),
           "num_reg_images": r.num_reg_images(), "num_points3D": r.num_points3D(),
           "cameras": {}, "images": {}, "points3D": {}}
    for cid, c in r.cameras.items():
        out["cameras"][str(cid)] = {"model": c.model.name, "width": c.width, "height": c.height,
                                    "params": [F(v) for v in c.params]}
    for iid, im in r.images.items():
        pose = im.cam_from_world()
        p2 = im.points2D
        out["images"][str(iid)] = {
            "name": im.name, "camera_id": im.camera_id,
            "qvec_xyzw": [F(v) for v in pose.rotation.quat],
            "tvec": [F(v) for v in pose.translation],
            "num_points2D": im.num_points2D(), "num_points3D": im.num_points3D,
            "first_xy": [F(v) for v in p2[0].xy],
            "first_point3D_id": int(p2[0].point3D_id) if p2[0].has_point3D() else -1,
        }
    ids = sorted(r.points3D.keys())
    for pid in ids[:3] + ids[-3:]:
        p = r.points3D[pid]
        out["points3D"][str(pid)] = {"xyz": [F(v) for v in p.xyz], "rgb": [int(v) for v in p.color],
                                     "track": sorted([[e.image_id, e.point2D_idx] for e in p.track.elements]),
                                     "error": F(p.error)}
    return out

def database(path, pairs):
    db = pycolmap.Database.open(path)
    out = {"num_cameras": db.num_cameras(), "num_images": db.num_images(),
           "num_keypoints": db.num_keypoints(), "num_descriptors": db.num_descriptors(),
           "num_matched_image_pairs": db.num_matched_image_pairs(),
           "num_verified_image_pairs": db.num_verified_image_pairs(),
           "num_inlier_matches": db.num_inlier_matches(),
           "cameras": {}, "images": {}, "pairs": []}
    for c in db.read_all_cameras():
        out["cameras"][str(c.camera_id)] = {"model": c.model.name, "width": c.width, "height": c.height,
            "params": [F(v) for v in c.params], "prior": bool(c.has_prior_focal_length)}
    for im in db.read_all_images():
        kp = db.read_keypoints(im.image_id)
        out["images"][str(im.image_id)] = {"name": im.name, "camera_id": im.camera_id,
            "num_keypoints": int(kp.shape[0]), "keypoints": [[F(v) for v in row] for row in kp[:5, :2]]}
    for a, b in pairs:
        g = db.read_two_view_geometry(a, b)
        m = db.read_matches(a, b)
        pose = g.cam2_from_cam1
        out["pairs"].append({"ids": [a, b], "config": int(g.config),
            "inliers": g.inlier_matches.tolist(), "matches": m.tolist(),
            "F": [[F(v) for v in row] for row in g.F], "E": [[F(v) for v in row] for row in g.E],
            "qvec_xyzw": [F(v) for v in pose.rotation.quat],
            "tvec": [F(v) for v in pose.translation]})
    db.close()
    return out

req = json.load(open(sys.argv[1]))
json.dump({"txt": model(req["txt"]), "bin": model(req["bin"]),
           "db": database(req["db"], req["pairs"]), "version": pycolmap.__version__},
          open(sys.argv[2], "w"))
"#;

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for entry in std::fs::read_dir(from).expect("read_dir") {
        let entry = entry.expect("entry");
        let target = to.join(entry.file_name());
        if entry.file_type().expect("file type").is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).expect("copy");
        }
    }
}

fn files_of(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).expect("read_dir") {
        let path = entry.expect("entry").path();
        if path.is_dir() {
            out.extend(files_of(&path));
        } else {
            let bytes = std::fs::read(&path).expect("read");
            out.push((path, bytes));
        }
    }
    out.sort();
    out
}

/// Doubles the script wrote as text (Python's `repr`), parsed exactly (serde_json's
/// own float parsing may be one ulp off).
fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| {
            x.as_str()
                .and_then(|t| t.parse().ok())
                .unwrap_or_else(|| panic!("not a number as text: {x}"))
        })
        .collect()
}

fn f64_rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(f64s)
        .collect()
}

fn close(a: &[f64], b: &[f64], tol: f64) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

/// Values pycolmap read from a model tiepoint wrote: bit-exact, through BIN and
/// through TXT (tiepoint writes the shortest text that reads back exactly).
fn same_values(got: &[f64], expected: &[f64]) -> bool {
    got == expected
}

/// `q` equals `expected` up to the sign a quaternion may flip.
fn same_rotation(wxyz: [f64; 4], xyzw: &[f64], tol: f64) -> bool {
    let as_xyzw = [wxyz[1], wxyz[2], wxyz[3], wxyz[0]];
    let neg: Vec<f64> = as_xyzw.iter().map(|v| -v).collect();
    close(&as_xyzw, xyzw, tol) || close(&neg, xyzw, tol)
}

#[test]
fn pycolmap_reads_the_model_and_database_tiepoint_wrote() {
    let Some(python) = pycolmap_python() else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let scene_dir = dir.path().join("scene");
    let out = |p: &Path| p.to_str().expect("UTF-8").to_string();
    tiepoint_ok(&[
        "synth",
        "--database_only",
        "--output_path",
        &out(&scene_dir),
        "--seed",
        &SEED.to_string(),
    ]);
    let bin_dir = dir.path().join("gt_bin");
    tiepoint_ok(&[
        "model_convert",
        "--input_path",
        &out(&scene_dir.join("gt")),
        "--output_path",
        &out(&bin_dir),
        "--output_type",
        "BIN",
    ]);
    let originals: Vec<_> = [files_of(&scene_dir), files_of(&bin_dir)].concat();

    // pycolmap works on copies.
    let copy = dir.path().join("copy");
    copy_dir(&scene_dir, &copy.join("scene"));
    copy_dir(&bin_dir, &copy.join("gt_bin"));

    let scene = Scene::generate(&SceneOptions {
        seed: SEED,
        ..SceneOptions::default()
    })
    .expect("scene");
    let truth = &scene.reconstruction;
    let pairs: Vec<(u32, u32)> = {
        let keys: Vec<_> = scene.correspondences.keys().copied().collect();
        let (first, last) = (keys[0], keys[keys.len() - 1]);
        // Also one pair asked for in reverse order: pycolmap must swap it back.
        vec![first, last, (keys[1].1, keys[1].0)]
    };
    let request = serde_json::json!({
        "txt": out(&copy.join("scene").join("gt")),
        "bin": out(&copy.join("gt_bin")),
        "db": out(&copy.join("scene").join("database.db")),
        "pairs": pairs,
    });
    let request_path = dir.path().join("request.json");
    let result_path = dir.path().join("result.json");
    let script = dir.path().join("read.py");
    std::fs::write(&request_path, request.to_string()).expect("write request");
    std::fs::write(&script, READER).expect("write script");
    let run = Command::new(&python)
        .arg(&script)
        .arg(&request_path)
        .arg(&result_path)
        .output()
        .expect("spawning python");
    assert!(
        run.status.success(),
        "pycolmap script failed:\n{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let result: Value =
        serde_json::from_slice(&std::fs::read(&result_path).expect("result")).expect("JSON");
    assert_eq!(result["version"], PYCOLMAP_VERSION);

    for format in ["txt", "bin"] {
        let m = &result[format];
        assert_eq!(m["num_cameras"], truth.cameras.len(), "{format}");
        assert_eq!(m["num_images"], truth.images.len(), "{format}");
        assert_eq!(m["num_reg_images"], truth.images.len(), "{format}");
        assert_eq!(m["num_points3D"], truth.points3d.len(), "{format}");
        for (id, cam) in &truth.cameras {
            let c = &m["cameras"][id.to_string()];
            assert_eq!(c["model"], cam.model.name(), "{format} camera {id}");
            assert_eq!(c["width"], cam.width);
            assert_eq!(c["height"], cam.height);
            // Doubles: exact through BIN and through TXT's shortest round-trip form.
            assert!(
                same_values(&f64s(&c["params"]), &cam.params),
                "{format} camera {id}: {c}"
            );
        }
        for (id, image) in &truth.images {
            let im = &m["images"][id.to_string()];
            assert_eq!(im["name"], image.name.as_str());
            assert_eq!(im["camera_id"], image.camera_id);
            assert!(
                same_rotation(image.qvec, &f64s(&im["qvec_xyzw"]), 1e-12),
                "{format} image {id}: {im}"
            );
            assert!(
                same_values(&f64s(&im["tvec"]), &image.tvec),
                "{format} image {id}: {im}"
            );
            assert_eq!(im["num_points2D"], image.points2d.len());
            let observed = image
                .points2d
                .iter()
                .filter(|p| p.point3d_id.is_some())
                .count();
            assert_eq!(im["num_points3D"], observed);
            assert!(
                same_values(&f64s(&im["first_xy"]), &image.points2d[0].xy),
                "{format} image {id}: {im}"
            );
            let first_id = image.points2d[0].point3d_id.map_or(-1, |v| v as i64);
            assert_eq!(im["first_point3D_id"], first_id);
        }
        let points = m["points3D"].as_object().expect("points");
        assert_eq!(points.len(), 6);
        for (id, p) in points {
            let truth_point = &truth.points3d[&id.parse::<u64>().expect("id")];
            assert!(
                same_values(&f64s(&p["xyz"]), &truth_point.xyz),
                "{format} point {id}: {p}"
            );
            let rgb: Vec<u64> = p["rgb"]
                .as_array()
                .expect("rgb")
                .iter()
                .filter_map(Value::as_u64)
                .collect();
            assert_eq!(
                rgb,
                truth_point
                    .rgb
                    .iter()
                    .map(|&c| u64::from(c))
                    .collect::<Vec<_>>()
            );
            let mut track: Vec<[u64; 2]> = truth_point
                .track
                .iter()
                .map(|t| [u64::from(t.image_id), u64::from(t.point2d_idx)])
                .collect();
            track.sort();
            let got: Vec<[u64; 2]> = serde_json::from_value(p["track"].clone()).expect("track");
            assert_eq!(got, track, "{format} point {id}");
        }
    }

    let db = &result["db"];
    let num_keypoints: usize = truth.images.values().map(|i| i.points2d.len()).sum();
    let num_inliers: usize = scene.correspondences.values().map(Vec::len).sum();
    assert_eq!(db["num_cameras"], truth.cameras.len());
    assert_eq!(db["num_images"], truth.images.len());
    assert_eq!(db["num_keypoints"], num_keypoints);
    assert_eq!(db["num_descriptors"], 0);
    assert_eq!(db["num_matched_image_pairs"], scene.correspondences.len());
    assert_eq!(db["num_verified_image_pairs"], scene.correspondences.len());
    assert_eq!(db["num_inlier_matches"], num_inliers);
    for (id, cam) in &truth.cameras {
        let c = &db["cameras"][id.to_string()];
        assert_eq!(c["model"], cam.model.name());
        assert_eq!(f64s(&c["params"]), cam.params, "database camera {id}");
        assert_eq!(c["prior"], true);
    }
    for (id, image) in &truth.images {
        let im = &db["images"][id.to_string()];
        assert_eq!(im["name"], image.name.as_str());
        assert_eq!(im["camera_id"], image.camera_id);
        assert_eq!(im["num_keypoints"], image.points2d.len());
        let rows = f64_rows(&im["keypoints"]);
        for (row, p) in rows.iter().zip(&image.points2d) {
            // float32 in the database.
            assert_eq!(
                row,
                &vec![f64::from(p.xy[0] as f32), f64::from(p.xy[1] as f32)]
            );
        }
    }
    for pair in db["pairs"].as_array().expect("pairs") {
        let ids: [u32; 2] = serde_json::from_value(pair["ids"].clone()).expect("ids");
        let (a, b) = (ids[0], ids[1]);
        let key = (a.min(b), a.max(b));
        let mut expected: Vec<[u32; 2]> = scene.correspondences[&key].clone();
        if a > b {
            expected = expected.iter().map(|m| [m[1], m[0]]).collect();
        }
        let inliers: Vec<[u32; 2]> =
            serde_json::from_value(pair["inliers"].clone()).expect("inliers");
        let matches: Vec<[u32; 2]> =
            serde_json::from_value(pair["matches"].clone()).expect("matches");
        assert_eq!(inliers, expected, "pair ({a}, {b})");
        assert_eq!(matches, expected, "pair ({a}, {b})");
        assert_eq!(pair["config"], 2, "CALIBRATED");
        let g = scene.pair_geometry(a, b).expect("geometry");
        let e = f64_rows(&pair["E"]);
        let f = f64_rows(&pair["F"]);
        for i in 0..3 {
            assert!(
                close(&e[i], &g.e[i], 1e-12),
                "pair ({a}, {b}) E: {e:?} vs {:?}",
                g.e
            );
            let scale = g.f.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(
                close(&f[i], &g.f[i], 1e-12 * scale),
                "pair ({a}, {b}) F: {f:?} vs {:?}",
                g.f
            );
        }
        assert!(
            same_rotation(g.qvec, &f64s(&pair["qvec_xyzw"]), 1e-12),
            "pair ({a}, {b}) rotation"
        );
        assert!(
            close(&f64s(&pair["tvec"]), &g.tvec, 1e-12),
            "pair ({a}, {b}) translation"
        );
    }

    // What tiepoint wrote was never touched: pycolmap only saw copies.
    let after: Vec<_> = [files_of(&scene_dir), files_of(&bin_dir)].concat();
    assert_eq!(originals, after);
}
