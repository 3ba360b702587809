//! A rendered object scene with exact ground truth: a nearly symmetric round temple
//! (a tholos) on a dark plain floor, seen by a ring of cameras around it, as the
//! object scenes photogrammetry is tested on (a temple or statuette on a dark
//! backdrop, views on a ring). It is the scene of the failure of symmetric objects:
//! a matcher is tempted to match a bay on the front with the same bay on the back.
//!
//! Decisions and assumptions (docs/decisions/181-object-scene.md):
//! - World frame: metres, `z` up, floor `z = 0`, the temple's axis the `z` axis.
//!   Cameras, pixels and poses as in [`super::render`] (PINHOLE, principal point at
//!   the image centre, COLMAP's pixel convention, `cam_from_world`).
//! - Geometry repeats under rotation by one bay, `360° / BAYS` with [`BAYS`] = 12:
//!   a two-step round plinth, 12 columns on a ring, a 12-sided cella whose faces lie
//!   between the columns, a round entablature on the columns and a hemispherical
//!   dome. Twelve bays: few enough that a bay spans a good part of the image, many
//!   enough that several identical bays are in every view.
//! - Texture is weak and never repeats: low-contrast stone grain and mottling from
//!   3D noise of the world position (so no seam and no copy per bay), weathering
//!   stains darker towards the base, masonry joints with a tint per block, and a few
//!   distinct marks (lichen, rust streaks, chipped stone) placed by the seed. The
//!   marks and the lighting are what let a right reconstruction tell the bays apart.
//! - Floor and backdrop are dark and nearly textureless (albedo 0.02 with ±3 %
//!   noise; rays above the horizon see a constant dark backdrop), as on a turntable
//!   against black cloth: nothing around the object breaks its symmetry.
//! - Cameras: `num_views` on a ring around the axis, evenly spaced in azimuth
//!   (jittered ±4°), each at `distance` m (±0.8) from a target near the temple's
//!   middle (jittered ±0.25 m across, ±0.3 m in height), seen from an elevation of
//!   `elevation_deg` ±7°, rolled up to ±3°, horizontal field of view `fov_deg`.
//!   The defaults (50°, 15 m, 25°) keep the whole temple in every frame, filling
//!   about half its width and three quarters of its height.
//! - Lighting: a sun at a seeded azimuth and an elevation of 35–60°, with cast
//!   shadows, plus ambient light; 8-bit output with gamma 2.2.
//! - Seeds vary the texture details (noise, block tints, marks), the stone's tint,
//!   the sun and the camera jitter; the geometry is the same for every seed.
//!   Pixels are independent, so the rayon-parallel render is identical bit for bit
//!   to a serial one.
//! - The ground truth surface: every surface a camera above the floor can see,
//!   sampled on a lattice every `surface_spacing` m (the floor every twice that,
//!   within [`FLOOR_EXTENT`] m of the axis), with colours; points on a face that
//!   another solid covers (the plinth under a column) are left out.
use nalgebra::Vector3;

use super::object_texture::{albedo, ObjectTexture};
use super::render::{
    encode_channel, focal_for_fov, look_rotation, render_image, RenderCamera, RenderError,
    RenderedImages,
};
use super::render_texture::Rgb;
use crate::colmap::model::ply::PointCloud;
use crate::colmap::{Camera, CameraModel, Image, Reconstruction};
use crate::geometry::rigid3::Rigid3;
use crate::util::rng::Rng;

/// Number of identical bays around the axis (columns, cella faces).
pub const BAYS: usize = 12;
/// Plinth steps: (radius, top height) in metres, lower step first.
pub const STEPS: [(f64, f64); 2] = [(3.4, 0.25), (3.1, 0.5)];
/// Radius of the ring of column axes and of a column (m); columns stand on the
/// plinth and carry the entablature.
pub const COLUMN_RING: f64 = 2.7;
pub const COLUMN_RADIUS: f64 = 0.17;
/// Height of the column tops, the bottom of the entablature (m).
pub const COLUMN_TOP: f64 = 3.4;
/// Distance from the axis to a face of the 12-sided cella (m).
pub const CELLA_APOTHEM: f64 = 1.9;
/// Entablature: radius and top height (m); the dome sits on it.
pub const ENTABLATURE_RADIUS: f64 = 2.95;
pub const ENTABLATURE_TOP: f64 = 3.85;
/// Radius of the hemispherical dome (m), centred on the axis at the entablature top.
pub const DOME_RADIUS: f64 = 2.1;
/// Half size of the square of floor sampled into the ground truth surface (m).
pub const FLOOR_EXTENT: f64 = 8.0;

/// Options of the object scene; [`ObjectOptions::default`] is the 800x600, 16-view
/// scene of `tiepoint synth --scene object`.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectOptions {
    /// Seed of every random choice (texture details, lighting, camera jitter).
    pub seed: u64,
    /// Image width and height (pixels).
    pub width: u32,
    pub height: u32,
    /// Supersampling: `n x n` rays per pixel.
    pub supersampling: u32,
    /// Number of views on the ring.
    pub num_views: usize,
    /// Horizontal field of view (degrees); the focal length follows from the width.
    pub fov_deg: f64,
    /// Distance from a camera to its target near the temple's middle (m).
    pub distance: f64,
    /// Mean elevation of the cameras above the horizontal, seen from the target (degrees).
    pub elevation_deg: f64,
    /// Spacing of the ground truth surface lattice (m).
    pub surface_spacing: f64,
}

impl Default for ObjectOptions {
    fn default() -> Self {
        ObjectOptions::scaled(800, 600)
    }
}

impl ObjectOptions {
    /// The scene at `width x height` with 16 views: the field of view stays 50°
    /// (the focal length scales with the width).
    pub fn scaled(width: u32, height: u32) -> Self {
        ObjectOptions {
            seed: 0,
            width,
            height,
            supersampling: 3,
            num_views: 16,
            fov_deg: 50.0,
            distance: 15.0,
            elevation_deg: 25.0,
            surface_spacing: 0.05,
        }
    }

    /// Focal length in pixels: `(width / 2) / tan(fov / 2)`.
    pub fn focal(&self) -> f64 {
        focal_for_fov(self.width, self.fov_deg)
    }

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
        if self.num_views < 2 {
            return bad("num_views", "need at least two images");
        }
        if !(self.fov_deg > 10.0 && self.fov_deg < 120.0) {
            return bad("fov_deg", "must be in (10, 120)");
        }
        // 8 m at the lowest elevation (elevation_deg - 7 >= 3°) keeps every camera
        // more than 2 m outside the temple (radius 3.4 m, height 5.95 m).
        if !(self.distance >= 8.0 && self.distance <= 200.0) {
            return bad("distance", "must be in [8, 200] m");
        }
        if !(self.elevation_deg >= 10.0 && self.elevation_deg <= 75.0) {
            return bad("elevation_deg", "must be in [10, 75]");
        }
        if !(self.surface_spacing.is_finite() && self.surface_spacing >= 0.01) {
            return bad("surface_spacing", "must be at least 0.01 m");
        }
        Ok(())
    }
}

/// A part of the temple, as a ray hit reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectPart {
    Floor,
    /// Plinth step 0 (lower) or 1.
    Step(usize),
    /// Column `k`, its axis at azimuth `k * 360° / BAYS`.
    Column(usize),
    /// Cella face `k` (centred at azimuth `(k + 0.5) * 360° / BAYS`); `BAYS` is its top.
    Cella(usize),
    Entablature,
    Dome,
}

/// A convex solid of the temple.
#[derive(Debug, Clone, PartialEq)]
pub enum Solid {
    /// Vertical cylinder with flat caps.
    Cylinder {
        center: [f64; 2],
        radius: f64,
        z0: f64,
        z1: f64,
    },
    /// Regular vertical prism around the axis: face `k`'s outward normal at azimuth
    /// `phase + k * 360° / sides`, at `apothem` from the axis.
    Prism {
        sides: usize,
        apothem: f64,
        phase: f64,
        z0: f64,
        z1: f64,
    },
    /// Upper half of a sphere on the axis, centred at height `z0`.
    Dome { z0: f64, radius: f64 },
}

const EPS: f64 = 1e-9;

impl Solid {
    /// Entry distance, outward normal and face index (prism faces; `sides` for a
    /// cap) of a ray from outside along unit `dir`.
    pub fn intersect(
        &self,
        origin: &Vector3<f64>,
        dir: &Vector3<f64>,
    ) -> Option<(f64, Vector3<f64>, usize)> {
        match *self {
            Solid::Cylinder {
                center,
                radius,
                z0,
                z1,
            } => cylinder_hit(origin, dir, center, radius, [z0, z1]),
            Solid::Prism {
                sides,
                apothem,
                phase,
                z0,
                z1,
            } => prism_hit(origin, dir, sides, apothem, phase, [z0, z1]),
            Solid::Dome { z0, radius } => {
                let oc = origin - Vector3::new(0.0, 0.0, z0);
                let b = oc.dot(dir);
                let disc = b * b - (oc.norm_squared() - radius * radius);
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                let p = origin + dir * t;
                // Below the equator the entablature covers the sphere.
                (t > EPS && p.z >= z0).then(|| (t, (p - Vector3::new(0.0, 0.0, z0)) / radius, 0))
            }
        }
    }

    /// Whether `p` lies inside the solid or within `tol` of it.
    pub fn contains(&self, p: &Vector3<f64>, tol: f64) -> bool {
        match *self {
            Solid::Cylinder {
                center,
                radius,
                z0,
                z1,
            } => {
                (p.x - center[0]).hypot(p.y - center[1]) <= radius + tol
                    && p.z >= z0 - tol
                    && p.z <= z1 + tol
            }
            Solid::Prism {
                sides,
                apothem,
                phase,
                z0,
                z1,
            } => {
                p.z >= z0 - tol
                    && p.z <= z1 + tol
                    && (0..sides).all(|k| {
                        let a = phase + std::f64::consts::TAU * k as f64 / sides as f64;
                        p.x * a.cos() + p.y * a.sin() <= apothem + tol
                    })
            }
            Solid::Dome { z0, radius } => {
                p.z >= z0 - tol && (p - Vector3::new(0.0, 0.0, z0)).norm() <= radius + tol
            }
        }
    }
}

/// Nearest entry into a capped vertical cylinder (side, then the caps).
fn cylinder_hit(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    center: [f64; 2],
    radius: f64,
    [z0, z1]: [f64; 2],
) -> Option<(f64, Vector3<f64>, usize)> {
    let (ox, oy) = (o.x - center[0], o.y - center[1]);
    let mut best: Option<(f64, Vector3<f64>, usize)> = None;
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-15 {
        let b = ox * d.x + oy * d.y;
        let disc = b * b - a * (ox * ox + oy * oy - radius * radius);
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            let z = o.z + t * d.z;
            if t > EPS && z >= z0 && z <= z1 {
                let n = Vector3::new(ox + t * d.x, oy + t * d.y, 0.0) / radius;
                best = Some((t, n, 1));
            }
        }
    }
    if d.z.abs() > 1e-15 {
        for (z, from_outside, nz) in [(z1, o.z > z1, 1.0), (z0, o.z < z0, -1.0)] {
            let t = (z - o.z) / d.z;
            let (x, y) = (ox + t * d.x, oy + t * d.y);
            if from_outside
                && t > EPS
                && x * x + y * y <= radius * radius
                && best.as_ref().is_none_or(|b| t < b.0)
            {
                best = Some((t, Vector3::new(0.0, 0.0, nz), 1));
            }
        }
    }
    best
}

/// Entry into a regular vertical prism (slabs of its faces and its caps).
fn prism_hit(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    sides: usize,
    apothem: f64,
    phase: f64,
    [z0, z1]: [f64; 2],
) -> Option<(f64, Vector3<f64>, usize)> {
    let mut t_near = f64::NEG_INFINITY;
    let mut t_far = f64::INFINITY;
    let mut entry = (Vector3::zeros(), 0);
    let face_plane = |k: usize| {
        let a = phase + std::f64::consts::TAU * k as f64 / sides as f64;
        (Vector3::new(a.cos(), a.sin(), 0.0), apothem, k)
    };
    let caps = [(Vector3::z(), z1, sides), (-Vector3::z(), -z0, sides)];
    for (n, offset, face) in (0..sides).map(face_plane).chain(caps) {
        let denom = n.dot(d);
        let num = offset - n.dot(o);
        if denom.abs() < 1e-15 {
            if num < 0.0 {
                return None;
            }
            continue;
        }
        let t = num / denom;
        if denom < 0.0 {
            if t > t_near {
                t_near = t;
                entry = (n, face);
            }
        } else {
            t_far = t_far.min(t);
        }
    }
    (t_near <= t_far && t_near > EPS).then_some((t_near, entry.0, entry.1))
}

/// The temple as solids, each with the part it is: the same for every seed.
pub fn temple_solids() -> Vec<(ObjectPart, Solid)> {
    let bay = std::f64::consts::TAU / BAYS as f64;
    let mut solids = Vec::new();
    for (i, (radius, top)) in STEPS.iter().enumerate() {
        solids.push((
            ObjectPart::Step(i),
            Solid::Cylinder {
                center: [0.0, 0.0],
                radius: *radius,
                z0: 0.0,
                z1: *top,
            },
        ));
    }
    let plinth_top = STEPS[1].1;
    for k in 0..BAYS {
        let a = bay * k as f64;
        solids.push((
            ObjectPart::Column(k),
            Solid::Cylinder {
                center: [COLUMN_RING * a.cos(), COLUMN_RING * a.sin()],
                radius: COLUMN_RADIUS,
                z0: plinth_top,
                z1: COLUMN_TOP,
            },
        ));
    }
    solids.push((
        ObjectPart::Cella(0),
        Solid::Prism {
            sides: BAYS,
            apothem: CELLA_APOTHEM,
            phase: 0.5 * bay,
            z0: plinth_top,
            z1: COLUMN_TOP,
        },
    ));
    solids.push((
        ObjectPart::Entablature,
        Solid::Cylinder {
            center: [0.0, 0.0],
            radius: ENTABLATURE_RADIUS,
            z0: COLUMN_TOP,
            z1: ENTABLATURE_TOP,
        },
    ));
    solids.push((
        ObjectPart::Dome,
        Solid::Dome {
            z0: ENTABLATURE_TOP,
            radius: DOME_RADIUS,
        },
    ));
    solids
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectHit {
    pub t: f64,
    pub part: ObjectPart,
    pub point_in_world: Vector3<f64>,
    pub normal_in_world: Vector3<f64>,
}

/// The object scene: the temple, its texture, the sun and the cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectScene {
    pub options: ObjectOptions,
    pub solids: Vec<(ObjectPart, Solid)>,
    /// Unit vector towards the sun.
    pub sun_in_world: Vector3<f64>,
    pub cameras: Vec<RenderCamera>,
    pub texture: ObjectTexture,
}

/// Linear colour of the backdrop (rays above the horizon).
const BACKDROP: Rgb = [0.012, 0.012, 0.013];
/// Ambient light and the sun's strength (linear, times the albedo).
const AMBIENT: f64 = 0.3;
const SUN: f64 = 0.85;

impl ObjectScene {
    /// Draws the scene for `options` (deterministic in `options.seed`).
    pub fn generate(options: &ObjectOptions) -> Result<ObjectScene, RenderError> {
        options.check()?;
        let mut rng = Rng::new(options.seed ^ 0x0B1E_C77E_3A1E);
        let sun_azimuth = rng.range(0.0, std::f64::consts::TAU);
        let sun_elevation = rng.range(35.0, 60.0).to_radians();
        let sun_in_world = Vector3::new(
            sun_elevation.cos() * sun_azimuth.cos(),
            sun_elevation.cos() * sun_azimuth.sin(),
            sun_elevation.sin(),
        );
        let focal = options.focal();
        let mut cameras = Vec::with_capacity(options.num_views);
        for k in 0..options.num_views {
            let azimuth = std::f64::consts::TAU * k as f64 / options.num_views as f64
                + rng.range(-4.0, 4.0).to_radians();
            let elevation = (options.elevation_deg + rng.range(-7.0, 7.0)).to_radians();
            let dist = options.distance + rng.range(-0.8, 0.8);
            let target = Vector3::new(
                rng.range(-0.25, 0.25),
                rng.range(-0.25, 0.25),
                2.9 + rng.range(-0.3, 0.3),
            );
            let center = target
                + dist
                    * Vector3::new(
                        elevation.cos() * azimuth.cos(),
                        elevation.cos() * azimuth.sin(),
                        elevation.sin(),
                    );
            let roll = rng.range(-3.0, 3.0).to_radians();
            let rotation = look_rotation(&(target - center), roll);
            cameras.push(RenderCamera {
                name: format!("object/v{k:02}.png"),
                aerial: false,
                focal,
                width: options.width,
                height: options.height,
                cam_from_world: Rigid3::from_rotation_matrix(&rotation, -(rotation * center)),
            });
        }
        let solids = temple_solids();
        let texture_seed = rng.next_u64();
        let texture = ObjectTexture::generate(texture_seed, |o, d| {
            cast_solids(&solids, o, d).map(|h| h.point_in_world)
        });
        Ok(ObjectScene {
            options: options.clone(),
            solids,
            sun_in_world,
            cameras,
            texture,
        })
    }

    /// The nearest surface a ray from `origin` along unit `dir` hits (the floor is
    /// the plane `z = 0`).
    pub fn cast(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<ObjectHit> {
        cast_solids(&self.solids, origin, dir)
    }

    /// Shaded linear colour along a ray whose samples are `pixel_angle` radians apart.
    fn shade(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, pixel_angle: f64) -> Rgb {
        let Some(hit) = self.cast(origin, dir) else {
            return BACKDROP;
        };
        let cos_view = hit.normal_in_world.dot(dir).abs().max(0.05);
        let footprint = hit.t * pixel_angle / cos_view;
        let c = albedo(&self.texture, hit.part, &hit.point_in_world, footprint);
        let lambert = hit.normal_in_world.dot(&self.sun_in_world).max(0.0);
        let shadow_origin = hit.point_in_world + hit.normal_in_world * 1e-6;
        let lit = lambert > 0.0
            && (!may_hit_temple(&shadow_origin, &self.sun_in_world)
                || self
                    .solids
                    .iter()
                    .all(|(_, s)| s.intersect(&shadow_origin, &self.sun_in_world).is_none()));
        let light = AMBIENT + if lit { SUN * lambert } else { 0.0 };
        [c[0] * light, c[1] * light, c[2] * light]
    }

    /// Renders the image of camera `index` as 8-bit RGB rows (top row first).
    pub fn render(&self, index: usize) -> image::RgbImage {
        render_image(
            &self.cameras[index],
            self.options.supersampling,
            |origin, dir, pixel_angle| self.shade(origin, dir, pixel_angle),
        )
    }

    /// The ground truth as a COLMAP model: camera 1, PINHOLE, principal point at the
    /// image centre in COLMAP's convention; images 1.. in camera order with their
    /// poses; no 2D or 3D points.
    pub fn ground_truth(&self) -> Reconstruction {
        let mut rec = Reconstruction::default();
        let (w, h) = (
            u64::from(self.options.width),
            u64::from(self.options.height),
        );
        let focal = self.options.focal();
        rec.cameras.insert(
            1,
            Camera {
                camera_id: 1,
                model: CameraModel::Pinhole,
                width: w,
                height: h,
                params: vec![focal, focal, 0.5 * w as f64, 0.5 * h as f64],
            },
        );
        for (i, cam) in self.cameras.iter().enumerate() {
            let (qvec, tvec) = cam.cam_from_world.to_colmap();
            let image_id = i as u32 + 1;
            rec.images.insert(
                image_id,
                Image {
                    image_id,
                    qvec,
                    tvec,
                    camera_id: 1,
                    name: cam.name.clone(),
                    points2d: Vec::new(),
                },
            );
        }
        rec
    }

    /// The ground truth surface as coloured points (module docs).
    pub fn surface_cloud(&self) -> PointCloud {
        let step = self.options.surface_spacing;
        let mut points = Vec::new();
        let mut colors = Vec::new();
        for (part, p) in surface_lattice(step) {
            let covered = self
                .solids
                .iter()
                .any(|(other, s)| !same_solid(*other, part) && s.contains(&p, 1e-9));
            if covered {
                continue;
            }
            let c = albedo(&self.texture, part, &p, step);
            points.push([p.x, p.y, p.z]);
            colors.push([
                encode_channel(c[0]),
                encode_channel(c[1]),
                encode_channel(c[2]),
            ]);
        }
        PointCloud {
            points,
            colors: Some(colors),
        }
    }
}

/// Whether two parts are the same solid (the cella's faces are one prism).
fn same_solid(a: ObjectPart, b: ObjectPart) -> bool {
    matches!((a, b), (ObjectPart::Cella(_), ObjectPart::Cella(_))) || a == b
}

/// The cylinder around the whole temple: (radius, height) in metres.
const BOUNDS: (f64, f64) = (STEPS[0].0, ENTABLATURE_TOP + DOME_RADIUS);

/// Whether a ray can meet the temple: it starts inside its bounding cylinder or
/// enters it. Only a shortcut: rays that cannot are not tested against each solid.
fn may_hit_temple(origin: &Vector3<f64>, dir: &Vector3<f64>) -> bool {
    let (r, h) = BOUNDS;
    let margin = 1e-6;
    (origin.x.hypot(origin.y) <= r + margin && origin.z <= h + margin)
        || cylinder_hit(origin, dir, [0.0, 0.0], r + margin, [-margin, h + margin]).is_some()
}

/// The nearest hit of a ray among the floor and `solids`.
fn cast_solids(
    solids: &[(ObjectPart, Solid)],
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
) -> Option<ObjectHit> {
    let mut best: Option<(f64, ObjectPart, Vector3<f64>)> = None;
    if dir.z < -1e-12 && origin.z > 0.0 {
        best = Some((-origin.z / dir.z, ObjectPart::Floor, Vector3::z()));
    }
    let solids = if may_hit_temple(origin, dir) {
        solids
    } else {
        &[]
    };
    for (part, solid) in solids {
        if let Some((t, n, face)) = solid.intersect(origin, dir) {
            if best.as_ref().is_none_or(|b| t < b.0) {
                let part = match part {
                    ObjectPart::Cella(_) => ObjectPart::Cella(face),
                    other => *other,
                };
                best = Some((t, part, n));
            }
        }
    }
    best.map(|(t, part, normal_in_world)| ObjectHit {
        t,
        part,
        point_in_world: origin + dir * t,
        normal_in_world,
    })
}

/// Points on every surface a camera above the floor can see, each with its part,
/// on a lattice of spacing `step` (the floor `2 * step`); covered points included
/// (the caller drops them).
fn surface_lattice(step: f64) -> Vec<(ObjectPart, Vector3<f64>)> {
    let tau = std::f64::consts::TAU;
    let mut out = Vec::new();
    let count = |len: f64| ((len / step).round() as usize).max(1);
    // Vertical cylinder sides: (part, centre, radius, z0, z1).
    let mut sides = vec![
        (ObjectPart::Step(0), [0.0, 0.0], STEPS[0].0, 0.0, STEPS[0].1),
        (ObjectPart::Step(1), [0.0, 0.0], STEPS[1].0, 0.0, STEPS[1].1),
        (
            ObjectPart::Entablature,
            [0.0, 0.0],
            ENTABLATURE_RADIUS,
            COLUMN_TOP,
            ENTABLATURE_TOP,
        ),
    ];
    for k in 0..BAYS {
        let a = tau * k as f64 / BAYS as f64;
        sides.push((
            ObjectPart::Column(k),
            [COLUMN_RING * a.cos(), COLUMN_RING * a.sin()],
            COLUMN_RADIUS,
            STEPS[1].1,
            COLUMN_TOP,
        ));
    }
    for (part, c, r, z0, z1) in sides {
        let (na, nz) = (count(tau * r).max(8), count(z1 - z0));
        for ia in 0..na {
            let a = tau * ia as f64 / na as f64;
            for iz in 0..=nz {
                let z = z0 + (z1 - z0) * iz as f64 / nz as f64;
                out.push((
                    part,
                    Vector3::new(c[0] + r * a.cos(), c[1] + r * a.sin(), z),
                ));
            }
        }
    }
    // Flat tops (discs, the covered middle dropped by the caller) and the floor.
    for (part, r, z, s) in [
        (ObjectPart::Step(0), STEPS[0].0, STEPS[0].1, step),
        (ObjectPart::Step(1), STEPS[1].0, STEPS[1].1, step),
        (
            ObjectPart::Entablature,
            ENTABLATURE_RADIUS,
            ENTABLATURE_TOP,
            step,
        ),
        (
            ObjectPart::Floor,
            FLOOR_EXTENT * std::f64::consts::SQRT_2,
            0.0,
            2.0 * step,
        ),
    ] {
        let n = (FLOOR_EXTENT.min(r) / s).floor() as i64;
        for ix in -n..=n {
            for iy in -n..=n {
                let (x, y) = (ix as f64 * s, iy as f64 * s);
                if x.hypot(y) <= r {
                    out.push((part, Vector3::new(x, y, z)));
                }
            }
        }
    }
    // Cella faces: along each face and up.
    let bay = tau / BAYS as f64;
    let half = CELLA_APOTHEM * (0.5 * bay).tan();
    let (nu, nz) = (count(2.0 * half), count(COLUMN_TOP - STEPS[1].1));
    for k in 0..BAYS {
        let a = (k as f64 + 0.5) * bay;
        let (n, t) = (
            Vector3::new(a.cos(), a.sin(), 0.0),
            Vector3::new(-a.sin(), a.cos(), 0.0),
        );
        for iu in 0..=nu {
            let u = -half + 2.0 * half * iu as f64 / nu as f64;
            for iz in 0..=nz {
                let z = STEPS[1].1 + (COLUMN_TOP - STEPS[1].1) * iz as f64 / nz as f64;
                let p = n * CELLA_APOTHEM + t * u;
                out.push((ObjectPart::Cella(k), Vector3::new(p.x, p.y, z)));
            }
        }
    }
    // The dome: rings of latitude.
    let nphi = count(0.25 * tau * DOME_RADIUS);
    for ip in 0..=nphi {
        let phi = 0.25 * tau * ip as f64 / nphi as f64;
        let ring = DOME_RADIUS * phi.cos();
        let na = if ring < 0.5 * step {
            1
        } else {
            count(tau * ring)
        };
        for ia in 0..na {
            let a = tau * ia as f64 / na as f64;
            out.push((
                ObjectPart::Dome,
                Vector3::new(
                    ring * a.cos(),
                    ring * a.sin(),
                    ENTABLATURE_TOP + DOME_RADIUS * phi.sin(),
                ),
            ));
        }
    }
    out
}

impl RenderedImages for ObjectScene {
    fn cameras(&self) -> &[RenderCamera] {
        &self.cameras
    }
    fn render(&self, index: usize) -> image::RgbImage {
        ObjectScene::render(self, index)
    }
    fn ground_truth(&self) -> Reconstruction {
        ObjectScene::ground_truth(self)
    }
    fn surface_cloud(&self) -> PointCloud {
        ObjectScene::surface_cloud(self)
    }
}
