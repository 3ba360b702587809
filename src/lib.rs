//! tiepoint: detector-free matching and post-mapper refinement for COLMAP.
//!
//! Layers, bottom to top (dependencies point downward):
//! - [`util`]: small shared helpers (seeded RNG, atomic folder writes).
//! - [`colmap`]: COLMAP's database and sparse-model formats, camera models.
//! - [`geometry`]: rigid transforms, two-view estimators, triangulation, alignment.
//! - [`image`]: the 8-bit grey image, its grey conversions and the patch matcher,
//!   shared by the matcher and the refinement.
//! - [`synthetic`]: seeded scenes with exact ground truth for tests and benchmarks.
//! - [`eval`]: the paper's metrics against ground truth.
//! - [`tracks`]: per-pair matches to COLMAP keypoints and tracks (track connection).
//! - [`matcher`]: XFeat in Rust, detector-free matching.
//! - [`demo`]: the demo workflow (runs COLMAP and tiepoint, evaluates their models).
//! - [`report`]: the demo's pictures (PNG) and Markdown report.
//! - [`cli`]: one file per subcommand.
pub mod cli;
pub mod colmap;
pub mod demo;
pub mod eval;
pub mod geometry;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod image;
pub mod matcher;
pub mod refine;
pub mod report;
pub mod synthetic;
pub mod tracks;
pub mod util;
