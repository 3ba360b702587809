//! `tiepoint synth`: writes a seeded synthetic aerial-ground scene as a COLMAP
//! database a perfect matcher would have filled, plus its ground truth.
//!
//! Output folder (written atomically: assembled beside it, renamed into place):
//! - `database.db`: cameras, images, keypoints, matches and exact two-view geometries
//!   (no descriptors), ready for `colmap mapper`;
//! - `gt/`: the ground truth as a COLMAP text model (`cameras.txt`, `images.txt`,
//!   `points3D.txt`), image and keypoint ids as in the database;
//! - `images/`: empty for now (the scene has no pixels); `colmap mapper` wants an
//!   existing `--image_path`.
use std::path::PathBuf;

use anyhow::Context;

use super::Outcome;
use crate::colmap::database::{Database, TwoViewConfig};
use crate::colmap::model::{write_model, ModelFormat};
use crate::synthetic::database::{write_scene_database, SceneDatabaseOptions};
use crate::synthetic::{Scene, SceneOptions};

/// The two-view configuration stored with every pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConfigArg {
    /// 2, CALIBRATED (essential matrix), as COLMAP for cameras with known focal length.
    Calibrated,
    /// 3, UNCALIBRATED (fundamental matrix).
    Uncalibrated,
}

/// Write a seeded synthetic aerial-ground scene: a COLMAP database with exact matches
/// and its ground truth model.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Writes OUTPUT/database.db (cameras, images, keypoints, matches, two_view_geometries;
no descriptors), OUTPUT/gt/ (ground truth, COLMAP text model) and an empty
OUTPUT/images/ to pass as --image_path. Then for example:
  colmap mapper --database_path OUTPUT/database.db --image_path OUTPUT/images --output_path sparse
Exit codes: 0 done; 2 failed (nothing written).")]
pub struct SynthArgs {
    /// Folder to create (an existing non-empty one needs --overwrite).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Seed of the scene: the same seed gives the same scene bit for bit.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Standard deviation of Gaussian noise added to every keypoint (pixels).
    #[arg(
        long = "pixel_noise",
        visible_alias = "pixel-noise",
        default_value_t = 0.0
    )]
    pub pixel_noise: f64,
    /// Configuration written with each two-view geometry.
    #[arg(
        long = "two_view_config",
        visible_alias = "two-view-config",
        value_enum,
        default_value = "calibrated"
    )]
    pub two_view_config: ConfigArg,
    /// Replace an existing output folder written by this command.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(args: SynthArgs) -> anyhow::Result<Outcome> {
    let options = SceneOptions {
        seed: args.seed,
        pixel_noise_std: args.pixel_noise,
        ..SceneOptions::default()
    };
    let scene = Scene::generate(&options).context("generating the synthetic scene")?;
    let db_options = SceneDatabaseOptions {
        config: match args.two_view_config {
            ConfigArg::Calibrated => TwoViewConfig::Calibrated,
            ConfigArg::Uncalibrated => TwoViewConfig::Uncalibrated,
        },
        ..SceneDatabaseOptions::default()
    };
    let mut summary = None;
    crate::util::fs::write_dir_atomically(
        &args.output_path,
        args.overwrite,
        &["database.db", "gt", "images"],
        |tmp| -> anyhow::Result<()> {
            let db_path = tmp.join("database.db");
            let mut db = Database::create(&db_path)
                .with_context(|| format!("creating {}", db_path.display()))?;
            summary = Some(write_scene_database(&scene, &mut db, &db_options)?);
            drop(db);
            write_model(
                &scene.reconstruction,
                &tmp.join("gt"),
                ModelFormat::Text,
                false,
            )?;
            let images = tmp.join("images");
            std::fs::create_dir(&images)
                .with_context(|| format!("creating {}", images.display()))?;
            Ok(())
        },
    )
    .with_context(|| {
        format!(
            "writing the synthetic scene to {}",
            args.output_path.display()
        )
    })?;
    if let Some(s) = summary {
        let rec = &scene.reconstruction;
        println!(
            "synthetic scene (seed {}): {} cameras, {} images ({} aerial, {} ground), {} keypoints, {} 3D points, {} pairs, {} matches",
            args.seed,
            s.cameras,
            s.images,
            scene.aerial_image_ids.len(),
            scene.ground_image_ids.len(),
            s.keypoints,
            rec.points3d.len(),
            s.pairs,
            s.matches
        );
    }
    println!(
        "wrote {}/database.db and {}/gt/",
        args.output_path.display(),
        args.output_path.display()
    );
    Ok(Outcome::Done)
}
