//! Pair metrics: relative-pose AUC (the LoFTR/SuperGlue protocol) and matching
//! accuracy against ground-truth cameras.
//!
//! Decided (the definitions of `docs/conventions.md`, Metrics):
//! - Per pair, the correspondences are normalised with the GT calibrations (pixels in
//!   COLMAP's convention), the essential matrix is estimated by five-point RANSAC with
//!   a Sampson threshold of 0.5 px divided by the mean focal length (the mean of
//!   fx, fy of both GT cameras), confidence 0.99999, at most 1000 samples (OpenCV's
//!   `findEssentialMat` default), and decomposed with the cheirality test over the
//!   RANSAC inliers.
//! - Pose error = max(rotation error, angle between the translation directions taken
//!   without sign); a pair with fewer than 5 correspondences or no solution counts 180°.
//! - AUC at threshold τ: the errors sorted, recall i/n at the i-th error, the curve
//!   starting at (0, 0); the trapezoid area under recall vs error up to τ (errors equal
//!   to τ excluded, the last recall held until τ), divided by τ.
//! - Matching accuracy: a correspondence is correct when its squared symmetric
//!   epipolar distance in normalised coordinates, with the GT essential matrix, is
//!   below 5e-4. Reported both over all correspondences (`matching_accuracy`) and as
//!   the mean of per-pair precisions over pairs with correspondences.
use nalgebra::Vector2;

use super::gt::GtCamera;
use crate::geometry::rigid3::{angle_between_directions_deg, rotation_angle_between_deg};
use crate::geometry::two_view::{
    essential_from_pose, estimate_essential_ransac, mean_epipolar_distance_px, pose_from_essential,
    symmetric_epipolar_distance_sq, RansacOptions, TwoViewError,
};
use crate::geometry::Rigid3;
use crate::util::options::{require, InvalidOption};

/// The error a failed pair counts, degrees.
pub const FAILED_POSE_ERROR_DEG: f64 = 180.0;

/// The thresholds of the reported AUCs, degrees.
pub const AUC_THRESHOLDS_DEG: [f64; 3] = [5.0, 10.0, 20.0];

/// Options of the pair evaluation; [`Default`] is the protocol of `docs/conventions.md` (Metrics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairEvalOptions {
    /// RANSAC threshold in pixels (divided by the mean focal length).
    pub ransac_threshold_px: f64,
    pub ransac_confidence: f64,
    pub ransac_max_iterations: usize,
    /// A correspondence is correct below this squared symmetric epipolar distance
    /// (normalised coordinates).
    pub epipolar_threshold: f64,
    pub seed: u64,
}

impl PairEvalOptions {
    /// Checks the options (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), InvalidOption> {
        require(
            self.ransac_threshold_px > 0.0,
            "ransac_threshold_px",
            self.ransac_threshold_px,
            "positive",
        )?;
        require(
            self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0,
            "ransac_confidence",
            self.ransac_confidence,
            "in (0, 1)",
        )?;
        require(
            self.ransac_max_iterations >= 1,
            "ransac_max_iterations",
            self.ransac_max_iterations,
            "at least 1",
        )?;
        require(
            self.epipolar_threshold > 0.0,
            "epipolar_threshold",
            self.epipolar_threshold,
            "positive",
        )
    }
}

impl Default for PairEvalOptions {
    fn default() -> Self {
        Self {
            ransac_threshold_px: 0.5,
            ransac_confidence: 0.99999,
            ransac_max_iterations: 1000,
            epipolar_threshold: 5e-4,
            seed: 0x5eed_0000_0000_0001,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PairEvalError {
    #[error(transparent)]
    Options(#[from] InvalidOption),
    #[error("pair {name1} / {name2}: estimating the relative pose")]
    Estimation {
        name1: String,
        name2: String,
        #[source]
        source: TwoViewError,
    },
    #[error("pair {name1} / {name2}: the GT calibration of {image} cannot be inverted")]
    BadCalibration {
        name1: String,
        name2: String,
        image: String,
    },
}

/// The evaluation of one image pair.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairPoseResult {
    pub image1: String,
    pub image2: String,
    /// Correspondences evaluated.
    pub num_correspondences: usize,
    /// Correspondences below the epipolar threshold.
    pub num_correct: usize,
    /// RANSAC inliers of the estimated essential matrix (0 when none).
    pub num_ransac_inliers: usize,
    /// `None` when the pose could not be estimated.
    pub rotation_error_deg: Option<f64>,
    pub translation_error_deg: Option<f64>,
    /// max(rotation, translation) error, or 180° when the pose failed.
    pub pose_error_deg: f64,
    /// Median over the correspondences of their GT epipolar distance in pixels (per
    /// correspondence the mean of each keypoint's distance to the other's GT epipolar
    /// line, in normalised coordinates times its image's mean focal length); `None`
    /// without correspondences. A pair whose median is over
    /// [`WRONG_PAIR_EPIPOLAR_PX`] was matched on the wrong structure.
    pub median_epipolar_px: Option<f64>,
}

/// A pair whose correspondences have a median GT epipolar distance above this many
/// pixels is wrong: a right pair's matches lie within a pixel or two of their lines,
/// so more than half of them 4 px off means the pair's geometry is not the scene's.
pub const WRONG_PAIR_EPIPOLAR_PX: f64 = 4.0;

/// The median of [`PairPoseResult::median_epipolar_px`]'s distances for normalised
/// correspondences under the essential matrix `e`, with focal lengths `f1`, `f2`.
fn median_epipolar_px(
    e: &nalgebra::Matrix3<f64>,
    normalized1: &[Vector2<f64>],
    normalized2: &[Vector2<f64>],
    (f1, f2): (f64, f64),
) -> Option<f64> {
    let mut distances: Vec<f64> = normalized1
        .iter()
        .zip(normalized2)
        .map(|(a, b)| mean_epipolar_distance_px(e, &a.push(1.0), &b.push(1.0), (f1, f2)))
        .collect();
    if distances.is_empty() {
        return None;
    }
    distances.sort_by(|a, b| a.total_cmp(b));
    Some(distances[distances.len() / 2])
}

/// The ground-truth `cam2_from_cam1`.
pub fn gt_relative_pose(gt1: &GtCamera, gt2: &GtCamera) -> Rigid3 {
    gt2.cam_from_world.compose(&gt1.cam_from_world.inverse())
}

/// Rotation error (degrees) and sign-free translation direction error (degrees) of an
/// estimated `cam2_from_cam1` against the ground truth. A zero GT or estimated
/// translation gives a translation error of 180° (undefined direction).
pub fn relative_pose_error_deg(estimated: &Rigid3, ground_truth: &Rigid3) -> (f64, f64) {
    let rotation = rotation_angle_between_deg(
        &estimated.rotation_matrix(),
        &ground_truth.rotation_matrix(),
    );
    let translation =
        angle_between_directions_deg(&estimated.translation, &ground_truth.translation)
            .unwrap_or(FAILED_POSE_ERROR_DEG);
    (rotation, translation)
}

/// Area under the recall-vs-error curve up to each threshold, divided by it (see the
/// module docs). Empty `errors` give 0.
pub fn pose_auc(errors: &[f64], thresholds: &[f64]) -> Vec<f64> {
    let mut sorted: Vec<f64> = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    thresholds
        .iter()
        .map(|&threshold| {
            if n == 0 || !(threshold > 0.0) {
                return 0.0;
            }
            // Curve points (0, 0), (e_1, 1/n), ..., (e_k, k/n) for e_k < threshold,
            // then (threshold, k/n).
            let mut area = 0.0;
            let (mut prev_error, mut prev_recall) = (0.0, 0.0);
            for (i, &error) in sorted.iter().enumerate() {
                if !(error < threshold) {
                    break;
                }
                let recall = (i + 1) as f64 / n as f64;
                area += 0.5 * (prev_recall + recall) * (error - prev_error);
                prev_error = error;
                prev_recall = recall;
            }
            area += prev_recall * (threshold - prev_error);
            area / threshold
        })
        .collect()
}

/// Evaluates one pair: `pixels1[i]` in image 1 corresponds to `pixels2[i]` in image 2,
/// both in COLMAP's pixel convention.
pub fn evaluate_pair(
    gt1: &GtCamera,
    gt2: &GtCamera,
    pixels1: &[Vector2<f64>],
    pixels2: &[Vector2<f64>],
    options: &PairEvalOptions,
) -> Result<PairPoseResult, PairEvalError> {
    options.check()?;
    let names = || (gt1.name.clone(), gt2.name.clone());
    let normalize_all = |gt: &GtCamera, pixels: &[Vector2<f64>]| -> Result<Vec<_>, PairEvalError> {
        pixels
            .iter()
            .map(|p| gt.normalize(p))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| {
                let (name1, name2) = names();
                PairEvalError::BadCalibration {
                    name1,
                    name2,
                    image: gt.name.clone(),
                }
            })
    };
    let normalized1 = normalize_all(gt1, pixels1)?;
    let normalized2 = normalize_all(gt2, pixels2)?;
    let gt_pose = gt_relative_pose(gt1, gt2);
    let gt_essential = essential_from_pose(&gt_pose);
    let num_correct = normalized1
        .iter()
        .zip(&normalized2)
        .filter(|(a, b)| {
            symmetric_epipolar_distance_sq(&gt_essential, a, b) < options.epipolar_threshold
        })
        .count();
    let median_epipolar_px = median_epipolar_px(
        &gt_essential,
        &normalized1,
        &normalized2,
        (gt1.mean_focal(), gt2.mean_focal()),
    );

    let mean_focal = 0.5 * (gt1.mean_focal() + gt2.mean_focal());
    let ransac = RansacOptions {
        max_error: options.ransac_threshold_px / mean_focal,
        confidence: options.ransac_confidence,
        max_iterations: options.ransac_max_iterations,
        seed: options.seed,
    };
    let estimate = if normalized1.len() < 5 {
        None
    } else {
        estimate_essential_ransac(&normalized1, &normalized2, &ransac).map_err(|source| {
            let (name1, name2) = names();
            PairEvalError::Estimation {
                name1,
                name2,
                source,
            }
        })?
    };
    let num_ransac_inliers = estimate.as_ref().map_or(0, |e| e.num_inliers);
    let pose = estimate.as_ref().and_then(|e| {
        pose_from_essential(&e.matrix, &normalized1, &normalized2, Some(&e.inlier_mask))
    });
    let (rotation_error_deg, translation_error_deg, pose_error_deg) = match pose {
        Some(pose) => {
            let (r, t) = relative_pose_error_deg(&pose.cam2_from_cam1, &gt_pose);
            (Some(r), Some(t), r.max(t))
        }
        None => (None, None, FAILED_POSE_ERROR_DEG),
    };
    Ok(PairPoseResult {
        image1: gt1.name.clone(),
        image2: gt2.name.clone(),
        num_correspondences: normalized1.len(),
        num_correct,
        num_ransac_inliers,
        rotation_error_deg,
        translation_error_deg,
        pose_error_deg,
        median_epipolar_px,
    })
}

/// Counts of the database a pair evaluation read, per pair.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PairCounts {
    /// Rows of `matches`.
    pub initial_matches: usize,
    /// Rows of `two_view_geometries` (verified inliers).
    pub inliers: usize,
}

/// Summary over all evaluated pairs.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairsSummary {
    /// Image pairs with GT cameras on both sides.
    pub num_pairs: usize,
    /// Pairs with at least one correspondence evaluated.
    pub matching_pairs: usize,
    /// AUC at 5°, 10°, 20°.
    pub auc_5: f64,
    pub auc_10: f64,
    pub auc_20: f64,
    /// Correct correspondences / all correspondences, over all pairs (`None` when
    /// there are none).
    pub matching_accuracy: Option<f64>,
    /// Mean over pairs with correspondences of their fraction correct.
    pub mean_pair_precision: Option<f64>,
    /// Correspondences evaluated, over all pairs.
    pub num_correspondences: usize,
    /// Sum of `matches` rows over the pairs.
    pub initial_matches: usize,
    /// Sum of `two_view_geometries` rows over the pairs.
    pub inliers: usize,
    /// `inliers / num_pairs` and `inliers / matching_pairs`.
    pub inliers_per_pair: f64,
    pub inliers_per_matching_pair: Option<f64>,
    /// Pairs whose pose estimation failed (counted 180°).
    pub failed_pairs: usize,
    /// Pairs with correspondences whose median GT epipolar distance is over
    /// [`WRONG_PAIR_EPIPOLAR_PX`] (matched on the wrong structure).
    pub wrong_pairs: usize,
}

/// Summarises per-pair results (and their database counts, same order).
pub fn summarize(results: &[PairPoseResult], counts: &[PairCounts]) -> PairsSummary {
    let errors: Vec<f64> = results.iter().map(|r| r.pose_error_deg).collect();
    let auc = pose_auc(&errors, &AUC_THRESHOLDS_DEG);
    let num_correspondences: usize = results.iter().map(|r| r.num_correspondences).sum();
    let num_correct: usize = results.iter().map(|r| r.num_correct).sum();
    let with_matches: Vec<&PairPoseResult> = results
        .iter()
        .filter(|r| r.num_correspondences > 0)
        .collect();
    let matching_pairs = with_matches.len();
    let mean_pair_precision = (matching_pairs > 0).then(|| {
        with_matches
            .iter()
            .map(|r| r.num_correct as f64 / r.num_correspondences as f64)
            .sum::<f64>()
            / matching_pairs as f64
    });
    let inliers: usize = counts.iter().map(|c| c.inliers).sum();
    PairsSummary {
        num_pairs: results.len(),
        matching_pairs,
        auc_5: auc[0],
        auc_10: auc[1],
        auc_20: auc[2],
        matching_accuracy: (num_correspondences > 0)
            .then(|| num_correct as f64 / num_correspondences as f64),
        mean_pair_precision,
        num_correspondences,
        initial_matches: counts.iter().map(|c| c.initial_matches).sum(),
        inliers,
        inliers_per_pair: if results.is_empty() {
            0.0
        } else {
            inliers as f64 / results.len() as f64
        },
        inliers_per_matching_pair: (matching_pairs > 0)
            .then(|| inliers as f64 / matching_pairs as f64),
        failed_pairs: results
            .iter()
            .filter(|r| r.rotation_error_deg.is_none())
            .count(),
        wrong_pairs: results
            .iter()
            .filter(|r| {
                r.median_epipolar_px
                    .is_some_and(|d| d > WRONG_PAIR_EPIPOLAR_PX)
            })
            .count(),
    }
}
