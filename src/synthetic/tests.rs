//! Tests of the synthetic scene. Projections are checked with formulas written out
//! here (the pinhole matrix `K [R | t]` from the quaternion, the epipolar constraint
//! through COLMAP's iterative undistortion), not by calling the generator's own path.
use std::collections::BTreeSet;

use super::*;
use crate::colmap::{CameraModel, Image, Reconstruction};

fn scene(options: &SceneOptions) -> Scene {
    match Scene::generate(options) {
        Ok(scene) => scene,
        Err(err) => panic!("scene generation failed: {err}"),
    }
}

/// Rotation matrix of a unit quaternion (w, x, y, z), the textbook formula.
fn rotation_rows(q: [f64; 4]) -> [[f64; 3]; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [w, x, y, z] = [q[0] / n, q[1] / n, q[2] / n, q[3] / n];
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn cam_from_world(image: &Image, p: [f64; 3]) -> [f64; 3] {
    let r = rotation_rows(image.qvec);
    let mut out = [0.0; 3];
    for i in 0..3 {
        out[i] = r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + image.tvec[i];
    }
    out
}

/// Pixel of a point through a distortion-free camera: `K [R | t] X`.
fn pinhole_pixel(rec: &Reconstruction, image: &Image, p: [f64; 3]) -> [f64; 2] {
    let cam = &rec.cameras[&image.camera_id];
    let (fx, fy, cx, cy) = match cam.model {
        CameraModel::SimplePinhole => (cam.params[0], cam.params[0], cam.params[1], cam.params[2]),
        CameraModel::Pinhole => (cam.params[0], cam.params[1], cam.params[2], cam.params[3]),
        other => panic!("not a pinhole model: {other:?}"),
    };
    let c = cam_from_world(image, p);
    [fx * c[0] / c[2] + cx, fy * c[1] / c[2] + cy]
}

fn is_pinhole(model: CameraModel) -> bool {
    matches!(model, CameraModel::SimplePinhole | CameraModel::Pinhole)
}

#[test]
fn default_scene_has_several_models_and_aerial_and_ground_views() {
    let s = scene(&SceneOptions::default());
    let rec = &s.reconstruction;
    let models: BTreeSet<_> = rec.cameras.values().map(|c| c.model).collect();
    assert!(models.len() >= 4, "models: {models:?}");
    assert_eq!(s.aerial_image_ids.len(), 8);
    assert_eq!(s.ground_image_ids.len(), 12);
    assert_eq!(rec.images.len(), 20);
    for image in rec.images.values() {
        let tracked = image
            .points2d
            .iter()
            .filter(|p| p.point3d_id.is_some())
            .count();
        assert!(
            tracked >= 100,
            "{} sees only {tracked} tracked points",
            image.name
        );
    }
    let aerial_ground = s
        .correspondences
        .keys()
        .filter(|(a, b)| s.is_aerial(*a) != s.is_aerial(*b))
        .count();
    assert!(
        aerial_ground >= 10,
        "only {aerial_ground} aerial-ground pairs"
    );
    // Aerial images are far higher than ground ones.
    for id in &s.aerial_image_ids {
        let image = &rec.images[id];
        let r = rotation_rows(image.qvec);
        let z: f64 = -(0..3).map(|i| r[i][2] * image.tvec[i]).sum::<f64>();
        assert!(z > 50.0, "aerial camera {} at height {z}", image.name);
    }
    for id in &s.ground_image_ids {
        let image = &rec.images[id];
        let r = rotation_rows(image.qvec);
        let z: f64 = -(0..3).map(|i| r[i][2] * image.tvec[i]).sum::<f64>();
        assert!(
            (z - 1.6).abs() < 1e-9,
            "ground camera {} at height {z}",
            image.name
        );
    }
}

#[test]
fn same_seed_same_scene_other_seed_other_scene() {
    let a = scene(&SceneOptions::default());
    let b = scene(&SceneOptions::default());
    assert_eq!(a.reconstruction, b.reconstruction);
    assert_eq!(a.correspondences, b.correspondences);
    assert_eq!(a.buildings, b.buildings);
    let c = scene(&SceneOptions {
        seed: 7,
        ..SceneOptions::default()
    });
    assert_ne!(a.buildings, c.buildings);
    assert_ne!(a.reconstruction.points3d, c.reconstruction.points3d);
}

#[test]
fn pinhole_keypoints_are_exact_projections_inside_the_image() {
    let s = scene(&SceneOptions::default());
    let rec = &s.reconstruction;
    let mut checked = 0;
    for image in rec.images.values() {
        let cam = &rec.cameras[&image.camera_id];
        for p2 in &image.points2d {
            assert!(
                p2.xy[0] >= 0.0 && p2.xy[0] < cam.width as f64,
                "{}: {:?}",
                image.name,
                p2.xy
            );
            assert!(
                p2.xy[1] >= 0.0 && p2.xy[1] < cam.height as f64,
                "{}: {:?}",
                image.name,
                p2.xy
            );
            let Some(id) = p2.point3d_id else { continue };
            let xyz = rec.points3d[&id].xyz;
            assert!(cam_from_world(image, xyz)[2] > 0.0);
            if is_pinhole(cam.model) {
                let expected = pinhole_pixel(rec, image, xyz);
                assert!(
                    (expected[0] - p2.xy[0]).abs() < 1e-7 && (expected[1] - p2.xy[1]).abs() < 1e-7
                );
                checked += 1;
            }
        }
    }
    assert!(
        checked > 1000,
        "only {checked} pinhole observations checked"
    );
}

/// Every correspondence, undistorted by COLMAP's iterative unprojection, satisfies the
/// pair's epipolar constraint `x2^T E x1 = 0`; for pinhole pairs `F` too.
#[test]
fn correspondences_satisfy_the_exact_two_view_geometry() {
    let s = scene(&SceneOptions::default());
    let rec = &s.reconstruction;
    let mut pinhole_pairs = 0;
    for (&(id1, id2), matches) in &s.correspondences {
        let g = s.pair_geometry(id1, id2).expect("geometry");
        let t_norm = (g.tvec[0].powi(2) + g.tvec[1].powi(2) + g.tvec[2].powi(2)).sqrt();
        assert!((t_norm - 1.0).abs() < 1e-12);
        let (im1, im2) = (&rec.images[&id1], &rec.images[&id2]);
        let (c1, c2) = (&rec.cameras[&im1.camera_id], &rec.cameras[&im2.camera_id]);
        let both_pinhole = is_pinhole(c1.model) && is_pinhole(c2.model);
        pinhole_pairs += both_pinhole as usize;
        for &[k1, k2] in matches {
            let (p1, p2) = (im1.points2d[k1 as usize], im2.points2d[k2 as usize]);
            assert_eq!(p1.point3d_id, p2.point3d_id);
            assert!(p1.point3d_id.is_some());
            let n1 = c1.model.cam_from_img(&c1.params, p1.xy).expect("unproject");
            let n2 = c2.model.cam_from_img(&c2.params, p2.xy).expect("unproject");
            let epipolar = |m: &[[f64; 3]; 3], a: [f64; 3], b: [f64; 3]| {
                (0..3)
                    .map(|i| b[i] * (0..3).map(|j| m[i][j] * a[j]).sum::<f64>())
                    .sum::<f64>()
            };
            let e = epipolar(&g.e, [n1[0], n1[1], 1.0], [n2[0], n2[1], 1.0]);
            assert!(e.abs() < 1e-6, "pair ({id1}, {id2}): x2^T E x1 = {e}");
            if both_pinhole {
                let f = epipolar(&g.f, [p1.xy[0], p1.xy[1], 1.0], [p2.xy[0], p2.xy[1], 1.0]);
                // Scale-free: divide by the lengths of the epipolar line's normal.
                assert!(
                    f.abs() < 1e-6 * (p1.xy[0].abs() + p2.xy[0].abs() + 1.0),
                    "F residual {f}"
                );
            }
        }
    }
    assert!(pinhole_pairs > 0);
}

#[test]
fn tracks_keypoints_and_correspondences_agree() {
    let s = scene(&SceneOptions::default());
    let rec = &s.reconstruction;
    let mut observations = 0;
    for image in rec.images.values() {
        for (k, p2) in image.points2d.iter().enumerate() {
            if let Some(id) = p2.point3d_id {
                observations += 1;
                let track = &rec.points3d[&id].track;
                assert!(track
                    .iter()
                    .any(|t| t.image_id == image.image_id && t.point2d_idx == k as u32));
            }
        }
    }
    let track_total: usize = rec.points3d.values().map(|p| p.track.len()).sum();
    assert_eq!(observations, track_total);
    for point in rec.points3d.values() {
        assert!(point.track.len() >= 2);
        let images: BTreeSet<_> = point.track.iter().map(|t| t.image_id).collect();
        assert_eq!(
            images.len(),
            point.track.len(),
            "point {} seen twice by one image",
            point.point3d_id
        );
        assert_eq!(point.error, 0.0);
        assert!(s.surface_points.contains_key(&point.point3d_id));
    }
    for (&(a, b), matches) in &s.correspondences {
        assert!(a < b);
        assert!(matches.len() >= 15);
        let left: BTreeSet<_> = matches.iter().map(|m| m[0]).collect();
        let right: BTreeSet<_> = matches.iter().map(|m| m[1]).collect();
        assert_eq!(left.len(), matches.len(), "pair ({a}, {b}) not one-to-one");
        assert_eq!(right.len(), matches.len(), "pair ({a}, {b}) not one-to-one");
    }
}

/// A convex box never shows two opposite facades at once, ground cameras (below every
/// roof) never see a roof, and a point hidden behind a building is not observed.
#[test]
fn visibility_respects_facing_and_occlusion() {
    let s = scene(&SceneOptions::default());
    let rec = &s.reconstruction;
    let mut roofs_seen_from_air = 0;
    for image in rec.images.values() {
        let mut normals_by_building: Vec<Vec<[f64; 3]>> = vec![Vec::new(); s.buildings.len()];
        for p2 in &image.points2d {
            let Some(id) = p2.point3d_id else { continue };
            let sp = s.surface_points[&id];
            match sp.surface {
                Surface::Facade { building } => {
                    normals_by_building[building].push(sp.normal_in_world)
                }
                Surface::Roof { .. } => {
                    assert!(s.is_aerial(image.image_id), "{} sees a roof", image.name);
                    roofs_seen_from_air += 1;
                }
                Surface::Ground => {}
            }
        }
        for normals in normals_by_building {
            for a in &normals {
                for b in &normals {
                    let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
                    assert!(
                        dot > -0.5,
                        "{} sees opposite facades of one building",
                        image.name
                    );
                }
            }
        }
    }
    assert!(roofs_seen_from_air > 100);
    // Occlusion: a ground camera looking at a building cannot see ground points right
    // behind it. Check with an independent line-of-sight sampling along each ray.
    for id in &s.ground_image_ids {
        let image = &rec.images[id];
        let r = rotation_rows(image.qvec);
        let center: [f64; 3] =
            std::array::from_fn(|j| -(0..3).map(|i| r[i][j] * image.tvec[i]).sum::<f64>());
        for p2 in &image.points2d {
            let Some(pid) = p2.point3d_id else { continue };
            let p = rec.points3d[&pid].xyz;
            for step in 1..200 {
                let t = step as f64 / 200.0;
                let q: [f64; 3] = std::array::from_fn(|i| p[i] + t * (center[i] - p[i]));
                let q = nalgebra::Vector3::from(q);
                assert!(
                    !s.buildings.iter().any(|b| b.contains(&q, -0.01)),
                    "{} sees point {pid} through a building",
                    image.name
                );
            }
        }
    }
}

#[test]
fn pixel_noise_has_the_requested_spread() {
    let sigma = 0.5;
    let s = scene(&SceneOptions {
        pixel_noise_std: sigma,
        ..SceneOptions::default()
    });
    let rec = &s.reconstruction;
    let (mut sum_sq, mut n) = (0.0, 0usize);
    for image in rec.images.values() {
        if !is_pinhole(rec.cameras[&image.camera_id].model) {
            continue;
        }
        for p2 in &image.points2d {
            let Some(id) = p2.point3d_id else { continue };
            let exact = pinhole_pixel(rec, image, rec.points3d[&id].xyz);
            sum_sq += (exact[0] - p2.xy[0]).powi(2) + (exact[1] - p2.xy[1]).powi(2);
            n += 2;
        }
    }
    let std = (sum_sq / n as f64).sqrt();
    assert!(n > 2000);
    assert!(
        (std - sigma).abs() < 0.05 * sigma,
        "measured noise std {std}"
    );
    // COLMAP's per-point error is the mean residual: about sigma * sqrt(pi / 2).
    let mean_error: f64 =
        rec.points3d.values().map(|p| p.error).sum::<f64>() / rec.points3d.len() as f64;
    let expected = sigma * (std::f64::consts::PI / 2.0).sqrt();
    assert!(
        (mean_error - expected).abs() < 0.1 * expected,
        "mean point error {mean_error}"
    );
}

#[test]
fn check_rejects_options_out_of_range() {
    let base = SceneOptions::default();
    let invalid = |options: SceneOptions, field: &str| match Scene::generate(&options) {
        Err(SyntheticError::InvalidOption { field: f, .. }) => {
            assert!(f.starts_with(field), "{f} vs {field}")
        }
        other => panic!("expected an invalid `{field}`, got {other:?}"),
    };
    invalid(
        SceneOptions {
            aerial_tilt_deg: 85.0,
            ..base.clone()
        },
        "aerial_tilt_deg",
    );
    invalid(
        SceneOptions {
            min_track_length: 1,
            ..base.clone()
        },
        "min_track_length",
    );
    invalid(
        SceneOptions {
            pixel_noise_std: -1.0,
            ..base.clone()
        },
        "pixel_noise_std",
    );
    invalid(
        SceneOptions {
            building_size: [5.0, 2.0],
            ..base.clone()
        },
        "building_size",
    );
    invalid(
        SceneOptions {
            aerial_altitude: 10.0,
            ..base.clone()
        },
        "aerial_altitude",
    );
    invalid(
        SceneOptions {
            ground_cameras: vec![],
            ..base.clone()
        },
        "ground_cameras",
    );
    let mut wrong_count = base.clone();
    wrong_count.ground_cameras[0].params.pop();
    invalid(wrong_count, "ground_cameras[0]");
    let mut zero_size = base.clone();
    zero_size.aerial_cameras[1].width = 0;
    invalid(zero_size, "aerial_cameras[1]");
    let mut folding = base.clone();
    folding.ground_cameras[0].params[3] = -1.0; // SIMPLE_RADIAL k = -1 folds inside the image
    invalid(folding, "ground_cameras[0]");

    let mut newer_model = base.clone();
    newer_model.aerial_cameras[0] = CameraSpec {
        model: CameraModel::SimpleFisheye,
        width: 100,
        height: 100,
        params: vec![50.0, 50.0, 50.0],
    };
    assert!(matches!(
        Scene::generate(&newer_model),
        Err(SyntheticError::UnsupportedModel { .. })
    ));

    let crowded = SceneOptions {
        num_buildings: 40,
        building_area_radius: 5.0,
        ..base.clone()
    };
    assert!(matches!(
        Scene::generate(&crowded),
        Err(SyntheticError::Placement { .. })
    ));

    let inside = SceneOptions {
        num_buildings: 1,
        building_area_radius: 0.01,
        ground_ring_radius: 1.0,
        ..base.clone()
    };
    assert!(matches!(
        Scene::generate(&inside),
        Err(SyntheticError::CameraInsideBuilding { .. })
    ));
    assert!(matches!(
        s_unknown(),
        Err(SyntheticError::UnknownImage { image_id: 999 })
    ));
}

fn s_unknown() -> Result<PairGeometry, SyntheticError> {
    scene(&SceneOptions::default()).pair_geometry(1, 999)
}

/// Distorted models other than the defaults (fisheye, FOV, full OpenCV) work too: the
/// keypoints unproject to the rays of their 3D points.
#[test]
fn other_colmap_models_project_consistently() {
    let mut options = SceneOptions::default();
    options.ground_cameras = vec![
        CameraSpec {
            model: CameraModel::OpenCvFisheye,
            width: 800,
            height: 600,
            params: vec![500.0, 501.0, 400.0, 300.0, 0.02, -0.01, 0.001, 0.0],
        },
        CameraSpec {
            model: CameraModel::FullOpenCv,
            width: 800,
            height: 600,
            params: vec![
                600.0, 600.0, 400.0, 300.0, -0.02, 0.003, 1e-4, -1e-4, 0.0, 0.0, 0.0, 0.0,
            ],
        },
        CameraSpec {
            model: CameraModel::Fov,
            width: 800,
            height: 600,
            params: vec![550.0, 550.0, 400.0, 300.0, 0.1],
        },
        CameraSpec {
            model: CameraModel::RadialFisheye,
            width: 800,
            height: 600,
            params: vec![500.0, 400.0, 300.0, 0.01, 0.001],
        },
    ];
    let s = scene(&options);
    let rec = &s.reconstruction;
    let mut checked = 0;
    for id in &s.ground_image_ids {
        let image = &rec.images[id];
        let cam = &rec.cameras[&image.camera_id];
        for p2 in &image.points2d {
            let Some(pid) = p2.point3d_id else { continue };
            let c = cam_from_world(image, rec.points3d[&pid].xyz);
            let uv = cam
                .model
                .cam_from_img(&cam.params, p2.xy)
                .expect("unproject");
            assert!(
                (uv[0] - c[0] / c[2]).abs() < 1e-6 && (uv[1] - c[1] / c[2]).abs() < 1e-6,
                "{} ({}): {uv:?} vs {:?}",
                image.name,
                cam.model.name(),
                [c[0] / c[2], c[1] / c[2]]
            );
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked}");
}

/// The database holds exactly the scene: cameras, images, float32 keypoints, and per
/// pair the matches and a geometry with the exact E, F and pose; nothing else.
#[test]
fn scene_database_round_trips_through_the_database_layer() {
    use crate::colmap::database::{Database, TwoViewConfig};
    let s = scene(&SceneOptions {
        seed: 2,
        ..SceneOptions::default()
    });
    let mut db = Database::in_memory().expect("database");
    let summary =
        write_scene_database(&s, &mut db, &SceneDatabaseOptions::default()).expect("write");
    let rec = &s.reconstruction;
    assert_eq!(summary.cameras, rec.cameras.len());
    assert_eq!(summary.images, rec.images.len());
    assert_eq!(summary.pairs, s.correspondences.len());
    let cameras = db.cameras().expect("cameras");
    assert_eq!(cameras.len(), rec.cameras.len());
    for c in &cameras {
        let truth = &rec.cameras[&c.camera_id];
        assert_eq!(
            (c.model, c.width, c.height),
            (truth.model, truth.width, truth.height)
        );
        assert_eq!(c.params, truth.params);
        assert!(c.prior_focal_length);
    }
    let images = db.images().expect("images");
    assert_eq!(images.len(), rec.images.len());
    for image in &images {
        let truth = &rec.images[&image.image_id];
        assert_eq!(
            (image.name.as_str(), image.camera_id),
            (truth.name.as_str(), truth.camera_id)
        );
        let keypoints = db
            .keypoints(image.image_id)
            .expect("read")
            .expect("keypoints");
        assert_eq!(keypoints.rows(), truth.points2d.len());
        for (i, p) in truth.points2d.iter().enumerate() {
            assert_eq!(keypoints.xy(i), Some([p.xy[0] as f32, p.xy[1] as f32]));
        }
    }
    assert_eq!(
        db.all_matches().expect("matches").len(),
        s.correspondences.len()
    );
    for (&(a, b), matches) in &s.correspondences {
        // Asked in reverse, the layer swaps back: the stored orientation is (a, b).
        let reversed = db.two_view_geometry(b, a).expect("read").expect("geometry");
        let back: Vec<[u32; 2]> = reversed
            .inlier_matches
            .iter()
            .map(|m| [m[1], m[0]])
            .collect();
        assert_eq!(&back, matches);
        let g = db.two_view_geometry(a, b).expect("read").expect("geometry");
        assert_eq!(g.config, TwoViewConfig::Calibrated);
        assert_eq!(&g.inlier_matches, matches);
        assert_eq!(db.matches(a, b).expect("read").as_ref(), Some(matches));
        let exact = s.pair_geometry(a, b).expect("pair");
        let flat = |m: [[f64; 3]; 3]| m.concat();
        assert_eq!(g.e.map(|e| e.to_vec()), Some(flat(exact.e)));
        assert_eq!(g.f.map(|f| f.to_vec()), Some(flat(exact.f)));
        let pose = g.cam2_from_cam1.expect("pose");
        assert_eq!((pose.qvec, pose.tvec), (exact.qvec, exact.tvec));
    }
}

/// Writing a scene over rows that exist fails, names them, and changes nothing.
#[test]
fn scene_database_refuses_existing_rows_and_rolls_back() {
    use crate::colmap::database::Database;
    let s = scene(&SceneOptions::default());
    let mut db = Database::in_memory().expect("database");
    write_scene_database(&s, &mut db, &SceneDatabaseOptions::default()).expect("first write");
    let before = db.all_two_view_geometries().expect("read").len();
    let other = scene(&SceneOptions {
        seed: 9,
        ..SceneOptions::default()
    });
    match write_scene_database(&other, &mut db, &SceneDatabaseOptions::default()) {
        Err(SceneDatabaseError::NotEmpty { existing, .. }) => assert!(!existing.is_empty()),
        other => panic!("expected NotEmpty, got {other:?}"),
    }
    let after = db.all_two_view_geometries().expect("read");
    assert_eq!(after.len(), before);
    // The first scene's rows, not the second's.
    let (pair, g) = &after[0];
    assert_eq!(&g.inlier_matches, &s.correspondences[pair]);
}
