//! Full-resolution sub-pixel stage of a pair's matches.
//!
//! XFeat's fine head places the moved point of a two-anchor match (see `fine`) to
//! about one pixel *of the network image*, which is 2–3 original pixels when a 3072-px
//! photograph is matched at 1024–1440 px. This stage moves that point to sub-pixel
//! agreement with the anchored one on the original images, by the same patch matcher
//! the multi-view track refinement uses ([`crate::image::patch::refine_observation`]:
//! zero-normalised cross-correlation over integer offsets, then Lucas–Kanade with gain
//! and bias).
//!
//! Decisions:
//! - **Only the moved point moves.** The anchored point sits on its image's 1/8 grid
//!   corner; those corners repeat across the image's pairs and are what track
//!   connection joins, so they are never changed. The stage improves each pair's
//!   geometry without breaking tracks.
//! - **Local warp from the pair's own matches.** With no cameras yet, the template is
//!   warped by the affine map fitted (least squares, one pass dropping residuals above
//!   twice the median and at least one network pixel) to the pair's matches whose moved-side
//!   points lie within [`SubpixelOptions::neighbour_radius_cells`] grid cells of the
//!   match. Fewer than [`SubpixelOptions::min_neighbours`] neighbours, or an affine map
//!   that is not orientation preserving and well conditioned, leaves the match as the
//!   head decoded it.
//! - **Search range from the resize ratio.** The integer search radius is two network
//!   pixels in original pixels (`ceil(2·ratio)`, clamped to 2..=8) and the largest
//!   accepted move 2.5 network pixels.
//! - **Every integer offset is searched.** A coarser lattice search did a third of
//!   the work but measured worse, so it was dropped (see
//!   docs/decisions/201-subpixel-stage.md).
//! - A match whose patch is textureless, edge-like, low in correlation, or leaves an
//!   image keeps its decoded point (counted in [`SubpixelStats`]).
//!
//! The stage lets more matches pass the 1.0-px fundamental-matrix RANSAC and raises
//! pair pose AUC, at about 0.4 s per pair at 1440 px on 2 cores (Herz-Jesus-P8; see
//! "Cost" in docs/decisions/201-subpixel-stage.md).
use nalgebra::{Matrix2, Vector2};
use rayon::prelude::*;
use serde::Serialize;

use crate::image::{refine_observation, GrayImage, PatchMatchOptions, PatchOutcome};
use crate::matcher::network::CELL;
use crate::matcher::preprocess::GrayImage32;
use crate::util::options::{require, InvalidOption};

/// Options of [`refine_pair_subpixel`]; each field says its default.
#[derive(Clone, Debug, PartialEq)]
pub struct SubpixelOptions {
    /// Template half size in original pixels (window `2h+1`). Default: 8.
    pub half_window: usize,
    /// Neighbourhood of the local affine fit, in grid cells (8 network pixels) of the
    /// moved point's image. Default: 2.5.
    pub neighbour_radius_cells: f64,
    /// Fewest neighbours (the match itself included) for an affine fit. Default: 6.
    pub min_neighbours: usize,
    /// Smallest accepted final zero-normalised correlation. Default: 0.8.
    pub min_correlation: f64,
}

impl Default for SubpixelOptions {
    fn default() -> Self {
        Self {
            half_window: 8,
            neighbour_radius_cells: 2.5,
            min_neighbours: 6,
            min_correlation: 0.8,
        }
    }
}

impl SubpixelOptions {
    /// Checks the options (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), InvalidOption> {
        require(
            self.half_window >= 2,
            "subpixel half_window",
            self.half_window,
            "at least 2",
        )?;
        require(
            self.neighbour_radius_cells > 0.0,
            "subpixel neighbour_radius_cells",
            self.neighbour_radius_cells,
            "positive",
        )?;
        require(
            self.min_neighbours >= 3,
            "subpixel min_neighbours",
            self.min_neighbours,
            "at least 3 (an affine fit)",
        )?;
        require(
            self.min_correlation > -1.0 && self.min_correlation <= 1.0,
            "subpixel min_correlation",
            self.min_correlation,
            "in (-1, 1]",
        )
    }
}

/// Counts of one pair.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SubpixelStats {
    pub matches: usize,
    pub moved: usize,
    /// Too few neighbours or a degenerate local affine map.
    pub no_local_warp: usize,
    /// Kept by the patch matcher (texture, correlation, convergence, image border).
    pub kept: usize,
    /// Mean move of the moved points, original pixels.
    pub mean_move_px: f64,
}

/// One pair's matches as the stage sees them.
pub struct PairPoints<'a> {
    /// Points in A and B, original-image COLMAP pixels (first pixel centre at 0.5).
    pub points_a: &'a mut [[f32; 2]],
    pub points_b: &'a mut [[f32; 2]],
    /// Whether A's point is the anchored one (else B's).
    pub anchor_a: &'a [bool],
    /// Original pixels per network pixel of A and of B.
    pub ratio_a: f64,
    pub ratio_b: f64,
}

/// A [`GrayImage32`] (grey in 0..1) as the 8-bit image the patch matcher reads
/// ([`GrayImage::from_unit_gray`], the matcher's grey conversion).
pub fn to_gray8(image: &GrayImage32) -> GrayImage {
    GrayImage::from_unit_gray(image.width, image.height, &image.data)
}

/// Points bucketed on a square grid for radius queries.
struct Buckets {
    cell: f64,
    map: std::collections::HashMap<(i64, i64), Vec<usize>>,
}

impl Buckets {
    fn new(points: &[Vector2<f64>], cell: f64) -> Buckets {
        let mut map: std::collections::HashMap<(i64, i64), Vec<usize>> =
            std::collections::HashMap::new();
        for (i, p) in points.iter().enumerate() {
            map.entry(Self::key(p, cell)).or_default().push(i);
        }
        Buckets { cell, map }
    }

    fn key(p: &Vector2<f64>, cell: f64) -> (i64, i64) {
        ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64)
    }

    /// Indices within `radius` (≤ the bucket size) of `p`.
    fn within(&self, points: &[Vector2<f64>], p: &Vector2<f64>, radius: f64, out: &mut Vec<usize>) {
        out.clear();
        let (kx, ky) = Self::key(p, self.cell);
        for dy in -1..=1 {
            for dx in -1..=1 {
                if let Some(v) = self.map.get(&(kx + dx, ky + dy)) {
                    for &j in v {
                        if (points[j] - p).norm() <= radius {
                            out.push(j);
                        }
                    }
                }
            }
        }
    }
}

/// Least-squares `J` with `to_j − to_i ≈ J (from_j − from_i)` over `idx`.
fn fit_affine(
    from: &[Vector2<f64>],
    to: &[Vector2<f64>],
    i: usize,
    idx: &[usize],
) -> Option<Matrix2<f64>> {
    let mut ata = Matrix2::<f64>::zeros();
    let mut atb = Matrix2::<f64>::zeros();
    for &j in idx {
        let d = from[j] - from[i];
        let e = to[j] - to[i];
        ata += d * d.transpose();
        atb += d * e.transpose();
    }
    // Rows of J solve ata · J_rowᵀ = atb column.
    let inv = ata.try_inverse()?;
    Some((inv * atb).transpose())
}

/// Whether a local affine map is orientation preserving and well conditioned.
fn plausible(j: &Matrix2<f64>) -> bool {
    let det = j.determinant();
    if !(det > 0.0) {
        return false;
    }
    let s = j.singular_values();
    let (hi, lo) = (s[0].max(s[1]), s[0].min(s[1]));
    lo > 0.0 && hi / lo < 8.0 && hi < 20.0 && lo > 0.05
}

/// Moves each match's moved point (the one not on its grid corner) to sub-pixel
/// agreement with its anchored point on the original images `image_a`, `image_b`.
pub fn refine_pair_subpixel(
    pair: PairPoints<'_>,
    image_a: &GrayImage,
    image_b: &GrayImage,
    options: &SubpixelOptions,
) -> SubpixelStats {
    let n = pair.points_a.len();
    let pa: Vec<Vector2<f64>> = pair
        .points_a
        .iter()
        .map(|p| Vector2::new(f64::from(p[0]), f64::from(p[1])))
        .collect();
    let pb: Vec<Vector2<f64>> = pair
        .points_b
        .iter()
        .map(|p| Vector2::new(f64::from(p[0]), f64::from(p[1])))
        .collect();
    let radius_a = options.neighbour_radius_cells * CELL as f64 * pair.ratio_a;
    let radius_b = options.neighbour_radius_cells * CELL as f64 * pair.ratio_b;
    let buckets_a = Buckets::new(&pa, radius_a.max(1e-6));
    let buckets_b = Buckets::new(&pb, radius_b.max(1e-6));
    let patch = |ratio: f64| PatchMatchOptions {
        half_window: options.half_window,
        search_radius_px: ((2.0 * ratio).ceil() as usize).clamp(2, 8),
        max_move_px: 2.5 * ratio.max(1.0),
        min_correlation: options.min_correlation,
        ..PatchMatchOptions::default()
    };
    let side_a = Side {
        points: &pa,
        buckets: &buckets_a,
        radius: radius_a,
        ratio: pair.ratio_a,
        image: image_a,
        patch: patch(pair.ratio_a),
    };
    let side_b = Side {
        points: &pb,
        buckets: &buckets_b,
        radius: radius_b,
        ratio: pair.ratio_b,
        image: image_b,
        patch: patch(pair.ratio_b),
    };
    let results: Vec<MatchResult> = (0..n)
        .into_par_iter()
        .map_init(Vec::new, |near, i| {
            // Target = the moved point's image; reference = the anchored one's.
            if pair.anchor_a[i] {
                refine_match(i, &side_b, &side_a, options, near)
            } else {
                refine_match(i, &side_a, &side_b, options, near)
            }
        })
        .collect();
    apply_results(pair, results)
}

/// One image of the pair as the stage reads it.
struct Side<'a> {
    points: &'a [Vector2<f64>],
    buckets: &'a Buckets,
    /// Neighbourhood radius of the affine fit, original pixels.
    radius: f64,
    /// Original pixels per network pixel.
    ratio: f64,
    image: &'a GrayImage,
    /// Patch matcher options when this image holds the moved point.
    patch: PatchMatchOptions,
}

/// What became of one match.
enum MatchResult {
    Moved(usize, [f64; 2], f64),
    NoWarp,
    Kept,
}

/// Refines match `i`, whose moved point is in `target` and anchored point in
/// `reference`; `near` is scratch space for the neighbour query.
fn refine_match(
    i: usize,
    target: &Side<'_>,
    reference: &Side<'_>,
    options: &SubpixelOptions,
    near: &mut Vec<usize>,
) -> MatchResult {
    let (target_pts, ref_pts) = (target.points, reference.points);
    target
        .buckets
        .within(target_pts, &target_pts[i], target.radius, near);
    if near.len() < options.min_neighbours {
        return MatchResult::NoWarp;
    }
    let Some(j0) = fit_affine(target_pts, ref_pts, i, near) else {
        return MatchResult::NoWarp;
    };
    // One robust pass: drop neighbours far from the first fit.
    let mut residuals: Vec<f64> = near
        .iter()
        .map(|&j| {
            let pred = j0 * (target_pts[j] - target_pts[i]);
            (ref_pts[j] - ref_pts[i] - pred).norm()
        })
        .collect();
    let mut sorted = residuals.clone();
    sorted.sort_by(f64::total_cmp);
    let cut = (2.0 * sorted[sorted.len() / 2]).max(target.ratio);
    let kept: Vec<usize> = near
        .iter()
        .zip(residuals.drain(..))
        .filter(|(_, r)| *r <= cut)
        .map(|(&j, _)| j)
        .collect();
    if kept.len() < options.min_neighbours {
        return MatchResult::NoWarp;
    }
    let Some(jac) = fit_affine(target_pts, ref_pts, i, &kept) else {
        return MatchResult::NoWarp;
    };
    if !plausible(&jac) {
        return MatchResult::NoWarp;
    }
    match refine_observation(
        reference.image,
        ref_pts[i],
        target.image,
        target_pts[i],
        &jac,
        &target.patch,
    ) {
        PatchOutcome::Moved(p) => {
            let d = (Vector2::new(p[0], p[1]) - target_pts[i]).norm();
            MatchResult::Moved(i, p, d)
        }
        _ => MatchResult::Kept,
    }
}

/// Writes the moved points into `pair` and counts the results.
fn apply_results(pair: PairPoints<'_>, results: Vec<MatchResult>) -> SubpixelStats {
    let mut stats = SubpixelStats {
        matches: pair.points_a.len(),
        ..SubpixelStats::default()
    };
    let mut total_move = 0.0;
    for r in results {
        match r {
            MatchResult::Moved(i, p, d) => {
                let q = [p[0] as f32, p[1] as f32];
                if pair.anchor_a[i] {
                    pair.points_b[i] = q;
                } else {
                    pair.points_a[i] = q;
                }
                stats.moved += 1;
                total_move += d;
            }
            MatchResult::NoWarp => stats.no_local_warp += 1,
            MatchResult::Kept => stats.kept += 1,
        }
    }
    if stats.moved > 0 {
        stats.mean_move_px = total_move / stats.moved as f64;
    }
    stats
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture (sum of a few hundred Gaussian blobs), 0..255.
    fn texture(width: usize, height: usize, seed: u64) -> impl Fn(f64, f64) -> f64 {
        let mut s = seed;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let blobs: Vec<(f64, f64, f64, f64)> = (0..600)
            .map(|_| {
                (
                    rnd() * width as f64,
                    rnd() * height as f64,
                    2.0 + 6.0 * rnd(),
                    rnd() * 2.0 - 1.0,
                )
            })
            .collect();
        move |x: f64, y: f64| {
            let mut v = 128.0;
            for &(bx, by, r, a) in &blobs {
                let d2 = (x - bx).powi(2) + (y - by).powi(2);
                if d2 < 16.0 * r * r {
                    v += 90.0 * a * (-d2 / (2.0 * r * r)).exp();
                }
            }
            v.clamp(0.0, 255.0)
        }
    }

    fn render(width: usize, height: usize, f: &dyn Fn(f64, f64) -> f64) -> GrayImage {
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                // Pixel (c, r) has its centre at (c + 0.5, r + 0.5).
                data.push(f(c as f64 + 0.5, r as f64 + 0.5).round() as u8);
            }
        }
        GrayImage {
            width,
            height,
            data,
        }
    }

    /// B is A under a known affine map; decoded points off by up to 2.5 px move back
    /// to the true correspondence, and anchored points never move.
    #[test]
    fn recovers_a_known_affine_correspondence() {
        let (w, h) = (320usize, 240usize);
        let tex = texture(w, h, 7);
        let image_a = render(w, h, &tex);
        // b = M a + t  (rotation 10°, scale 1.1, shift); A's texture seen in B.
        let (c, s) = (
            10f64.to_radians().cos() * 1.1,
            10f64.to_radians().sin() * 1.1,
        );
        let m = Matrix2::new(c, -s, s, c);
        let t = Vector2::new(-12.3, 20.7);
        let minv = m.try_inverse().unwrap();
        let image_b = render(w, h, &|x, y| {
            let a = minv * (Vector2::new(x, y) - t);
            tex(a.x, a.y)
        });
        let ratio = 2.0;
        let mut points_a = Vec::new();
        let mut points_b = Vec::new();
        let mut anchor_a = Vec::new();
        let mut truth = Vec::new();
        let mut k = 0u32;
        for gy in (40..200).step_by(16) {
            for gx in (40..280).step_by(16) {
                let a = Vector2::new(gx as f64, gy as f64);
                let b = m * a + t;
                // Deterministic decoding error of up to 2.5 px.
                k += 1;
                let e = Vector2::new(
                    2.5 * ((k as f64) * 1.7).sin(),
                    2.5 * ((k as f64) * 2.3).cos(),
                );
                if k % 2 == 0 {
                    // A anchored, B moved.
                    points_a.push([a.x as f32, a.y as f32]);
                    points_b.push([(b.x + e.x) as f32, (b.y + e.y) as f32]);
                    anchor_a.push(true);
                    truth.push(b);
                } else {
                    // B anchored: A's true point is M⁻¹(b − t) with b on the grid.
                    let b_grid = Vector2::new(gx as f64, gy as f64);
                    let a_true = minv * (b_grid - t);
                    points_a.push([(a_true.x + e.x) as f32, (a_true.y + e.y) as f32]);
                    points_b.push([b_grid.x as f32, b_grid.y as f32]);
                    anchor_a.push(false);
                    truth.push(a_true);
                }
            }
        }
        let before_a = points_a.clone();
        let before_b = points_b.clone();
        let stats = refine_pair_subpixel(
            PairPoints {
                points_a: &mut points_a,
                points_b: &mut points_b,
                anchor_a: &anchor_a,
                ratio_a: ratio,
                ratio_b: ratio,
            },
            &image_a,
            &image_b,
            &SubpixelOptions::default(),
        );
        let inside = |p: &Vector2<f64>| {
            p.x > 25.0 && p.y > 25.0 && p.x < w as f64 - 25.0 && p.y < h as f64 - 25.0
        };
        let mut errors = Vec::new();
        let mut errors_before = Vec::new();
        for i in 0..points_a.len() {
            let (moved, before, fixed, fixed_before) = if anchor_a[i] {
                (points_b[i], before_b[i], points_a[i], before_a[i])
            } else {
                (points_a[i], before_a[i], points_b[i], before_b[i])
            };
            assert_eq!(fixed, fixed_before, "an anchored point moved");
            if !inside(&truth[i]) || moved == before {
                continue;
            }
            let p = Vector2::new(f64::from(moved[0]), f64::from(moved[1]));
            let q = Vector2::new(f64::from(before[0]), f64::from(before[1]));
            errors.push((p - truth[i]).norm());
            errors_before.push((q - truth[i]).norm());
        }
        errors.sort_by(f64::total_cmp);
        errors_before.sort_by(f64::total_cmp);
        let median = errors[errors.len() / 2];
        let median_before = errors_before[errors_before.len() / 2];
        assert!(stats.moved * 2 >= stats.matches, "{stats:?}");
        assert!(median_before > 1.5, "{median_before}");
        assert!(
            median < 0.25,
            "median error {median} px (before {median_before}), {stats:?}"
        );
    }

    #[test]
    fn affine_fit_recovers_the_linear_part() {
        let j = Matrix2::new(1.2, -0.3, 0.4, 0.9);
        let from: Vec<Vector2<f64>> = (0..9)
            .map(|k| Vector2::new((k % 3) as f64 * 10.0, (k / 3) as f64 * 7.0))
            .collect();
        let to: Vec<Vector2<f64>> = from
            .iter()
            .map(|p| j * p + Vector2::new(5.0, 1.0))
            .collect();
        let idx: Vec<usize> = (0..9).collect();
        let fit = fit_affine(&from, &to, 4, &idx).unwrap();
        assert!((fit - j).norm() < 1e-9, "{fit}");
        assert!(plausible(&fit));
        assert!(!plausible(&Matrix2::new(1.0, 0.0, 0.0, -1.0)));
    }
}
