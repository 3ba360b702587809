//! The reprojection residual and its Jacobians.
//!
//! Residual of one observation, in pixels (COLMAP's convention, first pixel centre at
//! (0.5, 0.5)): `img_from_cam(params, (x/z, y/z)) - observed`, with
//! `(x, y, z) = R * point_in_world + t` for the image's `cam_from_world = (R, t)`.
//!
//! Jacobians (checked against central finite differences for every COLMAP 3.8 camera
//! model in `tests/ba_jacobians.rs`):
//! - pose: the rotation is updated by a left angle-axis increment,
//!   `R <- exp([dw]x) R` (on the quaternion: `q <- exp(dw) * q`), the translation
//!   additively, `t <- t + dt`; so `d point_in_cam / d dw = -[R X]x`,
//!   `d point_in_cam / d dt = I`, `d point_in_cam / d X = R` (hand-derived);
//! - `d (u, v) / d point_in_cam` of the perspective division, by hand;
//! - `d pixel / d (u, v)` through the lens distortion, and `d pixel / d params`, by
//!   forward-mode dual numbers ([`Jet`]) through the camera model's own generic
//!   projection ([`CameraModel::img_from_cam_generic`]), so every model 0–10 is
//!   differentiated exactly (no finite differences) by the very code that projects.
//!
//! A point at depth `|z| < f64::EPSILON` gives no residual (zero residual and
//! Jacobians, `valid = false`); a point behind the camera (negative depth) is
//! evaluated as COLMAP's cost function does, and its depth is reported so that the
//! filter can drop it.
use std::ops::{Add, Div, Mul, Neg, Sub};

use nalgebra::{Matrix3, Vector3};

use crate::colmap::camera_models::{CameraModel, CameraModelError, Real};

/// The most parameters a COLMAP 3.8 camera model has (FULL_OPENCV, THIN_PRISM_FISHEYE).
pub const MAX_CAMERA_PARAMS: usize = 12;

/// A forward-mode dual number with `N` derivative components.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jet<const N: usize> {
    /// The value.
    pub v: f64,
    /// The derivatives with respect to the `N` seeded inputs.
    pub d: [f64; N],
}

impl<const N: usize> Jet<N> {
    /// A constant (all derivatives zero).
    pub fn constant(v: f64) -> Self {
        Self { v, d: [0.0; N] }
    }

    /// The `i`-th input variable with value `v`.
    pub fn variable(v: f64, i: usize) -> Self {
        let mut d = [0.0; N];
        d[i] = 1.0;
        Self { v, d }
    }

    fn scaled(self, value: f64, factor: f64) -> Self {
        let mut d = self.d;
        for x in &mut d {
            *x *= factor;
        }
        Self { v: value, d }
    }
}

impl<const N: usize> PartialOrd for Jet<N> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        self.v.partial_cmp(&other.v)
    }
}

impl<const N: usize> Add for Jet<N> {
    type Output = Self;
    fn add(mut self, o: Self) -> Self {
        self.v += o.v;
        for (a, b) in self.d.iter_mut().zip(o.d) {
            *a += b;
        }
        self
    }
}

impl<const N: usize> Sub for Jet<N> {
    type Output = Self;
    fn sub(mut self, o: Self) -> Self {
        self.v -= o.v;
        for (a, b) in self.d.iter_mut().zip(o.d) {
            *a -= b;
        }
        self
    }
}

impl<const N: usize> Mul for Jet<N> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        let mut d = [0.0; N];
        for i in 0..N {
            d[i] = self.d[i] * o.v + self.v * o.d[i];
        }
        Self { v: self.v * o.v, d }
    }
}

impl<const N: usize> Div for Jet<N> {
    type Output = Self;
    fn div(self, o: Self) -> Self {
        let inv = 1.0 / o.v;
        let value = self.v * inv;
        let mut d = [0.0; N];
        for i in 0..N {
            d[i] = (self.d[i] - value * o.d[i]) * inv;
        }
        Self { v: value, d }
    }
}

impl<const N: usize> Neg for Jet<N> {
    type Output = Self;
    fn neg(self) -> Self {
        self.scaled(-self.v, -1.0)
    }
}

impl<const N: usize> Real for Jet<N> {
    fn from_f64(value: f64) -> Self {
        Self::constant(value)
    }
    fn sqrt(self) -> Self {
        let s = self.v.sqrt();
        // d sqrt(x) = dx / (2 sqrt(x)); at 0 the derivative is infinite, as it is.
        self.scaled(s, 0.5 / s)
    }
    fn atan(self) -> Self {
        self.scaled(self.v.atan(), 1.0 / (1.0 + self.v * self.v))
    }
    fn tan(self) -> Self {
        let t = self.v.tan();
        self.scaled(t, 1.0 + t * t)
    }
    fn sin(self) -> Self {
        self.scaled(self.v.sin(), self.v.cos())
    }
    fn cos(self) -> Self {
        self.scaled(self.v.cos(), -self.v.sin())
    }
}

/// One evaluated observation: residual and Jacobians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReprojectionJacobian {
    /// `projected - observed`, pixels.
    pub residual: [f64; 2],
    /// Rows: x, y of the residual; columns: `dw` (3, left rotation increment), `dt` (3).
    pub d_pose: [[f64; 6]; 2],
    /// Rows: x, y; columns: the point's x, y, z in world.
    pub d_point: [[f64; 3]; 2],
    /// Rows: x, y; columns: every camera parameter in the model's order (the first
    /// `num_params`); zeros unless asked for.
    pub d_params: [[f64; MAX_CAMERA_PARAMS]; 2],
    /// `z` of the point in the camera frame.
    pub depth: f64,
    /// False when the depth is below `f64::EPSILON` in magnitude (no residual).
    pub valid: bool,
}

/// Pixel position and `d pixel / d (u, v)` (and `d pixel / d params` when `N` leaves
/// room for them: derivative slots 0, 1 are u, v; slots 2.. the parameters).
fn pixel_with_derivatives<const N: usize>(
    model: CameraModel,
    params: &[f64],
    uv: [f64; 2],
    with_params: bool,
) -> Result<([f64; 2], [[f64; 2]; 2], [[f64; MAX_CAMERA_PARAMS]; 2]), CameraModelError> {
    let jet_params: Vec<Jet<N>> = params
        .iter()
        .enumerate()
        .map(|(i, &p)| {
            if with_params && i + 2 < N {
                Jet::variable(p, i + 2)
            } else {
                Jet::constant(p)
            }
        })
        .collect();
    let xy = model.img_from_cam_generic(
        &jet_params,
        [Jet::variable(uv[0], 0), Jet::variable(uv[1], 1)],
    )?;
    let mut d_uv = [[0.0; 2]; 2];
    let mut d_params = [[0.0; MAX_CAMERA_PARAMS]; 2];
    for r in 0..2 {
        d_uv[r] = [xy[r].d[0], xy[r].d[1]];
        if with_params {
            for i in 0..params.len().min(MAX_CAMERA_PARAMS).min(N.saturating_sub(2)) {
                d_params[r][i] = xy[r].d[i + 2];
            }
        }
    }
    Ok(([xy[0].v, xy[1].v], d_uv, d_params))
}

/// The residual only (pixels): `None` when `|z| < f64::EPSILON`.
pub fn reprojection_residual(
    model: CameraModel,
    params: &[f64],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    point_in_world: &Vector3<f64>,
    observed: [f64; 2],
) -> Result<Option<[f64; 2]>, CameraModelError> {
    let p = rotation * point_in_world + translation;
    if p.z.abs() < f64::EPSILON {
        return Ok(None);
    }
    let xy = model.img_from_cam(params, [p.x / p.z, p.y / p.z])?;
    Ok(Some([xy[0] - observed[0], xy[1] - observed[1]]))
}

/// The residual with its Jacobians (see the module docs); `with_params` adds the
/// Jacobian with respect to the camera parameters.
pub fn reprojection_jacobian(
    model: CameraModel,
    params: &[f64],
    rotation: &Matrix3<f64>,
    translation: &Vector3<f64>,
    point_in_world: &Vector3<f64>,
    observed: [f64; 2],
    with_params: bool,
) -> Result<ReprojectionJacobian, CameraModelError> {
    let rotated = rotation * point_in_world;
    let p = rotated + translation;
    let mut out = ReprojectionJacobian {
        residual: [0.0; 2],
        d_pose: [[0.0; 6]; 2],
        d_point: [[0.0; 3]; 2],
        d_params: [[0.0; MAX_CAMERA_PARAMS]; 2],
        depth: p.z,
        valid: false,
    };
    if p.z.abs() < f64::EPSILON {
        // Still reject unsupported models and wrong parameter counts.
        model.img_from_cam(params, [0.0, 0.0])?;
        return Ok(out);
    }
    let inv_z = 1.0 / p.z;
    let uv = [p.x * inv_z, p.y * inv_z];
    let (xy, d_uv, d_params) = if with_params {
        pixel_with_derivatives::<{ MAX_CAMERA_PARAMS + 2 }>(model, params, uv, true)?
    } else {
        pixel_with_derivatives::<2>(model, params, uv, false)?
    };
    out.residual = [xy[0] - observed[0], xy[1] - observed[1]];
    out.d_params = d_params;
    // d(u, v)/d point_in_cam.
    let d_uv_d_cam = [[inv_z, 0.0, -uv[0] * inv_z], [0.0, inv_z, -uv[1] * inv_z]];
    // d pixel / d point_in_cam = d_uv * d_uv_d_cam (2x3).
    let mut d_cam = [[0.0; 3]; 2];
    for r in 0..2 {
        for c in 0..3 {
            d_cam[r][c] = d_uv[r][0] * d_uv_d_cam[0][c] + d_uv[r][1] * d_uv_d_cam[1][c];
        }
    }
    // d point_in_cam / d dw = -[R X]x.
    let s = rotated;
    let minus_skew = [[0.0, s.z, -s.y], [-s.z, 0.0, s.x], [s.y, -s.x, 0.0]];
    for r in 0..2 {
        for c in 0..3 {
            let mut dw = 0.0;
            let mut dx = 0.0;
            for k in 0..3 {
                dw += d_cam[r][k] * minus_skew[k][c];
                dx += d_cam[r][k] * rotation[(k, c)];
            }
            out.d_pose[r][c] = dw;
            out.d_pose[r][3 + c] = d_cam[r][c];
            out.d_point[r][c] = dx;
        }
    }
    out.valid = true;
    Ok(out)
}
