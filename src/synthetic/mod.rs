//! Seeded synthetic scenes with exact ground truth, shared by tests, benchmarks and
//! the demo.
//!
//! Three generators live here. [`render`] ray casts an aerial-ground scene into
//! images (procedural facades and ground, oblique aerial and street-level cameras)
//! with its ground truth cameras and surface: the input of the demo, where matchers
//! are compared on pixels. [`object`] ray casts a nearly symmetric temple on a dark
//! floor seen from a ring of cameras, the scene of the failure of symmetric
//! objects; [`city_grid`] lays out the large city (3 x 3 buildings on a grid of
//! streets, 200 views); [`export::SceneKind`] names the rendered scenes. [`scene`] is purely geometric (no images): 3D points sampled on a few box
//! "buildings" (facades and roofs) and on the ground plane, observed by aerial
//! oblique cameras high above and by ground cameras at street level, each group
//! with its own COLMAP camera models (some with lens distortion). Every observation
//! is an exact projection through the camera model (plus optional Gaussian pixel
//! noise), kept only where the point is visible: in front of the camera, inside
//! the image, facing the camera and not hidden behind any building.
//!
//! Decisions and assumptions:
//! - World frame: metres, `z` up, the ground is the plane `z = 0`, the scene is
//!   centred on the origin. Camera frames follow COLMAP (x right, y down, z forward).
//! - Pixel convention: COLMAP's, the centre of the first pixel is at (0.5, 0.5); a
//!   projection is inside the image when `0 <= x < width` and `0 <= y < height`.
//! - Everything is drawn from [`crate::util::rng::Rng`] in a fixed order, so a seed
//!   and an options struct give the same scene bit for bit on every platform.
//! - The ground truth is a [`crate::colmap::Reconstruction`]: every image with its
//!   keypoints (projections of the points it sees, in a seeded shuffled order, so
//!   that keypoint indices carry no meaning), and the points observed at least
//!   `min_track_length` times with their tracks. Points seen by fewer images stay as
//!   keypoints without a 3D point.
//! - Correspondences per image pair are the keypoint pairs that observe the same 3D
//!   point: one-to-one by construction, as COLMAP's mapper requires.
//!
//! [`database::write_scene_database`] writes a scene into a COLMAP database the way
//! a matcher would (cameras, images, keypoints, matches and the exact two-view
//! geometries), so that `colmap mapper` can be run on it.
pub mod city_grid;
pub mod database;
pub mod export;
pub mod object;
pub mod object_texture;
pub mod render;
pub mod render_texture;
pub mod scene;

pub use database::{
    write_scene_database, SceneDatabaseError, SceneDatabaseOptions, SceneDatabaseSummary,
};
pub use scene::{
    Building, CameraSpec, PairGeometry, Scene, SceneOptions, Surface, SurfacePoint, SyntheticError,
};

#[cfg(test)]
mod tests;
