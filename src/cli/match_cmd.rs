//! `tiepoint match`: the command line of the match job (`matcher::job`), which finds
//! the images, registers them, matches the pairs and writes the database.
//!
//! Exit codes: 0 done; 1 some images or pairs were skipped (each named on stderr);
//! 2 failed (see `docs/conventions.md`).
use std::path::PathBuf;

use anyhow::Context;

use super::Outcome;
use crate::colmap::CameraModel;
use crate::matcher::device::Device;
use crate::matcher::job::{run_match_job, MatchJobOptions, Sharding, SubpixelMode, VerifyMode};
use crate::matcher::options::{RotationMode, ScaleMode};
use crate::matcher::pair_selection::PairSpec;
use crate::matcher::shard::ShardArg;
use crate::matcher::view_graph_mode::ViewGraphMode;
use crate::tracks::TrackStrategy;

const MATCH_EXAMPLES: &str = "\
Examples:
  tiepoint match --database_path db.db --image_path images/
  tiepoint match --database_path db.db --image_path images/ --single_camera --tracks none \\
      --max_image_size 1024
  tiepoint match --database_path db.db --image_path images/ --pairs sequential:5
  tiepoint match --database_path db.db --image_path images/ --single_camera_per_folder
      (images/aerial/*, images/ground/*: one camera each)
  tiepoint match --database_path db.db --image_path images/ --pairs database:sift.db
  tiepoint match --database_path db.db --image_path images/ --pairs retrieval:20+spatial:10
      (each image's 20 most similar images and its 10 nearest by GPS, united)
  tiepoint match --database_path db.db --image_path images/ --pairs lowres:20+sequential:5
      (each image's 20 best small matches and the next 5 in capture order)
  tiepoint match --database_path db.db --image_path images/ --pairs pairs.txt --verify colmap
  tiepoint match --database_path db.db --image_path images/ --shard 2/4 --shard_store shards/
      (shard 2 of 4 into shards/shard-2-of-4; then tiepoint merge_shards)
Then: colmap mapper --database_path db.db --image_path images/ --output_path sparse
";

const MERGE_EXAMPLES: &str = "\
Examples:
  for k in 0 1 2 3; do
    tiepoint match --database_path db.db --image_path images/ --shard $k/4 --shard_store shards/
  done
  tiepoint merge_shards --database_path db.db --image_path images/ --shard_store shards/
  (in a Slurm job array: tiepoint match ... --shard auto --shard_store shards/)
Give merge_shards the match options the shards were given.
Then: colmap mapper --database_path db.db --image_path images/ --output_path sparse
";

/// `tiepoint match`: the matching options and, for a sharded run, which shard.
#[derive(Debug, clap::Args)]
#[command(after_help = MATCH_EXAMPLES)]
pub struct MatchCommand {
    #[command(flatten)]
    pub matching: MatchArgs,
    /// Match only shard K of N (K from 0) of the pair list, into
    /// --shard_store/shard-K-of-N, without writing the database (tiepoint
    /// merge_shards writes it). auto: K and N of a Slurm job array --array=0-(N-1)
    /// (SLURM_ARRAY_TASK_ID and SLURM_ARRAY_TASK_COUNT) or a Kubernetes Indexed Job
    /// (JOB_COMPLETION_INDEX, with --shard_count).
    #[arg(long = "shard", requires = "shard_store")]
    pub shard: Option<String>,
    /// The number of shards for --shard auto where the environment does not say it
    /// (a Kubernetes Indexed Job, or one Slurm task resubmitted with --array=K).
    #[arg(
        long = "shard_count",
        visible_alias = "shard-count",
        requires = "shard"
    )]
    pub shard_count: Option<usize>,
    /// The folder (shared by every shard) of the shard stores.
    #[arg(
        long = "shard_store",
        visible_alias = "shard-store",
        requires = "shard"
    )]
    pub shard_store: Option<PathBuf>,
}

/// `tiepoint merge_shards`: the shards' options and where their stores are.
#[derive(Debug, clap::Args)]
#[command(after_help = MERGE_EXAMPLES)]
pub struct MergeShardsArgs {
    #[command(flatten)]
    pub matching: MatchArgs,
    /// The folder of the shard stores (as given to every shard).
    #[arg(long = "shard_store", visible_alias = "shard-store")]
    pub shard_store: PathBuf,
    /// Write nothing (exit 2) unless the shard stores hold every pair; without it the
    /// pairs that are there are written, the missing ones named (exit 1).
    #[arg(long = "require_complete", visible_alias = "require-complete")]
    pub require_complete: bool,
}

/// Detector-free matching (XFeat) of an image folder into a COLMAP database.
#[derive(Debug, clap::Args)]
pub struct MatchArgs {
    /// COLMAP database; created when absent.
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// Folder of images (searched recursively; names are paths relative to it).
    #[arg(long = "image_path", visible_alias = "image-path")]
    pub image_path: PathBuf,
    /// exhaustive, sequential:N, spatial:N, retrieval:N, lowres:N, database:OTHER.db, a
    /// file of `name1 name2` lines, or a union of these joined by `+`
    /// (retrieval:20+spatial:10).
    ///
    /// spatial:N: the N nearest images by position: each image's pose prior position
    /// in the database, else its JPEG's EXIF GPS, in metres east, north and up of the
    /// first image (see --spatial_is_gps). retrieval:N: the N most similar images by a
    /// global descriptor of the XFeat features at the rotation search's scoring size
    /// under eight 45° turns (a VLAD on a codebook fitted to the images themselves), so
    /// that an image turned in the plane scores as its upright copy; its features are
    /// the rotation search's, kept in the match store. It finds few aerial-ground pairs
    /// (docs/decisions/191-retrieval-pairs.md): add spatial:N where there is GPS.
    /// lowres:N: the N images whose coarse match at the scoring size has the most
    /// mutual matches, the best of eight turns (the rotation search's score): every
    /// pair is matched small, about 25 ms a pair on two cores (9 minutes for 200
    /// images), and it finds about twice what retrieval:N finds on the 200-image
    /// rendered city (still few aerial-ground pairs). A value that names an existing
    /// file is that file even when it holds a `+`.
    #[arg(long = "pairs", default_value = "exhaustive")]
    pub pairs: String,
    /// How spatial:N reads the database's pose prior positions (prior_tx, prior_ty,
    /// prior_tz), as COLMAP's --SpatialMatching.is_gps: 1, WGS84 latitude and longitude
    /// (degrees) and altitude (metres), as COLMAP's feature extractor writes EXIF GPS
    /// (an image without one takes its EXIF GPS); 0, Cartesian metres, used when every
    /// image has one, else every image's EXIF GPS, never a mix.
    #[arg(
        long = "spatial_is_gps",
        visible_alias = "spatial-is-gps",
        default_value_t = 1,
        value_parser = clap::value_parser!(u8).range(0..=1)
    )]
    pub spatial_is_gps: u8,
    /// Longest side of the network input (never upscaled).
    #[arg(
        long = "max_image_size",
        visible_alias = "max-image-size",
        default_value_t = 1440
    )]
    pub max_image_size: u32,
    /// Camera model of cameras created (COLMAP name).
    #[arg(
        long = "camera_model",
        visible_alias = "camera-model",
        default_value = "SIMPLE_RADIAL"
    )]
    pub camera_model: String,
    /// One camera shared by all images created (they must have one size).
    #[arg(long = "single_camera", visible_alias = "single-camera")]
    pub single_camera: bool,
    /// One camera per folder of images created (as COLMAP's
    /// --ImageReader.single_camera_per_folder; the images of a folder must have one
    /// size; overrides --single_camera).
    #[arg(
        long = "single_camera_per_folder",
        visible_alias = "single-camera-per-folder"
    )]
    pub single_camera_per_folder: bool,
    /// Track strategy: none, grid:N or connect.
    #[arg(long = "tracks", default_value = "connect")]
    pub tracks: String,
    /// Geometric verification.
    #[arg(long = "verify", value_enum, default_value = "own")]
    pub verify: VerifyMode,
    /// View-graph check after verification: transfer drops the verified pairs that
    /// no third image confirms (repeated structure); none writes every verified pair.
    /// Dropped pairs keep their raw matches and are named on stderr.
    #[arg(
        long = "view_graph",
        visible_alias = "view-graph",
        value_enum,
        default_value = "transfer"
    )]
    pub view_graph: ViewGraphMode,
    /// In-plane rotation handling.
    #[arg(long = "rotation", value_enum, default_value = "search")]
    pub rotation: RotationMode,
    /// Relative scale handling: when the unrotated match is not clear, A and then B
    /// are also matched magnified twice at full size, after the rotation search, and
    /// the candidate with most coarse matches on one two-view geometry is kept
    /// (skipped when the turn the rotation search chose makes the match clear).
    #[arg(long = "scale", value_enum, default_value = "search")]
    pub scale: ScaleMode,
    /// Longest side of the images the rotation search scores on (default 256, at
    /// most --max_image_size).
    #[arg(
        long = "rotation_scoring_size",
        visible_alias = "rotation-scoring-size"
    )]
    pub rotation_scoring_size: Option<u32>,
    /// Skip the rotation search when the unrotated coarse match has at least this
    /// fraction of the cells as mutual matches (above 1: always search).
    #[arg(
        long = "rotation_accept_fraction",
        visible_alias = "rotation-accept-fraction",
        default_value_t = crate::matcher::options::DEFAULT_IDENTITY_ACCEPT_FRACTION
    )]
    pub rotation_accept_fraction: f64,
    /// Full-resolution sub-pixel stage (`matcher::subpixel`): patch, or none.
    #[arg(long = "subpixel", value_enum, default_value = "patch")]
    pub subpixel: SubpixelMode,
    /// XFeat weights (else $TIEPOINT_WEIGHTS, else $TIEPOINT_CACHE/xfeat.pt).
    #[arg(long = "weights")]
    pub weights: Option<PathBuf>,
    /// Match store folder (default <database_path>.tiepoint).
    #[arg(long = "cache_path", visible_alias = "cache-path")]
    pub cache_path: Option<PathBuf>,
    /// Recompute pairs in the match store and replace rows in the database.
    #[arg(long = "overwrite")]
    pub overwrite: bool,
    /// Where the network and matching run: cpu, gpu, or auto (a hardware GPU when
    /// one opens, else the CPU). Built without the `gpu` feature: cpu only.
    #[arg(long = "device", value_enum, default_value = "auto")]
    pub device: Device,
    /// The colmap binary for --verify colmap.
    #[arg(
        long = "colmap_path",
        visible_alias = "colmap-path",
        default_value = "colmap"
    )]
    pub colmap_path: PathBuf,
    /// Write the track statistics (inliers, fine matches, mean epipolar error) as JSON.
    #[arg(long = "stats_path", visible_alias = "stats-path")]
    pub stats_path: Option<PathBuf>,
}

/// Runs `tiepoint match`.
pub fn run(command: MatchCommand) -> anyhow::Result<Outcome> {
    let sharding = match (command.shard, command.shard_store) {
        (Some(shard), Some(store_dir)) => {
            let arg: ShardArg = shard.parse()?;
            let spec = arg.resolve(command.shard_count, |k| std::env::var(k).ok())?;
            Sharding::Shard { spec, store_dir }
        }
        _ => Sharding::None,
    };
    run_job(command.matching, sharding)
}

/// Runs `tiepoint merge_shards`.
pub fn run_merge(args: MergeShardsArgs) -> anyhow::Result<Outcome> {
    let sharding = Sharding::Merge {
        store_dir: args.shard_store,
        require_complete: args.require_complete,
    };
    run_job(args.matching, sharding)
}

fn run_job(args: MatchArgs, sharding: Sharding) -> anyhow::Result<Outcome> {
    let tracks: TrackStrategy = args
        .tracks
        .parse()
        .map_err(|e| anyhow::anyhow!("--tracks {}: {e}", args.tracks))?;
    let pairs: PairSpec = args.pairs.parse()?;
    let camera_model = CameraModel::from_name(&args.camera_model)
        .with_context(|| format!("--camera_model {}: unknown model", args.camera_model))?;
    let options = MatchJobOptions {
        database_path: args.database_path,
        image_path: args.image_path,
        pairs,
        spatial_is_gps: args.spatial_is_gps == 1,
        max_image_size: args.max_image_size,
        camera_model,
        single_camera: args.single_camera,
        single_camera_per_folder: args.single_camera_per_folder,
        tracks,
        verify: args.verify,
        view_graph: args.view_graph,
        rotation: args.rotation,
        scale: args.scale,
        rotation_scoring_size: args.rotation_scoring_size,
        rotation_accept_fraction: args.rotation_accept_fraction,
        subpixel: args.subpixel,
        weights: args.weights,
        cache_path: args.cache_path,
        overwrite: args.overwrite,
        device: args.device,
        colmap_path: args.colmap_path,
        stats_path: args.stats_path,
        sharding,
    };
    let report = run_match_job(&options)?;
    Ok(if report.partial() {
        Outcome::Partial
    } else {
        Outcome::Done
    })
}
