//! Which intrinsics the observations constrain (`tiepoint refine --intrinsics auto`),
//! decided by two-fold cross-validation over the model's 3D points.
//!
//! The candidates form a ladder, each freeing more than the one before:
//! intrinsics constant ("fixed"), focal length(s) and distortion ("focal"), and
//! also the principal point ("all"). For each candidate and each fold:
//! 1. bundle adjustment of poses, the fold's fit points and the candidate's
//!    intrinsics, on the fit points only (every other 3D point, by a hash of its id);
//! 2. the held-out points, each re-estimated with those cameras held constant
//!    (a point has its own 3 unknowns, so this is their best fit, not a prediction);
//! 3. each held-out point's robust cost, `1/2 sum rho(|r|^2)` over its track with the
//!    bundle adjustment's own loss.
//!
//! Every point is held out once, so each candidate has a cost for every point. A
//! richer candidate is chosen over the current choice only when it lowers the
//! held-out cost per point by more than [`MIN_Z`] standard errors of the mean
//! paired difference: parameters that fit the noise of the fit points do not lower
//! the cost of points they never saw, parameters the data constrain do. No count of
//! observations enters; a model of few, noisy or badly spread observations keeps
//! its intrinsics because freeing them does not predict better.
//!
//! Decided:
//! - Points, not observations or images, are the unit held out: an observation's
//!   point is estimated from the rest of its track, so leaving out single
//!   observations would score the same fit twice.
//! - The ladder is global, as the bundle adjustment's flags are: every camera of
//!   the model frees the same parameters.
//! - "fixed" keeps the input's intrinsics, which the mapper estimated from every
//!   point (held-out ones included): that favours "fixed" slightly, so the test is
//!   conservative towards keeping parameters constant.
use std::collections::HashMap;
use std::time::Instant;

use nalgebra::Matrix3;
use serde::Serialize;

use crate::colmap::Reconstruction;

use super::ba::residuals::reprojection_residual;
use super::ba::{solve, BaError, BaOptions, BaProblem, Gauge, PoseFreedom};

/// A richer candidate must lower the mean held-out cost per point by this many
/// standard errors: a one-sided test at 2.5 % (the normal quantile 1.96), so that
/// parameters that do not predict better are freed in at most 1 of 40 models.
pub const MIN_Z: f64 = 1.96;

/// At most this many 3D points take part in the cross-validation, chosen by a hash
/// of their id (spread over the whole model): a camera's intrinsics are at most ten
/// numbers, and the test's z grows with the square root of the points, so 20,000
/// points (about 80,000 observations) decide as clearly as a dense model's 100,000
/// at a fifth of the time. Only the power of the test depends on it, never which
/// way a clear case goes; the rounds then use every point.
pub const MAX_POINTS: usize = 20_000;

/// Which intrinsics bundle adjustment refines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum IntrinsicsMode {
    /// Those the observations constrain, by cross-validation (module docs).
    Auto,
    /// Intrinsics constant.
    Fixed,
    /// Focal length(s) and distortion.
    Focal,
    /// Focal length(s), distortion and principal point.
    All,
}

impl IntrinsicsMode {
    /// `(refine focal and distortion, refine principal point)` of a fixed mode;
    /// `None` for [`IntrinsicsMode::Auto`].
    pub fn flags(self) -> Option<(bool, bool)> {
        match self {
            IntrinsicsMode::Auto => None,
            IntrinsicsMode::Fixed => Some((false, false)),
            IntrinsicsMode::Focal => Some((true, false)),
            IntrinsicsMode::All => Some((true, true)),
        }
    }

    /// The lowercase name, as on the command line.
    pub fn name(self) -> &'static str {
        match self {
            IntrinsicsMode::Auto => "auto",
            IntrinsicsMode::Fixed => "fixed",
            IntrinsicsMode::Focal => "focal",
            IntrinsicsMode::All => "all",
        }
    }
}

/// The ladder of candidates, simplest first.
const LADDER: [IntrinsicsMode; 3] = [
    IntrinsicsMode::Fixed,
    IntrinsicsMode::Focal,
    IntrinsicsMode::All,
];

/// One candidate's held-out figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CandidateScore {
    pub intrinsics: IntrinsicsMode,
    /// Mean held-out robust cost per point.
    pub held_out_cost_per_point: f64,
    /// Root mean square held-out reprojection error, pixels.
    pub held_out_rms_px: f64,
    /// Against the choice before it on the ladder: the mean paired lowering of the
    /// cost per point, its standard error and their ratio (`None` for the first).
    pub lowering_per_point: Option<f64>,
    pub standard_error: Option<f64>,
    pub z: Option<f64>,
    /// Whether it became the choice.
    pub chosen: bool,
    /// Iterations of the two fold fits and of the two held-out re-estimations.
    pub fit_iterations: [usize; 2],
    pub held_out_iterations: [usize; 2],
}

/// What [`choose_intrinsics`] decided and the numbers that decided it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntrinsicsDecision {
    pub chosen: IntrinsicsMode,
    pub refine_intrinsics: bool,
    pub refine_principal_point: bool,
    /// Points scored (each held out once) and their observations.
    pub points: usize,
    pub observations: usize,
    pub min_z: f64,
    pub candidates: Vec<CandidateScore>,
    pub seconds: f64,
}

impl IntrinsicsDecision {
    /// One line per candidate, for progress output.
    pub fn lines(&self) -> Vec<String> {
        self.candidates
            .iter()
            .map(|c| {
                let test = match (c.lowering_per_point, c.z) {
                    (Some(l), Some(z)) => {
                        format!(", lowers the cost per point by {l:.3e} (z = {z:.2})")
                    }
                    _ => String::new(),
                };
                format!(
                    "{:<5} held-out rms {:.4} px, cost per point {:.4e}{test}{}",
                    c.intrinsics.name(),
                    c.held_out_rms_px,
                    c.held_out_cost_per_point,
                    if c.chosen { "  <- chosen" } else { "" }
                )
            })
            .collect()
    }
}

/// splitmix64's finaliser: a stable hash of a point id, the same on every run.
fn mix(point3d_id: u64) -> u64 {
    let mut z = point3d_id.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The fold of a 3D point (the hash's lowest bit), spread over the scene.
fn fold_of(point3d_id: u64) -> usize {
    (mix(point3d_id) & 1) as usize
}

/// `rec` with at most `max_points` of its 3D points with two or more observations:
/// those with the smallest hash (its upper bits, independent of the fold bit).
fn subsample(rec: &Reconstruction, max_points: usize) -> Option<Reconstruction> {
    let mut keys: Vec<(u64, u64)> = rec
        .points3d
        .values()
        .filter(|p| p.track.len() >= 2)
        .map(|p| (mix(p.point3d_id) >> 1, p.point3d_id))
        .collect();
    if keys.len() <= max_points {
        return None;
    }
    keys.select_nth_unstable(max_points);
    let kept: std::collections::HashSet<u64> = keys[..max_points].iter().map(|k| k.1).collect();
    let mut out = rec.clone();
    out.points3d.retain(|id, _| kept.contains(id));
    Some(out)
}

/// `rec` with only the 3D points of `fold` (images and cameras as they are).
fn with_fold(rec: &Reconstruction, fold: usize) -> Reconstruction {
    let mut out = rec.clone();
    out.points3d.retain(|&id, _| fold_of(id) == fold);
    out
}

/// Held-out cost and squared residual sum per point id, of the points of `held`
/// after re-estimating them with the cameras of the solved problem `fit` held
/// constant; and the iterations that took.
fn held_out_costs(
    held: &Reconstruction,
    fit: &BaProblem,
    options: &BaOptions,
) -> Result<(PointCosts, usize), BaError> {
    let point_options = BaOptions {
        refine_intrinsics: false,
        refine_principal_point: false,
        gauge: Gauge::None,
        ..options.clone()
    };
    let mut problem = BaProblem::from_reconstruction(held, &point_options)?;
    let fit_images: HashMap<u32, usize> = fit
        .images
        .iter()
        .enumerate()
        .map(|(i, block)| (block.image_id, i))
        .collect();
    for (i, image) in problem.images.iter_mut().enumerate() {
        image.freedom = PoseFreedom::Fixed;
        if let Some(&f) = fit_images.get(&image.image_id) {
            problem.state.rotations[i] = fit.state.rotations[f];
            problem.state.translations[i] = fit.state.translations[f];
        }
    }
    for (c, camera) in problem.cameras.iter().enumerate() {
        if let Some(f) = fit
            .cameras
            .iter()
            .position(|b| b.camera_id == camera.camera_id)
        {
            problem.state.camera_params[c].clone_from(&fit.state.camera_params[f]);
        }
    }
    let iterations = solve(&mut problem, &point_options)?.iterations;
    let rotations: Vec<Matrix3<f64>> = problem
        .state
        .rotations
        .iter()
        .map(|q| *q.to_rotation_matrix().matrix())
        .collect();
    let mut out = HashMap::with_capacity(problem.point_ids.len());
    for (p, range) in problem.point_ranges.iter().enumerate() {
        let (mut cost, mut squared, mut n) = (0.0, 0.0, 0usize);
        for o in &problem.observations[range.clone()] {
            let image = &problem.images[o.image];
            let camera = &problem.cameras[image.camera];
            let r = reprojection_residual(
                camera.model,
                &problem.state.camera_params[image.camera],
                &rotations[o.image],
                &problem.state.translations[o.image],
                &problem.state.points[o.point],
                o.observed,
            )
            .map_err(|source| BaError::Camera {
                camera_id: camera.camera_id,
                source,
            })?;
            if let Some(r) = r {
                let s = r[0] * r[0] + r[1] * r[1];
                cost += 0.5 * options.loss.evaluate(s).0;
                squared += s;
                n += 1;
            }
        }
        if n > 0 {
            out.insert(problem.point_ids[p], (cost, squared, n));
        }
    }
    Ok((out, iterations))
}

/// Per point id: held-out cost, squared residual sum and observation count.
type PointCosts = HashMap<u64, (f64, f64, usize)>;

/// Held-out figures of one candidate over both folds (`folds[f]`: the points of
/// fold `f`), and the iterations of the fits and of the held-out re-estimations.
fn candidate_costs(
    folds: &[Reconstruction; 2],
    base: &BaOptions,
    mode: IntrinsicsMode,
) -> Result<(PointCosts, [usize; 2], [usize; 2]), BaError> {
    let (focal, principal_point) = mode.flags().unwrap_or((false, false));
    let fit_options = BaOptions {
        refine_intrinsics: focal,
        refine_principal_point: principal_point,
        ..base.clone()
    };
    let mut all = HashMap::new();
    let (mut fit_iterations, mut held_iterations) = ([0; 2], [0; 2]);
    for held_fold in 0..2 {
        let mut fit = BaProblem::from_reconstruction(&folds[1 - held_fold], &fit_options)?;
        fit_iterations[held_fold] = solve(&mut fit, &fit_options)?.iterations;
        let (costs, iterations) = held_out_costs(&folds[held_fold], &fit, base)?;
        held_iterations[held_fold] = iterations;
        all.extend(costs);
    }
    Ok((all, fit_iterations, held_iterations))
}

/// Decides which intrinsics to refine (module docs) with the bundle adjustment
/// options `base` (its loss, gauge and iteration limits; its intrinsics flags are
/// ignored). `progress` gets one line per candidate.
pub fn choose_intrinsics(
    rec: &Reconstruction,
    base: &BaOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<IntrinsicsDecision, BaError> {
    let start = Instant::now();
    let subsampled = subsample(rec, MAX_POINTS);
    let rec = subsampled.as_ref().unwrap_or(rec);
    // The folds are built once; every candidate fits and scores the same two.
    let folds = [with_fold(rec, 0), with_fold(rec, 1)];
    let mut costs = Vec::new();
    let mut iterations = Vec::new();
    for mode in LADDER {
        progress(&format!("cross-validating intrinsics '{}'", mode.name()));
        let (c, fit, held) = candidate_costs(&folds, base, mode)?;
        costs.push(c);
        iterations.push((fit, held));
    }
    // Points scored by every candidate (a point can drop out of one when a camera
    // puts it behind itself).
    let mut ids: Vec<u64> = costs[0]
        .keys()
        .copied()
        .filter(|id| costs.iter().all(|c| c.contains_key(id)))
        .collect();
    ids.sort_unstable();
    let n = ids.len();
    let observations: usize = ids.iter().map(|id| costs[0][id].2).sum();
    let mut chosen = 0usize;
    let mut candidates = Vec::new();
    for (k, mode) in LADDER.iter().enumerate() {
        let mean_cost = ids.iter().map(|id| costs[k][id].0).sum::<f64>() / n.max(1) as f64;
        let rms = (ids.iter().map(|id| costs[k][id].1).sum::<f64>()
            / (2 * observations).max(1) as f64)
            .sqrt();
        let mut score = CandidateScore {
            intrinsics: *mode,
            held_out_cost_per_point: mean_cost,
            held_out_rms_px: rms,
            lowering_per_point: None,
            standard_error: None,
            z: None,
            chosen: false,
            fit_iterations: iterations[k].0,
            held_out_iterations: iterations[k].1,
        };
        if k > 0 {
            let d: Vec<f64> = ids
                .iter()
                .map(|id| costs[chosen][id].0 - costs[k][id].0)
                .collect();
            let (mean, se) = mean_and_standard_error(&d);
            let z = if se > 0.0 { mean / se } else { 0.0 };
            score.lowering_per_point = Some(mean);
            score.standard_error = Some(se);
            score.z = Some(z);
            if z > MIN_Z {
                chosen = k;
            }
        }
        candidates.push(score);
    }
    candidates[chosen].chosen = true;
    let mode = LADDER[chosen];
    let (refine_intrinsics, refine_principal_point) = mode.flags().unwrap_or((false, false));
    Ok(IntrinsicsDecision {
        chosen: mode,
        refine_intrinsics,
        refine_principal_point,
        points: n,
        observations,
        min_z: MIN_Z,
        candidates,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Mean and standard error of the mean (sample standard deviation over `sqrt(n)`).
fn mean_and_standard_error(d: &[f64]) -> (f64, f64) {
    let n = d.len();
    if n < 2 {
        return (d.first().copied().unwrap_or(0.0), 0.0);
    }
    let mean = d.iter().sum::<f64>() / n as f64;
    let var = d.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64;
    (mean, (var / n as f64).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsample_keeps_the_cap_of_multi_view_points() {
        use crate::colmap::reconstruction::{Point3D, TrackElement};
        let mut rec = Reconstruction::default();
        for id in 1..=100u64 {
            let views = if id % 10 == 0 { 1 } else { 2 };
            rec.points3d.insert(
                id,
                Point3D {
                    point3d_id: id,
                    xyz: [0.0; 3],
                    rgb: [0; 3],
                    error: 0.0,
                    track: (0..views)
                        .map(|i| TrackElement {
                            image_id: i + 1,
                            point2d_idx: id as u32,
                        })
                        .collect(),
                },
            );
        }
        assert!(subsample(&rec, 90).is_none(), "90 points have two views");
        let kept = subsample(&rec, 40).unwrap();
        assert_eq!(kept.points3d.len(), 40);
        assert!(kept.points3d.values().all(|p| p.track.len() == 2));
    }

    #[test]
    fn folds_split_ids_about_evenly_and_stably() {
        let ones = (0..10_000u64).filter(|&id| fold_of(id) == 1).count();
        assert!((4_800..5_200).contains(&ones), "{ones} of 10000 in fold 1");
        assert_eq!(fold_of(12345), fold_of(12345));
    }

    #[test]
    fn standard_error_of_a_known_sample() {
        // Sample 1..=5: mean 3, sample variance 2.5, standard error sqrt(2.5 / 5).
        let (mean, se) = mean_and_standard_error(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!((mean - 3.0).abs() < 1e-12);
        assert!((se - 0.5f64.sqrt()).abs() < 1e-12);
    }
}
