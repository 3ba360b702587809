//! Scores that choose between candidate matches of a pair: the mutual-match count of
//! the orientation search and the geometric score of the scale search.
use nalgebra::Vector2;

use crate::geometry::two_view::{estimate_fundamental_ransac, EpipolarDistance, RansacOptions};
use crate::matcher::coarse::{CoarseMatch, CoarseOptions};
use crate::matcher::compute::MatchCompute;
use crate::matcher::error::PipelineError;
use crate::matcher::features::ImageFeatures;
use crate::matcher::network::xfeat::CELL;

/// The orientation with the most matches (the smallest `k` on ties).
pub fn best_orientation(scores: &[usize]) -> u8 {
    let mut best = 0usize;
    for (k, &s) in scores.iter().enumerate() {
        if s > scores[best] {
            best = k;
        }
    }
    best as u8
}

/// Coarse matches of `a` against `b` on `compute`.
pub(crate) fn coarse(
    compute: &dyn MatchCompute,
    a: &ImageFeatures,
    b: &ImageFeatures,
    options: &CoarseOptions,
    names: (&str, &str),
) -> Result<Vec<CoarseMatch>, PipelineError> {
    compute
        .coarse_matches(&a.desc, &b.desc, options)
        .map_err(|source| PipelineError::coarse(compute, names, source))
}

/// Sampson threshold of [`geometric_score`], in canvas pixels: half a cell, the
/// quantisation of a coarse match.
pub const GEOMETRIC_SCORE_MAX_ERROR: f64 = CELL as f64 / 2.0;

/// RANSAC samples of [`geometric_score`].
const GEOMETRIC_SCORE_ITERATIONS: usize = 2000;

/// The number of coarse matches consistent with one fundamental matrix: cell centres
/// of A's and B's canvases, seven-point RANSAC at [`GEOMETRIC_SCORE_MAX_ERROR`]
/// (Sampson), seeded so the score is deterministic. A candidate matched at the wrong
/// scale or orientation still has many mutual matches, but they scatter; this counts
/// only those that agree on one two-view geometry.
pub fn geometric_score(a: &ImageFeatures, b: &ImageFeatures, matches: &[CoarseMatch]) -> usize {
    let centre = |f: &ImageFeatures, idx: u32| {
        let (i, w) = (idx as usize, f.w8.max(1));
        let (cell, half) = (CELL as f64, CELL as f64 / 2.0);
        Vector2::new((i % w) as f64 * cell + half, (i / w) as f64 * cell + half)
    };
    let xa: Vec<Vector2<f64>> = matches.iter().map(|m| centre(a, m.idx_a)).collect();
    let xb: Vec<Vector2<f64>> = matches.iter().map(|m| centre(b, m.idx_b)).collect();
    let options = RansacOptions {
        max_error: GEOMETRIC_SCORE_MAX_ERROR,
        confidence: 0.999,
        max_iterations: GEOMETRIC_SCORE_ITERATIONS,
        seed: 0x5ca1_e5ea_5c00 ^ matches.len() as u64,
    };
    match estimate_fundamental_ransac(&xa, &xb, &options, EpipolarDistance::Sampson) {
        Ok(Some(e)) => e.num_inliers,
        _ => 0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::matcher::rotation::Rotation;

    #[test]
    fn geometric_score_counts_matches_of_one_two_view_geometry() {
        // Points at depths 4-12 seen by two cameras 1 apart (a 5° turn between them)
        // on 320 x 240 canvases; each match is the pair of cells the point falls in.
        let feat = || ImageFeatures {
            original: [320, 240],
            rotation: Rotation::new(0, 320, 240),
            w8: 40,
            h8: 30,
            desc: Vec::new(),
        };
        let (a, b) = (feat(), feat());
        let project = |x: f64, y: f64, z: f64| (160.0 + 200.0 * x / z, 120.0 + 200.0 * y / z);
        let (c, s) = (5f64.to_radians().cos(), 5f64.to_radians().sin());
        let mut state = 12345u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let cell = |(u, v): (f64, f64)| -> Option<u32> {
            (u >= 0.0 && v >= 0.0 && u < 320.0 && v < 240.0)
                .then(|| (v / 8.0) as u32 * 40 + (u / 8.0) as u32)
        };
        let mut consistent = Vec::new();
        while consistent.len() < 300 {
            let z = 4.0 + 8.0 * next();
            let (x, y) = ((next() - 0.5) * z, (next() - 0.5) * 0.75 * z);
            // Camera 2: rotated 5° about y, then shifted 1 along x.
            let (x2, z2) = (c * x + s * z - 1.0, -s * x + c * z);
            if let (Some(ia), Some(ib)) = (cell(project(x, y, z)), cell(project(x2, y, z2))) {
                consistent.push(CoarseMatch {
                    idx_a: ia,
                    idx_b: ib,
                    confidence: 0.5,
                });
            }
        }
        let n = consistent.len();
        let all = geometric_score(&a, &b, &consistent);
        assert!(all >= n * 9 / 10, "{all} of {n}");
        let mut scattered = consistent.clone();
        for m in &mut scattered {
            m.idx_b = (next() * 1200.0) as u32;
        }
        let random = geometric_score(&a, &b, &scattered);
        assert!(random <= n / 4, "{random} of {n}");
        let mixed: Vec<CoarseMatch> = consistent
            .iter()
            .zip(&scattered)
            .enumerate()
            .map(|(i, (c, s))| if i % 2 == 0 { *c } else { *s })
            .collect();
        let half = geometric_score(&a, &b, &mixed);
        assert!(half >= n * 2 / 5 && half <= n * 13 / 20, "{half} of {n}");
        assert_eq!(geometric_score(&a, &b, &[]), 0);
    }

    #[test]
    fn best_orientation_prefers_most_then_smallest() {
        assert_eq!(best_orientation(&[3, 9, 2, 9, 0, 0, 0, 0]), 1);
        assert_eq!(best_orientation(&[0; 8]), 0);
        assert_eq!(best_orientation(&[1, 0, 0, 0, 0, 0, 0, 7]), 7);
    }
}
