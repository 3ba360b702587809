//! tiepoint: detector-free matching and post-mapper refinement for COLMAP.
//!
//! Layers, bottom to top (dependencies point downward; the rules are in
//! `ARCHITECTURE.md`):
//! - [`util`]: small shared helpers (seeded RNG, atomic writes, the LRU cache).
//! - [`colmap`]: COLMAP's database and sparse-model formats, camera models.
//! - [`geometry`]: rigid transforms, two-view estimators, triangulation, alignment.
//! - [`image`]: the 8-bit grey image, its grey conversion and the patch matcher,
//!   shared by the matcher and the refinement.
//! - [`synthetic`]: seeded scenes with exact ground truth for tests and benchmarks.
//! - [`eval`]: the paper's metrics against ground truth.
//! - [`tracks`]: per-pair matches to COLMAP keypoints and tracks (track connection).
//! - [`matcher`]: XFeat in Rust, detector-free matching, the match job.
//! - `gpu` (feature `gpu`): the matcher's compute on the GPU.
//! - [`refine`]: after the mapper: track refinement and bundle adjustment rounds.
//! - [`report`]: the demo's pictures (PNG) and Markdown report.
//! - [`demo`]: the demo workflow (render, COLMAP SIFT and tiepoint, evaluation).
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
