//! Geometry against independently derived values: rigid transforms checked by hand,
//! Umeyama on known similarities, epipolar distances of points placed at known
//! distances from their lines, the five-, seven- and eight-point solvers on exact
//! synthetic poses, and RANSAC with outliers.
use nalgebra::{Matrix3, Rotation3, Unit, UnitQuaternion, Vector2, Vector3};
use tiepoint::geometry::rigid3::{
    angle_between_directions_deg, rotation_angle_between_deg, rotation_from_colmap_qvec,
};
use tiepoint::geometry::similarity::{umeyama, SimilarityError};
use tiepoint::geometry::triangulation::{projection_matrix, triangulate_point};
use tiepoint::geometry::two_view::{
    decompose_essential, essential_five_point, essential_from_pose, estimate_essential_ransac,
    estimate_fundamental_ransac, fundamental_eight_point, fundamental_seven_point,
    pose_from_essential, sampson_distance_sq, symmetric_epipolar_distance_sq, EpipolarDistance,
    RansacOptions,
};
use tiepoint::geometry::Rigid3;
use tiepoint::util::rng::Rng;

fn rotation(axis: [f64; 3], degrees: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(
        &Unit::new_normalize(Vector3::from(axis)),
        degrees.to_radians(),
    )
    .into_inner()
}

/// Distance between two matrices up to sign (essential/fundamental matrices have none).
fn distance_up_to_sign(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let a = a / a.norm();
    let b = b / b.norm();
    (a - b).norm().min((a + b).norm())
}

/// A seeded scene: `n` points in front of two cameras, cam1 = identity.
struct Scene {
    cam2_from_cam1: Rigid3,
    normalized1: Vec<Vector2<f64>>,
    normalized2: Vec<Vector2<f64>>,
}

fn scene(seed: u64, n: usize) -> Scene {
    let mut rng = Rng::new(seed);
    let cam2_from_cam1 = Rigid3::from_rotation_matrix(
        &rotation(
            [rng.normal(), rng.normal(), rng.normal()],
            rng.range(5.0, 30.0),
        ),
        // A baseline of at least 0.5 keeps the points (depth 4..8) within the 50-baseline
        // depth limit of the cheirality test.
        Vector3::new(
            rng.range(0.5, 1.0) * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
            rng.range(-0.3, 0.3),
            rng.range(-0.3, 0.3),
        ),
    );
    let mut normalized1 = Vec::new();
    let mut normalized2 = Vec::new();
    while normalized1.len() < n {
        let p = Vector3::new(
            rng.range(-2.0, 2.0),
            rng.range(-2.0, 2.0),
            rng.range(4.0, 8.0),
        );
        let q = cam2_from_cam1.transform_point(&p);
        if q.z <= 0.5 {
            continue;
        }
        normalized1.push(Vector2::new(p.x / p.z, p.y / p.z));
        normalized2.push(Vector2::new(q.x / q.z, q.y / q.z));
    }
    Scene {
        cam2_from_cam1,
        normalized1,
        normalized2,
    }
}

#[test]
fn colmap_quaternion_of_90_degrees_about_z_maps_x_to_y() {
    // q = (cos 45°, 0, 0, sin 45°) in COLMAP's (w, x, y, z) order.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let r = rotation_from_colmap_qvec([h, 0.0, 0.0, h]);
    let x = r * Vector3::new(1.0, 0.0, 0.0);
    assert!((x - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12, "{x}");
    // An unnormalised quaternion is normalised first.
    let r2 = rotation_from_colmap_qvec([2.0 * h, 0.0, 0.0, 2.0 * h]);
    assert!((r - r2).norm() < 1e-12);
    let pose = Rigid3::from_colmap([h, 0.0, 0.0, h], [1.0, 2.0, 3.0]);
    let (q, t) = pose.to_colmap();
    assert!((q[0] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12 && t == [1.0, 2.0, 3.0]);
}

#[test]
fn camera_centre_inverse_and_composition_match_hand_values() {
    // cam_from_world: rotate 90° about z, then t = (1, 0, 0). Centre C solves R C + t = 0:
    // R C = (-1, 0, 0) and R maps (0, 1, 0)... R^T (-1, 0, 0) = (0, 1, 0).
    let cam_from_world = Rigid3::from_rotation_matrix(
        &rotation([0.0, 0.0, 1.0], 90.0),
        Vector3::new(1.0, 0.0, 0.0),
    );
    let c = cam_from_world.camera_center_in_world();
    assert!((c - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12, "{c}");
    let p = Vector3::new(0.3, -2.0, 5.0);
    let back = cam_from_world
        .inverse()
        .transform_point(&cam_from_world.transform_point(&p));
    assert!((back - p).norm() < 1e-12);
    let other = Rigid3::from_rotation_matrix(
        &rotation([1.0, 0.0, 0.0], 30.0),
        Vector3::new(0.0, 0.0, 2.0),
    );
    let composed = other.compose(&cam_from_world).transform_point(&p);
    let sequential = other.transform_point(&cam_from_world.transform_point(&p));
    assert!((composed - sequential).norm() < 1e-12);
}

#[test]
fn rotation_and_direction_angles_match_hand_values() {
    let a = rotation([0.0, 1.0, 0.0], 10.0);
    let b = rotation([0.0, 1.0, 0.0], 37.0);
    assert!((rotation_angle_between_deg(&a, &b) - 27.0).abs() < 1e-9);
    // Sign-free: opposite directions are 0° apart, perpendicular ones 90°, 120° -> 60°.
    let x = Vector3::new(1.0, 0.0, 0.0);
    assert!(angle_between_directions_deg(&x, &-x).unwrap().abs() < 1e-9);
    assert!(
        (angle_between_directions_deg(&x, &Vector3::new(0.0, 2.0, 0.0)).unwrap() - 90.0).abs()
            < 1e-9
    );
    let d120 = Vector3::new(
        (120f64).to_radians().cos(),
        (120f64).to_radians().sin(),
        0.0,
    );
    assert!((angle_between_directions_deg(&x, &d120).unwrap() - 60.0).abs() < 1e-9);
    assert!(angle_between_directions_deg(&x, &Vector3::zeros()).is_none());
}

#[test]
fn umeyama_recovers_a_known_similarity() {
    let mut rng = Rng::new(7);
    let source: Vec<Vector3<f64>> = (0..20)
        .map(|_| Vector3::new(rng.normal(), rng.normal(), rng.normal()))
        .collect();
    let r = rotation([0.3, -1.0, 0.5], 140.0);
    let (s, t) = (2.5, Vector3::new(10.0, -4.0, 0.5));
    let destination: Vec<Vector3<f64>> = source.iter().map(|p| s * (r * p) + t).collect();
    let sim = umeyama(&source, &destination).unwrap();
    assert!((sim.scale - s).abs() < 1e-10, "{}", sim.scale);
    assert!((sim.rotation - r).norm() < 1e-10);
    assert!((sim.translation - t).norm() < 1e-9);
    assert!((sim.rotation.determinant() - 1.0).abs() < 1e-12);
}

#[test]
fn umeyama_on_a_mirrored_set_still_returns_a_rotation() {
    // The best *rotation* for a mirror image: source square corners, destination mirrored in
    // z of a tetrahedron-like set. Whatever the fit, det must be +1.
    let source = vec![
        Vector3::new(1.0, 0.0, 0.0),
        Vector3::new(0.0, 1.0, 0.0),
        Vector3::new(0.0, 0.0, 1.0),
        Vector3::new(0.0, 0.0, 0.0),
    ];
    let destination: Vec<Vector3<f64>> = source
        .iter()
        .map(|p| Vector3::new(p.x, p.y, -p.z))
        .collect();
    let sim = umeyama(&source, &destination).unwrap();
    assert!((sim.rotation.determinant() - 1.0).abs() < 1e-12);
}

#[test]
fn umeyama_with_symmetric_perturbation_keeps_the_identity_and_hand_residuals() {
    // Square corners (±1, ±1, 0); destination z perturbed +e, -e, +e, -e around the square
    // (diagonal corners equal). Centroid and cross-covariance are unchanged, so the optimum
    // is the identity and every residual is exactly e.
    let e = 0.01;
    let source = vec![
        Vector3::new(1.0, 1.0, 0.0),
        Vector3::new(-1.0, 1.0, 0.0),
        Vector3::new(-1.0, -1.0, 0.0),
        Vector3::new(1.0, -1.0, 0.0),
    ];
    let signs = [1.0, -1.0, 1.0, -1.0];
    let destination: Vec<Vector3<f64>> = source
        .iter()
        .zip(signs)
        .map(|(p, s)| p + Vector3::new(0.0, 0.0, s * e))
        .collect();
    let sim = umeyama(&source, &destination).unwrap();
    assert!((sim.scale - 1.0).abs() < 1e-12);
    assert!((sim.rotation - Matrix3::identity()).norm() < 1e-12);
    assert!(sim.translation.norm() < 1e-12);
    for (p, d) in source.iter().zip(&destination) {
        assert!(((sim.transform_point(p) - d).norm() - e).abs() < 1e-12);
    }
}

#[test]
fn umeyama_rejects_collinear_and_too_few_points() {
    let line: Vec<Vector3<f64>> = (0..5)
        .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 0.0))
        .collect();
    assert!(matches!(
        umeyama(&line, &line),
        Err(SimilarityError::Degenerate { count: 5 })
    ));
    assert!(matches!(
        umeyama(&line[..2], &line[..2]),
        Err(SimilarityError::TooFewPoints { count: 2 })
    ));
    assert!(matches!(
        umeyama(&line, &line[..3]),
        Err(SimilarityError::LengthMismatch { .. })
    ));
}

#[test]
fn epipolar_distances_of_points_at_known_distances_from_their_lines() {
    // Pure translation along x (R = I, t = (1, 0, 0)): E = [t]x, epipolar lines are the
    // horizontal lines y = y1 in both images. A point of image 2 moved vertically by d is d
    // from its line, and image 1's point is d from the line of the moved point.
    // Symmetric: d² + d² = 2d². Sampson: (x2ᵀE x1)² / (1 + 1) = d²/2.
    let e = essential_from_pose(&Rigid3::from_rotation_matrix(
        &Matrix3::identity(),
        Vector3::new(1.0, 0.0, 0.0),
    ));
    // Any Euclidean motion of each image plane keeps distances: F' = H2^-T F H1^-1.
    let h1 = nalgebra::Isometry2::new(nalgebra::Vector2::new(3.0, -1.0), 0.7).to_homogeneous();
    let h2 = nalgebra::Isometry2::new(nalgebra::Vector2::new(-2.0, 5.0), -1.9).to_homogeneous();
    let f = h2.try_inverse().unwrap().transpose() * e * h1.try_inverse().unwrap();
    let apply = |h: &Matrix3<f64>, p: Vector2<f64>| {
        let q = h * Vector3::new(p.x, p.y, 1.0);
        Vector2::new(q.x / q.z, q.y / q.z)
    };
    for (x1, x2_along, d) in [
        (Vector2::new(0.2, 0.4), 1.7, 0.0),
        (Vector2::new(-0.5, 0.1), -3.0, 0.25),
        (Vector2::new(1.5, -2.0), 0.3, -1.5),
    ] {
        let x2 = Vector2::new(x2_along, x1.y + d);
        for (m, a, b) in [(e, x1, x2), (f, apply(&h1, x1), apply(&h2, x2))] {
            let sym = symmetric_epipolar_distance_sq(&m, &a, &b);
            let sampson = sampson_distance_sq(&m, &a, &b);
            assert!(
                (sym - 2.0 * d * d).abs() < 1e-10,
                "symmetric {sym} vs {}",
                2.0 * d * d
            );
            assert!(
                (sampson - d * d / 2.0).abs() < 1e-10,
                "sampson {sampson} vs {}",
                d * d / 2.0
            );
        }
    }
}

#[test]
fn triangulation_recovers_an_exact_point() {
    let cam1 = Rigid3::identity();
    let cam2 = Rigid3::from_rotation_matrix(
        &rotation([0.0, 1.0, 0.0], -15.0),
        Vector3::new(-1.0, 0.1, 0.2),
    );
    let point = Vector3::new(0.4, -0.3, 6.0);
    let project = |c: &Rigid3| {
        let q = c.transform_point(&point);
        Vector2::new(q.x / q.z, q.y / q.z)
    };
    let x = triangulate_point(
        &projection_matrix(&cam1),
        &projection_matrix(&cam2),
        &project(&cam1),
        &project(&cam2),
    )
    .unwrap();
    assert!((x - point).norm() < 1e-9, "{x}");
}

#[test]
fn five_point_solver_recovers_exact_synthetic_poses() {
    for seed in 0..20 {
        let s = scene(seed, 5);
        let x1: [Vector2<f64>; 5] = std::array::from_fn(|i| s.normalized1[i]);
        let x2: [Vector2<f64>; 5] = std::array::from_fn(|i| s.normalized2[i]);
        let solutions = essential_five_point(&x1, &x2);
        assert!(
            !solutions.is_empty() && solutions.len() <= 10,
            "seed {seed}: {} solutions",
            solutions.len()
        );
        let gt = essential_from_pose(&s.cam2_from_cam1);
        let best = solutions
            .iter()
            .map(|e| distance_up_to_sign(e, &gt))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "seed {seed}: closest solution {best}");
        // Every solution satisfies the five constraints and the essential-matrix identity.
        for e in &solutions {
            for k in 0..5 {
                let r = Vector3::new(x2[k].x, x2[k].y, 1.0)
                    .dot(&(e * Vector3::new(x1[k].x, x1[k].y, 1.0)));
                assert!(r.abs() < 1e-8, "seed {seed}: residual {r}");
            }
            let id = 2.0 * e * e.transpose() * e - (e * e.transpose()).trace() * e;
            assert!(
                id.norm() < 1e-7,
                "seed {seed}: identity residual {}",
                id.norm()
            );
        }
    }
}

#[test]
fn pose_decomposition_picks_the_true_candidate_by_cheirality() {
    for seed in 100..110 {
        let s = scene(seed, 50);
        let e = essential_from_pose(&s.cam2_from_cam1);
        let candidates = decompose_essential(&e).unwrap();
        let t_gt = s.cam2_from_cam1.translation.normalize();
        let matches = candidates
            .iter()
            .filter(|c| {
                (c.rotation_matrix() - s.cam2_from_cam1.rotation_matrix()).norm() < 1e-9
                    && (c.translation - t_gt).norm() < 1e-9
            })
            .count();
        assert_eq!(
            matches, 1,
            "seed {seed}: exactly one candidate is the true pose"
        );
        let pose = pose_from_essential(&e, &s.normalized1, &s.normalized2, None).unwrap();
        assert_eq!(pose.num_in_front, 50);
        assert!(
            (pose.cam2_from_cam1.rotation_matrix() - s.cam2_from_cam1.rotation_matrix()).norm()
                < 1e-9
        );
        assert!((pose.cam2_from_cam1.translation - t_gt).norm() < 1e-9);
    }
}

/// Replaces a fraction of the correspondences of image 2 by random points; returns the
/// true inlier mask.
fn add_outliers(
    rng: &mut Rng,
    points2: &mut [Vector2<f64>],
    fraction: f64,
    extent: f64,
) -> Vec<bool> {
    points2
        .iter_mut()
        .map(|p| {
            if rng.uniform() < fraction {
                *p = Vector2::new(rng.range(-extent, extent), rng.range(-extent, extent));
                false
            } else {
                true
            }
        })
        .collect()
}

#[test]
fn essential_ransac_with_40_percent_outliers_finds_the_pose_and_the_inliers() {
    for seed in 200..205 {
        let mut s = scene(seed, 300);
        let mut rng = Rng::new(seed ^ 0xabc);
        let truth = add_outliers(&mut rng, &mut s.normalized2, 0.4, 0.5);
        let options = RansacOptions {
            max_error: 1e-4,
            confidence: 0.99999,
            max_iterations: 1000,
            seed,
        };
        let estimate = estimate_essential_ransac(&s.normalized1, &s.normalized2, &options)
            .unwrap()
            .unwrap();
        let true_inliers = truth.iter().filter(|t| **t).count();
        let missed = truth
            .iter()
            .zip(&estimate.inlier_mask)
            .filter(|(t, m)| **t && !**m)
            .count();
        let false_inliers = truth
            .iter()
            .zip(&estimate.inlier_mask)
            .filter(|(t, m)| !**t && **m)
            .count();
        assert_eq!(missed, 0, "seed {seed}");
        assert!(
            false_inliers <= 2,
            "seed {seed}: {false_inliers} outliers accepted"
        );
        assert_eq!(estimate.num_inliers, true_inliers + false_inliers);
        let pose = pose_from_essential(
            &estimate.matrix,
            &s.normalized1,
            &s.normalized2,
            Some(&estimate.inlier_mask),
        )
        .unwrap();
        let r_err = rotation_angle_between_deg(
            &pose.cam2_from_cam1.rotation_matrix(),
            &s.cam2_from_cam1.rotation_matrix(),
        );
        let t_err = angle_between_directions_deg(
            &pose.cam2_from_cam1.translation,
            &s.cam2_from_cam1.translation,
        )
        .unwrap();
        assert!(r_err < 1e-4 && t_err < 1e-3, "seed {seed}: {r_err} {t_err}");
    }
}

#[test]
fn essential_ransac_with_too_few_points_gives_no_model() {
    let s = scene(1, 4);
    let options = RansacOptions {
        max_error: 1e-3,
        confidence: 0.999,
        max_iterations: 100,
        seed: 1,
    };
    assert!(
        estimate_essential_ransac(&s.normalized1, &s.normalized2, &options)
            .unwrap()
            .is_none()
    );
    let bad = RansacOptions {
        max_error: -1.0,
        ..options
    };
    assert!(estimate_essential_ransac(&s.normalized1, &s.normalized2, &bad).is_err());
}

/// Pixels of a scene through K = [f 0 cx; 0 f cy; 0 0 1] (both cameras) and the true F.
fn pixel_scene(seed: u64, n: usize) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>, Matrix3<f64>) {
    let s = scene(seed, n);
    let k = Matrix3::new(800.0, 0.0, 320.5, 0.0, 790.0, 240.5, 0.0, 0.0, 1.0);
    let to_px = |p: &Vector2<f64>| Vector2::new(800.0 * p.x + 320.5, 790.0 * p.y + 240.5);
    let k_inv = k.try_inverse().unwrap();
    let f = k_inv.transpose() * essential_from_pose(&s.cam2_from_cam1) * k_inv;
    (
        s.normalized1.iter().map(to_px).collect(),
        s.normalized2.iter().map(to_px).collect(),
        f,
    )
}

#[test]
fn seven_and_eight_point_solvers_recover_the_exact_fundamental_matrix() {
    for seed in 300..310 {
        let (px1, px2, f) = pixel_scene(seed, 40);
        let x1: [Vector2<f64>; 7] = std::array::from_fn(|i| px1[i]);
        let x2: [Vector2<f64>; 7] = std::array::from_fn(|i| px2[i]);
        let solutions = fundamental_seven_point(&x1, &x2);
        assert!(
            solutions.len() == 1 || solutions.len() == 3,
            "seed {seed}: {}",
            solutions.len()
        );
        let best = solutions
            .iter()
            .map(|s| distance_up_to_sign(s, &f))
            .fold(f64::INFINITY, f64::min);
        assert!(best < 1e-6, "seed {seed}: seven-point {best}");
        let eight = fundamental_eight_point(&px1, &px2).unwrap();
        assert!(
            distance_up_to_sign(&eight, &f) < 1e-6,
            "seed {seed}: eight-point"
        );
        assert!(eight.determinant().abs() < 1e-12);
    }
}

#[test]
fn fundamental_ransac_with_outliers_returns_the_inlier_mask() {
    for (seed, distance) in [
        (400, EpipolarDistance::Sampson),
        (401, EpipolarDistance::Symmetric),
    ] {
        let (px1, mut px2, _) = pixel_scene(seed, 400);
        let clean2 = px2.clone();
        let mut rng = Rng::new(seed);
        // Small noise on the inliers (0.2 px), uniform outliers over a 640x480 image.
        for p in px2.iter_mut() {
            *p += Vector2::new(0.2 * rng.normal(), 0.2 * rng.normal());
        }
        let truth: Vec<bool> = px2
            .iter_mut()
            .map(|p| {
                if rng.uniform() < 0.3 {
                    *p = Vector2::new(rng.range(0.0, 640.0), rng.range(0.0, 480.0));
                    false
                } else {
                    true
                }
            })
            .collect();
        let options = RansacOptions {
            max_error: 1.5,
            confidence: 0.9999,
            max_iterations: 2000,
            seed,
        };
        let estimate = estimate_fundamental_ransac(&px1, &px2, &options, distance)
            .unwrap()
            .unwrap();
        let missed = truth
            .iter()
            .zip(&estimate.inlier_mask)
            .filter(|(t, m)| **t && !**m)
            .count();
        let false_inliers = truth
            .iter()
            .zip(&estimate.inlier_mask)
            .filter(|(t, m)| !**t && **m)
            .count();
        let n_in = truth.iter().filter(|t| **t).count();
        // 1.5 px is 7.5 sigma of the noise: every inlier is kept; an outlier falls within
        // 1.5 px of its epipolar line with probability about 2 * 1.5 / 600.
        assert!(missed <= n_in / 100, "seed {seed}: {missed} inliers missed");
        assert!(
            false_inliers <= 5,
            "seed {seed}: {false_inliers} outliers accepted"
        );
        assert_eq!(estimate.inlier_mask.len(), px1.len());
        // The estimate explains the noise-free correspondences to well under a pixel.
        let rms = (px1
            .iter()
            .zip(&clean2)
            .map(|(a, b)| sampson_distance_sq(&estimate.matrix, a, b))
            .sum::<f64>()
            / px1.len() as f64)
            .sqrt();
        assert!(
            rms < 0.3,
            "seed {seed}: rms Sampson distance {rms} px on clean points"
        );
    }
}

#[test]
fn unit_quaternion_import_is_consistent_with_nalgebra() {
    let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
    let c = q.quaternion();
    let r = rotation_from_colmap_qvec([c.w, c.i, c.j, c.k]);
    assert!((r - q.to_rotation_matrix().into_inner()).norm() < 1e-12);
}
