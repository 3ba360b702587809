//! The baselines track connection is measured against: grid quantization gq(N) as
//! Detector-free SfM and hloc's dense matching use it, and the per-pair points as
//! they come (`none`, the paper's "ori").
//!
//! Decided:
//! - gq(N) works in COLMAP pixels (first pixel centre at 0.5): a point `(x, y)` lies in
//!   cell `(floor(x / N), floor(y / N))` and moves to that cell's centre
//!   `((cx + 0.5)·N, (cy + 0.5)·N)`, clamped to the image (`[0, width] × [0, height]`,
//!   for the last, partial cells). With N = 1 that is the centre of the pixel the point
//!   falls in: "rounded to whole pixels". All points of an image in one cell, from any
//!   pair, become one keypoint, which is what makes tracks; the cost is up to N/√2 px
//!   of displacement. A point exactly on the right or bottom border belongs to the
//!   last cell.
//! - `none` keeps each pair's own points: the keypoints of an image are, pair by pair
//!   (pairs in `(smaller id, larger id)` order), the distinct points of that pair,
//!   sorted by (x, y). Bit-identical points of one pair become one keypoint; points of
//!   different pairs are never shared, even when equal.
//! - Both end as every strategy does: per pair one-to-one, conflicts to the higher
//!   `P_f` ([`super::one_to_one`]).
use std::collections::BTreeMap;

use rayon::prelude::*;

use super::{
    canonical_pairs, index_u32, one_to_one, ordered_bits, Candidate, PairCorrespondences,
    PairMatches, TrackedMatches, TracksError,
};

/// The cell of a point on an N-px grid of an image of `size`, clamped to the grid.
pub fn grid_cell(point: [f32; 2], n: u32, size: [u32; 2]) -> [u32; 2] {
    std::array::from_fn(|axis| {
        let cells = size[axis].div_ceil(n).max(1);
        let c = (f64::from(point[axis]) / f64::from(n)).floor();
        (c.max(0.0) as u64).min(u64::from(cells - 1)) as u32
    })
}

/// The keypoint of a cell: its centre in COLMAP pixels, clamped to the image.
pub fn grid_cell_centre(cell: [u32; 2], n: u32, size: [u32; 2]) -> [f32; 2] {
    std::array::from_fn(|axis| {
        let centre = (f64::from(cell[axis]) + 0.5) * f64::from(n);
        centre.min(f64::from(size[axis])) as f32
    })
}

/// Grid quantization gq(`n`) of the matches of all pairs (see the module docs).
pub fn grid(pairs: &[PairMatches], n: u32) -> Result<TrackedMatches, TracksError> {
    if n == 0 {
        return Err(TracksError::BadGrid);
    }
    let (pairs, sizes) = canonical_pairs(pairs)?;
    // Cells of every match, per pair and side.
    let cells: Vec<[Vec<[u32; 2]>; 2]> = pairs
        .par_iter()
        .map(|p| {
            let s1 = sizes[&p.image_id1];
            let s2 = sizes[&p.image_id2];
            [
                p.points1.iter().map(|&x| grid_cell(x, n, s1)).collect(),
                p.points2.iter().map(|&x| grid_cell(x, n, s2)).collect(),
            ]
        })
        .collect();
    // Occupied cells per image, sorted by (cx, cy) (so keypoints sort by (x, y)).
    let mut sources: BTreeMap<u32, Vec<(usize, usize)>> =
        sizes.keys().map(|&id| (id, Vec::new())).collect();
    for (i, p) in pairs.iter().enumerate() {
        sources.entry(p.image_id1).or_default().push((i, 0));
        sources.entry(p.image_id2).or_default().push((i, 1));
    }
    let occupied: BTreeMap<u32, Vec<[u32; 2]>> = sources
        .par_iter()
        .map(|(&id, src)| {
            let mut all: Vec<[u32; 2]> = src
                .iter()
                .flat_map(|&(pair, side)| cells[pair][side].iter().copied())
                .collect();
            all.par_sort_unstable();
            all.dedup();
            (id, all)
        })
        .collect();
    for (&id, cells) in &occupied {
        index_u32(id, cells.len())?;
    }
    let keypoints: BTreeMap<u32, Vec<[f32; 2]>> = occupied
        .iter()
        .map(|(&id, c)| {
            let size = sizes[&id];
            (
                id,
                c.iter().map(|&c| grid_cell_centre(c, n, size)).collect(),
            )
        })
        .collect();
    let out_pairs = pairs
        .par_iter()
        .zip(cells.par_iter())
        .map(|(p, [c1, c2])| {
            let o1 = &occupied[&p.image_id1];
            let o2 = &occupied[&p.image_id2];
            // Every cell is in its image's list by construction.
            let find = |list: &[[u32; 2]], c: &[u32; 2]| list.binary_search(c).unwrap_or(0) as u32;
            let candidates = c1
                .iter()
                .zip(c2)
                .zip(&p.confidence)
                .map(|((a, b), &confidence)| Candidate {
                    kp1: find(o1, a),
                    kp2: find(o2, b),
                    confidence,
                })
                .collect();
            let (matches, confidence) = one_to_one(candidates, o1.len(), o2.len());
            PairCorrespondences {
                image_id1: p.image_id1,
                image_id2: p.image_id2,
                matches,
                confidence,
                input_matches: p.len(),
            }
        })
        .collect();
    Ok(TrackedMatches {
        keypoints,
        image_sizes: sizes,
        pairs: out_pairs,
    })
}

fn key(p: &[f32; 2]) -> (u32, u32) {
    (ordered_bits(p[0]), ordered_bits(p[1]))
}

/// Each pair's own points, deduplicated within the pair (see the module docs).
pub fn per_pair(pairs: &[PairMatches]) -> Result<TrackedMatches, TracksError> {
    let (pairs, sizes) = canonical_pairs(pairs)?;
    // Distinct points of each pair side, sorted by (x, y).
    let distinct: Vec<[Vec<[f32; 2]>; 2]> = pairs
        .par_iter()
        .map(|p| {
            let unique = |pts: &[[f32; 2]]| {
                let mut v = pts.to_vec();
                v.sort_unstable_by_key(key);
                v.dedup_by_key(|p| key(p));
                v
            };
            [unique(&p.points1), unique(&p.points2)]
        })
        .collect();
    // Each pair side's offset in its image's keypoint list.
    let mut keypoints: BTreeMap<u32, Vec<[f32; 2]>> =
        sizes.keys().map(|&id| (id, Vec::new())).collect();
    let mut offsets: Vec<[u32; 2]> = Vec::with_capacity(pairs.len());
    for (p, d) in pairs.iter().zip(&distinct) {
        let mut off = [0u32; 2];
        for (side, id) in [(0, p.image_id1), (1, p.image_id2)] {
            let list = keypoints.entry(id).or_default();
            off[side] = index_u32(id, list.len())?;
            list.extend_from_slice(&d[side]);
            index_u32(id, list.len())?;
        }
        offsets.push(off);
    }
    let out_pairs = pairs
        .par_iter()
        .zip(distinct.par_iter())
        .zip(offsets.par_iter())
        .map(|((p, [d1, d2]), off)| {
            // Every point is in its side's list by construction.
            let find = |list: &[[f32; 2]], x: &[f32; 2]| {
                list.binary_search_by_key(&key(x), key).unwrap_or(0) as u32
            };
            let candidates = p
                .points1
                .iter()
                .zip(&p.points2)
                .zip(&p.confidence)
                .map(|((a, b), &confidence)| Candidate {
                    kp1: off[0] + find(d1, a),
                    kp2: off[1] + find(d2, b),
                    confidence,
                })
                .collect();
            let n1 = keypoints[&p.image_id1].len();
            let n2 = keypoints[&p.image_id2].len();
            let (matches, confidence) = one_to_one(candidates, n1, n2);
            PairCorrespondences {
                image_id1: p.image_id1,
                image_id2: p.image_id2,
                matches,
                confidence,
                input_matches: p.len(),
            }
        })
        .collect();
    Ok(TrackedMatches {
        keypoints,
        image_sizes: sizes,
        pairs: out_pairs,
    })
}
