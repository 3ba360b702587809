//! `tiepoint model_stats`: what `colmap model_analyzer` reports, plus the mean
//! reprojection error recomputed from the geometry.
use std::path::PathBuf;

use anyhow::Context;

use super::{Format, Outcome};
use crate::colmap::model::read_model;
use crate::colmap::stats::ModelStats;

/// Statistics of a COLMAP sparse model (BIN or TXT, detected).
#[derive(Debug, clap::Args)]
#[command(after_help = "\
JSON keys (one object, stable):
  num_cameras, num_images, num_registered_images, num_points3d, num_observations
                          integers (observations: 2D points that see a 3D point)
  mean_track_length       observations / points
  mean_observations_per_image
                          observations / registered images
  mean_reprojection_error mean of the per-point errors stored in the model (pixels),
                          as colmap model_analyzer computes it
  mean_reprojection_error_recomputed
                          the same mean recomputed from poses, points and cameras
                          with tiepoint's projection; null when it cannot be
  recompute_error         why it could not be recomputed, else null
  num_observations_behind_camera
                          observations whose point lies behind the camera
Exit codes: 0 done; 2 failed.")]
pub struct ModelStatsArgs {
    /// Folder holding the model.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Output format.
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

pub fn run(args: ModelStatsArgs) -> anyhow::Result<Outcome> {
    let rec = read_model(&args.input_path)
        .with_context(|| format!("reading the model in {}", args.input_path.display()))?;
    let stats = ModelStats::compute(&rec);
    match args.format {
        Format::Text => print!("{}", stats.to_text()),
        Format::Json => println!("{}", serde_json::to_string(&stats)?),
    }
    Ok(Outcome::Done)
}
