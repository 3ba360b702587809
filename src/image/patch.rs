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
    // The sample points are an affine image of a square: inside the box of its
    // corners (widened far beyond rounding), one check replaces the per-sample ones.
    let e = h as f64 + sub[sub.len() - 1];
    let corners = [(-e, -e), (e, -e), (-e, e), (e, e)]
        .map(|(x, y)| reference_xy + ref_from_target * Vector2::new(x, y));
    let margin = 1e-6;
    let lo = |f: fn(&Vector2<f64>) -> f64| corners.iter().map(f).fold(f64::INFINITY, f64::min);
    let hi = |f: fn(&Vector2<f64>) -> f64| corners.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
    let inside = reference.inside(
        lo(|p| p.x) - margin,
        hi(|p| p.x) + margin,
        lo(|p| p.y) - margin,
        hi(|p| p.y) + margin,
    );
    if inside {
        template_from(
            |x, y| Some(reference.sample_inside(x, y)),
            reference_xy,
            ref_from_target,
            sub,
            h,
            n,
        )
    } else {
        template_from(
            |x, y| reference.sample(x, y),
            reference_xy,
            ref_from_target,
            sub,
            h,
            n,
        )
    }
}

/// [`sample_template`]'s loop over the template pixels and their sub-grid, reading
/// the reference through `sample`.
#[inline(always)]
fn template_from(
    sample: impl Fn(f64, f64) -> Option<f64>,
    reference_xy: Vector2<f64>,
    ref_from_target: &Matrix2<f64>,
    sub: &[f64],
    h: i64,
    n: usize,
) -> Option<Vec<f64>> {
    let mut template = Vec::with_capacity(n);
    for dy in -h..=h {
        for dx in -h..=h {
            let mut sum = 0.0;
            for &sy in sub {
                for &sx in sub {
                    let q = Vector2::new(dx as f64 + sx, dy as f64 + sy);
                    let p = reference_xy + ref_from_target * q;
                    sum += sample(p.x, p.y)?;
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
    let e = (h + r) as f64;
    let (x, y) = (target_xy.x, target_xy.y);
    if !target.inside(x - e, x + e, y - e, y + e) {
        return Err(PatchOutcome::OutsideImage);
    }
    let mut region = Vec::with_capacity(big * big);
    for dy in -(h + r)..=(h + r) {
        for dx in -(h + r)..=(h + r) {
            region.push(target.sample_inside(x + dx as f64, y + dy as f64));
        }
    }
    let mut best = (f64::NEG_INFINITY, 0i64, 0i64);
    // Zero-normalised correlation in one pass over the region (the template is zero
    // mean, so the window's mean only enters its variance). A few offsets of a row at
    // a time, each offset's sums in its own lane: every lane adds in the template's
    // row-major order, as a per-offset loop would, so the scores are the same bits
    // while the lanes vectorise.
    let template_sum: f64 = template_norm.iter().sum();
    let offsets = (2 * r + 1) as usize;
    // Lanes of `LANES` offsets kept in registers over the whole template; the
    // region is padded so the last, partial lane reads inside it.
    const LANES: usize = 4;
    region.resize(big * big + LANES, 0.0);
    let mut sw = vec![0.0; offsets + LANES];
    let mut sww = vec![0.0; offsets + LANES];
    let mut swt = vec![0.0; offsets + LANES];
    let nf = n as f64;
    for oy in -r..=r {
        for k0 in (0..offsets).step_by(LANES) {
            let (mut a, mut b, mut c) = ([0.0f64; LANES], [0.0f64; LANES], [0.0f64; LANES]);
            for wy in 0..side {
                let start = (wy as i64 + oy + r) as usize * big + k0;
                let row = &region[start..start + side + LANES];
                let trow = &template_norm[wy * side..(wy + 1) * side];
                for (wx, &t) in trow.iter().enumerate() {
                    let w: &[f64; LANES] = row[wx..wx + LANES].try_into().expect("lane");
                    for l in 0..LANES {
                        a[l] += w[l];
                        b[l] += w[l] * w[l];
                        c[l] += w[l] * t;
                    }
                }
            }
            sw[k0..k0 + LANES].copy_from_slice(&a);
            sww[k0..k0 + LANES].copy_from_slice(&b);
            swt[k0..k0 + LANES].copy_from_slice(&c);
        }
        for (k, ox) in (-r..=r).enumerate() {
            let mean = sw[k] / nf;
            let sxx = sww[k] - sw[k] * mean;
            let c = if sxx <= 1e-12 {
                0.0
            } else {
                (swt[k] - mean * template_sum) / (sxx * nf).sqrt()
            };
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
    // The normal equations' entries of the gain and bias columns alone (J = (gx, gy,
    // −t, −1)) do not depend on the offset: summed once, in the per-iteration order.
    let (mut s_tt, mut s_t, mut s_1) = (0.0, 0.0, 0.0);
    for &t in template_norm {
        s_tt += t * t;
        s_t += t;
        s_1 += 1.0;
    }
    let side = (2 * h + 1) as usize;
    let mut table = WindowSamples::default();
    for _ in 0..30 {
        // The window's samples all lie in the rectangle of its outermost ones (the
        // coordinates are monotone in dx, dy): inside it they come from shared
        // horizontal interpolations, at the image border from per-sample checks.
        let (ax, ay) = (target_xy.x + d.x, target_xy.y + d.y);
        let (lo, hi) = (-h as f64, h as f64);
        let sums = if target.inside(ax + lo - 0.5, ax + hi + 0.5, ay + lo - 0.5, ay + hi + 0.5) {
            table.fill(target, ax, ay, h);
            lk_sums(|j, i| Some(table.at(j, i)), template_norm, side, gain, bias)
        } else {
            let sample = |j: usize, i: usize| {
                let x = ax + (i as i64 - h) as f64;
                let y = ay + (j as i64 - h) as f64;
                Some([
                    target.sample(x, y)?,
                    target.sample(x + 0.5, y)?,
                    target.sample(x - 0.5, y)?,
                    target.sample(x, y + 0.5)?,
                    target.sample(x, y - 0.5)?,
                ])
            };
            lk_sums(sample, template_norm, side, gain, bias)
        };
        let Some([xx, xy, yy, xt, x1, yt, y1, rx, ry, rt, r1]) = sums else {
            return Err(PatchOutcome::OutsideImage);
        };
        #[rustfmt::skip]
        let jtj = Matrix4::new(
            xx, xy, xt, x1,
            xy, yy, yt, y1,
            xt, yt, s_tt, s_t,
            x1, y1, s_t, s_1,
        );
        let jtr = Vector4::new(rx, ry, rt, r1);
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

/// One Gauss–Newton iteration's sums over the window: the normal equations'
/// offset-dependent entries `xx, xy, yy, xt, x1, yt, y1` (each the products
/// `J_a · J_b` that `J Jᵀ` adds, `J = (gx, gy, −t, −1)`, in row-major order) and
/// `Jᵀr`. `samples(row, column)` gives a window pixel's value and its neighbours at
/// ±½ px in x, then in y; `None` (it left the image) ends the sums.
#[inline(always)]
fn lk_sums(
    samples: impl Fn(usize, usize) -> Option<[f64; 5]>,
    template_norm: &[f64],
    side: usize,
    gain: f64,
    bias: f64,
) -> Option<[f64; 11]> {
    let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
    let (mut xt, mut x1, mut yt, mut y1) = (0.0, 0.0, 0.0, 0.0);
    let (mut rx, mut ry, mut rt, mut r1) = (0.0, 0.0, 0.0, 0.0);
    for j in 0..side {
        for i in 0..side {
            let [v, xp, xm, yp, ym] = samples(j, i)?;
            let gx = xp - xm;
            let gy = yp - ym;
            let t = template_norm[j * side + i];
            let residual = v - gain * t - bias;
            xx += gx * gx;
            xy += gx * gy;
            yy += gy * gy;
            xt += gx * -t;
            x1 += -gx;
            yt += gy * -t;
            y1 += -gy;
            rx += gx * residual;
            ry += gy * residual;
            rt += -t * residual;
            r1 += -residual;
        }
    }
    Some([xx, xy, yy, xt, x1, yt, y1, rx, ry, rt, r1])
}

/// A window's Lucas–Kanade samples inside the image, bit for bit
/// [`GrayImage::sample`]'s: the bilinear value is the vertical blend of two
/// horizontal interpolations, and those depend on the column's and the row's own
/// coordinates only, so each is computed once per image row instead of per sample.
#[derive(Default)]
struct WindowSamples {
    /// Per window column: the horizontal interpolation at x, x + ½, x − ½ for every
    /// image row from `first_row` (column-major, `rows` per column).
    at_x: [Vec<f64>; 3],
    rows: usize,
    first_row: usize,
    /// Per window row: (image row, fraction) of y, y + ½, y − ½.
    at_y: [Vec<(usize, f64)>; 3],
}

impl WindowSamples {
    /// The image row or column and fraction of coordinate `v`, as
    /// [`GrayImage::sample`] splits it.
    #[inline(always)]
    fn split(v: f64) -> (usize, f64) {
        let a = v - 0.5;
        let c = a as usize;
        (c, a - c as f64)
    }

    /// Fills the tables for the window of half size `h` at `(ax, ay)`, which
    /// [`GrayImage::inside`] accepted with its ±½ px neighbours.
    fn fill(&mut self, image: &GrayImage, ax: f64, ay: f64, h: i64) {
        let shifts = [0.0, 0.5, -0.5];
        for (k, shift) in shifts.iter().enumerate() {
            self.at_y[k].clear();
            for dy in -h..=h {
                let y = ay + dy as f64;
                self.at_y[k].push(Self::split(if k == 0 { y } else { y + shift }));
            }
        }
        let rows = self.at_y.iter().flatten().map(|r| r.0);
        let first = rows.clone().min().expect("a window row");
        let last = rows.max().expect("a window row") + 1;
        self.first_row = first;
        self.rows = last - first + 1;
        for (k, shift) in shifts.iter().enumerate() {
            let table = &mut self.at_x[k];
            table.clear();
            for dx in -h..=h {
                let x = ax + dx as f64;
                let (c, fx) = Self::split(if k == 0 { x } else { x + shift });
                for row in first..=last {
                    let i = row * image.width + c;
                    let (v0, v1) = (image.data[i] as f64, image.data[i + 1] as f64);
                    table.push((1.0 - fx) * v0 + fx * v1);
                }
            }
        }
    }

    /// Window pixel (row `j`, column `i`): the value at (x, y) and at (x ± ½, y),
    /// (x, y ± ½), in `lk_sums`' order.
    #[inline(always)]
    fn at(&self, j: usize, i: usize) -> [f64; 5] {
        let blend = |k: usize, (r, fy): (usize, f64)| {
            let col = &self.at_x[k][i * self.rows..(i + 1) * self.rows];
            let top = r - self.first_row;
            (1.0 - fy) * col[top] + fy * col[top + 1]
        };
        let y0 = self.at_y[0][j];
        [
            blend(0, y0),
            blend(1, y0),
            blend(2, y0),
            blend(0, self.at_y[1][j]),
            blend(0, self.at_y[2][j]),
        ]
    }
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

#[cfg(test)]
mod reference;

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic generator in [0, 1).
    fn lcg(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64) / ((1u64 << 53) as f64)
        }
    }

    /// Smooth texture (a few dozen random waves) plus per-pixel noise, 8 bits; `warp`
    /// maps a pixel centre to the texture's coordinates.
    fn image(
        width: usize,
        height: usize,
        seed: u64,
        warp: &dyn Fn(f64, f64) -> (f64, f64),
    ) -> GrayImage {
        let mut rnd = lcg(seed);
        let waves: Vec<[f64; 4]> = (0..40)
            .map(|_| {
                [
                    rnd() * 0.6 - 0.3,
                    rnd() * 0.6 - 0.3,
                    rnd() * 6.3,
                    10.0 + 20.0 * rnd(),
                ]
            })
            .collect();
        let mut noise = lcg(seed + 1);
        let mut data = Vec::with_capacity(width * height);
        for r in 0..height {
            for c in 0..width {
                let (x, y) = warp(c as f64 + 0.5, r as f64 + 0.5);
                let v: f64 = waves
                    .iter()
                    .map(|w| w[3] * (w[0] * x + w[1] * y + w[2]).sin())
                    .sum();
                data.push((128.0 + v * 0.5 + 6.0 * noise()).clamp(0.0, 255.0).round() as u8);
            }
        }
        GrayImage {
            width,
            height,
            data,
        }
    }

    #[test]
    fn sampling_is_the_reference_bit_for_bit() {
        let img = image(61, 47, 3, &|x, y| (x, y));
        let mut rnd = lcg(11);
        for k in 0..200_000 {
            // Mostly inside, some across every border, and integer and half-pixel
            // coordinates where the floor is decided exactly.
            let (x, y) = match k % 3 {
                0 => (rnd() * 70.0 - 4.0, rnd() * 56.0 - 4.0),
                1 => (
                    (rnd() * 140.0).round() / 2.0 - 3.0,
                    (rnd() * 110.0).round() / 2.0 - 3.0,
                ),
                _ => (rnd() * 61.0, rnd() * 47.0),
            };
            let old = reference::sample(&img, x, y);
            assert_eq!(
                img.sample(x, y).map(f64::to_bits),
                old.map(f64::to_bits),
                "({x}, {y})"
            );
            if img.inside(x, x, y, y) {
                assert_eq!(
                    Some(img.sample_inside(x, y).to_bits()),
                    old.map(f64::to_bits)
                );
            }
        }
        for v in [f64::NAN, -f64::INFINITY, -0.0, 0.5, 60.5, 60.4999, 1e15] {
            assert_eq!(img.sample(v, 3.0), reference::sample(&img, v, 3.0), "{v}");
            assert_eq!(img.sample(3.0, v), reference::sample(&img, 3.0, v), "{v}");
        }
        // From 2^64 up the old read overflowed `c + 1` (a wrapped, in-image read in
        // release builds); now it is outside.
        for v in [f64::INFINITY, 1e300] {
            assert_eq!(img.sample(v, 3.0), None);
            assert_eq!(img.sample(3.0, v), None);
        }
    }

    type Refine = fn(
        &GrayImage,
        Vector2<f64>,
        &GrayImage,
        Vector2<f64>,
        &Matrix2<f64>,
        &PatchMatchOptions,
    ) -> PatchOutcome;

    /// The faster matcher against the old one on generated pairs (a target under
    /// random affine maps, scales up to 2 for the sub-sampled template, points up to
    /// the image border): every outcome, and every moved point, the same bits.
    #[test]
    fn refine_observation_is_the_reference_bit_for_bit() {
        let (w, h) = (180usize, 140usize);
        let reference_image = image(w, h, 5, &|x, y| (x, y));
        let mut rnd = lcg(23);
        let mut outcomes = std::collections::BTreeMap::new();
        for case in 0..6 {
            let angle = (rnd() - 0.5) * 0.6;
            let scale = [1.0, 0.9, 1.15, 1.5, 2.0, 0.7][case];
            let shear = (rnd() - 0.5) * 0.2;
            // target = M reference + t, so ref_from_target = M⁻¹.
            let m = Matrix2::new(angle.cos(), -angle.sin(), angle.sin(), angle.cos())
                * Matrix2::new(scale, shear, 0.0, scale);
            let t = Vector2::new(rnd() * 10.0 - 5.0, rnd() * 10.0 - 5.0);
            let minv = m.try_inverse().expect("invertible");
            let target_image = image(w, h, 5, &|x, y| {
                let p = minv * (Vector2::new(x, y) - t);
                (p.x, p.y)
            });
            for (half_window, radius) in [(8, 5), (7, 5), (8, 8), (5, 2)] {
                let options = PatchMatchOptions {
                    half_window,
                    search_radius_px: radius,
                    max_move_px: 2.5 * radius as f64,
                    min_correlation: 0.8,
                    ..PatchMatchOptions::default()
                };
                for _ in 0..150 {
                    let reference_xy = Vector2::new(rnd() * w as f64, rnd() * h as f64);
                    let noise = Vector2::new(rnd() * 6.0 - 3.0, rnd() * 6.0 - 3.0);
                    let target_xy = m * reference_xy + t + noise;
                    let [new, old] = [refine_observation, reference::refine_observation].map(
                        |refine: Refine| {
                            refine(
                                &reference_image,
                                reference_xy,
                                &target_image,
                                target_xy,
                                &minv,
                                &options,
                            )
                        },
                    );
                    let bits = |o: PatchOutcome| match o {
                        PatchOutcome::Moved(p) => {
                            format!("moved {:x} {:x}", p[0].to_bits(), p[1].to_bits())
                        }
                        other => format!("{other:?}"),
                    };
                    assert_eq!(
                        bits(new),
                        bits(old),
                        "{reference_xy:?} -> {target_xy:?}, {options:?}"
                    );
                    let name = format!("{old:?}");
                    *outcomes
                        .entry(name.split('(').next().unwrap_or("").to_string())
                        .or_insert(0) += 1;
                }
            }
        }
        // The comparison covered moved points, the border and the rejections.
        for kind in ["Moved", "OutsideImage", "PeakOnSearchBorder"] {
            assert!(
                outcomes.get(kind).copied().unwrap_or(0) >= 20,
                "{outcomes:?}"
            );
        }
    }
}
