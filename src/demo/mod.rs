//! The demo workflow behind `tiepoint demo`: the aerial-ground comparison of COLMAP
//! SIFT and tiepoint on a rendered scene with exact ground truth.
//!
//! Steps (the CLI prints one progress line per step):
//! 1. render the seeded scene ([`crate::synthetic::export`]) into `WS/scene/`;
//! 2. COLMAP SIFT ([`workflow::run_sift`]): `feature_extractor` (one camera per folder,
//!    i.e. one for the aerial and one for the ground images, CPU),
//!    `exhaustive_matcher`, `mapper`, in `WS/sift/`;
//! 3. tiepoint ([`workflow::run_tiepoint`]): the database gets the same two cameras
//!    ([`workflow::create_cameras`]: SIMPLE_RADIAL, focal 1.2·max(w, h), principal
//!    point at the centre, what `feature_extractor` creates without EXIF), then
//!    `tiepoint match` (exhaustive pairs, `--max_image_size` = the image size), a first
//!    `colmap mapper` pass on the strongest pairs ([`workflow::STRONG_PASS_OPTIONS`],
//!    into `WS/tiepoint/strong/`), `tiepoint prune_pairs` against its models (into
//!    `WS/tiepoint/pruned.db`), `colmap mapper` on the pruned copy (into
//!    `WS/tiepoint/second/`), `tiepoint prune_pairs --reverify_max_error 2` against
//!    that model (into `WS/tiepoint/reverified.db`), `colmap mapper` on the
//!    re-verified copy (into `WS/tiepoint/sparse/`), `tiepoint refine`, in
//!    `WS/tiepoint/`;
//! 4. both methods' largest models evaluated against the ground truth ([`evaluate`]:
//!    camera centres aligned by a similarity, position and rotation errors,
//!    cloud-to-cloud distance to `gt_surface.ply`); the pictures and the report are
//!    drawn by [`figures`] and [`report`] on [`crate::report::raster`].
//!
//! Decisions (the measurements behind each: see
//! `docs/decisions/300-demo-three-mapper-passes.md`):
//! - Both methods get the same images and the same camera grouping; SIFT's `mapper`
//!   runs with COLMAP's defaults: it is the baseline.
//! - tiepoint maps three times, because dense matching gives wrong pairs (windows of
//!   one facade matched to the next) a few hundred verified matches, which COLMAP's
//!   defaults accept.
//! - First pass, [`workflow::STRONG_PASS_OPTIONS`]: only pairs of 300 or more verified
//!   matches, which were all right on the seeds measured.
//! - `tiepoint prune_pairs` drops the pairs whose verified matches lie more than 4 px
//!   (median) off the epipolar lines of a first-pass model.
//! - Second pass on the pruned copy, [`workflow::TIEPOINT_MAPPER_OPTIONS`]: thresholds
//!   for dense sub-pixel matches (100 verified matches a pair, 60 pose inliers within
//!   4 px, observations above 2 px filtered).
//! - `tiepoint prune_pairs --reverify_max_error` ([`workflow::REVERIFY_MAX_ERROR`],
//!   2 px) on the second pass's model: the pairs it contradicts get their raw matches
//!   near its epipolar lines instead.
//! - Third pass on the re-verified copy, [`workflow::REVERIFIED_PASS_OPTIONS`]: as the
//!   second with COLMAP's 30 pose inliers, since only pairs of images the second model
//!   lacks can still be wrong.
//!
//! The report states both runs' options. Wall times are measured per step on this
//! machine, in this run. An existing non-empty workspace is refused unless
//! `--overwrite`, which replaces only what the demo writes ([`workflow::OUTPUTS`]).
use std::path::PathBuf;
use std::process::ExitStatus;

use crate::colmap::database::DatabaseError;
use crate::colmap::model::ModelError;
use crate::eval::gt::GtError;
use crate::eval::model::ModelEvalError;

pub mod evaluate;
pub mod figures;
pub mod report;
pub mod workflow;

/// What can go wrong in the demo's workflow.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    #[error("{}: exists and is not a folder", .0.display())]
    NotAFolder(PathBuf),
    #[error(
        "{}: exists and is not empty; pass --overwrite to replace an earlier demo's outputs",
        .0.display()
    )]
    NotEmpty(PathBuf),
    /// A file-system step (`action` is "reading", "creating", ...) failed on `path`.
    #[error("{action} {}", path.display())]
    Io {
        action: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(
        "cannot run colmap ({}): {error}; install it (apt-get install -y colmap) or pass --colmap_path",
        path.display()
    )]
    NoColmap {
        path: PathBuf,
        error: std::io::Error,
    },
    /// A program of a step exited with a failure.
    #[error("{} {step} exited with {status}; see {}", program.display(), log.display())]
    StepFailed {
        program: PathBuf,
        step: String,
        status: ExitStatus,
        log: PathBuf,
    },
    #[error("creating {}", path.display())]
    CreateDatabase {
        path: PathBuf,
        #[source]
        source: DatabaseError,
    },
    #[error(transparent)]
    Database(#[from] DatabaseError),
    #[error("reading {}", path.display())]
    ReadModel {
        path: PathBuf,
        #[source]
        source: ModelError,
    },
    #[error("reading {}", path.display())]
    ReadGroundTruth {
        path: PathBuf,
        #[source]
        source: GtError,
    },
    #[error("evaluating {}", path.display())]
    Evaluate {
        path: PathBuf,
        #[source]
        source: ModelEvalError,
    },
    #[error(transparent)]
    Align(ModelEvalError),
}

/// A closure for `map_err` naming the action and path of a failed file-system call.
pub(crate) fn io_error(
    action: &'static str,
    path: &std::path::Path,
) -> impl FnOnce(std::io::Error) -> DemoError {
    let path = path.to_path_buf();
    move |source| DemoError::Io {
        action,
        path,
        source,
    }
}

/// `error` and its sources joined by ": ", as `anyhow` prints an error with `{:#}`.
pub fn error_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(e) = source {
        text.push_str(": ");
        text.push_str(&e.to_string());
        source = e.source();
    }
    text
}
