//! `tiepoint synth`: writes a seeded synthetic scene with exact ground truth: the
//! rendered aerial-ground city by default, the rendered object with `--scene object`,
//! or with `--database_only` the geometric scene as a COLMAP database with exact
//! matches (what each writes: [`crate::synthetic::export`]).
use std::path::PathBuf;

use super::Outcome;
use crate::colmap::database::TwoViewConfig;
use crate::synthetic::database::SceneDatabaseOptions;
use crate::synthetic::export::{
    write_database_scene, write_scene, RenderedScene, SceneKind, SceneSpec,
};
use crate::synthetic::SceneOptions;

/// The two-view configuration stored with every pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ConfigArg {
    /// 2, CALIBRATED (essential matrix), as COLMAP for cameras with known focal length.
    Calibrated,
    /// 3, UNCALIBRATED (fundamental matrix).
    Uncalibrated,
}

/// The rendered scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SceneArg {
    /// The aerial-ground city (the demo's scene).
    City,
    /// The large city: 3 x 3 buildings on a grid of streets, 80 aerial and 120
    /// street-level views, the demo's lenses and capture rules.
    #[value(name = "city_large", alias = "city-large")]
    CityLarge,
    /// A nearly symmetric temple on a dark floor, views on a ring.
    Object,
}

/// Render a seeded synthetic scene with its ground truth (or, with --database_only,
/// write a COLMAP database with exact matches).
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Default (--scene city, the demo's scene): renders 10 oblique aerial and 14
street-level images (800x600 PNG) of box buildings with procedural facades. Ground
lens 72 deg horizontal field of view (the 16 mm lens on APS-C), aerial 28 deg; facade
ground sampling distance aerial / ground 1.75 (median over seeds 0-5; the paper's
datasets: 1.45-2.1). Writes OUTPUT/images/{aerial,ground}/*.png, OUTPUT/gt/ (ground
truth cameras, COLMAP text model, PINHOLE, first pixel centre at 0.5) and
OUTPUT/gt_surface.ply (the surface as coloured points). --width/--height render
smaller or larger images with the same fields of view (focal lengths scale with the
width). Then for example:
  tiepoint match --database_path db.db --image_path OUTPUT/images
  tiepoint eval model --input_path sparse/0 --gt_path OUTPUT/gt
--scene city_large: the same lenses, materials and capture rules on a larger city:
9 buildings (3 x 3 blocks 26 m apart, each with its own facade style) on a grid of
9 m streets closed by a square ring road; 120 street-level views (ground/g000..g119)
walking the 12 facade rows from the far kerb of each street, about 8 m apart,
looking across at the facades; 80 aerial views (aerial/a00..a79) on four rings of
20, one around each inner street crossing, at the default's altitude, tilt and roll,
so each covers the ground area a default view does. The capture check holds for
every view; facade GSD aerial / ground in the paper's 1.45-2.1 (decision 182).
--num_aerial/--num_ground change the counts (defaults 10/14 for city, 80/120 for
city_large).
--scene object: 16 views (--num_views) on a ring around a round temple with 12
identical bays (columns, a 12-sided cella, a dome) on a dark plain floor, weak
non-repeating stone texture and a few marks; 50 deg field of view; one camera, images
in OUTPUT/images/object/*.png, gt/ and gt_surface.ply as above.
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
    /// The rendered scene.
    #[arg(long, value_enum, default_value = "city")]
    pub scene: SceneArg,
    /// Rays per pixel along each axis (rendering only).
    #[arg(long, default_value_t = 3)]
    pub supersampling: u32,
    /// Image width and height (rendering only); the fields of view stay.
    #[arg(long, default_value_t = 800)]
    pub width: u32,
    #[arg(long, default_value_t = 600)]
    pub height: u32,
    /// Aerial and street-level images of the city (default: the scene's own, 10
    /// and 14 for city, 80 and 120 for city_large).
    #[arg(long = "num_aerial", visible_alias = "num-aerial")]
    pub num_aerial: Option<usize>,
    #[arg(long = "num_ground", visible_alias = "num-ground")]
    pub num_ground: Option<usize>,
    /// Views on the ring of the object scene.
    #[arg(long = "num_views", visible_alias = "num-views", default_value_t = 16)]
    pub num_views: usize,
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

/// The scene the arguments describe.
fn scene_spec(args: &SynthArgs) -> SceneSpec {
    let kind = match args.scene {
        SceneArg::City => SceneKind::City,
        SceneArg::CityLarge => SceneKind::CityLarge,
        SceneArg::Object => SceneKind::Object,
    };
    let mut spec = SceneSpec::scaled(kind, args.width, args.height, args.seed);
    match &mut spec {
        SceneSpec::City(o) => {
            o.supersampling = args.supersampling;
            o.num_aerial = args.num_aerial.unwrap_or(o.num_aerial);
            o.num_ground = args.num_ground.unwrap_or(o.num_ground);
        }
        SceneSpec::Object(o) => {
            o.supersampling = args.supersampling;
            o.num_views = args.num_views;
        }
    }
    spec
}

fn run_render(args: &SynthArgs) -> anyhow::Result<Outcome> {
    let start = std::time::Instant::now();
    let scene = write_scene(
        &args.output_path,
        &scene_spec(args),
        args.overwrite,
        |i, total, name| eprintln!("rendering {}/{total}: {name}", i + 1),
    )?;
    let (w, h) = scene.image_size();
    let n = scene.cameras().len();
    let what = match &scene {
        RenderedScene::City(s) => {
            let aerial = s.cameras.iter().filter(|c| c.aerial).count();
            format!(
                "{n} images ({aerial} aerial, {} ground) of {w}x{h} px, {} buildings",
                n - aerial,
                s.buildings.len()
            )
        }
        RenderedScene::Object(_) => format!("{n} images of {w}x{h} px on a ring"),
    };
    println!(
        "rendered {} scene (seed {}): {what}, in {:.1} s",
        match scene.kind() {
            SceneKind::City => "city",
            SceneKind::CityLarge => "large city",
            SceneKind::Object => "object",
        },
        args.seed,
        start.elapsed().as_secs_f64()
    );
    let out = args.output_path.display();
    println!("wrote {out}/images/, {out}/gt/ and {out}/gt_surface.ply");
    Ok(Outcome::Done)
}
