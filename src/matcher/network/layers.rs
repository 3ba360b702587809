//! CPU layers of the XFeat network on channel-last (HWC) feature maps.
//!
//! Decided:
//! - Feature maps are `H × W × C` row-major (`data[(y * w + x) * c + ch]`), so a
//!   pixel's channels are contiguous: a convolution is `im2col` (rows = output
//!   pixels, columns = `(ky, kx, c_in)`) times a `K × C_out` weight matrix, and the
//!   final descriptor map needs no transpose.
//! - Layers with at most 24 input channels and 4, 8 or 24 outputs (XFeat's
//!   `block1`, `block2` and `skip1`) run as direct convolutions vectorised over output
//!   channels (AVX2/FMA when the CPU has them, detected at run time).
//! - Other convolutions run tile by tile over output pixels: each tile's `im2col` block
//!   (about 512 KiB) stays in cache while the `gemm` crate's single-threaded sgemm
//!   consumes it; rayon spreads tiles over the threads. Bias (from folded batch
//!   norm) is written first and accumulated into; ReLU is applied in cache.
//! - Deterministic: tiles are fixed by layer shape, not by the thread count,
//!   and reductions add partial sums in a fixed order, so features are
//!   bit-identical for any rayon pool size.
//! - Eval-mode batch norm `(x − mean) / sqrt(var + eps)` (XFeat's BN has no affine
//!   parameters) is folded into the preceding convolution or linear layer at load.
//! - Bilinear resampling follows PyTorch's `F.interpolate(..., mode='bilinear',
//!   align_corners=False)`: source coordinate `(dst + 0.5) · in/out − 0.5`,
//!   clamped at 0, neighbour index clamped at the last pixel.

use rayon::prelude::*;

/// A channel-last feature map: `data[(y * w + x) * c + ch]`.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureMap {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
}

impl FeatureMap {
    pub fn zeros(h: usize, w: usize, c: usize) -> FeatureMap {
        FeatureMap {
            h,
            w,
            c,
            data: vec![0.0; h * w * c],
        }
    }
}

/// Batch-norm epsilon of `torch.nn.BatchNorm{1,2}d` and `InstanceNorm2d`.
pub const NORM_EPS: f64 = 1e-5;

/// A 2-D convolution with optional bias and ReLU, weights stored as a
/// `K × C_out` matrix with `K = k · k · C_in` ordered `(ky, kx, c_in)`.
#[derive(Debug, Clone)]
pub struct Conv2d {
    pub c_in: usize,
    pub c_out: usize,
    pub k: usize,
    pub stride: usize,
    pub pad: usize,
    pub relu: bool,
    /// `K × C_out`, row-major.
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Conv2d {
    /// Builds from a PyTorch weight `[C_out, C_in, k, k]` (row-major) and bias.
    #[allow(clippy::too_many_arguments)]
    pub fn from_torch(
        weight: &[f32],
        bias: Option<&[f32]>,
        c_out: usize,
        c_in: usize,
        k: usize,
        stride: usize,
        pad: usize,
        relu: bool,
    ) -> Conv2d {
        let kk = k * k * c_in;
        let mut w = vec![0.0f32; kk * c_out];
        for co in 0..c_out {
            for ci in 0..c_in {
                for ky in 0..k {
                    for kx in 0..k {
                        let src = ((co * c_in + ci) * k + ky) * k + kx;
                        let row = (ky * k + kx) * c_in + ci;
                        w[row * c_out + co] = weight[src];
                    }
                }
            }
        }
        Conv2d {
            c_in,
            c_out,
            k,
            stride,
            pad,
            relu,
            weight: w,
            bias: bias.map_or_else(|| vec![0.0; c_out], <[f32]>::to_vec),
        }
    }

    /// Folds an affine-free eval-mode batch norm that follows this layer.
    pub fn fold_batch_norm(&mut self, running_mean: &[f32], running_var: &[f32]) {
        fold_bn(
            &mut self.weight,
            &mut self.bias,
            self.c_out,
            running_mean,
            running_var,
        );
    }

    pub fn out_dims(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.pad - self.k) / self.stride + 1,
            (w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }

    /// Multiply-adds × 2 for an input of `h × w`.
    pub fn flops(&self, h: usize, w: usize) -> f64 {
        let (oh, ow) = self.out_dims(h, w);
        2.0 * (oh * ow) as f64 * (self.k * self.k * self.c_in * self.c_out) as f64
    }

    pub fn forward(&self, input: &FeatureMap) -> FeatureMap {
        debug_assert_eq!(input.c, self.c_in);
        if self.c_in <= DIRECT_MAX_C_IN {
            match self.c_out {
                4 => return direct_conv::<4>(self, input),
                8 => return direct_conv::<8>(self, input),
                24 => return direct_conv::<24>(self, input),
                _ => {}
            }
        }
        let (oh, ow) = self.out_dims(input.h, input.w);
        let mut out = FeatureMap::zeros(oh, ow, self.c_out);
        let kk = self.k * self.k * self.c_in;
        let direct = self.k == 1 && self.stride == 1 && self.pad == 0;
        let tile = (131_072 / kk.max(1)).clamp(64, 4096);
        out.data
            .par_chunks_mut(tile * self.c_out)
            .enumerate()
            .for_each_init(Vec::<f32>::new, |col, (t, dst)| {
                let p0 = t * tile;
                let np = dst.len() / self.c_out;
                for row in dst.chunks_exact_mut(self.c_out) {
                    row.copy_from_slice(&self.bias);
                }
                let lhs: &[f32] = if direct {
                    &input.data[p0 * kk..(p0 + np) * kk]
                } else {
                    col.resize(np * kk, 0.0);
                    self.im2col(input, ow, p0, np, col);
                    col
                };
                sgemm_acc(np, self.c_out, kk, lhs, &self.weight, dst);
                if self.relu {
                    for v in dst.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
            });
        out
    }

    fn im2col(&self, input: &FeatureMap, ow: usize, p0: usize, np: usize, col: &mut [f32]) {
        let (k, s, pad, c) = (self.k, self.stride, self.pad as isize, self.c_in);
        let kk = k * k * c;
        for i in 0..np {
            let p = p0 + i;
            let (oy, ox) = (p / ow, p % ow);
            let row = &mut col[i * kk..(i + 1) * kk];
            for ky in 0..k {
                let iy = (oy * s + ky) as isize - pad;
                let seg = &mut row[ky * k * c..(ky + 1) * k * c];
                if iy < 0 || iy >= input.h as isize {
                    seg.fill(0.0);
                    continue;
                }
                let base = iy as usize * input.w;
                let ix0 = (ox * s) as isize - pad;
                if ix0 >= 0 && ix0 + k as isize <= input.w as isize {
                    let start = (base + ix0 as usize) * c;
                    seg.copy_from_slice(&input.data[start..start + k * c]);
                } else {
                    for kx in 0..k {
                        let ix = ix0 + kx as isize;
                        let d = &mut seg[kx * c..(kx + 1) * c];
                        if ix < 0 || ix >= input.w as isize {
                            d.fill(0.0);
                        } else {
                            let start = (base + ix as usize) * c;
                            d.copy_from_slice(&input.data[start..start + c]);
                        }
                    }
                }
            }
        }
    }
}

/// Layers with at most this many input channels and 4, 8 or 24 outputs
/// (XFeat's `block1`, `block2` and `skip1`) run as a direct convolution: the
/// output is too narrow for an sgemm kernel to run near its rate (see
/// docs/decisions/144-direct-convolution-narrow-layers.md).
const DIRECT_MAX_C_IN: usize = 24;

/// Direct convolution vectorised across the `CO` output channels: per output
/// pixel, one accumulator row updated by each `(ky, kx, c_in)` tap.
fn direct_conv<const CO: usize>(conv: &Conv2d, input: &FeatureMap) -> FeatureMap {
    let (oh, ow) = conv.out_dims(input.h, input.w);
    let mut out = FeatureMap::zeros(oh, ow, CO);
    let weight: Vec<[f32; CO]> = conv
        .weight
        .chunks_exact(CO)
        .map(|r| {
            let mut a = [0.0f32; CO];
            a.copy_from_slice(r);
            a
        })
        .collect();
    let mut bias = [0.0f32; CO];
    bias.copy_from_slice(&conv.bias);
    #[cfg(target_arch = "x86_64")]
    let fast = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    let fast = false;
    out.data
        .par_chunks_mut(ow * CO)
        .enumerate()
        .for_each(|(oy, row)| {
            #[cfg(target_arch = "x86_64")]
            if fast {
                // SAFETY: the CPU supports AVX2 and FMA (checked above).
                unsafe { direct_row_avx2::<CO>(conv, input, &weight, &bias, oy, row) };
                return;
            }
            let _ = fast;
            direct_row::<CO>(conv, input, &weight, &bias, oy, row);
        });
    out
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn direct_row_avx2<const CO: usize>(
    conv: &Conv2d,
    input: &FeatureMap,
    weight: &[[f32; CO]],
    bias: &[f32; CO],
    oy: usize,
    row: &mut [f32],
) {
    direct_row::<CO>(conv, input, weight, bias, oy, row);
}

#[inline(always)]
fn direct_row<const CO: usize>(
    conv: &Conv2d,
    input: &FeatureMap,
    weight: &[[f32; CO]],
    bias: &[f32; CO],
    oy: usize,
    row: &mut [f32],
) {
    let (k, s, pad, c) = (conv.k, conv.stride, conv.pad as isize, conv.c_in);
    if c == 1 && s == 1 {
        return direct_row_single_channel::<CO>(conv, input, weight, bias, oy, row);
    }
    // Output columns whose k×k window lies inside the input horizontally run
    // four at a time: four independent accumulator chains share each weight
    // load (one chain would wait on FMA latency).
    let ow = row.len() / CO;
    let ox_lo = (pad as usize).div_ceil(s).min(ow);
    let ox_hi = if input.w + pad as usize >= k {
        ((input.w + pad as usize - k) / s + 1).clamp(ox_lo, ow)
    } else {
        ox_lo
    };
    let blocked_end = ox_lo + (ox_hi - ox_lo) / 4 * 4;
    for ox in (ox_lo..blocked_end).step_by(4) {
        let mut acc = [*bias; 4];
        let ix0 = ox * s - pad as usize;
        let kc = k * c;
        for ky in 0..k {
            let iy = (oy * s + ky) as isize - pad;
            if iy < 0 || iy >= input.h as isize {
                continue;
            }
            let base = (iy as usize * input.w + ix0) * c;
            let taps = &weight[ky * kc..(ky + 1) * kc];
            let v0 = &input.data[base..base + kc];
            let v1 = &input.data[base + s * c..base + s * c + kc];
            let v2 = &input.data[base + 2 * s * c..base + 2 * s * c + kc];
            let v3 = &input.data[base + 3 * s * c..base + 3 * s * c + kc];
            for j in 0..kc {
                let w = &taps[j];
                let (a0, a1, a2, a3) = (v0[j], v1[j], v2[j], v3[j]);
                for o in 0..CO {
                    acc[0][o] = a0.mul_add(w[o], acc[0][o]);
                    acc[1][o] = a1.mul_add(w[o], acc[1][o]);
                    acc[2][o] = a2.mul_add(w[o], acc[2][o]);
                    acc[3][o] = a3.mul_add(w[o], acc[3][o]);
                }
            }
        }
        for (p, a) in acc.iter_mut().enumerate() {
            if conv.relu {
                for v in a.iter_mut() {
                    *v = v.max(0.0);
                }
            }
            row[(ox + p) * CO..(ox + p + 1) * CO].copy_from_slice(a);
        }
    }
    for ox in (0..ox_lo).chain(blocked_end..ow) {
        let px = &mut row[ox * CO..(ox + 1) * CO];
        let mut acc = *bias;
        let ix0 = (ox * s) as isize - pad;
        let interior = ix0 >= 0 && ix0 + k as isize <= input.w as isize;
        for ky in 0..k {
            let iy = (oy * s + ky) as isize - pad;
            if iy < 0 || iy >= input.h as isize {
                continue;
            }
            let row_base = iy as usize * input.w;
            if interior {
                // The k taps of this kernel row are contiguous in HWC.
                let start = (row_base + ix0 as usize) * c;
                let vals = &input.data[start..start + k * c];
                let taps = &weight[ky * k * c..(ky + 1) * k * c];
                for (v, w) in vals.iter().zip(taps) {
                    for o in 0..CO {
                        acc[o] = v.mul_add(w[o], acc[o]);
                    }
                }
                continue;
            }
            for kx in 0..k {
                let ix = ix0 + kx as isize;
                if ix < 0 || ix >= input.w as isize {
                    continue;
                }
                let start = (row_base + ix as usize) * c;
                let vals = &input.data[start..start + c];
                let taps = &weight[(ky * k + kx) * c..(ky * k + kx) * c + c];
                for (v, w) in vals.iter().zip(taps) {
                    for o in 0..CO {
                        acc[o] = v.mul_add(w[o], acc[o]);
                    }
                }
            }
        }
        if conv.relu {
            for a in acc.iter_mut() {
                *a = a.max(0.0);
            }
        }
        px.copy_from_slice(&acc);
    }
}

/// Single input channel, stride 1: from zero-padded copies of the k input
/// rows, so that no tap needs a bounds test.
#[inline(always)]
fn direct_row_single_channel<const CO: usize>(
    conv: &Conv2d,
    input: &FeatureMap,
    weight: &[[f32; CO]],
    bias: &[f32; CO],
    oy: usize,
    row: &mut [f32],
) {
    let (k, pad) = (conv.k, conv.pad);
    let ow = row.len() / CO;
    let padded_w = ow + k - 1;
    let mut rows = vec![0.0f32; k * padded_w];
    for ky in 0..k {
        let iy = (oy + ky) as isize - pad as isize;
        if iy < 0 || iy >= input.h as isize {
            continue;
        }
        let src = &input.data[iy as usize * input.w..(iy as usize + 1) * input.w];
        let dst = &mut rows[ky * padded_w..(ky + 1) * padded_w];
        // Input column ix lands at ix + pad; columns beyond the input stay 0.
        let n = input.w.min(padded_w - pad);
        dst[pad..pad + n].copy_from_slice(&src[..n]);
    }
    // Channel-last accumulation, four pixels at a time (independent chains).
    let mut x = 0;
    while x + 4 <= ow {
        let mut acc = [*bias; 4];
        for ky in 0..k {
            let r = &rows[ky * padded_w + x..ky * padded_w + x + 3 + k];
            for kx in 0..k {
                let w = &weight[ky * k + kx];
                let (a0, a1, a2, a3) = (r[kx], r[kx + 1], r[kx + 2], r[kx + 3]);
                for o in 0..CO {
                    acc[0][o] = a0.mul_add(w[o], acc[0][o]);
                    acc[1][o] = a1.mul_add(w[o], acc[1][o]);
                    acc[2][o] = a2.mul_add(w[o], acc[2][o]);
                    acc[3][o] = a3.mul_add(w[o], acc[3][o]);
                }
            }
        }
        for (p, a) in acc.iter_mut().enumerate() {
            if conv.relu {
                for v in a.iter_mut() {
                    *v = v.max(0.0);
                }
            }
            row[(x + p) * CO..(x + p + 1) * CO].copy_from_slice(a);
        }
        x += 4;
    }
    for x in x..ow {
        let mut acc = *bias;
        for ky in 0..k {
            for kx in 0..k {
                let v = rows[ky * padded_w + x + kx];
                let w = &weight[ky * k + kx];
                for o in 0..CO {
                    acc[o] = v.mul_add(w[o], acc[o]);
                }
            }
        }
        if conv.relu {
            for v in acc.iter_mut() {
                *v = v.max(0.0);
            }
        }
        row[x * CO..(x + 1) * CO].copy_from_slice(&acc);
    }
}

/// A fully connected layer `y = x Wᵀ + b` with optional ReLU; weight stored
/// transposed (`in × out`, row-major).
#[derive(Debug, Clone)]
pub struct Linear {
    pub n_in: usize,
    pub n_out: usize,
    pub relu: bool,
    pub weight_t: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Linear {
    /// Builds from a PyTorch weight `[out, in]` and bias `[out]`.
    pub fn from_torch(
        weight: &[f32],
        bias: &[f32],
        n_out: usize,
        n_in: usize,
        relu: bool,
    ) -> Linear {
        let mut weight_t = vec![0.0f32; n_in * n_out];
        for o in 0..n_out {
            for i in 0..n_in {
                weight_t[i * n_out + o] = weight[o * n_in + i];
            }
        }
        Linear {
            n_in,
            n_out,
            relu,
            weight_t,
            bias: bias.to_vec(),
        }
    }

    pub fn fold_batch_norm(&mut self, running_mean: &[f32], running_var: &[f32]) {
        fold_bn(
            &mut self.weight_t,
            &mut self.bias,
            self.n_out,
            running_mean,
            running_var,
        );
    }

    /// `x` is `n × n_in` row-major; returns `n × n_out`.
    pub fn forward(&self, x: &[f32], n: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; n * self.n_out];
        let rows = 256;
        out.par_chunks_mut(rows * self.n_out)
            .zip(x.par_chunks(rows * self.n_in))
            .for_each(|(dst, src)| {
                let m = dst.len() / self.n_out;
                for row in dst.chunks_exact_mut(self.n_out) {
                    row.copy_from_slice(&self.bias);
                }
                sgemm_acc(m, self.n_out, self.n_in, src, &self.weight_t, dst);
                if self.relu {
                    for v in dst.iter_mut() {
                        *v = v.max(0.0);
                    }
                }
            });
        out
    }
}

/// Folds `(y − mean) / sqrt(var + eps)` into a `K × n_out` weight and bias.
fn fold_bn(weight: &mut [f32], bias: &mut [f32], n_out: usize, mean: &[f32], var: &[f32]) {
    let scale: Vec<f64> = var
        .iter()
        .map(|v| 1.0 / (*v as f64 + NORM_EPS).sqrt())
        .collect();
    for row in weight.chunks_exact_mut(n_out) {
        for (w, s) in row.iter_mut().zip(&scale) {
            *w = (*w as f64 * s) as f32;
        }
    }
    for ((b, m), s) in bias.iter_mut().zip(mean).zip(&scale) {
        *b = ((*b as f64 - *m as f64) * s) as f32;
    }
}

/// `dst (m × n) += lhs (m × k) · rhs (k × n)`, all row-major, single-threaded
/// (callers parallelise over tiles).
pub fn sgemm_acc(m: usize, n: usize, k: usize, lhs: &[f32], rhs: &[f32], dst: &mut [f32]) {
    assert!(lhs.len() >= m * k && rhs.len() >= k * n && dst.len() >= m * n);
    // SAFETY: the asserts above bound every index the strides below reach.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            true,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `dst (m × n) = lhs (m × k) · rhs (k × n)`, row-major, using `threads` rayon
/// threads inside the gemm crate (for measuring the machine's sgemm rate).
pub fn sgemm_parallel(
    m: usize,
    n: usize,
    k: usize,
    lhs: &[f32],
    rhs: &[f32],
    dst: &mut [f32],
    threads: usize,
) {
    assert!(lhs.len() >= m * k && rhs.len() >= k * n && dst.len() >= m * n);
    let par = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the asserts above bound every index the strides below reach.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// `torch.nn.InstanceNorm2d(1)` on a single-channel image (biased variance,
/// eps 1e-5, no affine), accumulated in f64.
pub fn instance_norm(data: &[f32]) -> Vec<f32> {
    let n = data.len().max(1) as f64;
    let chunk = 1 << 16;
    // Per-chunk partial sums collected in order and added sequentially, so
    // the result does not depend on how rayon splits the work.
    let ordered_sum = |parts: Vec<f64>| parts.iter().sum::<f64>();
    let mean = ordered_sum(
        data.par_chunks(chunk)
            .map(|c| c.iter().map(|v| *v as f64).sum::<f64>())
            .collect(),
    ) / n;
    let var = ordered_sum(
        data.par_chunks(chunk)
            .map(|c| {
                c.iter()
                    .map(|v| {
                        let d = *v as f64 - mean;
                        d * d
                    })
                    .sum::<f64>()
            })
            .collect(),
    ) / n;
    let inv = 1.0 / (var + NORM_EPS).sqrt();
    let (mean, inv) = (mean as f32, inv as f32);
    let mut out = vec![0.0f32; data.len()];
    out.par_chunks_mut(chunk)
        .zip(data.par_chunks(chunk))
        .for_each(|(o, d)| {
            for (o, v) in o.iter_mut().zip(d) {
                *o = (v - mean) * inv;
            }
        });
    out
}

/// `nn.AvgPool2d(f, stride=f)` on a single-channel `h × w` image (floor mode).
pub fn avg_pool_1ch(data: &[f32], h: usize, w: usize, f: usize) -> FeatureMap {
    let (oh, ow) = (h / f, w / f);
    let mut out = FeatureMap::zeros(oh, ow, 1);
    let inv = 1.0 / (f * f) as f32;
    out.data
        .par_chunks_mut(ow.max(1))
        .enumerate()
        .for_each(|(oy, row)| {
            for (ox, o) in row.iter_mut().enumerate() {
                let mut s = 0.0f32;
                for dy in 0..f {
                    let r = &data[(oy * f + dy) * w + ox * f..(oy * f + dy) * w + ox * f + f];
                    s += r.iter().sum::<f32>();
                }
                *o = s * inv;
            }
        });
    out
}

/// Source taps of PyTorch's `align_corners=False` bilinear resampling along one
/// axis: `(i0, i1, weight of i1)` for every output index.
pub fn bilinear_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32)> {
    let scale = n_in as f32 / n_out as f32;
    (0..n_out)
        .map(|d| {
            let src = ((d as f32 + 0.5) * scale - 0.5).max(0.0);
            let i0 = (src as usize).min(n_in - 1);
            let i1 = if i0 < n_in - 1 { i0 + 1 } else { i0 };
            (i0, i1, src - i0 as f32)
        })
        .collect()
}

/// `dst += bilinear_resize(src, dst.h, dst.w)` (align_corners=False), channels
/// must agree.
pub fn add_bilinear_upsampled(dst: &mut FeatureMap, src: &FeatureMap) {
    debug_assert_eq!(dst.c, src.c);
    let c = dst.c;
    let ty = bilinear_taps(src.h, dst.h);
    let tx = bilinear_taps(src.w, dst.w);
    let w = dst.w;
    dst.data
        .par_chunks_mut(w * c)
        .enumerate()
        .for_each(|(y, row)| {
            let (y0, y1, ly) = ty[y];
            let hy = 1.0 - ly;
            for (x, px) in row.chunks_exact_mut(c).enumerate() {
                let (x0, x1, lx) = tx[x];
                let hx = 1.0 - lx;
                let a = &src.data[(y0 * src.w + x0) * c..][..c];
                let b = &src.data[(y0 * src.w + x1) * c..][..c];
                let d = &src.data[(y1 * src.w + x0) * c..][..c];
                let e = &src.data[(y1 * src.w + x1) * c..][..c];
                for ch in 0..c {
                    px[ch] += hy * (hx * a[ch] + lx * b[ch]) + ly * (hx * d[ch] + lx * e[ch]);
                }
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct convolution, straight from the definition, on torch-layout weights.
    fn conv_reference(
        input: &FeatureMap,
        weight: &[f32],
        bias: &[f32],
        c_out: usize,
        k: usize,
        stride: usize,
        pad: usize,
    ) -> FeatureMap {
        let c_in = input.c;
        let oh = (input.h + 2 * pad - k) / stride + 1;
        let ow = (input.w + 2 * pad - k) / stride + 1;
        let mut out = FeatureMap::zeros(oh, ow, c_out);
        for oy in 0..oh {
            for ox in 0..ow {
                for co in 0..c_out {
                    let mut s = bias[co] as f64;
                    for ci in 0..c_in {
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (oy * stride + ky) as isize - pad as isize;
                                let ix = (ox * stride + kx) as isize - pad as isize;
                                if iy < 0
                                    || ix < 0
                                    || iy >= input.h as isize
                                    || ix >= input.w as isize
                                {
                                    continue;
                                }
                                let v =
                                    input.data[(iy as usize * input.w + ix as usize) * c_in + ci];
                                s += v as f64 * weight[((co * c_in + ci) * k + ky) * k + kx] as f64;
                            }
                        }
                    }
                    out.data[(oy * ow + ox) * c_out + co] = s as f32;
                }
            }
        }
        out
    }

    #[test]
    fn conv_matches_direct_definition_over_shapes() {
        let mut rng = crate::util::rng::Rng::new(7);
        for &(h, w, c_in, c_out, k, stride, pad) in &[
            (9, 7, 1, 4, 3, 1, 1),
            (16, 12, 8, 24, 3, 2, 1),
            (10, 10, 5, 3, 1, 1, 0),
            (16, 16, 1, 6, 8, 8, 0),
            (70, 65, 24, 64, 3, 2, 1),
            (33, 31, 4, 8, 3, 2, 1),
            (12, 12, 1, 24, 1, 1, 0),
            (20, 18, 16, 8, 3, 1, 1),
        ] {
            let input = FeatureMap {
                h,
                w,
                c: c_in,
                data: (0..h * w * c_in).map(|_| rng.normal() as f32).collect(),
            };
            let weight: Vec<f32> = (0..c_out * c_in * k * k)
                .map(|_| rng.normal() as f32)
                .collect();
            let bias: Vec<f32> = (0..c_out).map(|_| rng.normal() as f32).collect();
            let conv = Conv2d::from_torch(&weight, Some(&bias), c_out, c_in, k, stride, pad, false);
            let got = conv.forward(&input);
            let want = conv_reference(&input, &weight, &bias, c_out, k, stride, pad);
            assert_eq!((got.h, got.w, got.c), (want.h, want.w, want.c));
            let tol = 1e-4 * (k * k * c_in) as f32;
            for (g, e) in got.data.iter().zip(&want.data) {
                assert!(
                    (g - e).abs() <= tol,
                    "{g} vs {e} for k={k} s={stride} c_in={c_in}"
                );
            }
        }
    }

    #[test]
    fn folded_batch_norm_equals_conv_then_norm() {
        let mut rng = crate::util::rng::Rng::new(11);
        let (c_in, c_out) = (3, 5);
        let input = FeatureMap {
            h: 6,
            w: 5,
            c: c_in,
            data: (0..6 * 5 * c_in).map(|_| rng.normal() as f32).collect(),
        };
        let weight: Vec<f32> = (0..c_out * c_in * 9).map(|_| rng.normal() as f32).collect();
        let mean: Vec<f32> = (0..c_out).map(|_| rng.normal() as f32).collect();
        let var: Vec<f32> = (0..c_out).map(|_| 0.1 + rng.uniform() as f32).collect();
        let plain = Conv2d::from_torch(&weight, None, c_out, c_in, 3, 1, 1, false).forward(&input);
        let mut folded = Conv2d::from_torch(&weight, None, c_out, c_in, 3, 1, 1, true);
        folded.fold_batch_norm(&mean, &var);
        let got = folded.forward(&input);
        for (i, (g, p)) in got.data.iter().zip(&plain.data).enumerate() {
            let co = i % c_out;
            let want = ((p - mean[co]) as f64 / (var[co] as f64 + NORM_EPS).sqrt()).max(0.0) as f32;
            assert!((g - want).abs() < 1e-4, "{g} vs {want}");
        }
    }

    #[test]
    fn bilinear_taps_follow_half_pixel_rule() {
        // 2 -> 4: sources -0.25 (clamped 0), 0.25, 0.75, 1.25 (i1 clamped).
        let t = bilinear_taps(2, 4);
        assert_eq!((t[0].0, t[0].1), (0, 1));
        assert!((t[0].2 - 0.0).abs() < 1e-7);
        assert!((t[1].2 - 0.25).abs() < 1e-7);
        assert!((t[2].2 - 0.75).abs() < 1e-7);
        assert_eq!((t[3].0, t[3].1), (1, 1));
    }
}
