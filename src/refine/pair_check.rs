//! Checks the verified pairs of a database against a model: a pair whose two images
//! are both registered in the model should have its verified matches on the
//! epipolar lines of the model's relative pose. A pair whose matches are not there
//! (median epipolar distance above a threshold) was verified on repeated structure
//! (windows of one facade matched to the next facade, one bay off), and is dropped
//! before the mapper runs again.
//!
//! Decided:
//! - The distance is symmetric: for each match, the mean of the distance of each
//!   keypoint to the epipolar line of the other, measured in normalised camera
//!   coordinates (the camera model's `cam_from_img`, so distortion is undone) and
//!   multiplied by the mean focal length of the image it is measured in (pixels).
//! - A pair is judged by the median over its matches, so a few wrong matches in a right
//!   pair do not drop it. Default threshold: 4 px.
//! - Pairs with an image that is not in the model, and pairs without verified matches,
//!   are not judged (kept).
//!
//! - Re-verification (optional, [`model_consistent_matches`]): a pair whose two images
//!   are in the model but whose verified matches are contradicted or missing can get
//!   new ones instead: its raw matches within a tighter distance of the model's
//!   epipolar lines (2 px in the demo's third pass). This is COLMAP's guided
//!   matching done with the model's poses: the right matches of a pair that RANSAC
//!   verified on repeated structure come back. Matches shifted along an epipolar
//!   line pass too; the mapper's triangulation in further views filters those.
//!
//! Assumed: the model is right. It should come from the strongest pairs only (the
//! demo's first mapper pass keeps pairs of 300 or more verified matches), since a
//! wrong model would drop right pairs.
use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::colmap::database::{
    FeatureMatch, Keypoints, RelativePose, TwoViewConfig, TwoViewGeometry,
};
use crate::colmap::Reconstruction;
use crate::geometry::rigid3::Rigid3;
use crate::geometry::two_view::{essential_from_pose, mean_epipolar_distance_px};
use crate::geometry::verify::row_major;

/// The verdict on one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairCheck {
    pub image_id1: u32,
    pub image_id2: u32,
    pub num_matches: usize,
    /// Median symmetric epipolar distance of the verified matches (pixels).
    pub median_error_px: f64,
}

/// What can go wrong checking pairs.
#[derive(Debug, thiserror::Error)]
pub enum PairCheckError {
    #[error("image {image_id}: camera {camera_id} is not in the model")]
    MissingCamera { image_id: u32, camera_id: u32 },
    #[error("image {image_id} has no keypoint {index} (match of pair {image_id1}-{image_id2})")]
    MissingKeypoint {
        image_id: u32,
        index: u32,
        image_id1: u32,
        image_id2: u32,
    },
    #[error("camera {camera_id}: {source}")]
    Camera {
        camera_id: u32,
        source: crate::colmap::camera_models::CameraModelError,
    },
}

/// The model's relative pose of images `id1` and `id2` and the symmetric epipolar
/// distance (pixels) of each of `matches`, in order. `None` when either image is not
/// in the model or has no keypoints.
pub fn pair_epipolar_distances(
    rec: &Reconstruction,
    id1: u32,
    id2: u32,
    matches: &[FeatureMatch],
    keypoints: &BTreeMap<u32, Keypoints>,
) -> Result<Option<(Rigid3, Vec<f64>)>, PairCheckError> {
    let (Some(im1), Some(im2)) = (rec.images.get(&id1), rec.images.get(&id2)) else {
        return Ok(None);
    };
    let (Some(k1), Some(k2)) = (keypoints.get(&id1), keypoints.get(&id2)) else {
        return Ok(None);
    };
    let camera = |im: &crate::colmap::Image| {
        rec.cameras
            .get(&im.camera_id)
            .ok_or(PairCheckError::MissingCamera {
                image_id: im.image_id,
                camera_id: im.camera_id,
            })
    };
    let (c1, c2) = (camera(im1)?, camera(im2)?);
    let focal = |c: &crate::colmap::Camera| {
        c.model
            .mean_focal_length(&c.params)
            .map_err(|source| PairCheckError::Camera {
                camera_id: c.camera_id,
                source,
            })
    };
    let (f1, f2) = (focal(c1)?, focal(c2)?);
    let cam1 = im1.cam_from_world();
    let cam2 = im2.cam_from_world();
    let rel = cam2.compose(&cam1.inverse());
    let e = essential_from_pose(&rel);
    let normalised = |c: &crate::colmap::Camera, k: &Keypoints, image_id: u32, index: u32| {
        let xy = k
            .xy(index as usize)
            .ok_or(PairCheckError::MissingKeypoint {
                image_id,
                index,
                image_id1: id1,
                image_id2: id2,
            })?;
        let n = c
            .model
            .cam_from_img(&c.params, [f64::from(xy[0]), f64::from(xy[1])])
            .map_err(|source| PairCheckError::Camera {
                camera_id: c.camera_id,
                source,
            })?;
        Ok::<_, PairCheckError>(Vector3::new(n[0], n[1], 1.0))
    };
    let mut distances = Vec::with_capacity(matches.len());
    for m in matches {
        let n1 = normalised(c1, k1, id1, m[0])?;
        let n2 = normalised(c2, k2, id2, m[1])?;
        distances.push(mean_epipolar_distance_px(&e, &n1, &n2, (f1, f2)));
    }
    Ok(Some((rel, distances)))
}

/// Median symmetric epipolar distance (pixels) of `matches` between images `id1` and
/// `id2` of `rec`, with the keypoints of each image in `keypoints`. `None` when either
/// image is not in the model or there are no matches.
pub fn pair_epipolar_error(
    rec: &Reconstruction,
    id1: u32,
    id2: u32,
    matches: &[FeatureMatch],
    keypoints: &BTreeMap<u32, Keypoints>,
) -> Result<Option<f64>, PairCheckError> {
    if matches.is_empty() {
        return Ok(None);
    }
    Ok(
        pair_epipolar_distances(rec, id1, id2, matches, keypoints)?.map(|(_, mut errors)| {
            errors.sort_by(|a, b| a.total_cmp(b));
            errors[errors.len() / 2]
        }),
    )
}

/// The matches of `raw` (images `id1`, `id2`) within `max_error` pixels of the
/// model's epipolar lines, as a calibrated two-view geometry with the model's
/// relative pose (essential matrix and `cam2_from_cam1`, unit translation).
/// `None` when either image is not in the model or no match is that close.
pub fn model_consistent_matches(
    rec: &Reconstruction,
    id1: u32,
    id2: u32,
    raw: &[FeatureMatch],
    keypoints: &BTreeMap<u32, Keypoints>,
    max_error: f64,
) -> Result<Option<TwoViewGeometry>, PairCheckError> {
    let Some((rel, distances)) = pair_epipolar_distances(rec, id1, id2, raw, keypoints)? else {
        return Ok(None);
    };
    let inliers: Vec<FeatureMatch> = raw
        .iter()
        .zip(&distances)
        .filter(|(_, d)| **d <= max_error)
        .map(|(m, _)| *m)
        .collect();
    if inliers.is_empty() {
        return Ok(None);
    }
    let norm = rel.translation.norm();
    let unit = Rigid3 {
        rotation: rel.rotation,
        translation: if norm > 0.0 {
            rel.translation / norm
        } else {
            rel.translation
        },
    };
    let e = essential_from_pose(&unit);
    let (qvec, tvec) = unit.to_colmap();
    let mut geometry = TwoViewGeometry::from_inliers(TwoViewConfig::Calibrated, inliers);
    geometry.e = Some(row_major(&e));
    geometry.cam2_from_cam1 = Some(RelativePose { qvec, tvec });
    Ok(Some(geometry))
}

/// Judges every pair of `geometries` whose two images are in `rec`.
pub fn check_pairs(
    rec: &Reconstruction,
    geometries: &[((u32, u32), TwoViewGeometry)],
    keypoints: &BTreeMap<u32, Keypoints>,
) -> Result<Vec<PairCheck>, PairCheckError> {
    let mut out = Vec::new();
    for ((a, b), g) in geometries {
        if let Some(err) = pair_epipolar_error(rec, *a, *b, &g.inlier_matches, keypoints)? {
            out.push(PairCheck {
                image_id1: *a,
                image_id2: *b,
                num_matches: g.inlier_matches.len(),
                median_error_px: err,
            });
        }
    }
    Ok(out)
}
