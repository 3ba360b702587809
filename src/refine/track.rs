//! Multi-view track refinement on image patches at full resolution (the paper's
//! feature track optimisation of §3.2.2, after Detector-free SfM): every track's
//! observations are moved to sub-pixel agreement with one reference observation.
//!
//! Decisions:
//! - **Reference observation**: by default the one seen at the finest scale, i.e.
//!   the camera that sees the point with the most pixels per metre (mean focal length
//!   over depth); its position is never changed. Anchoring to the finest view keeps
//!   the metric error of the anchor smallest. [`ReferenceRule::MedianScale`] (the
//!   observation of median scale, as Detector-free SfM picks) is the alternative.
//! - **Warp**: a square template of `2·half_window+1` pixels on the *target* image's
//!   pixel grid is sampled from the reference image through the homography induced by
//!   the plane through the 3D point facing the reference camera (fronto-parallel to
//!   it), linearised at the point's projection (an affine map; the window is small).
//!   Where the reference is finer than the target (the usual case) each template pixel
//!   averages a 3×3 sub-grid of its footprint against aliasing.
//! - **Matching**: zero-normalised cross-correlation at every integer offset within
//!   `search_radius_px` of the current observation, then Lucas–Kanade (Gauss–Newton
//!   on translation, with gain and bias of the template) from the best offset.
//! - **Acceptance**: the template must have texture (standard deviation of at least
//!   `min_texture_std` grey levels) in two directions (smaller/larger eigenvalue of its
//!   structure tensor at least `min_isotropy`), the correlation peak must be inside the
//!   search window, Lucas–Kanade must converge, the final correlation must reach
//!   `min_correlation` and the move must stay within `max_move_px`. Otherwise the
//!   observation is kept where it is. Windows that leave either image are skipped.
//! - **Memory**: images are decoded to 8-bit grey and kept in a cache of at most
//!   `max_cached_images`; work is grouped by (target, reference) image pairs and the
//!   observations of one pair are refined in parallel (rayon).
//!
//! - **Known limit**: the plane faces the reference camera, not the surface; where
//!   the reference sees the surface obliquely the warp's foreshortening is off and
//!   matches are biased by about 0.1 px (tests/refine_patch.rs measures it).
//!
//! Measured with `colmap_scripts/refine_bench.sh` (dense 1440-px connect models of
//! Herz-Jesus-P8 and fountain-P11): with the patch step the mean reprojection error
//! after round 2 is about 0.30 px instead of 0.37–0.38 px without, with more
//! observations kept, so `tiepoint refine` runs it by default.
//!
//! Pixel convention: model coordinates are COLMAP's (first pixel centre at 0.5, 0.5);
//! the pixel of row `r`, column `c` is sampled at `(c + 0.5, r + 0.5)`.
//!
//! Assumed: the cameras of the model are good to a few pixels (the warp only has to
//! bring the patches into rough agreement) and the images in `image_path` are the
//! ones the model was made from, at the cameras' sizes (checked per image).
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use nalgebra::{Matrix2, Matrix4, Vector2, Vector3, Vector4};
use rayon::prelude::*;
use serde::Serialize;

use crate::colmap::camera_models::CameraModelError;
use crate::colmap::{Camera, Image, Reconstruction, TrackElement};
use crate::geometry::Rigid3;

use super::TrackRefinement;

/// How the reference observation of a track is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ReferenceRule {
    /// The observation with the most pixels per metre (focal length / depth).
    FinestScale,
    /// The observation of median pixels per metre (lower median).
    MedianScale,
}

/// Options of [`PatchTrackRefinement`]; each field says its default.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchRefineOptions {
    /// Template half size in target pixels (window `2h+1`). Default: 7.
    pub half_window: usize,
    /// Integer search radius around the current observation, pixels. Default: 5
    /// (the matcher is good to about 1 px at 1440 px, 2–3 px in a 3072-px original;
    /// on Herz-Jesus-P8, 5 moved more observations than 3 and gave a lower mean
    /// reprojection error).
    pub search_radius_px: usize,
    /// Largest accepted move, pixels. Default: 5.0.
    pub max_move_px: f64,
    /// Smallest accepted final zero-normalised correlation. Default: 0.85.
    pub min_correlation: f64,
    /// Smallest template standard deviation, grey levels (0–255). Default: 3.0.
    pub min_texture_std: f64,
    /// Smallest ratio of the template structure tensor's eigenvalues. Default: 0.05.
    pub min_isotropy: f64,
    /// Reference rule. Default: [`ReferenceRule::FinestScale`].
    pub reference: ReferenceRule,
    /// Decoded images kept at once (at least 2). Default: 16.
    pub max_cached_images: usize,
}

impl Default for PatchRefineOptions {
    fn default() -> Self {
        Self {
            half_window: 7,
            search_radius_px: 5,
            max_move_px: 5.0,
            min_correlation: 0.85,
            min_texture_std: 3.0,
            min_isotropy: 0.05,
            reference: ReferenceRule::FinestScale,
            max_cached_images: 16,
        }
    }
}

/// What can go wrong; each variant names the image.
#[derive(Debug, thiserror::Error)]
pub enum TrackRefineError {
    #[error("reading image {path}: {source}")]
    Image {
        path: PathBuf,
        source: image::ImageError,
    },
    #[error("image {path} is {width}x{height} pixels but its camera {camera_id} is {camera_width}x{camera_height}")]
    ImageSize {
        path: PathBuf,
        width: u32,
        height: u32,
        camera_id: u32,
        camera_width: u64,
        camera_height: u64,
    },
    #[error("image {image_id} is named by a track but is not in the model")]
    MissingImage { image_id: u32 },
    #[error("image {image_id}: camera {camera_id} is not in the model")]
    MissingCamera { image_id: u32, camera_id: u32 },
    #[error("image {image_id} has no 2D point {point2d_idx}")]
    MissingPoint2D { image_id: u32, point2d_idx: u32 },
    #[error("camera {camera_id}: {source}")]
    Camera {
        camera_id: u32,
        source: CameraModelError,
    },
    #[error("invalid track refinement options: {0}")]
    InvalidOptions(String),
}

/// Counts of one pass over the model.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PatchRefineStats {
    /// Tracks with at least two observations in front of their cameras.
    pub tracks: usize,
    /// Non-reference observations considered.
    pub observations: usize,
    pub moved: usize,
    pub outside_image: usize,
    pub textureless: usize,
    pub edge_like: usize,
    pub peak_on_search_border: usize,
    pub not_converged: usize,
    pub low_correlation: usize,
    pub move_too_large: usize,
    /// Of the moved observations, pixels.
    pub mean_move_px: f64,
    pub median_move_px: f64,
    pub seconds: f64,
}

/// Why one observation was kept (or that it moved).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outcome {
    Moved([f64; 2]),
    OutsideImage,
    Textureless,
    EdgeLike,
    PeakOnSearchBorder,
    NotConverged,
    LowCorrelation,
    MoveTooLarge,
}

/// An 8-bit grey image, row major.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl GrayImage {
    /// Reads any format of the `image` crate as luminance.
    pub fn open(path: &Path) -> Result<Self, TrackRefineError> {
        let img = image::open(path).map_err(|source| TrackRefineError::Image {
            path: path.to_path_buf(),
            source,
        })?;
        let g = img.to_luma8();
        Ok(Self {
            width: g.width() as usize,
            height: g.height() as usize,
            data: g.into_raw(),
        })
    }

    /// Bilinear value at COLMAP pixel coordinates (first pixel centre at 0.5);
    /// `None` unless all four neighbours are inside.
    #[inline]
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        let xa = x - 0.5;
        let ya = y - 0.5;
        let x0 = xa.floor();
        let y0 = ya.floor();
        if !(x0 >= 0.0 && y0 >= 0.0) {
            return None;
        }
        let (c, r) = (x0 as usize, y0 as usize);
        if c + 1 >= self.width || r + 1 >= self.height {
            return None;
        }
        let fx = xa - x0;
        let fy = ya - y0;
        let i = r * self.width + c;
        let v00 = self.data[i] as f64;
        let v01 = self.data[i + 1] as f64;
        let v10 = self.data[i + self.width] as f64;
        let v11 = self.data[i + self.width + 1] as f64;
        Some((1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11))
    }
}

/// A camera of the model with its pose, ready for projection.
#[derive(Debug, Clone)]
pub struct View<'a> {
    pub camera: &'a Camera,
    pub cam_from_world: Rigid3,
}

impl<'a> View<'a> {
    pub fn of(rec: &'a Reconstruction, image: &'a Image) -> Result<Self, TrackRefineError> {
        let camera = rec
            .cameras
            .get(&image.camera_id)
            .ok_or(TrackRefineError::MissingCamera {
                image_id: image.image_id,
                camera_id: image.camera_id,
            })?;
        Ok(Self {
            camera,
            cam_from_world: Rigid3::from_colmap(image.qvec, image.tvec),
        })
    }

    fn project(&self, point_in_world: &Vector3<f64>) -> Option<Vector2<f64>> {
        let p = self.cam_from_world.transform_point(point_in_world);
        self.camera
            .model
            .project(&self.camera.params, [p.x, p.y, p.z])
            .map(Vector2::from)
    }

    fn camera_error(&self, source: CameraModelError) -> TrackRefineError {
        TrackRefineError::Camera {
            camera_id: self.camera.camera_id,
            source,
        }
    }
}

/// The affine map (centre in the reference image, 2×2 Jacobian) that takes pixel
/// offsets around `point_in_world`'s projection in `target` to the reference image,
/// through the plane through the point that faces the reference camera. `None` when
/// the point or the plane is behind either camera.
pub fn plane_induced_affine(
    reference: &View,
    target: &View,
    point_in_world: &Vector3<f64>,
) -> Result<Option<(Vector2<f64>, Matrix2<f64>)>, TrackRefineError> {
    let depth_in_ref = reference.cam_from_world.transform_point(point_in_world).z;
    if depth_in_ref < f64::EPSILON {
        return Ok(None);
    }
    let Some(centre_in_target) = target.project(point_in_world) else {
        return Ok(None);
    };
    let ref_rotation = reference.cam_from_world.rotation_matrix();
    let axis_in_world = ref_rotation.row(2).transpose();
    let offset = reference.cam_from_world.translation.z;
    let target_from_world_inv = target.cam_from_world.inverse();
    let target_centre_in_world = target.cam_from_world.camera_center_in_world();
    // Target pixel -> plane -> reference pixel.
    let map = |xy: Vector2<f64>| -> Result<Option<Vector2<f64>>, TrackRefineError> {
        let uv = target
            .camera
            .model
            .cam_from_img(&target.camera.params, [xy.x, xy.y])
            .map_err(|e| target.camera_error(e))?;
        let ray_in_world = target_from_world_inv.rotation * Vector3::new(uv[0], uv[1], 1.0);
        let denom = axis_in_world.dot(&ray_in_world);
        if denom.abs() < 1e-12 {
            return Ok(None);
        }
        let s = (depth_in_ref - offset - axis_in_world.dot(&target_centre_in_world)) / denom;
        if s <= 0.0 {
            return Ok(None);
        }
        Ok(reference.project(&(target_centre_in_world + s * ray_in_world)))
    };
    let Some(centre_in_ref) = map(centre_in_target)? else {
        return Ok(None);
    };
    let mut jacobian = Matrix2::zeros();
    for axis in 0..2 {
        let mut step = Vector2::zeros();
        step[axis] = 1.0;
        let (Some(plus), Some(minus)) =
            (map(centre_in_target + step)?, map(centre_in_target - step)?)
        else {
            return Ok(None);
        };
        jacobian.set_column(axis, &((plus - minus) / 2.0));
    }
    Ok(Some((centre_in_ref, jacobian)))
}

/// Refines one observation: `target_xy` in `target` towards agreement with
/// `reference_xy` in `reference`, `ref_from_target` mapping target pixel offsets to
/// reference pixel offsets (see [`plane_induced_affine`]).
pub fn refine_observation(
    reference: &GrayImage,
    reference_xy: Vector2<f64>,
    target: &GrayImage,
    target_xy: Vector2<f64>,
    ref_from_target: &Matrix2<f64>,
    options: &PatchRefineOptions,
) -> Outcome {
    let h = options.half_window as i64;
    let side = (2 * h + 1) as usize;
    let n = side * side;
    // Template on the target grid, sampled from the reference image.
    let scale = ref_from_target.determinant().abs().sqrt();
    let sub: &[f64] = if scale > 1.2 {
        &[-1.0 / 3.0, 0.0, 1.0 / 3.0]
    } else {
        &[0.0]
    };
    let mut template = Vec::with_capacity(n);
    for dy in -h..=h {
        for dx in -h..=h {
            let mut sum = 0.0;
            for &sy in sub {
                for &sx in sub {
                    let q = Vector2::new(dx as f64 + sx, dy as f64 + sy);
                    let p = reference_xy + ref_from_target * q;
                    match reference.sample(p.x, p.y) {
                        Some(v) => sum += v,
                        None => return Outcome::OutsideImage,
                    }
                }
            }
            template.push(sum / (sub.len() * sub.len()) as f64);
        }
    }
    let Some((template_norm, template_std)) = normalise(&template) else {
        return Outcome::Textureless;
    };
    if template_std < options.min_texture_std {
        return Outcome::Textureless;
    }
    // Structure tensor of the template (central differences inside).
    let (mut gxx, mut gxy, mut gyy) = (0.0, 0.0, 0.0);
    for r in 1..side - 1 {
        for c in 1..side - 1 {
            let gx = (template_norm[r * side + c + 1] - template_norm[r * side + c - 1]) / 2.0;
            let gy = (template_norm[(r + 1) * side + c] - template_norm[(r - 1) * side + c]) / 2.0;
            gxx += gx * gx;
            gxy += gx * gy;
            gyy += gy * gy;
        }
    }
    let tr = gxx + gyy;
    let disc = ((gxx - gyy).powi(2) + 4.0 * gxy * gxy).sqrt();
    let (l_max, l_min) = ((tr + disc) / 2.0, (tr - disc) / 2.0);
    if !(l_max > 0.0) || l_min / l_max < options.min_isotropy {
        return Outcome::EdgeLike;
    }
    // Integer search: the target region sampled once around the observation.
    let r = options.search_radius_px as i64;
    let big = (2 * (h + r) + 1) as usize;
    let mut region = Vec::with_capacity(big * big);
    for dy in -(h + r)..=(h + r) {
        for dx in -(h + r)..=(h + r) {
            match target.sample(target_xy.x + dx as f64, target_xy.y + dy as f64) {
                Some(v) => region.push(v),
                None => return Outcome::OutsideImage,
            }
        }
    }
    let mut best = (f64::NEG_INFINITY, 0i64, 0i64);
    let mut window = vec![0.0; n];
    // Zero-normalised correlation in one pass over the region (the template is zero
    // mean, so the window's mean only enters its variance).
    let template_sum: f64 = template_norm.iter().sum();
    let score = |ox: i64, oy: i64| {
        let (mut sw, mut sww, mut swt) = (0.0, 0.0, 0.0);
        for wy in 0..side {
            let start = (wy as i64 + oy + r) as usize * big + (ox + r) as usize;
            let row = &region[start..start + side];
            let trow = &template_norm[wy * side..(wy + 1) * side];
            for (w, t) in row.iter().zip(trow) {
                sw += w;
                sww += w * w;
                swt += w * t;
            }
        }
        let nf = n as f64;
        let mean = sw / nf;
        let sxx = sww - sw * mean;
        if sxx <= 1e-12 {
            return 0.0;
        }
        (swt - mean * template_sum) / (sxx * nf).sqrt()
    };
    for oy in -r..=r {
        for ox in -r..=r {
            let c = score(ox, oy);
            if c > best.0 {
                best = (c, ox, oy);
            }
        }
    }
    if best.1.abs() == r || best.2.abs() == r {
        return Outcome::PeakOnSearchBorder;
    }
    // Lucas–Kanade: target(x + d + q) ≈ gain · template(q) + bias.
    let mut d = Vector2::new(best.1 as f64, best.2 as f64);
    let mut gain = template_std;
    let mut bias = template.iter().sum::<f64>() / n as f64;
    let mut converged = false;
    for _ in 0..30 {
        let mut jtj = Matrix4::<f64>::zeros();
        let mut jtr = Vector4::<f64>::zeros();
        let mut k = 0;
        for dy in -h..=h {
            for dx in -h..=h {
                let x = target_xy.x + d.x + dx as f64;
                let y = target_xy.y + d.y + dy as f64;
                let (Some(v), Some(xp), Some(xm), Some(yp), Some(ym)) = (
                    target.sample(x, y),
                    target.sample(x + 0.5, y),
                    target.sample(x - 0.5, y),
                    target.sample(x, y + 0.5),
                    target.sample(x, y - 0.5),
                ) else {
                    return Outcome::OutsideImage;
                };
                let t = template_norm[k];
                k += 1;
                let residual = v - gain * t - bias;
                let j = Vector4::new(xp - xm, yp - ym, -t, -1.0);
                jtj += j * j.transpose();
                jtr += j * residual;
            }
        }
        let Some(chol) = jtj.cholesky() else {
            return Outcome::NotConverged;
        };
        let step = -chol.solve(&jtr);
        d += Vector2::new(step[0], step[1]);
        gain += step[2];
        bias += step[3];
        if !(d.norm() <= options.max_move_px + 1.0) {
            return Outcome::MoveTooLarge;
        }
        if step[0].hypot(step[1]) < 1e-4 {
            converged = true;
            break;
        }
    }
    if !converged || !(gain > 0.0) {
        return Outcome::NotConverged;
    }
    if d.norm() > options.max_move_px {
        return Outcome::MoveTooLarge;
    }
    for (k, (dy, dx)) in (-h..=h)
        .flat_map(|dy| (-h..=h).map(move |dx| (dy, dx)))
        .enumerate()
    {
        match target.sample(target_xy.x + d.x + dx as f64, target_xy.y + d.y + dy as f64) {
            Some(v) => window[k] = v,
            None => return Outcome::OutsideImage,
        }
    }
    if correlation(&template_norm, &window) < options.min_correlation {
        return Outcome::LowCorrelation;
    }
    Outcome::Moved([target_xy.x + d.x, target_xy.y + d.y])
}

/// Zero mean, unit standard deviation copy and the standard deviation; `None` for
/// a constant patch.
fn normalise(values: &[f64]) -> Option<(Vec<f64>, f64)> {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    let std = var.sqrt();
    if !(std > 1e-9) {
        return None;
    }
    Some((values.iter().map(|v| (v - mean) / std).collect(), std))
}

/// Zero-normalised cross-correlation of `window` with a normalised template.
fn correlation(template_norm: &[f64], window: &[f64]) -> f64 {
    let n = window.len() as f64;
    let mean = window.iter().sum::<f64>() / n;
    let mut sxx = 0.0;
    let mut sxt = 0.0;
    for (w, t) in window.iter().zip(template_norm) {
        let w = w - mean;
        sxx += w * w;
        sxt += w * t;
    }
    if sxx <= 1e-12 {
        return 0.0;
    }
    sxt / (sxx * n).sqrt()
}

/// Pixels per metre of `point_in_world` in `view` (mean focal length over depth);
/// `None` behind the camera.
fn pixels_per_metre(
    view: &View,
    point_in_world: &Vector3<f64>,
) -> Result<Option<f64>, TrackRefineError> {
    let depth = view.cam_from_world.transform_point(point_in_world).z;
    if depth < f64::EPSILON {
        return Ok(None);
    }
    let f = view
        .camera
        .model
        .mean_focal_length(&view.camera.params)
        .map_err(|e| view.camera_error(e))?;
    Ok(Some(f / depth))
}

/// One observation to refine.
#[derive(Debug, Clone)]
struct WorkItem {
    target: TrackElement,
    reference_xy: Vector2<f64>,
    target_xy: Vector2<f64>,
    ref_from_target: Matrix2<f64>,
}

/// Picks every track's reference observation and the work per (target, reference)
/// image pair. Returns the number of tracks and the work.
fn plan(
    rec: &Reconstruction,
    rule: ReferenceRule,
) -> Result<(usize, BTreeMap<(u32, u32), Vec<WorkItem>>), TrackRefineError> {
    let mut views = HashMap::new();
    for image in rec.images.values() {
        views.insert(image.image_id, View::of(rec, image)?);
    }
    let xy_of = |el: &TrackElement| -> Result<Vector2<f64>, TrackRefineError> {
        let image = rec
            .images
            .get(&el.image_id)
            .ok_or(TrackRefineError::MissingImage {
                image_id: el.image_id,
            })?;
        let p = image.points2d.get(el.point2d_idx as usize).ok_or(
            TrackRefineError::MissingPoint2D {
                image_id: el.image_id,
                point2d_idx: el.point2d_idx,
            },
        )?;
        Ok(Vector2::from(p.xy))
    };
    let mut tracks = 0;
    let mut work: BTreeMap<(u32, u32), Vec<WorkItem>> = BTreeMap::new();
    for point in rec.points3d.values() {
        let xyz = Vector3::from(point.xyz);
        let mut scored = Vec::with_capacity(point.track.len());
        for el in &point.track {
            let view = views
                .get(&el.image_id)
                .ok_or(TrackRefineError::MissingImage {
                    image_id: el.image_id,
                })?;
            if let Some(s) = pixels_per_metre(view, &xyz)? {
                scored.push((s, *el));
            }
        }
        if scored.len() < 2 {
            continue;
        }
        tracks += 1;
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        let reference = match rule {
            ReferenceRule::FinestScale => scored[0].1,
            ReferenceRule::MedianScale => scored[scored.len() / 2].1,
        };
        let reference_xy = xy_of(&reference)?;
        let ref_view = &views[&reference.image_id];
        for &(_, el) in &scored {
            if el == reference {
                continue;
            }
            let target_view = &views[&el.image_id];
            let target_xy = xy_of(&el)?;
            // Observations with no warp still count as considered.
            let ref_from_target = plane_induced_affine(ref_view, target_view, &xyz)?
                .map(|(_, j)| j)
                .unwrap_or_else(|| Matrix2::from_element(f64::NAN));
            work.entry((el.image_id, reference.image_id))
                .or_default()
                .push(WorkItem {
                    target: el,
                    reference_xy,
                    target_xy,
                    ref_from_target,
                });
        }
    }
    Ok((tracks, work))
}

/// A small least-recently-used cache of decoded images.
struct ImageCache<'a> {
    rec: &'a Reconstruction,
    image_path: &'a Path,
    capacity: usize,
    images: Vec<(u32, Arc<GrayImage>)>,
}

impl<'a> ImageCache<'a> {
    fn get(&mut self, image_id: u32) -> Result<Arc<GrayImage>, TrackRefineError> {
        if let Some(pos) = self.images.iter().position(|(id, _)| *id == image_id) {
            let entry = self.images.remove(pos);
            let img = entry.1.clone();
            self.images.push(entry);
            return Ok(img);
        }
        let image = self
            .rec
            .images
            .get(&image_id)
            .ok_or(TrackRefineError::MissingImage { image_id })?;
        let camera =
            self.rec
                .cameras
                .get(&image.camera_id)
                .ok_or(TrackRefineError::MissingCamera {
                    image_id,
                    camera_id: image.camera_id,
                })?;
        let path = self.image_path.join(&image.name);
        let img = GrayImage::open(&path)?;
        if img.width as u64 != camera.width || img.height as u64 != camera.height {
            return Err(TrackRefineError::ImageSize {
                path,
                width: img.width as u32,
                height: img.height as u32,
                camera_id: camera.camera_id,
                camera_width: camera.width,
                camera_height: camera.height,
            });
        }
        if self.images.len() >= self.capacity {
            self.images.remove(0);
        }
        let img = Arc::new(img);
        self.images.push((image_id, img.clone()));
        Ok(img)
    }
}

/// Refines the observations of `rec` in place against its images in `image_path`;
/// `progress` receives a line per image pair group.
pub fn refine_tracks_on_patches(
    rec: &mut Reconstruction,
    image_path: &Path,
    options: &PatchRefineOptions,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<PatchRefineStats, TrackRefineError> {
    if options.half_window < 2
        || options.search_radius_px < 1
        || options.max_cached_images < 2
        || !(options.max_move_px > 0.0)
        || !(options.min_correlation > -1.0 && options.min_correlation <= 1.0)
    {
        return Err(TrackRefineError::InvalidOptions(format!("{options:?}")));
    }
    let start = Instant::now();
    let (tracks, work) = plan(rec, options.reference)?;
    let mut stats = PatchRefineStats {
        tracks,
        ..PatchRefineStats::default()
    };
    let total: usize = work.values().map(Vec::len).sum();
    progress(&format!(
        "{tracks} tracks, {total} observations to refine over {} image pairs",
        work.len()
    ));
    let mut cache = ImageCache {
        rec,
        image_path,
        capacity: options.max_cached_images,
        images: Vec::new(),
    };
    let mut results: Vec<(TrackElement, Outcome)> = Vec::with_capacity(total);
    let mut last_target = None;
    let mut done = 0;
    for (&(target_id, reference_id), items) in &work {
        let target = cache.get(target_id)?;
        let reference = cache.get(reference_id)?;
        let out: Vec<(TrackElement, Outcome)> = items
            .par_iter()
            .map(|item| {
                let outcome = if item.ref_from_target[(0, 0)].is_nan() {
                    Outcome::OutsideImage
                } else {
                    refine_observation(
                        &reference,
                        item.reference_xy,
                        &target,
                        item.target_xy,
                        &item.ref_from_target,
                        options,
                    )
                };
                (item.target, outcome)
            })
            .collect();
        results.extend(out);
        done += items.len();
        if last_target != Some(target_id) {
            last_target = Some(target_id);
            progress(&format!(
                "image {target_id}: {done}/{total} observations ({:.1} s)",
                start.elapsed().as_secs_f64()
            ));
        }
    }
    drop(cache);
    let mut moves = Vec::new();
    for (el, outcome) in results {
        stats.observations += 1;
        match outcome {
            Outcome::Moved(xy) => {
                let p = &mut rec
                    .images
                    .get_mut(&el.image_id)
                    .ok_or(TrackRefineError::MissingImage {
                        image_id: el.image_id,
                    })?
                    .points2d[el.point2d_idx as usize];
                moves.push((xy[0] - p.xy[0]).hypot(xy[1] - p.xy[1]));
                p.xy = xy;
                stats.moved += 1;
            }
            Outcome::OutsideImage => stats.outside_image += 1,
            Outcome::Textureless => stats.textureless += 1,
            Outcome::EdgeLike => stats.edge_like += 1,
            Outcome::PeakOnSearchBorder => stats.peak_on_search_border += 1,
            Outcome::NotConverged => stats.not_converged += 1,
            Outcome::LowCorrelation => stats.low_correlation += 1,
            Outcome::MoveTooLarge => stats.move_too_large += 1,
        }
    }
    if !moves.is_empty() {
        stats.mean_move_px = moves.iter().sum::<f64>() / moves.len() as f64;
        moves.sort_by(f64::total_cmp);
        stats.median_move_px = moves[moves.len() / 2];
    }
    stats.seconds = start.elapsed().as_secs_f64();
    progress(&format!(
        "moved {} of {} observations (median {:.3} px); kept: {} outside, {} textureless, {} edge-like, {} peak on border, {} not converged, {} low correlation, {} move too large ({:.1} s)",
        stats.moved, stats.observations, stats.median_move_px, stats.outside_image,
        stats.textureless, stats.edge_like, stats.peak_on_search_border, stats.not_converged,
        stats.low_correlation, stats.move_too_large, stats.seconds
    ));
    Ok(stats)
}

/// [`refine_tracks_on_patches`] as a [`TrackRefinement`] step; keeps the statistics
/// of every pass.
pub struct PatchTrackRefinement {
    pub image_path: PathBuf,
    pub options: PatchRefineOptions,
    progress: Box<dyn Fn(&str) + Send + Sync>,
    passes: Mutex<Vec<PatchRefineStats>>,
}

impl PatchTrackRefinement {
    pub fn new(
        image_path: impl Into<PathBuf>,
        options: PatchRefineOptions,
        progress: Box<dyn Fn(&str) + Send + Sync>,
    ) -> Self {
        Self {
            image_path: image_path.into(),
            options,
            progress,
            passes: Mutex::new(Vec::new()),
        }
    }

    /// Statistics of every pass so far, in order.
    pub fn passes(&self) -> Vec<PatchRefineStats> {
        self.passes.lock().map(|p| p.clone()).unwrap_or_default()
    }
}

impl TrackRefinement for PatchTrackRefinement {
    fn name(&self) -> &str {
        "patch"
    }

    fn refine_tracks(
        &self,
        rec: &mut Reconstruction,
    ) -> Result<usize, Box<dyn std::error::Error + Send + Sync>> {
        let stats =
            refine_tracks_on_patches(rec, &self.image_path, &self.options, &*self.progress)?;
        let moved = stats.moved;
        if let Ok(mut passes) = self.passes.lock() {
            passes.push(stats);
        }
        Ok(moved)
    }

    fn last_details(&self) -> Option<serde_json::Value> {
        let passes = self.passes.lock().ok()?;
        serde_json::to_value(passes.last()?).ok()
    }
}
