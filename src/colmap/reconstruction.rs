//! In-memory sparse model: cameras, images (with `cam_from_world` poses) and 3D points,
//! as COLMAP stores them in `cameras`, `images` and `points3D` (`.bin` / `.txt`).
use std::collections::BTreeMap;

use super::CameraModel;

/// COLMAP's "no 3D point" id in `.bin` files (`-1` in `.txt`).
pub const INVALID_POINT3D_ID: u64 = u64::MAX;

#[derive(Debug, Clone, PartialEq)]
pub struct Camera {
    pub camera_id: u32,
    pub model: CameraModel,
    pub width: u64,
    pub height: u64,
    /// Parameters in COLMAP's order for the model (focal first).
    pub params: Vec<f64>,
}

/// A keypoint of an image in a model: position in COLMAP pixels (first pixel centre
/// at 0.5, 0.5) and the 3D point it observes, if any.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point2D {
    pub xy: [f64; 2],
    pub point3d_id: Option<u64>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub image_id: u32,
    /// Rotation of `cam_from_world` as a unit quaternion (w, x, y, z), COLMAP's order.
    pub qvec: [f64; 4],
    /// Translation of `cam_from_world`.
    pub tvec: [f64; 3],
    pub camera_id: u32,
    pub name: String,
    pub points2d: Vec<Point2D>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct TrackElement {
    pub image_id: u32,
    pub point2d_idx: u32,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Point3D {
    pub point3d_id: u64,
    pub xyz: [f64; 3],
    pub rgb: [u8; 3],
    /// Mean reprojection error in pixels, as COLMAP stores it.
    pub error: f64,
    pub track: Vec<TrackElement>,
}

/// A sparse model. Maps are keyed by id, so iteration (and so every writer) is sorted.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Reconstruction {
    pub cameras: BTreeMap<u32, Camera>,
    pub images: BTreeMap<u32, Image>,
    pub points3d: BTreeMap<u64, Point3D>,
    /// Files of newer COLMAP versions (`rigs.bin`, `frames.bin`, ...) that tiepoint does
    /// not interpret: kept byte for byte and written back beside the model.
    pub extra_files: BTreeMap<String, Vec<u8>>,
}
