//! The matches of a COLMAP database against a rendered scene's exact geometry: a
//! match is right when the ground-truth correspondence of its first point lies within
//! [`GT_MATCH_TOLERANCE_PX`] of its second point.
use std::path::Path;

use crate::colmap::database::{Database, DatabaseError};
use crate::synthetic::render::{RenderCamera, RenderScene};

/// A match is correct when the ground truth correspondence of its first point lies
/// within this many pixels of its second point.
pub const GT_MATCH_TOLERANCE_PX: f64 = 4.0;

/// Whether `pa` in camera `a` and `pb` in camera `b` see the same surface point: the
/// ray through `pa` hits the scene, the hit is visible from `b` (the first surface
/// along `b`'s ray to it, within 2 %), and projects within `tolerance` px of `pb`.
pub fn gt_correct(
    scene: &RenderScene,
    a: &RenderCamera,
    b: &RenderCamera,
    pa: [f32; 2],
    pb: [f32; 2],
    tolerance: f64,
) -> bool {
    let origin = a.center_in_world();
    let Some(hit) = scene.cast(&origin, &a.ray_in_world(f64::from(pa[0]), f64::from(pa[1]))) else {
        return false;
    };
    let x = hit.point_in_world;
    let cb = b.center_in_world();
    let to_x = x - cb;
    let dist = to_x.norm();
    match scene.cast(&cb, &(to_x / dist)) {
        Some(h) if h.t > 0.98 * dist => {}
        _ => return false,
    }
    let Some(q) = b.project(&x) else {
        return false;
    };
    (q[0] - f64::from(pb[0])).hypot(q[1] - f64::from(pb[1])) <= tolerance
}

/// Over all aerial-ground pairs of a database: inlier matches and those correct by
/// [`gt_correct`].
pub fn aerial_ground_correctness(
    db_path: &Path,
    scene: &RenderScene,
) -> Result<(usize, usize), DatabaseError> {
    let db = Database::open_read_only(db_path)?;
    let (mut total, mut correct) = (0usize, 0usize);
    for a in scene.cameras.iter().filter(|c| c.aerial) {
        for g in scene.cameras.iter().filter(|c| !c.aerial) {
            for (pa, pg) in pair_matches(&db, &a.name, &g.name)? {
                total += 1;
                if gt_correct(scene, a, g, pa, pg, GT_MATCH_TOLERANCE_PX) {
                    correct += 1;
                }
            }
        }
    }
    Ok((total, correct))
}

/// Inlier matches of the pair (by image name) as keypoint coordinates.
pub fn pair_matches(
    db: &Database,
    a: &str,
    b: &str,
) -> Result<Vec<([f32; 2], [f32; 2])>, DatabaseError> {
    let (Some(ia), Some(ib)) = (db.image_by_name(a)?, db.image_by_name(b)?) else {
        return Ok(Vec::new());
    };
    let Some(g) = db.two_view_geometry(ia.image_id, ib.image_id)? else {
        return Ok(Vec::new());
    };
    let (Some(ka), Some(kb)) = (db.keypoints(ia.image_id)?, db.keypoints(ib.image_id)?) else {
        return Ok(Vec::new());
    };
    Ok(g.inlier_matches
        .iter()
        .filter_map(|m| Some((ka.xy(m[0] as usize)?, kb.xy(m[1] as usize)?)))
        .collect())
}
