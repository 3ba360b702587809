//! End to end: a synthetic scene turned into detector-free-like per-pair matches →
//! a track strategy → the writer (tiepoint's RANSAC) → a COLMAP 3.8 database →
//! `colmap mapper` (Debian's COLMAP 3.8, unmodified, default options).
//!
//! The per-pair matches are the scene's exact correspondences with independent
//! Gaussian jitter (σ = 0.3 px) per pair and per image, so one 3D point's keypoint in
//! an image differs from pair to pair, as with detector-free matchers. With `none`
//! every track has length 2 and the mapper cannot chain images; with `connect` the
//! points within 1 px are merged and the mapper registers every image. The mean track
//! length comes from `colmap model_analyzer`.
//!
//! Also checked: switching strategy on the same database rewrites keypoints, matches
//! and geometries (with explicit overwrite) and leaves cameras and images untouched;
//! without overwrite nothing is changed.
//!
//! Needs `colmap` (`apt-get install -y colmap`, or `bash colmap_scripts/setup.sh`):
//! when it is missing the mapper test fails under `CI=true` and otherwise prints a
//! notice and returns.
mod support;

use std::path::Path;
use std::process::Command;

use support::{analyzer_value, colmap, path_str as s, run_colmap_text as colmap_run};
use tiepoint::colmap::database::{CameraRecord, Database, ImageRecord, TwoViewConfig};
use tiepoint::colmap::CameraModel;
use tiepoint::synthetic::{CameraSpec, Scene, SceneOptions};
use tiepoint::tracks::{
    apply, write_tracked, PairMatches, TrackStats, TrackStrategy, VerifyOptions,
};
use tiepoint::util::rng::Rng;

/// The default scene with distortion-free cameras: the fundamental matrix then
/// models the pairs exactly, so RANSAC at 1 px keeps the jittered matches.
fn pinhole_scene(seed: u64, aerial: usize, ground: usize) -> Scene {
    Scene::generate(&SceneOptions {
        seed,
        num_aerial_images: aerial,
        num_ground_images: ground,
        aerial_cameras: vec![CameraSpec {
            model: CameraModel::SimplePinhole,
            width: 1200,
            height: 900,
            params: vec![1050.0, 600.0, 450.0],
        }],
        ground_cameras: vec![CameraSpec {
            model: CameraModel::Pinhole,
            width: 1024,
            height: 768,
            params: vec![820.0, 822.0, 510.5, 386.0],
        }],
        ..SceneOptions::default()
    })
    .expect("scene")
}

/// The scene's correspondences as a detector-free matcher would report them.
fn jittered_matches(scene: &Scene, sigma: f64, seed: u64) -> Vec<PairMatches> {
    let rec = &scene.reconstruction;
    let mut rng = Rng::new(seed);
    let mut pairs = Vec::new();
    for (&(id1, id2), corr) in &scene.correspondences {
        let (im1, im2) = (&rec.images[&id1], &rec.images[&id2]);
        let size = |id: u32| {
            let c = &rec.cameras[&rec.images[&id].camera_id];
            [c.width as u32, c.height as u32]
        };
        let (s1, s2) = (size(id1), size(id2));
        let jitter = |rng: &mut Rng, xy: [f64; 2], size: [u32; 2]| -> [f32; 2] {
            [
                (xy[0] + sigma * rng.normal()).clamp(0.0, f64::from(size[0])) as f32,
                (xy[1] + sigma * rng.normal()).clamp(0.0, f64::from(size[1])) as f32,
            ]
        };
        let mut p = PairMatches {
            image_id1: id1,
            image_id2: id2,
            size1: s1,
            size2: s2,
            points1: Vec::with_capacity(corr.len()),
            points2: Vec::with_capacity(corr.len()),
            confidence: Vec::with_capacity(corr.len()),
        };
        for m in corr {
            p.points1
                .push(jitter(&mut rng, im1.points2d[m[0] as usize].xy, s1));
            p.points2
                .push(jitter(&mut rng, im2.points2d[m[1] as usize].xy, s2));
            p.confidence.push(rng.range(0.3, 1.0) as f32);
        }
        pairs.push(p);
    }
    pairs
}

/// Cameras and images of the scene, as `tiepoint match` creates them before matching.
fn database_with_images(path: &Path, scene: &Scene) -> Database {
    let mut db = Database::create(path).expect("creating the database");
    let rec = &scene.reconstruction;
    let mut w = db.writer(false).expect("writer");
    for c in rec.cameras.values() {
        w.write_camera(&CameraRecord {
            camera_id: c.camera_id,
            model: c.model,
            width: c.width,
            height: c.height,
            params: c.params.clone(),
            prior_focal_length: false,
        })
        .expect("camera");
    }
    for im in rec.images.values() {
        w.write_image(&ImageRecord {
            image_id: im.image_id,
            name: im.name.clone(),
            camera_id: im.camera_id,
            priors: None,
        })
        .expect("image");
    }
    w.commit().expect("commit");
    db
}

struct Mapped {
    registered: usize,
    models: usize,
    mean_track_length: Option<f64>,
    points: usize,
}

/// Runs the mapper; `None` when it found no model at all (it then exits with an
/// error, "failed to create sparse model").
fn map(colmap: &Path, db: &Path, work: &Path, name: &str) -> Mapped {
    let images = work.join("images");
    std::fs::create_dir_all(&images).expect("images folder");
    let sparse = work.join(format!("sparse-{name}"));
    std::fs::create_dir_all(&sparse).expect("sparse folder");
    let out = Command::new(colmap)
        .args([
            "mapper",
            "--database_path",
            s(db),
            "--image_path",
            s(&images),
            "--output_path",
            s(&sparse),
        ])
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .expect("spawning colmap");
    let text =
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        assert!(
            text.contains("failed to create sparse model"),
            "colmap mapper failed for another reason ({}):\n{text}",
            out.status
        );
    }
    let models = (0..)
        .take_while(|i| sparse.join(i.to_string()).is_dir())
        .count();
    if models == 0 {
        return Mapped {
            registered: 0,
            models,
            mean_track_length: None,
            points: 0,
        };
    }
    let text = colmap_run(colmap, &["model_analyzer", "--path", s(&sparse.join("0"))]);
    Mapped {
        registered: analyzer_value(&text, "Registered images:") as usize,
        models,
        mean_track_length: Some(analyzer_value(&text, "Mean track length:")),
        points: analyzer_value(&text, "Points:") as usize,
    }
}

#[test]
fn connect_registers_every_image_where_none_fragments() {
    let Some(colmap) = colmap() else { return };
    let scene = pinhole_scene(5, 8, 12);
    let n_images = scene.reconstruction.images.len();
    let pairs = jittered_matches(&scene, 0.3, 11);
    let dir = tempfile::tempdir().expect("temp dir");
    let options = VerifyOptions::default();

    let mut results = Vec::new();
    for strategy in [TrackStrategy::None, TrackStrategy::default()] {
        let db_path = dir.path().join(format!("{strategy}.db").replace(':', "_"));
        let mut db = database_with_images(&db_path, &scene);
        let tracked = apply(strategy, &pairs).expect("strategy");
        let summary = write_tracked(&mut db, &tracked, &options, false).expect("writing");
        let stats = TrackStats::new(strategy, &tracked, &summary);
        println!("{stats}");
        // Verification keeps nearly all of the jittered (outlier-free) matches, with an
        // epipolar error of the order of the jitter.
        assert!(stats.inliers as f64 > 0.9 * stats.matches as f64, "{stats}");
        let e = stats.mean_epipolar_error_px.expect("an F per pair");
        assert!(e > 0.05 && e < 0.6, "{stats}");
        drop(db);
        let mapped = map(
            &colmap,
            &db_path,
            dir.path(),
            &strategy.to_string().replace(':', "_"),
        );
        println!(
            "{strategy}: {} models, {} of {n_images} images registered in model 0, {} points, mean track length {:?}",
            mapped.models, mapped.registered, mapped.points, mapped.mean_track_length
        );
        results.push(mapped);
    }
    let (none, connect) = (&results[0], &results[1]);
    assert_eq!(connect.models, 1, "connect split the scene");
    assert_eq!(connect.registered, n_images);
    let connect_len = connect.mean_track_length.expect("a model");
    // `none` gives tracks of length 2 at most; no model at all counts as worse.
    let none_len = none.mean_track_length.unwrap_or(0.0);
    assert!(none_len <= 2.0 + 1e-9, "none: mean track length {none_len}");
    assert!(
        connect_len > none_len + 1.0,
        "connect {connect_len} vs none {none_len}"
    );
}

/// Switching strategy rewrites keypoints, matches and geometries only with overwrite;
/// cameras and images are never touched. No colmap needed.
#[test]
fn switching_strategy_needs_overwrite_and_keeps_cameras_and_images() {
    let scene = pinhole_scene(2, 3, 3);
    let pairs = jittered_matches(&scene, 0.3, 1);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("db.db");
    let mut db = database_with_images(&path, &scene);
    let cameras = db.cameras().unwrap();
    let images = db.images().unwrap();
    let options = VerifyOptions::default();

    let none = apply(TrackStrategy::None, &pairs).unwrap();
    write_tracked(&mut db, &none, &options, false).unwrap();
    let connect = apply(TrackStrategy::default(), &pairs).unwrap();
    let e = write_tracked(&mut db, &connect, &options, false).unwrap_err();
    assert!(e.to_string().contains("--overwrite"), "{e}");
    // Unchanged after the refused write.
    let id = *none.keypoints.keys().next().unwrap();
    assert_eq!(
        db.keypoints(id).unwrap().unwrap().rows(),
        none.keypoints[&id].len()
    );

    let summary = write_tracked(&mut db, &connect, &options, true).unwrap();
    assert!(summary.report.replaced > 0);
    assert_eq!(db.cameras().unwrap(), cameras);
    assert_eq!(db.images().unwrap(), images);
    for (id, kps) in &connect.keypoints {
        let stored = db.keypoints(*id).unwrap().unwrap();
        assert_eq!(stored.rows(), kps.len(), "image {id}");
        assert_eq!(stored.xy(0), kps.first().copied());
    }
    for (p, v) in connect.pairs.iter().zip(&summary.verifications) {
        assert_eq!(
            db.matches(p.image_id1, p.image_id2).unwrap().unwrap(),
            p.matches
        );
        let g = db
            .two_view_geometry(p.image_id1, p.image_id2)
            .unwrap()
            .unwrap();
        assert_eq!(g.inlier_matches, v.geometry.inlier_matches);
        assert_eq!(g.config, TwoViewConfig::Uncalibrated);
        assert!(g.f.is_some());
        // Stored inliers index valid keypoints, one-to-one.
        let n1 = connect.keypoints[&p.image_id1].len() as u32;
        assert!(g.inlier_matches.iter().all(|m| m[0] < n1));
    }

    // Calibrated verification: config 2 with E, F and a pose.
    let summary = write_tracked(
        &mut db,
        &connect,
        &VerifyOptions {
            calibrated: true,
            ..options
        },
        true,
    )
    .unwrap();
    let p = &connect.pairs[0];
    let g = db
        .two_view_geometry(p.image_id1, p.image_id2)
        .unwrap()
        .unwrap();
    assert_eq!(g.config, TwoViewConfig::Calibrated);
    assert!(g.e.is_some() && g.f.is_some() && g.cam2_from_cam1.is_some());
    assert!(summary.verifications[0].num_inliers() as f64 > 0.9 * p.matches.len() as f64);
}
