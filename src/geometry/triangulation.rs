//! Two-view triangulation (linear DLT) and the cheirality test.
//!
//! Decided: the homogeneous DLT on normalised coordinates, solved by SVD — exact for
//! noise-free data and what pose disambiguation needs (only the sign of the depths
//! matters there). Points at infinity (homogeneous w ≈ 0) are reported as `None`.
use nalgebra::{Matrix3x4, Matrix4, Vector2, Vector3, Vector4};

use super::Rigid3;

/// The 3x4 projection matrix `[R | t]` of a `cam_from_world` transform.
pub fn projection_matrix(cam_from_world: &Rigid3) -> Matrix3x4<f64> {
    let mut p = Matrix3x4::zeros();
    p.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&cam_from_world.rotation_matrix());
    p.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&cam_from_world.translation);
    p
}

/// The point whose projections through `cam1_from_world` / `cam2_from_world` are
/// `normalized1` / `normalized2` (least squares on the DLT equations).
pub fn triangulate_point(
    cam1_from_world: &Matrix3x4<f64>,
    cam2_from_world: &Matrix3x4<f64>,
    normalized1: &Vector2<f64>,
    normalized2: &Vector2<f64>,
) -> Option<Vector3<f64>> {
    let mut a = Matrix4::zeros();
    for (row, (p, x)) in [
        (cam1_from_world, normalized1),
        (cam2_from_world, normalized2),
    ]
    .into_iter()
    .enumerate()
    {
        a.set_row(2 * row, &(x.x * p.row(2) - p.row(0)));
        a.set_row(2 * row + 1, &(x.y * p.row(2) - p.row(1)));
    }
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let smallest =
        (0..4).min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]))?;
    let x: Vector4<f64> = v_t.row(smallest).transpose();
    if !(x.w.abs() > f64::EPSILON * x.norm()) {
        return None;
    }
    let point = x.xyz() / x.w;
    point.iter().all(|c| c.is_finite()).then_some(point)
}

/// Depth (z in the camera frame) of a world point seen by `cam_from_world`.
pub fn depth(cam_from_world: &Matrix3x4<f64>, point_in_world: &Vector3<f64>) -> f64 {
    (cam_from_world.row(2) * point_in_world.push(1.0))[0]
}
