//! The paper's Table 6 statistics of one strategy's output: inliers, fine matches,
//! mean epipolar error.
//!
//! Definitions (the paper gives the columns, not formulas; these are tiepoint's):
//! - *inliers*: verified matches over all pairs (the rows of `two_view_geometries`).
//! - *fine matches*: inliers of the pairs COLMAP's mapper uses, those with at least
//!   [`MAPPER_MIN_INLIERS`] inliers (the paper's fine matches are slightly fewer than
//!   its inliers, as these are).
//! - *mean epipolar error*: over all inliers, the mean of the two point-to-line
//!   distances (pixels) to the pair's estimated fundamental matrix; pairs without an F
//!   do not contribute.
//!
//! Also reported: matches in the store before the strategy, matches after it,
//! keypoints, images and pairs. The summary prints as text and serialises as JSON
//! (`--stats_path FILE.json`).
use serde::{Deserialize, Serialize};

use super::writer::WriteSummary;
use super::{TrackStrategy, TrackedMatches};

/// COLMAP's mapper ignores image pairs with fewer inliers than this
/// (`min_num_matches`, default 15).
pub const MAPPER_MIN_INLIERS: usize = crate::colmap::MAPPER_MIN_NUM_MATCHES;

/// Table 6 numbers of one strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackStats {
    /// `none`, `grid:N` or `connect`.
    pub strategy: String,
    pub images: usize,
    pub pairs: usize,
    /// Pairs with at least [`MAPPER_MIN_INLIERS`] inliers.
    pub mapper_pairs: usize,
    pub keypoints: usize,
    /// Matches in the store, before the strategy.
    pub input_matches: usize,
    /// Matches after the strategy (one-to-one per pair), before verification.
    pub matches: usize,
    pub inliers: usize,
    pub fine_matches: usize,
    /// `None` when no pair had an estimated F.
    pub mean_epipolar_error_px: Option<f64>,
}

impl TrackStats {
    /// The statistics of what [`super::write_tracked`] wrote for `tracked`.
    pub fn new(strategy: TrackStrategy, tracked: &TrackedMatches, summary: &WriteSummary) -> Self {
        let mut inliers = 0;
        let mut fine_matches = 0;
        let mut mapper_pairs = 0;
        let mut error_sum = 0.0;
        let mut error_count = 0usize;
        for v in &summary.verifications {
            let n = v.num_inliers();
            inliers += n;
            if n >= MAPPER_MIN_INLIERS {
                fine_matches += n;
                mapper_pairs += 1;
            }
            if let Some(sum) = v.epipolar_error_sum_px {
                error_sum += sum;
                error_count += n;
            }
        }
        Self {
            strategy: strategy.to_string(),
            images: tracked.keypoints.len(),
            pairs: tracked.pairs.len(),
            mapper_pairs,
            keypoints: tracked.num_keypoints(),
            input_matches: tracked.pairs.iter().map(|p| p.input_matches).sum(),
            matches: tracked.num_matches(),
            inliers,
            fine_matches,
            mean_epipolar_error_px: (error_count > 0).then(|| error_sum / error_count as f64),
        }
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        // A struct of numbers and a string always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

impl std::fmt::Display for TrackStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "Tracks ({})", self.strategy)?;
        writeln!(f, "  images:               {}", self.images)?;
        writeln!(
            f,
            "  pairs:                {} ({} with >= {} inliers)",
            self.pairs, self.mapper_pairs, MAPPER_MIN_INLIERS
        )?;
        writeln!(f, "  keypoints:            {}", self.keypoints)?;
        writeln!(f, "  input matches:        {}", self.input_matches)?;
        writeln!(f, "  matches:              {}", self.matches)?;
        writeln!(f, "  inliers:              {}", self.inliers)?;
        writeln!(f, "  fine matches:         {}", self.fine_matches)?;
        match self.mean_epipolar_error_px {
            Some(e) => write!(f, "  mean epipolar error:  {e:.3} px"),
            None => write!(f, "  mean epipolar error:  - (no pair was verified)"),
        }
    }
}
