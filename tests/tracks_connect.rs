//! Track connection (paper §3.2.1) on generated and hand-made matches.
//!
//! Property tests (proptest) over random scenes of a few images: per pair no keypoint
//! is matched twice; every output match traces back to an input match of the same
//! pair whose points lie within d_th of the output keypoints and whose P_f it
//! carries; every input point lies within d_th of a keypoint of its image; keypoints
//! of an image are more than d_th apart and each sits exactly on an input point; the
//! result does not depend on the order of the pairs, their orientation or the order of
//! the matches within them. A hand-made case checks a known answer.
use std::collections::{BTreeMap, BTreeSet};

use proptest::prelude::*;
use tiepoint::tracks::{connect, PairMatches, TrackedMatches};

const W: u32 = 64;
const H: u32 = 48;

fn dist(a: [f32; 2], b: [f32; 2]) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    (dx * dx + dy * dy).sqrt()
}

/// A random input: `n_images` images, "true" points seen in several images, and per
/// pair the matches of the shared points with per-pair jitter (coordinates on a
/// 1/8 px lattice so exact ties and duplicates happen), plus random outlier matches.
/// Confidences come from a few values, so ties in P_f happen too.
fn scene() -> impl Strategy<Value = Vec<PairMatches>> {
    (2usize..5, 1usize..40, 0u64..u64::MAX).prop_map(|(n_images, n_points, seed)| {
        let mut rng = tiepoint::util::rng::Rng::new(seed);
        let lattice =
            |v: f64, max: u32| ((v * 8.0).round() / 8.0).clamp(0.0, f64::from(max)) as f32;
        // Each true point: a base position per image (or absent).
        let points: Vec<Vec<Option<[f64; 2]>>> = (0..n_points)
            .map(|_| {
                (0..n_images)
                    .map(|_| {
                        (rng.uniform() < 0.8)
                            .then(|| [rng.range(0.0, f64::from(W)), rng.range(0.0, f64::from(H))])
                    })
                    .collect()
            })
            .collect();
        let confidences = [0.3f32, 0.5, 0.5, 0.75, 0.9, 1.0];
        let mut pairs = Vec::new();
        for a in 0..n_images {
            for b in a + 1..n_images {
                let mut p = PairMatches {
                    image_id1: a as u32 + 1,
                    image_id2: b as u32 + 1,
                    size1: [W, H],
                    size2: [W, H],
                    points1: Vec::new(),
                    points2: Vec::new(),
                    confidence: Vec::new(),
                };
                let jitter = 0.6;
                for pt in &points {
                    if let (Some(pa), Some(pb)) = (pt[a], pt[b]) {
                        // Sometimes a point is matched twice in one pair (two anchors).
                        let copies = if rng.uniform() < 0.2 { 2 } else { 1 };
                        for _ in 0..copies {
                            p.points1.push([
                                lattice(pa[0] + rng.range(-jitter, jitter), W),
                                lattice(pa[1] + rng.range(-jitter, jitter), H),
                            ]);
                            p.points2.push([
                                lattice(pb[0] + rng.range(-jitter, jitter), W),
                                lattice(pb[1] + rng.range(-jitter, jitter), H),
                            ]);
                            p.confidence
                                .push(confidences[rng.below(confidences.len() as u64) as usize]);
                        }
                    }
                }
                let outliers = rng.below(5);
                for _ in 0..outliers {
                    p.points1.push([
                        lattice(rng.range(0.0, f64::from(W)), W),
                        lattice(rng.range(0.0, f64::from(H)), H),
                    ]);
                    p.points2.push([
                        lattice(rng.range(0.0, f64::from(W)), W),
                        lattice(rng.range(0.0, f64::from(H)), H),
                    ]);
                    p.confidence
                        .push(confidences[rng.below(confidences.len() as u64) as usize]);
                }
                pairs.push(p);
            }
        }
        pairs
    })
}

/// The input reordered: pairs reversed and rotated, every other pair swapped
/// (image 2 first), matches within each pair permuted by `seed`.
fn shuffled(pairs: &[PairMatches], seed: u64) -> Vec<PairMatches> {
    let mut rng = tiepoint::util::rng::Rng::new(seed);
    let mut out: Vec<PairMatches> = pairs
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut q = if i % 2 == 0 { p.swapped() } else { p.clone() };
            let n = q.len();
            let mut order: Vec<usize> = (0..n).collect();
            for k in (1..n).rev() {
                order.swap(k, rng.below(k as u64 + 1) as usize);
            }
            q.points1 = order.iter().map(|&k| q.points1[k]).collect();
            q.points2 = order.iter().map(|&k| q.points2[k]).collect();
            q.confidence = order.iter().map(|&k| q.confidence[k]).collect();
            q
        })
        .collect();
    out.reverse();
    if !out.is_empty() {
        let r = (seed % out.len() as u64) as usize;
        out.rotate_left(r);
    }
    out
}

fn check_properties(input: &[PairMatches], out: &TrackedMatches, d_th: f32) {
    let d_th = f64::from(d_th);
    let by_pair: BTreeMap<(u32, u32), &PairMatches> = input
        .iter()
        .map(|p| ((p.image_id1, p.image_id2), p))
        .collect();
    assert_eq!(out.pairs.len(), input.len());
    for p in &out.pairs {
        let inp = by_pair[&(p.image_id1, p.image_id2)];
        let k1 = &out.keypoints[&p.image_id1];
        let k2 = &out.keypoints[&p.image_id2];
        // One-to-one.
        let s1: BTreeSet<u32> = p.matches.iter().map(|m| m[0]).collect();
        let s2: BTreeSet<u32> = p.matches.iter().map(|m| m[1]).collect();
        assert_eq!(
            s1.len(),
            p.matches.len(),
            "keypoint of image 1 matched twice"
        );
        assert_eq!(
            s2.len(),
            p.matches.len(),
            "keypoint of image 2 matched twice"
        );
        assert!(p.matches.len() <= inp.len());
        // Traceability.
        for (m, &c) in p.matches.iter().zip(&p.confidence) {
            let (a, b) = (k1[m[0] as usize], k2[m[1] as usize]);
            let traced = (0..inp.len()).any(|k| {
                inp.confidence[k] == c
                    && dist(inp.points1[k], a) <= d_th
                    && dist(inp.points2[k], b) <= d_th
            });
            assert!(
                traced,
                "pair {:?}: match {a:?} <-> {b:?} ({c}) traces to no input match",
                (p.image_id1, p.image_id2)
            );
        }
    }
    // Keypoints: on input points, more than d_th apart; every input point covered.
    let mut observed: BTreeMap<u32, Vec<[f32; 2]>> = BTreeMap::new();
    for p in input {
        observed.entry(p.image_id1).or_default().extend(&p.points1);
        observed.entry(p.image_id2).or_default().extend(&p.points2);
    }
    for (id, pts) in &observed {
        let kps = &out.keypoints[id];
        for (i, a) in kps.iter().enumerate() {
            assert!(
                pts.contains(a),
                "image {id}: keypoint {a:?} is not an input point"
            );
            for b in &kps[i + 1..] {
                assert!(
                    dist(*a, *b) > d_th,
                    "image {id}: keypoints {a:?} and {b:?} within d_th"
                );
            }
        }
        for q in pts {
            assert!(
                kps.iter().any(|k| dist(*k, *q) <= d_th),
                "image {id}: input point {q:?} has no keypoint within d_th"
            );
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(192))]

    #[test]
    fn connect_properties(pairs in scene(), d_th in prop::sample::select(vec![0.5f32, 1.0, 2.0])) {
        let out = connect(&pairs, d_th).unwrap();
        check_properties(&pairs, &out, d_th);
    }

    #[test]
    fn connect_is_independent_of_input_order(pairs in scene(), seed in 0u64..1000) {
        let a = connect(&pairs, 1.0).unwrap();
        let b = connect(&shuffled(&pairs, seed), 1.0).unwrap();
        prop_assert_eq!(a, b);
    }
}

/// Known answer, worked out by hand (d_th = 1):
/// - image 2 holds a from (1,2) at (10, 10) with P_f 0.9, b from (2,3) at (10.8, 10)
///   with 0.8 and c from (2,3) at (11.6, 10) with 0.7. a is the first core and takes b
///   (0.8 px); c is 1.6 px from a, so it becomes its own core. Track 1-2-3 through a.
/// - image 3: d (from b's match) at (30, 30) and the point of c's match at (40, 40).
/// - a conflict in pair (1,2): e (20, 20) ↔ (50, 5) with 0.6 and f (25, 20) ↔ (50.5, 5)
///   with 0.4. In image 2 the more confident (50, 5) is a core absorbing (50.5, 5);
///   both matches now claim keypoint (50, 5): e (0.6) wins, f is dropped. f's image-1
///   point stays a keypoint (it is an observation) but is unmatched.
#[test]
fn hand_made_case() {
    let pairs = vec![
        PairMatches {
            image_id1: 1,
            image_id2: 2,
            size1: [W, H],
            size2: [W, H],
            points1: vec![[1.0, 1.0], [20.0, 20.0], [25.0, 20.0]],
            points2: vec![[10.0, 10.0], [50.0, 5.0], [50.5, 5.0]],
            confidence: vec![0.9, 0.6, 0.4],
        },
        // Given as (3, 2) on purpose: orientation must not matter.
        PairMatches {
            image_id1: 3,
            image_id2: 2,
            size1: [W, H],
            size2: [W, H],
            points1: vec![[30.0, 30.0], [40.0, 40.0]],
            points2: vec![[10.8, 10.0], [11.6, 10.0]],
            confidence: vec![0.8, 0.7],
        },
    ];
    let out = connect(&pairs, 1.0).unwrap();
    assert_eq!(
        out.keypoints[&1],
        vec![[1.0, 1.0], [20.0, 20.0], [25.0, 20.0]]
    );
    assert_eq!(
        out.keypoints[&2],
        vec![[10.0, 10.0], [11.6, 10.0], [50.0, 5.0]]
    );
    assert_eq!(out.keypoints[&3], vec![[30.0, 30.0], [40.0, 40.0]]);
    assert_eq!((out.pairs[0].image_id1, out.pairs[0].image_id2), (1, 2));
    assert_eq!(out.pairs[0].matches, vec![[0, 0], [1, 2]]);
    assert_eq!(out.pairs[0].confidence, vec![0.9, 0.6]);
    assert_eq!((out.pairs[1].image_id1, out.pairs[1].image_id2), (2, 3));
    assert_eq!(out.pairs[1].matches, vec![[0, 0], [1, 1]]);
    assert_eq!(out.pairs[1].confidence, vec![0.8, 0.7]);
    assert_eq!(out.pairs[0].input_matches, 3);
}

#[test]
fn bad_input_is_named() {
    let p = PairMatches {
        image_id1: 4,
        image_id2: 9,
        size1: [W, H],
        size2: [W, H],
        points1: vec![[1.0, 1.0]],
        points2: vec![[f32::NAN, 1.0]],
        confidence: vec![0.5],
    };
    let e = connect(&[p.clone()], 1.0).unwrap_err().to_string();
    assert!(e.contains("pair (4, 9)") && e.contains("image 9"), "{e}");
    let mut q = p.clone();
    q.points2[0] = [2.0, 2.0];
    let e = connect(&[q.clone(), q.swapped()], 1.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("more than once"), "{e}");
    let mut r = q.clone();
    r.image_id1 = 5;
    r.size2 = [W + 1, H];
    let e = connect(&[q, r], 1.0).unwrap_err().to_string();
    assert!(e.contains("image 9"), "{e}");
    assert!(connect(&[], 0.0).is_err());
}
