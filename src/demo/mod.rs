//! The demo workflow behind `tiepoint demo`: the aerial-ground comparison of COLMAP
//! SIFT and tiepoint on a rendered scene with exact ground truth.
//!
//! Steps (the CLI prints one progress line per step):
//! 1. render the seeded scene ([`crate::synthetic::export`]) into `WS/scene/`;
//! 2. COLMAP SIFT ([`workflow::run_sift`]): `feature_extractor` (one camera per folder,
//!    i.e. one for the aerial and one for the ground images, CPU),
//!    `exhaustive_matcher`, `mapper`, in `WS/sift/`;
//! 3. tiepoint ([`workflow::run_tiepoint`], [`workflow::run_refine`]), the README's
//!    pipeline as `colmap_scripts/pipeline.sh` runs it, in `WS/tiepoint/`:
//!    `tiepoint match --single_camera_per_folder` on `WS/scene/images` (exhaustive
//!    pairs; the same two cameras as SIFT's, SIMPLE_RADIAL, focal 1.2·max(w, h),
//!    principal point at the centre; extra match arguments from the demo's `-- ARGS`),
//!    one `colmap mapper` pass with [`workflow::PIPELINE_MAPPER_OPTIONS`] into
//!    `WS/tiepoint/sparse/`, then `tiepoint refine` of its largest model into
//!    `WS/tiepoint/refined/`;
//! 4. both methods' largest models evaluated against the ground truth ([`evaluate`]:
//!    camera centres aligned by a similarity, position and rotation errors,
//!    cloud-to-cloud distance to `gt_surface.ply`); the pictures and the report are
//!    drawn by [`figures`] and [`report`] on [`crate::report::raster`].
//!
//! Decisions (see `docs/decisions/310-demo-runs-the-readme-pipeline.md`):
//! - Both methods get the same images and the same camera grouping; SIFT's `mapper`
//!   runs with COLMAP's defaults: it is the baseline.
//! - tiepoint runs exactly what a user runs (the README's pipeline, `pipeline.sh`'s
//!   mapper options for every data set): the demo shows the tool, not a recipe with
//!   thresholds chosen on its own scene. Wrong pairs from repeated facade structure
//!   are `tiepoint match`'s to reject, not the demo's.
//! - The largest model (most registered images) of each mapper run is the one
//!   evaluated and refined.
//!
//! The report states both runs' options and every command run. Wall times are
//! measured per step on this machine, in this run. An existing non-empty workspace is refused unless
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
