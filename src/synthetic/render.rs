//! A rendered aerial-ground scene with exact ground truth: box buildings with
//! procedural facades on a textured ground, seen by oblique aerial cameras high above
//! and by ground cameras at street level, ray cast on the CPU with supersampling.
//!
//! Decisions and assumptions:
//! - World frame: metres, `z` up, ground plane `z = 0`, buildings around the origin
//!   (one per quadrant of a street cross, a ring road around them; the large city,
//!   [`CityLayout::Grid`], has one per block of a grid of streets: [`super::city_grid`]).
//!   Camera frames are COLMAP's (x right, y down, z forward); poses are `cam_from_world`.
//! - Cameras are PINHOLE (no distortion) with the principal point at the image centre.
//!   Pixel convention: COLMAP's, the centre of the first pixel is (0.5, 0.5); pixel
//!   `(col, row)` covers `[col, col + 1) x [row, row + 1)` and its samples are the
//!   `n x n` sub-pixel centres `col + (i + 0.5) / n`. A world point projecting to
//!   COLMAP coordinates `(x, y)` is drawn in pixel `(floor(x), floor(y))`.
//! - Aerial cameras: on a circle around the scene, looking at it with a tilt of
//!   `aerial_tilt_deg` from nadir, headings all round the circle and a random roll
//!   about the optical axis of up to `aerial_max_roll_deg` (a drone's yaw and mount),
//!   so aerial images are rotated in-plane relative to the upright ground images.
//!   Ground cameras: a walk along `ground_arc_deg` of the ring road at eye height
//!   (consecutive views about 8 m apart, overlapping), looking towards the centre
//!   with jittered heading and a slight upward pitch; the far side of the block is
//!   seen from the air only. Near the outer corners of the buildings the walk passes
//!   within a few metres of a wall, as on a pavement.
//!   The walk follows the photogrammetric rule that every surface point should be in
//!   three images: a view of which less than `min_supported_share` (10 %) of the
//!   facade it sees is seen well by two more views ([`RenderScene::supported_share`])
//!   is drawn again, as a photographer at a corner steps back or turns. The check uses
//!   the geometry only, no image and no matcher. Each redraw has a generator of its
//!   own, so nothing else in the scene changes.
//! - Lenses, fixed to the paper's capture (docs/decisions/180-scene-fixed-to-paper-capture.md):
//!   the ground camera has a horizontal field of view of 72° (focal
//!   `(width / 2) / tan(36°)`, 550.6 px at 800 px: the 16 mm lens on APS-C of two of
//!   the paper's datasets); the aerial focal is that times [`AERIAL_OVER_GROUND_FOCAL`],
//!   chosen from the facade ground sampling distance `GSD = distance / focal` so that
//!   the median over seeds 0–5 of the facade GSD ratio aerial / ground is 1.75, the
//!   geometric centre of the paper's 1.45–2.1 (about 1,607 px, 28° at 800 px). Both
//!   focals scale with the width ([`RenderOptions::scaled`]), so a smaller render has
//!   the same horizontal fields of view.
//! - Shading: a sun (seeded azimuth, 50° elevation) with cast shadows plus ambient
//!   light; the sky is a gradient. 8-bit output with gamma 2.2; images are PNG.
//! - Everything depends only on the seed and the options; pixels are independent,
//!   so the rayon-parallel render is identical bit for bit to a serial one.
//! - The ground truth surface is the visible part of the geometry sampled on a
//!   regular lattice (facades and roofs every `surface_spacing` m, ground every
//!   `2 * surface_spacing` m within `ground_extent` of the centre), with colours.
use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use super::city_grid;
use super::render_texture::{
    facade_color, ground_color, roof_color, sky_color, FacadeStyle, GroundKind, Rgb,
};
use crate::colmap::model::ply::{write_ply, PlyPrecision, PointCloud};
use crate::colmap::model::{write_model, ModelFormat};
use crate::colmap::{Camera, CameraModel, Image, Reconstruction};
use crate::geometry::rigid3::Rigid3;
use crate::util::rng::Rng;

/// What can go wrong while building or writing the rendered scene.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("invalid render option `{field}`: {reason}")]
    InvalidOption { field: &'static str, reason: String },
    #[error("camera of image {name} is inside or too close to building {building}")]
    CameraInsideBuilding { name: String, building: usize },
    #[error(transparent)]
    Model(#[from] crate::colmap::model::ModelError),
    #[error("{}: {action}: {source}", path.display())]
    Io {
        path: std::path::PathBuf,
        action: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("encoding image {name}: {source}")]
    Encode {
        name: String,
        #[source]
        source: image::ImageError,
    },
}

/// Options of the rendered scene; [`RenderOptions::default`] is the demo's scene.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOptions {
    /// Seed of every random choice (layout, styles, cameras, textures).
    pub seed: u64,
    /// Image width and height (pixels), both groups.
    pub width: u32,
    pub height: u32,
    /// Supersampling: `n x n` rays per pixel.
    pub supersampling: u32,
    /// Number of aerial images.
    pub num_aerial: usize,
    /// Altitude of the aerial cameras above the ground (m).
    pub aerial_altitude: f64,
    /// Tilt of the aerial optical axes from nadir (degrees).
    pub aerial_tilt_deg: f64,
    /// Largest roll of an aerial camera about its optical axis (degrees).
    pub aerial_max_roll_deg: f64,
    /// Focal length of the aerial camera (pixels).
    pub aerial_focal: f64,
    /// Number of ground images.
    pub num_ground: usize,
    /// Arc of the ring road the ground images are taken along (degrees): a walk with
    /// overlapping consecutive views, as street-level sequences are taken.
    pub ground_arc_deg: f64,
    /// Radius of the circle (ring road) the ground cameras stand on (m).
    pub ground_ring_radius: f64,
    /// Height of the ground cameras (m).
    pub ground_camera_height: f64,
    /// Focal length of the ground camera (pixels).
    pub ground_focal: f64,
    /// Spacing of the ground truth surface lattice on buildings (m).
    pub surface_spacing: f64,
    /// Half size of the square of ground sampled into the ground truth surface (m).
    pub ground_extent: f64,
    /// The walk's capture check: a street-level view of which less than this share of
    /// the facade it sees is seen well by two more views is drawn again
    /// ([`RenderScene::supported_share`], module docs); 0 turns the check off.
    pub min_supported_share: f64,
    /// Where the buildings stand and the views are taken.
    pub layout: CityLayout,
}

/// The layout of the city.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CityLayout {
    /// The demo's scene: four buildings around a street cross, a walk along the ring
    /// road, aerial views on one ring.
    Cross,
    /// `blocks x blocks` buildings on a grid of streets, walks along every facade
    /// row, a ring of aerial views around every inner crossing
    /// ([`super::city_grid`], decision 182).
    Grid { blocks: usize },
}

/// Horizontal field of view of the ground camera (degrees): the 16 mm lens on APS-C
/// (23.5 mm wide: 2 atan(11.75 / 16) = 72.6°) of two of the paper's datasets.
pub const GROUND_FOV_DEG: f64 = 72.0;

/// Aerial focal over ground focal: `GSD = distance / focal`, so the facade GSD ratio
/// aerial / ground is `(D_a / D_g) / (f_a / f_g)`. With `D_a / D_g` = 5.09 (the median
/// over seeds 0–5 of the median facade distance seen from the air over that from the
/// street, ray cast on this scene's geometry) and the target ratio 1.745 (the
/// geometric centre sqrt(1.45 * 2.1) of the paper's four datasets),
/// `f_a / f_g = 5.09 / 1.745` (decision 180).
pub const AERIAL_OVER_GROUND_FOCAL: f64 = 5.09 / 1.745;

/// Focal length (pixels) giving a horizontal field of view of `fov_deg` on an image
/// `width` pixels wide (pinhole): `(width / 2) / tan(fov / 2)`.
pub fn focal_for_fov(width: u32, fov_deg: f64) -> f64 {
    0.5 * f64::from(width) / (0.5 * fov_deg.to_radians()).tan()
}

impl Default for RenderOptions {
    /// The demo's scene: 800x600, 10 aerial and 14 street-level images.
    fn default() -> Self {
        RenderOptions::scaled(800, 600)
    }
}

impl RenderOptions {
    /// The demo's scene rendered at `width x height`: both focal lengths scale with
    /// the width, so the horizontal fields of view (72° ground, 28° aerial) stay;
    /// the vertical ones follow the aspect ratio.
    pub fn scaled(width: u32, height: u32) -> Self {
        let ground_focal = focal_for_fov(width, GROUND_FOV_DEG);
        RenderOptions {
            seed: 0,
            width,
            height,
            supersampling: 3,
            num_aerial: 10,
            aerial_altitude: 45.0,
            aerial_tilt_deg: 45.0,
            aerial_max_roll_deg: 60.0,
            aerial_focal: ground_focal * AERIAL_OVER_GROUND_FOCAL,
            num_ground: 14,
            ground_arc_deg: 210.0,
            ground_ring_radius: 31.0,
            ground_camera_height: 1.7,
            ground_focal,
            surface_spacing: 0.25,
            ground_extent: 60.0,
            min_supported_share: 0.10,
            layout: CityLayout::Cross,
        }
    }

    /// The large city (`--scene city_large`, decision 182) at `width x height`: 3 x 3
    /// buildings on a grid of streets, 80 aerial and 120 street-level views, with the
    /// lenses, capture and check of [`RenderOptions::scaled`]; the ground truth
    /// surface covers the ground out to 70 m (the outer streets lie 39 m out).
    pub fn large(width: u32, height: u32) -> Self {
        RenderOptions {
            num_aerial: 80,
            num_ground: 120,
            ground_extent: 70.0,
            layout: CityLayout::Grid { blocks: 3 },
            ..RenderOptions::scaled(width, height)
        }
    }
}

impl RenderOptions {
    /// Checks every field's range.
    pub fn check(&self) -> Result<(), RenderError> {
        let bad = |field, reason: &str| {
            Err(RenderError::InvalidOption {
                field,
                reason: reason.to_string(),
            })
        };
        if self.width < 16 || self.height < 16 {
            return bad("width/height", "images must be at least 16x16 pixels");
        }
        if !(1..=8).contains(&self.supersampling) {
            return bad("supersampling", "must be 1 to 8");
        }
        if self.num_aerial + self.num_ground < 2 {
            return bad("num_aerial/num_ground", "need at least two images");
        }
        if !(self.aerial_tilt_deg >= 0.0 && self.aerial_tilt_deg < 80.0) {
            return bad("aerial_tilt_deg", "must be in [0, 80)");
        }
        if !(self.aerial_altitude > 30.0) {
            return bad(
                "aerial_altitude",
                "must be well above the buildings (> 30 m)",
            );
        }
        if !(self.ground_arc_deg > 0.0 && self.ground_arc_deg <= 360.0) {
            return bad("ground_arc_deg", "must be in (0, 360]");
        }
        if !(self.ground_ring_radius >= 27.0) {
            return bad(
                "ground_ring_radius",
                "must be at least 27 m (outside the buildings)",
            );
        }
        for (field, v) in [
            ("aerial_focal", self.aerial_focal),
            ("ground_focal", self.ground_focal),
            ("ground_camera_height", self.ground_camera_height),
            ("surface_spacing", self.surface_spacing),
            ("ground_extent", self.ground_extent),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, "must be positive");
            }
        }
        if !(0.0..=1.0).contains(&self.min_supported_share) {
            return bad("min_supported_share", "must be in [0, 1]");
        }
        if let CityLayout::Grid { blocks } = self.layout {
            // One inner crossing at least for the aerial rings; 6 keeps it a city block.
            if !(2..=6).contains(&blocks) {
                return bad("layout", "a grid needs 2 to 6 blocks a side");
            }
        }
        Ok(())
    }
}

/// A box building: footprint centred at `center`, rotated by `yaw` about `z`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderBuilding {
    pub center: [f64; 2],
    pub half_size: [f64; 2],
    pub yaw: f64,
    pub height: f64,
    pub style: FacadeStyle,
}

impl RenderBuilding {
    /// World point to the building frame (origin at the footprint centre on the ground).
    pub fn to_local(&self, point_in_world: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.yaw.sin_cos();
        let dx = point_in_world.x - self.center[0];
        let dy = point_in_world.y - self.center[1];
        Vector3::new(c * dx + s * dy, -s * dx + c * dy, point_in_world.z)
    }

    /// Building-frame vector to the world frame.
    pub fn dir_to_world(&self, v_local: &Vector3<f64>) -> Vector3<f64> {
        let (s, c) = self.yaw.sin_cos();
        Vector3::new(
            c * v_local.x - s * v_local.y,
            s * v_local.x + c * v_local.y,
            v_local.z,
        )
    }

    /// Building-frame point to the world frame.
    pub fn to_world(&self, p_local: &Vector3<f64>) -> Vector3<f64> {
        let v = self.dir_to_world(p_local);
        Vector3::new(v.x + self.center[0], v.y + self.center[1], p_local.z)
    }

    /// Distance (m) in the ground plane from a world point to the footprint (0 inside).
    pub fn footprint_distance(&self, point_in_world: &Vector3<f64>) -> f64 {
        let l = self.to_local(point_in_world);
        let dx = (l.x.abs() - self.half_size[0]).max(0.0);
        let dy = (l.y.abs() - self.half_size[1]).max(0.0);
        dx.hypot(dy)
    }

    /// The eight corners in the world frame (bottom four then top four).
    pub fn corners_in_world(&self) -> [Vector3<f64>; 8] {
        let [hx, hy] = self.half_size;
        let mut out = [Vector3::zeros(); 8];
        for (i, (sx, sy)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .enumerate()
        {
            out[i] = self.to_world(&Vector3::new(sx * hx, sy * hy, 0.0));
            out[i + 4] = self.to_world(&Vector3::new(sx * hx, sy * hy, self.height));
        }
        out
    }

    /// Entry distance and face (0 +x, 1 -x, 2 +y, 3 -y, 4 roof) of a ray from outside.
    fn intersect(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<(f64, usize)> {
        let o = self.to_local(origin);
        let (s, c) = self.yaw.sin_cos();
        let d = Vector3::new(c * dir.x + s * dir.y, -s * dir.x + c * dir.y, dir.z);
        let lo = [-self.half_size[0], -self.half_size[1], 0.0];
        let hi = [self.half_size[0], self.half_size[1], self.height];
        let mut t_near = f64::NEG_INFINITY;
        let mut t_far = f64::INFINITY;
        let mut face = 0;
        for axis in 0..3 {
            if d[axis].abs() < 1e-12 {
                if o[axis] < lo[axis] || o[axis] > hi[axis] {
                    return None;
                }
                continue;
            }
            let t1 = (lo[axis] - o[axis]) / d[axis];
            let t2 = (hi[axis] - o[axis]) / d[axis];
            let (ta, tb, entry_face) = if t1 < t2 {
                // Entering through the low side.
                (t1, t2, [1, 3, 5][axis])
            } else {
                (t2, t1, [0, 2, 4][axis])
            };
            if ta > t_near {
                t_near = ta;
                face = entry_face;
            }
            t_far = t_far.min(tb);
        }
        if t_near > t_far || t_near <= 1e-9 || face == 5 {
            return None;
        }
        Some((t_near, face))
    }
}

/// One camera of the rendered scene.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderCamera {
    /// Image file name relative to the images folder (`aerial/…` or `ground/…`).
    pub name: String,
    pub aerial: bool,
    pub focal: f64,
    pub width: u32,
    pub height: u32,
    pub cam_from_world: Rigid3,
}

impl RenderCamera {
    /// COLMAP pixel coordinates of a world point, `None` behind the camera.
    pub fn project(&self, point_in_world: &Vector3<f64>) -> Option<[f64; 2]> {
        let p = self.cam_from_world.transform_point(point_in_world);
        if p.z <= 1e-9 {
            return None;
        }
        Some([
            self.focal * p.x / p.z + 0.5 * f64::from(self.width),
            self.focal * p.y / p.z + 0.5 * f64::from(self.height),
        ])
    }

    /// Whether a world point projects inside the image (in front of the camera).
    pub fn in_frame(&self, point_in_world: &Vector3<f64>) -> bool {
        self.project(point_in_world).is_some_and(|[x, y]| {
            x >= 0.0 && y >= 0.0 && x < f64::from(self.width) && y < f64::from(self.height)
        })
    }

    /// Unit ray direction in the world through COLMAP pixel coordinates `(x, y)`.
    pub fn ray_in_world(&self, x: f64, y: f64) -> Vector3<f64> {
        let d_cam = Vector3::new(
            (x - 0.5 * f64::from(self.width)) / self.focal,
            (y - 0.5 * f64::from(self.height)) / self.focal,
            1.0,
        );
        (self.cam_from_world.rotation.inverse() * d_cam).normalize()
    }

    pub fn center_in_world(&self) -> Vector3<f64> {
        self.cam_from_world.camera_center_in_world()
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HitSurface {
    Ground,
    /// Facade `face` (0 +x, 1 -x, 2 +y, 3 -y in the building frame) of a building.
    Facade {
        building: usize,
        face: usize,
    },
    Roof {
        building: usize,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    pub t: f64,
    pub surface: HitSurface,
    pub point_in_world: Vector3<f64>,
    pub normal_in_world: Vector3<f64>,
}

/// The rendered scene: layout, materials, sun and cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderScene {
    pub options: RenderOptions,
    pub buildings: Vec<RenderBuilding>,
    /// Unit vector towards the sun.
    pub sun_in_world: Vector3<f64>,
    pub cameras: Vec<RenderCamera>,
    /// Half width of the streets of the cross (m).
    pub street_half_width: f64,
    texture_seed: u64,
}

/// Camera rotation looking along `forward` with image "up" towards world `z`, rolled
/// by `roll` radians about the optical axis. Returns `cam_from_world`'s rotation.
pub(crate) fn look_rotation(forward: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let z = forward.normalize();
    let up = Vector3::z();
    let x = z.cross(&up).normalize();
    let y = z.cross(&x);
    let (s, c) = roll.sin_cos();
    let xr = x * c + y * s;
    let yr = -x * s + y * c;
    // Rows of cam_from_world are the camera axes in the world.
    Matrix3::from_rows(&[xr.transpose(), yr.transpose(), z.transpose()])
}

/// Draws of a street-level view tried before the best one is kept.
pub const MAX_VIEW_REDRAWS: usize = 50;

/// Street-level view `j` of the walk along the ring road: evenly spaced over
/// `ground_arc_deg`, jittered along and across the road, looking towards the centre
/// with jittered heading, a slight upward pitch and a small roll.
fn ground_view(options: &RenderOptions, j: usize, rng: &mut Rng) -> RenderCamera {
    let step = options.ground_arc_deg.to_radians() / options.num_ground as f64;
    let azimuth = step * (j as f64 + 0.5) + rng.range(-0.2, 0.2) * step;
    let radius = options.ground_ring_radius + rng.range(-1.5, 1.5);
    let center = Vector3::new(
        radius * azimuth.cos(),
        radius * azimuth.sin(),
        options.ground_camera_height,
    );
    street_camera(
        options,
        format!("ground/g{j:02}.png"),
        center,
        azimuth + std::f64::consts::PI,
        rng,
    )
}

/// A street-level camera at `center` facing `facing` (radians from +x): heading
/// jittered by ±10°, pitched up 7–13°, rolled ±2° (drawn from `rng` in that order).
pub fn street_camera(
    options: &RenderOptions,
    name: String,
    center: Vector3<f64>,
    facing: f64,
    rng: &mut Rng,
) -> RenderCamera {
    let heading = facing + rng.range(-10.0, 10.0).to_radians();
    let pitch = rng.range(7.0, 13.0).to_radians();
    let forward = Vector3::new(
        heading.cos() * pitch.cos(),
        heading.sin() * pitch.cos(),
        pitch.sin(),
    );
    let roll = rng.range(-2.0, 2.0).to_radians();
    let rotation = look_rotation(&forward, roll);
    RenderCamera {
        name,
        aerial: false,
        focal: options.ground_focal,
        width: options.width,
        height: options.height,
        cam_from_world: Rigid3::from_rotation_matrix(&rotation, -(rotation * center)),
    }
}

/// Street-level view `j` of the layout's walk.
fn street_view(
    options: &RenderOptions,
    street_half_width: f64,
    j: usize,
    rng: &mut Rng,
) -> RenderCamera {
    match options.layout {
        CityLayout::Cross => ground_view(options, j, rng),
        CityLayout::Grid { blocks } => {
            city_grid::ground_view(options, blocks, street_half_width, j, rng)
        }
    }
}

/// The facade style of one building, drawn from `rng`; `seed` keys its own hashes,
/// so every building's facades are its own.
fn facade_style(rng: &mut Rng, palettes: &[Rgb], seed: u64) -> FacadeStyle {
    let brick = rng.uniform() < 0.5;
    let wall = if brick {
        let r = rng.range(0.45, 0.6);
        [r, r * rng.range(0.45, 0.6), r * rng.range(0.3, 0.4)]
    } else {
        palettes[rng.below(palettes.len() as u64) as usize]
    };
    FacadeStyle {
        brick,
        wall,
        frame: if rng.uniform() < 0.5 {
            [0.85, 0.85, 0.82]
        } else {
            [0.2, 0.2, 0.22]
        },
        floor_height: rng.range(3.0, 3.6),
        bay_width: rng.range(2.6, 3.6),
        window_size: [rng.range(1.0, 1.6), rng.range(1.3, 1.8)],
        sill: rng.range(0.8, 1.0),
        blank_probability: rng.range(0.05, 0.2),
        roof: {
            let g = rng.range(0.35, 0.55);
            [g, g * rng.range(0.9, 1.0), g * rng.range(0.85, 1.0)]
        },
        seed,
    }
}

/// Aerial view `i` looking at a target near `around` from `azimuth` (the camera's
/// direction seen from the target): tilt, target, altitude and roll are drawn here.
fn aerial_view(
    options: &RenderOptions,
    i: usize,
    around: [f64; 2],
    azimuth: f64,
    rng: &mut Rng,
) -> RenderCamera {
    let tilt = (options.aerial_tilt_deg + rng.range(-3.0, 3.0)).to_radians();
    let target = Vector3::new(
        around[0] + rng.range(-4.0, 4.0),
        around[1] + rng.range(-4.0, 4.0),
        6.0,
    );
    // Direction from the camera to the target, `tilt` away from nadir.
    let forward = Vector3::new(
        -azimuth.cos() * tilt.sin(),
        -azimuth.sin() * tilt.sin(),
        -tilt.cos(),
    );
    let altitude = options.aerial_altitude + rng.range(-5.0, 5.0);
    let dist = (altitude - target.z) / tilt.cos();
    let center = target - forward * dist;
    let roll = rng
        .range(-options.aerial_max_roll_deg, options.aerial_max_roll_deg)
        .to_radians();
    let rotation = look_rotation(&forward, roll);
    RenderCamera {
        name: format!("aerial/a{i:02}.png"),
        aerial: true,
        focal: options.aerial_focal,
        width: options.width,
        height: options.height,
        cam_from_world: Rigid3::from_rotation_matrix(&rotation, -(rotation * center)),
    }
}

impl RenderScene {
    /// Draws the scene for `options` (deterministic in `options.seed`).
    pub fn generate(options: &RenderOptions) -> Result<RenderScene, RenderError> {
        options.check()?;
        let mut rng = Rng::new(options.seed ^ 0x5EED_0F_A3E1A1);
        let street_half_width = 4.5;
        let mut buildings = Vec::new();
        let palettes: [Rgb; 6] = [
            [0.62, 0.55, 0.44],
            [0.70, 0.66, 0.58],
            [0.55, 0.52, 0.50],
            [0.66, 0.50, 0.36],
            [0.72, 0.70, 0.64],
            [0.58, 0.60, 0.52],
        ];
        match options.layout {
            CityLayout::Cross => {
                for (q, (sx, sy)) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)]
                    .iter()
                    .enumerate()
                {
                    let half_size = [rng.range(4.0, 6.0), rng.range(4.0, 6.0)];
                    let yaw = rng.range(-10.0, 10.0).to_radians();
                    // Keep the footprint (rotated) clear of the street cross by 1 m.
                    let reach = half_size[0].max(half_size[1]) * 1.2;
                    let d = (street_half_width + 1.0 + reach).max(rng.range(11.0, 13.0));
                    let style = facade_style(
                        &mut rng,
                        &palettes,
                        options.seed.wrapping_mul(1000).wrapping_add(q as u64),
                    );
                    buildings.push(RenderBuilding {
                        center: [sx * d, sy * d],
                        half_size,
                        yaw,
                        height: rng.range(10.0, 22.0),
                        style,
                    });
                }
            }
            CityLayout::Grid { blocks } => {
                for index in 0..blocks * blocks {
                    let half_size = [rng.range(4.0, 6.0), rng.range(4.0, 6.0)];
                    let yaw = rng.range(-10.0, 10.0).to_radians();
                    // The default's bound on the rotated footprint, 1 m clear of the streets.
                    let reach = half_size[0].max(half_size[1]) * 1.2;
                    let shift = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
                    let center =
                        city_grid::building_center(blocks, index, reach, street_half_width, shift);
                    // Keys below 1000 per seed, as the default's: distinct per building.
                    let style = facade_style(
                        &mut rng,
                        &palettes,
                        options.seed.wrapping_mul(1000).wrapping_add(index as u64),
                    );
                    buildings.push(RenderBuilding {
                        center,
                        half_size,
                        yaw,
                        height: rng.range(10.0, 22.0),
                        style,
                    });
                }
            }
        }
        let sun_azimuth = rng.range(0.0, std::f64::consts::TAU);
        let sun_elevation = 50f64.to_radians();
        let sun_in_world = Vector3::new(
            sun_elevation.cos() * sun_azimuth.cos(),
            sun_elevation.cos() * sun_azimuth.sin(),
            sun_elevation.sin(),
        );

        let mut cameras = Vec::new();
        for i in 0..options.num_aerial {
            let (around, azimuth) = match options.layout {
                CityLayout::Cross => (
                    [0.0, 0.0],
                    std::f64::consts::TAU * i as f64 / options.num_aerial as f64
                        + rng.range(-10.0, 10.0).to_radians(),
                ),
                CityLayout::Grid { blocks } => city_grid::aerial_ring(options, blocks, i, &mut rng),
            };
            cameras.push(aerial_view(options, i, around, azimuth, &mut rng));
        }
        for j in 0..options.num_ground {
            cameras.push(street_view(options, street_half_width, j, &mut rng));
        }
        let mut scene = RenderScene {
            options: options.clone(),
            buildings,
            sun_in_world,
            cameras,
            street_half_width,
            texture_seed: rng.next_u64(),
        };
        for cam in &scene.cameras {
            if let Some(building) = scene.building_around(cam) {
                return Err(RenderError::CameraInsideBuilding {
                    name: cam.name.clone(),
                    building,
                });
            }
        }
        scene.redraw_unsupported_street_views();
        Ok(scene)
    }

    /// The building whose footprint (grown by 1 m, up to 1 m above its roof) holds
    /// the camera centre, if any.
    fn building_around(&self, cam: &RenderCamera) -> Option<usize> {
        let c = cam.center_in_world();
        self.buildings.iter().position(|building| {
            let l = building.to_local(&c);
            l.x.abs() < building.half_size[0] + 1.0
                && l.y.abs() < building.half_size[1] + 1.0
                && l.z < building.height + 1.0
        })
    }

    /// The capture check of the walk (see the module docs): a street-level view of
    /// which less than `min_supported_share` is [well seen](Self::supported_share)
    /// by two more views is drawn again, from a generator of its own (so no other
    /// view, texture or building changes), up to [`MAX_VIEW_REDRAWS`] times; the
    /// draw with the largest share is kept if none reaches it.
    fn redraw_unsupported_street_views(&mut self) {
        for index in 0..self.cameras.len() {
            if self.cameras[index].aerial {
                continue;
            }
            let mut best = (self.supported_share(index), self.cameras[index].clone());
            let j = index - self.options.num_aerial;
            for attempt in 0..MAX_VIEW_REDRAWS {
                if best.0 >= self.options.min_supported_share {
                    break;
                }
                let mut rng = Rng::new(
                    self.options.seed ^ 0x7A1C_0000_0000 ^ ((j as u64) << 16) ^ attempt as u64,
                );
                let candidate = street_view(&self.options, self.street_half_width, j, &mut rng);
                if self.building_around(&candidate).is_some() {
                    continue;
                }
                let previous = std::mem::replace(&mut self.cameras[index], candidate);
                let share = self.supported_share(index);
                if share > best.0 {
                    best = (share, self.cameras[index].clone());
                }
                self.cameras[index] = previous;
            }
            self.cameras[index] = best.1;
        }
    }

    /// Share of the facade seen by view `index` (a 40 x 30 grid of rays over the
    /// image; rays that hit the ground, a roof or the sky are not counted) that at
    /// least two other views see well: the point is in their frame and unoccluded,
    /// their ray to it lies within 60 degrees of the facade normal, and their ground
    /// sampling distance there (distance over focal length) is within 2x of this
    /// view's. The condition of a point a mapper can triangulate from two views and
    /// then use to place the third. 1 for a view that sees no facade.
    pub fn supported_share(&self, index: usize) -> f64 {
        let cam = &self.cameras[index];
        let c = cam.center_in_world();
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        let max_angle_cos = 60f64.to_radians().cos();
        let (mut total, mut supported) = (0usize, 0usize);
        for gy in 0..30 {
            for gx in 0..40 {
                let dir = cam.ray_in_world(
                    (f64::from(gx) + 0.5) / 40.0 * w,
                    (f64::from(gy) + 0.5) / 30.0 * h,
                );
                let Some(hit) = self.cast(&c, &dir) else {
                    continue;
                };
                if !matches!(hit.surface, HitSurface::Facade { .. }) {
                    continue;
                }
                total += 1;
                let gsd = hit.t / cam.focal;
                let seen_well = |(j, other): &(usize, &RenderCamera)| {
                    if *j == index {
                        return false;
                    }
                    if !other.in_frame(&hit.point_in_world) {
                        return false;
                    }
                    let oc = other.center_in_world();
                    let v = hit.point_in_world - oc;
                    let dist = v.norm();
                    let d = v / dist;
                    let ratio = dist / other.focal / gsd;
                    (-d).dot(&hit.normal_in_world) >= max_angle_cos
                        && (0.5..=2.0).contains(&ratio)
                        && self
                            .cast(&oc, &d)
                            .is_some_and(|o| (o.t - dist).abs() < 0.05)
                };
                if self
                    .cameras
                    .iter()
                    .enumerate()
                    .filter(seen_well)
                    .take(2)
                    .count()
                    == 2
                {
                    supported += 1;
                }
            }
        }
        if total == 0 {
            1.0
        } else {
            supported as f64 / total as f64
        }
    }

    /// The facade ground sampling distances (m per pixel: distance over focal) of
    /// the aerial (`aerial`) or the street-level views, sorted: 4 rays per image near
    /// its centre, at (0.5, 0.5), (0.3, 0.5), (0.7, 0.5) and (0.5, 0.35) of the frame,
    /// facade hits only. The measure the lenses of decision 180 were chosen on.
    pub fn facade_gsd(&self, aerial: bool) -> Vec<f64> {
        let mut out = Vec::new();
        for cam in self.cameras.iter().filter(|c| c.aerial == aerial) {
            let c = cam.center_in_world();
            let (w, h) = (f64::from(cam.width), f64::from(cam.height));
            for (fx, fy) in [(0.5, 0.5), (0.3, 0.5), (0.7, 0.5), (0.5, 0.35)] {
                let dir = cam.ray_in_world(fx * w, fy * h);
                if let Some(hit) = self.cast(&c, &dir) {
                    if matches!(hit.surface, HitSurface::Facade { .. }) {
                        out.push(hit.t / cam.focal);
                    }
                }
            }
        }
        out.sort_by(f64::total_cmp);
        out
    }

    /// The surface points view `index` sees: the hits of a 40 x 30 grid of rays over
    /// its image (rays into the sky hit nothing and are left out).
    fn grid_hits(&self, index: usize) -> Vec<Vector3<f64>> {
        let cam = &self.cameras[index];
        let c = cam.center_in_world();
        let (w, h) = (f64::from(cam.width), f64::from(cam.height));
        (0..30)
            .flat_map(|gy| (0..40).map(move |gx| (gx, gy)))
            .filter_map(|(gx, gy)| {
                let dir = cam.ray_in_world(
                    (f64::from(gx) + 0.5) / 40.0 * w,
                    (f64::from(gy) + 0.5) / 30.0 * h,
                );
                self.cast(&c, &dir).map(|hit| hit.point_in_world)
            })
            .collect()
    }

    /// Share of `points` that view `b` sees: in its frame and unoccluded; 0 for none.
    fn seen_share(&self, points: &[Vector3<f64>], b: usize) -> f64 {
        let other = &self.cameras[b];
        let oc = other.center_in_world();
        let seen = points
            .iter()
            .filter(|p| {
                let v = *p - oc;
                let dist = v.norm();
                other.in_frame(p)
                    && self
                        .cast(&oc, &(v / dist))
                        .is_some_and(|o| (o.t - dist).abs() < 0.05)
            })
            .count();
        if points.is_empty() {
            0.0
        } else {
            seen as f64 / points.len() as f64
        }
    }

    /// Share of the surface view `a` sees (a 40 x 30 grid of rays over its image;
    /// rays into the sky are not counted) that view `b` sees too: in its frame and
    /// unoccluded. 0 when `a` sees no surface.
    pub fn overlap_share(&self, a: usize, b: usize) -> f64 {
        self.seen_share(&self.grid_hits(a), b)
    }

    /// Every pair of views `(a, b)`, `a < b`, with the larger of its two
    /// [overlap shares](Self::overlap_share); a pair overlaps (shares visible
    /// surface) when it is above 0. In parallel over the first view.
    pub fn overlaps(&self) -> Vec<((usize, usize), f64)> {
        let hits: Vec<Vec<Vector3<f64>>> = (0..self.cameras.len())
            .into_par_iter()
            .map(|i| self.grid_hits(i))
            .collect();
        let n = self.cameras.len();
        (0..n)
            .into_par_iter()
            .flat_map_iter(|a| {
                let hits = &hits;
                (a + 1..n).map(move |b| {
                    let share = self
                        .seen_share(&hits[a], b)
                        .max(self.seen_share(&hits[b], a));
                    ((a, b), share)
                })
            })
            .collect()
    }

    /// The nearest surface a ray from `origin` along unit `dir` hits.
    pub fn cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<(f64, HitSurface, Vector3<f64>)> = None;
        if dir.z < -1e-12 && origin.z > 0.0 {
            let t = -origin.z / dir.z;
            best = Some((t, HitSurface::Ground, Vector3::z()));
        }
        for (b, building) in self.buildings.iter().enumerate() {
            if let Some((t, face)) = building.intersect(origin, dir) {
                if best.as_ref().is_none_or(|(bt, _, _)| t < *bt) {
                    let (surface, n_local) = match face {
                        0 => (
                            HitSurface::Facade {
                                building: b,
                                face: 0,
                            },
                            Vector3::x(),
                        ),
                        1 => (
                            HitSurface::Facade {
                                building: b,
                                face: 1,
                            },
                            -Vector3::x(),
                        ),
                        2 => (
                            HitSurface::Facade {
                                building: b,
                                face: 2,
                            },
                            Vector3::y(),
                        ),
                        3 => (
                            HitSurface::Facade {
                                building: b,
                                face: 3,
                            },
                            -Vector3::y(),
                        ),
                        _ => (HitSurface::Roof { building: b }, Vector3::z()),
                    };
                    best = Some((t, surface, building.dir_to_world(&n_local)));
                }
            }
        }
        best.map(|(t, surface, normal_in_world)| Hit {
            t,
            surface,
            point_in_world: origin + dir * t,
            normal_in_world,
        })
    }

    /// Whether a straight path from `point` towards the sun is blocked by a building.
    fn in_shadow(&self, point: &Vector3<f64>, normal: &Vector3<f64>) -> bool {
        let origin = point + normal * 1e-4;
        self.buildings
            .iter()
            .any(|b| b.intersect(&origin, &self.sun_in_world).is_some())
    }

    /// What kind of ground lies at `(x, y)`, with the lane offset and the along-street
    /// coordinate of the nearest street.
    fn ground_kind(&self, x: f64, y: f64) -> (GroundKind, f64, f64) {
        if let CityLayout::Grid { blocks } = self.options.layout {
            let near = self.near_building(x, y);
            return city_grid::ground_kind(blocks, self.street_half_width, near, x, y);
        }
        let r = (x * x + y * y).sqrt();
        let ring_mid = self.options.ground_ring_radius;
        let ring = (r - ring_mid, ring_mid * y.atan2(x));
        let cross_x = (x, y); // street along y, lane offset x
        let cross_y = (y, -x); // street along x, lane offset y
        let mut best = ring;
        for cand in [cross_x, cross_y] {
            if cand.0.abs() < best.0.abs() && r < ring_mid {
                best = cand;
            }
        }
        let hw = self.street_half_width;
        if best.0.abs() < hw {
            return (GroundKind::Street, best.0, best.1);
        }
        if self.near_building(x, y) || best.0.abs() < hw + 2.0 {
            (GroundKind::Sidewalk, best.0, best.1)
        } else {
            (GroundKind::Grass, best.0, best.1)
        }
    }

    /// Whether `(x, y)` lies within 2.5 m of a footprint (the pavement around it).
    fn near_building(&self, x: f64, y: f64) -> bool {
        self.buildings.iter().any(|b| {
            let l = b.to_local(&Vector3::new(x, y, 0.0));
            l.x.abs() < b.half_size[0] + 2.5 && l.y.abs() < b.half_size[1] + 2.5
        })
    }

    /// Unshaded material colour of a surface point seen with sample size `footprint`.
    pub fn albedo(
        &self,
        surface: HitSurface,
        point_in_world: &Vector3<f64>,
        footprint: f64,
    ) -> Rgb {
        match surface {
            HitSurface::Ground => {
                let (kind, lane, along) = self.ground_kind(point_in_world.x, point_in_world.y);
                ground_color(
                    self.texture_seed,
                    kind,
                    point_in_world.x,
                    point_in_world.y,
                    lane,
                    along,
                    footprint,
                )
            }
            HitSurface::Facade { building, face } => {
                let b = &self.buildings[building];
                let l = b.to_local(point_in_world);
                let [hx, hy] = b.half_size;
                // u runs left to right seen from outside the face.
                let (u, width) = match face {
                    0 => (l.y + hy, 2.0 * hy),
                    1 => (hy - l.y, 2.0 * hy),
                    2 => (hx - l.x, 2.0 * hx),
                    _ => (l.x + hx, 2.0 * hx),
                };
                facade_color(&b.style, face as u64, u, l.z, width, b.height, footprint)
            }
            HitSurface::Roof { building } => {
                let b = &self.buildings[building];
                let l = b.to_local(point_in_world);
                roof_color(&b.style, l.x, l.y, b.half_size, footprint)
            }
        }
    }

    /// Shaded linear colour seen along a ray whose samples are `pixel_angle` radians apart.
    fn shade(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, pixel_angle: f64) -> Rgb {
        let Some(hit) = self.cast(origin, dir) else {
            return sky_color(dir.z);
        };
        let cos_view = hit.normal_in_world.dot(dir).abs().max(0.05);
        let footprint = hit.t * pixel_angle / cos_view;
        let albedo = self.albedo(hit.surface, &hit.point_in_world, footprint);
        let lambert = hit.normal_in_world.dot(&self.sun_in_world).max(0.0);
        let lit = if lambert > 0.0 && !self.in_shadow(&hit.point_in_world, &hit.normal_in_world) {
            lambert
        } else {
            0.0
        };
        let light = 0.35 + 0.9 * lit;
        // Distance haze.
        let haze = 1.0 - (-hit.t / 900.0).exp();
        let c = [albedo[0] * light, albedo[1] * light, albedo[2] * light];
        let sky = sky_color(0.3);
        [
            c[0] + (sky[0] - c[0]) * haze,
            c[1] + (sky[1] - c[1]) * haze,
            c[2] + (sky[2] - c[2]) * haze,
        ]
    }

    /// Renders the image of camera `index` as 8-bit RGB rows (top row first).
    pub fn render(&self, index: usize) -> image::RgbImage {
        render_image(
            &self.cameras[index],
            self.options.supersampling,
            |origin, dir, pixel_angle| self.shade(origin, dir, pixel_angle),
        )
    }

    /// The ground truth as a COLMAP model: camera 1 (aerial) and 2 (ground), PINHOLE,
    /// principal point at the image centre in COLMAP's convention; images 1.. in
    /// camera order with their poses; no 2D or 3D points.
    pub fn ground_truth(&self) -> Reconstruction {
        let mut rec = Reconstruction::default();
        let (w, h) = (
            u64::from(self.options.width),
            u64::from(self.options.height),
        );
        for (id, focal) in [
            (1u32, self.options.aerial_focal),
            (2, self.options.ground_focal),
        ] {
            rec.cameras.insert(
                id,
                Camera {
                    camera_id: id,
                    model: CameraModel::Pinhole,
                    width: w,
                    height: h,
                    params: vec![focal, focal, 0.5 * w as f64, 0.5 * h as f64],
                },
            );
        }
        for (i, cam) in self.cameras.iter().enumerate() {
            let (qvec, tvec) = cam.cam_from_world.to_colmap();
            let image_id = i as u32 + 1;
            rec.images.insert(
                image_id,
                Image {
                    image_id,
                    qvec,
                    tvec,
                    camera_id: if cam.aerial { 1 } else { 2 },
                    name: cam.name.clone(),
                    points2d: Vec::new(),
                },
            );
        }
        rec
    }

    /// The ground truth surface as coloured points on a regular lattice: facades and
    /// roofs every `surface_spacing` m, the ground (outside the footprints) every
    /// twice that within `ground_extent` of the centre.
    pub fn surface_cloud(&self) -> PointCloud {
        let step = self.options.surface_spacing;
        let mut points = Vec::new();
        let mut colors = Vec::new();
        let mut push = |scene: &RenderScene, surface: HitSurface, p: Vector3<f64>| {
            let c = scene.albedo(surface, &p, step);
            points.push([p.x, p.y, p.z]);
            colors.push([
                encode_channel(c[0]),
                encode_channel(c[1]),
                encode_channel(c[2]),
            ]);
        };
        for (b, building) in self.buildings.iter().enumerate() {
            let [hx, hy] = building.half_size;
            let nz = (building.height / step).round() as i64;
            for (face, (len, half_other)) in [
                (2.0 * hy, hx),
                (2.0 * hy, hx),
                (2.0 * hx, hy),
                (2.0 * hx, hy),
            ]
            .iter()
            .enumerate()
            {
                let nu = (len / step).round() as i64;
                for iu in 0..=nu {
                    let s = -0.5 * len + iu as f64 * len / nu as f64;
                    for iz in 0..=nz {
                        let z = iz as f64 * building.height / nz as f64;
                        let local = match face {
                            0 => Vector3::new(*half_other, s, z),
                            1 => Vector3::new(-half_other, s, z),
                            2 => Vector3::new(s, *half_other, z),
                            _ => Vector3::new(s, -half_other, z),
                        };
                        push(
                            self,
                            HitSurface::Facade { building: b, face },
                            building.to_world(&local),
                        );
                    }
                }
            }
            let (nx, ny) = (
                (2.0 * hx / step).round() as i64,
                (2.0 * hy / step).round() as i64,
            );
            for ix in 1..nx {
                for iy in 1..ny {
                    let local = Vector3::new(
                        -hx + ix as f64 * 2.0 * hx / nx as f64,
                        -hy + iy as f64 * 2.0 * hy / ny as f64,
                        building.height,
                    );
                    push(
                        self,
                        HitSurface::Roof { building: b },
                        building.to_world(&local),
                    );
                }
            }
        }
        let g = 2.0 * step;
        let n = (self.options.ground_extent / g).round() as i64;
        for ix in -n..=n {
            for iy in -n..=n {
                let p = Vector3::new(ix as f64 * g, iy as f64 * g, 0.0);
                let inside = self.buildings.iter().any(|b| {
                    let l = b.to_local(&p);
                    l.x.abs() < b.half_size[0] && l.y.abs() < b.half_size[1]
                });
                if !inside {
                    push(self, HitSurface::Ground, p);
                }
            }
        }
        PointCloud {
            points,
            colors: Some(colors),
        }
    }
}

/// Renders camera `cam` with `n x n` rays per pixel: `shade(origin, dir, pixel_angle)`
/// gives the linear colour along a unit ray whose samples are `pixel_angle` radians
/// apart; the mean of a pixel's samples is encoded with gamma 2.2. Rows run in
/// parallel; each pixel depends only on its own rays, so the bytes do not depend on
/// the order.
pub(crate) fn render_image(
    cam: &RenderCamera,
    n: u32,
    shade: impl Fn(&Vector3<f64>, &Vector3<f64>, f64) -> Rgb + Sync,
) -> image::RgbImage {
    let origin = cam.center_in_world();
    let pixel_angle = 1.0 / (cam.focal * f64::from(n));
    let (w, h) = (cam.width, cam.height);
    let rows: Vec<Vec<u8>> = (0..h)
        .into_par_iter()
        .map(|row| {
            let mut out = Vec::with_capacity(3 * w as usize);
            for col in 0..w {
                let mut acc = [0.0; 3];
                for sy in 0..n {
                    for sx in 0..n {
                        let x = f64::from(col) + (f64::from(sx) + 0.5) / f64::from(n);
                        let y = f64::from(row) + (f64::from(sy) + 0.5) / f64::from(n);
                        let c = shade(&origin, &cam.ray_in_world(x, y), pixel_angle);
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                    }
                }
                let norm = 1.0 / f64::from(n * n);
                for a in acc {
                    out.push(encode_channel(a * norm));
                }
            }
            out
        })
        .collect();
    let data: Vec<u8> = rows.into_iter().flatten().collect();
    // Length is width * height * 3 by construction.
    image::RgbImage::from_raw(w, h, data).unwrap_or_else(|| image::RgbImage::new(w, h))
}

/// Linear [0, 1] to 8-bit with gamma 2.2.
pub(crate) fn encode_channel(v: f64) -> u8 {
    (v.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

/// Encodes `image` as PNG bytes (deterministic for the same pixels).
pub fn encode_png(name: &str, image: &image::RgbImage) -> Result<Vec<u8>, RenderError> {
    let mut buf = std::io::Cursor::new(Vec::new());
    image
        .write_to(&mut buf, image::ImageFormat::Png)
        .map_err(|source| RenderError::Encode {
            name: name.to_string(),
            source,
        })?;
    Ok(buf.into_inner())
}

/// A rendered scene with its ground truth, as [`write_scene_files`] writes it.
pub trait RenderedImages: Sync {
    /// The cameras; a camera's `name` is its image's path under `images/`.
    fn cameras(&self) -> &[RenderCamera];
    /// The image of camera `index`.
    fn render(&self, index: usize) -> image::RgbImage;
    /// The ground truth cameras as a COLMAP model (no points).
    fn ground_truth(&self) -> Reconstruction;
    /// The ground truth surface as coloured points.
    fn surface_cloud(&self) -> PointCloud;
}

impl RenderedImages for RenderScene {
    fn cameras(&self) -> &[RenderCamera] {
        &self.cameras
    }
    fn render(&self, index: usize) -> image::RgbImage {
        RenderScene::render(self, index)
    }
    fn ground_truth(&self) -> Reconstruction {
        RenderScene::ground_truth(self)
    }
    fn surface_cloud(&self) -> PointCloud {
        RenderScene::surface_cloud(self)
    }
}

/// Writes the scene into the folder `dir` (which must exist): the images under
/// `images/` by camera name (the city: `images/aerial/*.png`, `images/ground/*.png`),
/// `gt/` (the ground truth, COLMAP text model) and `gt_surface.ply`. `progress` is
/// called before each image with its index and name.
pub fn write_scene_files(
    scene: &impl RenderedImages,
    dir: &std::path::Path,
    mut progress: impl FnMut(usize, &str),
) -> Result<(), RenderError> {
    for (i, cam) in scene.cameras().iter().enumerate() {
        progress(i, &cam.name);
        let path = dir.join("images").join(&cam.name);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|source| RenderError::Io {
                path: parent.to_path_buf(),
                action: "creating the folder",
                source,
            })?;
        }
        let bytes = encode_png(&cam.name, &scene.render(i))?;
        std::fs::write(&path, bytes).map_err(|source| RenderError::Io {
            path: path.clone(),
            action: "writing the image",
            source,
        })?;
    }
    write_model(
        &scene.ground_truth(),
        &dir.join("gt"),
        ModelFormat::Text,
        false,
    )?;
    write_ply(
        &dir.join("gt_surface.ply"),
        &scene.surface_cloud(),
        PlyPrecision::F32,
        false,
    )?;
    Ok(())
}
