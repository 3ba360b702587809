//! The analytic reprojection Jacobians (pose, point, camera parameters) against
//! central finite differences, for every camera model COLMAP 3.8 knows (ids 0–10),
//! at several seeded poses and points.
//!
//! Tolerance: |analytic - numeric| <= 1e-5 * max(1, |numeric|), with steps of
//! 1e-6 relative (1e-7 absolute for the rotation increment); the finite-difference
//! truncation and rounding errors are far below that for these smooth functions.
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use tiepoint::colmap::camera_models::{CameraModel, ALL_MODELS};
use tiepoint::refine::ba::residuals::{reprojection_jacobian, reprojection_residual};
use tiepoint::util::rng::Rng;

fn example_params(model: CameraModel, rng: &mut Rng) -> Vec<f64> {
    let mut p = model.initialize_params(800.0, 1000, 700).unwrap();
    let extra = model.extra_params_idxs().unwrap();
    for (k, &i) in extra.iter().enumerate() {
        // Distortion small enough to stay invertible over the image, non-zero.
        let scale = if k < 2 { 0.05 } else { 0.005 };
        p[i] = rng.range(-scale, scale);
    }
    if model == CameraModel::Fov {
        p[4] = rng.range(0.6, 1.0);
    }
    if model.focal_length_idxs().unwrap().len() == 2 {
        p[1] = 790.0 + rng.range(0.0, 20.0);
    }
    let pp = model.principal_point_idxs().unwrap();
    p[pp[0]] += rng.range(-5.0, 5.0);
    p[pp[1]] += rng.range(-5.0, 5.0);
    p
}

fn residual(
    model: CameraModel,
    params: &[f64],
    q: &UnitQuaternion<f64>,
    t: &Vector3<f64>,
    x: &Vector3<f64>,
    observed: [f64; 2],
) -> [f64; 2] {
    let r: Matrix3<f64> = q.to_rotation_matrix().into_inner();
    reprojection_residual(model, params, &r, t, x, observed)
        .unwrap()
        .unwrap()
}

fn check(name: &str, analytic: f64, numeric: f64) {
    assert!(
        (analytic - numeric).abs() <= 1e-5 * numeric.abs().max(1.0),
        "{name}: analytic {analytic} vs numeric {numeric}"
    );
}

#[test]
fn jacobians_match_central_differences_for_every_colmap_3_8_model() {
    let mut rng = Rng::new(7);
    let models: Vec<CameraModel> = ALL_MODELS
        .iter()
        .copied()
        .filter(|m| m.known_to_colmap_3_8())
        .collect();
    assert_eq!(models.len(), 11);
    for model in models {
        for trial in 0..5 {
            let params = example_params(model, &mut rng);
            let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal()) * 0.3;
            let q = UnitQuaternion::from_scaled_axis(axis);
            let t = Vector3::new(
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
            );
            // A point in front of the camera, up to ~30 degrees off axis.
            let point_in_cam = Vector3::new(
                rng.range(-2.0, 2.0),
                rng.range(-1.5, 1.5),
                rng.range(4.0, 8.0),
            );
            let x = q.inverse() * (point_in_cam - t);
            let observed = [rng.range(0.0, 1000.0), rng.range(0.0, 700.0)];
            let rotation: Matrix3<f64> = q.to_rotation_matrix().into_inner();
            let jac =
                reprojection_jacobian(model, &params, &rotation, &t, &x, observed, true).unwrap();
            assert!(jac.valid);
            let r0 = residual(model, &params, &q, &t, &x, observed);
            for k in 0..2 {
                assert!((jac.residual[k] - r0[k]).abs() < 1e-9, "{model}: residual");
            }
            let tag = |what: &str, i: usize, k: usize| {
                format!("{model} trial {trial}: d r{k} / d {what}[{i}]")
            };
            // Rotation: left increment exp(h e_i) * q.
            for i in 0..3 {
                let h = 1e-7;
                let mut e = Vector3::zeros();
                e[i] = h;
                let plus = residual(
                    model,
                    &params,
                    &(UnitQuaternion::from_scaled_axis(e) * q),
                    &t,
                    &x,
                    observed,
                );
                let minus = residual(
                    model,
                    &params,
                    &(UnitQuaternion::from_scaled_axis(-e) * q),
                    &t,
                    &x,
                    observed,
                );
                for k in 0..2 {
                    check(
                        &tag("dw", i, k),
                        jac.d_pose[k][i],
                        (plus[k] - minus[k]) / (2.0 * h),
                    );
                }
            }
            for i in 0..3 {
                let h = 1e-6 * t[i].abs().max(1.0);
                let (mut tp, mut tm) = (t, t);
                tp[i] += h;
                tm[i] -= h;
                let plus = residual(model, &params, &q, &tp, &x, observed);
                let minus = residual(model, &params, &q, &tm, &x, observed);
                for k in 0..2 {
                    check(
                        &tag("t", i, k),
                        jac.d_pose[k][3 + i],
                        (plus[k] - minus[k]) / (2.0 * h),
                    );
                }
                let h = 1e-6 * x[i].abs().max(1.0);
                let (mut xp, mut xm) = (x, x);
                xp[i] += h;
                xm[i] -= h;
                let plus = residual(model, &params, &q, &t, &xp, observed);
                let minus = residual(model, &params, &q, &t, &xm, observed);
                for k in 0..2 {
                    check(
                        &tag("X", i, k),
                        jac.d_point[k][i],
                        (plus[k] - minus[k]) / (2.0 * h),
                    );
                }
            }
            for i in 0..model.num_params() {
                let h = 1e-6 * params[i].abs().max(1e-2);
                let (mut pp, mut pm) = (params.clone(), params.clone());
                pp[i] += h;
                pm[i] -= h;
                let plus = residual(model, &pp, &q, &t, &x, observed);
                let minus = residual(model, &pm, &q, &t, &x, observed);
                for k in 0..2 {
                    check(
                        &tag("params", i, k),
                        jac.d_params[k][i],
                        (plus[k] - minus[k]) / (2.0 * h),
                    );
                }
            }
            // Without intrinsics the pose and point Jacobians are the same.
            let plain =
                reprojection_jacobian(model, &params, &rotation, &t, &x, observed, false).unwrap();
            assert_eq!(plain.d_pose, jac.d_pose, "{model}");
            assert_eq!(plain.d_point, jac.d_point, "{model}");
        }
    }
}

#[test]
fn newer_models_are_refused_with_a_typed_error() {
    let r = Matrix3::identity();
    let t = Vector3::zeros();
    let x = Vector3::new(0.0, 0.0, 5.0);
    for model in ALL_MODELS
        .iter()
        .copied()
        .filter(|m| !m.known_to_colmap_3_8())
    {
        let params = vec![1.0; model.num_params()];
        assert!(reprojection_jacobian(model, &params, &r, &t, &x, [0.0, 0.0], true).is_err());
    }
}
