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
//! - Or measured ([`measure_max_error`], `--image_check_max_error auto`), as the sum
//!   of two medians, since what is tested is a median too: the median distance of a
//!   verified match to its own pair's geometry (the matches' own noise), and the
//!   median distance at which the model's poses put the verified matches the model
//!   itself holds in one 3D point (how far this model's poses are from the geometry
//!   of matches they explain). A right pair's matches are that noisy about the true
//!   geometry, and a right model's relative poses are as far from the truth as its own
//!   tracks show. At most 4 px: a model whose own tracks lie farther off its poses is
//!   not one a mapper's bundle adjustment left, and a broken model must not loosen the
//!   check. It assumes a converged model: on one whose poses were each moved by
//!   different amounts, the images moved most are outvoted.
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
//! - When no single image is contradicted, groups are: the mapper can place a few
//!   images wrong together (a street-level group attached through one wrong pair), and
//!   their pairs among themselves then agree, so no image of the group is outvoted.
//!   A group is judged as one image is, on the pairs across its boundary only (its
//!   pairs among themselves say nothing about where the group is). Candidates are
//!   grown from every image: add the image outside the group with most agreeing
//!   matches to it (a rigid group is held together by agreeing pairs), and test after
//!   each addition; the first contradicted group on the way is that image's candidate.
//!   A group stays a minority of the images left (fewer than half): the model is what
//!   most of its images agree on. Of the candidates, the largest share of contradicting
//!   matches goes first (ties: the smaller group, more contradicting matches, then the
//!   smaller first image id).
//! - An image with fewer than [`MIN_OBSERVATIONS`] observations of 3D points that
//!   [`OTHER_OBSERVERS`] other images left observe is removed first, whenever that
//!   happens (in the mapper's output, or after its partners went): only such a point
//!   is placed without the image (a point of a two-view track is triangulated from the
//!   image's own ray and moves with its pose), and the mapper needs as many 2D–3D
//!   inliers to points triangulated without an image to register it. So an image kept
//!   could be registered again, by the mapper's rule, from the model without it. The
//!   fewest first, then counted again. Not in a model of two images, where no point is
//!   placed without either. The job applies the same rule to the refined
//!   model ([`unsupported_images`]).
//! - The images kept must stay a majority of the model: when half of its images or
//!   more go, the job writes nothing (`super::job`), since the images that judged the
//!   others are then no more than those they removed.
//! - Removing an image deletes its observations; 3D points left with fewer than two
//!   are deleted. Poses of the other images are not touched.
//! - Pairs with an image that is not in the model, or without verified matches, are
//!   not counted. An image without counted pairs stays.
use std::collections::{BTreeMap, BTreeSet};

use serde::Serialize;

use nalgebra::{Matrix3, Vector3};

use crate::colmap::database::{Keypoints, TwoViewConfig, TwoViewGeometry};
use crate::colmap::Reconstruction;
use crate::geometry::two_view::mean_epipolar_distance_px;

use super::pair_check::{check_pairs, pair_epipolar_distances, PairCheckError};

/// Default largest median epipolar distance (pixels) of an agreeing pair, and the
/// most a measured one may be: COLMAP's mapper keeps observations up to 4 px
/// (`Mapper.filter_max_reproj_error`), so a pair of a right model is within it.
pub const DEFAULT_MAX_ERROR_PX: f64 = 4.0;

/// Quantile of a pair's verified matches' distances to its own geometry that is
/// added to the model's term: the median, as the pair is judged on its median.
pub const VERIFICATION_QUANTILE: f64 = 0.5;

/// How the image check's threshold is set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MaxError {
    /// Measured on the database and the model ([`measure_max_error`]).
    Measured,
    /// A fixed number of pixels.
    Pixels(f64),
}

/// The image check's threshold, measured on the database and the model
/// ([`measure_max_error`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeasuredMaxError {
    /// Median over the pairs of the [`VERIFICATION_QUANTILE`] of their verified
    /// matches' distances (pixels) to their own fundamental matrix.
    pub verification_px: f64,
    /// Pairs it was measured on.
    pub verification_pairs: usize,
    /// Median distance (pixels) under the model's poses of the verified matches whose
    /// two keypoints observe one 3D point of the model.
    pub model_px: f64,
    /// Matches it was measured on.
    pub model_matches: usize,
    /// The threshold: `verification_px + model_px`, at most [`DEFAULT_MAX_ERROR_PX`].
    pub max_error_px: f64,
}

/// The image check's threshold for `rec` and its verified pairs (module docs), or
/// `None` when no pair of two registered images has verified matches with a
/// fundamental matrix (a homography's inliers say nothing of an epipolar bound), or
/// no verified match has both keypoints on one 3D point. `keypoints` as for
/// [`contradicted_images`].
pub fn measure_max_error(
    rec: &Reconstruction,
    geometries: &[((u32, u32), TwoViewGeometry)],
    keypoints: &BTreeMap<u32, Keypoints>,
) -> Result<Option<MeasuredMaxError>, PairCheckError> {
    let mut bounds = Vec::new();
    let mut model = Vec::new();
    for ((a, b), g) in geometries {
        let (Some(im1), Some(im2)) = (rec.images.get(a), rec.images.get(b)) else {
            continue;
        };
        if g.inlier_matches.is_empty() {
            continue;
        }
        if let (Some(f), TwoViewConfig::Calibrated | TwoViewConfig::Uncalibrated) = (g.f, g.config)
        {
            if let (Some(k1), Some(k2)) = (keypoints.get(a), keypoints.get(b)) {
                let f = Matrix3::from_row_slice(&f);
                let mut d = Vec::with_capacity(g.inlier_matches.len());
                for m in &g.inlier_matches {
                    let (Some(p), Some(q)) = (k1.xy(m[0] as usize), k2.xy(m[1] as usize)) else {
                        continue;
                    };
                    // Pixel coordinates under F: the same distance with unit focals.
                    let x1 = Vector3::new(f64::from(p[0]), f64::from(p[1]), 1.0);
                    let x2 = Vector3::new(f64::from(q[0]), f64::from(q[1]), 1.0);
                    d.push(mean_epipolar_distance_px(&f, &x1, &x2, (1.0, 1.0)));
                }
                if let Some(q) = quantile(&mut d, VERIFICATION_QUANTILE) {
                    bounds.push(q);
                }
            }
        }
        let Some((_, distances)) =
            pair_epipolar_distances(rec, *a, *b, &g.inlier_matches, keypoints)?
        else {
            continue;
        };
        let point = |im: &crate::colmap::Image, i: u32| {
            im.points2d.get(i as usize).and_then(|p| p.point3d_id)
        };
        model.extend(
            g.inlier_matches
                .iter()
                .zip(&distances)
                .filter(|(m, _)| {
                    let p = point(im1, m[0]);
                    p.is_some() && p == point(im2, m[1])
                })
                .map(|(_, d)| *d),
        );
    }
    let (verification_pairs, model_matches) = (bounds.len(), model.len());
    let (Some(verification_px), Some(model_px)) =
        (quantile(&mut bounds, 0.5), quantile(&mut model, 0.5))
    else {
        return Ok(None);
    };
    Ok(Some(MeasuredMaxError {
        verification_px,
        verification_pairs,
        model_px,
        model_matches,
        max_error_px: (verification_px + model_px).min(DEFAULT_MAX_ERROR_PX),
    }))
}

/// The `q` quantile of the finite values of `v` (the lower one of two), or `None`
/// when there is none; `v` is reordered.
fn quantile(v: &mut Vec<f64>, q: f64) -> Option<f64> {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).floor() as usize;
    Some(v[i])
}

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
    /// The images removed together with it, itself included, by name (one name for an
    /// image judged alone); the counts are then the group's, over the pairs across its
    /// boundary.
    pub group: Vec<String>,
    /// Why it went.
    pub reason: RemovalReason,
    /// Its observations of 3D points that [`OTHER_OBSERVERS`] other images left
    /// observe too, when it went.
    pub observations: usize,
}

/// Why the check removed an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RemovalReason {
    /// Its verified pairs (or its group's, across the boundary) contradict its pose.
    Contradicted,
    /// Fewer than [`MIN_OBSERVATIONS`] of its observations are of points that
    /// [`OTHER_OBSERVERS`] images left see: the mapper would not register it on that.
    TooFewObservations,
}

/// Fewest observations of 3D points placed without it an image keeps: COLMAP's
/// `Mapper.abs_pose_min_num_inliers` (30), the 2D–3D inliers its mapper needs to
/// register an image at all. An image below it after its partners went, or already in
/// the mapper's output (its observations filtered after registration), has a pose
/// nothing in the model supports any more.
pub const MIN_OBSERVATIONS: usize = 30;

/// Other images that must observe a 3D point for the point to support an image's
/// pose: two rays fix a point, so with two other observers the point's place does not
/// depend on the image (with one, the image's own ray places it and any pose that
/// satisfies the pair's epipolar geometry fits it).
pub const OTHER_OBSERVERS: usize = 2;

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

    fn add(&mut self, p: &Judged) {
        if p.agrees {
            self.agreeing_matches += p.matches;
            self.agreeing_pairs += 1;
        } else {
            self.contradicting_matches += p.matches;
            self.contradicting_pairs += 1;
        }
    }

    fn subtract(&mut self, p: &Judged) {
        if p.agrees {
            self.agreeing_matches -= p.matches;
            self.agreeing_pairs -= 1;
        } else {
            self.contradicting_matches -= p.matches;
            self.contradicting_pairs -= 1;
        }
    }
}

/// One judged pair: its images, its verified matches and whether it agrees.
#[derive(Debug, Clone, Copy)]
struct Judged {
    ids: (u32, u32),
    matches: usize,
    agrees: bool,
}

/// A set of images to remove with the counts over the pairs across its boundary.
struct Candidate {
    images: Vec<u32>,
    counts: Counts,
}

impl Candidate {
    /// Whether `self` goes before `other`: a larger contradicting share, then a
    /// smaller group, then more contradicting matches (the caller visits the first
    /// images in id order and keeps the earlier on a full tie).
    fn before(&self, other: &Candidate) -> bool {
        self.counts
            .share()
            .total_cmp(&other.counts.share())
            .then(other.images.len().cmp(&self.images.len()))
            .then(
                self.counts
                    .contradicting_matches
                    .cmp(&other.counts.contradicting_matches),
            )
            .is_gt()
    }
}

/// The images of `rec` that the verified pairs contradict, in the order they are
/// removed (see the module docs): each entry names the group it went with. `rec` is
/// not changed.
pub fn contradicted_images(
    rec: &Reconstruction,
    geometries: &[((u32, u32), TwoViewGeometry)],
    keypoints: &BTreeMap<u32, Keypoints>,
    max_error_px: f64,
) -> Result<Vec<RemovedImage>, PairCheckError> {
    let judged: Vec<Judged> = check_pairs(rec, geometries, keypoints)?
        .into_iter()
        .filter(|c| c.num_matches > 0)
        .map(|c| Judged {
            ids: (c.image_id1, c.image_id2),
            matches: c.num_matches,
            agrees: c.median_error_px <= max_error_px,
        })
        .collect();
    let mut pairs_of: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, p) in judged.iter().enumerate() {
        pairs_of.entry(p.ids.0).or_default().push(i);
        pairs_of.entry(p.ids.1).or_default().push(i);
    }
    // Images without a judged pair are never candidates, but they count in the
    // model's size that a group must stay a minority of.
    let mut alive: BTreeSet<u32> = rec.images.keys().copied().collect();
    let mut out = Vec::new();
    loop {
        let observations = shared_observations(rec, &alive);
        if let Some((id, n)) = least_supported(&observations) {
            let counts = image_counts(&judged, &pairs_of, &alive, id);
            alive.remove(&id);
            out.push(unsupported(rec, id, counts, n));
            continue;
        }
        let Some(c) = worst_image(&judged, &pairs_of, &alive)
            .or_else(|| worst_group(&judged, &pairs_of, &alive))
        else {
            return Ok(out);
        };
        let group: Vec<String> = c
            .images
            .iter()
            .map(|id| rec.images[id].name.clone())
            .collect();
        for &id in &c.images {
            alive.remove(&id);
            out.push(removal(
                rec,
                id,
                c.counts,
                group.clone(),
                RemovalReason::Contradicted,
                observations[&id],
            ));
        }
    }
}

/// The images of `rec` with fewer than [`MIN_OBSERVATIONS`] shared observations, in
/// the order they are removed (the fewest first, counted again after each; pair counts
/// are not taken). Run on the refined model: its rounds drop the observations that do
/// not fit, and an image can be left below the minimum. `rec` is not changed.
pub fn unsupported_images(rec: &Reconstruction) -> Vec<RemovedImage> {
    let mut alive: BTreeSet<u32> = rec.images.keys().copied().collect();
    let mut out = Vec::new();
    while let Some((id, n)) = least_supported(&shared_observations(rec, &alive)) {
        alive.remove(&id);
        out.push(unsupported(rec, id, Counts::default(), n));
    }
    out
}

/// The image with fewest shared observations when below [`MIN_OBSERVATIONS`] (the
/// smaller id on a tie). None in a model of [`OTHER_OBSERVERS`] images or fewer: no
/// point there is placed without each image (a two-image model is its pair's
/// relative pose), so the rule does not apply.
fn least_supported(observations: &BTreeMap<u32, usize>) -> Option<(u32, usize)> {
    if observations.len() <= OTHER_OBSERVERS {
        return None;
    }
    observations
        .iter()
        .filter(|(_, &n)| n < MIN_OBSERVATIONS)
        .min_by_key(|(&id, &n)| (n, id))
        .map(|(&id, &n)| (id, n))
}

/// The record of image `id` removed alone for too few observations (`observations`).
fn unsupported(rec: &Reconstruction, id: u32, c: Counts, observations: usize) -> RemovedImage {
    let group = vec![rec.images[&id].name.clone()];
    removal(
        rec,
        id,
        c,
        group,
        RemovalReason::TooFewObservations,
        observations,
    )
}

/// The record of image `id` removed with `group` for `reason`.
fn removal(
    rec: &Reconstruction,
    id: u32,
    c: Counts,
    group: Vec<String>,
    reason: RemovalReason,
    observations: usize,
) -> RemovedImage {
    RemovedImage {
        image_id: id,
        name: rec.images[&id].name.clone(),
        agreeing_matches: c.agreeing_matches,
        agreeing_pairs: c.agreeing_pairs,
        contradicting_matches: c.contradicting_matches,
        contradicting_pairs: c.contradicting_pairs,
        group,
        reason,
        observations,
    }
}

/// Per image of `alive`, its observations of 3D points that at least
/// [`OTHER_OBSERVERS`] other images of `alive` observe too.
fn shared_observations(rec: &Reconstruction, alive: &BTreeSet<u32>) -> BTreeMap<u32, usize> {
    let mut out: BTreeMap<u32, usize> = alive.iter().map(|&id| (id, 0)).collect();
    let mut seen: Vec<u32> = Vec::new();
    for point in rec.points3d.values() {
        seen.clear();
        seen.extend(
            point
                .track
                .iter()
                .map(|t| t.image_id)
                .filter(|id| alive.contains(id)),
        );
        // An image that observes a point twice counts it once.
        seen.sort_unstable();
        seen.dedup();
        if seen.len() < OTHER_OBSERVERS + 1 {
            continue;
        }
        for id in &seen {
            *out.get_mut(id).expect("alive") += 1;
        }
    }
    out
}

/// The counts of image `id` over its pairs with images of `alive`.
fn image_counts(
    judged: &[Judged],
    pairs_of: &BTreeMap<u32, Vec<usize>>,
    alive: &BTreeSet<u32>,
    id: u32,
) -> Counts {
    let mut counts = Counts::default();
    for (_, p) in live_pairs(judged, pairs_of, alive, id) {
        counts.add(p);
    }
    counts
}

/// The pairs of `id` whose other image is alive.
fn live_pairs<'a>(
    judged: &'a [Judged],
    pairs_of: &'a BTreeMap<u32, Vec<usize>>,
    alive: &'a BTreeSet<u32>,
    id: u32,
) -> impl Iterator<Item = (u32, &'a Judged)> + 'a {
    pairs_of
        .get(&id)
        .into_iter()
        .flatten()
        .filter_map(move |&i| {
            let p = &judged[i];
            let other = if p.ids.0 == id { p.ids.1 } else { p.ids.0 };
            alive.contains(&other).then_some((other, p))
        })
}

/// The most contradicted single image, if any is.
fn worst_image(
    judged: &[Judged],
    pairs_of: &BTreeMap<u32, Vec<usize>>,
    alive: &BTreeSet<u32>,
) -> Option<Candidate> {
    let mut worst: Option<Candidate> = None;
    for &id in alive {
        let counts = image_counts(judged, pairs_of, alive, id);
        let c = Candidate {
            images: vec![id],
            counts,
        };
        if counts.contradicted() && worst.as_ref().is_none_or(|w| c.before(w)) {
            worst = Some(c);
        }
    }
    worst
}

/// The most contradicted group of two or more images grown from one image (see the
/// module docs), if any is.
fn worst_group(
    judged: &[Judged],
    pairs_of: &BTreeMap<u32, Vec<usize>>,
    alive: &BTreeSet<u32>,
) -> Option<Candidate> {
    let mut worst: Option<Candidate> = None;
    for &first in alive {
        let mut group = BTreeSet::from([first]);
        let mut boundary = Counts::default();
        // Agreeing matches of each image outside the group to the group.
        let mut link: BTreeMap<u32, usize> = BTreeMap::new();
        let mut join = |id: u32, group: &mut BTreeSet<u32>, boundary: &mut Counts| {
            group.insert(id);
            link.remove(&id);
            for (other, p) in live_pairs(judged, pairs_of, alive, id) {
                if group.contains(&other) {
                    boundary.subtract(p);
                } else {
                    boundary.add(p);
                    if p.agrees {
                        *link.entry(other).or_default() += p.matches;
                    }
                }
            }
            // The strongest link, the smaller id on a tie.
            link.iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
                .map(|(&id, _)| id)
        };
        let mut next = join(first, &mut group, &mut boundary);
        while let Some(id) = next {
            if 2 * (group.len() + 1) >= alive.len() {
                break;
            }
            next = join(id, &mut group, &mut boundary);
            if boundary.contradicted() {
                let c = Candidate {
                    images: group.iter().copied().collect(),
                    counts: boundary,
                };
                if worst.as_ref().is_none_or(|w| c.before(w)) {
                    worst = Some(c);
                }
                break;
            }
        }
    }
    worst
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

    /// [`inputs`] with each pair's fundamental matrix from the ground truth, as a
    /// verification writes it.
    fn inputs_with_f(
        scene: &Scene,
    ) -> (Vec<((u32, u32), TwoViewGeometry)>, BTreeMap<u32, Keypoints>) {
        let (mut geometries, keypoints) = inputs(scene);
        for ((a, b), g) in &mut geometries {
            let f = scene.pair_geometry(*a, *b).unwrap().f;
            g.f = Some([
                f[0][0], f[0][1], f[0][2], f[1][0], f[1][1], f[1][2], f[2][0], f[2][1], f[2][2],
            ]);
        }
        (geometries, keypoints)
    }

    fn noisy_scene(sigma: f64) -> Scene {
        Scene::generate(&SceneOptions {
            seed: 5,
            pixel_noise_std: sigma,
            ..SceneOptions::default()
        })
        .unwrap()
    }

    #[test]
    fn the_measured_threshold_follows_the_pixel_noise() {
        // The model term is the distance of noisy keypoints to the exact model's
        // epipolar lines, linear in the noise: twice the noise, twice the term (up to
        // sampling). The verification term grows too, over a floor: a fundamental
        // matrix in pixels cannot model the lens distortion of the scene's cameras.
        let m = |sigma| {
            let scene = noisy_scene(sigma);
            let (geometries, keypoints) = inputs_with_f(&scene);
            measure_max_error(&scene.reconstruction, &geometries, &keypoints)
                .unwrap()
                .expect("pairs with F and tracks")
        };
        let (low, high) = (m(0.25), m(0.5));
        assert!(
            low.verification_pairs > 10 && low.model_matches > 1000,
            "{low:?}"
        );
        let ratio = high.model_px / low.model_px;
        assert!((1.8..2.2).contains(&ratio), "{low:?} {high:?}");
        assert!(
            high.verification_px > low.verification_px,
            "{low:?} {high:?}"
        );
        assert!(
            (high.max_error_px - high.verification_px - high.model_px).abs() < 1e-12
                && high.max_error_px < DEFAULT_MAX_ERROR_PX,
            "{high:?}"
        );
    }

    #[test]
    fn the_measured_threshold_finds_a_turn_the_fixed_one_lets_pass() {
        let scene = noisy_scene(0.25);
        let (geometries, keypoints) = inputs_with_f(&scene);
        let mut pairs_of: BTreeMap<u32, usize> = BTreeMap::new();
        for ((a, b), _) in &geometries {
            *pairs_of.entry(*a).or_default() += 1;
            *pairs_of.entry(*b).or_default() += 1;
        }
        let (&wrong, _) = pairs_of.iter().max_by_key(|(_, n)| **n).unwrap();
        let exact = measure_max_error(&scene.reconstruction, &geometries, &keypoints)
            .unwrap()
            .unwrap();
        let none = contradicted_images(
            &scene.reconstruction,
            &geometries,
            &keypoints,
            exact.max_error_px,
        )
        .unwrap();
        assert!(none.is_empty(), "{none:?}");
        let mut rec = scene.reconstruction.clone();
        // A tenth of a degree: a few pixels at the aerial focal lengths, within 4 px.
        turn(&mut rec, wrong, 0.1);
        let measured = measure_max_error(&rec, &geometries, &keypoints)
            .unwrap()
            .unwrap();
        let removed =
            contradicted_images(&rec, &geometries, &keypoints, measured.max_error_px).unwrap();
        assert_eq!(
            removed.iter().map(|r| r.image_id).collect::<Vec<_>>(),
            vec![wrong],
            "{measured:?}"
        );
        let fixed =
            contradicted_images(&rec, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        assert!(fixed.is_empty(), "{fixed:?}");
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

    /// Moves images `ids` together: the world turned by `degrees` about a vertical axis
    /// through the mean of their centres, so their relative poses stay as they were.
    fn move_together(rec: &mut Reconstruction, ids: &[u32], degrees: f64) {
        let centres: Vec<Vector3<f64>> = ids
            .iter()
            .map(|id| rec.images[id].cam_from_world().camera_center_in_world())
            .collect();
        let pivot = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
        let turn = UnitQuaternion::from_scaled_axis(Vector3::z() * degrees.to_radians());
        for (id, centre) in ids.iter().zip(&centres) {
            let image = rec.images.get_mut(id).unwrap();
            let rotation = image.cam_from_world().rotation * turn.inverse();
            let moved = turn * (centre - pivot) + pivot;
            let t = -(rotation * moved);
            let q = rotation.quaternion();
            image.qvec = [q.w, q.i, q.j, q.k];
            image.tvec = [t.x, t.y, t.z];
        }
    }

    #[test]
    fn two_images_placed_wrong_together_are_removed_as_a_group() {
        let scene = scene();
        let (all, keypoints) = inputs(&scene);
        // A and B keep their pair; each keeps one pair to the rest (C and D), so
        // neither is outvoted alone (one agreeing pair, one contradicting).
        let ((a, b), _) = all[0];
        let partner = |x: u32| {
            all.iter()
                .find_map(|((p, q), _)| {
                    let other = if *p == x {
                        *q
                    } else if *q == x {
                        *p
                    } else {
                        return None;
                    };
                    (other != a && other != b).then_some(other)
                })
                .unwrap()
        };
        let (c, d) = (partner(a), partner(b));
        let kept = |p: u32, q: u32| {
            let touches = |x: u32| p == x || q == x;
            !(touches(a) || touches(b))
                || (touches(a) && touches(b))
                || (touches(a) && touches(c))
                || (touches(b) && touches(d))
        };
        let geometries: Vec<_> = all
            .iter()
            .filter(|((p, q), _)| kept(*p, *q))
            .cloned()
            .collect();
        assert!(scene.reconstruction.images.len() > 4);
        let mut rec = scene.reconstruction.clone();
        move_together(&mut rec, &[a, b], 5.0);
        let removed =
            contradicted_images(&rec, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        let mut ids: Vec<u32> = removed.iter().map(|r| r.image_id).collect();
        ids.sort();
        assert_eq!(ids, {
            let mut v = vec![a, b];
            v.sort();
            v
        });
        let names: Vec<String> = ids.iter().map(|id| rec.images[id].name.clone()).collect();
        for r in &removed {
            assert_eq!(r.group, names);
            // Judged on the two pairs across the group's boundary, not on A-B.
            assert_eq!((r.agreeing_pairs, r.contradicting_pairs), (0, 2));
        }
        // A moved alone: A-B contradicts too, so A is outvoted on its own and B stays.
        let mut one = scene.reconstruction.clone();
        move_together(&mut one, &[a], 5.0);
        let removed =
            contradicted_images(&one, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        let ids: Vec<u32> = removed.iter().map(|r| r.image_id).collect();
        assert_eq!(
            ids,
            vec![a],
            "A is outvoted once B's pair contradicts it too"
        );
    }

    #[test]
    fn an_image_left_with_fewer_observations_than_the_mapper_registers_on_is_removed() {
        let scene = scene();
        let (geometries, keypoints) = inputs(&scene);
        let mut rec = scene.reconstruction.clone();
        let id = *rec.images.keys().nth(1).unwrap();
        // Keep MIN_OBSERVATIONS - 1 of its observations, in points others see too.
        let mut kept = 0;
        for point in rec.points3d.values_mut() {
            if point.track.iter().any(|t| t.image_id == id) {
                if kept < MIN_OBSERVATIONS - 1 && point.track.len() >= 3 {
                    kept += 1;
                } else {
                    point.track.retain(|t| t.image_id != id);
                }
            }
        }
        assert_eq!(kept, MIN_OBSERVATIONS - 1);
        let late = unsupported_images(&rec);
        assert_eq!(late.len(), 1, "{late:?}");
        assert_eq!(
            (late[0].image_id, late[0].observations, late[0].reason),
            (id, MIN_OBSERVATIONS - 1, RemovalReason::TooFewObservations)
        );
        // The check before the rounds removes it first, and nothing else: its pose is
        // right, so no pair contradicts anything.
        let removed =
            contradicted_images(&rec, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        assert_eq!(removed.len(), 1, "{removed:?}");
        assert_eq!(removed[0].image_id, id);
        assert_eq!(removed[0].reason, RemovalReason::TooFewObservations);
        // One more observation and it stays.
        let mut rec = scene.reconstruction.clone();
        let mut kept = 0;
        for point in rec.points3d.values_mut() {
            if point.track.iter().any(|t| t.image_id == id) {
                if kept < MIN_OBSERVATIONS && point.track.len() >= 3 {
                    kept += 1;
                } else {
                    point.track.retain(|t| t.image_id != id);
                }
            }
        }
        assert_eq!(kept, MIN_OBSERVATIONS);
        assert!(unsupported_images(&rec).is_empty());
    }

    #[test]
    fn observations_of_points_only_one_other_image_sees_do_not_support_a_pose() {
        let scene = scene();
        let mut rec = scene.reconstruction.clone();
        let id = *rec.images.keys().nth(1).unwrap();
        // MIN_OBSERVATIONS - 1 observations of points two other images see, and every
        // other point of the image cut down to the image and one partner: at least
        // twice the minimum in all, the image goes. (Cutting tracks can leave a partner
        // below the minimum too; that is not what is tested here.)
        let (mut pinned, mut two_view) = (0, 0);
        for point in rec.points3d.values_mut() {
            if !point.track.iter().any(|t| t.image_id == id) {
                continue;
            }
            let others: BTreeSet<u32> = point
                .track
                .iter()
                .map(|t| t.image_id)
                .filter(|&i| i != id)
                .collect();
            if pinned < MIN_OBSERVATIONS - 1 && others.len() >= OTHER_OBSERVERS {
                pinned += 1;
                continue;
            }
            let partner = *others.iter().next().unwrap();
            point
                .track
                .retain(|t| t.image_id == id || t.image_id == partner);
            two_view += 1;
        }
        assert_eq!(pinned, MIN_OBSERVATIONS - 1);
        assert!(two_view >= 2 * MIN_OBSERVATIONS, "{two_view}");
        let late = unsupported_images(&rec);
        assert!(
            late.iter()
                .any(|r| r.image_id == id && r.observations == MIN_OBSERVATIONS - 1),
            "{late:?}"
        );
    }

    #[test]
    fn a_two_image_model_keeps_both_images() {
        let scene = scene();
        let (geometries, keypoints) = inputs(&scene);
        let mut rec = scene.reconstruction.clone();
        let ids: Vec<u32> = rec.images.keys().copied().collect();
        // The two images sharing most points, and nothing else.
        let shared = |a: u32, b: u32| {
            rec.points3d
                .values()
                .filter(|p| {
                    p.track.iter().any(|t| t.image_id == a)
                        && p.track.iter().any(|t| t.image_id == b)
                })
                .count()
        };
        let (a, b) = ids
            .iter()
            .flat_map(|&a| ids.iter().filter(move |&&b| b > a).map(move |&b| (a, b)))
            .max_by_key(|&(a, b)| shared(a, b))
            .unwrap();
        assert!(shared(a, b) >= MIN_OBSERVATIONS);
        let others: BTreeSet<u32> = ids.iter().copied().filter(|&i| i != a && i != b).collect();
        remove_images(&mut rec, &others);
        assert_eq!(rec.images.len(), 2);
        assert!(unsupported_images(&rec).is_empty());
        let removed =
            contradicted_images(&rec, &geometries, &keypoints, DEFAULT_MAX_ERROR_PX).unwrap();
        assert!(removed.is_empty(), "{removed:?}");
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
