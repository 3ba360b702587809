//! The one writer of every strategy: geometric verification per pair, then keypoints,
//! matches and two-view geometries into a COLMAP database.
//!
//! Decided:
//! - Verification is tiepoint's own ([`crate::geometry::verify`]): the fundamental
//!   matrix at 1.0 px (Sampson), or with `calibrated` the essential matrix on the
//!   database cameras' intrinsics. Pairs with fewer than 15 inliers are written too:
//!   the mapper ignores them itself.
//! - Pairs are verified in parallel; sampling is seeded per pair, so the result is
//!   the same whatever the thread count.
//! - With a view-graph check ([`crate::geometry::view_graph`]), it runs on every
//!   pair's verified matches before anything is written; a pair it drops keeps its
//!   raw matches and gets a DEGENERATE geometry without inliers, so the mapper
//!   ignores it and nothing is lost.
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

use rayon::prelude::*;

use super::{PairCorrespondences, TrackedMatches};
use crate::colmap::database::{
    image_ids_to_pair_id, Database, DatabaseError, Keypoints, TwoViewConfig, TwoViewGeometry,
    WriteReport, Writer,
};
use crate::geometry::two_view::TwoViewError;
pub use crate::geometry::verify::VerifyOptions;
use crate::geometry::verify::{self, CameraIntrinsics, PairInput, VerifyError};
use crate::geometry::view_graph::{
    check_view_graph, PairPoints, ViewGraphOptions, ViewGraphReport,
};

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
    /// The view-graph check, when it ran; the geometries in `verifications` are the
    /// ones written (a dropped pair's is DEGENERATE without inliers).
    pub view_graph: Option<ViewGraphReport>,
    pub report: WriteReport,
}

/// Errors of [`write_tracked`]; each names the database and the image or pair.
#[derive(Debug, thiserror::Error)]
pub enum WriterError {
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error("verification: {0}")]
    Options(#[from] crate::util::options::InvalidOption),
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

/// Verifies every pair and writes the result into `db` (see the module docs).
pub fn write_tracked(
    db: &mut Database,
    tracked: &TrackedMatches,
    options: &VerifyOptions,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    write_pairs(db, tracked, Some(options), None, overwrite)
}

/// [`write_tracked`] with the view-graph check of `view_graph` between verification
/// and writing (see the module docs).
pub fn write_tracked_checked(
    db: &mut Database,
    tracked: &TrackedMatches,
    options: &VerifyOptions,
    view_graph: &ViewGraphOptions,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    write_pairs(db, tracked, Some(options), Some(view_graph), overwrite)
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
    write_pairs(db, tracked, None, None, overwrite)
}

/// Runs the view-graph check on the verified matches of `verifications` and
/// replaces the geometry of every pair it drops by a DEGENERATE one without inliers.
fn check_and_drop(
    tracked: &TrackedMatches,
    verifications: &mut [PairVerification],
    options: &ViewGraphOptions,
) -> Result<ViewGraphReport, WriterError> {
    let points = |id: u32, k: u32| -> [f64; 2] {
        let p = tracked.keypoints[&id][k as usize];
        [f64::from(p[0]), f64::from(p[1])]
    };
    let pairs: Vec<PairPoints> = verifications
        .iter()
        .map(|v| PairPoints {
            image_id1: v.image_id1,
            image_id2: v.image_id2,
            points1: v
                .geometry
                .inlier_matches
                .iter()
                .map(|m| points(v.image_id1, m[0]))
                .collect(),
            points2: v
                .geometry
                .inlier_matches
                .iter()
                .map(|m| points(v.image_id2, m[1]))
                .collect(),
        })
        .collect();
    let report = check_view_graph(&pairs, &tracked.image_sizes, options)?;
    let dropped: BTreeSet<(u32, u32)> = report
        .dropped()
        .map(|p| (p.image_id1, p.image_id2))
        .collect();
    for v in verifications.iter_mut() {
        if dropped.contains(&(v.image_id1, v.image_id2)) {
            v.geometry = TwoViewGeometry::from_inliers(TwoViewConfig::Degenerate, Vec::new());
            v.epipolar_error_sum_px = None;
        }
    }
    Ok(report)
}

fn write_pairs(
    db: &mut Database,
    tracked: &TrackedMatches,
    verify: Option<&VerifyOptions>,
    view_graph: Option<&ViewGraphOptions>,
    overwrite: bool,
) -> Result<WriteSummary, WriterError> {
    if let Some(options) = verify {
        options.check()?;
    }
    if let Some(options) = view_graph {
        options.check()?;
    }
    let calibrated = verify.is_some_and(|o| o.calibrated);
    let path = db.path().to_path_buf();
    check_indices(tracked)?;
    let intrinsics = read_cameras(db, tracked, calibrated)?;
    let mut verifications: Vec<PairVerification> = match verify {
        Some(options) => tracked
            .pairs
            .par_iter()
            .map(|p| verify_pair(&path, tracked, p, options, &intrinsics))
            .collect::<Result<_, _>>()?,
        None => Vec::new(),
    };
    let view_graph = match (verify, view_graph) {
        (Some(_), Some(options)) => Some(check_and_drop(tracked, &mut verifications, options)?),
        _ => None,
    };

    let stale = if overwrite {
        stale_pairs(db, tracked)?
    } else {
        BTreeSet::new()
    };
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
    let existing_geometries = if verify.is_none() {
        clear_geometries(&mut writer, tracked, overwrite)?
    } else {
        Vec::new()
    };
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
        view_graph,
        report,
    })
}

/// The images and cameras of `tracked` (read only), checked against the matches'
/// image sizes; with `calibrated`, the intrinsics of every image.
fn read_cameras(
    db: &Database,
    tracked: &TrackedMatches,
    calibrated: bool,
) -> Result<BTreeMap<u32, CameraIntrinsics>, WriterError> {
    let path = db.path().to_path_buf();
    let mut intrinsics: BTreeMap<u32, CameraIntrinsics> = BTreeMap::new();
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
                CameraIntrinsics {
                    camera_id: camera.camera_id,
                    model: camera.model,
                    params: camera.params,
                    mean_focal,
                },
            );
        }
    }
    Ok(intrinsics)
}

/// Pairs already in the database (matches or geometry) that touch an image whose
/// keypoints are rewritten but are not themselves in the input.
fn stale_pairs(
    db: &Database,
    tracked: &TrackedMatches,
) -> Result<BTreeSet<(u32, u32)>, WriterError> {
    let rewritten: BTreeSet<u32> = tracked.keypoints.keys().copied().collect();
    let written: BTreeSet<(u32, u32)> = tracked
        .pairs
        .iter()
        .map(|p| (p.image_id1, p.image_id2))
        .collect();
    let mut stale: BTreeSet<(u32, u32)> = BTreeSet::new();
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
    Ok(stale)
}

/// For raw matches: writes each pair's matches and removes its geometry (with
/// `overwrite`) or names the geometries that exist (without).
fn clear_geometries(
    writer: &mut Writer<'_>,
    tracked: &TrackedMatches,
    overwrite: bool,
) -> Result<Vec<String>, WriterError> {
    let mut existing_geometries = Vec::new();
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
    Ok(existing_geometries)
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

fn verify_pair(
    path: &Path,
    tracked: &TrackedMatches,
    p: &PairCorrespondences,
    options: &VerifyOptions,
    intrinsics: &BTreeMap<u32, CameraIntrinsics>,
) -> Result<PairVerification, WriterError> {
    let input = PairInput {
        image_id1: p.image_id1,
        image_id2: p.image_id2,
        keypoints1: &tracked.keypoints[&p.image_id1],
        keypoints2: &tracked.keypoints[&p.image_id2],
        matches: &p.matches,
    };
    let verified = verify::verify_pair(&input, options, intrinsics).map_err(|e| match e {
        VerifyError::TwoView(source) => WriterError::TwoView {
            pair: (p.image_id1, p.image_id2),
            source,
        },
        VerifyError::NoIntrinsics { image_id } => WriterError::Camera {
            path: path.to_path_buf(),
            image_id,
            camera_id: 0,
            reason: "no intrinsics were read for this image".into(),
        },
        VerifyError::Unproject {
            image_id,
            camera_id,
            reason,
        } => WriterError::Camera {
            path: path.to_path_buf(),
            image_id,
            camera_id,
            reason,
        },
    })?;
    Ok(PairVerification {
        image_id1: p.image_id1,
        image_id2: p.image_id2,
        input_matches: p.input_matches,
        matches: p.matches.len(),
        geometry: verified.geometry,
        epipolar_error_sum_px: verified.epipolar_error_sum_px,
    })
}
