//! COLMAP's on-disk formats: the SQLite database, sparse models (`.bin`/`.txt`),
//! and the camera models with their projection functions.
//!
//! Pixel convention (COLMAP's, used everywhere in tiepoint): the centre of the
//! first pixel is at (0.5, 0.5).
pub mod camera_models;
pub mod database;
pub mod model;
pub mod reconstruction;
pub mod stats;

pub use camera_models::CameraModel;
pub use reconstruction::{Camera, Image, Point2D, Point3D, Reconstruction, TrackElement};

/// COLMAP's mapper ignores a pair with fewer verified matches than this
/// (`--Mapper.min_num_matches`, default 15).
pub const MAPPER_MIN_NUM_MATCHES: usize = 15;

/// COLMAP's focal length for an image without a prior: 1.2 · max(width, height).
pub fn default_focal_length(width: u64, height: u64) -> f64 {
    1.2 * width.max(height) as f64
}
