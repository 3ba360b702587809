//! Writing a synthetic scene into a COLMAP database, as a perfect matcher would.
//!
//! Decisions:
//! - Rows written: every camera (with its exact parameters), every image (name,
//!   camera, no priors), every image's keypoints (two float32 columns, COLMAP pixels,
//!   first pixel centre at (0.5, 0.5): the scene's keypoints are already in that
//!   convention, rounded to f32 here), and per corresponding pair the raw matches and a
//!   two-view geometry whose inliers are the same matches, with the exact `E`, `F` and
//!   `cam2_from_cam1` of [`Scene::pair_geometry`]. No descriptors: COLMAP's mapper reads
//!   only `two_view_geometries`. `H` is left unset (zeros on 3.x schemas, as COLMAP
//!   writes for what it did not estimate): a scene of several planes has no homography.
//! - Ids in the database are the scene's ids, so the ground truth model and the
//!   database agree image for image and keypoint for keypoint.
//! - One transaction; any row that already exists makes the whole write fail (and roll
//!   back): a scene written over other data would not be its own ground truth.
use crate::colmap::database::{
    CameraRecord, Database, DatabaseError, ImageRecord, Keypoints, RelativePose, TwoViewConfig,
    TwoViewGeometry,
};

use super::Scene;

/// What can go wrong writing a scene into a database.
#[derive(Debug, thiserror::Error)]
pub enum SceneDatabaseError {
    #[error(transparent)]
    Database(#[from] DatabaseError),
    /// Rows of the scene existed already; nothing was written.
    #[error("database {} already holds rows the synthetic scene would write ({}); nothing was written", .path.display(), .existing.join("; "))]
    NotEmpty {
        path: std::path::PathBuf,
        existing: Vec<String>,
    },
    #[error("synthetic scene: {0}")]
    Scene(#[from] super::SyntheticError),
}

/// How the scene's rows are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneDatabaseOptions {
    /// Configuration stored with each two-view geometry: [`TwoViewConfig::Calibrated`]
    /// (COLMAP's choice when both cameras have a prior focal length) or
    /// [`TwoViewConfig::Uncalibrated`].
    pub config: TwoViewConfig,
    /// `cameras.prior_focal_length`: whether the mapper may trust the focal lengths.
    pub prior_focal_length: bool,
    /// Also write the correspondences into `matches` (raw matches), as a matcher does.
    pub write_raw_matches: bool,
}

impl Default for SceneDatabaseOptions {
    fn default() -> Self {
        Self {
            config: TwoViewConfig::Calibrated,
            prior_focal_length: true,
            write_raw_matches: true,
        }
    }
}

/// Counts of what [`write_scene_database`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SceneDatabaseSummary {
    pub cameras: usize,
    pub images: usize,
    pub keypoints: usize,
    pub pairs: usize,
    pub matches: usize,
}

/// Writes `scene` into `db` in one transaction (see the module docs).
pub fn write_scene_database(
    scene: &Scene,
    db: &mut Database,
    options: &SceneDatabaseOptions,
) -> Result<SceneDatabaseSummary, SceneDatabaseError> {
    let rec = &scene.reconstruction;
    let path = db.path().to_path_buf();
    // Geometries first: an unknown image is the scene's error, before any write.
    let mut geometries = Vec::with_capacity(scene.correspondences.len());
    for (&(id1, id2), matches) in &scene.correspondences {
        let g = scene.pair_geometry(id1, id2)?;
        let flat = |m: [[f64; 3]; 3]| {
            [
                m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
            ]
        };
        geometries.push((
            id1,
            id2,
            TwoViewGeometry {
                config: options.config,
                inlier_matches: matches.clone(),
                f: Some(flat(g.f)),
                e: Some(flat(g.e)),
                h: None,
                cam2_from_cam1: Some(RelativePose {
                    qvec: g.qvec,
                    tvec: g.tvec,
                }),
            },
        ));
    }

    let mut writer = db.writer(false)?;
    let mut summary = SceneDatabaseSummary {
        cameras: 0,
        images: 0,
        keypoints: 0,
        pairs: 0,
        matches: 0,
    };
    for camera in rec.cameras.values() {
        writer.write_camera(&CameraRecord {
            camera_id: camera.camera_id,
            model: camera.model,
            width: camera.width,
            height: camera.height,
            params: camera.params.clone(),
            prior_focal_length: options.prior_focal_length,
        })?;
        summary.cameras += 1;
    }
    for image in rec.images.values() {
        writer.write_image(&ImageRecord {
            image_id: image.image_id,
            name: image.name.clone(),
            camera_id: image.camera_id,
            priors: None,
        })?;
        let xy: Vec<[f32; 2]> = image
            .points2d
            .iter()
            .map(|p| [p.xy[0] as f32, p.xy[1] as f32])
            .collect();
        writer.write_keypoints(image.image_id, &Keypoints::from_xy(&xy))?;
        summary.images += 1;
        summary.keypoints += xy.len();
    }
    for (id1, id2, geometry) in &geometries {
        if options.write_raw_matches {
            writer.write_matches(*id1, *id2, &geometry.inlier_matches)?;
        }
        writer.write_two_view_geometry(*id1, *id2, geometry)?;
        summary.pairs += 1;
        summary.matches += geometry.inlier_matches.len();
    }
    if !writer.report().skipped.is_empty() {
        let existing = writer.report().skipped.clone();
        drop(writer); // rolls back
        return Err(SceneDatabaseError::NotEmpty { path, existing });
    }
    writer.commit()?;
    Ok(summary)
}
