//! Levenberg–Marquardt on the Schur complement.
//!
//! One iteration:
//! 1. Residuals and Jacobians of every observation, in parallel (rayon).
//! 2. Robust loss by iteratively reweighted least squares: each observation's
//!    residual block gets the weight `w = rho'(|r|^2)` of the loss at the current
//!    residual (Huber or Cauchy, [`LossFunction`]); the normal equations are those of
//!    the reweighted problem, `J^T W J dx = -J^T W r` (the first-order form of Triggs'
//!    correction: the term in `rho''` is left out, which keeps the matrix positive
//!    semi-definite). Steps are accepted on the true robust cost
//!    `1/2 sum rho(|r|^2)`, so the method descends on it.
//! 3. Damping `lambda * clamp(diag(J^T W J), 1e-6, 1e32)` on every diagonal (Ceres'
//!    Levenberg–Marquardt scaling), on the camera and the point blocks alike.
//! 4. Points eliminated: per point the damped 3x3 block `V` is inverted and
//!    `S = U - W V^-1 W^T` accumulated block by block (per image pose, per camera
//!    intrinsics) in parallel, then the reduced camera system `S dc = rhs` is solved
//!    with faer: dense Cholesky (LDLT as a fall-back) up to
//!    [`BaOptions::dense_threshold`] unknowns (default 3000), sparse Cholesky (faer's
//!    supernodal/simplicial LLT on the block pattern) above. Points follow by
//!    back-substitution, `dp = V^-1 (-g_p - W^T dc)`.
//! 5. Gain ratio `(cost - cost_new) / predicted`, predicted from the damped model;
//!    accepted above 1e-3, then `lambda *= max(1/3, 1 - (2 rho - 1)^3)` (Nielsen),
//!    else `lambda *= nu, nu *= 2`.
//!
//! Memory: the Jacobians of every observation are kept for the iteration (about
//! 0.5 KB per observation), the dense reduced system as at most
//! min(threads, 512 MB / (8 n^2)) partial sums of n x n doubles.
//!
//! Stops (like Ceres): relative cost decrease below `function_tolerance`, step below
//! `parameter_tolerance * (|x| + parameter_tolerance)`, largest gradient entry below
//! `gradient_tolerance`, `lambda` beyond 1e32, or `max_iterations` iterations
//! (accepted and rejected steps both count, as in Ceres).
use std::collections::HashMap;
use std::time::Instant;

use faer::linalg::solvers::Solve;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Side};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::problem::{BaProblem, BaState, PoseFreedom};
use super::residuals::{reprojection_jacobian, reprojection_residual, MAX_CAMERA_PARAMS};
use super::summary::{BaSummary, LinearSolver, Termination};
use super::{BaError, BaOptions, LossFunction};

const MAX_BLOCK: usize = MAX_CAMERA_PARAMS;

/// The camera-side unknowns: one block per free image pose (6) and per camera with
/// refined intrinsics (its refined parameters).
struct Layout {
    pose_block: Vec<Option<usize>>,
    intr_block: Vec<Option<usize>>,
    dims: Vec<usize>,
    offsets: Vec<usize>,
    /// Global indices held at zero (a fixed translation coordinate).
    fixed_vars: Vec<usize>,
    size: usize,
}

impl Layout {
    fn new(problem: &BaProblem) -> Self {
        let mut dims = Vec::new();
        let mut offsets = Vec::new();
        let mut fixed_vars = Vec::new();
        let mut size = 0;
        let mut push = |dim: usize, dims: &mut Vec<usize>, offsets: &mut Vec<usize>| {
            dims.push(dim);
            offsets.push(size);
            size += dim;
            dims.len() - 1
        };
        let pose_block: Vec<Option<usize>> = problem
            .images
            .iter()
            .map(|image| match image.freedom {
                PoseFreedom::Fixed => None,
                PoseFreedom::Free => Some(push(6, &mut dims, &mut offsets)),
                PoseFreedom::FixedTranslationCoordinate(k) => {
                    let b = push(6, &mut dims, &mut offsets);
                    fixed_vars.push(offsets[b] + 3 + k);
                    Some(b)
                }
            })
            .collect();
        let intr_block = problem
            .cameras
            .iter()
            .map(|camera| {
                (!camera.refined_params.is_empty())
                    .then(|| push(camera.refined_params.len(), &mut dims, &mut offsets))
            })
            .collect();
        Layout {
            pose_block,
            intr_block,
            dims,
            offsets,
            fixed_vars,
            size,
        }
    }
}

/// A camera-side Jacobian segment of one observation.
#[derive(Clone, Copy)]
struct Seg {
    block: usize,
    dim: usize,
    j: [[f64; MAX_BLOCK]; 2],
}

#[derive(Clone, Copy)]
struct ObsEval {
    r: [f64; 2],
    w: f64,
    jp: [[f64; 3]; 2],
    segs: [Option<Seg>; 2],
}

impl LossFunction {
    /// `rho(s)` and `rho'(s)` at the squared residual norm `s`.
    pub fn evaluate(self, s: f64) -> (f64, f64) {
        match self {
            LossFunction::Trivial => (s, 1.0),
            LossFunction::Huber { scale } => {
                let b = scale * scale;
                if s <= b {
                    (s, 1.0)
                } else {
                    let r = s.sqrt();
                    (2.0 * scale * r - b, scale / r)
                }
            }
            LossFunction::Cauchy { scale } => {
                let b = scale * scale;
                let t = 1.0 + s / b;
                (b * t.ln(), 1.0 / t)
            }
        }
    }
}

fn rotation_matrix(q: &UnitQuaternion<f64>) -> Matrix3<f64> {
    q.to_rotation_matrix().into_inner()
}

fn evaluate_jacobians(
    problem: &BaProblem,
    state: &BaState,
    layout: &Layout,
    loss: LossFunction,
) -> Result<Vec<ObsEval>, BaError> {
    let rotations: Vec<Matrix3<f64>> = state.rotations.iter().map(rotation_matrix).collect();
    problem
        .observations
        .par_iter()
        .map(|o| {
            let image = &problem.images[o.image];
            let camera = &problem.cameras[image.camera];
            let params = &state.camera_params[image.camera];
            let with_params = !camera.refined_params.is_empty();
            let jac = reprojection_jacobian(
                camera.model,
                params,
                &rotations[o.image],
                &state.translations[o.image],
                &state.points[o.point],
                o.observed,
                with_params,
            )
            .map_err(|source| BaError::Camera {
                camera_id: camera.camera_id,
                source,
            })?;
            let mut eval = ObsEval {
                r: jac.residual,
                w: 0.0,
                jp: jac.d_point,
                segs: [None, None],
            };
            if !jac.valid {
                eval.jp = [[0.0; 3]; 2];
                return Ok(eval);
            }
            let s = jac.residual[0].powi(2) + jac.residual[1].powi(2);
            eval.w = loss.evaluate(s).1;
            if let Some(block) = layout.pose_block[o.image] {
                let mut j = [[0.0; MAX_BLOCK]; 2];
                for r in 0..2 {
                    j[r][..6].copy_from_slice(&jac.d_pose[r]);
                    if let PoseFreedom::FixedTranslationCoordinate(k) = image.freedom {
                        j[r][3 + k] = 0.0;
                    }
                }
                eval.segs[0] = Some(Seg { block, dim: 6, j });
            }
            if let Some(block) = layout.intr_block[image.camera] {
                let mut j = [[0.0; MAX_BLOCK]; 2];
                for r in 0..2 {
                    for (k, &idx) in camera.refined_params.iter().enumerate() {
                        j[r][k] = jac.d_params[r][idx];
                    }
                }
                eval.segs[1] = Some(Seg {
                    block,
                    dim: camera.refined_params.len(),
                    j,
                });
            }
            Ok(eval)
        })
        .collect()
}

/// Total cost `1/2 sum rho(|r|^2)` and the sum of squared residuals; `None` when a
/// value is not finite.
fn evaluate_cost(
    problem: &BaProblem,
    state: &BaState,
    loss: LossFunction,
) -> Result<Option<(f64, f64)>, BaError> {
    let rotations: Vec<Matrix3<f64>> = state.rotations.iter().map(rotation_matrix).collect();
    let (cost, squared) = problem
        .observations
        .par_iter()
        .map(|o| {
            let image = &problem.images[o.image];
            let camera = &problem.cameras[image.camera];
            let r = reprojection_residual(
                camera.model,
                &state.camera_params[image.camera],
                &rotations[o.image],
                &state.translations[o.image],
                &state.points[o.point],
                o.observed,
            )
            .map_err(|source| BaError::Camera {
                camera_id: camera.camera_id,
                source,
            })?;
            Ok(match r {
                Some(r) => {
                    let s = r[0] * r[0] + r[1] * r[1];
                    (0.5 * loss.evaluate(s).0, s)
                }
                None => (0.0, 0.0),
            })
        })
        .try_reduce(|| (0.0, 0.0), |a, b| Ok((a.0 + b.0, a.1 + b.1)))?;
    Ok((cost.is_finite() && squared.is_finite()).then_some((cost, squared)))
}

fn clamp_diag(d: f64) -> f64 {
    d.clamp(1e-6, 1e32)
}

/// Per point: damped `V^-1` and gradient `g_p`.
struct PointSystem {
    v_inv: Matrix3<f64>,
    g: Vector3<f64>,
    v_diag: Vector3<f64>,
}

fn point_systems(problem: &BaProblem, evals: &[ObsEval], lambda: f64) -> Vec<PointSystem> {
    problem
        .point_ranges
        .par_iter()
        .map(|range| {
            let mut v = Matrix3::zeros();
            let mut g = Vector3::zeros();
            for e in &evals[range.clone()] {
                for r in 0..2 {
                    let jp = Vector3::from(e.jp[r]);
                    v += e.w * jp * jp.transpose();
                    g += e.w * e.r[r] * jp;
                }
            }
            let v_diag = Vector3::new(v[(0, 0)], v[(1, 1)], v[(2, 2)]);
            let mut damped = v;
            for k in 0..3 {
                damped[(k, k)] += lambda * clamp_diag(v_diag[k]);
            }
            let v_inv = damped
                .cholesky()
                .map(|c| c.inverse())
                .or_else(|| {
                    let mut reg = damped;
                    let eps = 1e-9 * (damped.trace().abs() + 1.0);
                    for k in 0..3 {
                        reg[(k, k)] += eps;
                    }
                    reg.try_inverse()
                })
                .unwrap_or_else(Matrix3::zeros);
            PointSystem { v_inv, g, v_diag }
        })
        .collect()
}

/// Where the reduced camera system is accumulated.
enum Storage {
    /// Block `(a, b)`, `a <= b`: rows of block `a`, columns of block `b`, row-major.
    Blocks(HashMap<(usize, usize), Vec<f64>>),
    /// Row-major `n x n`; blocks `(a, b)`, `a <= b`, at their offsets (the upper
    /// triangle plus full diagonal blocks).
    Dense(Vec<f64>),
}

/// Accumulation of the reduced camera system, its right-hand side, gradient and the
/// diagonal of `J^T W J` on the camera side.
struct Accumulator {
    storage: Storage,
    size: usize,
    rhs: Vec<f64>,
    grad: Vec<f64>,
    u_diag: Vec<f64>,
}

impl Accumulator {
    fn new(size: usize, dense: bool) -> Self {
        Accumulator {
            storage: if dense {
                Storage::Dense(vec![0.0; size * size])
            } else {
                Storage::Blocks(HashMap::new())
            },
            size,
            rhs: vec![0.0; size],
            grad: vec![0.0; size],
            u_diag: vec![0.0; size],
        }
    }

    fn merge(mut self, other: Accumulator) -> Accumulator {
        match (&mut self.storage, other.storage) {
            (Storage::Dense(a), Storage::Dense(b)) => {
                for (x, y) in a.iter_mut().zip(b) {
                    *x += y;
                }
            }
            (Storage::Blocks(a), Storage::Blocks(b)) => {
                let (mut big, small) = if a.len() >= b.len() {
                    (std::mem::take(a), b)
                } else {
                    (b, std::mem::take(a))
                };
                for (key, values) in small {
                    match big.get_mut(&key) {
                        Some(target) => {
                            for (t, v) in target.iter_mut().zip(values) {
                                *t += v;
                            }
                        }
                        None => {
                            big.insert(key, values);
                        }
                    }
                }
                *a = big;
            }
            // Both sides are always built with the same storage.
            _ => {}
        }
        for (a, b) in self.rhs.iter_mut().zip(other.rhs) {
            *a += b;
        }
        for (a, b) in self.grad.iter_mut().zip(other.grad) {
            *a += b;
        }
        for (a, b) in self.u_diag.iter_mut().zip(other.u_diag) {
            *a += b;
        }
        self
    }

    /// Adds `f(i, j)` to entry `(i, j)` of block `(block_a, block_b)`, `a <= b`.
    fn add_block(
        &mut self,
        layout: &Layout,
        block_a: usize,
        block_b: usize,
        f: impl Fn(usize, usize) -> f64,
    ) {
        let (da, db) = (layout.dims[block_a], layout.dims[block_b]);
        match &mut self.storage {
            Storage::Blocks(blocks) => {
                let entry = blocks
                    .entry((block_a, block_b))
                    .or_insert_with(|| vec![0.0; da * db]);
                for i in 0..da {
                    for j in 0..db {
                        entry[i * db + j] += f(i, j);
                    }
                }
            }
            Storage::Dense(data) => {
                let n = self.size;
                let (oa, ob) = (layout.offsets[block_a], layout.offsets[block_b]);
                for i in 0..da {
                    let row = &mut data[(oa + i) * n + ob..(oa + i) * n + ob + db];
                    for (j, x) in row.iter_mut().enumerate() {
                        *x += f(i, j);
                    }
                }
            }
        }
    }
}

/// `W = w J_seg^T J_p` (dim x 3).
fn seg_w(seg: &Seg, e: &ObsEval) -> [[f64; 3]; MAX_BLOCK] {
    let mut w = [[0.0; 3]; MAX_BLOCK];
    for i in 0..seg.dim {
        for k in 0..3 {
            w[i][k] = e.w * (seg.j[0][i] * e.jp[0][k] + seg.j[1][i] * e.jp[1][k]);
        }
    }
    w
}

fn build_reduced_system(
    problem: &BaProblem,
    evals: &[ObsEval],
    systems: &[PointSystem],
    layout: &Layout,
    dense: bool,
) -> Accumulator {
    let dims = &layout.dims;
    let offsets = &layout.offsets;
    // Bound the number of partial accumulators (each dense one is n^2 doubles).
    let threads = rayon::current_num_threads().max(1);
    let max_partials = if dense {
        let bytes = (layout.size * layout.size * 8).max(1);
        threads.min((512 << 20) / bytes).max(1)
    } else {
        4 * threads
    };
    let min_len = problem.point_ranges.len().div_ceil(max_partials).max(1);
    problem
        .point_ranges
        .par_iter()
        .zip(systems.par_iter())
        .with_min_len(min_len)
        .fold(
            || Accumulator::new(layout.size, dense),
            |mut acc, (range, system)| {
                let obs = &evals[range.clone()];
                // (block, dim, W, W V^-1) of every segment of the point.
                let mut list: Vec<(usize, [[f64; 3]; MAX_BLOCK], [[f64; 3]; MAX_BLOCK])> =
                    Vec::with_capacity(obs.len() * 2);
                for e in obs {
                    let segs: Vec<&Seg> = e.segs.iter().flatten().collect();
                    for sa in &segs {
                        let off = offsets[sa.block];
                        for i in 0..sa.dim {
                            let g = e.w * (sa.j[0][i] * e.r[0] + sa.j[1][i] * e.r[1]);
                            acc.grad[off + i] += g;
                            acc.rhs[off + i] -= g;
                            acc.u_diag[off + i] +=
                                e.w * (sa.j[0][i] * sa.j[0][i] + sa.j[1][i] * sa.j[1][i]);
                        }
                        for sb in &segs {
                            if sa.block <= sb.block {
                                acc.add_block(layout, sa.block, sb.block, |i, j| {
                                    e.w * (sa.j[0][i] * sb.j[0][j] + sa.j[1][i] * sb.j[1][j])
                                });
                            }
                        }
                        let w = seg_w(sa, e);
                        let mut wv = [[0.0; 3]; MAX_BLOCK];
                        for i in 0..sa.dim {
                            let row = Vector3::from(w[i]);
                            let prod = system.v_inv * row; // V^-1 symmetric
                            wv[i] = [prod.x, prod.y, prod.z];
                        }
                        list.push((sa.block, w, wv));
                    }
                }
                // rhs_c += W V^-1 g_p.
                for (block, _, wv) in &list {
                    let off = offsets[*block];
                    for i in 0..dims[*block] {
                        acc.rhs[off + i] += Vector3::from(wv[i]).dot(&system.g);
                    }
                }
                for (ba, _, wv) in &list {
                    for (bb, w, _) in &list {
                        if ba <= bb {
                            acc.add_block(layout, *ba, *bb, |i, j| {
                                -(wv[i][0] * w[j][0] + wv[i][1] * w[j][1] + wv[i][2] * w[j][2])
                            });
                        }
                    }
                }
                acc
            },
        )
        .reduce(|| Accumulator::new(layout.size, dense), Accumulator::merge)
}

/// Solves the damped reduced system; `None` when the factorisation fails.
fn solve_reduced(
    acc: &Accumulator,
    layout: &Layout,
    lambda: f64,
    solver: LinearSolver,
) -> Option<Vec<f64>> {
    let n = layout.size;
    if n == 0 {
        return Some(Vec::new());
    }
    let mut diag_add = vec![0.0; n];
    for i in 0..n {
        diag_add[i] = lambda * clamp_diag(acc.u_diag[i]);
    }
    for &i in &layout.fixed_vars {
        diag_add[i] += 1.0;
    }
    let mut rhs = Mat::<f64>::zeros(n, 1);
    for i in 0..n {
        rhs[(i, 0)] = acc.rhs[i];
    }
    for &i in &layout.fixed_vars {
        rhs[(i, 0)] = 0.0;
    }
    match solver {
        LinearSolver::DenseCholesky => {
            let Storage::Dense(data) = &acc.storage else {
                return None;
            };
            // The upper triangle (and full diagonal blocks) were accumulated.
            let mut s = Mat::<f64>::from_fn(n, n, |r, c| {
                if r <= c {
                    data[r * n + c]
                } else {
                    data[c * n + r]
                }
            });
            for i in 0..n {
                s[(i, i)] += diag_add[i];
            }
            if let Ok(llt) = s.llt(Side::Lower) {
                llt.solve_in_place(rhs.as_mut());
            } else if let Ok(ldlt) = s.ldlt(Side::Lower) {
                ldlt.solve_in_place(rhs.as_mut());
            } else {
                return None;
            }
        }
        LinearSolver::SparseCholesky => {
            let Storage::Blocks(blocks) = &acc.storage else {
                return None;
            };
            let mut triplets = Vec::new();
            for (&(a, b), values) in blocks {
                let (oa, ob, db) = (layout.offsets[a], layout.offsets[b], layout.dims[b]);
                for i in 0..layout.dims[a] {
                    for j in 0..db {
                        let mut v = values[i * db + j];
                        // Stored as rows of a, columns of b (a <= b): the lower
                        // triangle is its transpose (row in b, column in a).
                        let (row, col) = (ob + j, oa + i);
                        if a == b {
                            if row < col {
                                continue;
                            }
                            if row == col {
                                v += diag_add[row];
                            }
                        }
                        triplets.push(Triplet::new(row, col, v));
                    }
                }
            }
            // Unknowns with no block at all (cannot happen for blocks that have
            // observations, but keep the matrix square and definite).
            let mut has_diag = vec![false; n];
            for t in &triplets {
                if t.row == t.col {
                    has_diag[t.row] = true;
                }
            }
            for i in 0..n {
                if !has_diag[i] {
                    triplets.push(Triplet::new(i, i, diag_add[i].max(1.0)));
                }
            }
            let s = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets).ok()?;
            let llt = s.sp_cholesky(Side::Lower).ok()?;
            llt.solve_in_place(rhs.as_mut());
        }
    }
    let dc: Vec<f64> = (0..n).map(|i| rhs[(i, 0)]).collect();
    dc.iter().all(|v| v.is_finite()).then_some(dc)
}

/// Optimises `problem` in place; the summary says how it went.
pub fn solve(problem: &mut BaProblem, options: &BaOptions) -> Result<BaSummary, BaError> {
    options.check()?;
    let start = Instant::now();
    let layout = Layout::new(problem);
    let solver = if layout.size <= options.dense_threshold {
        LinearSolver::DenseCholesky
    } else {
        LinearSolver::SparseCholesky
    };
    let num_residuals = 2 * problem.observations.len();
    let rms = |squared: f64| {
        if num_residuals == 0 {
            0.0
        } else {
            (squared / num_residuals as f64).sqrt()
        }
    };
    let mut summary = new_summary(problem, &layout, solver);
    let Some((mut cost, squared)) = evaluate_cost(problem, &problem.state, options.loss)? else {
        return Err(BaError::NonFiniteInitialCost);
    };
    summary.initial_cost = cost;
    summary.initial_rms_px = rms(squared);
    summary.final_cost = cost;
    summary.final_rms_px = rms(squared);
    if problem.observations.is_empty() {
        summary.termination = Termination::NothingToOptimise;
        summary.seconds = start.elapsed().as_secs_f64();
        return Ok(summary);
    }

    let mut lambda = options.initial_lambda;
    let mut nu = 2.0;
    let mut evals = evaluate_jacobians(problem, &problem.state, &layout, options.loss)?;
    let mut iteration = 0;
    let termination = loop {
        if iteration >= options.max_iterations {
            break Termination::MaxIterations;
        }
        if lambda > 1e32 {
            break Termination::NoProgress;
        }
        iteration += 1;
        let systems = point_systems(problem, &evals, lambda);
        let acc = build_reduced_system(
            problem,
            &evals,
            &systems,
            &layout,
            solver == LinearSolver::DenseCholesky,
        );
        let max_gradient = acc
            .grad
            .iter()
            .chain(systems.iter().flat_map(|s| s.g.iter()))
            .fold(0.0f64, |m, g| m.max(g.abs()));
        if max_gradient <= options.gradient_tolerance {
            break Termination::GradientTolerance;
        }
        let Some(dc) = solve_reduced(&acc, &layout, lambda, solver) else {
            lambda *= nu;
            nu *= 2.0;
            continue;
        };
        let dp = back_substitute(problem, &evals, &systems, &layout, &dc);
        let predicted = predicted_decrease(&acc, &systems, &layout, &dc, &dp, lambda);
        let step_norm = (dc.iter().map(|v| v * v).sum::<f64>()
            + dp.iter().map(|d| d.norm_squared()).sum::<f64>())
        .sqrt();
        let candidate = apply_step(problem, &layout, &dc, &dp);
        let new = evaluate_cost(problem, &candidate, options.loss)?;
        let accepted = match new {
            Some((new_cost, new_squared)) if predicted > 0.0 => {
                let rho = (cost - new_cost) / predicted;
                if rho > 1e-3 {
                    Some((new_cost, new_squared, rho))
                } else {
                    None
                }
            }
            _ => None,
        };
        match accepted {
            Some((new_cost, new_squared, rho)) => {
                let relative_decrease = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
                let x_norm = state_norm(&candidate);
                problem.state = candidate;
                cost = new_cost;
                summary.final_cost = new_cost;
                summary.final_rms_px = rms(new_squared);
                summary.successful_steps += 1;
                lambda *= (1.0f64 / 3.0).max(1.0 - (2.0 * rho - 1.0).powi(3));
                nu = 2.0;
                if relative_decrease < options.function_tolerance {
                    break Termination::FunctionTolerance;
                }
                if step_norm <= options.parameter_tolerance * (x_norm + options.parameter_tolerance)
                {
                    break Termination::ParameterTolerance;
                }
                evals = evaluate_jacobians(problem, &problem.state, &layout, options.loss)?;
            }
            None => {
                if step_norm
                    <= options.parameter_tolerance
                        * (state_norm(&problem.state) + options.parameter_tolerance)
                {
                    break Termination::ParameterTolerance;
                }
                lambda *= nu;
                nu *= 2.0;
            }
        }
    };
    summary.iterations = iteration;
    summary.termination = termination;
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

/// The summary before the first iteration.
fn new_summary(problem: &BaProblem, layout: &Layout, solver: LinearSolver) -> BaSummary {
    BaSummary {
        num_images: problem.images.len(),
        num_points: problem.point_ids.len(),
        num_observations: problem.observations.len(),
        num_reduced_unknowns: layout.size,
        linear_solver: solver,
        initial_cost: 0.0,
        final_cost: 0.0,
        initial_rms_px: 0.0,
        final_rms_px: 0.0,
        iterations: 0,
        successful_steps: 0,
        termination: Termination::MaxIterations,
        seconds: 0.0,
    }
}

/// Back-substitution for the points: each point's step from the cameras' step `dc`.
fn back_substitute(
    problem: &BaProblem,
    evals: &[ObsEval],
    systems: &[PointSystem],
    layout: &Layout,
    dc: &[f64],
) -> Vec<Vector3<f64>> {
    problem
        .point_ranges
        .par_iter()
        .zip(systems.par_iter())
        .map(|(range, system)| {
            let mut b = -system.g;
            for e in &evals[range.clone()] {
                for seg in e.segs.iter().flatten() {
                    let off = layout.offsets[seg.block];
                    for r in 0..2 {
                        let jdc: f64 = (0..seg.dim).map(|i| seg.j[r][i] * dc[off + i]).sum();
                        b -= e.w * jdc * Vector3::from(e.jp[r]);
                    }
                }
            }
            system.v_inv * b
        })
        .collect()
}

/// Predicted decrease of the damped quadratic model: 1/2 (-g.d + lambda d.D.d).
fn predicted_decrease(
    acc: &Accumulator,
    systems: &[PointSystem],
    layout: &Layout,
    dc: &[f64],
    dp: &[Vector3<f64>],
    lambda: f64,
) -> f64 {
    let mut g_dot = 0.0;
    let mut d_damp = 0.0;
    for i in 0..layout.size {
        g_dot += acc.grad[i] * dc[i];
        d_damp += clamp_diag(acc.u_diag[i]) * dc[i] * dc[i];
    }
    for (system, d) in systems.iter().zip(dp) {
        g_dot += system.g.dot(d);
        for k in 0..3 {
            d_damp += clamp_diag(system.v_diag[k]) * d[k] * d[k];
        }
    }
    0.5 * (-g_dot + lambda * d_damp)
}

fn state_norm(state: &BaState) -> f64 {
    let mut s = 0.0;
    for t in &state.translations {
        s += t.norm_squared() + 1.0;
    }
    for p in &state.points {
        s += p.norm_squared();
    }
    for params in &state.camera_params {
        s += params.iter().map(|v| v * v).sum::<f64>();
    }
    s.sqrt()
}

fn apply_step(problem: &BaProblem, layout: &Layout, dc: &[f64], dp: &[Vector3<f64>]) -> BaState {
    let mut state = problem.state.clone();
    for (i, block) in layout.pose_block.iter().enumerate() {
        let Some(b) = block else { continue };
        let off = layout.offsets[*b];
        let dw = Vector3::new(dc[off], dc[off + 1], dc[off + 2]);
        let mut dt = Vector3::new(dc[off + 3], dc[off + 4], dc[off + 5]);
        if let PoseFreedom::FixedTranslationCoordinate(k) = problem.images[i].freedom {
            dt[k] = 0.0;
        }
        state.rotations[i] = UnitQuaternion::from_scaled_axis(dw) * state.rotations[i];
        state.translations[i] += dt;
    }
    for (c, block) in layout.intr_block.iter().enumerate() {
        let Some(b) = block else { continue };
        let off = layout.offsets[*b];
        for (k, &idx) in problem.cameras[c].refined_params.iter().enumerate() {
            state.camera_params[c][idx] += dc[off + k];
        }
    }
    for (p, d) in state.points.iter_mut().zip(dp) {
        *p += d;
    }
    state
}
