//! `tiepoint eval pairs|model|cloud`: the paper's metrics against ground truth
//! (definitions in `eval::pairs`, `eval::model`, `eval::cloud`).
//!
//! The database is opened read-only: evaluation never changes it. Images of the
//! database or model without a GT camera are named on stderr and skipped (exit 1).
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use nalgebra::{Vector2, Vector3};
use rayon::prelude::*;
use rusqlite::OpenFlags;
use serde_json::json;

use super::Outcome;
use crate::colmap::database::{Database, OpenOptions};
use crate::colmap::model::ply::read_ply;
use crate::colmap::model::read_model;
use crate::eval::cloud::cloud_to_cloud;
use crate::eval::gt::{read_ground_truth, GroundTruth};
use crate::eval::model::{align_to_ground_truth, evaluate_model};
use crate::eval::pairs::{evaluate_pair, summarize, PairCounts, PairEvalOptions, PairResult};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EvalFormat {
    /// Human-readable lines.
    Text,
    /// One JSON object (keys in `--help`).
    Json,
}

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
    rows), inliers_per_pair, inliers_per_matching_pair, failed_pairs
  pairs: [{image1, image2, num_correspondences, num_correct, num_ransac_inliers,
    rotation_error_deg, translation_error_deg (null when failed), pose_error_deg,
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
    pub format: EvalFormat,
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
    pub format: EvalFormat,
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
    pub format: EvalFormat,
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

fn open_read_only(path: &Path) -> anyhow::Result<Database> {
    if !path.is_file() {
        bail!("database {} does not exist", path.display());
    }
    let conn = rusqlite::Connection::open_with_flags(
        path,
        OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX,
    )
    .with_context(|| format!("opening database {} read-only", path.display()))?;
    Database::from_connection(conn, path, &OpenOptions::default())
        .with_context(|| format!("reading database {}", path.display()))
}

fn format_gt(gt: &GroundTruth) -> serde_json::Value {
    serde_json::to_value(gt.format).unwrap_or(serde_json::Value::Null)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"))
}

fn run_pairs(args: PairsArgs) -> anyhow::Result<Outcome> {
    let gt = load_gt(&args.gt_path)?;
    let db = open_read_only(&args.database_path)?;
    let images = db.images().context("reading images")?;
    let mut skipped = Vec::new();
    let mut with_gt = Vec::new();
    for image in &images {
        if gt.cameras.contains_key(&image.name) {
            with_gt.push(image.clone());
        } else {
            eprintln!(
                "skipped: image {} (id {}) has no GT camera",
                image.name, image.image_id
            );
            skipped.push(image.name.clone());
        }
    }
    with_gt.sort_by_key(|i| i.image_id);
    let mut keypoints: BTreeMap<u32, Vec<Vector2<f64>>> = BTreeMap::new();
    for image in &with_gt {
        let kp = db
            .keypoints(image.image_id)
            .with_context(|| format!("reading keypoints of {}", image.name))?;
        let xy: Vec<Vector2<f64>> = match kp {
            Some(kp) => (0..kp.rows())
                .filter_map(|i| kp.xy(i))
                .map(|[x, y]| Vector2::new(f64::from(x), f64::from(y)))
                .collect(),
            None => Vec::new(),
        };
        keypoints.insert(image.image_id, xy);
    }
    // Correspondences per pair (image_id1 < image_id2), in COLMAP pixels.
    struct PairData {
        index1: usize,
        index2: usize,
        pixels1: Vec<Vector2<f64>>,
        pixels2: Vec<Vector2<f64>>,
        counts: PairCounts,
    }
    let mut pairs = Vec::new();
    for (i1, a) in with_gt.iter().enumerate() {
        for (i2, b) in with_gt.iter().enumerate().skip(i1 + 1) {
            let what = || format!("pair {} / {}", a.name, b.name);
            let matches = db
                .matches(a.image_id, b.image_id)
                .with_context(|| format!("reading matches of {}", what()))?
                .unwrap_or_default();
            let inliers = db
                .two_view_geometry(a.image_id, b.image_id)
                .with_context(|| format!("reading two_view_geometries of {}", what()))?
                .map(|g| g.inlier_matches)
                .unwrap_or_default();
            let chosen = if args.raw { &matches } else { &inliers };
            let (kp1, kp2) = (&keypoints[&a.image_id], &keypoints[&b.image_id]);
            let mut pixels1 = Vec::with_capacity(chosen.len());
            let mut pixels2 = Vec::with_capacity(chosen.len());
            for [k1, k2] in chosen {
                let (Some(p1), Some(p2)) = (kp1.get(*k1 as usize), kp2.get(*k2 as usize)) else {
                    bail!(
                        "{}: match ({k1}, {k2}) refers to a keypoint beyond {} / {} keypoints",
                        what(),
                        kp1.len(),
                        kp2.len()
                    );
                };
                pixels1.push(*p1);
                pixels2.push(*p2);
            }
            pairs.push(PairData {
                index1: i1,
                index2: i2,
                pixels1,
                pixels2,
                counts: PairCounts {
                    initial_matches: matches.len(),
                    inliers: inliers.len(),
                },
            });
        }
    }
    let options = PairEvalOptions::default();
    let results: Vec<PairResult> = pairs
        .par_iter()
        .map(|p| {
            let gt1 = &gt.cameras[&with_gt[p.index1].name];
            let gt2 = &gt.cameras[&with_gt[p.index2].name];
            evaluate_pair(gt1, gt2, &p.pixels1, &p.pixels2, &options)
        })
        .collect::<Result<_, _>>()?;
    let counts: Vec<PairCounts> = pairs.iter().map(|p| p.counts).collect();
    let summary = summarize(&results, &counts);
    match args.format {
        EvalFormat::Json => {
            let per_pair: Vec<serde_json::Value> = results
                .iter()
                .zip(&counts)
                .map(|(r, c)| {
                    let mut v = serde_json::to_value(r).unwrap_or_default();
                    if let Some(o) = v.as_object_mut() {
                        o.insert("initial_matches".into(), json!(c.initial_matches));
                        o.insert("inliers".into(), json!(c.inliers));
                    }
                    v
                })
                .collect();
            let out = json!({
                "database_path": args.database_path.display().to_string(),
                "gt_path": args.gt_path.display().to_string(),
                "gt_format": format_gt(&gt),
                "correspondences": if args.raw { "raw" } else { "inliers" },
                "skipped_images": skipped,
                "summary": summary,
                "pairs": per_pair,
            });
            println!("{out}");
        }
        EvalFormat::Text => {
            println!(
                "Pairs evaluated: {} ({} images with GT; correspondences: {})",
                summary.num_pairs,
                with_gt.len(),
                if args.raw {
                    "raw matches"
                } else {
                    "verified inliers"
                }
            );
            println!("Matching pairs: {}", summary.matching_pairs);
            println!(
                "Pose AUC@5/10/20: {:.3} / {:.3} / {:.3}",
                summary.auc_5, summary.auc_10, summary.auc_20
            );
            println!(
                "Matching accuracy: {} (mean per pair {})",
                opt(summary.matching_accuracy, 4),
                opt(summary.mean_pair_precision, 4)
            );
            println!("Initial matches: {}", summary.initial_matches);
            println!(
                "Inliers: {} ({:.1} per pair, {} per matching pair)",
                summary.inliers,
                summary.inliers_per_pair,
                opt(summary.inliers_per_matching_pair, 1)
            );
            println!("Failed pairs (180 deg): {}", summary.failed_pairs);
            println!("image1 image2 correspondences correct ransac_inliers rot_err_deg t_err_deg pose_err_deg");
            for r in &results {
                println!(
                    "{} {} {} {} {} {} {} {:.3}",
                    r.image1,
                    r.image2,
                    r.num_correspondences,
                    r.num_correct,
                    r.num_ransac_inliers,
                    opt(r.rotation_error_deg, 3),
                    opt(r.translation_error_deg, 3),
                    r.pose_error_deg
                );
            }
        }
    }
    Ok(if skipped.is_empty() {
        Outcome::Done
    } else {
        Outcome::Partial
    })
}

fn run_model(args: ModelArgs) -> anyhow::Result<Outcome> {
    let gt = load_gt(&args.gt_path)?;
    let model = read_model(&args.input_path)
        .with_context(|| format!("reading the model in {}", args.input_path.display()))?;
    let report = evaluate_model(&model, &gt).with_context(|| {
        format!(
            "evaluating {} against {}",
            args.input_path.display(),
            args.gt_path.display()
        )
    })?;
    for name in &report.without_gt {
        eprintln!("skipped: model image {name} has no GT camera");
    }
    match args.format {
        EvalFormat::Json => {
            let mut v = serde_json::to_value(&report)?;
            if let Some(o) = v.as_object_mut() {
                o.insert(
                    "input_path".into(),
                    json!(args.input_path.display().to_string()),
                );
                o.insert("gt_path".into(), json!(args.gt_path.display().to_string()));
                o.insert("gt_format".into(), format_gt(&gt));
            }
            println!("{v}");
        }
        EvalFormat::Text => {
            let s = &report.statistics;
            println!(
                "Registered images: {} / {} GT ({} matched by name)",
                s.num_registered_images, report.gt_images, report.matched_images
            );
            if !report.unregistered.is_empty() {
                println!("Not registered: {}", report.unregistered.join(" "));
            }
            println!("3D points: {}", s.num_points3d);
            println!("Observations: {}", s.num_observations);
            println!("Mean track length: {:.3}", s.mean_track_length);
            println!(
                "Mean reprojection error: {:.3} px (recomputed {})",
                s.mean_reprojection_error,
                opt(s.mean_reprojection_error_recomputed, 3)
            );
            let p = &report.position_error;
            let r = &report.rotation_error_deg;
            println!(
                "Position error (GT units): mean {:.6} median {:.6} max {:.6}",
                p.mean, p.median, p.max
            );
            println!(
                "Rotation error (deg): mean {:.4} median {:.4} max {:.4}",
                r.mean, r.median, r.max
            );
            println!(
                "Alignment scale (gt_from_model): {:.6}",
                report.gt_from_model.scale
            );
            println!("image position_error rotation_error_deg");
            for i in &report.images {
                println!(
                    "{} {:.6} {:.4}",
                    i.name, i.position_error, i.rotation_error_deg
                );
            }
        }
    }
    Ok(if report.without_gt.is_empty() {
        Outcome::Done
    } else {
        Outcome::Partial
    })
}

fn run_cloud(args: CloudArgs) -> anyhow::Result<Outcome> {
    let model = read_model(&args.input_path)
        .with_context(|| format!("reading the model in {}", args.input_path.display()))?;
    let reference = read_ply(&args.reference_path).with_context(|| {
        format!(
            "reading the reference cloud {}",
            args.reference_path.display()
        )
    })?;
    let mut points: Vec<[f64; 3]> = model.points3d.values().map(|p| p.xyz).collect();
    if let Some(gt_path) = &args.gt_path {
        let gt = load_gt(gt_path)?;
        let gt_from_model = align_to_ground_truth(&model, &gt).with_context(|| {
            format!(
                "aligning {} to {}",
                args.input_path.display(),
                gt_path.display()
            )
        })?;
        for p in points.iter_mut() {
            let q = gt_from_model.transform_point(&Vector3::from(*p));
            *p = [q.x, q.y, q.z];
        }
    }
    let d = cloud_to_cloud(&points, &reference.points).with_context(|| {
        format!(
            "distances from {} to {}",
            args.input_path.display(),
            args.reference_path.display()
        )
    })?;
    match args.format {
        EvalFormat::Json => {
            let mut v = serde_json::to_value(d)?;
            if let Some(o) = v.as_object_mut() {
                o.insert(
                    "input_path".into(),
                    json!(args.input_path.display().to_string()),
                );
                o.insert(
                    "reference_path".into(),
                    json!(args.reference_path.display().to_string()),
                );
                o.insert("aligned".into(), json!(args.gt_path.is_some()));
            }
            println!("{v}");
        }
        EvalFormat::Text => {
            println!(
                "Points: {} (reference {}){}",
                d.num_points,
                d.num_reference_points,
                if args.gt_path.is_some() {
                    ", aligned to GT"
                } else {
                    ""
                }
            );
            println!(
                "Cloud-to-cloud distance: mean {:.6} std {:.6} median {:.6} max {:.6}",
                d.mean, d.std, d.median, d.max
            );
        }
    }
    Ok(Outcome::Done)
}
