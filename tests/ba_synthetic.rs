//! Bundle adjustment on the shared synthetic generator's scenes (exact ground truth,
//! Gaussian pixel noise sigma): convergence to ground truth within a tolerance scaled
//! to sigma, recovery from perturbed poses and points, the gauge, the robust loss.
//!
//! Tolerances, derived independently of the solver:
//! - RMS of the residual coordinates at the optimum: sigma * sqrt(1 - p / (2 n)) for
//!   n observations and p free parameters (the unbiased-variance correction), to
//!   10 %; and never above the RMS at the true
//!   parameters, which are one point of the least-squares problem.
//! - Camera centres: a centre is fixed by ~m observations at depth d with focal f,
//!   so across the view its error is about sigma / f * d / sqrt(m), along the
//!   optical axis larger by ~1 / tan(half field of view) ~ 2; with f ~ 1000 px,
//!   d <= 90 m and m >= 100 (these scenes: ~450) that is <= 0.02 m per pixel of
//!   sigma. The bound used is 0.05 m per px of sigma (mean over images, after
//!   similarity alignment), which a wrong Jacobian or a stalled solver exceeds by
//!   far (the perturbed start is 0.2 m off).
mod support;

use support::ba::{add_outliers, aligned_centre_errors, num_observations, perturb, scene};
use tiepoint::refine::ba::{
    bundle_adjust, solve, BaOptions, BaProblem, Gauge, LossFunction, PoseFreedom,
};

fn least_squares() -> BaOptions {
    BaOptions {
        loss: LossFunction::Trivial,
        ..BaOptions::default()
    }
}

/// RMS of the residual coordinates of `rec` as it stands.
fn rms_of(rec: &tiepoint::colmap::Reconstruction) -> f64 {
    let options = BaOptions {
        loss: LossFunction::Trivial,
        max_iterations: 0,
        ..BaOptions::default()
    };
    let mut copy = rec.clone();
    bundle_adjust(&mut copy, &options).unwrap().initial_rms_px
}

#[test]
fn noise_free_scene_converges_to_ground_truth_exactly() {
    let s = scene(0.0, 1);
    let gt = &s.reconstruction;
    let mut rec = gt.clone();
    perturb(&mut rec, 11, 0.3, 0.2, 0.1);
    let summary = bundle_adjust(&mut rec, &least_squares()).unwrap();
    assert!(summary.initial_rms_px > 1.0, "{summary:?}");
    assert!(summary.final_rms_px < 1e-6, "{summary:?}");
    let (mean, max) = aligned_centre_errors(&rec, gt);
    assert!(max < 1e-6, "centre errors mean {mean} max {max}");
}

#[test]
fn noisy_scenes_converge_to_rms_sigma_and_centres_scaled_to_sigma() {
    for (sigma, seed) in [(0.25, 2), (1.0, 3)] {
        let s = scene(sigma, seed);
        let gt = &s.reconstruction;
        let rms_at_truth = rms_of(gt);
        let mut rec = gt.clone();
        perturb(&mut rec, 100 + seed, 0.3, 0.2, 0.1);
        let summary = bundle_adjust(&mut rec, &least_squares()).unwrap();
        let n = num_observations(gt) as f64;
        let p = 6.0 * gt.images.len() as f64 + 3.0 * gt.points3d.len() as f64 - 7.0;
        let expected = sigma * (1.0 - p / (2.0 * n)).sqrt();
        assert!(
            (summary.final_rms_px / expected - 1.0).abs() < 0.1,
            "sigma {sigma}: rms {} expected {expected}: {summary:?}",
            summary.final_rms_px
        );
        assert!(
            summary.final_rms_px <= rms_at_truth + 1e-9,
            "sigma {sigma}: optimum {} above the truth's {rms_at_truth}",
            summary.final_rms_px
        );
        let (mean, max) = aligned_centre_errors(&rec, gt);
        println!("sigma {sigma}: rms {:.4} (expected {expected:.4}), centre error mean {mean:.5} m max {max:.5} m, {} iterations, {:.2} s",
            summary.final_rms_px, summary.iterations, summary.seconds);
        assert!(
            mean < 0.05 * sigma,
            "sigma {sigma}: centre error mean {mean} m"
        );
    }
}

#[test]
fn recovers_from_large_perturbations_of_poses_and_points() {
    let sigma = 0.5;
    let s = scene(sigma, 4);
    let gt = &s.reconstruction;
    let mut near = gt.clone();
    perturb(&mut near, 5, 0.1, 0.05, 0.02);
    bundle_adjust(&mut near, &least_squares()).unwrap();
    let mut far = gt.clone();
    perturb(&mut far, 6, 2.0, 1.5, 0.5);
    let summary = bundle_adjust(&mut far, &least_squares()).unwrap();
    assert!(summary.initial_rms_px > 20.0, "{summary:?}");
    let (near_mean, _) = aligned_centre_errors(&near, gt);
    let (far_mean, far_max) = aligned_centre_errors(&far, gt);
    println!(
        "near start: {near_mean:.5} m; far start: {far_mean:.5} m (max {far_max:.5}); {summary:?}"
    );
    assert!(
        far_mean < 0.05 * sigma,
        "far start: centre error {far_mean} m"
    );
    // Both starts reach the same optimum (same RMS to 1e-6 px).
    assert!((rms_of(&near) - summary.final_rms_px).abs() < 1e-6);
}

#[test]
fn gauge_parameters_do_not_move() {
    let s = scene(0.5, 7);
    let mut rec = s.reconstruction.clone();
    perturb(&mut rec, 8, 0.5, 0.3, 0.1);
    let before = rec.clone();
    let options = least_squares();
    let mut problem = BaProblem::from_reconstruction(&rec, &options).unwrap();
    let gauge = problem.gauge.expect("a gauge is fixed");
    let (scale_image, coordinate) = gauge.scale_image_id.expect("a second image shares points");
    assert_eq!(
        gauge.fixed_pose_image_id,
        *rec.images.keys().next().unwrap()
    );
    assert_ne!(scale_image, gauge.fixed_pose_image_id);
    let fixed = problem
        .images
        .iter()
        .filter(|i| i.freedom == PoseFreedom::Fixed)
        .count();
    assert_eq!(fixed, 1);
    let summary = solve(&mut problem, &options).unwrap();
    assert!(
        summary.final_rms_px < summary.initial_rms_px / 10.0,
        "{summary:?}"
    );
    problem.write_back(&mut rec);
    let a = &before.images[&gauge.fixed_pose_image_id];
    let b = &rec.images[&gauge.fixed_pose_image_id];
    for k in 0..4 {
        assert!(
            (a.qvec[k] - b.qvec[k]).abs() < 1e-14,
            "{:?} {:?}",
            a.qvec,
            b.qvec
        );
    }
    assert_eq!(a.tvec, b.tvec);
    let a = &before.images[&scale_image];
    let b = &rec.images[&scale_image];
    assert_eq!(a.tvec[coordinate], b.tvec[coordinate]);
    // The other coordinates and every other image did move.
    assert!((0..3)
        .filter(|&k| k != coordinate)
        .all(|k| a.tvec[k] != b.tvec[k]));
    let moved = rec
        .images
        .iter()
        .filter(|(id, image)| before.images[id].tvec != image.tvec)
        .count();
    assert_eq!(moved, rec.images.len() - 1);
    // Without a gauge the same data reaches the same RMS (the gauge only picks one of
    // the equivalent solutions).
    let mut free = before.clone();
    let free_summary = bundle_adjust(
        &mut free,
        &BaOptions {
            gauge: Gauge::None,
            ..least_squares()
        },
    )
    .unwrap();
    assert!((free_summary.final_rms_px - summary.final_rms_px).abs() < 1e-4);
}

#[test]
fn robust_loss_resists_five_percent_gross_outliers() {
    let sigma = 0.5;
    let s = scene(sigma, 9);
    let gt = &s.reconstruction;
    let mut start = gt.clone();
    perturb(&mut start, 10, 0.2, 0.1, 0.05);

    let mut clean = start.clone();
    bundle_adjust(&mut clean, &least_squares()).unwrap();
    let (clean_error, _) = aligned_centre_errors(&clean, gt);

    let mut corrupted = start.clone();
    let moved = add_outliers(&mut corrupted, 0.05, 12);
    assert!(moved as f64 > 0.04 * num_observations(gt) as f64);

    let mut plain = corrupted.clone();
    bundle_adjust(&mut plain, &least_squares()).unwrap();
    let (plain_error, _) = aligned_centre_errors(&plain, gt);

    let mut robust = corrupted.clone();
    let summary = bundle_adjust(
        &mut robust,
        &BaOptions {
            loss: LossFunction::Cauchy { scale: 1.0 },
            ..BaOptions::default()
        },
    )
    .unwrap();
    let (robust_error, _) = aligned_centre_errors(&robust, gt);
    let mut huber = corrupted.clone();
    bundle_adjust(
        &mut huber,
        &BaOptions {
            loss: LossFunction::Huber { scale: 1.0 },
            ..BaOptions::default()
        },
    )
    .unwrap();
    let (huber_error, _) = aligned_centre_errors(&huber, gt);
    println!(
        "centre error (m): outlier-free {clean_error:.5}, least squares {plain_error:.5}, \
         Cauchy {robust_error:.5}, Huber {huber_error:.5}; {summary:?}"
    );
    // Cauchy stays near the outlier-free solution, least squares does not.
    assert!(
        robust_error < 2.0 * clean_error + 0.002,
        "Cauchy {robust_error} vs clean {clean_error}"
    );
    assert!(
        plain_error > 4.0 * robust_error,
        "least squares {plain_error} vs Cauchy {robust_error}"
    );
    assert!(
        huber_error < plain_error,
        "Huber {huber_error} vs least squares {plain_error}"
    );
}

#[test]
fn sparse_and_dense_reduced_systems_give_the_same_solution() {
    let s = scene(0.5, 13);
    let mut start = s.reconstruction.clone();
    perturb(&mut start, 14, 0.5, 0.3, 0.1);
    let mut dense = start.clone();
    let dense_summary = bundle_adjust(&mut dense, &least_squares()).unwrap();
    let mut sparse = start.clone();
    let sparse_summary = bundle_adjust(
        &mut sparse,
        &BaOptions {
            dense_threshold: 0,
            ..least_squares()
        },
    )
    .unwrap();
    assert_eq!(
        dense_summary.linear_solver,
        tiepoint::refine::ba::LinearSolver::DenseCholesky
    );
    assert_eq!(
        sparse_summary.linear_solver,
        tiepoint::refine::ba::LinearSolver::SparseCholesky
    );
    assert!((dense_summary.final_rms_px - sparse_summary.final_rms_px).abs() < 1e-9);
    let (mean, max) = support::ba::centre_distances(&dense, &sparse);
    assert!(max < 1e-6, "dense and sparse differ: mean {mean} max {max}");
}

#[test]
fn intrinsics_are_recovered_when_refined() {
    let sigma = 0.3;
    let s = scene(sigma, 15);
    let gt = &s.reconstruction;
    let mut start = gt.clone();
    perturb(&mut start, 16, 0.1, 0.05, 0.02);
    // Focal lengths 1 % off, distortion zeroed.
    for camera in start.cameras.values_mut() {
        for &i in camera.model.focal_length_idxs().unwrap() {
            camera.params[i] *= 1.01;
        }
        for &i in camera.model.extra_params_idxs().unwrap() {
            camera.params[i] = 0.0;
        }
    }
    let mut fixed = start.clone();
    let fixed_summary = bundle_adjust(&mut fixed, &least_squares()).unwrap();
    let mut refined = start.clone();
    let summary = bundle_adjust(
        &mut refined,
        &BaOptions {
            refine_intrinsics: true,
            ..least_squares()
        },
    )
    .unwrap();
    println!(
        "intrinsics constant: rms {:.4}; refined: rms {:.4}",
        fixed_summary.final_rms_px, summary.final_rms_px
    );
    assert!(fixed_summary.final_rms_px > 1.5 * sigma);
    assert!(
        (summary.final_rms_px / sigma - 1.0).abs() < 0.2,
        "{summary:?}"
    );
    for (id, camera) in &refined.cameras {
        let truth = &gt.cameras[id];
        for &i in camera.model.focal_length_idxs().unwrap() {
            let relative = (camera.params[i] / truth.params[i] - 1.0).abs();
            assert!(
                relative < 2e-3,
                "camera {id} focal {} vs {}",
                camera.params[i],
                truth.params[i]
            );
        }
        // The principal point is not refined by default.
        for &i in camera.model.principal_point_idxs().unwrap() {
            assert_eq!(camera.params[i], start.cameras[id].params[i]);
        }
    }
}
