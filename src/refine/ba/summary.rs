//! What a bundle adjustment did.
use serde::Serialize;

/// How the reduced camera system was solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearSolver {
    /// faer dense Cholesky (LDLT as a fall-back).
    DenseCholesky,
    /// faer sparse Cholesky.
    SparseCholesky,
}

/// Why the solver stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// Relative cost decrease below `function_tolerance`.
    FunctionTolerance,
    /// Step below `parameter_tolerance`.
    ParameterTolerance,
    /// Largest gradient entry below `gradient_tolerance`.
    GradientTolerance,
    /// `max_iterations` reached.
    MaxIterations,
    /// The damping grew without bound: no step decreases the cost.
    NoProgress,
    /// No observation to optimise.
    NothingToOptimise,
}

/// Counts, costs and time of one bundle adjustment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BaSummary {
    pub num_images: usize,
    pub num_points: usize,
    pub num_observations: usize,
    /// Unknowns of the reduced camera system (poses and intrinsics).
    pub num_reduced_unknowns: usize,
    pub linear_solver: LinearSolver,
    /// `1/2 sum rho(|r|^2)` before and after.
    pub initial_cost: f64,
    pub final_cost: f64,
    /// Root mean square of the residual coordinates (x and y separately), pixels.
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    /// Iterations (accepted and rejected steps).
    pub iterations: usize,
    pub successful_steps: usize,
    pub termination: Termination,
    pub seconds: f64,
}
