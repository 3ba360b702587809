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
