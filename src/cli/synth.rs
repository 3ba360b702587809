//! `tiepoint synth`: writes a seeded synthetic aerial-ground scene with exact ground
//! truth: rendered images by default, or with `--database_only` the geometric scene
//! as a COLMAP database with exact matches (what each writes:
//! [`crate::synthetic::export`]).
use std::path::PathBuf;

use super::Outcome;
use crate::colmap::database::TwoViewConfig;
use crate::synthetic::database::SceneDatabaseOptions;
use crate::synthetic::export::{write_database_scene, write_rendered_scene};
use crate::synthetic::render::{RenderOptions, RenderScene};
use crate::synthetic::SceneOptions;

/// The two-view configuration stored with every pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConfigArg {
    /// 2, CALIBRATED (essential matrix), as COLMAP for cameras with known focal length.
    Calibrated,
    /// 3, UNCALIBRATED (fundamental matrix).
    Uncalibrated,
}

/// Render a seeded synthetic aerial-ground scene with its ground truth (or, with
/// --database_only, write a COLMAP database with exact matches).
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Default: renders 10 oblique aerial and 14 street-level images (800x600 PNG) of box
buildings with procedural facades, and writes OUTPUT/images/{aerial,ground}/*.png,
OUTPUT/gt/ (ground truth cameras, COLMAP text model, PINHOLE, first pixel centre at
0.5) and OUTPUT/gt_surface.ply (the surface as coloured points). Then for example:
  tiepoint match --database_path db.db --image_path OUTPUT/images
  tiepoint eval model --input_path sparse/0 --gt_path OUTPUT/gt
With --database_only: writes OUTPUT/database.db (cameras, images, keypoints, matches, two_view_geometries;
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
    /// Write the geometric scene as a COLMAP database with exact matches instead of
    /// rendering images.
    #[arg(long = "database_only", visible_alias = "database-only")]
    pub database_only: bool,
    /// Rays per pixel along each axis (rendering only).
    #[arg(long, default_value_t = 3)]
    pub supersampling: u32,
    /// Standard deviation of Gaussian noise (--database_only) added to every keypoint (pixels).
    #[arg(
        long = "pixel_noise",
        visible_alias = "pixel-noise",
        default_value_t = 0.0
    )]
    pub pixel_noise: f64,
    /// Configuration written with each two-view geometry (--database_only).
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
    if !args.database_only {
        return run_render(&args);
    }
    let options = SceneOptions {
        seed: args.seed,
        pixel_noise_std: args.pixel_noise,
        ..SceneOptions::default()
    };
    let db_options = SceneDatabaseOptions {
        config: match args.two_view_config {
            ConfigArg::Calibrated => TwoViewConfig::Calibrated,
            ConfigArg::Uncalibrated => TwoViewConfig::Uncalibrated,
        },
        ..SceneDatabaseOptions::default()
    };
    let (scene, s) =
        write_database_scene(&args.output_path, &options, &db_options, args.overwrite)?;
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
    println!(
        "wrote {}/database.db and {}/gt/",
        args.output_path.display(),
        args.output_path.display()
    );
    Ok(Outcome::Done)
}

/// Renders the scene of `seed` into `output_path` (atomically), with per-image
/// progress on stderr. Returns the scene.
fn render_scene_to(
    output_path: &std::path::Path,
    seed: u64,
    supersampling: u32,
    overwrite: bool,
) -> anyhow::Result<RenderScene> {
    let options = RenderOptions {
        seed,
        supersampling,
        ..RenderOptions::default()
    };
    let scene = write_rendered_scene(output_path, &options, overwrite, |i, total, name| {
        eprintln!("rendering {}/{total}: {name}", i + 1);
    })?;
    Ok(scene)
}

fn run_render(args: &SynthArgs) -> anyhow::Result<Outcome> {
    let start = std::time::Instant::now();
    let scene = render_scene_to(
        &args.output_path,
        args.seed,
        args.supersampling,
        args.overwrite,
    )?;
    let aerial = scene.cameras.iter().filter(|c| c.aerial).count();
    println!(
        "rendered scene (seed {}): {} images ({} aerial, {} ground) of {}x{} px, {} buildings, in {:.1} s",
        args.seed,
        scene.cameras.len(),
        aerial,
        scene.cameras.len() - aerial,
        scene.options.width,
        scene.options.height,
        scene.buildings.len(),
        start.elapsed().as_secs_f64()
    );
    let out = args.output_path.display();
    println!("wrote {out}/images/, {out}/gt/ and {out}/gt_surface.ply");
    Ok(Outcome::Done)
}
