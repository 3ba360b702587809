//! From per-pair sub-pixel matches to COLMAP keypoints, matches and verified
//! geometries: the paper's fine feature track connection (§3.2.1), the grid
//! quantization baseline it beats, and the per-pair points as they come.
//!
//! # The interface with the matcher
//! The matcher produces one [`PairMatches`] per image pair: both points of every match
//! in **original-image COLMAP pixels** (the centre of the first pixel at (0.5, 0.5),
//! points inside `[0, width] × [0, height]`), the fine confidence `P_f` of each match,
//! and both images' sizes. The match store persists exactly this, one file per pair
//! ([`encoding`]). Nothing here knows the network: the matches may come from any
//! detector-free matcher.
//!
//! # The three strategies ([`TrackStrategy`])
//! - `none` ([`quantize::per_pair`]): each pair keeps its own points; a keypoint of an
//!   image belongs to one pair only, so tracks never get longer than 2 unless a
//!   matcher repeats coordinates bit for bit.
//! - `grid:N` ([`quantize::grid`]): every point is moved to the centre of its N-px
//!   grid cell and points of an image in the same cell become one keypoint.
//! - `connect` ([`connect::connect`], the default): per image, points of all its pairs
//!   within `d_th` px are merged onto the one with the highest `P_f`.
//!
//! Every strategy returns a [`TrackedMatches`]: one keypoint list per image and, per
//! pair, matches as indices into those lists, one-to-one per pair (COLMAP's mapper
//! drops a keypoint matched twice to the same image). When two matches of a pair
//! claim the same keypoint, the one with the higher `P_f` wins; ties are broken by the
//! keypoint indices. Output is deterministic and independent of the order of the
//! pairs and of the matches within a pair: pairs are put in `(smaller id, larger id)`
//! order first, and every later choice is made on values (`P_f`, coordinates,
//! keypoint indices), never on input positions.
//!
//! [`writer::write_tracked`] verifies each pair geometrically and writes the result
//! into a COLMAP database; [`stats`] gives the paper's Table 6 numbers.
pub mod connect;
pub mod encoding;
pub mod quantize;
pub mod stats;
pub mod writer;

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

pub use connect::{connect, DEFAULT_D_TH};
pub use encoding::{
    decode_pair_matches, encode_pair_matches, read_pair_file, write_pair_file, EncodingError,
};
pub use quantize::{grid, per_pair};
pub use stats::TrackStats;
pub use writer::{
    write_tracked, write_tracked_checked, PairVerification, VerifyOptions, WriteSummary,
    WriterError,
};

/// The matches of one image pair, as the matcher produces and the match store keeps
/// them.
///
/// Pixel convention: original-image COLMAP pixels, the centre of the first pixel at
/// (0.5, 0.5); `points1[k]` in image `image_id1` corresponds to `points2[k]` in image
/// `image_id2`. The three vectors have one entry per match.
#[derive(Debug, Clone, PartialEq)]
pub struct PairMatches {
    pub image_id1: u32,
    pub image_id2: u32,
    /// `[width, height]` of image 1 in pixels (the original image, not the network input).
    pub size1: [u32; 2],
    /// `[width, height]` of image 2.
    pub size2: [u32; 2],
    pub points1: Vec<[f32; 2]>,
    pub points2: Vec<[f32; 2]>,
    /// The fine confidence `P_f` of each match, in `[0, 1]`.
    pub confidence: Vec<f32>,
}

impl PairMatches {
    /// Number of matches.
    pub fn len(&self) -> usize {
        self.confidence.len()
    }

    pub fn is_empty(&self) -> bool {
        self.confidence.is_empty()
    }

    /// The same matches seen as (image_id2, image_id1).
    pub fn swapped(&self) -> Self {
        Self {
            image_id1: self.image_id2,
            image_id2: self.image_id1,
            size1: self.size2,
            size2: self.size1,
            points1: self.points2.clone(),
            points2: self.points1.clone(),
            confidence: self.confidence.clone(),
        }
    }

    /// Checks lengths, ids, sizes and that every value is finite, every point inside
    /// its image and every confidence in `[0, 1]`.
    pub fn check(&self) -> Result<(), TracksError> {
        let pair = (self.image_id1, self.image_id2);
        if self.image_id1 == self.image_id2 {
            return Err(TracksError::SelfPair {
                image_id: self.image_id1,
            });
        }
        if self.points1.len() != self.confidence.len()
            || self.points2.len() != self.confidence.len()
        {
            return Err(TracksError::LengthMismatch {
                pair,
                points1: self.points1.len(),
                points2: self.points2.len(),
                confidence: self.confidence.len(),
            });
        }
        for (image_id, size) in [(self.image_id1, self.size1), (self.image_id2, self.size2)] {
            if size[0] == 0 || size[1] == 0 {
                return Err(TracksError::EmptyImage { pair, image_id });
            }
        }
        for (index, ((p1, p2), &c)) in self
            .points1
            .iter()
            .zip(&self.points2)
            .zip(&self.confidence)
            .enumerate()
        {
            if !(0.0..=1.0).contains(&c) {
                return Err(TracksError::BadConfidence {
                    pair,
                    index,
                    value: c,
                });
            }
            for (image_id, p, size) in [
                (self.image_id1, p1, self.size1),
                (self.image_id2, p2, self.size2),
            ] {
                let inside = p[0].is_finite()
                    && p[1].is_finite()
                    && p[0] >= 0.0
                    && p[1] >= 0.0
                    && p[0] <= size[0] as f32
                    && p[1] <= size[1] as f32;
                if !inside {
                    return Err(TracksError::PointOutsideImage {
                        pair,
                        index,
                        image_id,
                        point: *p,
                        size,
                    });
                }
            }
        }
        Ok(())
    }
}

/// How per-pair matches become COLMAP keypoints: `none`, `grid:N` or `connect`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackStrategy {
    /// Each pair's own points, deduplicated within the pair.
    None,
    /// Grid quantization gq(N): points snapped to the centre of their N-px cell.
    Grid(u32),
    /// The paper's track connection with merge radius `d_th` (px).
    Connect { d_th: f32 },
}

impl Default for TrackStrategy {
    fn default() -> Self {
        TrackStrategy::Connect { d_th: DEFAULT_D_TH }
    }
}

impl fmt::Display for TrackStrategy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrackStrategy::None => f.write_str("none"),
            TrackStrategy::Grid(n) => write!(f, "grid:{n}"),
            TrackStrategy::Connect { d_th } if *d_th == DEFAULT_D_TH => f.write_str("connect"),
            TrackStrategy::Connect { d_th } => write!(f, "connect:{d_th}"),
        }
    }
}

impl FromStr for TrackStrategy {
    type Err = TracksError;

    /// `none`, `grid:N` (N a whole number of pixels ≥ 1), `connect` (d_th = 1.0 px) or
    /// `connect:D` (d_th = D px).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |reason: &str| TracksError::BadStrategy {
            text: s.to_string(),
            reason: reason.to_string(),
        };
        let text = s.trim();
        if text == "none" {
            return Ok(TrackStrategy::None);
        }
        if text == "connect" {
            return Ok(TrackStrategy::default());
        }
        if let Some(d) = text.strip_prefix("connect:") {
            let d_th: f32 = d
                .parse()
                .map_err(|_| bad("connect:D needs a number of pixels"))?;
            check_d_th(d_th).map_err(|_| bad("d_th must be positive and finite"))?;
            return Ok(TrackStrategy::Connect { d_th });
        }
        if let Some(n) = text.strip_prefix("grid:") {
            let n: u32 = n
                .parse()
                .map_err(|_| bad("grid:N needs a whole number of pixels"))?;
            if n == 0 {
                return Err(bad("the grid cell must be at least 1 px"));
            }
            return Ok(TrackStrategy::Grid(n));
        }
        Err(bad("expected none, grid:N or connect"))
    }
}

pub(crate) fn check_d_th(d_th: f32) -> Result<(), TracksError> {
    if d_th.is_finite() && d_th > 0.0 {
        Ok(())
    } else {
        Err(TracksError::BadRadius { d_th })
    }
}

/// The matches of one pair after a strategy: indices into [`TrackedMatches::keypoints`].
#[derive(Debug, Clone, PartialEq)]
pub struct PairCorrespondences {
    /// The smaller id of the pair.
    pub image_id1: u32,
    /// The larger id.
    pub image_id2: u32,
    /// `[index in image_id1's keypoints, index in image_id2's keypoints]`, one-to-one.
    pub matches: Vec<[u32; 2]>,
    /// `P_f` of the input match each output match came from.
    pub confidence: Vec<f32>,
    /// Matches of this pair in the input.
    pub input_matches: usize,
}

/// The output of every strategy: keypoints per image and one-to-one matches per pair.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackedMatches {
    /// Keypoints per image id, COLMAP pixels (first pixel centre at 0.5), in a
    /// deterministic order. Every image of the input has an entry.
    pub keypoints: BTreeMap<u32, Vec<[f32; 2]>>,
    /// `[width, height]` per image id.
    pub image_sizes: BTreeMap<u32, [u32; 2]>,
    /// One entry per input pair, sorted by `(image_id1, image_id2)`, `image_id1 < image_id2`.
    pub pairs: Vec<PairCorrespondences>,
}

impl TrackedMatches {
    /// Total matches over all pairs.
    pub fn num_matches(&self) -> usize {
        self.pairs.iter().map(|p| p.matches.len()).sum()
    }

    /// Total keypoints over all images.
    pub fn num_keypoints(&self) -> usize {
        self.keypoints.values().map(Vec::len).sum()
    }
}

/// Runs `strategy` on the matches of all pairs.
pub fn apply(
    strategy: TrackStrategy,
    pairs: &[PairMatches],
) -> Result<TrackedMatches, TracksError> {
    match strategy {
        TrackStrategy::None => per_pair(pairs),
        TrackStrategy::Grid(n) => grid(pairs, n),
        TrackStrategy::Connect { d_th } => connect(pairs, d_th),
    }
}

/// Errors of the strategies; each names the pair or image concerned.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TracksError {
    #[error("pair of image {image_id} with itself")]
    SelfPair { image_id: u32 },
    #[error("pair {pair:?}: {points1} points in image 1, {points2} in image 2 and {confidence} confidences")]
    LengthMismatch {
        pair: (u32, u32),
        points1: usize,
        points2: usize,
        confidence: usize,
    },
    #[error("pair {pair:?}: image {image_id} has a zero size")]
    EmptyImage { pair: (u32, u32), image_id: u32 },
    #[error("pair {pair:?}, match {index}: confidence {value} is not in [0, 1]")]
    BadConfidence {
        pair: (u32, u32),
        index: usize,
        value: f32,
    },
    #[error("pair {pair:?}, match {index}: point {point:?} is outside image {image_id} of size {size:?} (COLMAP pixels, [0, width] x [0, height])")]
    PointOutsideImage {
        pair: (u32, u32),
        index: usize,
        image_id: u32,
        point: [f32; 2],
        size: [u32; 2],
    },
    #[error("pair {pair:?} appears more than once in the input")]
    DuplicatePair { pair: (u32, u32) },
    #[error("image {image_id} has size {first:?} in one pair and {second:?} in pair {pair:?}")]
    InconsistentSize {
        image_id: u32,
        first: [u32; 2],
        second: [u32; 2],
        pair: (u32, u32),
    },
    #[error("image {image_id}: {count} keypoints exceed COLMAP's 32-bit indices")]
    TooManyKeypoints { image_id: u32, count: usize },
    #[error("track connection radius d_th must be positive and finite, got {d_th}")]
    BadRadius { d_th: f32 },
    #[error("grid quantization needs a cell of at least 1 px")]
    BadGrid,
    #[error("track strategy {text:?}: {reason}")]
    BadStrategy { text: String, reason: String },
}

// ------------------------------------------------------------------- shared steps

/// `[width, height]` per image id.
pub(crate) type ImageSizes = BTreeMap<u32, [u32; 2]>;

/// Pairs checked, oriented as (smaller id, larger id) and sorted by ids: the
/// canonical input order every strategy starts from. Also returns each image's size.
///
/// The matches within a pair need no canonical order: every later step orders by
/// values (P_f, coordinates, keypoint indices), and observations equal in all of them
/// are interchangeable, so their relative order cannot change the result.
pub(crate) fn canonical_pairs(
    pairs: &[PairMatches],
) -> Result<(Vec<PairMatches>, ImageSizes), TracksError> {
    let mut sizes: BTreeMap<u32, [u32; 2]> = BTreeMap::new();
    let mut out = Vec::with_capacity(pairs.len());
    for p in pairs {
        p.check()?;
        let id_pair = (p.image_id1, p.image_id2);
        for (id, size) in [(p.image_id1, p.size1), (p.image_id2, p.size2)] {
            match sizes.get(&id) {
                Some(first) if *first != size => {
                    return Err(TracksError::InconsistentSize {
                        image_id: id,
                        first: *first,
                        second: size,
                        pair: id_pair,
                    })
                }
                Some(_) => {}
                None => {
                    sizes.insert(id, size);
                }
            }
        }
        let oriented = if p.image_id1 > p.image_id2 {
            p.swapped()
        } else {
            p.clone()
        };
        out.push(oriented);
    }
    out.sort_by_key(|p| (p.image_id1, p.image_id2));
    for w in out.windows(2) {
        if (w[0].image_id1, w[0].image_id2) == (w[1].image_id1, w[1].image_id2) {
            return Err(TracksError::DuplicatePair {
                pair: (w[0].image_id1, w[0].image_id2),
            });
        }
    }
    Ok((out, sizes))
}

/// Bits of a finite, non-negative f32 ordered like the value (-0.0 taken as 0.0).
pub(crate) fn ordered_bits(v: f32) -> u32 {
    if v == 0.0 {
        0
    } else {
        v.to_bits()
    }
}

/// A candidate match of a pair after a strategy mapped its points to keypoints.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Candidate {
    pub kp1: u32,
    pub kp2: u32,
    pub confidence: f32,
}

/// One-to-one selection: candidates by descending `P_f` (ties by keypoint indices),
/// each taken when neither of its keypoints is taken yet. Output sorted by `kp1`.
pub(crate) fn one_to_one(
    candidates: Vec<Candidate>,
    num_kp1: usize,
    num_kp2: usize,
) -> (Vec<[u32; 2]>, Vec<f32>) {
    // One packed key per candidate: descending P_f, then kp1, then kp2.
    let mut keys: Vec<u128> = candidates
        .iter()
        .map(|c| {
            (u128::from(!ordered_bits(c.confidence)) << 64)
                | (u128::from(c.kp1) << 32)
                | u128::from(c.kp2)
        })
        .collect();
    drop(candidates);
    keys.sort_unstable();
    let candidates = keys.into_iter().map(|k| Candidate {
        kp1: (k >> 32) as u32,
        kp2: k as u32,
        confidence: f32::from_bits(!((k >> 64) as u32)),
    });
    let mut used1 = vec![false; num_kp1];
    let mut used2 = vec![false; num_kp2];
    let mut kept: Vec<Candidate> = Vec::new();
    for c in candidates {
        let (a, b) = (c.kp1 as usize, c.kp2 as usize);
        if !used1[a] && !used2[b] {
            used1[a] = true;
            used2[b] = true;
            kept.push(c);
        }
    }
    kept.sort_unstable_by_key(|c| (c.kp1, c.kp2));
    (
        kept.iter().map(|c| [c.kp1, c.kp2]).collect(),
        kept.iter().map(|c| c.confidence).collect(),
    )
}

pub(crate) fn index_u32(image_id: u32, count: usize) -> Result<u32, TracksError> {
    u32::try_from(count).map_err(|_| TracksError::TooManyKeypoints { image_id, count })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strategy_parses_and_prints() {
        assert_eq!(
            "none".parse::<TrackStrategy>().unwrap(),
            TrackStrategy::None
        );
        assert_eq!(
            "grid:4".parse::<TrackStrategy>().unwrap(),
            TrackStrategy::Grid(4)
        );
        assert_eq!(
            "connect".parse::<TrackStrategy>().unwrap(),
            TrackStrategy::Connect { d_th: 1.0 }
        );
        assert_eq!(
            "connect:2.5".parse::<TrackStrategy>().unwrap(),
            TrackStrategy::Connect { d_th: 2.5 }
        );
        for bad in ["grid:0", "grid:x", "grid:", "connect:-1", "nearest", ""] {
            assert!(bad.parse::<TrackStrategy>().is_err(), "{bad}");
        }
        for s in ["none", "grid:1", "connect", "connect:2.5"] {
            assert_eq!(s.parse::<TrackStrategy>().unwrap().to_string(), s);
        }
    }

    #[test]
    fn one_to_one_keeps_the_most_confident() {
        let c = |kp1, kp2, confidence| Candidate {
            kp1,
            kp2,
            confidence,
        };
        let (m, conf) = one_to_one(
            vec![
                c(0, 0, 0.5),
                c(0, 1, 0.9),
                c(1, 1, 0.8),
                c(1, 0, 0.4),
                c(2, 2, 0.1),
            ],
            3,
            3,
        );
        assert_eq!(m, vec![[0, 1], [1, 0], [2, 2]]);
        assert_eq!(conf, vec![0.9, 0.4, 0.1]);
    }

    #[test]
    fn check_names_what_is_wrong() {
        let p = PairMatches {
            image_id1: 1,
            image_id2: 2,
            size1: [10, 10],
            size2: [10, 10],
            points1: vec![[1.0, 1.0]],
            points2: vec![[11.0, 1.0]],
            confidence: vec![0.5],
        };
        let e = p.check().unwrap_err();
        assert!(matches!(
            e,
            TracksError::PointOutsideImage {
                image_id: 2,
                index: 0,
                ..
            }
        ));
        assert!(e.to_string().contains("pair (1, 2)"), "{e}");
        let mut q = p.clone();
        q.points2[0] = [5.0, 5.0];
        q.confidence[0] = f32::NAN;
        assert!(matches!(q.check(), Err(TracksError::BadConfidence { .. })));
        q.confidence.clear();
        assert!(matches!(q.check(), Err(TracksError::LengthMismatch { .. })));
    }
}
