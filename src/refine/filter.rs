//! Between two bundle adjustments: drop observations above the round's reprojection
//! threshold, re-triangulate the points that lost some, drop points left with fewer
//! than two observations, merge 3D points that are one.
//!
//! Decisions (kept simple on purpose):
//! - An observation is dropped when its reprojection error exceeds the threshold or
//!   its point is behind the camera (depth below `f64::EPSILON`, COLMAP's test). Its
//!   2D point stays in the image, with no 3D point.
//! - A point that lost observations and keeps at least two is re-triangulated from
//!   those it keeps (linear multi-view DLT on undistorted normalised coordinates);
//!   the new position replaces the old one only when it is in front of every camera
//!   and lowers the point's mean reprojection error.
//! - Merging: two 3D points are candidates when one of them projects within the
//!   threshold (pixels) of an observation of the other in that observation's image
//!   (every point is projected into every image, in parallel over images). A pair is
//!   merged when one position (the track-length-weighted mean of the two, or, if
//!   better, the DLT of their union) reprojects within the threshold into every image
//!   of the union; where both points have an observation in the same image, the one
//!   with the smaller error is kept and the other 2D point is released. Candidates
//!   are tried closest first; a point takes part in at most one merge per call.
//! - Track completion from the database's correspondences is not done here; tracks
//!   only lose or merge observations.
use std::collections::{BTreeMap, BTreeSet, HashMap};

use nalgebra::{Matrix3, Matrix3x4, Vector3};
use rayon::prelude::*;

use crate::colmap::{Reconstruction, TrackElement};

use super::RefineError;

/// Reprojection error in pixels of the 2D point `point2d_idx` of image `image_id` for
/// the world point `xyz`; `None` when the point is behind the camera. Errors name the
/// image or camera missing from the model.
pub fn observation_error(
    rec: &Reconstruction,
    image_id: u32,
    point2d_idx: u32,
    xyz: &Vector3<f64>,
) -> Result<Option<f64>, RefineError> {
    let image = rec
        .images
        .get(&image_id)
        .ok_or(RefineError::MissingImage { image_id })?;
    let camera = rec
        .cameras
        .get(&image.camera_id)
        .ok_or(RefineError::MissingCamera {
            image_id,
            camera_id: image.camera_id,
        })?;
    let observed = image
        .points2d
        .get(point2d_idx as usize)
        .ok_or(RefineError::MissingPoint2D {
            image_id,
            point2d_idx,
        })?
        .xy;
    let pose = image.cam_from_world();
    let p = pose.transform_point(xyz);
    if p.z < f64::EPSILON {
        return Ok(None);
    }
    let xy = camera
        .model
        .img_from_cam(&camera.params, [p.x / p.z, p.y / p.z])
        .map_err(|source| RefineError::Camera {
            camera_id: camera.camera_id,
            source,
        })?;
    Ok(Some(
        ((xy[0] - observed[0]).powi(2) + (xy[1] - observed[1]).powi(2)).sqrt(),
    ))
}

/// Mean reprojection error of a track at `xyz`, `None` if any element is behind its
/// camera or the track is empty.
fn track_error(
    rec: &Reconstruction,
    track: &[TrackElement],
    xyz: &Vector3<f64>,
) -> Result<Option<(f64, f64)>, RefineError> {
    if track.is_empty() {
        return Ok(None);
    }
    let mut sum = 0.0;
    let mut max = 0.0f64;
    for el in track {
        match observation_error(rec, el.image_id, el.point2d_idx, xyz)? {
            Some(e) => {
                sum += e;
                max = max.max(e);
            }
            None => return Ok(None),
        }
    }
    Ok(Some((sum / track.len() as f64, max)))
}

/// Sets every point's stored error to its mean reprojection error (COLMAP's
/// `UpdatePoint3DErrors`; a point behind a camera counts `sqrt(f64::MAX)` there,
/// as in COLMAP).
pub fn update_point_errors(rec: &mut Reconstruction) -> Result<(), RefineError> {
    let mut errors = Vec::with_capacity(rec.points3d.len());
    for point in rec.points3d.values() {
        let xyz = Vector3::from(point.xyz);
        let mut sum = 0.0;
        for el in &point.track {
            sum += observation_error(rec, el.image_id, el.point2d_idx, &xyz)?
                .unwrap_or_else(crate::colmap::stats::behind_camera_error);
        }
        let mean = if point.track.is_empty() {
            0.0
        } else {
            sum / point.track.len() as f64
        };
        errors.push((point.point3d_id, mean));
    }
    for (id, e) in errors {
        if let Some(point) = rec.points3d.get_mut(&id) {
            point.error = e;
        }
    }
    Ok(())
}

/// What [`filter_observations`] removed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FilterOutcome {
    pub observations_removed: usize,
    pub points_removed: usize,
    /// Points that lost observations but kept at least two.
    pub points_shortened: BTreeSet<u64>,
}

fn release(rec: &mut Reconstruction, el: &TrackElement) {
    if let Some(p) = rec
        .images
        .get_mut(&el.image_id)
        .and_then(|image| image.points2d.get_mut(el.point2d_idx as usize))
    {
        p.point3d_id = None;
    }
}

/// Drops observations above `max_error_px` (or behind the camera) and points left
/// with fewer than two observations.
pub fn filter_observations(
    rec: &mut Reconstruction,
    max_error_px: f64,
) -> Result<FilterOutcome, RefineError> {
    let mut outcome = FilterOutcome::default();
    let mut changes: Vec<(u64, Vec<TrackElement>, Vec<TrackElement>)> = Vec::new();
    for point in rec.points3d.values() {
        let xyz = Vector3::from(point.xyz);
        let mut keep = Vec::with_capacity(point.track.len());
        let mut drop = Vec::new();
        for el in &point.track {
            match observation_error(rec, el.image_id, el.point2d_idx, &xyz)? {
                Some(e) if e <= max_error_px => keep.push(*el),
                _ => drop.push(*el),
            }
        }
        if !drop.is_empty() || keep.len() < 2 {
            changes.push((point.point3d_id, keep, drop));
        }
    }
    for (id, keep, drop) in changes {
        outcome.observations_removed += drop.len();
        for el in &drop {
            release(rec, el);
        }
        if keep.len() < 2 {
            for el in &keep {
                release(rec, el);
            }
            outcome.observations_removed += keep.len();
            rec.points3d.remove(&id);
            outcome.points_removed += 1;
        } else if let Some(point) = rec.points3d.get_mut(&id) {
            point.track = keep;
            outcome.points_shortened.insert(id);
        }
    }
    Ok(outcome)
}

/// Linear multi-view triangulation (DLT on undistorted normalised coordinates) of a
/// track; `None` when degenerate.
pub fn triangulate_track(
    rec: &Reconstruction,
    track: &[TrackElement],
) -> Result<Option<Vector3<f64>>, RefineError> {
    if track.len() < 2 {
        return Ok(None);
    }
    let mut a = nalgebra::DMatrix::<f64>::zeros(2 * track.len(), 4);
    for (k, el) in track.iter().enumerate() {
        let image = rec
            .images
            .get(&el.image_id)
            .ok_or(RefineError::MissingImage {
                image_id: el.image_id,
            })?;
        let camera = rec
            .cameras
            .get(&image.camera_id)
            .ok_or(RefineError::MissingCamera {
                image_id: el.image_id,
                camera_id: image.camera_id,
            })?;
        let xy = image
            .points2d
            .get(el.point2d_idx as usize)
            .ok_or(RefineError::MissingPoint2D {
                image_id: el.image_id,
                point2d_idx: el.point2d_idx,
            })?
            .xy;
        let uv = camera
            .model
            .cam_from_img(&camera.params, xy)
            .map_err(|source| RefineError::Camera {
                camera_id: camera.camera_id,
                source,
            })?;
        let pose = image.cam_from_world();
        let r: Matrix3<f64> = pose.rotation_matrix();
        let mut p = Matrix3x4::zeros();
        p.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        p.fixed_view_mut::<3, 1>(0, 3).copy_from(&pose.translation);
        let row0 = uv[0] * p.row(2) - p.row(0);
        let row1 = uv[1] * p.row(2) - p.row(1);
        // Rows scaled to unit norm so every view weighs the same.
        a.row_mut(2 * k)
            .copy_from(&(row0 / row0.norm().max(f64::MIN_POSITIVE)));
        a.row_mut(2 * k + 1)
            .copy_from(&(row1 / row1.norm().max(f64::MIN_POSITIVE)));
    }
    let svd = a.svd(false, true);
    let Some(v_t) = svd.v_t else { return Ok(None) };
    let smallest = (0..svd.singular_values.len())
        .min_by(|&i, &j| svd.singular_values[i].total_cmp(&svd.singular_values[j]));
    let Some(smallest) = smallest else {
        return Ok(None);
    };
    let x = v_t.row(smallest);
    if !(x[3].abs() > f64::EPSILON * x.norm()) {
        return Ok(None);
    }
    let point = Vector3::new(x[0] / x[3], x[1] / x[3], x[2] / x[3]);
    Ok(point.iter().all(|c| c.is_finite()).then_some(point))
}

/// Re-triangulates `point_ids` (see the module docs); returns how many moved.
pub fn retriangulate(
    rec: &mut Reconstruction,
    point_ids: &BTreeSet<u64>,
) -> Result<usize, RefineError> {
    let mut moved = Vec::new();
    for id in point_ids {
        let Some(point) = rec.points3d.get(id) else {
            continue;
        };
        let Some(new_xyz) = triangulate_track(rec, &point.track)? else {
            continue;
        };
        let old = track_error(rec, &point.track, &Vector3::from(point.xyz))?;
        let new = track_error(rec, &point.track, &new_xyz)?;
        let better = match (new, old) {
            (Some((n, _)), Some((o, _))) => n < o,
            (Some(_), None) => true,
            _ => false,
        };
        if better {
            moved.push((*id, new_xyz));
        }
    }
    for (id, xyz) in &moved {
        if let Some(point) = rec.points3d.get_mut(id) {
            point.xyz = [xyz.x, xyz.y, xyz.z];
        }
    }
    Ok(moved.len())
}

/// Pairs `(a, b)`, `a < b`, of 3D points where `a` projects within `max_error_px` of
/// an observation of `b` in `b`'s image, with the smallest such distance.
fn merge_candidates(
    rec: &Reconstruction,
    max_error_px: f64,
) -> Result<BTreeMap<(u64, u64), f64>, RefineError> {
    let cell = max_error_px;
    let points: Vec<(u64, Vector3<f64>)> = rec
        .points3d
        .values()
        .map(|p| (p.point3d_id, Vector3::from(p.xyz)))
        .collect();
    let per_image: Vec<Result<Vec<((u64, u64), f64)>, RefineError>> = rec
        .images
        .values()
        .collect::<Vec<_>>()
        .par_iter()
        .map(|image| {
            let camera = rec
                .cameras
                .get(&image.camera_id)
                .ok_or(RefineError::MissingCamera {
                    image_id: image.image_id,
                    camera_id: image.camera_id,
                })?;
            let mut grid: HashMap<(i64, i64), Vec<(u64, [f64; 2])>> = HashMap::new();
            for p in &image.points2d {
                if let Some(id) = p.point3d_id {
                    let key = (
                        (p.xy[0] / cell).floor() as i64,
                        (p.xy[1] / cell).floor() as i64,
                    );
                    grid.entry(key).or_default().push((id, p.xy));
                }
            }
            let mut found = Vec::new();
            if grid.is_empty() {
                return Ok(found);
            }
            let pose = image.cam_from_world();
            let rotation = pose.rotation_matrix();
            for (id, xyz) in &points {
                let pc = rotation * xyz + pose.translation;
                if pc.z < f64::EPSILON {
                    continue;
                }
                let xy = camera
                    .model
                    .img_from_cam(&camera.params, [pc.x / pc.z, pc.y / pc.z])
                    .map_err(|source| RefineError::Camera {
                        camera_id: camera.camera_id,
                        source,
                    })?;
                if !(xy[0].is_finite() && xy[1].is_finite()) {
                    continue;
                }
                let (gx, gy) = ((xy[0] / cell).floor() as i64, (xy[1] / cell).floor() as i64);
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        let Some(entries) = grid.get(&(gx + dx, gy + dy)) else {
                            continue;
                        };
                        for &(other, xo) in entries {
                            if other == *id {
                                continue;
                            }
                            let d = ((xy[0] - xo[0]).powi(2) + (xy[1] - xo[1]).powi(2)).sqrt();
                            if d <= max_error_px {
                                found.push(((*id.min(&other), *id.max(&other)), d));
                            }
                        }
                    }
                }
            }
            Ok(found)
        })
        .collect();
    let mut candidates: BTreeMap<(u64, u64), f64> = BTreeMap::new();
    for found in per_image {
        for (key, d) in found? {
            let e = candidates.entry(key).or_insert(d);
            *e = e.min(d);
        }
    }
    Ok(candidates)
}

/// Merges 3D points that are one (see the module docs); returns how many points were
/// merged away.
pub fn merge_tracks(rec: &mut Reconstruction, max_error_px: f64) -> Result<usize, RefineError> {
    if !(max_error_px > 0.0) {
        return Ok(0);
    }
    let candidates = merge_candidates(rec, max_error_px)?;
    let mut ordered: Vec<((u64, u64), f64)> = candidates.into_iter().collect();
    ordered.sort_by(|x, y| x.1.total_cmp(&y.1).then(x.0.cmp(&y.0)));
    let mut touched = BTreeSet::new();
    let mut merged = 0;
    for ((a, b), _) in ordered {
        if touched.contains(&a) || touched.contains(&b) {
            continue;
        }
        let (Some(pa), Some(pb)) = (rec.points3d.get(&a), rec.points3d.get(&b)) else {
            continue;
        };
        let union: Vec<TrackElement> = pa.track.iter().chain(&pb.track).copied().collect();
        let (na, nb) = (pa.track.len() as f64, pb.track.len() as f64);
        let xa = Vector3::from(pa.xyz);
        let xb = Vector3::from(pb.xyz);
        let mean = (xa * na + xb * nb) / (na + nb);
        let mut positions = vec![mean];
        if let Some(dlt) = triangulate_track(rec, &union)? {
            positions.push(dlt);
        }
        let mut best: Option<(f64, Vector3<f64>, Vec<TrackElement>)> = None;
        for xyz in positions {
            // Per image, the observation with the smallest error.
            let mut per_image: BTreeMap<u32, (f64, TrackElement)> = BTreeMap::new();
            let mut ok = true;
            for el in &union {
                match observation_error(rec, el.image_id, el.point2d_idx, &xyz)? {
                    Some(e) => {
                        let entry = per_image.entry(el.image_id).or_insert((e, *el));
                        if e < entry.0 {
                            *entry = (e, *el);
                        }
                    }
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if !ok || per_image.values().any(|(e, _)| *e > max_error_px) {
                continue;
            }
            let mean_error =
                per_image.values().map(|(e, _)| e).sum::<f64>() / per_image.len() as f64;
            if best.as_ref().map_or(true, |(m, _, _)| mean_error < *m) {
                best = Some((
                    mean_error,
                    xyz,
                    per_image.values().map(|(_, el)| *el).collect(),
                ));
            }
        }
        let Some((error, xyz, track)) = best else {
            continue;
        };
        // Release the observations the merged track does not keep.
        let kept: BTreeSet<TrackElement> = track.iter().copied().collect();
        for el in &union {
            if !kept.contains(el) {
                release(rec, el);
            }
        }
        for el in &track {
            if let Some(p) = rec
                .images
                .get_mut(&el.image_id)
                .and_then(|image| image.points2d.get_mut(el.point2d_idx as usize))
            {
                p.point3d_id = Some(a);
            }
        }
        rec.points3d.remove(&b);
        if let Some(point) = rec.points3d.get_mut(&a) {
            point.xyz = [xyz.x, xyz.y, xyz.z];
            point.track = track;
            point.error = error;
        }
        touched.insert(a);
        touched.insert(b);
        merged += 1;
    }
    Ok(merged)
}
