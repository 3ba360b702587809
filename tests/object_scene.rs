//! The rendered object scene (`tiepoint::synthetic::object`, `tiepoint synth --scene
//! object`): files and ground truth, framing, determinism and the symmetry the scene
//! is built for.
//!
//! - `small_render_writes_a_readable_ground_truth_and_frames_the_object`: 8 views at
//!   200x150 through the library: every image on disk at its size in one folder, the
//!   GT model read back (one PINHOLE camera, focal `(width / 2) / tan(25°)`), and in
//!   every view 95 % or more of the object's GT surface points that face the camera
//!   project inside the frame, spanning a quarter of its width or more.
//! - `same_seed_gives_identical_bytes`: two renders of one seed give the same bytes;
//!   another seed gives other images and the same geometry.
//! - `rotating_a_view_by_one_bay_sees_the_same_geometry`: a camera turned about the
//!   axis by 30° (one of the 12 bays) sees the same depth at every ray of a grid and
//!   the next column or cella face where the original saw one; turned by half a bay
//!   it does not.
//! - `synth_cli_writes_the_object_scene_eval_model_reads`: `tiepoint synth --scene
//!   object` at 200x150, then `tiepoint eval model` with the written `gt/` as both
//!   model and ground truth.
mod support;

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Vector3};
use support::tiepoint_ok;
use tiepoint::colmap::model::ply::read_ply;
use tiepoint::colmap::model::read_model;
use tiepoint::geometry::rigid3::Rigid3;
use tiepoint::synthetic::export::write_object_scene;
use tiepoint::synthetic::object::{ObjectOptions, ObjectPart, ObjectScene, BAYS};

fn small(seed: u64) -> ObjectOptions {
    ObjectOptions {
        seed,
        supersampling: 1,
        num_views: 8,
        surface_spacing: 0.2,
        ..ObjectOptions::scaled(200, 150)
    }
}

fn files_under(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read dir") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let bytes = std::fs::read(&p).expect("read");
                out.push((p.strip_prefix(dir).expect("prefix").to_path_buf(), bytes));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn small_render_writes_a_readable_ground_truth_and_frames_the_object() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("scene");
    write_object_scene(&out, &small(0), false, |_, _, _| {}).expect("render");
    let model = read_model(&out.join("gt")).expect("gt model");
    assert_eq!(model.images.len(), 8);
    assert_eq!(model.cameras.len(), 1, "one camera for the one folder");
    let cam = model.cameras.values().next().expect("camera");
    let f = 100.0 / 25f64.to_radians().tan();
    assert!((cam.params[0] - f).abs() < 1e-9 && (cam.params[1] - f).abs() < 1e-9);
    assert_eq!([cam.params[2], cam.params[3]], [100.0, 75.0]);
    let cloud = read_ply(&out.join("gt_surface.ply")).expect("ply");
    // The object: every point above the floor (the floor is z = 0).
    let object: Vec<Vector3<f64>> = cloud
        .points
        .iter()
        .filter(|p| p[2] > 1e-6)
        .map(|p| Vector3::from(*p))
        .collect();
    assert!(object.len() > 1000, "{} object points", object.len());
    for image in model.images.values() {
        assert!(image.name.starts_with("object/"), "{}", image.name);
        let img = image::open(out.join("images").join(&image.name)).expect("image");
        assert_eq!((img.width(), img.height()), (200, 150));
        let pose = image.cam_from_world();
        let centre = pose.camera_center_in_world();
        let (mut facing, mut inside) = (0usize, 0usize);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in &object {
            let pc = pose.transform_point(p);
            // Points on the side towards the camera: nearer than the axis.
            let axis = Vector3::new(0.0, 0.0, p.z);
            if (p - centre).norm() > (axis - centre).norm() || pc.z <= 0.0 {
                continue;
            }
            facing += 1;
            let (x, y) = (f * pc.x / pc.z + 100.0, f * pc.y / pc.z + 75.0);
            if (0.0..200.0).contains(&x) && (0.0..150.0).contains(&y) {
                inside += 1;
                lo = lo.min(x);
                hi = hi.max(x);
            }
        }
        let share = inside as f64 / facing as f64;
        assert!(
            share >= 0.95,
            "{}: {share:.3} of the object in frame",
            image.name
        );
        assert!(
            hi - lo >= 50.0,
            "{}: object spans {:.0} px",
            image.name,
            hi - lo
        );
    }
}

#[test]
fn same_seed_gives_identical_bytes() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut trees = Vec::new();
    for (k, seed) in [(0, 5u64), (1, 5), (2, 6)] {
        let out = dir.path().join(format!("run{k}"));
        write_object_scene(&out, &small(seed), false, |_, _, _| {}).expect("render");
        trees.push(files_under(&out));
    }
    assert_eq!(trees[0].len(), 8 + 3 + 1, "8 images, 3 model files, 1 PLY");
    assert_eq!(trees[0], trees[1], "one seed, different bytes");
    for ((pa, a), (pb, b)) in trees[0].iter().zip(&trees[2]) {
        assert_eq!(pa, pb);
        if pa.starts_with("images") {
            assert_ne!(a, b, "another seed rendered an identical {}", pa.display());
        }
    }
    let (a, b) = (
        ObjectScene::generate(&small(5)).expect("scene"),
        ObjectScene::generate(&small(6)).expect("scene"),
    );
    assert_eq!(
        a.solids, b.solids,
        "the geometry is the same for every seed"
    );
}

/// The part a bay further round the axis.
fn next_bay(part: ObjectPart) -> ObjectPart {
    match part {
        ObjectPart::Column(k) => ObjectPart::Column((k + 1) % BAYS),
        ObjectPart::Cella(k) if k < BAYS => ObjectPart::Cella((k + 1) % BAYS),
        other => other,
    }
}

#[test]
fn rotating_a_view_by_one_bay_sees_the_same_geometry() {
    let scene = ObjectScene::generate(&small(2)).expect("scene");
    let bay = std::f64::consts::TAU / BAYS as f64;
    let mut differ_half = 0usize;
    let mut rays = 0usize;
    for cam in &scene.cameras {
        // World turned about z by `angle`: the camera's pose composed with the
        // inverse turn, so the camera moves round the axis with its view.
        let turned = |angle: f64| {
            let mut c = cam.clone();
            let turn = Rigid3::from_rotation_matrix(
                Rotation3::from_axis_angle(&Vector3::z_axis(), -angle).matrix(),
                Vector3::zeros(),
            );
            c.cam_from_world = cam.cam_from_world.compose(&turn);
            c
        };
        let (one, half) = (turned(bay), turned(0.5 * bay));
        assert!(
            (one.center_in_world().z - cam.center_in_world().z).abs() < 1e-9
                && (one.center_in_world().norm() - cam.center_in_world().norm()).abs() < 1e-9,
            "the turn keeps the camera's height and distance"
        );
        for gy in 0..30 {
            for gx in 0..40 {
                let (x, y) = (
                    (f64::from(gx) + 0.5) / 40.0 * f64::from(cam.width),
                    (f64::from(gy) + 0.5) / 30.0 * f64::from(cam.height),
                );
                let hit = |c: &tiepoint::synthetic::render::RenderCamera| {
                    scene.cast(&c.center_in_world(), &c.ray_in_world(x, y))
                };
                let (h0, h1, hh) = (hit(cam), hit(&one), hit(&half));
                rays += 1;
                match (h0, h1) {
                    (None, None) => {}
                    (Some(a), Some(b)) => {
                        assert!((a.t - b.t).abs() < 1e-6, "depth {} vs {}", a.t, b.t);
                        assert_eq!(next_bay(a.part), b.part, "at ({x}, {y})");
                    }
                    (a, b) => panic!("{}: one hit, one miss: {a:?} {b:?}", cam.name),
                }
                let same = match (h0, hh) {
                    (Some(a), Some(b)) => (a.t - b.t).abs() < 1e-6,
                    (None, None) => true,
                    _ => false,
                };
                if !same {
                    differ_half += 1;
                }
            }
        }
    }
    // Half a bay moves columns to where gaps were: many rays see another depth.
    assert!(
        differ_half * 20 > rays,
        "half a bay changed only {differ_half} of {rays} rays"
    );
}

#[test]
fn synth_cli_writes_the_object_scene_eval_model_reads() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("object");
    let s = out.to_str().expect("UTF-8");
    tiepoint_ok(&[
        "synth",
        "--scene",
        "object",
        "--output_path",
        s,
        "--width",
        "200",
        "--height",
        "150",
        "--num_views",
        "8",
        "--supersampling",
        "1",
    ]);
    let gt = out.join("gt");
    let model = read_model(&gt).expect("gt");
    assert_eq!(model.images.len(), 8);
    for image in model.images.values() {
        assert!(
            out.join("images").join(&image.name).is_file(),
            "{}",
            image.name
        );
    }
    let g = gt.to_str().expect("UTF-8");
    let report = tiepoint_ok(&["eval", "model", "--input_path", g, "--gt_path", g]);
    assert!(!report.trim().is_empty());
}
