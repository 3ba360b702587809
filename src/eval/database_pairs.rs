//! Every pair of a COLMAP database's images with ground-truth cameras evaluated
//! ([`super::pair_pose`]), in parallel; the order of the results is that of the
//! pairs (image ids ascending), whatever the threads.
use std::collections::BTreeMap;

use nalgebra::Vector2;
use rayon::prelude::*;

use super::gt::GroundTruth;
use super::pair_pose::{
    evaluate_pair, summarize, PairCounts, PairEvalError, PairEvalOptions, PairPoseResult,
    PairsSummary,
};
use crate::colmap::database::{Database, DatabaseError, ImageRecord};

/// What can go wrong evaluating a database's pairs.
#[derive(Debug, thiserror::Error)]
pub enum DatabasePairsError {
    #[error("reading images")]
    Images(#[source] DatabaseError),
    #[error("reading keypoints of {name}")]
    Keypoints {
        name: String,
        #[source]
        source: DatabaseError,
    },
    #[error("reading {table} of pair {name1} / {name2}")]
    Pair {
        table: &'static str,
        name1: String,
        name2: String,
        #[source]
        source: DatabaseError,
    },
    #[error(
        "pair {name1} / {name2}: match ({k1}, {k2}) refers to a keypoint beyond {n1} / {n2} keypoints"
    )]
    KeypointOutOfRange {
        name1: String,
        name2: String,
        k1: u32,
        k2: u32,
        n1: usize,
        n2: usize,
    },
    #[error(transparent)]
    Evaluation(#[from] PairEvalError),
}

/// The database's images, split by whether the ground truth has their camera.
#[derive(Debug, Clone)]
pub struct ImagesWithGt {
    /// Images with a GT camera, by image id.
    pub with_gt: Vec<ImageRecord>,
    /// Images without one, in the database's order.
    pub without_gt: Vec<ImageRecord>,
}

/// Reads the database's images and splits them by whether `gt` has their camera.
pub fn images_with_gt(db: &Database, gt: &GroundTruth) -> Result<ImagesWithGt, DatabasePairsError> {
    let images = db.images().map_err(DatabasePairsError::Images)?;
    let mut without_gt = Vec::new();
    let mut with_gt = Vec::new();
    for image in &images {
        if gt.cameras.contains_key(&image.name) {
            with_gt.push(image.clone());
        } else {
            without_gt.push(image.clone());
        }
    }
    with_gt.sort_by_key(|i| i.image_id);
    Ok(ImagesWithGt {
        with_gt,
        without_gt,
    })
}

/// The evaluation of every pair of images with GT cameras.
#[derive(Debug, Clone)]
pub struct DatabasePairsReport {
    /// One per pair (image_id1 < image_id2), by image ids.
    pub results: Vec<PairPoseResult>,
    /// The database's counts of each pair, same order.
    pub counts: Vec<PairCounts>,
    pub summary: PairsSummary,
}

/// Correspondences of one pair, in COLMAP pixels.
struct PairData {
    index1: usize,
    index2: usize,
    pixels1: Vec<Vector2<f64>>,
    pixels2: Vec<Vector2<f64>>,
    counts: PairCounts,
}

/// Evaluates every pair of `images` (sorted by image id, all with GT cameras): the
/// verified inliers, or the raw matches with `raw`.
pub fn evaluate_database_pairs(
    db: &Database,
    gt: &GroundTruth,
    images: &[ImageRecord],
    raw: bool,
) -> Result<DatabasePairsReport, DatabasePairsError> {
    let keypoints = read_keypoints(db, images)?;
    let mut pairs = Vec::new();
    for (i1, a) in images.iter().enumerate() {
        for (i2, b) in images.iter().enumerate().skip(i1 + 1) {
            pairs.push(read_pair(db, &keypoints, (i1, a), (i2, b), raw)?);
        }
    }
    let options = PairEvalOptions::default();
    let results: Vec<PairPoseResult> = pairs
        .par_iter()
        .map(|p| {
            let gt1 = &gt.cameras[&images[p.index1].name];
            let gt2 = &gt.cameras[&images[p.index2].name];
            evaluate_pair(gt1, gt2, &p.pixels1, &p.pixels2, &options)
        })
        .collect::<Result<_, _>>()?;
    let counts: Vec<PairCounts> = pairs.iter().map(|p| p.counts).collect();
    let summary = summarize(&results, &counts);
    Ok(DatabasePairsReport {
        results,
        counts,
        summary,
    })
}

/// Keypoint positions of each image, by image id.
fn read_keypoints(
    db: &Database,
    images: &[ImageRecord],
) -> Result<BTreeMap<u32, Vec<Vector2<f64>>>, DatabasePairsError> {
    let mut keypoints: BTreeMap<u32, Vec<Vector2<f64>>> = BTreeMap::new();
    for image in images {
        let kp = db
            .keypoints(image.image_id)
            .map_err(|source| DatabasePairsError::Keypoints {
                name: image.name.clone(),
                source,
            })?;
        let xy: Vec<Vector2<f64>> = match kp {
            Some(kp) => (0..kp.rows())
                .filter_map(|i| kp.xy(i))
                .map(|[x, y]| Vector2::new(f64::from(x), f64::from(y)))
                .collect(),
            None => Vec::new(),
        };
        keypoints.insert(image.image_id, xy);
    }
    Ok(keypoints)
}

/// The correspondences and counts of the pair `a`, `b` (at indices `i1`, `i2`).
fn read_pair(
    db: &Database,
    keypoints: &BTreeMap<u32, Vec<Vector2<f64>>>,
    (i1, a): (usize, &ImageRecord),
    (i2, b): (usize, &ImageRecord),
    raw: bool,
) -> Result<PairData, DatabasePairsError> {
    let pair_error = |table: &'static str| {
        move |source| DatabasePairsError::Pair {
            table,
            name1: a.name.clone(),
            name2: b.name.clone(),
            source,
        }
    };
    let matches = db
        .matches(a.image_id, b.image_id)
        .map_err(pair_error("matches"))?
        .unwrap_or_default();
    let inliers = db
        .two_view_geometry(a.image_id, b.image_id)
        .map_err(pair_error("two_view_geometries"))?
        .map(|g| g.inlier_matches)
        .unwrap_or_default();
    let chosen = if raw { &matches } else { &inliers };
    let (kp1, kp2) = (&keypoints[&a.image_id], &keypoints[&b.image_id]);
    let mut pixels1 = Vec::with_capacity(chosen.len());
    let mut pixels2 = Vec::with_capacity(chosen.len());
    for [k1, k2] in chosen {
        let (Some(p1), Some(p2)) = (kp1.get(*k1 as usize), kp2.get(*k2 as usize)) else {
            return Err(DatabasePairsError::KeypointOutOfRange {
                name1: a.name.clone(),
                name2: b.name.clone(),
                k1: *k1,
                k2: *k2,
                n1: kp1.len(),
                n2: kp2.len(),
            });
        };
        pixels1.push(*p1);
        pixels2.push(*p2);
    }
    Ok(PairData {
        index1: i1,
        index2: i2,
        pixels1,
        pixels2,
        counts: PairCounts {
            initial_matches: matches.len(),
            inliers: inliers.len(),
        },
    })
}
