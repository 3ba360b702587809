//! Bundle adjustment: Levenberg–Marquardt with the Schur complement over image poses,
//! 3D points and (on request) camera intrinsics of every COLMAP 3.8 camera model.
//!
//! - [`problem`]: the parameter blocks built from a model, the gauge, writing back;
//! - [`residuals`]: the reprojection residual with analytic Jacobians;
//! - [`solver`]: the LM iteration (robust loss, Schur complement, faer);
//! - [`summary`]: what a run did.
//!
//! Assumed: the model's poses are `cam_from_world` (COLMAP's), pixels in COLMAP's
//! convention (first pixel centre at (0.5, 0.5)), cameras of models 0–10.
pub mod problem;
pub mod residuals;
pub mod solver;
pub mod summary;

pub use problem::{BaProblem, Gauge, GaugeFix, PoseFreedom};
pub use solver::solve;
pub use summary::{BaSummary, LinearSolver, Termination};

use crate::colmap::camera_models::CameraModelError;
use crate::colmap::Reconstruction;

/// The robust loss `rho` applied to the squared residual norm `s` of each observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LossFunction {
    /// `rho(s) = s`: plain least squares.
    Trivial,
    /// `rho(s) = s` for `s <= scale^2`, else `2 scale sqrt(s) - scale^2` (pixels).
    Huber { scale: f64 },
    /// `rho(s) = scale^2 ln(1 + s / scale^2)` (pixels).
    Cauchy { scale: f64 },
}

/// Options of one bundle adjustment; each field says its default.
#[derive(Debug, Clone, PartialEq)]
pub struct BaOptions {
    /// Robust loss. Default: Cauchy with a 1 px scale.
    pub loss: LossFunction,
    /// Refine focal length(s) and distortion of every camera. Default: false.
    pub refine_intrinsics: bool,
    /// With `refine_intrinsics`, also the principal point. Default: false (COLMAP's
    /// `bundle_adjuster` default too: it is poorly constrained).
    pub refine_principal_point: bool,
    /// How the gauge is fixed. Default: [`Gauge::FirstPoseAndScale`].
    pub gauge: Gauge,
    /// Iterations, accepted or not. Default: 100 (COLMAP's).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    /// Default: 1e-6 (Ceres').
    pub function_tolerance: f64,
    /// Stop when the largest gradient entry is below this. Default: 1e-10.
    pub gradient_tolerance: f64,
    /// Stop when the step is below this relative to the parameters. Default: 1e-8.
    pub parameter_tolerance: f64,
    /// Initial damping. Default: 1e-4 (Ceres' initial trust region radius 1e4).
    pub initial_lambda: f64,
    /// Reduced camera systems with at most this many unknowns are solved dense,
    /// larger ones sparse. Default: 3000 (a 3000 x 3000 dense Cholesky takes about a
    /// second on two cores; the block sparse pattern of larger problems pays off).
    pub dense_threshold: usize,
}

impl Default for BaOptions {
    fn default() -> Self {
        Self {
            loss: LossFunction::Cauchy { scale: 1.0 },
            refine_intrinsics: false,
            refine_principal_point: false,
            gauge: Gauge::FirstPoseAndScale,
            max_iterations: 100,
            function_tolerance: 1e-6,
            gradient_tolerance: 1e-10,
            parameter_tolerance: 1e-8,
            initial_lambda: 1e-4,
            dense_threshold: 3000,
        }
    }
}

impl BaOptions {
    /// Checks every option's range.
    pub fn check(&self) -> Result<(), BaError> {
        let invalid = |field: &str, reason: &str| {
            Err(BaError::InvalidOption {
                field: field.to_string(),
                reason: reason.to_string(),
            })
        };
        match self.loss {
            LossFunction::Huber { scale } | LossFunction::Cauchy { scale }
                if !(scale.is_finite() && scale > 0.0) =>
            {
                return invalid("loss scale", "must be a positive number of pixels");
            }
            _ => {}
        }
        for (field, value) in [
            ("function_tolerance", self.function_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
            ("parameter_tolerance", self.parameter_tolerance),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return invalid(field, "must be finite and >= 0");
            }
        }
        if !(self.initial_lambda.is_finite() && self.initial_lambda > 0.0) {
            return invalid("initial_lambda", "must be finite and > 0");
        }
        Ok(())
    }
}

/// What can go wrong in bundle adjustment; each variant names the item.
#[derive(Debug, thiserror::Error)]
pub enum BaError {
    #[error("3D point {point3d_id}: track names image {image_id}, which is not in the model")]
    MissingImage { point3d_id: u64, image_id: u32 },
    #[error("3D point {point3d_id}: track names 2D point {point2d_idx} of image {image_id}, which does not exist")]
    MissingPoint2D {
        point3d_id: u64,
        image_id: u32,
        point2d_idx: u32,
    },
    #[error("image {image_id}: camera {camera_id} is not in the model")]
    MissingCamera { image_id: u32, camera_id: u32 },
    #[error("camera {camera_id}: {source}")]
    Camera {
        camera_id: u32,
        source: CameraModelError,
    },
    #[error("bundle adjustment option {field}: {reason}")]
    InvalidOption { field: String, reason: String },
    #[error("bundle adjustment: the initial reprojection cost is not finite (a point at depth 0 or a non-finite parameter)")]
    NonFiniteInitialCost,
}

/// Bundle-adjusts `rec` in place: builds the problem, solves it, writes poses, points
/// and (with `refine_intrinsics`) intrinsics back.
pub fn bundle_adjust(rec: &mut Reconstruction, options: &BaOptions) -> Result<BaSummary, BaError> {
    let mut problem = BaProblem::from_reconstruction(rec, options)?;
    let summary = solve(&mut problem, options)?;
    problem.write_back(rec);
    Ok(summary)
}
