//! The detector-free matcher.
//!
//! - [`network`]: XFeat's backbone and fine head in Rust (weights read from the
//!   `.pt` file, no Python at run time).
//! - [`preprocess`]: image loading, XFeat's grayscale, resizing to the network
//!   size with the exact per-axis scale back to original pixels.
//! - [`weights_path`]: where the weights are looked for.
//! - [`coarse`]: dense dual-softmax mutual-nearest-neighbour matching of two grids.
//! - [`fine`]: decoding the fine head's offsets into bidirectional sub-pixel matches.
//! - [`exif`]: the EXIF focal length prior of new cameras.
//! - [`options`], [`error`], [`compute`], [`rotation`], [`features`], [`scoring`],
//!   [`pair`]: one pair's matching (its options and searches, errors, the backend
//!   trait, rotated copies, cached features, candidate scores, `match_pair`).
//! - [`pair_selection`]: which pairs to match; [`store`] and [`ledger`]: what is kept
//!   beside the database; [`device`]: where the arithmetic runs; [`job`]: the match job;
//!   [`stage_time`]: its wall time by stage.
//!
//! Descriptor layout shared with coarse and fine matching: see
//! [`network::xfeat`] (cell `(i, j)` at `desc[(i * w8 + j) * 64 ..]`, raw,
//! not L2-normalised).
pub mod coarse;
pub mod compute;
pub mod device;
pub mod error;
pub mod exif;
pub mod features;
pub mod fine;
pub mod job;
pub mod ledger;
pub mod network;
pub mod options;
pub mod pair;
pub mod pair_selection;
pub mod preprocess;
pub mod retrieval;
pub mod rotation;
pub mod scoring;
pub mod shard;
pub mod stage_time;
pub mod store;
pub mod subpixel;
pub mod view_graph_mode;
pub mod weights_path;
