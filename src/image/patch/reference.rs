//! The patch matcher as it was before its cost was cut (per-sample bilinear reads
//! with `floor`, one offset at a time in the integer search, `J Jᵀ` per pixel in
//! Lucas–Kanade), kept as the oracle the faster one is compared with bit for bit.
use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};

use super::{correlation, is_isotropic, normalise, PatchMatchOptions, PatchOutcome};
use crate::image::GrayImage;

/// [`GrayImage::sample`] as it was.
pub fn sample(image: &GrayImage, x: f64, y: f64) -> Option<f64> {
    let xa = x - 0.5;
    let ya = y - 0.5;
    let x0 = xa.floor();
    let y0 = ya.floor();
    if !(x0 >= 0.0 && y0 >= 0.0) {
        return None;
    }
    let (c, r) = (x0 as usize, y0 as usize);
    if c + 1 >= image.width || r + 1 >= image.height {
        return None;
    }
    let fx = xa - x0;
    let fy = ya - y0;
    let i = r * image.width + c;
    let v00 = image.data[i] as f64;
    let v01 = image.data[i + 1] as f64;
    let v10 = image.data[i + image.width] as f64;
    let v11 = image.data[i + image.width + 1] as f64;
    Some((1.0 - fy) * ((1.0 - fx) * v00 + fx * v01) + fy * ((1.0 - fx) * v10 + fx * v11))
}

/// [`super::refine_observation`] as it was.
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
        match sample(
            target,
            target_xy.x + d.x + dx as f64,
            target_xy.y + d.y + dy as f64,
        ) {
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
                    sum += sample(reference, p.x, p.y)?;
                }
            }
            template.push(sum / (sub.len() * sub.len()) as f64);
        }
    }
    Some(template)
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
            match sample(target, target_xy.x + dx as f64, target_xy.y + dy as f64) {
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
                    sample(target, x, y),
                    sample(target, x + 0.5, y),
                    sample(target, x - 0.5, y),
                    sample(target, x, y + 0.5),
                    sample(target, x, y - 0.5),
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
