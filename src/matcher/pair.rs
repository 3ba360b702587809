//! One pair's matches: coarse dual-softmax matching, the orientation and scale
//! searches (`matcher::options`), bidirectional fine matching and the mapping back to
//! original pixels.
//!
//! Output: [`PairMatch`], the bidirectional two-anchor fine matches (see `fine`) of A's
//! original-image COLMAP pixels against B's, each with its `P_f`, and the orientation
//! chosen with every orientation's score.
use std::sync::Arc;

use crate::matcher::coarse::CoarseMatch;
use crate::matcher::error::PipelineError;
use crate::matcher::features::{Extractor, ImageFeatures};
use crate::matcher::fine::{refine_bidirectional, Anchor};
use crate::matcher::network::xfeat::DESC_DIM;
use crate::matcher::options::{
    identity_is_clear, PipelineOptions, RotationMode, ScaleMode, ORIENTATIONS, SCALE_SEARCH_UPSCALE,
};
use crate::matcher::scoring::{best_orientation, coarse, geometric_score};
use crate::matcher::stage_time::Stage;

/// The matches of one pair (the matcher's; `eval::pairs::PairResult` is a pair's evaluation).
#[derive(Clone, Debug, PartialEq)]
pub struct PairMatch {
    /// Points in A, original-image COLMAP pixels (first pixel centre at 0.5).
    pub points_a: Vec<[f32; 2]>,
    /// The corresponding points in B, same convention.
    pub points_b: Vec<[f32; 2]>,
    /// `P_f` of each match.
    pub confidence: Vec<f32>,
    /// The orientation of B matched, multiples of 45°.
    pub rotation_k: u8,
    /// Coarse mutual matches per orientation at the scoring size (empty when no
    /// search ran).
    pub orientation_scores: Vec<usize>,
    /// Magnification of A's and of B's network image in the match kept (1, or
    /// [`SCALE_SEARCH_UPSCALE`] for the one of coarser ground resolution).
    pub upscale_a: u32,
    pub upscale_b: u32,
    /// [`geometric_score`]s at full size of the scale candidates: as the rotation
    /// search left the pair, A magnified, B magnified (empty when no scale search ran).
    pub scale_scores: Vec<usize>,
    /// Whether the unrotated match was clear enough to skip the search.
    pub identity_accepted: bool,
    /// Coarse mutual matches of the unrotated images at full size.
    pub identity_coarse_matches: usize,
    /// Coarse mutual matches at full size.
    pub coarse_matches: usize,
    /// Per match: whether A's point is the one held on its grid corner (else B's).
    pub anchor_a: Vec<bool>,
    /// Original pixels per network pixel of A and of B (mean of the two axes).
    pub ratio_a: f64,
    pub ratio_b: f64,
}

/// The candidate a search keeps: both images' features at the orientation and
/// magnifications chosen, and their coarse matches.
struct Candidate {
    fa: Arc<ImageFeatures>,
    fb: Arc<ImageFeatures>,
    coarse_matches: Vec<CoarseMatch>,
    rotation_k: u8,
    upscale_a: u32,
    upscale_b: u32,
}

/// Matches image `a` against image `b` (indices into the extractor's list).
pub fn match_pair(
    extractor: &Extractor<'_>,
    a: usize,
    b: usize,
    options: &PipelineOptions,
) -> Result<PairMatch, PipelineError> {
    options.check()?;
    let name_a = extractor.source(a)?.name.clone();
    let name_b = extractor.source(b)?.name.clone();
    let names = (name_a.as_str(), name_b.as_str());
    let fa0 = extractor.features(a, options.max_image_size, 0)?;
    let fb0 = extractor.features(b, options.max_image_size, 0)?;
    let times = extractor.stage_times();
    let coarse0 = times.time(Stage::Coarse, || {
        coarse(extractor.compute(), &fa0, &fb0, &options.coarse, names)
    })?;
    let cells = fa0.cells().min(fb0.cells());
    let identity_coarse_matches = coarse0.len();
    let mut orientation_scores = Vec::new();
    let mut scale_scores = Vec::new();
    let identity_accepted = (options.rotation == RotationMode::Search
        || options.scale == ScaleMode::Search)
        && identity_is_clear(coarse0.len(), cells, options);
    let mut kept = Candidate {
        fa: fa0,
        fb: fb0,
        coarse_matches: coarse0,
        rotation_k: 0,
        upscale_a: 1,
        upscale_b: 1,
    };
    if !identity_accepted && options.rotation == RotationMode::Search {
        orientation_scores = times.time_excluding_features(Stage::RotationSearch, || {
            search_orientation(extractor, (a, b), options, names, &mut kept)
        })?;
    }
    // A rotation that made the match clear (the identity's test, on the rotated
    // grids) settles the pair: the scale candidates would cost two full-size matches
    // for nothing (on rotated copies of one image they never won).
    let rotation_accepted = kept.rotation_k != 0
        && identity_is_clear(
            kept.coarse_matches.len(),
            kept.fa.cells().min(kept.fb.cells()),
            options,
        );
    if !identity_accepted && !rotation_accepted && options.scale == ScaleMode::Search {
        scale_scores = times.time_excluding_features(Stage::ScaleSearch, || {
            search_scale(extractor, (a, b), options, names, &mut kept)
        })?;
    }
    let mut result = times.time(Stage::Fine, || {
        fine_matches(extractor, &kept, options, names)
    })?;
    result.orientation_scores = orientation_scores;
    result.scale_scores = scale_scores;
    result.identity_accepted = identity_accepted;
    result.identity_coarse_matches = identity_coarse_matches;
    Ok(result)
}

/// Scores the eight orientations of B at the scoring size; when the best is not the
/// identity, its full-size match replaces `kept` if it has more coarse matches.
/// Returns the scores.
fn search_orientation(
    extractor: &Extractor<'_>,
    (a, b): (usize, usize),
    options: &PipelineOptions,
    names: (&str, &str),
    kept: &mut Candidate,
) -> Result<Vec<usize>, PipelineError> {
    let mut orientation_scores = Vec::new();
    let size = options.scoring_image_size;
    let fa_small = extractor.features(a, size, 0)?;
    let ks: Vec<u8> = (0..ORIENTATIONS).collect();
    let fbs = extractor.features_many(b, size, 1, &ks)?;
    for fbk in &fbs {
        orientation_scores
            .push(coarse(extractor.compute(), &fa_small, fbk, &options.coarse, names)?.len());
    }
    let best = best_orientation(&orientation_scores);
    if best != 0 {
        // The small images chose a rotation; the full-size match decides
        // between it and the identity, whose match is already at hand.
        let fbk = extractor.features(b, options.max_image_size, best)?;
        let coarse_k = coarse(extractor.compute(), &kept.fa, &fbk, &options.coarse, names)?;
        if coarse_k.len() > kept.coarse_matches.len() {
            (kept.fb, kept.coarse_matches, kept.rotation_k) = (fbk, coarse_k, best);
        }
    }
    Ok(orientation_scores)
}

/// Matches A and then B magnified at the orientation kept, at full size; the
/// candidate of the highest geometric score replaces `kept`. Returns the scores.
fn search_scale(
    extractor: &Extractor<'_>,
    (a, b): (usize, usize),
    options: &PipelineOptions,
    names: (&str, &str),
    kept: &mut Candidate,
) -> Result<Vec<usize>, PipelineError> {
    // Each image magnified in turn at the orientation chosen, decided at full
    // size by the geometric score (the mutual-match count does not tell a
    // wrong scale apart: it scatters, but it is as large).
    let mut scale_scores = Vec::new();
    let mut best = geometric_score(&kept.fa, &kept.fb, &kept.coarse_matches);
    scale_scores.push(best);
    for (ua, ub) in [(SCALE_SEARCH_UPSCALE, 1), (1, SCALE_SEARCH_UPSCALE)] {
        let fa_c = extractor.features_scaled(a, options.max_image_size, ua, 0)?;
        let fb_c = extractor.features_scaled(b, options.max_image_size, ub, kept.rotation_k)?;
        let coarse_c = coarse(extractor.compute(), &fa_c, &fb_c, &options.coarse, names)?;
        let score = geometric_score(&fa_c, &fb_c, &coarse_c);
        scale_scores.push(score);
        if score > best {
            best = score;
            (kept.fa, kept.fb, kept.coarse_matches) = (fa_c, fb_c, coarse_c);
            (kept.upscale_a, kept.upscale_b) = (ua, ub);
        }
    }
    Ok(scale_scores)
}

/// The fine head and decoder on the kept candidate's coarse matches, mapped back to
/// original pixels (the search records are left empty for the caller).
fn fine_matches(
    extractor: &Extractor<'_>,
    kept: &Candidate,
    options: &PipelineOptions,
    (name_a, name_b): (&str, &str),
) -> Result<PairMatch, PipelineError> {
    let (fa, fb, coarse_matches) = (&kept.fa, &kept.fb, &kept.coarse_matches);
    let n = coarse_matches.len();
    let mut desc_a = Vec::with_capacity(n * DESC_DIM);
    let mut desc_b = Vec::with_capacity(n * DESC_DIM);
    for m in coarse_matches {
        let (ia, ib) = (m.idx_a as usize, m.idx_b as usize);
        desc_a.extend_from_slice(&fa.desc[ia * DESC_DIM..(ia + 1) * DESC_DIM]);
        desc_b.extend_from_slice(&fb.desc[ib * DESC_DIM..(ib + 1) * DESC_DIM]);
    }
    let compute = extractor.compute();
    let head = |x: &[f32], y: &[f32]| {
        compute
            .fine_logits(x, y, n)
            .map_err(|source| PipelineError::fine_head(compute, (name_a, name_b), source))
    };
    let (logits_ab, logits_ba) = if n == 0 {
        (Vec::new(), Vec::new())
    } else {
        (head(&desc_a, &desc_b)?, head(&desc_b, &desc_a)?)
    };
    let fine = refine_bidirectional(
        coarse_matches,
        &logits_ab,
        &logits_ba,
        &fa.grid(),
        &fb.grid(),
        &options.fine,
    )
    .map_err(|source| PipelineError::Fine {
        name_a: name_a.to_owned(),
        name_b: name_b.to_owned(),
        source,
    })?;
    let mut result = PairMatch {
        points_a: Vec::with_capacity(fine.len()),
        points_b: Vec::with_capacity(fine.len()),
        confidence: Vec::with_capacity(fine.len()),
        rotation_k: kept.rotation_k,
        orientation_scores: Vec::new(),
        upscale_a: kept.upscale_a,
        upscale_b: kept.upscale_b,
        scale_scores: Vec::new(),
        identity_accepted: false,
        identity_coarse_matches: 0,
        coarse_matches: n,
        anchor_a: Vec::with_capacity(fine.len()),
        ratio_a: fa.ratio(),
        ratio_b: fb.ratio(),
    };
    for m in &fine {
        let (Some(pa), Some(pb)) = (fa.to_original(m.point_a), fb.to_original(m.point_b)) else {
            continue;
        };
        result.points_a.push([pa[0] as f32, pa[1] as f32]);
        result.points_b.push([pb[0] as f32, pb[1] as f32]);
        result.confidence.push(m.confidence.clamp(0.0, 1.0));
        result.anchor_a.push(m.anchor == Anchor::A);
    }
    Ok(result)
}
