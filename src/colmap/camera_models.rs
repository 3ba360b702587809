//! COLMAP camera models: ids, names, parameter counts, projection and unprojection.
//!
//! Ids 0–10 are the models COLMAP 3.8 knows; their projection (`img_from_cam`) and
//! unprojection (`cam_from_img`) follow COLMAP 3.8's definitions formula for formula,
//! including the Newton iteration COLMAP uses to undistort (central differences, at
//! most 100 steps, stop when the squared step is below 1e-10). Ids 11–17 were added
//! by later COLMAP versions: their parameters are read, stored and written unchanged,
//! but every projection function answers [`CameraModelError::Unsupported`] (or `None`
//! from [`CameraModel::project`]).
//!
//! Conventions:
//! - Pixel coordinates are COLMAP's: the upper-left image corner is (0, 0), the
//!   centre of the first pixel is (0.5, 0.5).
//! - "Normalised" coordinates `uv` are a ray in the camera frame divided by its z:
//!   `(x/z, y/z)` of `point_in_cam` (x right, y down, z forward).
//! - A point is in front of the camera when its z is at least `f64::EPSILON`, COLMAP's
//!   test when it computes reprojection errors.
//!
//! The math is generic over [`Real`] so that bundle adjustment can evaluate it with
//! dual numbers; `f64` wrappers serve everything else.
use std::fmt;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A COLMAP camera model, by its numeric id (`cameras.model` in the database).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CameraModel {
    SimplePinhole = 0,
    Pinhole = 1,
    SimpleRadial = 2,
    Radial = 3,
    OpenCv = 4,
    OpenCvFisheye = 5,
    FullOpenCv = 6,
    Fov = 7,
    SimpleRadialFisheye = 8,
    RadialFisheye = 9,
    ThinPrismFisheye = 10,
    RadTanThinPrismFisheye = 11,
    SimpleDivision = 12,
    Division = 13,
    SimpleFisheye = 14,
    Fisheye = 15,
    Eucm = 16,
    Equirectangular = 17,
}

/// Every model, in id order.
pub const ALL_MODELS: [CameraModel; 18] = [
    CameraModel::SimplePinhole,
    CameraModel::Pinhole,
    CameraModel::SimpleRadial,
    CameraModel::Radial,
    CameraModel::OpenCv,
    CameraModel::OpenCvFisheye,
    CameraModel::FullOpenCv,
    CameraModel::Fov,
    CameraModel::SimpleRadialFisheye,
    CameraModel::RadialFisheye,
    CameraModel::ThinPrismFisheye,
    CameraModel::RadTanThinPrismFisheye,
    CameraModel::SimpleDivision,
    CameraModel::Division,
    CameraModel::SimpleFisheye,
    CameraModel::Fisheye,
    CameraModel::Eucm,
    CameraModel::Equirectangular,
];

impl CameraModel {
    /// The model with this numeric id, if any.
    pub fn from_id(id: i64) -> Option<Self> {
        usize::try_from(id)
            .ok()
            .and_then(|i| ALL_MODELS.get(i).copied())
    }

    /// The model with this COLMAP name (e.g. `SIMPLE_RADIAL`).
    pub fn from_name(name: &str) -> Option<Self> {
        ALL_MODELS.iter().copied().find(|m| m.name() == name)
    }

    pub fn id(self) -> i32 {
        self as i32
    }

    /// COLMAP's name of the model, as in `cameras.txt`.
    pub fn name(self) -> &'static str {
        use CameraModel::*;
        match self {
            SimplePinhole => "SIMPLE_PINHOLE",
            Pinhole => "PINHOLE",
            SimpleRadial => "SIMPLE_RADIAL",
            Radial => "RADIAL",
            OpenCv => "OPENCV",
            OpenCvFisheye => "OPENCV_FISHEYE",
            FullOpenCv => "FULL_OPENCV",
            Fov => "FOV",
            SimpleRadialFisheye => "SIMPLE_RADIAL_FISHEYE",
            RadialFisheye => "RADIAL_FISHEYE",
            ThinPrismFisheye => "THIN_PRISM_FISHEYE",
            RadTanThinPrismFisheye => "RAD_TAN_THIN_PRISM_FISHEYE",
            SimpleDivision => "SIMPLE_DIVISION",
            Division => "DIVISION",
            SimpleFisheye => "SIMPLE_FISHEYE",
            Fisheye => "FISHEYE",
            Eucm => "EUCM",
            Equirectangular => "EQUIRECTANGULAR",
        }
    }

    /// Number of parameters COLMAP stores for the model.
    pub fn num_params(self) -> usize {
        use CameraModel::*;
        match self {
            SimplePinhole => 3,
            Pinhole => 4,
            SimpleRadial => 4,
            Radial => 5,
            OpenCv => 8,
            OpenCvFisheye => 8,
            FullOpenCv => 12,
            Fov => 5,
            SimpleRadialFisheye => 4,
            RadialFisheye => 5,
            ThinPrismFisheye => 12,
            RadTanThinPrismFisheye => 16,
            SimpleDivision => 4,
            Division => 5,
            SimpleFisheye => 3,
            Fisheye => 4,
            Eucm => 6,
            Equirectangular => 2,
        }
    }

    /// Whether COLMAP 3.8 knows this model (ids 0–10); only these can be projected.
    pub fn known_to_colmap_3_8(self) -> bool {
        (self as i32) <= 10
    }
}

impl fmt::Display for CameraModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a camera model function could not be evaluated.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CameraModelError {
    /// Models 11–17 are carried through as parameters only.
    #[error(
        "camera model {model} (id {}) is not known to COLMAP 3.8: its parameters are kept, \
         but tiepoint cannot project or unproject with it",
        model.id()
    )]
    Unsupported { model: CameraModel },
    /// The parameter vector does not have the model's length.
    #[error("camera model {model} takes {expected} parameters, got {got}")]
    WrongParamCount {
        model: CameraModel,
        expected: usize,
        got: usize,
    },
}

/// The scalar the projection math is written over: `f64`, or a dual number for
/// automatic differentiation. Comparisons look at the value only.
pub trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    fn from_f64(value: f64) -> Self;
    fn sqrt(self) -> Self;
    fn atan(self) -> Self;
    fn tan(self) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
}

impl Real for f64 {
    fn from_f64(value: f64) -> Self {
        value
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn atan(self) -> Self {
        f64::atan(self)
    }
    fn tan(self) -> Self {
        f64::tan(self)
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
}

fn c<T: Real>(value: f64) -> T {
    T::from_f64(value)
}

fn abs<T: Real>(x: T) -> T {
    if x < c(0.0) {
        -x
    } else {
        x
    }
}

/// How a supported model maps normalised coordinates to pixels.
#[derive(Clone, Copy)]
enum Family {
    /// One focal length: `f, cx, cy, extra...`.
    SingleFocal,
    /// Two focal lengths: `fx, fy, cx, cy, extra...`.
    TwoFocal,
}

impl CameraModel {
    fn family(self) -> Result<Family, CameraModelError> {
        use CameraModel::*;
        match self {
            SimplePinhole | SimpleRadial | Radial | SimpleRadialFisheye | RadialFisheye => {
                Ok(Family::SingleFocal)
            }
            Pinhole | OpenCv | OpenCvFisheye | FullOpenCv | Fov | ThinPrismFisheye => {
                Ok(Family::TwoFocal)
            }
            _ => Err(CameraModelError::Unsupported { model: self }),
        }
    }

    /// Indices of the focal length(s) in the parameter vector (COLMAP's
    /// `focal_length_idxs`).
    pub fn focal_length_idxs(self) -> Result<&'static [usize], CameraModelError> {
        Ok(match self.family()? {
            Family::SingleFocal => &[0],
            Family::TwoFocal => &[0, 1],
        })
    }

    /// Indices of the principal point (cx, cy) in the parameter vector.
    pub fn principal_point_idxs(self) -> Result<&'static [usize], CameraModelError> {
        Ok(match self.family()? {
            Family::SingleFocal => &[1, 2],
            Family::TwoFocal => &[2, 3],
        })
    }

    /// Indices of the distortion ("extra") parameters in the parameter vector.
    pub fn extra_params_idxs(self) -> Result<&'static [usize], CameraModelError> {
        const ALL: [usize; 12] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11];
        let first = match self.family()? {
            Family::SingleFocal => 3,
            Family::TwoFocal => 4,
        };
        Ok(&ALL[first..self.num_params()])
    }

    /// COLMAP's description of the parameter order, e.g. `"f, cx, cy, k"`.
    pub fn params_info(self) -> Result<&'static str, CameraModelError> {
        use CameraModel::*;
        Ok(match self {
            SimplePinhole => "f, cx, cy",
            Pinhole => "fx, fy, cx, cy",
            SimpleRadial => "f, cx, cy, k",
            Radial => "f, cx, cy, k1, k2",
            OpenCv => "fx, fy, cx, cy, k1, k2, p1, p2",
            OpenCvFisheye => "fx, fy, cx, cy, k1, k2, k3, k4",
            FullOpenCv => "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6",
            Fov => "fx, fy, cx, cy, omega",
            SimpleRadialFisheye => "f, cx, cy, k",
            RadialFisheye => "f, cx, cy, k1, k2",
            ThinPrismFisheye => "fx, fy, cx, cy, k1, k2, p1, p2, k3, k4, sx1, sy1",
            _ => return Err(CameraModelError::Unsupported { model: self }),
        })
    }

    /// COLMAP's initial parameters for an image of `width` x `height` pixels: every
    /// focal length `focal_length`, the principal point at the image centre
    /// (`width / 2`, `height / 2`), distortion zero — except FOV, whose `omega`
    /// starts at 1e-2 as in COLMAP.
    pub fn initialize_params(
        self,
        focal_length: f64,
        width: u64,
        height: u64,
    ) -> Result<Vec<f64>, CameraModelError> {
        let cx = width as f64 / 2.0;
        let cy = height as f64 / 2.0;
        let mut params = match self.family()? {
            Family::SingleFocal => vec![focal_length, cx, cy],
            Family::TwoFocal => vec![focal_length, focal_length, cx, cy],
        };
        params.resize(self.num_params(), 0.0);
        if self == CameraModel::Fov {
            params[4] = 1e-2;
        }
        Ok(params)
    }

    /// The mean of the model's focal lengths.
    pub fn mean_focal_length(self, params: &[f64]) -> Result<f64, CameraModelError> {
        self.check_params(params.len())?;
        let idxs = self.focal_length_idxs()?;
        Ok(idxs.iter().map(|&i| params[i]).sum::<f64>() / idxs.len() as f64)
    }

    fn check_params(self, got: usize) -> Result<(), CameraModelError> {
        self.family()?;
        let expected = self.num_params();
        if got != expected {
            return Err(CameraModelError::WrongParamCount {
                model: self,
                expected,
                got,
            });
        }
        Ok(())
    }

    /// Projects a point in the camera frame to pixels (COLMAP convention, first pixel
    /// centre at 0.5). `None` when the point is not in front of the camera
    /// (z < `f64::EPSILON`), the model is one of 11–17, or `params` has the wrong
    /// length; use [`CameraModel::img_from_cam`] to learn which.
    pub fn project(self, params: &[f64], point_in_cam: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = point_in_cam;
        if z < f64::EPSILON {
            return None;
        }
        self.img_from_cam(params, [x / z, y / z]).ok()
    }

    /// Normalised camera coordinates (x/z, y/z) to pixels, distortion applied
    /// (COLMAP's `WorldToImage`).
    pub fn img_from_cam(
        self,
        params: &[f64],
        uv_normalised: [f64; 2],
    ) -> Result<[f64; 2], CameraModelError> {
        self.img_from_cam_generic(params, uv_normalised)
    }

    /// Pixels to normalised camera coordinates (x/z, y/z), distortion removed by
    /// COLMAP's iterative undistortion (COLMAP's `ImageToWorld`).
    pub fn cam_from_img(self, params: &[f64], xy: [f64; 2]) -> Result<[f64; 2], CameraModelError> {
        self.cam_from_img_generic(params, xy)
    }

    /// [`CameraModel::img_from_cam`] over any [`Real`] scalar.
    pub fn img_from_cam_generic<T: Real>(
        self,
        params: &[T],
        uv: [T; 2],
    ) -> Result<[T; 2], CameraModelError> {
        self.check_params(params.len())?;
        let [u, v] = uv;
        let (fx, fy, cx, cy, extra) = split(self.family()?, params);
        let (xd, yd) = match self {
            CameraModel::Fov => fov_distortion(extra[0], u, v),
            CameraModel::ThinPrismFisheye => {
                let r = (u * u + v * v).sqrt();
                let (uu, vv) = if r > c(f64::EPSILON) {
                    let theta = r.atan();
                    (theta * u / r, theta * v / r)
                } else {
                    (u, v)
                };
                let (du, dv) = self.distortion(extra, uu, vv);
                (uu + du, vv + dv)
            }
            _ => {
                let (du, dv) = self.distortion(extra, u, v);
                (u + du, v + dv)
            }
        };
        Ok([fx * xd + cx, fy * yd + cy])
    }

    /// [`CameraModel::cam_from_img`] over any [`Real`] scalar.
    pub fn cam_from_img_generic<T: Real>(
        self,
        params: &[T],
        xy: [T; 2],
    ) -> Result<[T; 2], CameraModelError> {
        self.check_params(params.len())?;
        let (fx, fy, cx, cy, extra) = split(self.family()?, params);
        let u = (xy[0] - cx) / fx;
        let v = (xy[1] - cy) / fy;
        Ok(match self {
            CameraModel::SimplePinhole | CameraModel::Pinhole => [u, v],
            CameraModel::Fov => {
                let (uu, vv) = fov_undistortion(extra[0], u, v);
                [uu, vv]
            }
            CameraModel::ThinPrismFisheye => {
                let (mut uu, mut vv) = self.iterative_undistortion(extra, u, v);
                let theta = (uu * uu + vv * vv).sqrt();
                let theta_cos_theta = theta * theta.cos();
                if theta_cos_theta > c(f64::EPSILON) {
                    let scale = theta.sin() / theta_cos_theta;
                    uu = uu * scale;
                    vv = vv * scale;
                }
                [uu, vv]
            }
            _ => {
                let (uu, vv) = self.iterative_undistortion(extra, u, v);
                [uu, vv]
            }
        })
    }

    /// The additive distortion (du, dv) at normalised (u, v), for the models whose
    /// projection is `u + du` (every supported model but FOV).
    fn distortion<T: Real>(self, extra: &[T], u: T, v: T) -> (T, T) {
        use CameraModel::*;
        match self {
            SimplePinhole | Pinhole => (c(0.0), c(0.0)),
            SimpleRadial => {
                let k = extra[0];
                let r2 = u * u + v * v;
                let radial = k * r2;
                (u * radial, v * radial)
            }
            Radial => {
                let (k1, k2) = (extra[0], extra[1]);
                let r2 = u * u + v * v;
                let radial = k1 * r2 + k2 * r2 * r2;
                (u * radial, v * radial)
            }
            OpenCv => {
                let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
                let u2 = u * u;
                let uv = u * v;
                let v2 = v * v;
                let r2 = u2 + v2;
                let radial = k1 * r2 + k2 * r2 * r2;
                (
                    u * radial + c::<T>(2.0) * p1 * uv + p2 * (r2 + c::<T>(2.0) * u2),
                    v * radial + c::<T>(2.0) * p2 * uv + p1 * (r2 + c::<T>(2.0) * v2),
                )
            }
            FullOpenCv => {
                let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
                let (k3, k4, k5, k6) = (extra[4], extra[5], extra[6], extra[7]);
                let u2 = u * u;
                let uv = u * v;
                let v2 = v * v;
                let r2 = u2 + v2;
                let r4 = r2 * r2;
                let r6 = r4 * r2;
                let one = c::<T>(1.0);
                let radial =
                    (one + k1 * r2 + k2 * r4 + k3 * r6) / (one + k4 * r2 + k5 * r4 + k6 * r6);
                (
                    u * radial + c::<T>(2.0) * p1 * uv + p2 * (r2 + c::<T>(2.0) * u2) - u,
                    v * radial + c::<T>(2.0) * p2 * uv + p1 * (r2 + c::<T>(2.0) * v2) - v,
                )
            }
            OpenCvFisheye | SimpleRadialFisheye | RadialFisheye => {
                let r = (u * u + v * v).sqrt();
                if r > c(f64::EPSILON) {
                    let theta = r.atan();
                    let theta2 = theta * theta;
                    let one = c::<T>(1.0);
                    let poly = match self {
                        SimpleRadialFisheye => one + extra[0] * theta2,
                        RadialFisheye => {
                            let theta4 = theta2 * theta2;
                            one + extra[0] * theta2 + extra[1] * theta4
                        }
                        _ => {
                            let theta4 = theta2 * theta2;
                            let theta6 = theta4 * theta2;
                            let theta8 = theta4 * theta4;
                            one + extra[0] * theta2
                                + extra[1] * theta4
                                + extra[2] * theta6
                                + extra[3] * theta8
                        }
                    };
                    let thetad = theta * poly;
                    (u * thetad / r - u, v * thetad / r - v)
                } else {
                    (c(0.0), c(0.0))
                }
            }
            ThinPrismFisheye => {
                let (k1, k2, p1, p2) = (extra[0], extra[1], extra[2], extra[3]);
                let (k3, k4, sx1, sy1) = (extra[4], extra[5], extra[6], extra[7]);
                let u2 = u * u;
                let uv = u * v;
                let v2 = v * v;
                let r2 = u2 + v2;
                let r4 = r2 * r2;
                let r6 = r4 * r2;
                let r8 = r6 * r2;
                let radial = k1 * r2 + k2 * r4 + k3 * r6 + k4 * r8;
                (
                    u * radial + c::<T>(2.0) * p1 * uv + p2 * (r2 + c::<T>(2.0) * u2) + sx1 * r2,
                    v * radial + c::<T>(2.0) * p2 * uv + p1 * (r2 + c::<T>(2.0) * v2) + sy1 * r2,
                )
            }
            // FOV is handled by `fov_distortion`; models 11–17 never get here
            // (`check_params` rejected them).
            _ => (c(0.0), c(0.0)),
        }
    }

    /// COLMAP's undistortion: Newton's method on `x + distortion(x) = x0` with a
    /// central-difference Jacobian (relative step 1e-6, at least machine epsilon),
    /// at most 100 iterations, stopping once the squared step is below 1e-10.
    fn iterative_undistortion<T: Real>(self, extra: &[T], u0: T, v0: T) -> (T, T) {
        const NUM_ITERATIONS: usize = 100;
        let max_step_norm: T = c(1e-10);
        let rel_step: T = c(1e-6);
        let eps: T = c(f64::EPSILON);
        let one: T = c(1.0);
        let two: T = c(2.0);
        let (mut x0, mut x1) = (u0, v0);
        for _ in 0..NUM_ITERATIONS {
            let step0 = max_t(eps, abs(rel_step * x0));
            let step1 = max_t(eps, abs(rel_step * x1));
            let (d0, d1) = self.distortion(extra, x0, x1);
            let (d0b0, d0b1) = self.distortion(extra, x0 - step0, x1);
            let (d0f0, d0f1) = self.distortion(extra, x0 + step0, x1);
            let (d1b0, d1b1) = self.distortion(extra, x0, x1 - step1);
            let (d1f0, d1f1) = self.distortion(extra, x0, x1 + step1);
            let j00 = one + (d0f0 - d0b0) / (two * step0);
            let j01 = (d1f0 - d1b0) / (two * step1);
            let j10 = (d0f1 - d0b1) / (two * step0);
            let j11 = one + (d1f1 - d1b1) / (two * step1);
            let r0 = x0 + d0 - u0;
            let r1 = x1 + d1 - v0;
            // 2x2 inverse applied to the residual.
            let det = j00 * j11 - j01 * j10;
            let s0 = (j11 * r0 - j01 * r1) / det;
            let s1 = (j00 * r1 - j10 * r0) / det;
            x0 = x0 - s0;
            x1 = x1 - s1;
            if s0 * s0 + s1 * s1 < max_step_norm {
                break;
            }
        }
        (x0, x1)
    }
}

fn max_t<T: Real>(a: T, b: T) -> T {
    if a < b {
        b
    } else {
        a
    }
}

/// Splits a supported model's parameters into (fx, fy, cx, cy, extra).
fn split<T: Real>(family: Family, params: &[T]) -> (T, T, T, T, &[T]) {
    match family {
        Family::SingleFocal => (params[0], params[0], params[1], params[2], &params[3..]),
        Family::TwoFocal => (params[0], params[1], params[2], params[3], &params[4..]),
    }
}

/// FOV model (Devernay & Faugeras): distorted normalised coordinates, with COLMAP's
/// Taylor expansions near omega = 0 and radius = 0 (threshold 1e-4 on the squares).
fn fov_distortion<T: Real>(omega: T, u: T, v: T) -> (T, T) {
    let eps: T = c(1e-4);
    let radius2 = u * u + v * v;
    let omega2 = omega * omega;
    let factor = if omega2 < eps {
        (omega2 * radius2) / c(3.0) - omega2 / c(12.0) + c(1.0)
    } else if radius2 < eps {
        let tan_half_omega = (omega / c(2.0)).tan();
        (c::<T>(-2.0)
            * tan_half_omega
            * (c::<T>(4.0) * radius2 * tan_half_omega * tan_half_omega - c(3.0)))
            / (c::<T>(3.0) * omega)
    } else {
        let radius = radius2.sqrt();
        let numerator = (radius * c(2.0) * (omega / c(2.0)).tan()).atan();
        numerator / (radius * omega)
    };
    (u * factor, v * factor)
}

/// Inverse of [`fov_distortion`] in closed form, with COLMAP's expansions.
fn fov_undistortion<T: Real>(omega: T, u: T, v: T) -> (T, T) {
    let eps: T = c(1e-4);
    let radius2 = u * u + v * v;
    let omega2 = omega * omega;
    let factor = if omega2 < eps {
        (omega2 * radius2) / c(3.0) - omega2 / c(12.0) + c(1.0)
    } else if radius2 < eps {
        (omega * (omega * omega * radius2 + c(3.0))) / (c::<T>(6.0) * (omega / c(2.0)).tan())
    } else {
        let radius = radius2.sqrt();
        let numerator = (radius * omega).tan();
        numerator / (radius * c(2.0) * (omega / c(2.0)).tan())
    };
    (u * factor, v * factor)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example_params(model: CameraModel) -> Vec<f64> {
        let mut p = model.initialize_params(500.0, 640, 480).unwrap();
        let extra = model.extra_params_idxs().unwrap();
        let values = [0.05, -0.02, 0.001, -0.002, 0.003, 0.01, -0.004, 0.002];
        for (k, &i) in extra.iter().enumerate() {
            p[i] = if model == CameraModel::Fov {
                0.9
            } else {
                values[k]
            };
        }
        if model.focal_length_idxs().unwrap().len() == 2 {
            p[1] = 510.0;
        }
        p
    }

    #[test]
    fn unprojection_inverts_projection_for_every_supported_model() {
        for model in ALL_MODELS
            .iter()
            .copied()
            .filter(|m| m.known_to_colmap_3_8())
        {
            let params = example_params(model);
            for &(u, v) in &[
                (0.0, 0.0),
                (0.1, -0.2),
                (-0.3, 0.25),
                (0.4, 0.3),
                (1e-9, 0.0),
            ] {
                let xy = model.img_from_cam(&params, [u, v]).unwrap();
                let back = model.cam_from_img(&params, xy).unwrap();
                assert!(
                    (back[0] - u).abs() < 1e-9 && (back[1] - v).abs() < 1e-9,
                    "{model}: ({u}, {v}) -> {xy:?} -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn pinhole_projection_by_hand() {
        // f = 100, c = (50, 40): (0.2, -0.1) -> (70, 30).
        let xy = CameraModel::SimplePinhole
            .project(&[100.0, 50.0, 40.0], [0.4, -0.2, 2.0])
            .unwrap();
        assert_eq!(xy, [70.0, 30.0]);
        assert_eq!(
            CameraModel::SimplePinhole.project(&[100.0, 50.0, 40.0], [0.4, -0.2, -2.0]),
            None
        );
    }

    #[test]
    fn simple_radial_by_hand() {
        // u = 0.1, v = 0.2, k = 0.5: r2 = 0.05, factor 1.025 -> (0.1025, 0.205).
        let xy = CameraModel::SimpleRadial
            .img_from_cam(&[10.0, 1.0, 2.0, 0.5], [0.1, 0.2])
            .unwrap();
        assert!((xy[0] - 2.025).abs() < 1e-12 && (xy[1] - 4.05).abs() < 1e-12);
    }

    #[test]
    fn opencv_fisheye_is_equidistant_without_distortion() {
        // theta = atan(r): with k = 0 the image radius is f * atan(r).
        let p = CameraModel::OpenCvFisheye
            .initialize_params(100.0, 200, 200)
            .unwrap();
        let xy = CameraModel::OpenCvFisheye
            .img_from_cam(&p, [1.0, 0.0])
            .unwrap();
        assert!((xy[0] - (100.0 + 100.0 * std::f64::consts::FRAC_PI_4)).abs() < 1e-12);
    }

    #[test]
    fn newer_models_are_rejected_with_a_typed_error() {
        for model in ALL_MODELS
            .iter()
            .copied()
            .filter(|m| !m.known_to_colmap_3_8())
        {
            let params = vec![1.0; model.num_params()];
            assert_eq!(
                model.img_from_cam(&params, [0.0, 0.0]),
                Err(CameraModelError::Unsupported { model })
            );
            assert_eq!(model.project(&params, [0.0, 0.0, 1.0]), None);
        }
        assert!(matches!(
            CameraModel::Pinhole.img_from_cam(&[1.0, 2.0], [0.0, 0.0]),
            Err(CameraModelError::WrongParamCount {
                expected: 4,
                got: 2,
                ..
            })
        ));
    }

    #[test]
    fn initial_params_follow_colmap() {
        assert_eq!(
            CameraModel::SimpleRadial
                .initialize_params(1200.0, 1000, 750)
                .unwrap(),
            vec![1200.0, 500.0, 375.0, 0.0]
        );
        assert_eq!(
            CameraModel::Fov.initialize_params(1.0, 2, 4).unwrap(),
            vec![1.0, 1.0, 1.0, 2.0, 1e-2]
        );
        for model in ALL_MODELS
            .iter()
            .copied()
            .filter(|m| m.known_to_colmap_3_8())
        {
            assert_eq!(
                model.initialize_params(1.0, 2, 2).unwrap().len(),
                model.num_params()
            );
        }
    }

    /// A forward-mode dual number, enough to show the generic math differentiates.
    #[derive(Debug, Clone, Copy, PartialEq)]
    struct Dual {
        v: f64,
        d: f64,
    }

    impl PartialOrd for Dual {
        fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
            self.v.partial_cmp(&other.v)
        }
    }
    impl Add for Dual {
        type Output = Self;
        fn add(self, o: Self) -> Self {
            Dual {
                v: self.v + o.v,
                d: self.d + o.d,
            }
        }
    }
    impl Sub for Dual {
        type Output = Self;
        fn sub(self, o: Self) -> Self {
            Dual {
                v: self.v - o.v,
                d: self.d - o.d,
            }
        }
    }
    impl Mul for Dual {
        type Output = Self;
        fn mul(self, o: Self) -> Self {
            Dual {
                v: self.v * o.v,
                d: self.d * o.v + self.v * o.d,
            }
        }
    }
    impl Div for Dual {
        type Output = Self;
        fn div(self, o: Self) -> Self {
            Dual {
                v: self.v / o.v,
                d: (self.d * o.v - self.v * o.d) / (o.v * o.v),
            }
        }
    }
    impl Neg for Dual {
        type Output = Self;
        fn neg(self) -> Self {
            Dual {
                v: -self.v,
                d: -self.d,
            }
        }
    }
    impl Real for Dual {
        fn from_f64(v: f64) -> Self {
            Dual { v, d: 0.0 }
        }
        fn sqrt(self) -> Self {
            let s = self.v.sqrt();
            Dual {
                v: s,
                d: self.d / (2.0 * s),
            }
        }
        fn atan(self) -> Self {
            Dual {
                v: self.v.atan(),
                d: self.d / (1.0 + self.v * self.v),
            }
        }
        fn tan(self) -> Self {
            let t = self.v.tan();
            Dual {
                v: t,
                d: self.d * (1.0 + t * t),
            }
        }
        fn sin(self) -> Self {
            Dual {
                v: self.v.sin(),
                d: self.d * self.v.cos(),
            }
        }
        fn cos(self) -> Self {
            Dual {
                v: self.v.cos(),
                d: -self.d * self.v.sin(),
            }
        }
    }

    #[test]
    fn generic_projection_differentiates_like_finite_differences() {
        for model in ALL_MODELS
            .iter()
            .copied()
            .filter(|m| m.known_to_colmap_3_8())
        {
            let params = example_params(model);
            let dual_params: Vec<Dual> = params.iter().map(|&p| Dual::from_f64(p)).collect();
            let (u, v) = (0.21, -0.13);
            let xy = model
                .img_from_cam_generic(&dual_params, [Dual { v: u, d: 1.0 }, Dual::from_f64(v)])
                .unwrap();
            let h = 1e-6;
            let plus = model.img_from_cam(&params, [u + h, v]).unwrap();
            let minus = model.img_from_cam(&params, [u - h, v]).unwrap();
            for k in 0..2 {
                let numeric = (plus[k] - minus[k]) / (2.0 * h);
                assert!(
                    (xy[k].d - numeric).abs() < 1e-4 * numeric.abs().max(1.0),
                    "{model}: d/du[{k}] dual {} vs numeric {numeric}",
                    xy[k].d
                );
            }
        }
    }
}
