//! Rigid transforms and rotation helpers.
//!
//! [`Rigid3`] is COLMAP's `cam_from_world` convention: `x_cam = R * x_world + t`, with
//! the rotation kept as a unit quaternion. COLMAP stores quaternions as (w, x, y, z);
//! [`Rigid3::from_colmap`] / [`Rigid3::to_colmap`] convert that order. Angles returned
//! by the helpers are in degrees, clamped so that rounding never yields NaN.
use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// A rigid transform `b_from_a`: `x_b = rotation * x_a + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid3 {
    pub rotation: UnitQuaternion<f64>,
    pub translation: Vector3<f64>,
}

impl Rigid3 {
    pub fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// From a rotation matrix (re-orthonormalised to the nearest rotation) and a translation.
    pub fn from_rotation_matrix(rotation: &Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation: UnitQuaternion::from_matrix(rotation),
            translation,
        }
    }

    /// From COLMAP's `qvec` (w, x, y, z; normalised here) and `tvec`.
    pub fn from_colmap(qvec: [f64; 4], tvec: [f64; 3]) -> Self {
        let q = Quaternion::new(qvec[0], qvec[1], qvec[2], qvec[3]);
        Self {
            rotation: UnitQuaternion::from_quaternion(q),
            translation: Vector3::from(tvec),
        }
    }

    /// COLMAP's `qvec` (w, x, y, z) and `tvec`.
    pub fn to_colmap(&self) -> ([f64; 4], [f64; 3]) {
        let q = self.rotation.quaternion();
        (
            [q.w, q.i, q.j, q.k],
            [self.translation.x, self.translation.y, self.translation.z],
        )
    }

    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }

    /// Applies the transform: `x_b = R x_a + t`.
    pub fn transform_point(&self, point_in_a: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * point_in_a + self.translation
    }

    /// `a_from_b` from `b_from_a`.
    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self {
            rotation,
            translation: -(rotation * self.translation),
        }
    }

    /// `c_from_a = self (c_from_b) * b_from_a`.
    pub fn compose(&self, b_from_a: &Rigid3) -> Self {
        Self {
            rotation: self.rotation * b_from_a.rotation,
            translation: self.rotation * b_from_a.translation + self.translation,
        }
    }

    /// For a `cam_from_world` transform: the camera centre in world coordinates, `-R^T t`.
    pub fn camera_center_in_world(&self) -> Vector3<f64> {
        -(self.rotation.inverse() * self.translation)
    }
}

/// Rotation matrix of COLMAP's quaternion (w, x, y, z), normalised first.
pub fn rotation_from_colmap_qvec(qvec: [f64; 4]) -> Matrix3<f64> {
    Rigid3::from_colmap(qvec, [0.0; 3]).rotation_matrix()
}

/// Angle in degrees of the rotation `a^T b` (the geodesic distance between two rotations).
pub fn rotation_angle_between_deg(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let relative = a.transpose() * b;
    let cos = ((relative.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
    cos.acos().to_degrees()
}

/// Angle in degrees of a rotation matrix, re-orthonormalised first.
pub fn rotation_angle_deg(rotation: &Matrix3<f64>) -> f64 {
    Rotation3::from_matrix(rotation).angle().to_degrees()
}

/// Angle in degrees between two vectors; `None` when either has zero length.
pub fn angle_between_vectors_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
    let norms = a.norm() * b.norm();
    if !(norms > 0.0) || !norms.is_finite() {
        return None;
    }
    Some((a.dot(b) / norms).clamp(-1.0, 1.0).acos().to_degrees())
}

/// Angle in degrees between two directions without their sign (`min(θ, 180° − θ)`),
/// as a translation recovered from an essential matrix has no sign.
pub fn angle_between_directions_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
    angle_between_vectors_deg(a, b).map(|angle| angle.min(180.0 - angle))
}

/// The cross-product matrix `[v]x` (so `[v]x w = v × w`).
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
