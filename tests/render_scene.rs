//! The rendered aerial-ground scene (`tiepoint::synthetic::render`, `tiepoint synth`):
//! geometry checked against the pixels, determinism, and the ground truth files read
//! back by COLMAP itself.
//!
//! - `building_silhouette_lands_where_the_gt_model_projects_it`: the top edge of a
//!   facade seen from the street against the sky is located in the rendered image
//!   (sub-pixel, the 50% crossing of a perpendicular luminance profile) and compared
//!   with the projection of the building's 3D corners through the ground truth written
//!   to `gt/` (parsed here, projected with the pinhole formula and COLMAP's pixel
//!   convention, first pixel centre at 0.5). An off-by-half-pixel convention error
//!   or a pose written wrongly moves the edge by at least 0.5 px; the bound is 0.2 px.
//! - `same_seed_gives_identical_bytes`: two renders of one seed give the same image,
//!   model and PLY bytes; another seed gives other images.
//! - `synth_cli_renders_a_smaller_scene_…`: `tiepoint synth --width 400 --height 300
//!   --num_aerial 6 --num_ground 6` writes 12 images with the fields of view of the
//!   800x600 scene (focal lengths halved, the ground lens 72°).
//! - `street_level_cameras_see_facades_at_the_papers_…`: the facade GSD ratio aerial
//!   / ground of seeds 0–5 against the paper's 1.45–2.1 (decision 180).
//! - `the_walk_draws_again_a_street_view_two_more_views_do_not_see`: the capture
//!   check holds on seeds 0–5, and on seed 0 it changes g02 and nothing else.
//! - `colmap_model_converter_reads_the_gt_model`: `colmap model_converter` converts
//!   `gt/` to BIN, and the poses read back equal the scene's.
//!
//! Needs `colmap` for the last test (`apt-get install -y colmap`): without it the test
//! prints a notice and returns, except under `CI=true`, where it fails.
mod support;

use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use support::{colmap, tiepoint_ok};
use tiepoint::colmap::model::ply::read_ply;
use tiepoint::colmap::model::read_model;
use tiepoint::synthetic::render::{write_scene_files, RenderOptions, RenderScene};

/// A small scene: few, small images, so the tests stay quick.
fn small_options(seed: u64) -> RenderOptions {
    RenderOptions {
        seed,
        supersampling: 1,
        num_aerial: 2,
        num_ground: 2,
        surface_spacing: 1.0,
        ground_extent: 20.0,
        // Two street-level views cannot pass the capture check (two more views).
        min_supported_share: 0.0,
        ..RenderOptions::scaled(160, 120)
    }
}

/// Pose and intrinsics of one image parsed from the text model (independent of
/// tiepoint's readers): (name, camera_id, qvec, tvec) and camera_id -> (f, cx, cy).
struct GtText {
    images: Vec<(String, u32, [f64; 4], [f64; 3])>,
    cameras: Vec<(u32, [f64; 3])>,
}

fn parse_gt_text(dir: &Path) -> GtText {
    let cams = std::fs::read_to_string(dir.join("cameras.txt")).expect("cameras.txt");
    let mut cameras = Vec::new();
    for line in cams
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let t: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(t[1], "PINHOLE", "{line}");
        let v: Vec<f64> = t[4..8].iter().map(|x| x.parse().expect("number")).collect();
        assert_eq!(v[0], v[1], "square pixels: {line}");
        cameras.push((t[0].parse().expect("id"), [v[0], v[2], v[3]]));
    }
    let imgs = std::fs::read_to_string(dir.join("images.txt")).expect("images.txt");
    let mut images = Vec::new();
    let mut lines = imgs.lines().filter(|l| !l.starts_with('#'));
    while let Some(line) = lines.next() {
        if line.trim().is_empty() {
            continue;
        }
        let t: Vec<&str> = line.split_whitespace().collect();
        let n: Vec<f64> = t[1..8].iter().map(|x| x.parse().expect("number")).collect();
        images.push((
            t[9].to_string(),
            t[8].parse().expect("camera id"),
            [n[0], n[1], n[2], n[3]],
            [n[4], n[5], n[6]],
        ));
        // The (empty) 2D point line.
        lines.next();
    }
    GtText { images, cameras }
}

fn project(gt: &GtText, image: usize, p: &Vector3<f64>) -> Option<[f64; 2]> {
    let (_, cam_id, q, t) = &gt.images[image];
    let [f, cx, cy] = gt
        .cameras
        .iter()
        .find(|(id, _)| id == cam_id)
        .expect("camera")
        .1;
    let r = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    let pc = r * p + Vector3::from(*t);
    (pc.z > 0.1).then(|| [f * pc.x / pc.z + cx, f * pc.y / pc.z + cy])
}

/// Luminance at COLMAP coordinates (x, y): bilinear between pixel centres, which are
/// at (col + 0.5, row + 0.5).
fn luminance(img: &image::RgbImage, x: f64, y: f64) -> Option<f64> {
    let (u, v) = (x - 0.5, y - 0.5);
    let (c0, r0) = (u.floor(), v.floor());
    if c0 < 0.0
        || r0 < 0.0
        || c0 + 1.0 >= f64::from(img.width())
        || r0 + 1.0 >= f64::from(img.height())
    {
        return None;
    }
    let l = |c: f64, r: f64| {
        let p = img.get_pixel(c as u32, r as u32).0;
        0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2])
    };
    let (fx, fy) = (u - c0, v - r0);
    Some(
        (1.0 - fy) * ((1.0 - fx) * l(c0, r0) + fx * l(c0 + 1.0, r0))
            + fy * ((1.0 - fx) * l(c0, r0 + 1.0) + fx * l(c0 + 1.0, r0 + 1.0)),
    )
}

fn is_sky(img: &image::RgbImage, x: f64, y: f64) -> bool {
    if x < 0.0 || y < 0.0 || x >= f64::from(img.width()) || y >= f64::from(img.height()) {
        return false;
    }
    let p = img.get_pixel(x as u32, y as u32).0;
    // The sky gradient is blue-dominant; walls, roofs and parapets are not.
    i32::from(p[2]) > i32::from(p[0]) + 15
}

#[test]
fn building_silhouette_lands_where_the_gt_model_projects_it() {
    let options = RenderOptions {
        supersampling: 4,
        ..RenderOptions::default()
    };
    let scene = RenderScene::generate(&options).expect("scene");
    let dir = tempfile::tempdir().expect("temp dir");
    tiepoint::colmap::model::write_model(
        &scene.ground_truth(),
        &dir.path().join("gt"),
        tiepoint::colmap::model::ModelFormat::Text,
        false,
    )
    .expect("gt");
    let gt = parse_gt_text(&dir.path().join("gt"));
    // Top edges of the facades facing each ground camera, projected through the GT.
    let (w, h) = (f64::from(options.width), f64::from(options.height));
    let mut candidates: Vec<(f64, usize, Vec<([f64; 2], [f64; 2])>)> = Vec::new();
    for (i, (name, ..)) in gt.images.iter().enumerate() {
        if !name.starts_with("ground/") {
            continue;
        }
        let cam = scene
            .cameras
            .iter()
            .find(|c| &c.name == name)
            .expect("camera");
        let centre = cam.center_in_world();
        let mut segments = Vec::new();
        let mut length = 0.0;
        for b in &scene.buildings {
            let c = b.corners_in_world();
            for e in 0..4 {
                let (p, q) = (c[4 + e], c[4 + (e + 1) % 4]);
                // Outward normal of the facade under this edge.
                let mid = (p + q) * 0.5;
                let centre_b = Vector3::new(b.center[0], b.center[1], mid.z);
                if (mid - centre_b).dot(&(centre - mid)) <= 0.0 {
                    continue;
                }
                let (Some(a), Some(bb)) = (project(&gt, i, &p), project(&gt, i, &q)) else {
                    continue;
                };
                let inside =
                    |x: [f64; 2]| x[0] > 5.0 && x[0] < w - 5.0 && x[1] > 5.0 && x[1] < h - 5.0;
                if inside(a) && inside(bb) {
                    length += ((a[0] - bb[0]).powi(2) + (a[1] - bb[1]).powi(2)).sqrt();
                    segments.push((a, bb));
                }
            }
        }
        candidates.push((length, i, segments));
    }
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0));
    // The ground images with the longest facade top edges in view, until one shows
    // enough of them against the sky (others hide them behind nearer buildings).
    let mut checked = 0;
    for (length, image_index, segments) in candidates.into_iter().take(6) {
        if length < 100.0 {
            break;
        }
        let name = &gt.images[image_index].0;
        let cam_index = scene
            .cameras
            .iter()
            .position(|c| &c.name == name)
            .expect("camera");
        let img = scene.render(cam_index);

        let mut offsets = Vec::new();
        for (a, b) in &segments {
            let d = [b[0] - a[0], b[1] - a[1]];
            let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
            // Unit normal pointing up in the image (towards the sky).
            let mut n = [-d[1] / len, d[0] / len];
            if n[1] > 0.0 {
                n = [-n[0], -n[1]];
            }
            let steps = (len * 0.6) as usize;
            for k in 0..steps {
                let s = 0.2 + 0.6 * k as f64 / steps as f64;
                let m = [a[0] + s * d[0], a[1] + s * d[1]];
                // Only where sky is above and the wall below (no building behind).
                let at = |o: f64| [m[0] + o * n[0], m[1] + o * n[1]];
                let above = at(4.0);
                let below = at(-4.0);
                if !is_sky(&img, above[0], above[1]) || is_sky(&img, below[0], below[1]) {
                    continue;
                }
                let (Some(l_sky), Some(l_wall)) = (
                    luminance(&img, above[0], above[1]),
                    luminance(&img, below[0], below[1]),
                ) else {
                    continue;
                };
                if (l_sky - l_wall).abs() < 15.0 {
                    continue;
                }
                let half = 0.5 * (l_sky + l_wall);
                // Walk from the wall side towards the sky and find the 50% crossing.
                let mut prev = (-3.0, luminance(&img, at(-3.0)[0], at(-3.0)[1]));
                let mut found = None;
                let mut o = -3.0;
                while o < 3.0 {
                    o += 0.05;
                    let p = at(o);
                    let l = luminance(&img, p[0], p[1]);
                    if let (Some(l0), Some(l1)) = (prev.1, l) {
                        if (l0 - half) * (l1 - half) <= 0.0 && l0 != l1 {
                            found = Some(prev.0 + (o - prev.0) * (half - l0) / (l1 - l0));
                            break;
                        }
                    }
                    prev = (o, l);
                }
                if let Some(f) = found {
                    offsets.push(f);
                }
            }
        }
        if offsets.len() < 30 {
            continue;
        }
        let mean = offsets.iter().sum::<f64>() / offsets.len() as f64;
        let mut sorted = offsets.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        assert!(
        mean.abs() < 0.2 && median.abs() < 0.2,
        "{name}: rendered silhouette is {mean:.3} px (median {median:.3}) from the GT projection over {} samples",
        offsets.len()
    );
        checked += 1;
        break;
    }
    assert_eq!(
        checked, 1,
        "no ground image shows a facade top edge against the sky"
    );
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
fn same_seed_gives_identical_bytes() {
    // The library with small options (quick), twice, and once with another seed.
    let dir = tempfile::tempdir().expect("temp dir");
    let mut trees = Vec::new();
    for (k, seed) in [(0, 7u64), (1, 7), (2, 8)] {
        let out = dir.path().join(format!("run{k}"));
        std::fs::create_dir(&out).expect("mkdir");
        let scene = RenderScene::generate(&small_options(seed)).expect("scene");
        write_scene_files(&scene, &out, |_, _| {}).expect("write");
        trees.push(files_under(&out));
    }
    assert_eq!(trees[0].len(), 4 + 3 + 1, "4 images, 3 model files, 1 PLY");
    assert_eq!(trees[0], trees[1], "one seed, different bytes");
    let image_bytes = |t: &Vec<(PathBuf, Vec<u8>)>| -> Vec<Vec<u8>> {
        t.iter()
            .filter(|(p, _)| p.starts_with("images"))
            .map(|(_, b)| b.clone())
            .collect()
    };
    for (a, b) in image_bytes(&trees[0])
        .iter()
        .zip(image_bytes(&trees[2]).iter())
    {
        assert_ne!(a, b, "another seed rendered an identical image");
    }
    // The PLY is the GT surface: every point on the ground or on a building.
    let scene = RenderScene::generate(&small_options(7)).expect("scene");
    let cloud = read_ply(&dir.path().join("run0/gt_surface.ply")).expect("ply");
    assert!(cloud.points.len() > 1000);
    for p in &cloud.points {
        let v = Vector3::from(*p);
        let on_building = scene.buildings.iter().any(|b| {
            let l = b.to_local(&v);
            let (hx, hy) = (b.half_size[0] + 1e-4, b.half_size[1] + 1e-4);
            let inside =
                l.x.abs() <= hx && l.y.abs() <= hy && l.z >= -1e-4 && l.z <= b.height + 1e-4;
            let on_face = (l.x.abs() - b.half_size[0]).abs() < 1e-3
                || (l.y.abs() - b.half_size[1]).abs() < 1e-3
                || (l.z - b.height).abs() < 1e-3;
            inside && on_face
        });
        assert!(
            on_building || p[2].abs() < 1e-6,
            "PLY point {p:?} is on no surface"
        );
    }
}

#[test]
fn synth_cli_renders_a_smaller_scene_with_the_same_fields_of_view_and_refuses_to_overwrite() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("scene");
    let s = out.to_str().expect("UTF-8");
    // 12 images at 400x300 at one ray per pixel: the files the demo reads, at a
    // size for tests.
    tiepoint_ok(&[
        "synth",
        "--output_path",
        s,
        "--seed",
        "1",
        "--supersampling",
        "1",
        "--width",
        "400",
        "--height",
        "300",
        "--num_aerial",
        "6",
        "--num_ground",
        "6",
    ]);
    let model = read_model(&out.join("gt")).expect("gt model");
    assert_eq!(model.images.len(), 12);
    let aerial = model
        .images
        .values()
        .filter(|i| i.name.starts_with("aerial/"))
        .count();
    assert_eq!(aerial, 6);
    for image in model.images.values() {
        let p = out.join("images").join(&image.name);
        let img = image::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!((img.width(), img.height()), (400, 300));
        // The horizontal field of view of the 800 px scene: the focal halves.
        let cam = &model.cameras[&image.camera_id];
        let full = RenderOptions::default();
        let expected = if image.name.starts_with("aerial/") {
            full.aerial_focal
        } else {
            full.ground_focal
        };
        assert!(
            (cam.params[0] - 0.5 * expected).abs() < 1e-9,
            "{}",
            image.name
        );
        if image.name.starts_with("ground/") {
            // 72°: (width / 2) / tan(36°).
            let fov = 2.0 * (200.0 / cam.params[0]).atan().to_degrees();
            assert!((fov - 72.0).abs() < 1e-9, "ground field of view {fov}");
        }
    }
    assert!(out.join("gt_surface.ply").is_file());
    let status = Command::new(env!("CARGO_BIN_EXE_tiepoint"))
        .args(["synth", "--output_path", s, "--seed", "2"])
        .output()
        .expect("spawn");
    assert_eq!(status.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&status.stderr).contains("--overwrite"));
}

#[test]
fn colmap_model_converter_reads_the_gt_model() {
    let Some(colmap) = colmap() else { return };
    let dir = tempfile::tempdir().expect("temp dir");
    let scene = RenderScene::generate(&small_options(3)).expect("scene");
    write_scene_files(&scene, dir.path(), |_, _| {}).expect("write");
    let bin = dir.path().join("gt_bin");
    std::fs::create_dir(&bin).expect("mkdir");
    let out = Command::new(colmap)
        .args(["model_converter", "--input_path"])
        .arg(dir.path().join("gt"))
        .arg("--output_path")
        .arg(&bin)
        .args(["--output_type", "BIN"])
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .expect("spawning colmap");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let model = read_model(&bin).expect("BIN model written by colmap");
    assert_eq!(model.images.len(), scene.cameras.len());
    for cam in &scene.cameras {
        let image = model
            .images
            .values()
            .find(|i| i.name == cam.name)
            .expect("image by name");
        let pose = image.cam_from_world();
        let dc = (pose.camera_center_in_world() - cam.center_in_world()).norm();
        assert!(dc < 1e-6, "{}: centre off by {dc}", cam.name);
        let c = &model.cameras[&image.camera_id];
        assert_eq!(c.params[0], cam.focal);
        assert_eq!(
            [c.params[2], c.params[3]],
            [0.5 * f64::from(cam.width), 0.5 * f64::from(cam.height)]
        );
    }
}

#[test]
fn street_level_cameras_see_facades_at_the_papers_aerial_ground_detail_ratio() {
    // The documented geometry of the default scene (render module docs, decision
    // 180): ground cameras on the ring road stay on the pavement, a few metres from
    // the nearest building, and the facade ground sampling distance near the image
    // centres, aerial over ground (medians by ray casting), has its median over seeds
    // 0-5 within 10 % of 1.745, the geometric centre of the paper's four
    // aerial-ground datasets (1.45-2.1x, its Table 1), and most seeds inside that
    // range. The layout spreads the distance ratio across seeds by more than the
    // range's width (factor 1.45), so not every seed can be inside it.
    let mut nearest = f64::INFINITY;
    let mut ratios = Vec::new();
    for seed in 0..6 {
        let scene = RenderScene::generate(&RenderOptions {
            seed,
            ..RenderOptions::default()
        })
        .expect("scene");
        for cam in scene.cameras.iter().filter(|c| !c.aerial) {
            let c = cam.center_in_world();
            for b in &scene.buildings {
                nearest = nearest.min(b.footprint_distance(&c));
            }
        }
        // Metres per pixel across the line of sight, distance over focal (as the
        // docs state it; obliquity aside), near the image centres.
        let aerial = scene.facade_gsd(true);
        let ground = scene.facade_gsd(false);
        assert!(
            !aerial.is_empty() && !ground.is_empty(),
            "seed {seed}: no facade hits"
        );
        let median = |v: &[f64]| v[v.len() / 2];
        let ratio = median(&aerial) / median(&ground);
        eprintln!(
            "seed {seed}: facade GSD aerial median {:.1} cm, ground median {:.1} cm (range {:.1}-{:.1}), ratio {ratio:.2}",
            100.0 * median(&aerial),
            100.0 * median(&ground),
            100.0 * ground[0],
            100.0 * ground[ground.len() - 1]
        );
        ratios.push(ratio);
    }
    eprintln!("nearest building to a ground camera: {nearest:.2} m");
    assert!(
        nearest >= 4.0,
        "a ground camera stands {nearest:.2} m from a building, off the pavement"
    );
    let mut sorted = ratios.clone();
    sorted.sort_by(f64::total_cmp);
    let median = 0.5 * (sorted[2] + sorted[3]);
    let centre = (1.45f64 * 2.1).sqrt();
    eprintln!("median ratio {median:.3} (paper's centre {centre:.3})");
    assert!(
        (median / centre - 1.0).abs() <= 0.10,
        "median aerial/ground GSD ratio {median:.3}"
    );
    let inside = ratios.iter().filter(|r| (1.45..=2.1).contains(*r)).count();
    assert!(
        inside >= 4,
        "{inside} of 6 seeds inside 1.45-2.1: {ratios:?}"
    );
    for r in ratios {
        assert!(r > 1.0, "aerial views finer than ground views: {r:.2}");
    }
}

#[test]
fn the_walk_draws_again_a_street_view_two_more_views_do_not_see() {
    // The capture check (render module docs): over seeds 0-5 every street-level view
    // has at least 10 % of its facade seen well by two more views. On seed 0 without
    // the check, g02 looks at a wall few views see well (below the 10 % threshold);
    // the check draws g02 again and changes no other camera.
    for seed in 0..6 {
        let scene = RenderScene::generate(&RenderOptions {
            seed,
            ..RenderOptions::default()
        })
        .expect("scene");
        for (i, cam) in scene.cameras.iter().enumerate() {
            if cam.aerial {
                continue;
            }
            let share = scene.supported_share(i);
            eprintln!("seed {seed} {}: {:.0} %", cam.name, 100.0 * share);
            assert!(share >= 0.10, "seed {seed} {}: {share:.3}", cam.name);
        }
    }
    let unchecked = RenderScene::generate(&RenderOptions {
        min_supported_share: 0.0,
        ..RenderOptions::default()
    })
    .expect("scene");
    let checked = RenderScene::generate(&RenderOptions::default()).expect("scene");
    let g02 = unchecked
        .cameras
        .iter()
        .position(|c| c.name == "ground/g02.png")
        .expect("g02");
    assert!(unchecked.supported_share(g02) < 0.10);
    assert!(checked.supported_share(g02) >= 0.10);
    for (i, (a, b)) in unchecked.cameras.iter().zip(&checked.cameras).enumerate() {
        assert_eq!(a.name, b.name);
        if i == g02 {
            assert_ne!(a, b, "g02 was not drawn again");
        } else {
            assert_eq!(a, b, "{} changed", a.name);
        }
    }
    assert_eq!(unchecked.buildings, checked.buildings);
}
