//! A sparse model against ground-truth cameras.
//!
//! Decided (docs/conventions.md, "Metrics"):
//! - Images are matched to the ground truth by name; a model image without GT is
//!   listed and left out of the accuracy figures.
//! - The model's camera centres are aligned to the GT centres by the least-squares
//!   similarity `gt_from_model` (Umeyama); position error = |aligned centre − GT centre|
//!   in GT units; rotation error = angle between the aligned `cam_from_world` rotation
//!   (`R_cam_from_model · R_alignment^T`) and the GT one, degrees. Mean, median (mean of
//!   the two middle values for an even count) and max over the matched images.
//! - Registered images, 3D points, mean track length and mean reprojection error are
//!   [`ModelStats`], exactly what `tiepoint model_stats` reports (the stored per-point
//!   errors' mean as `colmap model_analyzer` computes it, and the recomputed one).
use nalgebra::Vector3;

use super::gt::GroundTruth;
use crate::colmap::stats::ModelStats;
use crate::colmap::Reconstruction;
use crate::geometry::rigid3::rotation_angle_between_deg;
use crate::geometry::similarity::{umeyama, SimilarityError};
use crate::geometry::Sim3;

#[derive(Debug, thiserror::Error)]
pub enum ModelEvalError {
    #[error(
        "model has {matched} images named as in the ground truth; the alignment needs at least 3"
    )]
    TooFewMatched { matched: usize },
    #[error("aligning the model's camera centres to the ground truth")]
    Alignment(#[from] SimilarityError),
}

/// Mean, median and max of a set of errors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub mean: f64,
    pub median: f64,
    pub max: f64,
}

impl ErrorStats {
    /// `None` for an empty set.
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 {
            sorted[n / 2]
        } else {
            0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
        };
        Some(Self {
            mean: sorted.iter().sum::<f64>() / n as f64,
            median,
            max: sorted[n - 1],
        })
    }
}

/// Errors of one image after the alignment.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ImageError {
    pub name: String,
    /// GT units.
    pub position_error: f64,
    pub rotation_error_deg: f64,
}

/// The similarity `gt_from_model` as reported.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AlignmentReport {
    pub scale: f64,
    /// Row-major 3x3.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

/// The model against the ground truth.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ModelEvalReport {
    pub gt_images: usize,
    /// What `tiepoint model_stats` reports of the model.
    pub statistics: ModelStats,
    /// Model images found in the ground truth (the ones evaluated).
    pub matched_images: usize,
    /// GT images the model did not register.
    pub unregistered: Vec<String>,
    /// Model images with no GT camera.
    pub without_gt: Vec<String>,
    pub position_error: ErrorStats,
    pub rotation_error_deg: ErrorStats,
    pub gt_from_model: AlignmentReport,
    pub images: Vec<ImageError>,
}

/// The similarity `gt_from_model` aligning the centres of the images both share.
pub fn align_to_ground_truth(
    model: &Reconstruction,
    gt: &GroundTruth,
) -> Result<Sim3, ModelEvalError> {
    let (model_centres, gt_centres) = matched_centres(model, gt);
    if model_centres.len() < 3 {
        return Err(ModelEvalError::TooFewMatched {
            matched: model_centres.len(),
        });
    }
    Ok(umeyama(&model_centres, &gt_centres)?)
}

fn matched_centres(
    model: &Reconstruction,
    gt: &GroundTruth,
) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
    model
        .images
        .values()
        .filter_map(|image| {
            let gt_camera = gt.cameras.get(&image.name)?;
            let pose = image.cam_from_world();
            Some((pose.camera_center_in_world(), gt_camera.center_in_world()))
        })
        .unzip()
}

/// Evaluates a model against ground truth (see the module docs).
pub fn evaluate_model(
    model: &Reconstruction,
    gt: &GroundTruth,
) -> Result<ModelEvalReport, ModelEvalError> {
    let alignment = align_to_ground_truth(model, gt)?;
    let mut images = Vec::new();
    let mut without_gt = Vec::new();
    for image in model.images.values() {
        let Some(gt_camera) = gt.cameras.get(&image.name) else {
            without_gt.push(image.name.clone());
            continue;
        };
        let cam_from_model = image.cam_from_world();
        let centre_in_gt = alignment.transform_point(&cam_from_model.camera_center_in_world());
        let position_error = (centre_in_gt - gt_camera.center_in_world()).norm();
        let rotation_in_gt = cam_from_model.rotation_matrix() * alignment.rotation.transpose();
        let rotation_error_deg = rotation_angle_between_deg(
            &rotation_in_gt,
            &gt_camera.cam_from_world.rotation_matrix(),
        );
        images.push(ImageError {
            name: image.name.clone(),
            position_error,
            rotation_error_deg,
        });
    }
    let registered: std::collections::BTreeSet<&str> =
        model.images.values().map(|i| i.name.as_str()).collect();
    let unregistered = gt
        .cameras
        .keys()
        .filter(|name| !registered.contains(name.as_str()))
        .cloned()
        .collect();
    let positions: Vec<f64> = images.iter().map(|i| i.position_error).collect();
    let rotations: Vec<f64> = images.iter().map(|i| i.rotation_error_deg).collect();
    let (Some(position_error), Some(rotation_error_deg)) =
        (ErrorStats::of(&positions), ErrorStats::of(&rotations))
    else {
        return Err(ModelEvalError::TooFewMatched { matched: 0 });
    };
    let r = alignment.rotation;
    Ok(ModelEvalReport {
        gt_images: gt.cameras.len(),
        statistics: ModelStats::compute(model),
        matched_images: images.len(),
        unregistered,
        without_gt,
        position_error,
        rotation_error_deg,
        gt_from_model: AlignmentReport {
            scale: alignment.scale,
            rotation: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
            translation: [
                alignment.translation.x,
                alignment.translation.y,
                alignment.translation.z,
            ],
        },
        images,
    })
}
