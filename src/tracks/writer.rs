//! The one writer of every strategy: geometric verification per pair, then keypoints,
//! matches and two-view geometries into a COLMAP database.
//!
//! Decided:
//! - Verification is tiepoint's own ([`crate::geometry::two_view`]): seven-point RANSAC
//!   on the fundamental matrix with the Sampson distance at 1.0 px (the paper's
//!   threshold; COLMAP's own verification also uses Sampson), refit by the eight-point
//!   method. With `calibrated`, the cameras' intrinsics from the database unproject
//!   the keypoints (distortion removed, [`crate::colmap::CameraModel::cam_from_img`])
//!   and five-point RANSAC on the essential matrix decides the inliers (threshold
//!   1.0 px divided by the pair's mean focal length), written as config 2 CALIBRATED
//!   with E, F (the F of the pixel RANSAC, when it found one) and `cam2_from_cam1`;
//!   otherwise config 3 UNCALIBRATED with F. A pair where no model was found gets
//!   config 1 DEGENERATE without inliers. Pairs with fewer than 15 inliers are
//!   written too: the mapper ignores them itself.
//! - Sampling is seeded per pair (`seed ^ pair_id`), pairs are verified in parallel,
//!   and the result is the same whatever the thread count.
//! - Everything is one transaction: keypoints of every image of the input, the raw
//!   (strategy) matches and the verified geometry of every pair. Cameras and images
//!   are only read, never written; each image must exist and its camera must have
//!   the size the matches were made at.
//! - Without `overwrite`, any existing keypoints, matches or geometry of the rows to
//!   write makes the whole write fail and roll back ([`WriterError::Exists`]). With
//!   it, they are replaced; and because replacing an image's keypoints invalidates the
//!   indices of every pair that references them, pairs already in the database that
//!   touch a rewritten image but are not in the input are cleared (empty matches, a
//!   DEGENERATE geometry without inliers), so the database never holds matches into
//!   keypoints that are no longer there. This is what switching strategy does.
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector2};
use rayon::prelude::*;

use super::{PairCorrespondences, TrackedMatches};
use crate::colmap::database::{
    image_ids_to_pair_id, Database, DatabaseError, Keypoints, Mat3, RelativePose, TwoViewConfig,
    TwoViewGeometry, WriteReport,
};
use crate::colmap::CameraModel;
use crate::geometry::two_view::{
    estimate_essential_ransac, estimate_fundamental_ransac, pose_from_essential, EpipolarDistance,
    RansacOptions, TwoViewError,
};

/// Options of the geometric verification.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyOptions {
    /// Inlier threshold in pixels (the paper's 1.0).
    pub max_error_px: f64,
    /// RANSAC confidence for the adaptive number of samples.
    pub confidence: f64,
    /// Cap on RANSAC samples per pair.
    pub max_iterations: usize,
    /// Verify with the essential matrix and the database cameras' intrinsics.
    pub calibrated: bool,
    /// Seed of the samplers (each pair's is `seed ^ pair_id`).
    pub seed: u64,
}

impl Default for VerifyOptions {
    fn default() -> Self {
        Self {
            max_error_px: 1.0,
            confidence: 0.9999,
            max_iterations: 10_000,
            calibrated: false,
            seed: 0,
        }
    }
}

/// The verification of one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairVerification {
    pub image_id1: u32,
    pub image_id2: u32,
    /// Matches of the pair in the match store, before the strategy.
    pub input_matches: usize,
    /// Matches after the strategy (written to `matches`).
    pub matches: usize,
    /// The geometry written to `two_view_geometries`.
    pub geometry: TwoViewGeometry,
    /// Sum over the inliers of the mean of both point-to-epipolar-line distances to
    /// the pair's estimated F (pixels); `None` without an F.
    pub epipolar_error_sum_px: Option<f64>,
}

impl PairVerification {
    pub fn num_inliers(&self) -> usize {
        self.geometry.inlier_matches.len()
    }
}

/// What [`write_tracked`] did.
#[derive(Debug, Clone)]
pub struct WriteSummary {
    /// Per pair, in `(image_id1, image_id2)` order.
    pub verifications: Vec<PairVerification>,
    /// Images whose keypoints were written.
    pub images: usize,
    pub keypoints: usize,
    /// Pairs not in the input that were cleared because their keypoints changed.
    pub cleared_pairs: Vec<(u32, u32)>,
    pub report: WriteReport,
}

/// Errors of [`write_tracked`]; each names the database and the image or pair.
#[derive(Debug, thiserror::Error)]
pub enum WriterError {
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error("{}: image {image_id} is not in the images table (tiepoint writes keypoints only for images the database has)", path.display())]
    UnknownImage { path: PathBuf, image_id: u32 },
    #[error("{}: image {image_id}'s camera {camera_id} is {camera:?} px but its matches were made on a {matches:?} px image", path.display())]
    SizeMismatch {
        path: PathBuf,
        image_id: u32,
        camera_id: u32,
        camera: [u64; 2],
        matches: [u32; 2],
    },
    #[error("{}: camera {camera_id} of image {image_id}: {reason}", path.display())]
    Camera {
        path: PathBuf,
        image_id: u32,
        camera_id: u32,
        reason: String,
    },
    #[error("pair ({}, {}): match {index} references keypoint {keypoint} of image {image_id}, which has {count}", pair.0, pair.1)]
    BadIndex {
        pair: (u32, u32),
        index: usize,
        image_id: u32,
        keypoint: u32,
        count: usize,
    },
    #[error("pair ({}, {}): {source}", pair.0, pair.1)]
    TwoView {
        pair: (u32, u32),
        source: TwoViewError,
    },
    #[error("{}: rows exist and would be replaced (pass --overwrite): {}", path.display(), existing.join("; "))]
    Exists {
        path: PathBuf,
        existing: Vec<String>,
    },
}

struct Intrinsics {
    camera_id: u32,
    model: CameraModel,
    params: Vec<f64>,
    mean_focal: f64,
}

/// Verifies every pair and writes the result into `db` (see the module docs).
pub fn write_tracked(
    db: &mut Database,
    tracked: &TrackedMatches,
    options: &VerifyOptions,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    write_pairs(db, tracked, Some(options), overwrite)
}

/// Writes keypoints and raw matches only, for a verification that runs elsewhere
/// (`colmap matches_importer`, which leaves pairs that already have a geometry
/// alone): in the same transaction, the `two_view_geometries` rows of the pairs
/// written are removed (with `overwrite`; without it an existing row fails the write
/// like any other). The summary has no verifications.
pub fn write_raw_matches(
    db: &mut Database,
    tracked: &TrackedMatches,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    write_pairs(db, tracked, None, overwrite)
}

fn write_pairs(
    db: &mut Database,
    tracked: &TrackedMatches,
    verify: Option<&VerifyOptions>,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    let calibrated = verify.is_some_and(|o| o.calibrated);
    let path = db.path().to_path_buf();
    check_indices(tracked)?;
    // Images and cameras: read only, checked against the matches' image sizes.
    let mut intrinsics: BTreeMap<u32, Intrinsics> = BTreeMap::new();
    for (&image_id, size) in &tracked.image_sizes {
        let image = db
            .image(image_id)?
            .ok_or_else(|| WriterError::UnknownImage {
                path: path.clone(),
                image_id,
            })?;
        let camera = db
            .camera(image.camera_id)?
            .ok_or_else(|| WriterError::Camera {
                path: path.clone(),
                image_id,
                camera_id: image.camera_id,
                reason: "no such camera".into(),
            })?;
        if [camera.width, camera.height] != [u64::from(size[0]), u64::from(size[1])] {
            return Err(WriterError::SizeMismatch {
                path: path.clone(),
                image_id,
                camera_id: camera.camera_id,
                camera: [camera.width, camera.height],
                matches: *size,
            });
        }
        if calibrated {
            let mean_focal = camera
                .model
                .mean_focal_length(&camera.params)
                .map_err(|e| WriterError::Camera {
                    path: path.clone(),
                    image_id,
                    camera_id: camera.camera_id,
                    reason: e.to_string(),
                })?;
            intrinsics.insert(
                image_id,
                Intrinsics {
                    camera_id: camera.camera_id,
                    model: camera.model,
                    params: camera.params,
                    mean_focal,
                },
            );
        }
    }

    let verifications: Vec<PairVerification> = match verify {
        Some(options) => tracked
            .pairs
            .par_iter()
            .map(|p| verify_pair(&path, tracked, p, options, &intrinsics))
            .collect::<Result<_, _>>()?,
        None => Vec::new(),
    };

    // Existing pairs that reference keypoints about to change but are not rewritten.
    let rewritten: BTreeSet<u32> = tracked.keypoints.keys().copied().collect();
    let written: BTreeSet<(u32, u32)> = tracked
        .pairs
        .iter()
        .map(|p| (p.image_id1, p.image_id2))
        .collect();
    let mut stale: BTreeSet<(u32, u32)> = BTreeSet::new();
    if overwrite {
        let existing = db.all_matches()?.into_iter().map(|(pair, _)| pair).chain(
            db.all_two_view_geometries()?
                .into_iter()
                .map(|(pair, _)| pair),
        );
        for (a, b) in existing {
            let touches = rewritten.contains(&a) || rewritten.contains(&b);
            if touches && !written.contains(&(a, b)) {
                stale.insert((a, b));
            }
        }
    }

    let mut writer = db.writer(overwrite)?;
    let mut keypoints = 0;
    for (&image_id, kps) in &tracked.keypoints {
        writer.write_keypoints(image_id, &Keypoints::from_xy(kps))?;
        keypoints += kps.len();
    }
    for (p, v) in tracked.pairs.iter().zip(&verifications) {
        writer.write_matches(p.image_id1, p.image_id2, &p.matches)?;
        writer.write_two_view_geometry(p.image_id1, p.image_id2, &v.geometry)?;
    }
    let mut existing_geometries = Vec::new();
    if verify.is_none() {
        for p in &tracked.pairs {
            writer.write_matches(p.image_id1, p.image_id2, &p.matches)?;
            let pair_id = image_ids_to_pair_id(p.image_id1, p.image_id2) as i64;
            let db = writer.database();
            let sql = if overwrite {
                "DELETE FROM two_view_geometries WHERE pair_id = ?1"
            } else {
                "SELECT 1 FROM two_view_geometries WHERE pair_id = ?1"
            };
            let mut stmt = db
                .conn()
                .prepare_cached(sql)
                .map_err(|e| db.ctx().err("clearing two_view_geometries", e))?;
            let found = if overwrite {
                stmt.execute([pair_id])
                    .map_err(|e| db.ctx().err("clearing two_view_geometries", e))?
                    > 0
            } else {
                stmt.exists([pair_id])
                    .map_err(|e| db.ctx().err("reading two_view_geometries", e))?
            };
            if found && !overwrite {
                existing_geometries.push(format!(
                    "two-view geometry of images {} and {} exists",
                    p.image_id1, p.image_id2
                ));
            }
        }
    }
    for &(a, b) in &stale {
        writer.write_matches(a, b, &[])?;
        writer.write_two_view_geometry(
            a,
            b,
            &TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, Vec::new()),
        )?;
    }
    if !writer.report().skipped.is_empty() || !existing_geometries.is_empty() {
        let mut existing = writer.report().skipped.clone();
        existing.extend(existing_geometries);
        drop(writer); // rolls back
        return Err(WriterError::Exists { path, existing });
    }
    let report = writer.commit()?;
    Ok(WriteSummary {
        verifications,
        images: tracked.keypoints.len(),
        keypoints,
        cleared_pairs: stale.into_iter().collect(),
        report,
    })
}

fn check_indices(tracked: &TrackedMatches) -> Result<(), WriterError> {
    for p in &tracked.pairs {
        for (side, image_id) in [(0, p.image_id1), (1, p.image_id2)] {
            let count = tracked.keypoints.get(&image_id).map_or(0, Vec::len);
            if let Some((index, m)) = p
                .matches
                .iter()
                .enumerate()
                .find(|(_, m)| m[side] as usize >= count)
            {
                return Err(WriterError::BadIndex {
                    pair: (p.image_id1, p.image_id2),
                    index,
                    image_id,
                    keypoint: m[side],
                    count,
                });
            }
        }
    }
    Ok(())
}

/// `m` as a row-major [`Mat3`], the layout of the database's matrix blobs.
pub(crate) fn flat(m: &Matrix3<f64>) -> Mat3 {
    [
        m[(0, 0)],
        m[(0, 1)],
        m[(0, 2)],
        m[(1, 0)],
        m[(1, 1)],
        m[(1, 2)],
        m[(2, 0)],
        m[(2, 1)],
        m[(2, 2)],
    ]
}

/// Mean of the two point-to-epipolar-line distances (pixels) of `x1 ↔ x2` to `F`.
pub fn epipolar_error_px(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let h1 = nalgebra::Vector3::new(x1.x, x1.y, 1.0);
    let h2 = nalgebra::Vector3::new(x2.x, x2.y, 1.0);
    let l2 = f * h1; // line in image 2
    let l1 = f.transpose() * h2; // line in image 1
    let c = h2.dot(&l2).abs();
    let d2 = c / (l2.x * l2.x + l2.y * l2.y).sqrt();
    let d1 = c / (l1.x * l1.x + l1.y * l1.y).sqrt();
    0.5 * (d1 + d2)
}

fn verify_pair(
    path: &Path,
    tracked: &TrackedMatches,
    p: &PairCorrespondences,
    options: &VerifyOptions,
    intrinsics: &BTreeMap<u32, Intrinsics>,
) -> Result<PairVerification, WriterError> {
    let pair = (p.image_id1, p.image_id2);
    let k1 = &tracked.keypoints[&p.image_id1];
    let k2 = &tracked.keypoints[&p.image_id2];
    let px = |kps: &[[f32; 2]], i: u32| {
        let q = kps[i as usize];
        Vector2::new(f64::from(q[0]), f64::from(q[1]))
    };
    let x1: Vec<Vector2<f64>> = p.matches.iter().map(|m| px(k1, m[0])).collect();
    let x2: Vec<Vector2<f64>> = p.matches.iter().map(|m| px(k2, m[1])).collect();
    let ransac = RansacOptions {
        max_error: options.max_error_px,
        confidence: options.confidence,
        max_iterations: options.max_iterations,
        seed: options.seed ^ image_ids_to_pair_id(p.image_id1, p.image_id2),
    };
    let two_view = |source| WriterError::TwoView { pair, source };
    let f_estimate = estimate_fundamental_ransac(&x1, &x2, &ransac, EpipolarDistance::Sampson)
        .map_err(two_view)?;

    let mut geometry = TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, Vec::new());
    let mut f_of_inliers: Option<Matrix3<f64>> = None;
    let select = |mask: &[bool]| -> Vec<[u32; 2]> {
        p.matches
            .iter()
            .zip(mask)
            .filter(|(_, &inlier)| inlier)
            .map(|(m, _)| *m)
            .collect()
    };

    let mut calibrated_done = false;
    if options.calibrated {
        let camera = |image_id: u32| {
            intrinsics
                .get(&image_id)
                .ok_or_else(|| WriterError::Camera {
                    path: path.to_path_buf(),
                    image_id,
                    camera_id: 0,
                    reason: "no intrinsics were read for this image".into(),
                })
        };
        let (c1, c2) = (camera(p.image_id1)?, camera(p.image_id2)?);
        let unproject = |c: &Intrinsics, x: &[Vector2<f64>], image_id: u32| {
            x.iter()
                .map(|q| {
                    c.model
                        .cam_from_img(&c.params, [q.x, q.y])
                        .map(|n| Vector2::new(n[0], n[1]))
                        .map_err(|e| WriterError::Camera {
                            path: path.to_path_buf(),
                            image_id,
                            camera_id: c.camera_id,
                            reason: e.to_string(),
                        })
                })
                .collect::<Result<Vec<_>, _>>()
        };
        let n1 = unproject(c1, &x1, p.image_id1)?;
        let n2 = unproject(c2, &x2, p.image_id2)?;
        let mean_focal = 0.5 * (c1.mean_focal + c2.mean_focal);
        let e_options = RansacOptions {
            max_error: options.max_error_px / mean_focal,
            ..ransac
        };
        if let Some(e) = estimate_essential_ransac(&n1, &n2, &e_options).map_err(two_view)? {
            let pose = pose_from_essential(&e.matrix, &n1, &n2, Some(&e.inlier_mask));
            geometry = TwoViewGeometry {
                config: TwoViewConfig::Calibrated,
                inlier_matches: select(&e.inlier_mask),
                f: f_estimate.as_ref().map(|f| flat(&f.matrix)),
                e: Some(flat(&e.matrix)),
                h: None,
                cam2_from_cam1: pose.map(|pose| {
                    let q = pose.cam2_from_cam1.rotation;
                    let t = pose.cam2_from_cam1.translation;
                    RelativePose {
                        qvec: [q.w, q.i, q.j, q.k],
                        tvec: [t.x, t.y, t.z],
                    }
                }),
            };
            f_of_inliers = f_estimate.as_ref().map(|f| f.matrix);
            calibrated_done = true;
        }
    }
    if !calibrated_done {
        if let Some(f) = &f_estimate {
            geometry = TwoViewGeometry {
                config: TwoViewConfig::Uncalibrated,
                inlier_matches: select(&f.inlier_mask),
                f: Some(flat(&f.matrix)),
                e: None,
                h: None,
                cam2_from_cam1: None,
            };
            f_of_inliers = Some(f.matrix);
        }
    }
    let epipolar_error_sum_px = f_of_inliers.map(|f| {
        geometry
            .inlier_matches
            .iter()
            .map(|m| epipolar_error_px(&f, &px(k1, m[0]), &px(k2, m[1])))
            .sum()
    });
    Ok(PairVerification {
        image_id1: p.image_id1,
        image_id2: p.image_id2,
        input_matches: p.input_matches,
        matches: p.matches.len(),
        geometry,
        epipolar_error_sum_px,
    })
}
