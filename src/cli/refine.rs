//! `tiepoint refine`: rounds of bundle adjustment, observation filtering and track
//! repair on a COLMAP sparse model ([`crate::refine`]), written as a new model.
//!
//! The job is the library's ([`crate::refine::job`]; the input checks are
//! [`crate::refine::inputs`]): this file turns the arguments into
//! [`RefineJobOptions`], runs it and prints the table. Any failure is an error
//! (exit 2) and nothing is written.
//!
//! With `--track_refinement patch` (the default) the output's 2D points are the moved
//! observations, so they no longer equal the database's keypoints: the output model
//! is not an input for another `refine` against the same database.
use std::path::PathBuf;
use std::sync::Arc;

use super::Outcome;
use crate::colmap::model::ModelFormat;
use crate::image::PatchMatchOptions;
use crate::refine::ba::LossFunction;
use crate::refine::image_check::MaxError;
use crate::refine::job::{run_refine_job, IntrinsicsMode, RefineJobOptions};
use crate::refine::track::{PatchRefineOptions, ReferenceRule};
use crate::refine::RefineOptions;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TrackRefinementArg {
    /// Move observations to agree with each track's reference view by matching image
    /// patches at full resolution (warped by the plane through the 3D point).
    Patch,
    /// Keep the observations where the matcher put them.
    None,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LossArg {
    /// Plain least squares.
    Trivial,
    /// Huber, quadratic up to --loss_scale pixels.
    Huber,
    /// Cauchy with scale --loss_scale pixels.
    Cauchy,
}

/// Refine a COLMAP sparse model: bundle adjustment, drop observations above each
/// round's threshold, re-triangulate and merge tracks, bundle adjustment again.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Image check (--image_check 1, the default) first judges every verified pair of two
registered images on the model's relative pose: it agrees when the median symmetric
epipolar distance of its verified matches is at most --image_check_max_error (4 px).
With --image_check_max_error auto it is measured instead: the median distance of a
verified match to its own pair's fundamental matrix, plus the median distance at which
the model's poses put the verified matches it holds in one 3D point (about 0.4 + 0.4 px
on the rendered scenes' mapper models), at most 4 px. It assumes a model a bundle
adjustment converged (a mapper's output). The threshold is printed and written to
--stats_path (\"image_check_max_error_px\", \"image_check_measured\").
An image with more contradicting than agreeing pairs, holding more verified matches
too, was posed from wrong pairs (repeated structure) and is removed with its observations,
one image at a time, the most contradicted first. When no image is, a group of images
held together by agreeing pairs (fewer than half of those left) is judged the same way
on the pairs across its boundary, and removed as one: the mapper can place a few images
wrong together. Each removed image is named on stderr and in --stats_path (key
\"removed_images\", with its \"group\" and \"reason\"). An image with fewer than 30
observations of points that two other images left observe (points placed without it:
what COLMAP's mapper registers an image on) goes too, before the rounds and again after
them. When half of the model's images or more are removed, or fewer than two are
left, no model is written (exit 2): the model has no majority its verified pairs agree
with.
Track refinement (--track_refinement patch) first moves every track's observations to
sub-pixel agreement with a reference view by patch matching in the full-resolution
images of --image_path (before round 1, or before every round with
--track_refinement_every_round).
Intrinsics (--intrinsics auto, the default): before the rounds, two-fold
cross-validation over the model's 3D points (at most 20,000) scores intrinsics
constant, focal length and distortion, and also the principal point; a richer choice
is taken only when it lowers the held-out cost by more than 1.96 standard errors. The
scores are printed and written to --stats_path (key \"intrinsics\").
Rounds (default 1.5 px then 1.0 px): bundle adjustment; drop observations whose
reprojection error exceeds the round's threshold and points left with fewer than two;
re-triangulate points that lost observations; merge 3D points whose observations
reproject within the threshold into each other's images; bundle adjustment again.
The model's images must be in the database (by name, with the same keypoints) and in
--image_path (at their cameras' sizes for track refinement). Statistics per round (3D points, observations, mean reprojection error)
are printed and, with --stats_path, written as JSON.
Works on any COLMAP model with its database, SIFT projects included: the patch step
moves whatever keypoints the model observes.
Examples:
  tiepoint refine --database_path db.db --image_path images --input_path sparse/0 \\
      --output_path refined
  tiepoint refine ... --intrinsics all --track_refinement none --stats_path refine.json
  tiepoint refine ... --image_check_max_error auto   # a mapper's model, as pipeline.sh
Exit codes: 0 done; 2 failed (nothing written).")]
pub struct RefineArgs {
    /// COLMAP database the model was reconstructed from (read only).
    #[arg(long = "database_path", visible_alias = "database-path")]
    pub database_path: PathBuf,
    /// Folder of the images (names as in the database).
    #[arg(long = "image_path", visible_alias = "image-path")]
    pub image_path: PathBuf,
    /// Folder of the input model (.bin or .txt); never modified.
    #[arg(long = "input_path", visible_alias = "input-path")]
    pub input_path: PathBuf,
    /// Folder to write the refined model to (not the input folder).
    #[arg(long = "output_path", visible_alias = "output-path")]
    pub output_path: PathBuf,
    /// Reprojection threshold of each round, pixels, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1.5,1.0")]
    pub thresholds: Vec<f64>,
    /// Which intrinsics bundle adjustment refines: auto, fixed, focal (focal length(s)
    /// and distortion, COLMAP bundle_adjuster's default) or all (also the principal
    /// point). auto: the richest of fixed < focal < all that predicts held-out 3D
    /// points better (two-fold cross-validation over the model's points; the numbers
    /// are printed and written to --stats_path).
    #[arg(long = "intrinsics", value_enum, default_value = "auto")]
    pub intrinsics: IntrinsicsMode,
    /// Same as --intrinsics focal.
    #[arg(long = "refine_intrinsics", visible_alias = "refine-intrinsics")]
    pub refine_intrinsics: bool,
    /// Same as --intrinsics all.
    #[arg(
        long = "refine_principal_point",
        visible_alias = "refine-principal-point"
    )]
    pub refine_principal_point: bool,
    /// Multi-view track refinement before the rounds.
    #[arg(
        long = "track_refinement",
        visible_alias = "track-refinement",
        value_enum,
        default_value = "patch"
    )]
    pub track_refinement: TrackRefinementArg,
    /// Run the track refinement before every round, not only the first.
    #[arg(
        long = "track_refinement_every_round",
        visible_alias = "track-refinement-every-round"
    )]
    pub track_refinement_every_round: bool,
    /// Which observation of a track the others are moved to agree with.
    #[arg(
        long = "patch_reference",
        visible_alias = "patch-reference",
        value_enum,
        default_value = "finest"
    )]
    pub patch_reference: ReferenceRule,
    /// Half size of the matched patch, pixels (window 2h+1).
    #[arg(
        long = "patch_half_window",
        visible_alias = "patch-half-window",
        default_value_t = 7
    )]
    pub patch_half_window: usize,
    /// Search radius of the patch matching, pixels; also the largest move.
    #[arg(
        long = "patch_search_radius",
        visible_alias = "patch-search-radius",
        default_value_t = 5
    )]
    pub patch_search_radius: usize,
    /// Smallest zero-normalised correlation for a move to be accepted.
    #[arg(
        long = "patch_min_correlation",
        visible_alias = "patch-min-correlation",
        default_value_t = 0.85
    )]
    pub patch_min_correlation: f64,
    /// Decoded images held in memory at once (8 bits per pixel each).
    #[arg(
        long = "patch_cached_images",
        visible_alias = "patch-cached-images",
        default_value_t = 16
    )]
    pub patch_cached_images: usize,
    /// Remove the images (alone or as a group) whose poses the model's verified pairs
    /// contradict, before the rounds (1, the default) or keep every image (0).
    #[arg(
        long = "image_check",
        visible_alias = "image-check",
        default_value_t = 1,
        value_parser = clap::value_parser!(u8).range(0..=1)
    )]
    pub image_check: u8,
    /// The image check's largest median epipolar distance of the verified matches of a
    /// pair the model's relative pose agrees with: pixels, or `auto` (measured on the
    /// database and a converged model).
    #[arg(
        long = "image_check_max_error",
        visible_alias = "image-check-max-error",
        default_value = "4",
        value_parser = parse_max_error
    )]
    pub image_check_max_error: MaxError,
    /// Robust loss of the bundle adjustment.
    #[arg(long, value_enum, default_value = "cauchy")]
    pub loss: LossArg,
    /// Scale of the robust loss, pixels.
    #[arg(
        long = "loss_scale",
        visible_alias = "loss-scale",
        default_value_t = 1.0
    )]
    pub loss_scale: f64,
    /// Iterations per bundle adjustment.
    #[arg(
        long = "max_iterations",
        visible_alias = "max-iterations",
        default_value_t = 100
    )]
    pub max_iterations: usize,
    /// Output model format.
    #[arg(
        long = "output_type",
        visible_alias = "output-type",
        value_enum,
        ignore_case = true,
        default_value = "BIN"
    )]
    pub output_type: ModelFormat,
    /// Write the per-round statistics as JSON to this file.
    #[arg(long = "stats_path", visible_alias = "stats-path")]
    pub stats_path: Option<PathBuf>,
    /// Replace an existing output folder (only if it holds nothing but model files)
    /// and statistics file.
    #[arg(long)]
    pub overwrite: bool,
}

impl RefineArgs {
    /// The library's options for these arguments.
    pub fn options(&self) -> RefineJobOptions {
        let mut refine = RefineOptions {
            thresholds_px: self.thresholds.clone(),
            track_refinement_every_round: self.track_refinement_every_round,
            ..RefineOptions::default()
        };
        refine.ba.max_iterations = self.max_iterations;
        refine.ba.loss = match self.loss {
            LossArg::Trivial => LossFunction::Trivial,
            LossArg::Huber => LossFunction::Huber {
                scale: self.loss_scale,
            },
            LossArg::Cauchy => LossFunction::Cauchy {
                scale: self.loss_scale,
            },
        };
        let intrinsics = if self.refine_principal_point {
            IntrinsicsMode::All
        } else if self.refine_intrinsics {
            IntrinsicsMode::Focal
        } else {
            self.intrinsics
        };
        let track_refinement = match self.track_refinement {
            TrackRefinementArg::Patch => Some(PatchRefineOptions {
                patch: PatchMatchOptions {
                    half_window: self.patch_half_window,
                    search_radius_px: self.patch_search_radius,
                    max_move_px: self.patch_search_radius as f64,
                    min_correlation: self.patch_min_correlation,
                    ..PatchMatchOptions::default()
                },
                reference: self.patch_reference,
                max_cached_images: self.patch_cached_images,
            }),
            TrackRefinementArg::None => None,
        };
        RefineJobOptions {
            database_path: self.database_path.clone(),
            image_path: self.image_path.clone(),
            input_path: self.input_path.clone(),
            output_path: self.output_path.clone(),
            refine,
            intrinsics,
            track_refinement,
            image_check: (self.image_check == 1).then_some(self.image_check_max_error),
            output_format: self.output_type,
            stats_path: self.stats_path.clone(),
            overwrite: self.overwrite,
        }
    }
}

/// `auto` or a number of pixels (checked positive by the job).
fn parse_max_error(s: &str) -> Result<MaxError, String> {
    if s == "auto" {
        return Ok(MaxError::Measured);
    }
    s.parse::<f64>()
        .map(MaxError::Pixels)
        .map_err(|_| format!("{s:?} is neither `auto` nor a number of pixels"))
}

pub fn run(args: RefineArgs) -> anyhow::Result<Outcome> {
    let progress = Arc::new(|line: &str| eprintln!("refine: {line}"));
    let report = run_refine_job(&args.options(), progress)?;
    print!("{}", report.to_table());
    eprintln!("refine: wrote {}", args.output_path.display());
    Ok(Outcome::Done)
}
