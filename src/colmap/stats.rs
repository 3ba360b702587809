//! Model statistics, as `colmap model_analyzer` (3.8) reports them, plus the mean
//! reprojection error recomputed from the geometry.
//!
//! Definitions (COLMAP 3.8's `Reconstruction::Compute*`):
//! - observations: 2D points of (registered) images that observe a 3D point;
//! - mean track length: observations / 3D points (0 without points);
//! - mean observations per image: observations / registered images (0 without images);
//! - mean reprojection error: the mean of the per-point errors stored in the model,
//!   over points whose error is not −1 (COLMAP's "no error" mark); 0 when none.
//!
//! A COLMAP model holds only registered images, so registered images = images.
//!
//! The recomputed error follows COLMAP's `UpdatePoint3DErrors`: per point, the mean
//! over its track of the pixel distance between the observation and the projection
//! (`cam_from_world` with the normalised quaternion, then the camera model); 0 for an
//! empty track; an observation behind the camera (z < machine epsilon) counts
//! `sqrt(f64::MAX)` as in COLMAP. Then the mean over points, as above.
use serde::Serialize;

use super::camera_models::CameraModelError;
use super::Reconstruction;

/// What `tiepoint model_stats` reports; field names are the JSON keys.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelStats {
    pub num_cameras: usize,
    pub num_images: usize,
    pub num_registered_images: usize,
    pub num_points3d: usize,
    pub num_observations: usize,
    pub mean_track_length: f64,
    pub mean_observations_per_image: f64,
    /// COLMAP's figure: the mean of the stored per-point errors (pixels).
    pub mean_reprojection_error: f64,
    /// Recomputed from poses, points and cameras (pixels); `None` when it cannot be
    /// (see `recompute_error`).
    pub mean_reprojection_error_recomputed: Option<f64>,
    /// Why the recomputation failed, if it did.
    pub recompute_error: Option<String>,
    /// Observations behind their camera (each counted as COLMAP does).
    pub num_observations_behind_camera: usize,
}

/// Why the reprojection error could not be recomputed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StatsError {
    #[error("3D point {point3d_id}: track names image {image_id}, which is not in the model")]
    MissingImage { point3d_id: u64, image_id: u32 },
    #[error(
        "3D point {point3d_id}: track names 2D point {point2d_idx} of image {image_id}, \
         which has only {num_points2d}"
    )]
    MissingPoint2D {
        point3d_id: u64,
        image_id: u32,
        point2d_idx: u32,
        num_points2d: usize,
    },
    #[error("image {image_id}: camera {camera_id} is not in the model")]
    MissingCamera { image_id: u32, camera_id: u32 },
    #[error("camera {camera_id}: {source}")]
    Camera {
        camera_id: u32,
        source: CameraModelError,
    },
}

/// The reprojection error COLMAP assigns to an observation behind the camera.
pub fn behind_camera_error() -> f64 {
    f64::MAX.sqrt()
}

/// Rotates `p` by the quaternion (w, x, y, z), normalised first.
pub fn rotate(qvec: [f64; 4], p: [f64; 3]) -> [f64; 3] {
    let n = (qvec[0] * qvec[0] + qvec[1] * qvec[1] + qvec[2] * qvec[2] + qvec[3] * qvec[3]).sqrt();
    let (w, x, y, z) = (qvec[0] / n, qvec[1] / n, qvec[2] / n, qvec[3] / n);
    // v' = v + w * t + q x t, with t = 2 (q x v).
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let q = [x, y, z];
    let uv = cross(q, p);
    let uv = [uv[0] * 2.0, uv[1] * 2.0, uv[2] * 2.0];
    let quv = cross(q, uv);
    [
        p[0] + w * uv[0] + quv[0],
        p[1] + w * uv[1] + quv[1],
        p[2] + w * uv[2] + quv[2],
    ]
}

/// Per-point mean reprojection errors recomputed from the geometry, in point id order,
/// and the number of observations behind their camera.
pub fn recompute_point_errors(rec: &Reconstruction) -> Result<(Vec<f64>, usize), StatsError> {
    let mut errors = Vec::with_capacity(rec.points3d.len());
    let mut behind = 0;
    for point in rec.points3d.values() {
        if point.track.is_empty() {
            errors.push(0.0);
            continue;
        }
        let mut sum = 0.0;
        for el in &point.track {
            let image = rec
                .images
                .get(&el.image_id)
                .ok_or(StatsError::MissingImage {
                    point3d_id: point.point3d_id,
                    image_id: el.image_id,
                })?;
            let camera = rec
                .cameras
                .get(&image.camera_id)
                .ok_or(StatsError::MissingCamera {
                    image_id: image.image_id,
                    camera_id: image.camera_id,
                })?;
            let observed =
                image
                    .points2d
                    .get(el.point2d_idx as usize)
                    .ok_or(StatsError::MissingPoint2D {
                        point3d_id: point.point3d_id,
                        image_id: el.image_id,
                        point2d_idx: el.point2d_idx,
                        num_points2d: image.points2d.len(),
                    })?;
            let r = rotate(image.qvec, point.xyz);
            let point_in_cam = [
                r[0] + image.tvec[0],
                r[1] + image.tvec[1],
                r[2] + image.tvec[2],
            ];
            if point_in_cam[2] < f64::EPSILON {
                behind += 1;
                sum += behind_camera_error();
                continue;
            }
            let uv = [
                point_in_cam[0] / point_in_cam[2],
                point_in_cam[1] / point_in_cam[2],
            ];
            let xy = camera
                .model
                .img_from_cam(&camera.params, uv)
                .map_err(|source| StatsError::Camera {
                    camera_id: camera.camera_id,
                    source,
                })?;
            let dx = xy[0] - observed.xy[0];
            let dy = xy[1] - observed.xy[1];
            sum += (dx * dx + dy * dy).sqrt();
        }
        errors.push(sum / point.track.len() as f64);
    }
    Ok((errors, behind))
}

/// Mean of errors, skipping COLMAP's −1 "no error" mark; 0 when none is left.
fn mean_valid(errors: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = errors
        .filter(|&e| e != -1.0)
        .fold((0.0, 0usize), |(s, n), e| (s + e, n + 1));
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

impl ModelStats {
    /// Computes every statistic of `rec`.
    pub fn compute(rec: &Reconstruction) -> Self {
        let num_observations: usize = rec
            .images
            .values()
            .map(|im| {
                im.points2d
                    .iter()
                    .filter(|p| p.point3d_id.is_some())
                    .count()
            })
            .sum();
        let ratio = |n: usize, d: usize| if d == 0 { 0.0 } else { n as f64 / d as f64 };
        let (recomputed, recompute_error, behind) = match recompute_point_errors(rec) {
            Ok((errors, behind)) => (Some(mean_valid(errors.into_iter())), None, behind),
            Err(e) => (None, Some(e.to_string()), 0),
        };
        ModelStats {
            num_cameras: rec.cameras.len(),
            num_images: rec.images.len(),
            num_registered_images: rec.images.len(),
            num_points3d: rec.points3d.len(),
            num_observations,
            mean_track_length: ratio(num_observations, rec.points3d.len()),
            mean_observations_per_image: ratio(num_observations, rec.images.len()),
            mean_reprojection_error: mean_valid(rec.points3d.values().map(|p| p.error)),
            mean_reprojection_error_recomputed: recomputed,
            recompute_error,
            num_observations_behind_camera: behind,
        }
    }

    /// The report as text, in `colmap model_analyzer`'s order and wording.
    pub fn to_text(&self) -> String {
        let recomputed = match (
            self.mean_reprojection_error_recomputed,
            &self.recompute_error,
        ) {
            (Some(e), _) => format!("{e:.6}px"),
            (None, Some(why)) => format!("n/a ({why})"),
            (None, None) => "n/a".to_string(),
        };
        let mut s = format!(
            "Cameras: {}\nImages: {}\nRegistered images: {}\nPoints: {}\nObservations: {}\n\
             Mean track length: {:.6}\nMean observations per image: {:.6}\n\
             Mean reprojection error: {:.6}px\nMean reprojection error (recomputed): {}\n",
            self.num_cameras,
            self.num_images,
            self.num_registered_images,
            self.num_points3d,
            self.num_observations,
            self.mean_track_length,
            self.mean_observations_per_image,
            self.mean_reprojection_error,
            recomputed
        );
        if self.num_observations_behind_camera > 0 {
            s.push_str(&format!(
                "Observations behind their camera: {}\n",
                self.num_observations_behind_camera
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::{Camera, CameraModel, Image, Point2D, Point3D, TrackElement};

    #[test]
    fn rotation_by_quarter_turn_about_z() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = rotate([h, 0.0, 0.0, h], [1.0, 0.0, 0.0]);
        assert!((r[0]).abs() < 1e-15 && (r[1] - 1.0).abs() < 1e-15 && r[2].abs() < 1e-15);
        // Not normalised: same rotation.
        let r2 = rotate([2.0 * h, 0.0, 0.0, 2.0 * h], [1.0, 0.0, 0.0]);
        assert!((r2[1] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn counts_and_recomputed_error_by_hand() {
        let mut rec = Reconstruction::default();
        rec.cameras.insert(
            1,
            Camera {
                camera_id: 1,
                model: CameraModel::SimplePinhole,
                width: 100,
                height: 100,
                params: vec![100.0, 50.0, 50.0],
            },
        );
        // The point (0, 0, 2) projects to (50, 50); observations 3 px and 4 px off.
        for (id, xy) in [(1u32, [53.0, 50.0]), (2, [50.0, 54.0])] {
            rec.images.insert(
                id,
                Image {
                    image_id: id,
                    qvec: [1.0, 0.0, 0.0, 0.0],
                    tvec: [0.0, 0.0, 0.0],
                    camera_id: 1,
                    name: format!("{id}.png"),
                    points2d: vec![
                        Point2D {
                            xy,
                            point3d_id: Some(7),
                        },
                        Point2D {
                            xy: [0.0, 0.0],
                            point3d_id: None,
                        },
                    ],
                },
            );
        }
        rec.points3d.insert(
            7,
            Point3D {
                point3d_id: 7,
                xyz: [0.0, 0.0, 2.0],
                rgb: [1, 2, 3],
                error: 1.25,
                track: vec![
                    TrackElement {
                        image_id: 1,
                        point2d_idx: 0,
                    },
                    TrackElement {
                        image_id: 2,
                        point2d_idx: 0,
                    },
                ],
            },
        );
        rec.points3d.insert(
            8,
            Point3D {
                point3d_id: 8,
                xyz: [0.0; 3],
                rgb: [0; 3],
                error: -1.0,
                track: vec![],
            },
        );
        let s = ModelStats::compute(&rec);
        assert_eq!(
            (s.num_images, s.num_points3d, s.num_observations),
            (2, 2, 2)
        );
        assert_eq!(s.mean_track_length, 1.0);
        assert_eq!(s.mean_observations_per_image, 1.0);
        assert_eq!(s.mean_reprojection_error, 1.25);
        // Point 7: (3 + 4) / 2; point 8: empty track counts 0.
        assert_eq!(s.mean_reprojection_error_recomputed, Some(1.75));
    }
}
