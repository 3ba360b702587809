//! The patch matcher both stages use: the matcher's sub-pixel stage
//! (`matcher::subpixel`) and the multi-view track refinement
//! (`refine::track`). It moves one point of a target image to sub-pixel
//! agreement with a point of a reference image, the two related locally by an affine
//! map.
//!
//! Decisions:
//! - **Template**: a square of `2·half_window+1` pixels on the *target* image's grid,
//!   sampled from the reference image through the affine map. Where the reference is
//!   finer than the target (scale above 1.2) each template pixel averages a 3×3
//!   sub-grid of its footprint against aliasing.
//! - **Matching**: zero-normalised cross-correlation at every integer offset within
//!   `search_radius_px`, then Lucas–Kanade (Gauss–Newton on translation, with gain and
//!   bias of the template) from the best offset.
//! - **Acceptance**: the template must have texture (standard deviation of at least
//!   `min_texture_std` grey levels) in two directions (smaller/larger eigenvalue of its
//!   structure tensor at least `min_isotropy`), the correlation peak must be inside the
//!   search window, Lucas–Kanade must converge, the final correlation must reach
//!   `min_correlation` and the move must stay within `max_move_px`. Otherwise the point
//!   is kept where it is ([`PatchOutcome`] says why).
use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};

use super::GrayImage;
use crate::util::options::{require, InvalidOption};

/// Options of [`refine_observation`]; each field says its default (the track
/// refinement's; the sub-pixel stage sets its own window, radius, move and
/// correlation).
#[derive(Debug, Clone, PartialEq)]
pub struct PatchMatchOptions {
    /// Template half size in target pixels (window `2h+1`). Default: 7.
    pub half_window: usize,
    /// Integer search radius around the current point, pixels. Default: 5.
    pub search_radius_px: usize,
    /// Largest accepted move, pixels. Default: 5.0.
    pub max_move_px: f64,
    /// Smallest accepted final zero-normalised correlation. Default: 0.85.
    pub min_correlation: f64,
    /// Smallest template standard deviation, grey levels (0–255). Default: 3.0.
    pub min_texture_std: f64,
    /// Smallest ratio of the template structure tensor's eigenvalues. Default: 0.05.
    pub min_isotropy: f64,
}

impl Default for PatchMatchOptions {
    fn default() -> Self {
        Self {
            half_window: 7,
            search_radius_px: 5,
            max_move_px: 5.0,
            min_correlation: 0.85,
            min_texture_std: 3.0,
            min_isotropy: 0.05,
        }
    }
}

impl PatchMatchOptions {
    /// Checks the options (as COLMAP's `Options::Check`).
    pub fn check(&self) -> Result<(), InvalidOption> {
        require(
            self.half_window >= 2,
            "half_window",
            self.half_window,
            "at least 2",
        )?;
        require(
            self.search_radius_px >= 1,
            "search_radius_px",
            self.search_radius_px,
            "at least 1",
        )?;
        require(
            self.max_move_px > 0.0,
            "max_move_px",
            self.max_move_px,
            "positive",
        )?;
        require(
            self.min_correlation > -1.0 && self.min_correlation <= 1.0,
            "min_correlation",
            self.min_correlation,
            "in (-1, 1]",
        )?;
        require(
            self.min_texture_std >= 0.0,
            "min_texture_std",
            self.min_texture_std,
            "at least 0",
        )?;
        require(
            (0.0..=1.0).contains(&self.min_isotropy),
            "min_isotropy",
            self.min_isotropy,
            "in [0, 1]",
        )
    }
}

/// Why one point was kept (or that it moved).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PatchOutcome {
    Moved([f64; 2]),
    OutsideImage,
    Textureless,
    EdgeLike,
    PeakOnSearchBorder,
    NotConverged,
    LowCorrelation,
    MoveTooLarge,
}

/// Refines one observation: `target_xy` in `target` towards agreement with
/// `reference_xy` in `reference`, `ref_from_target` mapping target pixel offsets to
/// reference pixel offsets (the track refinement warps by the plane through the 3D point).
pub fn refine_observation(
    reference: &GrayImage,
    reference_xy: Vector2<f64>,
    target: &GrayImage,
    target_xy: Vector2<f64>,
    ref_from_target: &Matrix2<f64>,
    options: &PatchMatchOptions,
) -> PatchOutcome {
    let h = options.half_window as i64;
    let side = (2 * h + 1) as usize;
    let n = side * side;
    let Some(template) = sample_template(reference, reference_xy, ref_from_target, h, n) else {
        return PatchOutcome::OutsideImage;
    };
    let Some((template_norm, template_std)) = normalise(&template) else {
        return PatchOutcome::Textureless;
    };
    if template_std < options.min_texture_std {
        return PatchOutcome::Textureless;
    }
    if !is_isotropic(&template_norm, side, options.min_isotropy) {
        return PatchOutcome::EdgeLike;
    }
    let r = options.search_radius_px as i64;
    let best = match integer_search(target, target_xy, &template_norm, h, r) {
        Ok(best) => best,
        Err(outcome) => return outcome,
    };
    let start = Vector2::new(best.0 as f64, best.1 as f64);
    let bias = template.iter().sum::<f64>() / n as f64;
    let (d, gain) = match lucas_kanade(
        target,
        target_xy,
        &template_norm,
        h,
        start,
        template_std,
        bias,
        options,
    ) {
        Ok(result) => result,
        Err(outcome) => return outcome,
    };
    if !(gain > 0.0) {
        return PatchOutcome::NotConverged;
    }
    if d.norm() > options.max_move_px {
        return PatchOutcome::MoveTooLarge;
    }
    let mut window = vec![0.0; n];
    for (k, (dy, dx)) in (-h..=h)
        .flat_map(|dy| (-h..=h).map(move |dx| (dy, dx)))
        .enumerate()
    {
        match target.sample(target_xy.x + d.x + dx as f64, target_xy.y + d.y + dy as f64) {
            Some(v) => window[k] = v,
            None => return PatchOutcome::OutsideImage,
        }
    }
    if correlation(&template_norm, &window) < options.min_correlation {
        return PatchOutcome::LowCorrelation;
    }
    PatchOutcome::Moved([target_xy.x + d.x, target_xy.y + d.y])
}

/// The template on the target grid (half size `h`, `n` pixels), sampled from the
/// reference image; `None` where it leaves the reference image.
fn sample_template(
    reference: &GrayImage,
    reference_xy: Vector2<f64>,
    ref_from_target: &Matrix2<f64>,
    h: i64,
    n: usize,
) -> Option<Vec<f64>> {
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
                    sum += reference.sample(p.x, p.y)?;
                }
            }
            template.push(sum / (sub.len() * sub.len()) as f64);
        }
    }
    Some(template)
}

/// Whether the normalised template has texture in two directions: the smaller over
/// the larger eigenvalue of its structure tensor (central differences inside) is at
/// least `min_isotropy`.
fn is_isotropic(template_norm: &[f64], side: usize, min_isotropy: f64) -> bool {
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
    !(!(l_max > 0.0) || l_min / l_max < min_isotropy)
}

/// The integer offset (within radius `r`) of best zero-normalised correlation of the
/// template with the target around `target_xy`; an outcome when the target region
/// leaves the image or the peak lies on the search border.
fn integer_search(
    target: &GrayImage,
    target_xy: Vector2<f64>,
    template_norm: &[f64],
    h: i64,
    r: i64,
) -> Result<(i64, i64), PatchOutcome> {
    let side = (2 * h + 1) as usize;
    let n = side * side;
    // The target region sampled once around the observation.
    let big = (2 * (h + r) + 1) as usize;
    let mut region = Vec::with_capacity(big * big);
    for dy in -(h + r)..=(h + r) {
        for dx in -(h + r)..=(h + r) {
            match target.sample(target_xy.x + dx as f64, target_xy.y + dy as f64) {
                Some(v) => region.push(v),
                None => return Err(PatchOutcome::OutsideImage),
            }
        }
    }
    let mut best = (f64::NEG_INFINITY, 0i64, 0i64);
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
        return Err(PatchOutcome::PeakOnSearchBorder);
    }
    Ok((best.1, best.2))
}

/// Lucas–Kanade from offset `start`: `target(x + d + q) ≈ gain · template(q) + bias`.
/// Returns the offset and the gain once the step falls under 1e-4 px (at most 30
/// iterations); an outcome when a window leaves the image, the normal equations are
/// singular, the move grows beyond `max_move_px + 1`, or it does not converge.
#[allow(clippy::too_many_arguments)]
fn lucas_kanade(
    target: &GrayImage,
    target_xy: Vector2<f64>,
    template_norm: &[f64],
    h: i64,
    start: Vector2<f64>,
    template_std: f64,
    template_mean: f64,
    options: &PatchMatchOptions,
) -> Result<(Vector2<f64>, f64), PatchOutcome> {
    let mut d = start;
    let mut gain = template_std;
    let mut bias = template_mean;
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
                    return Err(PatchOutcome::OutsideImage);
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
            return Err(PatchOutcome::NotConverged);
        };
        let step = -chol.solve(&jtr);
        d += Vector2::new(step[0], step[1]);
        gain += step[2];
        bias += step[3];
        if !(d.norm() <= options.max_move_px + 1.0) {
            return Err(PatchOutcome::MoveTooLarge);
        }
        if step[0].hypot(step[1]) < 1e-4 {
            return Ok((d, gain));
        }
    }
    Err(PatchOutcome::NotConverged)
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
