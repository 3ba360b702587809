//! Right or nothing for each registered image: an image whose pose the model's own
//! verified pairs contradict is removed before refinement.
//!
//! The mapper registers an image from the 2D–3D matches of the pairs it meets first.
//! When those pairs are wrong (repeated structure, a facade matched to a similar one),
//! the image gets a pose that its other, right pairs do not fit, and the mapper never
//! looks back. Those right pairs are still in the database.
//!
//! Decided:
//! - Every verified pair of two registered images is judged on the model's relative
//!   pose ([`super::pair_check`]): it agrees when the median symmetric epipolar
//!   distance of its verified matches is at most `max_error_px`, else it contradicts.
//!   Default 4 px: COLMAP's mapper keeps observations up to 4 px
//!   (`Mapper.filter_max_reproj_error`), so a pair of a right model is within it.
//! - An image is contradicted when its contradicting pairs outnumber its agreeing
//!   pairs and hold more verified matches too: most of the evidence the database holds
//!   on the image says its pose is wrong. Both majorities, since matches alone let one
//!   strong pair outvote many, and pairs alone let many weak wrong pairs outvote one
//!   strong right one; near a tie the image stays.
//! - Contradicted images are removed one at a time, the one with the largest share of
//!   contradicting matches first (ties: more contradicting matches, then the smaller
//!   image id), and the counts are
//!   taken again without it: a wrongly posed image makes its right partners'
//!   pairs contradict too, and they must not go with it.
//! - Removing an image deletes its observations; 3D points left with fewer than two
//!   are deleted. Poses of the other images are not touched.
//! - Pairs with an image that is not in the model, or without verified matches, are
//!   not counted. An image without counted pairs stays.
use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use crate::colmap::database::{Keypoints, TwoViewGeometry};
use crate::colmap::Reconstruction;

use super::pair_check::{check_pairs, PairCheckError};

/// Default largest median epipolar distance (pixels) of an agreeing pair.
pub const DEFAULT_MAX_ERROR_PX: f64 = 4.0;

/// The counts on one image when it was removed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RemovedImage {
    pub image_id: u32,
    pub name: String,
    /// Verified matches and pairs (with images still in the model) the pose agrees with.
    pub agreeing_matches: usize,
    pub agreeing_pairs: usize,
    /// Verified matches and pairs the pose contradicts.
    pub contradicting_matches: usize,
    pub contradicting_pairs: usize,
}

#[derive(Debug, Default, Clone, Copy)]
struct Counts {
    agreeing_matches: usize,
    agreeing_pairs: usize,
    contradicting_matches: usize,
    contradicting_pairs: usize,
}

impl Counts {
    fn contradicted(&self) -> bool {
        self.contradicting_matches > self.agreeing_matches
            && self.contradicting_pairs > self.agreeing_pairs
    }

    fn share(&self) -> f64 {
        let total = self.agreeing_matches + self.contradicting_matches;
        self.contradicting_matches as f64 / total.max(1) as f64
    }
}

/// The images of `rec` that the verified pairs contradict, in the order they are
/// removed (see the module docs). `rec` is not changed.
pub fn contradicted_images(
    rec: &Reconstruction,
    geometries: &[((u32, u32), TwoViewGeometry)],
    keypoints: &BTreeMap<u32, Keypoints>,
    max_error_px: f64,
) -> Result<Vec<RemovedImage>, PairCheckError> {
    let checks = check_pairs(rec, geometries, keypoints)?;
    let mut removed: BTreeSet<u32> = BTreeSet::new();
    let mut out = Vec::new();
    loop {
        let mut counts: BTreeMap<u32, Counts> = BTreeMap::new();
        for c in &checks {
            if c.num_matches == 0
                || removed.contains(&c.image_id1)
                || removed.contains(&c.image_id2)
            {
                continue;
            }
            for id in [c.image_id1, c.image_id2] {
                let e = counts.entry(id).or_default();
                if c.median_error_px <= max_error_px {
                    e.agreeing_matches += c.num_matches;
                    e.agreeing_pairs += 1;
                } else {
                    e.contradicting_matches += c.num_matches;
                    e.contradicting_pairs += 1;
                }
            }
        }
        // BTreeMap order and a strict comparison: the smaller id wins a full tie.
        let mut worst: Option<(u32, Counts)> = None;
        for (&id, c) in &counts {
            let worse = |w: &Counts| {
                c.share()
                    .total_cmp(&w.share())
                    .then(c.contradicting_matches.cmp(&w.contradicting_matches))
                    .is_gt()
            };
            if c.contradicted() && worst.is_none_or(|(_, w)| worse(&w)) {
                worst = Some((id, *c));
            }
        }
        let Some((id, c)) = worst else {
            return Ok(out);
        };
        removed.insert(id);
        out.push(RemovedImage {
            image_id: id,
            name: rec.images[&id].name.clone(),
            agreeing_matches: c.agreeing_matches,
            agreeing_pairs: c.agreeing_pairs,
            contradicting_matches: c.contradicting_matches,
            contradicting_pairs: c.contradicting_pairs,
        });
    }
}

/// Removes `image_ids` from `rec` with their observations; 3D points left with fewer
/// than two observations are deleted, and the remaining images' 2D points that
/// observed a deleted point no longer do.
pub fn remove_images(rec: &mut Reconstruction, image_ids: &BTreeSet<u32>) {
    rec.images.retain(|id, _| !image_ids.contains(id));
    let mut deleted = BTreeSet::new();
    rec.points3d.retain(|&pid, p| {
        p.track.retain(|t| !image_ids.contains(&t.image_id));
        let keep = p.track.len() >= 2;
        if !keep {
            deleted.insert(pid);
        }
        keep
    });
    for image in rec.images.values_mut() {
        for p in &mut image.points2d {
            if p.point3d_id.is_some_and(|pid| deleted.contains(&pid)) {
                p.point3d_id = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::database::TwoViewConfig;
    use crate::synthetic::{Scene, SceneOptions};
    use nalgebra::{UnitQuaternion, Vector3};

    /// The exact scene's database side: its correspondences as verified pairs and its
    /// keypoints.
    fn inputs(scene: &Scene) -> (Vec<((u32, u32), TwoViewGeometry)>, BTreeMap<u32, Keypoints>) {
        let geometries = scene
            .correspondences
            .iter()
            .map(|(&pair, m)| {
                (
                    pair,
                    TwoViewGeometry::from_inliers(TwoViewConfig::Calibrated, m.clone()),
                )
            })
            .collect();
        let keypoints = scene
            .reconstruction
            .images
            .values()
            .map(|im| {
                let xy: Vec<[f32; 2]> = im
                    .points2d
                    .iter()
                    .map(|p| [p.xy[0] as f32, p.xy[1] as f32])
                    .collect();
                (im.image_id, Keypoints::from_xy(&xy))
            })
            .collect();
        (geometries, keypoints)
    }

    /// Turns image `id` by `degrees` about a horizontal axis through its centre.
    fn turn(rec: &mut Reconstruction, id: u32, degrees: f64) {
        let image = rec.images.get_mut(&id).unwrap();
        let pose = image.cam_from_world();
        let centre = pose.camera_center_in_world();
        let rotation =
            UnitQuaternion::from_scaled_axis(Vector3::x() * degrees.to_radians()) * pose.rotation;
        let t = -(rotation * centre);
        let q = rotation.quaternion();
        image.qvec = [q.w, q.i, q.j, q.k];
        image.tvec = [t.x, t.y, t.z];
    }

    fn scene() -> Scene {
        Scene::generate(&SceneOptions {
            seed: 5,
            pixel_noise_std: 0.5,
            ..SceneOptions::default()
        })
        .unwrap()
    }

    #[test]
    fn the_ground_truth_model_keeps_every_image() {
        let scene = scene();
        let (geometries, keypoints) = inputs(&scene);
        assert!(geometries.len() > 10);
        let removed = contradicted_images(
            &scene.reconstruction,
            &geometries,
            &keypoints,
            DEFAULT_MAX_ERROR_PX,
        )
        .unwrap();
        assert!(removed.is_empty(), "{removed:?}");
    }

    #[test]
    fn an_image_turned_off_its_pose_is_removed_and_no_other() {
        let scene = scene();
        let (geometries, keypoints) = inputs(&scene);
        // The image with most verified pairs: its partners lose most when it is wrong.
        let mut pairs_of: BTreeMap<u32, usize> = BTreeMap::new();
        for ((a, b), _) in &geometries {
            *pairs_of.entry(*a).or_default() += 1;
            *pairs_of.entry(*b).or_default() += 1;
        }
        let (&wrong, _) = pairs_of.iter().max_by_key(|(_, n)| **n).unwrap();
        let mut rec = scene.reconstruction.clone();
        turn(&mut rec, wrong, 5.0);
        let removed =
            contradicted_images(&rec, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        let ids: Vec<u32> = removed.iter().map(|r| r.image_id).collect();
        assert_eq!(ids, vec![wrong]);
        let r = &removed[0];
        assert_eq!(r.name, rec.images[&wrong].name);
        assert_eq!(r.contradicting_pairs, pairs_of[&wrong]);
        assert_eq!(r.agreeing_pairs, 0);
        // The check leaves the model alone; removal is a separate step.
        assert!(rec.images.contains_key(&wrong));
    }

    #[test]
    fn removing_an_image_drops_its_observations_and_points_left_with_one() {
        let scene = scene();
        let mut rec = scene.reconstruction.clone();
        let id = *rec.images.keys().next().unwrap();
        let before = rec.points3d.clone();
        remove_images(&mut rec, &BTreeSet::from([id]));
        assert!(!rec.images.contains_key(&id));
        for (pid, p) in &before {
            let left = p.track.iter().filter(|t| t.image_id != id).count();
            match rec.points3d.get(pid) {
                Some(q) => {
                    assert_eq!(q.track.len(), left);
                    assert!(left >= 2);
                }
                None => assert!(left < 2, "point {pid} with {left} observations deleted"),
            }
        }
        for image in rec.images.values() {
            for p in &image.points2d {
                if let Some(pid) = p.point3d_id {
                    assert!(rec.points3d.contains_key(&pid));
                }
            }
        }
    }
}
