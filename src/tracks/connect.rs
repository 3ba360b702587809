//! Fine feature track connection (paper §3.2.1).
//!
//! 1. *Index*: every match of every pair contributes one observation to each of its
//!    two images: (image, point, `P_f`, the pair and match it came from).
//! 2. *Spatial proximity*: per image, a kd-tree (kiddo's immutable tree) over all the
//!    observations of all its pairs; the neighbourhood of a point is every point at a
//!    Euclidean distance `d <= d_th` (default 1.0 px).
//! 3. *Confidence substitution*: the point with the highest `P_f` becomes a core, a
//!    keypoint of the image at its exact sub-pixel position, and the observations of
//!    its neighbourhood are reassigned to it, so their matches now reference the core.
//!    A point with no neighbour stays as it is (a core of its own).
//!
//! Decided:
//! - Neighbourhoods are formed greedily, cores in descending `P_f` (ties by
//!   coordinates, then by the canonical observation order): a core takes every
//!   not-yet-assigned observation within `d_th` of itself. So every observation is
//!   within `d_th` of its keypoint (never chained further), each core is the most
//!   confident point of what it absorbs, and two keypoints of an image are more than
//!   `d_th` apart.
//! - Distances are decided in f64 on the f32 coordinates (the tree's f32 search runs
//!   with a slightly larger radius and its results are filtered), so `d <= d_th`
//!   holds exactly.
//! - After reassignment two matches of a pair can share a keypoint (for example the
//!   two one-sided matches of one coarse cell); per pair the most confident wins
//!   ([`super::one_to_one`]), so each keypoint is matched at most once per other image.
//! - Keypoints of an image are sorted by (x, y); with the canonical input order
//!   ([`super::canonical_pairs`]) the result does not depend on the order of the pairs
//!   or of the matches within them.
//! - Images are processed in parallel (rayon), one tree per image.
use std::collections::BTreeMap;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::{
    canonical_pairs, check_d_th, index_u32, one_to_one, ordered_bits, Candidate,
    PairCorrespondences, PairMatches, TrackedMatches, TracksError,
};

/// The paper's merge radius `d_th`, in pixels.
pub const DEFAULT_D_TH: f32 = 1.0;

/// Where the observations of one image come from: (pair index, side 0 or 1).
struct ImageSources {
    image_id: u32,
    sources: Vec<(usize, usize)>,
}

/// Keypoints of one image and, per source (pair, side), the keypoint of each match.
struct ImageResult {
    image_id: u32,
    keypoints: Vec<[f32; 2]>,
    /// Parallel to `ImageSources::sources`.
    assignment: Vec<Vec<u32>>,
}

/// The paper's track connection over the matches of all pairs (see the module docs).
pub fn connect(pairs: &[PairMatches], d_th: f32) -> Result<TrackedMatches, TracksError> {
    check_d_th(d_th)?;
    let (pairs, sizes) = canonical_pairs(pairs)?;

    let mut by_image: BTreeMap<u32, Vec<(usize, usize)>> = BTreeMap::new();
    for id in sizes.keys() {
        by_image.insert(*id, Vec::new());
    }
    for (index, p) in pairs.iter().enumerate() {
        by_image.entry(p.image_id1).or_default().push((index, 0));
        by_image.entry(p.image_id2).or_default().push((index, 1));
    }
    let images: Vec<ImageSources> = by_image
        .into_iter()
        .map(|(image_id, sources)| ImageSources { image_id, sources })
        .collect();

    let results: Vec<ImageResult> = images
        .par_iter()
        .map(|image| connect_image(image, &pairs, d_th))
        .collect::<Result<_, _>>()?;

    // assignment[pair][side] = keypoint per match.
    let mut assignment: Vec<[Vec<u32>; 2]> =
        pairs.iter().map(|_| [Vec::new(), Vec::new()]).collect();
    let mut keypoints = BTreeMap::new();
    for (image, result) in images.iter().zip(results) {
        for (&(pair, side), kps) in image.sources.iter().zip(result.assignment) {
            assignment[pair][side] = kps;
        }
        keypoints.insert(result.image_id, result.keypoints);
    }

    let out_pairs: Vec<PairCorrespondences> = pairs
        .par_iter()
        .zip(assignment.par_iter())
        .map(|(p, [kp1, kp2])| {
            let candidates: Vec<Candidate> = kp1
                .iter()
                .zip(kp2)
                .zip(&p.confidence)
                .map(|((&kp1, &kp2), &confidence)| Candidate {
                    kp1,
                    kp2,
                    confidence,
                })
                .collect();
            let n1 = keypoints.get(&p.image_id1).map_or(0, Vec::len);
            let n2 = keypoints.get(&p.image_id2).map_or(0, Vec::len);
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

fn connect_image(
    image: &ImageSources,
    pairs: &[PairMatches],
    d_th: f32,
) -> Result<ImageResult, TracksError> {
    let side_points = |pair: usize, side: usize| -> &[[f32; 2]] {
        if side == 0 {
            &pairs[pair].points1
        } else {
            &pairs[pair].points2
        }
    };
    let total: usize = image
        .sources
        .iter()
        .map(|&(pair, _)| pairs[pair].len())
        .sum();
    index_u32(image.image_id, total)?;
    let mut points: Vec<[f32; 2]> = Vec::with_capacity(total);
    let mut confidence: Vec<f32> = Vec::with_capacity(total);
    let mut offsets = Vec::with_capacity(image.sources.len());
    for &(pair, side) in &image.sources {
        offsets.push(points.len());
        points.extend_from_slice(side_points(pair, side));
        confidence.extend_from_slice(&pairs[pair].confidence);
    }

    // Cores in descending P_f; ties by (x, y), then observation index.
    let mut order: Vec<u32> = (0..total as u32).collect();
    order.par_sort_unstable_by(|&a, &b| {
        let (a, b) = (a as usize, b as usize);
        confidence[b]
            .total_cmp(&confidence[a])
            .then(ordered_bits(points[a][0]).cmp(&ordered_bits(points[b][0])))
            .then(ordered_bits(points[a][1]).cmp(&ordered_bits(points[b][1])))
            .then(a.cmp(&b))
    });

    const UNASSIGNED: u32 = u32::MAX;
    let mut core_of = vec![UNASSIGNED; total];
    let mut cores: Vec<[f32; 2]> = Vec::new();
    if total > 0 {
        let tree: ImmutableKdTree<f32, 2> =
            ImmutableKdTree::new_from_slice(&points).map_err(|_| {
                TracksError::TooManyKeypoints {
                    image_id: image.image_id,
                    count: total,
                }
            })?;
        let d_th64 = f64::from(d_th);
        // The f32 search radius is widened a little; f64 distances decide.
        let search = d_th * d_th * (1.0 + 1e-4) + 1e-6;
        for &o in &order {
            let o = o as usize;
            if core_of[o] != UNASSIGNED {
                continue;
            }
            let core = cores.len() as u32;
            let centre = points[o];
            cores.push(centre);
            core_of[o] = core;
            let neighbours = tree
                .query(&centre)
                .within::<SquaredEuclidean<f32>>(search)
                .unsorted()
                .execute();
            for n in neighbours {
                let j = n.item as usize;
                if core_of[j] != UNASSIGNED {
                    continue;
                }
                let dx = f64::from(points[j][0]) - f64::from(centre[0]);
                let dy = f64::from(points[j][1]) - f64::from(centre[1]);
                if (dx * dx + dy * dy).sqrt() <= d_th64 {
                    core_of[j] = core;
                }
            }
        }
    }

    // Final keypoint order: by (x, y). Cores are more than d_th apart, so distinct.
    let mut by_position: Vec<u32> = (0..cores.len() as u32).collect();
    by_position.sort_unstable_by_key(|&c| {
        let p = cores[c as usize];
        (ordered_bits(p[0]), ordered_bits(p[1]))
    });
    let mut rank = vec![0u32; cores.len()];
    for (r, &c) in by_position.iter().enumerate() {
        rank[c as usize] = r as u32;
    }
    let keypoints: Vec<[f32; 2]> = by_position.iter().map(|&c| cores[c as usize]).collect();

    let assignment = image
        .sources
        .iter()
        .zip(&offsets)
        .map(|(&(pair, _), &start)| {
            core_of[start..start + pairs[pair].len()]
                .iter()
                .map(|&c| rank[c as usize])
                .collect()
        })
        .collect();
    Ok(ImageResult {
        image_id: image.image_id,
        keypoints,
        assignment,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(id1: u32, id2: u32, m: &[([f32; 2], [f32; 2], f32)]) -> PairMatches {
        PairMatches {
            image_id1: id1,
            image_id2: id2,
            size1: [100, 100],
            size2: [100, 100],
            points1: m.iter().map(|x| x.0).collect(),
            points2: m.iter().map(|x| x.1).collect(),
            confidence: m.iter().map(|x| x.2).collect(),
        }
    }

    /// The paper's example: p_j^1 (P_f 0.85) and p_j^2 (0.32) are close in image j; after
    /// connection one keypoint at p_j^1 carries both matches, a track i-j-k.
    #[test]
    fn paper_example_forms_one_track() {
        let (i, j, k) = (1, 2, 3);
        let p1 = [50.25, 40.5];
        let p2 = [50.75, 40.1]; // 0.64 px from p1
        let pi = [10.0, 10.0];
        let pk = [70.0, 20.0];
        let out = connect(
            &[pair(i, j, &[(pi, p1, 0.85)]), pair(j, k, &[(p2, pk, 0.32)])],
            1.0,
        )
        .unwrap();
        assert_eq!(out.keypoints[&j], vec![p1]);
        assert_eq!(out.keypoints[&i], vec![pi]);
        assert_eq!(out.keypoints[&k], vec![pk]);
        assert_eq!(out.pairs[0].matches, vec![[0, 0]]);
        assert_eq!(out.pairs[1].matches, vec![[0, 0]]);
    }

    /// Points 1.5 px apart stay separate at d_th = 1 and merge at d_th = 2.
    #[test]
    fn radius_decides() {
        let a = [20.0, 20.0];
        let b = [21.5, 20.0];
        let input = [
            pair(1, 2, &[(a, [5.0, 5.0], 0.9)]),
            pair(1, 3, &[(b, [6.0, 6.0], 0.8)]),
        ];
        assert_eq!(connect(&input, 1.0).unwrap().keypoints[&1].len(), 2);
        let merged = connect(&input, 2.0).unwrap();
        assert_eq!(merged.keypoints[&1], vec![a]);
    }
}
