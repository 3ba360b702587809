//! A demo model against the rendered scene's ground truth: the model report after a
//! similarity alignment of the camera centres, and the aligned points' distance to the
//! ground-truth surface.
use std::path::{Path, PathBuf};

use super::workflow::Workspace;
use super::DemoError;
use crate::colmap::model::ply::read_ply;
use crate::colmap::model::read_model;
use crate::colmap::Reconstruction;
use crate::eval::cloud::{cloud_to_cloud, CloudDistance};
use crate::eval::gt::{read_ground_truth, GroundTruth};
use crate::eval::model::{align_to_ground_truth, evaluate_model, ModelEvalReport};
use crate::eval::points::model_points;
use crate::geometry::similarity::Sim3;
use crate::synthetic::render::RenderScene;

/// The rendered scene's ground truth: the cameras and the surface points.
#[derive(Debug)]
pub struct Truth {
    pub gt: GroundTruth,
    pub surface: Vec<[f64; 3]>,
}

impl Truth {
    /// Reads `WS/scene/gt` and `WS/scene/gt_surface.ply`.
    pub fn read(ws: &Workspace) -> Result<Self, DemoError> {
        let gt = read_ground_truth(&ws.gt).map_err(|source| DemoError::ReadGroundTruth {
            path: ws.gt.clone(),
            source,
        })?;
        let surface = read_ply(&ws.surface).map_err(|source| DemoError::ReadModel {
            path: ws.surface.clone(),
            source,
        })?;
        Ok(Truth {
            gt,
            surface: surface.points,
        })
    }
}

/// One evaluated model.
#[derive(Debug)]
pub struct Evaluated {
    /// Folder of the model.
    pub path: PathBuf,
    pub model: Reconstruction,
    pub report: ModelEvalReport,
    pub cloud: Option<CloudDistance>,
    pub gt_from_model: Sim3,
}

/// Reads the model in `dir` and evaluates it against `truth`.
pub fn evaluate(dir: &Path, truth: &Truth) -> Result<Evaluated, DemoError> {
    let model = read_model(dir).map_err(|source| DemoError::ReadModel {
        path: dir.to_path_buf(),
        source,
    })?;
    evaluate_read(dir, model, truth)
}

/// Evaluates `model`, already read from `dir`, against `truth`.
pub fn evaluate_read(
    dir: &Path,
    model: Reconstruction,
    truth: &Truth,
) -> Result<Evaluated, DemoError> {
    let report = evaluate_model(&model, &truth.gt).map_err(|source| DemoError::Evaluate {
        path: dir.to_path_buf(),
        source,
    })?;
    let gt_from_model = align_to_ground_truth(&model, &truth.gt).map_err(DemoError::Align)?;
    let points = model_points(&model, Some(&gt_from_model));
    let cloud = cloud_to_cloud(&points, &truth.surface).ok();
    Ok(Evaluated {
        path: dir.to_path_buf(),
        model,
        report,
        cloud,
        gt_from_model,
    })
}

/// Registered aerial and ground images of an evaluated model.
pub fn registered_split(e: &Evaluated, scene: &RenderScene) -> (usize, usize) {
    let names: Vec<&str> = e.model.images.values().map(|i| i.name.as_str()).collect();
    let aerial = scene
        .cameras
        .iter()
        .filter(|c| c.aerial && names.contains(&c.name.as_str()))
        .count();
    let ground = scene
        .cameras
        .iter()
        .filter(|c| !c.aerial && names.contains(&c.name.as_str()))
        .count();
    (aerial, ground)
}
