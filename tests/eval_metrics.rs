//! The evaluators against values derived by hand: AUC by the trapezoid formula, pose
//! errors of pairs built with a known rotation perturbation, matching accuracy of points
//! placed at known distances from the GT epipolar lines, model errors of perturbed
//! cameras under a known similarity, cloud distances of points at known offsets, and the
//! ground-truth readers on hand-written files.
use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::{Matrix3, Rotation3, Unit, Vector2, Vector3};
use tiepoint::colmap::{
    Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement,
};
use tiepoint::eval::cloud::cloud_to_cloud;
use tiepoint::eval::gt::{
    detect_layout, from_reconstruction, parse_middlebury, parse_strecha_camera,
    read_strecha_folder, GroundTruth, GtCamera, GtFormat, GtLayout,
};
use tiepoint::eval::model::{evaluate_model, ErrorStats};
use tiepoint::eval::pair_pose::{evaluate_pair, pose_auc, summarize, PairCounts, PairEvalOptions};
use tiepoint::geometry::Rigid3;
use tiepoint::util::rng::Rng;

fn rotation(axis: Vector3<f64>, degrees: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&Unit::new_normalize(axis), degrees.to_radians()).into_inner()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn auc_of_four_pairs_matches_the_trapezoid_formula_by_hand() {
    // Errors 1°, 3°, 12°, 180°: curve (0,0), (1,.25), (3,.5), (12,.75), (180,1).
    // AUC@5:  [.125 + .75 + .5*2] / 5          = 1.875 / 5  = 0.375
    // AUC@10: [.125 + .75 + .5*7] / 10         = 4.375 / 10 = 0.4375
    // AUC@20: [.125 + .75 + 5.625 + .75*8] / 20 = 12.5 / 20  = 0.625
    let auc = pose_auc(&[12.0, 1.0, 180.0, 3.0], &[5.0, 10.0, 20.0]);
    assert!(close(auc[0], 0.375, 1e-12), "{auc:?}");
    assert!(close(auc[1], 0.4375, 1e-12), "{auc:?}");
    assert!(close(auc[2], 0.625, 1e-12), "{auc:?}");
    // All perfect: area 1 (recall 1 from error 0). An error equal to the threshold does
    // not count (it is not below it): [0, 5] at 5 -> recall .5 over [0, 5] -> 0.5.
    assert!(close(pose_auc(&[0.0, 0.0], &[5.0])[0], 1.0, 1e-12));
    assert!(close(pose_auc(&[0.0, 5.0], &[5.0])[0], 0.5, 1e-12));
    assert_eq!(pose_auc(&[], &[5.0]), vec![0.0]);
}

const F: f64 = 1000.0;

/// A GT camera with K = [F 0 cx; 0 F cy; 0 0 1] in COLMAP's convention.
fn gt_camera(name: &str, cam_from_world: Rigid3) -> GtCamera {
    GtCamera {
        name: name.into(),
        cam_from_world,
        calibration: Matrix3::new(F, 0.0, 512.5, 0.0, F, 384.5, 0.0, 0.0, 1.0),
        size: Some([1024, 768]),
        colmap_camera: None,
    }
}

fn project(cam: &GtCamera, pose: &Rigid3, point: &Vector3<f64>) -> Vector2<f64> {
    let q = cam.calibration * pose.transform_point(point);
    Vector2::new(q.x / q.z, q.y / q.z)
}

/// Pixels of `n` points seen by camera 1 (its GT pose) and by camera 2 at `cam2_actual`.
fn correspondences(
    seed: u64,
    n: usize,
    cam1: &GtCamera,
    cam2: &GtCamera,
    cam2_actual: &Rigid3,
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    let mut rng = Rng::new(seed);
    let (mut a, mut b) = (Vec::new(), Vec::new());
    while a.len() < n {
        let p = Vector3::new(
            rng.range(-3.0, 3.0),
            rng.range(-2.0, 2.0),
            rng.range(6.0, 12.0),
        );
        if cam2_actual.transform_point(&p).z < 1.0 {
            continue;
        }
        a.push(project(cam1, &cam1.cam_from_world, &p));
        b.push(project(cam2, cam2_actual, &p));
    }
    (a, b)
}

#[test]
fn pair_pose_errors_and_auc_of_perturbed_pairs_match_hand_values() {
    // Camera 2 is rotated about its own centre by δ about the axis of the relative
    // translation: the relative rotation changes by exactly δ and the translation
    // direction not at all, so the pose error is δ. Pairs with δ = 1°, 3°, 12° and a pair
    // with only 3 correspondences (counts 180°) give the AUCs of the test above.
    let cam1 = gt_camera("a.jpg", Rigid3::identity());
    let cam2_gt = Rigid3::from_rotation_matrix(
        &rotation(Vector3::new(0.1, 1.0, 0.0), -12.0),
        Vector3::new(-1.0, 0.05, 0.1),
    );
    let cam2 = gt_camera("b.jpg", cam2_gt);
    let axis = cam2_gt.compose(&cam1.cam_from_world.inverse()).translation;
    let options = PairEvalOptions::default();
    let mut results = Vec::new();
    for (seed, delta) in [(1u64, 1.0), (2, 3.0), (3, 12.0)] {
        let perturbed = Rigid3::from_rotation_matrix(
            &(rotation(axis, delta) * cam2_gt.rotation_matrix()),
            rotation(axis, delta) * cam2_gt.translation,
        );
        let (px1, px2) = correspondences(seed, 200, &cam1, &cam2, &perturbed);
        let result = evaluate_pair(&cam1, &cam2, &px1, &px2, &options).unwrap();
        let r = result.rotation_error_deg.unwrap();
        let t = result.translation_error_deg.unwrap();
        assert!(close(r, delta, 1e-4), "δ = {delta}: rotation error {r}");
        assert!(t < 1e-3, "δ = {delta}: translation error {t}");
        assert!(close(result.pose_error_deg, delta, 1e-3));
        assert_eq!(result.num_ransac_inliers, 200);
        results.push(result);
    }
    let (px1, px2) = correspondences(4, 3, &cam1, &cam2, &cam2_gt);
    let few = evaluate_pair(&cam1, &cam2, &px1, &px2, &options).unwrap();
    assert_eq!(few.pose_error_deg, 180.0);
    assert!(few.rotation_error_deg.is_none());
    results.push(few);
    let counts = vec![
        PairCounts {
            initial_matches: 300,
            inliers: 200
        };
        3
    ]
    .into_iter()
    .chain([PairCounts {
        initial_matches: 10,
        inliers: 3,
    }])
    .collect::<Vec<_>>();
    let summary = summarize(&results, &counts);
    assert!(close(summary.auc_5, 0.375, 2e-4), "{summary:?}");
    assert!(close(summary.auc_10, 0.4375, 2e-4), "{summary:?}");
    assert!(close(summary.auc_20, 0.625, 2e-4), "{summary:?}");
    assert_eq!(summary.num_pairs, 4);
    assert_eq!(summary.failed_pairs, 1);
    assert_eq!(summary.initial_matches, 910);
    assert_eq!(summary.inliers, 603);
    assert!(close(summary.inliers_per_pair, 603.0 / 4.0, 1e-12));
}

#[test]
fn matching_accuracy_counts_points_by_their_known_epipolar_distance() {
    // GT: camera 2 translated along x (cam2_from_cam1 t = (1, 0, 0), R = I), so the GT
    // epipolar lines are the rows y = y1 in normalised coordinates. A point moved by d
    // (normalised) vertically has squared symmetric distance 2d²: correct iff 2d² < 5e-4,
    // i.e. |d| < 0.0158. Offsets d = 10 px / F = 0.01 (2e-4, correct) for 7 points and
    // 20 px / F = 0.02 (8e-4, wrong) for 3: accuracy 0.7.
    let cam1 = gt_camera("a.jpg", Rigid3::identity());
    let cam2 = gt_camera(
        "b.jpg",
        Rigid3::from_rotation_matrix(&Matrix3::identity(), Vector3::new(1.0, 0.0, 0.0)),
    );
    let mut px1 = Vec::new();
    let mut px2 = Vec::new();
    for i in 0..10 {
        let x = 100.0 + 60.0 * i as f64;
        let y = 150.0 + 31.0 * i as f64;
        let offset = if i < 7 { 10.0 } else { -20.0 };
        px1.push(Vector2::new(x, y));
        px2.push(Vector2::new(x - 37.0, y + offset));
    }
    let result = evaluate_pair(&cam1, &cam2, &px1, &px2, &PairEvalOptions::default()).unwrap();
    assert_eq!(result.num_correspondences, 10);
    assert_eq!(result.num_correct, 7);
    let empty = evaluate_pair(&cam1, &cam2, &[], &[], &PairEvalOptions::default()).unwrap();
    let summary = summarize(&[result, empty], &[PairCounts::default(); 2]);
    assert_eq!(summary.matching_accuracy, Some(0.7));
    assert_eq!(summary.mean_pair_precision, Some(0.7));
    assert_eq!(summary.matching_pairs, 1);
}

fn model_with_cameras(poses: &[(String, Rigid3)]) -> Reconstruction {
    let mut model = Reconstruction::default();
    model.cameras.insert(
        1,
        Camera {
            camera_id: 1,
            model: CameraModel::Pinhole,
            width: 100,
            height: 100,
            params: vec![100.0, 100.0, 50.0, 50.0],
        },
    );
    for (i, (name, pose)) in poses.iter().enumerate() {
        let (qvec, tvec) = pose.to_colmap();
        model.images.insert(
            i as u32 + 1,
            Image {
                image_id: i as u32 + 1,
                qvec,
                tvec,
                camera_id: 1,
                name: name.clone(),
                points2d: Vec::new(),
            },
        );
    }
    model
}

#[test]
fn model_errors_of_perturbed_cameras_under_a_known_similarity() {
    // Model centres: square corners (±1, ±1, 0) in a frame related to GT by a known
    // similarity. GT centres: the same corners moved in z by +e, -e, +e, -e (diagonal
    // corners alike): centroid, source spread and cross-covariance are unchanged, so the
    // best similarity is exactly the known one and every position error is e. Camera 3
    // of the model is turned by 2° about its own centre (rotation error 2°, others 0).
    let e = 0.01;
    let corners = [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)];
    let signs = [1.0, -1.0, 1.0, -1.0];
    let mut gt_cameras = BTreeMap::new();
    let (scale, r_sim, t_sim) = (
        0.25,
        rotation(Vector3::new(1.0, 2.0, -0.5), 70.0),
        Vector3::new(3.0, -1.0, 8.0),
    );
    // model_from_gt: X_model = s R X_gt + t.
    let mut model_poses = Vec::new();
    for (i, ((x, y), sign)) in corners.iter().zip(signs).enumerate() {
        let name = format!("{i:04}.jpg");
        let corner = Vector3::new(*x, *y, 0.0);
        let gt_centre = corner + Vector3::new(0.0, 0.0, sign * e);
        let gt_rotation = rotation(Vector3::new(0.2, 0.1, 1.0), 10.0 * i as f64);
        let gt_pose = Rigid3::from_rotation_matrix(&gt_rotation, -(gt_rotation * gt_centre));
        gt_cameras.insert(name.clone(), gt_camera(&name, gt_pose));
        let perturbed_rotation = if i == 3 {
            rotation(Vector3::new(1.0, 0.0, 0.0), 2.0) * gt_rotation
        } else {
            gt_rotation
        };
        // In the model frame: centre s R c + t; cam_from_model rotation = R_cam_from_gt R^T.
        let centre_model = scale * (r_sim * corner) + t_sim;
        let rot_model = perturbed_rotation * r_sim.transpose();
        model_poses.push((
            name,
            Rigid3::from_rotation_matrix(&rot_model, -(rot_model * centre_model)),
        ));
    }
    model_poses.push(("extra.jpg".to_string(), Rigid3::identity()));
    gt_cameras.insert(
        "missing.jpg".into(),
        gt_camera("missing.jpg", Rigid3::identity()),
    );
    let gt = GroundTruth {
        format: GtFormat::Strecha,
        cameras: gt_cameras,
    };
    let mut model = model_with_cameras(&model_poses);
    // Two 3D points: point 1 seen by images 1-3 (their keypoint 0), point 2 by images
    // 1-2 (keypoint 1); stored errors 0.5 and 1.0 px. 5 observations.
    for (image_id, ids) in [(1u32, vec![1u64, 2]), (2, vec![1, 2]), (3, vec![1])] {
        if let Some(image) = model.images.get_mut(&image_id) {
            image.points2d = ids
                .iter()
                .map(|id| Point2D {
                    xy: [10.0, 10.0],
                    point3d_id: Some(*id),
                })
                .collect();
        }
    }
    for (id, len, err) in [(1u64, 3u32, 0.5), (2, 2, 1.0)] {
        model.points3d.insert(
            id,
            Point3D {
                point3d_id: id,
                xyz: [0.0, 0.0, 5.0],
                rgb: [0, 0, 0],
                error: err,
                track: (1..=len)
                    .map(|image_id| TrackElement {
                        image_id,
                        point2d_idx: id as u32 - 1,
                    })
                    .collect(),
            },
        );
    }
    let report = evaluate_model(&model, &gt).unwrap();
    assert_eq!(report.matched_images, 4);
    assert_eq!(report.gt_images, 5);
    assert_eq!(report.unregistered, vec!["missing.jpg".to_string()]);
    assert_eq!(report.without_gt, vec!["extra.jpg".to_string()]);
    assert!(close(report.gt_from_model.scale, 1.0 / scale, 1e-9));
    for stat in [
        report.position_error.mean,
        report.position_error.median,
        report.position_error.max,
    ] {
        assert!(close(stat, e, 1e-9), "{:?}", report.position_error);
    }
    assert!(
        close(report.rotation_error_deg.max, 2.0, 1e-6),
        "{:?}",
        report.rotation_error_deg
    );
    assert!(close(report.rotation_error_deg.mean, 0.5, 1e-6));
    assert!(close(report.rotation_error_deg.median, 0.0, 1e-6));
    assert_eq!(report.statistics.num_registered_images, 5);
    assert_eq!(report.statistics.num_points3d, 2);
    assert_eq!(report.statistics.num_observations, 5);
    assert!(close(report.statistics.mean_track_length, 2.5, 1e-12));
    assert!(close(
        report.statistics.mean_reprojection_error,
        0.75,
        1e-12
    ));
}

#[test]
fn error_stats_median_of_even_and_odd_counts() {
    let s = ErrorStats::of(&[4.0, 1.0, 3.0, 10.0]).unwrap();
    assert_eq!((s.mean, s.median, s.max), (4.5, 3.5, 10.0));
    let s = ErrorStats::of(&[2.0, 9.0, 1.0]).unwrap();
    assert_eq!((s.mean, s.median, s.max), (4.0, 2.0, 9.0));
    assert!(ErrorStats::of(&[]).is_none());
}

#[test]
fn cloud_distances_of_points_at_known_offsets_from_a_grid() {
    // Reference: the integer grid on z = 0, x, y in 0..10. Points straight above grid
    // nodes at heights 0.1, 0.2, 0.3, 0.4 (< 0.5: the node below is nearest): distances
    // 0.1..0.4, mean 0.25, population std sqrt(0.0125) = 0.1118.
    let reference: Vec<[f64; 3]> = (0..10)
        .flat_map(|x| (0..10).map(move |y| [x as f64, y as f64, 0.0]))
        .collect();
    let points = [
        [2.0, 3.0, 0.1],
        [5.0, 5.0, -0.2],
        [9.0, 0.0, 0.3],
        [0.0, 9.0, 0.4],
    ];
    let d = cloud_to_cloud(&points, &reference).unwrap();
    assert!(close(d.mean, 0.25, 1e-12));
    assert!(close(d.std, 0.0125f64.sqrt(), 1e-12), "{d:?}");
    assert!(close(d.median, 0.25, 1e-12));
    assert!(close(d.max, 0.4, 1e-12));
    // A point between nodes: (0.5, 0.5, 0) is sqrt(0.5) from its four nearest nodes.
    let mid = cloud_to_cloud(&[[0.5, 0.5, 0.0]], &reference).unwrap();
    assert!(close(mid.mean, 0.5f64.sqrt(), 1e-12));
    assert!(cloud_to_cloud(&points, &[]).is_err());
}

const STRECHA: &str = "2759.48 0 1520.69 \n0 2764.16 1006.81 \n0 0 1 \n0 0 0\n-0.0552 0.132982 0.98958 \n0.998433 0.0164966 0.0534769 \n-0.00921322 0.990981 -0.133684 \n-6.71999 -14.2551 0.279539 \n3072 2048\n";

#[test]
fn strecha_camera_projects_like_the_documented_formula_plus_half_a_pixel() {
    // README: x ~ K R^T (X - C) with integer pixel centres; COLMAP's pixel = that + 0.5.
    let cam = parse_strecha_camera(Path::new("0000.jpg.camera"), "0000.jpg", STRECHA).unwrap();
    let k = Matrix3::new(2759.48, 0.0, 1520.69, 0.0, 2764.16, 1006.81, 0.0, 0.0, 1.0);
    let r = Matrix3::new(
        -0.0552,
        0.132982,
        0.98958,
        0.998433,
        0.0164966,
        0.0534769,
        -0.00921322,
        0.990981,
        -0.133684,
    );
    let c = Vector3::new(-6.71999, -14.2551, 0.279539);
    let x = Vector3::new(-2.0, -10.0, 1.5);
    let h = k * r.transpose() * (x - c);
    let expected = Vector2::new(h.x / h.z + 0.5, h.y / h.z + 0.5);
    let p = cam.calibration * cam.cam_from_world.transform_point(&x);
    let got = Vector2::new(p.x / p.z, p.y / p.z);
    // R in the file is orthonormal to ~1e-6; the reader projects it onto a rotation.
    assert!((got - expected).norm() < 0.05, "{got} vs {expected}");
    assert!((cam.center_in_world() - c).norm() < 1e-9);
    assert_eq!(cam.size, Some([3072, 2048]));
    assert!(
        close(cam.calibration[(0, 2)], 1521.19, 1e-9)
            && close(cam.calibration[(1, 2)], 1007.31, 1e-9)
    );
    // The principal point normalises to (0, 0).
    let n = cam.normalize(&Vector2::new(1521.19, 1007.31)).unwrap();
    assert!(n.norm() < 1e-12);
    let err = parse_strecha_camera(Path::new("bad.camera"), "bad", "1 2 3").unwrap_err();
    assert!(
        err.to_string().contains("bad.camera") && err.to_string().contains("26"),
        "{err}"
    );
}

#[test]
fn strecha_folder_and_layout_detection() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("0000.jpg.camera"), STRECHA).unwrap();
    std::fs::write(dir.path().join("notes.txt"), "ignored").unwrap();
    assert_eq!(detect_layout(dir.path()).unwrap(), GtLayout::StrechaFolder);
    let gt = read_strecha_folder(dir.path()).unwrap();
    assert_eq!(gt.cameras.keys().collect::<Vec<_>>(), vec!["0000.jpg"]);
    let empty = tempfile::tempdir().unwrap();
    assert!(detect_layout(empty.path()).is_err());
}

#[test]
fn middlebury_par_file_is_read_as_k_r_t() {
    // x ~ K (R X + t); R = rotation by 90° about z, t = (0.1, 0.2, 3).
    let text = "2\nview1.png 1500 0 320 0 1510 240 0 0 1 0 -1 0 1 0 0 0 0 1 0.1 0.2 3\nview2.png 1500 0 320 0 1510 240 0 0 1 1 0 0 0 1 0 0 0 1 0 0 3\n";
    let gt = parse_middlebury(Path::new("temple_par.txt"), text).unwrap();
    assert_eq!(gt.cameras.len(), 2);
    let v1 = &gt.cameras["view1.png"];
    let x = Vector3::new(0.5, 0.25, 1.0);
    // R X + t = (-0.25 + 0.1, 0.5 + 0.2, 1 + 3) = (-0.15, 0.7, 4).
    let cam = v1.cam_from_world.transform_point(&x);
    assert!(
        (cam - Vector3::new(-0.15, 0.7, 4.0)).norm() < 1e-12,
        "{cam}"
    );
    assert!(close(v1.calibration[(0, 2)], 320.5, 1e-12));
    let err = parse_middlebury(Path::new("temple_par.txt"), "3\nview1.png 1 2 3\n").unwrap_err();
    assert!(err.to_string().contains("temple_par.txt"), "{err}");
}

#[test]
fn colmap_model_as_ground_truth_keeps_its_calibration() {
    let model = model_with_cameras(&[("a.jpg".into(), Rigid3::identity())]);
    let gt = from_reconstruction(Path::new("gt_model"), &model).unwrap();
    let cam = &gt.cameras["a.jpg"];
    assert_eq!(
        cam.calibration,
        Matrix3::new(100.0, 0.0, 50.0, 0.0, 100.0, 50.0, 0.0, 0.0, 1.0)
    );
    // A distorted camera: normalisation removes the distortion (COLMAP's SIMPLE_RADIAL:
    // u_d = u (1 + k r²)); a pixel made from u = (0.1, -0.2) with k = 0.1 returns to it.
    let mut distorted = model.clone();
    distorted.cameras.insert(
        1,
        Camera {
            camera_id: 1,
            model: CameraModel::SimpleRadial,
            width: 100,
            height: 100,
            params: vec![100.0, 50.0, 50.0, 0.1],
        },
    );
    let gt = from_reconstruction(Path::new("gt_model"), &distorted).unwrap();
    let (u, v) = (0.1, -0.2);
    let factor = 1.0 + 0.1 * (u * u + v * v);
    let pixel = Vector2::new(100.0 * u * factor + 50.0, 100.0 * v * factor + 50.0);
    let n = gt.cameras["a.jpg"].normalize(&pixel).unwrap();
    assert!((n - Vector2::new(u, v)).norm() < 1e-9, "{n}");
    let mut unknown = model.clone();
    unknown.cameras.get_mut(&1).unwrap().model = CameraModel::Eucm;
    unknown.cameras.get_mut(&1).unwrap().params = vec![1.0; 6];
    let err = from_reconstruction(Path::new("gt_model"), &unknown).unwrap_err();
    assert!(
        err.to_string().contains("a.jpg") && err.to_string().contains("EUCM"),
        "{err}"
    );
}
