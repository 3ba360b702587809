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
//! - **Matching and acceptance**: the patch matcher of [`crate::image::patch`]
//!   (correlation search, then Lucas–Kanade; texture, isotropy, convergence,
//!   correlation and move checks). A rejected observation is kept where it is;
//!   windows that leave either image are skipped.
//! - **Memory**: images are decoded to 8-bit grey ([`GrayImage::open`], the image
//!   layer's one conversion, as the matcher's sub-pixel stage sees them) and kept
//!   in a least-recently-used cache ([`crate::util::lru::Lru`]) of at most
//!   `max_cached_images`; work is grouped by (target, reference) image pairs and the
//!   observations of one pair are refined in parallel (rayon).
//!
//! - **Known limit**: the plane faces the reference camera, not the surface; where
//!   the reference sees the surface obliquely the warp's foreshortening is off and
//!   matches are biased by about 0.1 px (tests/refine_patch.rs measures it).
//!
//! The patch step runs by default in `tiepoint refine`: it lowers the mean
//! reprojection error after round 2 and keeps more observations (see
//! docs/decisions/200-patch-track-refinement-by-default.md).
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

use nalgebra::{Matrix2, Vector2, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::colmap::camera_models::CameraModelError;
use crate::colmap::{Camera, Image, Reconstruction, TrackElement};
use crate::geometry::Rigid3;
use crate::image::{refine_observation, GrayImage, PatchMatchOptions, PatchOutcome, ReadError};
use crate::util::lru::Lru;

use super::TrackRefinement;

/// How the reference observation of a track is chosen (pixels per metre: mean
/// focal length over depth; the median is the lower median). The variant docs are
/// the CLI's help (`--patch_reference finest|median`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum ReferenceRule {
    /// The observation with the most pixels per metre.
    #[value(name = "finest")]
    FinestScale,
    /// The observation of median pixels per metre.
    #[value(name = "median")]
    MedianScale,
}

/// Options of [`PatchTrackRefinement`]; each field says its default.
#[derive(Debug, Clone, PartialEq)]
pub struct PatchRefineOptions {
    /// The patch matcher's window, search and acceptance tests (its defaults: a
    /// 15-px window, a 5-px search radius, the matcher is good to 2–3 px of a
    /// 3072-px original; see docs/decisions/202-track-refinement-passes-and-radius.md).
    pub patch: PatchMatchOptions,
    /// Reference rule. Default: [`ReferenceRule::FinestScale`].
    pub reference: ReferenceRule,
    /// Decoded images kept at once (at least 2). Default: 16.
    pub max_cached_images: usize,
}

impl Default for PatchRefineOptions {
    fn default() -> Self {
        Self {
            patch: PatchMatchOptions::default(),
            reference: ReferenceRule::FinestScale,
            max_cached_images: 16,
        }
    }
}

/// What can go wrong; each variant names the image.
#[derive(Debug, thiserror::Error)]
pub enum TrackRefineError {
    #[error(transparent)]
    Image(#[from] ReadError),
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
    #[error("invalid track refinement option {name}: {value}")]
    InvalidOption { name: &'static str, value: String },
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
            cam_from_world: image.cam_from_world(),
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

/// Decoded images of the model, at most `max_cached_images` at once (least recently
/// used go first), each checked against its camera's size.
struct ImageCache<'a> {
    rec: &'a Reconstruction,
    image_path: &'a Path,
    images: Lru<u32, Arc<GrayImage>>,
}

impl<'a> ImageCache<'a> {
    fn get(&mut self, image_id: u32) -> Result<Arc<GrayImage>, TrackRefineError> {
        let (rec, image_path) = (self.rec, self.image_path);
        self.images
            .get_or_try_insert(image_id, |_| 1, || decode(rec, image_path, image_id))
    }
}

/// Reads the image `image_id` of `rec` from `image_path` and checks its size.
fn decode(
    rec: &Reconstruction,
    image_path: &Path,
    image_id: u32,
) -> Result<Arc<GrayImage>, TrackRefineError> {
    let image = rec
        .images
        .get(&image_id)
        .ok_or(TrackRefineError::MissingImage { image_id })?;
    let camera = rec
        .cameras
        .get(&image.camera_id)
        .ok_or(TrackRefineError::MissingCamera {
            image_id,
            camera_id: image.camera_id,
        })?;
    let path = image_path.join(&image.name);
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
    Ok(Arc::new(img))
}

impl PatchRefineOptions {
    /// Checks the options (as COLMAP's `Options::Check`); the error names the first
    /// option out of range.
    pub fn check(&self) -> Result<(), TrackRefineError> {
        let invalid = |name: &'static str, value: String| {
            Err(TrackRefineError::InvalidOption { name, value })
        };
        self.patch
            .check()
            .map_err(|e| TrackRefineError::InvalidOption {
                name: e.name,
                value: e.value,
            })?;
        if self.max_cached_images < 2 {
            return invalid("max_cached_images", self.max_cached_images.to_string());
        }
        Ok(())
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
    options.check()?;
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
    let results = match_all(rec, image_path, &work, total, options, &start, progress)?;
    apply_outcomes(rec, results, &mut stats)?;
    stats.seconds = start.elapsed().as_secs_f64();
    progress(&format!(
        "moved {} of {} observations (median {:.3} px); kept: {} outside, {} textureless, {} edge-like, {} peak on border, {} not converged, {} low correlation, {} move too large ({:.1} s)",
        stats.moved, stats.observations, stats.median_move_px, stats.outside_image,
        stats.textureless, stats.edge_like, stats.peak_on_search_border, stats.not_converged,
        stats.low_correlation, stats.move_too_large, stats.seconds
    ));
    Ok(stats)
}

/// Runs the patch matcher on every planned observation (`total` of them), one
/// (target, reference) image pair at a time, the observations of a pair in parallel.
fn match_all(
    rec: &Reconstruction,
    image_path: &Path,
    work: &BTreeMap<(u32, u32), Vec<WorkItem>>,
    total: usize,
    options: &PatchRefineOptions,
    start: &Instant,
    progress: &(dyn Fn(&str) + Sync),
) -> Result<Vec<(TrackElement, PatchOutcome)>, TrackRefineError> {
    let patch_options = &options.patch;
    let mut cache = ImageCache {
        rec,
        image_path,
        images: Lru::with_capacity(options.max_cached_images),
    };
    let mut results: Vec<(TrackElement, PatchOutcome)> = Vec::with_capacity(total);
    let mut last_target = None;
    let mut done = 0;
    for (&(target_id, reference_id), items) in work {
        let target = cache.get(target_id)?;
        let reference = cache.get(reference_id)?;
        let out: Vec<(TrackElement, PatchOutcome)> = items
            .par_iter()
            .map(|item| {
                let outcome = if item.ref_from_target[(0, 0)].is_nan() {
                    PatchOutcome::OutsideImage
                } else {
                    refine_observation(
                        &reference,
                        item.reference_xy,
                        &target,
                        item.target_xy,
                        &item.ref_from_target,
                        patch_options,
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
    Ok(results)
}

/// Moves the observations that moved and counts every outcome into `stats`.
fn apply_outcomes(
    rec: &mut Reconstruction,
    results: Vec<(TrackElement, PatchOutcome)>,
    stats: &mut PatchRefineStats,
) -> Result<(), TrackRefineError> {
    let mut moves = Vec::new();
    for (el, outcome) in results {
        stats.observations += 1;
        match outcome {
            PatchOutcome::Moved(xy) => {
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
            PatchOutcome::OutsideImage => stats.outside_image += 1,
            PatchOutcome::Textureless => stats.textureless += 1,
            PatchOutcome::EdgeLike => stats.edge_like += 1,
            PatchOutcome::PeakOnSearchBorder => stats.peak_on_search_border += 1,
            PatchOutcome::NotConverged => stats.not_converged += 1,
            PatchOutcome::LowCorrelation => stats.low_correlation += 1,
            PatchOutcome::MoveTooLarge => stats.move_too_large += 1,
        }
    }
    if !moves.is_empty() {
        stats.mean_move_px = moves.iter().sum::<f64>() / moves.len() as f64;
        moves.sort_by(f64::total_cmp);
        stats.median_move_px = moves[moves.len() / 2];
    }
    Ok(())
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
