//! `tiepoint eval pairs|model|cloud`: the paper's metrics against ground truth
//! (definitions in `eval::pair_pose`, `eval::model`, `eval::cloud`; the reports in
//! `eval::output`).
//!
//! The database is opened read-only: evaluation never changes it. Images of the
//! database or model without a GT camera are named on stderr and skipped (exit 1).
use std::path::{Path, PathBuf};

use anyhow::Context;

use super::{Format, Outcome};
use crate::colmap::database::Database;
use crate::colmap::model::ply::read_ply;
use crate::colmap::model::read_model;
use crate::eval::cloud::cloud_to_cloud;
use crate::eval::database_pairs::{evaluate_database_pairs, images_with_gt};
use crate::eval::gt::{read_ground_truth, GroundTruth};
use crate::eval::model::{align_to_ground_truth, evaluate_model};
use crate::eval::output::{
    cloud_json, cloud_text, model_json, model_text, pairs_json, pairs_text, PairsInput,
};
use crate::eval::points::model_points;

/// Metrics against ground truth.
#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    #[command(subcommand)]
    pub command: EvalCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum EvalCommand {
    /// Relative-pose AUC@5/10/20° and matching accuracy of every image pair with GT
    /// cameras, from a COLMAP database.
    Pairs(PairsArgs),
    /// A sparse model against GT cameras after a similarity alignment.
    Model(ModelArgs),
    /// Cloud-to-cloud distance of a model's 3D points to a reference PLY cloud.
    Cloud(CloudArgs),
}

const GT_HELP: &str = "Ground truth: a folder of Strecha <image name>.camera files, a \
Middlebury *_par.txt file, or a COLMAP model folder (images matched by name)";

/// Pair pose AUC (LoFTR protocol) and matching accuracy.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Protocol: per pair, the correspondences (two_view_geometries inliers; matches with
--raw) in COLMAP pixels are normalised with the GT calibrations; essential matrix by
five-point RANSAC (Sampson threshold 0.5 px / mean focal, confidence 0.99999, at most
1000 samples), cheirality; error = max(rotation, sign-free translation direction);
fewer than 5 correspondences or no pose = 180°. Correct correspondence: squared
symmetric epipolar distance (normalised) with the GT essential matrix < 5e-4.

JSON keys (one object, stable):
  database_path, gt_path, gt_format ('strecha'|'middlebury'|'colmap'),
  correspondences ('inliers'|'raw'), skipped_images (names without GT),
  summary: num_pairs, matching_pairs (pairs with >= 1 correspondence), auc_5, auc_10,
    auc_20, matching_accuracy (correct / all correspondences, null if none),
    mean_pair_precision (mean of per-pair fractions, null if none),
    num_correspondences, initial_matches (matches rows), inliers (two_view_geometries
    rows), inliers_per_pair, inliers_per_matching_pair, failed_pairs, wrong_pairs
    (pairs whose median_epipolar_px is over 4 px: matched on the wrong structure)
  pairs: [{image1, image2, num_correspondences, num_correct, num_ransac_inliers,
    rotation_error_deg, translation_error_deg (null when failed), pose_error_deg,
    median_epipolar_px (median over the correspondences of the mean distance, in
    pixels, of each keypoint to the other's GT epipolar line; null if none),
    initial_matches, inliers}]
Exit codes: 0 done; 1 done, some database images had no GT (named on stderr); 2 failed.")]
pub struct PairsArgs {
    /// COLMAP database (opened read-only).
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    #[arg(long = "gt_path", visible_alias = "gt-path", help = GT_HELP)]
    pub gt_path: PathBuf,
    /// Evaluate the raw `matches` instead of the verified `two_view_geometries`.
    #[arg(long)]
    pub raw: bool,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

/// A model against GT cameras.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Camera centres aligned to GT by the least-squares similarity (Umeyama); position
error in GT units, rotation error in degrees.

JSON keys (one object, stable):
  input_path, gt_path, gt_format, gt_images, matched_images,
  unregistered (GT images not in the model), without_gt (model images without GT),
  position_error {mean, median, max}, rotation_error_deg {mean, median, max},
  gt_from_model {scale, rotation (3x3 rows), translation},
  statistics (the keys of `tiepoint model_stats --format json`),
  images: [{name, position_error, rotation_error_deg}]
Exit codes: 0 done; 1 done, some model images had no GT (named on stderr); 2 failed.")]
pub struct ModelArgs {
    /// Sparse model folder (BIN or TXT).
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    #[arg(long = "gt_path", visible_alias = "gt-path", help = GT_HELP)]
    pub gt_path: PathBuf,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

/// Cloud-to-cloud distance.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
For each 3D point of the model, the distance to its nearest neighbour in the reference
cloud (kd-tree, exact). Both clouds must be in one frame: with --gt_path the model's
points are first mapped by the camera-centre similarity gt_from_model.

JSON keys (one object, stable):
  input_path, reference_path, aligned (bool), num_points, num_reference_points,
  mean, std (population), median, max
Exit codes: 0 done; 2 failed.")]
pub struct CloudArgs {
    /// Sparse model folder (BIN or TXT).
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Reference point cloud (PLY, ascii or binary little-endian).
    #[arg(long = "reference_path", visible_alias = "reference-path")]
    pub reference_path: PathBuf,
    /// Align the model to this ground truth first (same forms as `eval model`).
    #[arg(long = "gt_path", visible_alias = "gt-path")]
    pub gt_path: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

pub fn run(args: EvalArgs) -> anyhow::Result<Outcome> {
    match args.command {
        EvalCommand::Pairs(a) => run_pairs(a),
        EvalCommand::Model(a) => run_model(a),
        EvalCommand::Cloud(a) => run_cloud(a),
    }
}

fn load_gt(path: &Path) -> anyhow::Result<GroundTruth> {
    read_ground_truth(path).with_context(|| format!("reading ground truth {}", path.display()))
}

fn run_pairs(args: PairsArgs) -> anyhow::Result<Outcome> {
    let gt = load_gt(&args.gt_path)?;
    let db = Database::open_read_only(&args.database_path)?;
    let images = images_with_gt(&db, &gt)?;
    for image in &images.without_gt {
        eprintln!(
            "skipped: image {} (id {}) has no GT camera",
            image.name, image.image_id
        );
    }
    let skipped: Vec<String> = images.without_gt.iter().map(|i| i.name.clone()).collect();
    let report = evaluate_database_pairs(&db, &gt, &images.with_gt, args.raw)?;
    let input = PairsInput {
        database_path: &args.database_path,
        gt_path: &args.gt_path,
        gt: &gt,
        raw: args.raw,
        num_images_with_gt: images.with_gt.len(),
        skipped: &skipped,
    };
    match args.format {
        Format::Json => println!("{}", pairs_json(&report, &input)),
        Format::Text => print!("{}", pairs_text(&report, &input)),
    }
    Ok(Outcome::partial_if(!skipped.is_empty()))
}

fn run_model(args: ModelArgs) -> anyhow::Result<Outcome> {
    let (input, gt_path) = (args.input_path.display(), args.gt_path.display());
    let gt = load_gt(&args.gt_path)?;
    let model =
        read_model(&args.input_path).with_context(|| format!("reading the model in {input}"))?;
    let report = evaluate_model(&model, &gt)
        .with_context(|| format!("evaluating {input} against {gt_path}"))?;
    for name in &report.without_gt {
        eprintln!("skipped: model image {name} has no GT camera");
    }
    match args.format {
        Format::Json => println!(
            "{}",
            model_json(&report, &args.input_path, &args.gt_path, &gt)?
        ),
        Format::Text => print!("{}", model_text(&report)),
    }
    Ok(Outcome::partial_if(!report.without_gt.is_empty()))
}

fn run_cloud(args: CloudArgs) -> anyhow::Result<Outcome> {
    let (input, reference_path) = (args.input_path.display(), args.reference_path.display());
    let model =
        read_model(&args.input_path).with_context(|| format!("reading the model in {input}"))?;
    let reference = read_ply(&args.reference_path)
        .with_context(|| format!("reading the reference cloud {reference_path}"))?;
    let gt_from_model = match &args.gt_path {
        Some(gt_path) => Some(
            align_to_ground_truth(&model, &load_gt(gt_path)?)
                .with_context(|| format!("aligning {input} to {}", gt_path.display()))?,
        ),
        None => None,
    };
    let points = model_points(&model, gt_from_model.as_ref());
    let d = cloud_to_cloud(&points, &reference.points)
        .with_context(|| format!("distances from {input} to {reference_path}"))?;
    let aligned = args.gt_path.is_some();
    match args.format {
        Format::Json => println!(
            "{}",
            cloud_json(&d, &args.input_path, &args.reference_path, aligned)?
        ),
        Format::Text => print!("{}", cloud_text(&d, aligned)),
    }
    Ok(Outcome::Done)
}
