//! Geometry: rigid transforms (`cam_from_world`), two-view estimators (essential
//! matrix by the five-point method, fundamental matrix by the 7/8-point methods, both
//! inside RANSAC), triangulation with cheirality, and least-squares similarity
//! alignment (Umeyama).
//!
//! Everything here works on plain arrays and nalgebra types and knows nothing of
//! COLMAP's files. Points called `normalized` are camera-plane coordinates
//! (`K^-1 x`, z = 1); points called `px` are pixels, whatever convention the caller
//! uses consistently for both images.
pub mod image_pose;
pub mod rigid3;
pub mod similarity;
pub mod triangulation;
pub mod two_view;
pub mod verify;
pub mod view_graph;

pub use rigid3::Rigid3;
pub use similarity::Sim3;
