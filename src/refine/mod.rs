//! Refinement after the mapper (the paper's §3.2.2): rounds of bundle adjustment,
//! observation filtering and track repair at decreasing reprojection thresholds.
//!
//! One round at threshold `t` (default rounds: 1.5 px, then 1.0 px, the paper's):
//! 1. bundle adjustment ([`ba`]) of poses and points (and intrinsics on request);
//! 2. drop observations whose reprojection error exceeds `t`, and points left with
//!    fewer than two observations ([`filter`]);
//! 3. re-triangulate the points that lost observations, merge 3D points whose tracks
//!    reproject within `t` into each other's images;
//! 4. bundle adjustment again, then the filter of step 2 once more, so that every
//!    observation the round hands on is within `t`.
//!
//! Bundle adjustment defaults ([`ba::BaOptions`]): Cauchy loss with a 1 px scale,
//! intrinsics constant (focal length and distortion with `refine_intrinsics`), the
//! gauge fixed as COLMAP fixes it.
//!
//! Statistics (the paper's Table 8: 3D points, mean reprojection error, plus
//! observations) are taken of the input and after every round. The mean
//! reprojection error is COLMAP's: the mean over 3D points of each point's mean
//! reprojection error over its track.
//!
//! Multi-view track refinement (moving 2D observations to sub-pixel agreement on
//! image features) is a separate step: anything implementing [`TrackRefinement`] is
//! run on the model before the first round, and with
//! [`RefineOptions::track_refinement_every_round`] before every round (track and
//! geometric refinement alternate, as in Detector-free SfM; later passes warp with
//! the cameras of the previous round). [`track`] holds the patch-based refiner.
//!
//! Around it: [`job`] is the `tiepoint refine` job (read, check with [`inputs`],
//! choose the intrinsics with [`intrinsics`], refine, write a new model); [`pair_check`] judges a database's verified pairs
//! against a model and [`prune`] writes a database copy without the contradicted
//! ones (`tiepoint prune_pairs`); [`image_check`] removes the registered images whose
//! pose those pairs contradict, before refinement.
pub mod ba;
pub mod filter;
pub mod image_check;
pub mod inputs;
pub mod intrinsics;
pub mod job;
pub mod pair_check;
pub mod prune;
pub mod track;

use serde::Serialize;

use crate::colmap::camera_models::CameraModelError;
use crate::colmap::Reconstruction;

use ba::{BaError, BaOptions, BaSummary};

/// A step that moves 2D observations of the model's tracks (e.g. to multi-view
/// consistency on image features) before geometric refinement.
pub trait TrackRefinement: Sync {
    /// Short name for progress lines and errors.
    fn name(&self) -> &str;
    /// Refines the observations of `rec` in place; returns how many moved.
    fn refine_tracks(
        &self,
        rec: &mut Reconstruction,
    ) -> Result<usize, Box<dyn std::error::Error + Send + Sync>>;
    /// Statistics of the last call, for the round's record. Default: none.
    fn last_details(&self) -> Option<serde_json::Value> {
        None
    }
}

/// Options of [`refine`]; each field says its default.
#[derive(Debug, Clone, PartialEq)]
pub struct RefineOptions {
    /// Reprojection threshold of each round, pixels. Default: `[1.5, 1.0]`.
    pub thresholds_px: Vec<f64>,
    /// Bundle adjustment options. Default: [`BaOptions::default`].
    pub ba: BaOptions,
    /// Re-triangulate points that lost observations. Default: true.
    pub retriangulate: bool,
    /// Merge 3D points whose tracks agree. Default: true.
    pub merge_tracks: bool,
    /// Run the track refinement step before every round, not only the first.
    /// Default: false (a second pass gains little for its time; see
    /// docs/decisions/202-track-refinement-passes-and-radius.md).
    pub track_refinement_every_round: bool,
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self {
            thresholds_px: vec![1.5, 1.0],
            ba: BaOptions::default(),
            retriangulate: true,
            merge_tracks: true,
            track_refinement_every_round: false,
        }
    }
}

impl RefineOptions {
    /// Checks the options (as COLMAP's `Options::Check`): at least one round, every
    /// threshold a positive number of pixels, and the bundle adjustment's options.
    pub fn check(&self) -> Result<(), RefineError> {
        if self.thresholds_px.is_empty() {
            return Err(RefineError::NoRounds);
        }
        if let Some(&value) = self
            .thresholds_px
            .iter()
            .find(|t| !(t.is_finite() && **t > 0.0))
        {
            return Err(RefineError::InvalidThreshold { value });
        }
        self.ba.check()?;
        Ok(())
    }
}

/// What can go wrong refining; each variant names the item.
#[derive(Debug, thiserror::Error)]
pub enum RefineError {
    #[error(transparent)]
    Ba(#[from] BaError),
    #[error("image {image_id} is named by a track but is not in the model")]
    MissingImage { image_id: u32 },
    #[error("image {image_id}: camera {camera_id} is not in the model")]
    MissingCamera { image_id: u32, camera_id: u32 },
    #[error("image {image_id} has no 2D point {point2d_idx}")]
    MissingPoint2D { image_id: u32, point2d_idx: u32 },
    #[error("camera {camera_id}: {source}")]
    Camera {
        camera_id: u32,
        source: CameraModelError,
    },
    #[error("refinement thresholds: at least one round is needed")]
    NoRounds,
    #[error("refinement thresholds: {value} is not a positive number of pixels")]
    InvalidThreshold { value: f64 },
    #[error("track refinement '{name}': {source}")]
    TrackRefinement {
        name: String,
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// The model's figures at one point of the pipeline (a row of Table 8).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelFigures {
    pub num_registered_images: usize,
    pub num_points3d: usize,
    pub num_observations: usize,
    pub mean_track_length: f64,
    /// COLMAP's: mean over points of the per-point mean error (pixels).
    pub mean_reprojection_error_px: f64,
}

impl ModelFigures {
    /// Figures of `rec`, recomputing every point's error first.
    pub fn of(rec: &mut Reconstruction) -> Result<Self, RefineError> {
        filter::update_point_errors(rec)?;
        let num_observations: usize = rec.points3d.values().map(|p| p.track.len()).sum();
        let num_points3d = rec.points3d.len();
        let mean = |sum: f64, n: usize| if n == 0 { 0.0 } else { sum / n as f64 };
        Ok(Self {
            num_registered_images: rec.images.len(),
            num_points3d,
            num_observations,
            mean_track_length: mean(num_observations as f64, num_points3d),
            mean_reprojection_error_px: mean(
                rec.points3d.values().map(|p| p.error).sum(),
                num_points3d,
            ),
        })
    }
}

/// One round's record.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RoundReport {
    /// 1-based round number.
    pub round: usize,
    pub threshold_px: f64,
    /// The track refinement pass run before this round's bundle adjustments.
    pub track_refinement: Option<TrackRefinementPass>,
    /// The two bundle adjustments of the round.
    pub bundle_adjustments: Vec<BaSummary>,
    pub observations_removed: usize,
    pub points_removed: usize,
    pub points_retriangulated: usize,
    pub points_merged: usize,
    /// The model after the round.
    pub after: ModelFigures,
}

/// One pass of a [`TrackRefinement`] step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrackRefinementPass {
    pub name: String,
    pub moved: usize,
    /// What the step reports of itself ([`TrackRefinement::last_details`]).
    pub details: Option<serde_json::Value>,
}

/// Everything [`refine`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RefineReport {
    pub input: ModelFigures,
    /// Name and count of moved observations of the track refinement (all passes),
    /// if one ran.
    pub track_refinement: Option<(String, usize)>,
    pub rounds: Vec<RoundReport>,
    /// How `--intrinsics auto` chose the intrinsics, when it ran.
    pub intrinsics: Option<intrinsics::IntrinsicsDecision>,
    /// Images the image check removed before the rounds, in order ([`image_check`]).
    pub removed_images: Vec<image_check::RemovedImage>,
    /// The image check's threshold (pixels), when it ran.
    pub image_check_max_error_px: Option<f64>,
    /// How that threshold was measured, when it was ([`image_check::measure_max_error`]).
    pub image_check_measured: Option<image_check::MeasuredMaxError>,
}

impl RefineReport {
    /// Table 8 as text: one row for the input and one per round.
    pub fn to_table(&self) -> String {
        let mut out = String::from(
            "stage            threshold  images  3D points  observations  track length  mean reproj (px)  obs moved\n",
        );
        let row = |label: &str, threshold: String, f: &ModelFigures, moved: String| {
            format!(
                "{label:<16} {threshold:>9}  {:>6}  {:>9}  {:>12}  {:>12.3}  {:>16.4}  {moved:>9}\n",
                f.num_registered_images,
                f.num_points3d,
                f.num_observations,
                f.mean_track_length,
                f.mean_reprojection_error_px
            )
        };
        out.push_str(&row("input", "-".into(), &self.input, "-".into()));
        for r in &self.rounds {
            out.push_str(&row(
                &format!("round {}", r.round),
                format!("{} px", r.threshold_px),
                &r.after,
                r.track_refinement
                    .as_ref()
                    .map_or("-".into(), |p| p.moved.to_string()),
            ));
        }
        out
    }
}

/// Refines `rec` in place (see the module docs). `progress` receives one line per
/// step.
pub fn refine(
    rec: &mut Reconstruction,
    options: &RefineOptions,
    track_refinement: Option<&dyn TrackRefinement>,
    progress: &mut dyn FnMut(&str),
) -> Result<RefineReport, RefineError> {
    options.check()?;
    let input = ModelFigures::of(rec)?;
    progress(&format!(
        "input: {} images, {} 3D points, {} observations, mean reprojection error {:.4} px",
        input.num_registered_images,
        input.num_points3d,
        input.num_observations,
        input.mean_reprojection_error_px
    ));
    let mut total_moved: Option<(String, usize)> = None;
    let mut rounds = Vec::new();
    for (k, &threshold) in options.thresholds_px.iter().enumerate() {
        let round = k + 1;
        let pass = match track_refinement {
            Some(step) if k == 0 || options.track_refinement_every_round => {
                progress(&format!(
                    "round {round}: track refinement ({})",
                    step.name()
                ));
                let moved =
                    step.refine_tracks(rec)
                        .map_err(|source| RefineError::TrackRefinement {
                            name: step.name().to_string(),
                            source,
                        })?;
                let total = total_moved.get_or_insert_with(|| (step.name().to_string(), 0));
                total.1 += moved;
                Some(TrackRefinementPass {
                    name: step.name().to_string(),
                    moved,
                    details: step.last_details(),
                })
            }
            _ => None,
        };
        let mut bundle_adjustments = Vec::new();
        let mut ba_step = |rec: &mut Reconstruction,
                           which: &str,
                           progress: &mut dyn FnMut(&str)|
         -> Result<(), RefineError> {
            progress(&format!(
                "round {round} ({threshold} px): bundle adjustment {which}"
            ));
            let s = ba::bundle_adjust(rec, &options.ba)?;
            progress(&format!(
                "round {round}: {} images, {} points, {} observations: rms {:.4} -> {:.4} px in {} iterations ({:?}), {:.2} s",
                s.num_images, s.num_points, s.num_observations, s.initial_rms_px, s.final_rms_px,
                s.iterations, s.termination, s.seconds
            ));
            bundle_adjustments.push(s);
            Ok(())
        };
        ba_step(rec, "1/2", progress)?;
        let first = filter::filter_observations(rec, threshold)?;
        let points_retriangulated = if options.retriangulate {
            filter::retriangulate(rec, &first.points_shortened)?
        } else {
            0
        };
        let points_merged = if options.merge_tracks {
            filter::merge_tracks(rec, threshold)?
        } else {
            0
        };
        progress(&format!(
            "round {round}: removed {} observations and {} points, re-triangulated {points_retriangulated}, merged {points_merged}",
            first.observations_removed, first.points_removed
        ));
        ba_step(rec, "2/2", progress)?;
        let second = filter::filter_observations(rec, threshold)?;
        let after = ModelFigures::of(rec)?;
        progress(&format!(
            "round {round}: {} 3D points, {} observations, mean reprojection error {:.4} px",
            after.num_points3d, after.num_observations, after.mean_reprojection_error_px
        ));
        rounds.push(RoundReport {
            round,
            threshold_px: threshold,
            track_refinement: pass,
            bundle_adjustments,
            observations_removed: first.observations_removed + second.observations_removed,
            points_removed: first.points_removed + second.points_removed,
            points_retriangulated,
            points_merged,
            after,
        });
    }
    Ok(RefineReport {
        input,
        track_refinement: total_moved,
        rounds,
        intrinsics: None,
        removed_images: Vec::new(),
        image_check_max_error_px: None,
        image_check_measured: None,
    })
}
