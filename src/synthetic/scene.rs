//! The scene generator: buildings, surface points, cameras, visibility, tracks.
//!
//! See the parent module for the conventions. Visibility of a point in an image is
//! decided on the exact (noise-free) projection: the point is at least
//! [`NEAR_PLANE`] in front of the camera, its surface faces the camera at an angle
//! of incidence below `max_incidence_deg`, the segment from the point to the camera
//! centre crosses no building, its normalised image coordinates stay inside the
//! radius where the lens model is monotonic, and the projection lands inside the
//! image. With pixel noise the noisy keypoint must also stay inside the image.
use std::collections::BTreeMap;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

use crate::colmap::{Camera, CameraModel, Image, Point2D, Point3D, Reconstruction, TrackElement};
use crate::util::rng::Rng;

/// Points closer than this to the camera plane (metres along the optical axis) are
/// not visible.
pub const NEAR_PLANE: f64 = 0.1;

/// How many random placements a building may take before the options are judged
/// impossible (too many or too large buildings for the area).
const MAX_PLACEMENT_ATTEMPTS: usize = 10_000;

/// What can go wrong while building a synthetic scene.
#[derive(Debug, thiserror::Error)]
pub enum SyntheticError {
    /// An option is out of its documented range.
    #[error("invalid synthetic scene option `{field}`: {reason}")]
    InvalidOption { field: String, reason: String },
    /// A camera model the generator cannot project through.
    #[error("synthetic scene option `{field}`: camera model {model} is not known to COLMAP 3.8 (ids 0-10), so it cannot be projected")]
    UnsupportedModel { field: String, model: &'static str },
    /// Random placement failed (the buildings do not fit in the area).
    #[error("could not place {what} after {attempts} attempts; enlarge `scene_half_extent` or use fewer or smaller buildings")]
    Placement { what: String, attempts: usize },
    /// A camera centre lies inside (or within half a metre of) a building.
    #[error("camera of image {image_name} is inside building {building}; move the camera ring (`ground_ring_radius`) out of the buildings")]
    CameraInsideBuilding { image_name: String, building: usize },
    /// An image id that is not in the scene.
    #[error("image id {image_id} is not in the synthetic scene")]
    UnknownImage { image_id: u32 },
    /// An image whose camera is missing from the scene's reconstruction.
    #[error(
        "image {image_id} of the synthetic scene refers to camera {camera_id}, which it lacks"
    )]
    MissingCamera { image_id: u32, camera_id: u32 },
}

/// A camera of the scene: a COLMAP model with its size and parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpec {
    /// COLMAP camera model, one of those COLMAP 3.8 knows (ids 0–10).
    pub model: CameraModel,
    /// Image width in pixels.
    pub width: u64,
    /// Image height in pixels.
    pub height: u64,
    /// Parameters in COLMAP's order for the model (focal length(s), principal point in
    /// COLMAP pixels, then distortion).
    pub params: Vec<f64>,
}

impl CameraSpec {
    /// Checks the model is one COLMAP 3.8 can project with (ids 0–10), the parameter
    /// count, the size, positive focal lengths, and a lens that is monotonic out to
    /// [`CameraSpec::max_normalized_radius`] (towards each image corner, the projected
    /// distance from the principal point must grow with the normalised radius).
    pub fn check(&self, field: &str) -> Result<(), SyntheticError> {
        let invalid = |reason: String| SyntheticError::InvalidOption {
            field: field.to_string(),
            reason,
        };
        if !self.model.known_to_colmap_3_8() {
            return Err(SyntheticError::UnsupportedModel {
                field: field.to_string(),
                model: self.model.name(),
            });
        }
        if self.params.len() != self.model.num_params() {
            return Err(invalid(format!(
                "{} takes {} parameters, got {}",
                self.model.name(),
                self.model.num_params(),
                self.params.len()
            )));
        }
        if self.params.iter().any(|p| !p.is_finite()) {
            return Err(invalid("parameters must be finite".into()));
        }
        if self.width == 0 || self.height == 0 {
            return Err(invalid(format!(
                "image size {}x{} must be positive",
                self.width, self.height
            )));
        }
        let k = self.calibration();
        if k[(0, 0)] <= 0.0 || k[(1, 1)] <= 0.0 {
            return Err(invalid("focal lengths must be positive".into()));
        }
        let Some((directions, corner_radius)) = self.corner_directions_and_radius() else {
            return Err(invalid("the image corners cannot be unprojected".into()));
        };
        let r_max = 1.25 * corner_radius;
        let (cx, cy) = (k[(0, 2)], k[(1, 2)]);
        let steps = 200;
        for dir in directions {
            let mut previous = 0.0;
            for i in 1..=steps {
                let r = r_max * i as f64 / steps as f64;
                let uv = [dir[0] * r, dir[1] * r];
                let xy = self
                    .model
                    .img_from_cam(&self.params, uv)
                    .map_err(|e| invalid(e.to_string()))?;
                let distance = (xy[0] - cx).hypot(xy[1] - cy);
                if !(distance > previous) {
                    return Err(invalid(format!(
                        "the lens folds over at normalised radius {r:.3}, inside 1.25 times the image corners"
                    )));
                }
                previous = distance;
            }
        }
        Ok(())
    }

    /// The pinhole part of the model as a calibration matrix (pixels from normalised
    /// coordinates, distortion left out).
    pub fn calibration(&self) -> Matrix3<f64> {
        let p = &self.params;
        let fi = self.model.focal_length_idxs().unwrap_or(&[0]);
        let ci = self.model.principal_point_idxs().unwrap_or(&[1, 2]);
        let get = |i: usize| p.get(i).copied().unwrap_or(f64::NAN);
        let fx = get(fi[0]);
        let fy = get(*fi.last().unwrap_or(&0));
        Matrix3::new(fx, 0.0, get(ci[0]), 0.0, fy, get(ci[1]), 0.0, 0.0, 1.0)
    }

    /// Unit directions (in normalised coordinates) towards the four image corners, and
    /// the largest normalised radius of a corner; `None` when a corner cannot be
    /// unprojected.
    fn corner_directions_and_radius(&self) -> Option<(Vec<[f64; 2]>, f64)> {
        let (w, h) = (self.width as f64, self.height as f64);
        let mut directions = Vec::with_capacity(4);
        let mut r_max: f64 = 0.0;
        for corner in [[0.0, 0.0], [w, 0.0], [0.0, h], [w, h]] {
            let uv = self.model.cam_from_img(&self.params, corner).ok()?;
            let r = uv[0].hypot(uv[1]);
            if !r.is_finite() || r <= 0.0 {
                return None;
            }
            directions.push([uv[0] / r, uv[1] / r]);
            r_max = r_max.max(r);
        }
        Some((directions, r_max))
    }

    /// 1.25 times the normalised radius of the farthest image corner: points beyond it
    /// are never in view (and would risk folding back in through the distortion).
    pub fn max_normalized_radius(&self) -> f64 {
        self.corner_directions_and_radius()
            .map(|(_, r)| 1.25 * r)
            .unwrap_or(0.0)
    }

    /// Projects a point given in this camera's frame to COLMAP pixels through
    /// [`CameraModel::project`], or `None` when it is closer than [`NEAR_PLANE`] or
    /// beyond [`CameraSpec::max_normalized_radius`]. The result may lie outside the
    /// image.
    pub fn project(&self, point_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        self.project_within(point_in_cam, self.max_normalized_radius())
    }

    /// [`CameraSpec::project`] with the radius limit given (it costs four
    /// unprojections to compute).
    fn project_within(&self, point_in_cam: &Vector3<f64>, r_max: f64) -> Option<Vector2<f64>> {
        if point_in_cam.z < NEAR_PLANE {
            return None;
        }
        let u = point_in_cam.x / point_in_cam.z;
        let v = point_in_cam.y / point_in_cam.z;
        if u * u + v * v > r_max * r_max {
            return None;
        }
        self.model
            .project(
                &self.params,
                [point_in_cam.x, point_in_cam.y, point_in_cam.z],
            )
            .map(|[x, y]| Vector2::new(x, y))
    }

    fn contains(&self, xy: &Vector2<f64>) -> bool {
        xy.x >= 0.0 && xy.y >= 0.0 && xy.x < self.width as f64 && xy.y < self.height as f64
    }

    fn to_camera(&self, camera_id: u32) -> Camera {
        Camera {
            camera_id,
            model: self.model,
            width: self.width,
            height: self.height,
            params: self.params.clone(),
        }
    }
}

/// Options of a synthetic scene. [`SceneOptions::default`] is the scene the tests and
/// the demo use: 4 buildings, 8 aerial and 12 ground images, 5 camera models.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneOptions {
    /// Seed of every random draw.
    pub seed: u64,
    /// Number of box buildings, placed at random without overlap within
    /// `building_area_radius` of the origin.
    pub num_buildings: usize,
    /// Buildings' footprint centres lie within this radius of the origin (metres).
    pub building_area_radius: f64,
    /// Range of a building's footprint side lengths, `[min, max]` (metres).
    pub building_size: [f64; 2],
    /// Range of building heights, `[min, max]` (metres).
    pub building_height: [f64; 2],
    /// Points sampled on each building's four facades and roof, by area.
    pub points_per_building: usize,
    /// Points sampled on the ground outside the buildings.
    pub num_ground_points: usize,
    /// Ground points cover the square `[-scene_half_extent, scene_half_extent]^2` (metres).
    pub scene_half_extent: f64,
    /// Number of aerial images, on a ring around the scene at `aerial_altitude`, each
    /// looking at the scene centre.
    pub num_aerial_images: usize,
    /// Height of the aerial cameras above the ground (metres).
    pub aerial_altitude: f64,
    /// Angle of the aerial optical axes from the nadir (degrees, in `[0, 80]`).
    pub aerial_tilt_deg: f64,
    /// Aerial images are rolled about their optical axis by a uniform angle in
    /// `[-aerial_roll_deg, aerial_roll_deg]` (a drone's yaw relative to its course).
    pub aerial_roll_deg: f64,
    /// Number of ground images, on a ring of radius `ground_ring_radius` at street
    /// level, each looking roughly at the scene centre.
    pub num_ground_images: usize,
    /// Radius of the ring of ground cameras (metres).
    pub ground_ring_radius: f64,
    /// Height of the ground cameras above the ground (metres).
    pub ground_camera_height: f64,
    /// Cameras of the aerial images, assigned in turn (image i gets camera i mod n).
    pub aerial_cameras: Vec<CameraSpec>,
    /// Cameras of the ground images, assigned in turn.
    pub ground_cameras: Vec<CameraSpec>,
    /// Standard deviation of the Gaussian noise added to each keypoint coordinate
    /// (pixels; 0 for exact projections).
    pub pixel_noise_std: f64,
    /// A point becomes a 3D point of the ground truth when at least this many images
    /// see it (at least 2).
    pub min_track_length: usize,
    /// A surface is visible only when the angle between its normal and the direction
    /// to the camera is below this (degrees, in `(0, 90]`).
    pub max_incidence_deg: f64,
    /// Image pairs with fewer shared points than this get no correspondences
    /// (COLMAP's mapper ignores pairs with fewer than 15 inliers).
    pub min_pair_correspondences: usize,
}

impl Default for SceneOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            num_buildings: 4,
            building_area_radius: 20.0,
            building_size: [8.0, 13.0],
            building_height: [8.0, 22.0],
            points_per_building: 600,
            num_ground_points: 1500,
            scene_half_extent: 45.0,
            num_aerial_images: 8,
            aerial_altitude: 60.0,
            aerial_tilt_deg: 40.0,
            aerial_roll_deg: 30.0,
            num_ground_images: 12,
            ground_ring_radius: 38.0,
            ground_camera_height: 1.6,
            aerial_cameras: vec![
                CameraSpec {
                    model: CameraModel::OpenCv,
                    width: 1200,
                    height: 900,
                    params: vec![1000.0, 1001.5, 601.5, 448.0, -0.04, 0.008, 4e-4, -3e-4],
                },
                CameraSpec {
                    model: CameraModel::SimplePinhole,
                    width: 1200,
                    height: 900,
                    params: vec![1050.0, 600.0, 450.0],
                },
            ],
            ground_cameras: vec![
                CameraSpec {
                    model: CameraModel::SimpleRadial,
                    width: 1024,
                    height: 768,
                    params: vec![850.0, 512.0, 384.0, -0.03],
                },
                CameraSpec {
                    model: CameraModel::Pinhole,
                    width: 1024,
                    height: 768,
                    params: vec![820.0, 822.0, 510.5, 386.0],
                },
                CameraSpec {
                    model: CameraModel::Radial,
                    width: 960,
                    height: 720,
                    params: vec![780.0, 480.0, 360.0, 0.02, -0.004],
                },
            ],
            pixel_noise_std: 0.0,
            min_track_length: 2,
            max_incidence_deg: 80.0,
            min_pair_correspondences: crate::colmap::MAPPER_MIN_NUM_MATCHES,
        }
    }
}

impl SceneOptions {
    /// Checks every option against its documented range.
    pub fn check(&self) -> Result<(), SyntheticError> {
        fn invalid(field: &str, reason: impl Into<String>) -> SyntheticError {
            SyntheticError::InvalidOption {
                field: field.to_string(),
                reason: reason.into(),
            }
        }
        let positive = |field: &str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be positive and finite, got {value}"),
                ))
            }
        };
        let range = |field: &str, r: [f64; 2]| {
            if r[0].is_finite() && r[1].is_finite() && r[0] > 0.0 && r[0] <= r[1] {
                Ok(())
            } else {
                Err(invalid(
                    field,
                    format!("must be [min, max] with 0 < min <= max, got {r:?}"),
                ))
            }
        };
        positive("building_area_radius", self.building_area_radius)?;
        range("building_size", self.building_size)?;
        range("building_height", self.building_height)?;
        positive("scene_half_extent", self.scene_half_extent)?;
        positive("aerial_altitude", self.aerial_altitude)?;
        positive("ground_ring_radius", self.ground_ring_radius)?;
        positive("ground_camera_height", self.ground_camera_height)?;
        if self.num_buildings > 0 && self.aerial_altitude <= self.building_height[1] {
            return Err(invalid(
                "aerial_altitude",
                format!(
                    "must be above the tallest building ({} m), got {}",
                    self.building_height[1], self.aerial_altitude
                ),
            ));
        }
        if !(0.0..=80.0).contains(&self.aerial_tilt_deg) {
            return Err(invalid(
                "aerial_tilt_deg",
                format!("must be in [0, 80], got {}", self.aerial_tilt_deg),
            ));
        }
        if !(0.0..=180.0).contains(&self.aerial_roll_deg) {
            return Err(invalid(
                "aerial_roll_deg",
                format!("must be in [0, 180], got {}", self.aerial_roll_deg),
            ));
        }
        if !(self.max_incidence_deg > 0.0 && self.max_incidence_deg <= 90.0) {
            return Err(invalid(
                "max_incidence_deg",
                format!("must be in (0, 90], got {}", self.max_incidence_deg),
            ));
        }
        if !(self.pixel_noise_std.is_finite() && self.pixel_noise_std >= 0.0) {
            return Err(invalid(
                "pixel_noise_std",
                format!("must be >= 0 and finite, got {}", self.pixel_noise_std),
            ));
        }
        if self.min_track_length < 2 {
            return Err(invalid(
                "min_track_length",
                format!("must be at least 2, got {}", self.min_track_length),
            ));
        }
        if self.num_aerial_images + self.num_ground_images < 2 {
            return Err(invalid(
                "num_aerial_images",
                "a scene needs at least 2 images in all",
            ));
        }
        if self.num_buildings == 0 && self.num_ground_points == 0 {
            return Err(invalid(
                "num_ground_points",
                "a scene without buildings needs ground points",
            ));
        }
        if self.num_aerial_images > 0 && self.aerial_cameras.is_empty() {
            return Err(invalid(
                "aerial_cameras",
                "aerial images need at least one camera",
            ));
        }
        if self.num_ground_images > 0 && self.ground_cameras.is_empty() {
            return Err(invalid(
                "ground_cameras",
                "ground images need at least one camera",
            ));
        }
        for (i, spec) in self.aerial_cameras.iter().enumerate() {
            spec.check(&format!("aerial_cameras[{i}]"))?;
        }
        for (i, spec) in self.ground_cameras.iter().enumerate() {
            spec.check(&format!("ground_cameras[{i}]"))?;
        }
        Ok(())
    }
}

/// A box building: footprint centred at `center` (world x, y), half side lengths
/// `half_size` along its own axes, rotated by `yaw` (radians, about world z), from the
/// ground up to `height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Building {
    pub center: [f64; 2],
    pub half_size: [f64; 2],
    pub yaw: f64,
    pub height: f64,
}

impl Building {
    /// A world point in the building's frame (origin at the footprint centre on the
    /// ground, axes along its sides).
    fn building_from_world(&self, point_in_world: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.yaw.sin_cos();
        let dx = point_in_world.x - self.center[0];
        let dy = point_in_world.y - self.center[1];
        Vector3::new(c * dx + s * dy, -s * dx + c * dy, point_in_world.z)
    }

    /// A direction in the building's frame rotated into the world.
    fn world_from_building_dir(&self, dir: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Vector3::new(c * dir.x - s * dir.y, s * dir.x + c * dir.y, dir.z)
    }

    /// Whether a world point is inside the box grown by `margin` on every side.
    pub fn contains(&self, point_in_world: &Vector3<f64>, margin: f64) -> bool {
        let p = self.building_from_world(point_in_world);
        p.x.abs() <= self.half_size[0] + margin
            && p.y.abs() <= self.half_size[1] + margin
            && p.z >= -margin
            && p.z <= self.height + margin
    }

    /// Whether the open segment from `a` to `b` (world) passes through the box.
    pub fn intersects_segment(&self, a: &Vector3<f64>, b: &Vector3<f64>) -> bool {
        let a = self.building_from_world(a);
        let d = self.building_from_world(b) - a;
        let lo = [-self.half_size[0], -self.half_size[1], 0.0];
        let hi = [self.half_size[0], self.half_size[1], self.height];
        let (mut t_enter, mut t_exit) = (0.0f64, 1.0f64);
        for axis in 0..3 {
            if d[axis].abs() < 1e-12 {
                if a[axis] < lo[axis] || a[axis] > hi[axis] {
                    return false;
                }
            } else {
                let t0 = (lo[axis] - a[axis]) / d[axis];
                let t1 = (hi[axis] - a[axis]) / d[axis];
                t_enter = t_enter.max(t0.min(t1));
                t_exit = t_exit.min(t0.max(t1));
                if t_enter > t_exit {
                    return false;
                }
            }
        }
        true
    }

    /// Whether two footprints (grown by `gap`) overlap: a conservative test on the
    /// circumscribed circles.
    fn footprint_near(&self, other: &Building, gap: f64) -> bool {
        let r_self = self.half_size[0].hypot(self.half_size[1]);
        let r_other = other.half_size[0].hypot(other.half_size[1]);
        let d = (self.center[0] - other.center[0]).hypot(self.center[1] - other.center[1]);
        d < r_self + r_other + gap
    }
}

/// Which surface a 3D point was sampled on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    Ground,
    /// A facade of building `building` (index into [`Scene::buildings`]).
    Facade {
        building: usize,
    },
    /// The roof of building `building`.
    Roof {
        building: usize,
    },
}

/// Where a ground-truth 3D point lies: its surface and the outward unit normal there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    pub surface: Surface,
    pub normal_in_world: [f64; 3],
}

/// The exact two-view geometry of an image pair, as COLMAP stores it in
/// `two_view_geometries` for image 1 -> image 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGeometry {
    /// Rotation of `cam2_from_cam1` (w, x, y, z).
    pub qvec: [f64; 4],
    /// Translation of `cam2_from_cam1`, scaled to unit length (a two-view geometry has
    /// no scale), as COLMAP's estimators return it.
    pub tvec: [f64; 3],
    /// Essential matrix `[t]x R`: `x2^T E x1 = 0` for normalised (undistorted)
    /// coordinates. Row-major.
    pub e: [[f64; 3]; 3],
    /// Fundamental matrix `K2^-T E K1^-1` for undistorted COLMAP pixels (for distorted
    /// models it ignores the distortion). Row-major.
    pub f: [[f64; 3]; 3],
}

/// A generated scene: the ground truth model plus the correspondences a perfect
/// matcher would find.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The options the scene was made from.
    pub options: SceneOptions,
    /// Ground truth: every image (registered), its keypoints, the tracked 3D points.
    pub reconstruction: Reconstruction,
    /// The buildings, in placement order.
    pub buildings: Vec<Building>,
    /// Surface and normal of every 3D point of `reconstruction`, by point id.
    pub surface_points: BTreeMap<u64, SurfacePoint>,
    /// Per image pair `(image_id1, image_id2)` with `image_id1 < image_id2`, the pairs
    /// of keypoint indices `[idx1, idx2]` that observe the same 3D point, sorted by
    /// `idx1`; only pairs with at least `min_pair_correspondences`.
    pub correspondences: BTreeMap<(u32, u32), Vec<[u32; 2]>>,
    /// Ids of the aerial images (the first ids).
    pub aerial_image_ids: Vec<u32>,
    /// Ids of the ground images (after the aerial ones).
    pub ground_image_ids: Vec<u32>,
}

/// A camera pose built from a centre and a viewing target.
struct Pose {
    rotation: Rotation3<f64>,
    qvec: [f64; 4],
    tvec: Vector3<f64>,
    center: Vector3<f64>,
}

/// `cam_from_world` for a camera at `center` looking at `target`, rolled by `roll`
/// radians about its optical axis (x right, y down, z forward; with no roll the image
/// x axis is horizontal).
fn look_at(center: Vector3<f64>, target: Vector3<f64>, roll: f64) -> Pose {
    let forward = (target - center).normalize();
    let up = Vector3::z();
    let mut right = forward.cross(&up);
    if right.norm() < 1e-9 {
        // Looking straight down or up: any horizontal right axis will do.
        right = Vector3::x();
    }
    let right = right.normalize();
    let down = forward.cross(&right);
    let (s, c) = roll.sin_cos();
    let x_axis = right * c + down * s;
    let y_axis = -right * s + down * c;
    let rows = Matrix3::from_rows(&[x_axis.transpose(), y_axis.transpose(), forward.transpose()]);
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rows));
    // COLMAP's order (w, x, y, z) with w >= 0, so a pose has one representation.
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    let qvec = [sign * q.w, sign * q.i, sign * q.j, sign * q.k];
    let rotation = rotation_from_qvec(&qvec);
    let tvec = -(rotation * center);
    Pose {
        rotation,
        qvec,
        tvec,
        center,
    }
}

/// The rotation matrix of a COLMAP quaternion (w, x, y, z), normalised first.
pub(crate) fn rotation_from_qvec(qvec: &[f64; 4]) -> Rotation3<f64> {
    let q = nalgebra::Quaternion::new(qvec[0], qvec[1], qvec[2], qvec[3]);
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// A point candidate before visibility is known.
struct Candidate {
    point_in_world: Vector3<f64>,
    normal_in_world: Vector3<f64>,
    surface: Surface,
    rgb: [u8; 3],
}

fn jitter_color(rng: &mut Rng, base: [f64; 3], amount: f64) -> [u8; 3] {
    let mut rgb = [0u8; 3];
    for (channel, b) in rgb.iter_mut().zip(base) {
        *channel = (b + rng.range(-amount, amount)).clamp(0.0, 255.0).round() as u8;
    }
    rgb
}

/// The cameras of the scene, aerial ones first, then ground ones, ids from 1; with
/// the aerial and the ground camera ids.
fn make_cameras(options: &SceneOptions) -> (BTreeMap<u32, Camera>, Vec<u32>, Vec<u32>) {
    let mut cameras = BTreeMap::new();
    let mut camera_id = 0u32;
    let mut aerial_camera_ids = Vec::new();
    for spec in &options.aerial_cameras {
        camera_id += 1;
        cameras.insert(camera_id, spec.to_camera(camera_id));
        aerial_camera_ids.push(camera_id);
    }
    let mut ground_camera_ids = Vec::new();
    for spec in &options.ground_cameras {
        camera_id += 1;
        cameras.insert(camera_id, spec.to_camera(camera_id));
        ground_camera_ids.push(camera_id);
    }
    (cameras, aerial_camera_ids, ground_camera_ids)
}

/// One image of the scene while it is generated.
struct View {
    image_id: u32,
    name: String,
    camera_id: u32,
    spec: CameraSpec,
    r_max: f64,
    pose: Pose,
}

/// The aerial views, image ids from 1, on a circle around the scene.
fn aerial_views(options: &SceneOptions, camera_ids: &[u32], rng: &mut Rng) -> Vec<View> {
    let mut views = Vec::new();
    let mut image_id = 0u32;
    let tau = std::f64::consts::TAU;
    let n_aerial = options.num_aerial_images;
    let aerial_radius = options.aerial_altitude * options.aerial_tilt_deg.to_radians().tan();
    for i in 0..n_aerial {
        image_id += 1;
        let azimuth =
            tau * i as f64 / n_aerial as f64 + rng.range(-0.05, 0.05) * tau / n_aerial as f64;
        let radius = aerial_radius * rng.range(0.95, 1.05);
        let center = Vector3::new(
            radius * azimuth.cos(),
            radius * azimuth.sin(),
            options.aerial_altitude * rng.range(0.97, 1.03),
        );
        let target = Vector3::new(rng.range(-2.0, 2.0), rng.range(-2.0, 2.0), 0.0);
        let roll = rng.range(-1.0, 1.0) * options.aerial_roll_deg.to_radians();
        let which = i % options.aerial_cameras.len();
        views.push(View {
            image_id,
            name: format!("aerial_{i:03}.png"),
            camera_id: camera_ids[which],
            spec: options.aerial_cameras[which].clone(),
            r_max: options.aerial_cameras[which].max_normalized_radius(),
            pose: look_at(center, target, roll),
        });
    }
    views
}

/// The ground views on the ring, image ids after the aerial ones.
fn ground_views(
    options: &SceneOptions,
    camera_ids: &[u32],
    buildings: &[Building],
    rng: &mut Rng,
) -> Result<Vec<View>, SyntheticError> {
    let mut views = Vec::new();
    let mut image_id = options.num_aerial_images as u32;
    let tau = std::f64::consts::TAU;
    let n_ground = options.num_ground_images;
    for j in 0..n_ground {
        image_id += 1;
        let azimuth =
            tau * j as f64 / n_ground as f64 + rng.range(-0.1, 0.1) * tau / n_ground as f64;
        let radius = options.ground_ring_radius * rng.range(0.95, 1.05);
        let height = options.ground_camera_height;
        let center = Vector3::new(radius * azimuth.cos(), radius * azimuth.sin(), height);
        let target = Vector3::new(
            rng.range(-3.0, 3.0),
            rng.range(-3.0, 3.0),
            height + rng.range(0.0, 3.0),
        );
        let roll = rng.range(-2.0, 2.0).to_radians();
        let name = format!("ground_{j:03}.png");
        if let Some(b) = buildings.iter().position(|b| b.contains(&center, 0.5)) {
            return Err(SyntheticError::CameraInsideBuilding {
                image_name: name,
                building: b,
            });
        }
        let which = j % options.ground_cameras.len();
        views.push(View {
            image_id,
            name,
            camera_id: camera_ids[which],
            spec: options.ground_cameras[which].clone(),
            r_max: options.ground_cameras[which].max_normalized_radius(),
            pose: look_at(center, target, roll),
        });
    }
    Ok(views)
}

/// Visibility and exact projections: per view, (candidate index, keypoint xy) in a
/// seeded shuffled order; and how many views see each candidate.
#[allow(clippy::type_complexity)]
fn observe(
    options: &SceneOptions,
    views: &[View],
    candidates: &[Candidate],
    buildings: &[Building],
    rng: &mut Rng,
) -> (Vec<Vec<(usize, Vector2<f64>)>>, Vec<usize>) {
    let cos_max_incidence = options.max_incidence_deg.to_radians().cos();
    let mut observations: Vec<Vec<(usize, Vector2<f64>)>> = Vec::with_capacity(views.len());
    let mut seen_by = vec![0usize; candidates.len()];
    for view in views {
        let mut obs = Vec::new();
        for (c, cand) in candidates.iter().enumerate() {
            let to_camera = view.pose.center - cand.point_in_world;
            let distance = to_camera.norm();
            if cand.normal_in_world.dot(&to_camera) < cos_max_incidence * distance {
                continue;
            }
            let point_in_cam = view.pose.rotation * cand.point_in_world + view.pose.tvec;
            let Some(xy) = view.spec.project_within(&point_in_cam, view.r_max) else {
                continue;
            };
            if !view.spec.contains(&xy) {
                continue;
            }
            let start = cand.point_in_world + cand.normal_in_world * 1e-6;
            if buildings
                .iter()
                .any(|b| b.intersects_segment(&start, &view.pose.center))
            {
                continue;
            }
            obs.push((c, xy));
        }
        if options.pixel_noise_std > 0.0 {
            obs = obs
                .into_iter()
                .filter_map(|(c, xy)| {
                    let noisy =
                        xy + Vector2::new(rng.normal(), rng.normal()) * options.pixel_noise_std;
                    view.spec.contains(&noisy).then_some((c, noisy))
                })
                .collect();
        }
        // Seeded shuffle (Fisher–Yates): keypoint order says nothing about points.
        for i in (1..obs.len()).rev() {
            let j = rng.below(i as u64 + 1) as usize;
            obs.swap(i, j);
        }
        for &(c, _) in &obs {
            seen_by[c] += 1;
        }
        observations.push(obs);
    }
    (observations, seen_by)
}

/// Point ids from 1 for the candidates seen often enough, in candidate order: the id
/// of each candidate (if any), the 3D points (empty tracks) and their surfaces.
#[allow(clippy::type_complexity)]
fn number_points(
    options: &SceneOptions,
    candidates: &[Candidate],
    seen_by: &[usize],
) -> (
    Vec<Option<u64>>,
    BTreeMap<u64, Point3D>,
    BTreeMap<u64, SurfacePoint>,
) {
    let mut point_id_of = vec![None; candidates.len()];
    let mut points3d = BTreeMap::new();
    let mut surface_points = BTreeMap::new();
    let mut next_point_id = 0u64;
    for (c, cand) in candidates.iter().enumerate() {
        if seen_by[c] >= options.min_track_length {
            next_point_id += 1;
            point_id_of[c] = Some(next_point_id);
            let p = &cand.point_in_world;
            points3d.insert(
                next_point_id,
                Point3D {
                    point3d_id: next_point_id,
                    xyz: [p.x, p.y, p.z],
                    rgb: cand.rgb,
                    error: 0.0,
                    track: Vec::new(),
                },
            );
            let n = &cand.normal_in_world;
            surface_points.insert(
                next_point_id,
                SurfacePoint {
                    surface: cand.surface,
                    normal_in_world: [n.x, n.y, n.z],
                },
            );
        }
    }
    (point_id_of, points3d, surface_points)
}

/// Correspondences of every pair through the shared point ids (pairs with at least
/// `min_pair_correspondences`), sorted.
fn pair_correspondences(
    options: &SceneOptions,
    views: &[View],
    keypoint_of: &[BTreeMap<u64, u32>],
) -> BTreeMap<(u32, u32), Vec<[u32; 2]>> {
    let mut correspondences = BTreeMap::new();
    for a in 0..views.len() {
        for b in (a + 1)..views.len() {
            let mut pairs: Vec<[u32; 2]> = keypoint_of[a]
                .iter()
                .filter_map(|(id, &ka)| keypoint_of[b].get(id).map(|&kb| [ka, kb]))
                .collect();
            if pairs.len() >= options.min_pair_correspondences {
                pairs.sort_unstable();
                correspondences.insert((views[a].image_id, views[b].image_id), pairs);
            }
        }
    }
    correspondences
}

impl Scene {
    /// Generates the scene for `options` (checked first).
    pub fn generate(options: &SceneOptions) -> Result<Scene, SyntheticError> {
        options.check()?;
        let mut rng = Rng::new(options.seed);
        let buildings = place_buildings(options, &mut rng)?;
        let candidates = sample_points(options, &buildings, &mut rng)?;
        let (cameras, aerial_camera_ids, ground_camera_ids) = make_cameras(options);
        let mut views = aerial_views(options, &aerial_camera_ids, &mut rng);
        views.extend(ground_views(
            options,
            &ground_camera_ids,
            &buildings,
            &mut rng,
        )?);
        let n_aerial = options.num_aerial_images;
        let n_ground = options.num_ground_images;
        let (observations, seen_by) = observe(options, &views, &candidates, &buildings, &mut rng);
        let (point_id_of, mut points3d, surface_points) =
            number_points(options, &candidates, &seen_by);

        // Images, tracks and reprojection errors of the (possibly noisy) keypoints.
        let mut images = BTreeMap::new();
        let mut error_sums: BTreeMap<u64, f64> = BTreeMap::new();
        // keypoint index of each point id per image, for the correspondences
        let mut keypoint_of: Vec<BTreeMap<u64, u32>> = Vec::with_capacity(views.len());
        for (view, obs) in views.iter().zip(&observations) {
            let mut points2d = Vec::with_capacity(obs.len());
            let mut index = BTreeMap::new();
            for (k, &(c, xy)) in obs.iter().enumerate() {
                let point3d_id = point_id_of[c];
                if let Some(id) = point3d_id {
                    let k = k as u32;
                    index.insert(id, k);
                    if let Some(point) = points3d.get_mut(&id) {
                        point.track.push(TrackElement {
                            image_id: view.image_id,
                            point2d_idx: k,
                        });
                    }
                    let point_in_cam =
                        view.pose.rotation * candidates[c].point_in_world + view.pose.tvec;
                    if let Some(exact) = view.spec.project_within(&point_in_cam, view.r_max) {
                        *error_sums.entry(id).or_default() += (exact - xy).norm();
                    }
                }
                points2d.push(Point2D {
                    xy: [xy.x, xy.y],
                    point3d_id,
                });
            }
            keypoint_of.push(index);
            images.insert(
                view.image_id,
                Image {
                    image_id: view.image_id,
                    qvec: view.pose.qvec,
                    tvec: [view.pose.tvec.x, view.pose.tvec.y, view.pose.tvec.z],
                    camera_id: view.camera_id,
                    name: view.name.clone(),
                    points2d,
                },
            );
        }
        for (id, point) in points3d.iter_mut() {
            let sum = error_sums.get(id).copied().unwrap_or(0.0);
            point.error = sum / point.track.len().max(1) as f64;
        }

        let correspondences = pair_correspondences(options, &views, &keypoint_of);

        let aerial_image_ids = (1..=n_aerial as u32).collect();
        let ground_image_ids = (n_aerial as u32 + 1..=(n_aerial + n_ground) as u32).collect();
        Ok(Scene {
            options: options.clone(),
            reconstruction: Reconstruction {
                cameras,
                images,
                points3d,
                extra_files: BTreeMap::new(),
            },
            buildings,
            surface_points,
            correspondences,
            aerial_image_ids,
            ground_image_ids,
        })
    }

    /// The exact two-view geometry from image `image_id1` to image `image_id2`.
    pub fn pair_geometry(
        &self,
        image_id1: u32,
        image_id2: u32,
    ) -> Result<PairGeometry, SyntheticError> {
        let rec = &self.reconstruction;
        let image = |id: u32| {
            rec.images
                .get(&id)
                .ok_or(SyntheticError::UnknownImage { image_id: id })
        };
        let (image1, image2) = (image(image_id1)?, image(image_id2)?);
        let calibration = |img: &Image| {
            rec.cameras
                .get(&img.camera_id)
                .map(|c| {
                    CameraSpec {
                        model: c.model,
                        width: c.width,
                        height: c.height,
                        params: c.params.clone(),
                    }
                    .calibration()
                })
                .ok_or(SyntheticError::MissingCamera {
                    image_id: img.image_id,
                    camera_id: img.camera_id,
                })
        };
        let (k1, k2) = (calibration(image1)?, calibration(image2)?);
        let r1 = rotation_from_qvec(&image1.qvec);
        let r2 = rotation_from_qvec(&image2.qvec);
        let t1 = Vector3::from(image1.tvec);
        let t2 = Vector3::from(image2.tvec);
        let r = r2 * r1.inverse();
        let t = t2 - r * t1;
        let t = if t.norm() > 0.0 { t.normalize() } else { t };
        let q = UnitQuaternion::from_rotation_matrix(&r);
        let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
        let e = t.cross_matrix() * r.matrix();
        let f = match (k2.try_inverse(), k1.try_inverse()) {
            (Some(k2_inv), Some(k1_inv)) => k2_inv.transpose() * e * k1_inv,
            _ => Matrix3::zeros(),
        };
        let rows = |m: &Matrix3<f64>| {
            [
                [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            ]
        };
        Ok(PairGeometry {
            qvec: [sign * q.w, sign * q.i, sign * q.j, sign * q.k],
            tvec: [t.x, t.y, t.z],
            e: rows(&e),
            f: rows(&f),
        })
    }

    /// Whether `image_id` is one of the aerial images.
    pub fn is_aerial(&self, image_id: u32) -> bool {
        self.aerial_image_ids.contains(&image_id)
    }
}

fn place_buildings(options: &SceneOptions, rng: &mut Rng) -> Result<Vec<Building>, SyntheticError> {
    let mut buildings: Vec<Building> = Vec::with_capacity(options.num_buildings);
    let mut attempts = 0;
    while buildings.len() < options.num_buildings {
        attempts += 1;
        if attempts > MAX_PLACEMENT_ATTEMPTS {
            return Err(SyntheticError::Placement {
                what: format!("{} buildings", options.num_buildings),
                attempts: MAX_PLACEMENT_ATTEMPTS,
            });
        }
        let radius = options.building_area_radius * rng.uniform().sqrt();
        let angle = rng.range(0.0, std::f64::consts::TAU);
        let [lo, hi] = options.building_size;
        let [h_lo, h_hi] = options.building_height;
        let candidate = Building {
            center: [radius * angle.cos(), radius * angle.sin()],
            half_size: [0.5 * rng.range(lo, hi), 0.5 * rng.range(lo, hi)],
            yaw: rng.range(0.0, std::f64::consts::FRAC_PI_2),
            height: rng.range(h_lo, h_hi),
        };
        if buildings.iter().all(|b| !b.footprint_near(&candidate, 3.0)) {
            buildings.push(candidate);
        }
    }
    Ok(buildings)
}

fn sample_points(
    options: &SceneOptions,
    buildings: &[Building],
    rng: &mut Rng,
) -> Result<Vec<Candidate>, SyntheticError> {
    let mut candidates = Vec::with_capacity(
        options.num_ground_points + options.points_per_building * buildings.len(),
    );
    for (index, b) in buildings.iter().enumerate() {
        let [hx, hy] = b.half_size;
        let base = [
            rng.range(90.0, 220.0),
            rng.range(70.0, 200.0),
            rng.range(60.0, 180.0),
        ];
        // Faces: +x, -x, +y, -y facades, roof; sampled in proportion to their area.
        let areas = [
            2.0 * hy * b.height,
            2.0 * hy * b.height,
            2.0 * hx * b.height,
            2.0 * hx * b.height,
            4.0 * hx * hy,
        ];
        let total: f64 = areas.iter().sum();
        for _ in 0..options.points_per_building {
            let mut pick = rng.range(0.0, total);
            let mut face = 0;
            while face < 4 && pick >= areas[face] {
                pick -= areas[face];
                face += 1;
            }
            let (s, t) = (rng.range(-1.0, 1.0), rng.uniform());
            let (local, normal, surface) = match face {
                0 => (
                    Vector3::new(hx, s * hy, t * b.height),
                    Vector3::x(),
                    Surface::Facade { building: index },
                ),
                1 => (
                    Vector3::new(-hx, s * hy, t * b.height),
                    -Vector3::x(),
                    Surface::Facade { building: index },
                ),
                2 => (
                    Vector3::new(s * hx, hy, t * b.height),
                    Vector3::y(),
                    Surface::Facade { building: index },
                ),
                3 => (
                    Vector3::new(s * hx, -hy, t * b.height),
                    -Vector3::y(),
                    Surface::Facade { building: index },
                ),
                _ => (
                    Vector3::new(s * hx, (2.0 * t - 1.0) * hy, b.height),
                    Vector3::z(),
                    Surface::Roof { building: index },
                ),
            };
            let offset = b.world_from_building_dir(&local);
            candidates.push(Candidate {
                point_in_world: Vector3::new(
                    b.center[0] + offset.x,
                    b.center[1] + offset.y,
                    offset.z,
                ),
                normal_in_world: b.world_from_building_dir(&normal),
                surface,
                rgb: jitter_color(rng, base, 30.0),
            });
        }
    }
    let e = options.scene_half_extent;
    let mut placed = 0;
    let max_attempts = MAX_PLACEMENT_ATTEMPTS.max(100 * options.num_ground_points);
    let mut attempts = 0;
    while placed < options.num_ground_points {
        attempts += 1;
        if attempts > max_attempts {
            return Err(SyntheticError::Placement {
                what: format!(
                    "{} ground points outside the buildings",
                    options.num_ground_points
                ),
                attempts: max_attempts,
            });
        }
        let p = Vector3::new(rng.range(-e, e), rng.range(-e, e), 0.0);
        let rgb = jitter_color(rng, [110.0, 120.0, 95.0], 35.0);
        if buildings.iter().any(|b| b.contains(&p, 0.05)) {
            continue;
        }
        candidates.push(Candidate {
            point_in_world: p,
            normal_in_world: Vector3::z(),
            surface: Surface::Ground,
            rgb,
        });
        placed += 1;
    }
    Ok(candidates)
}
