//! Coarse dual-softmax + mutual-nearest-neighbour matching on the GPU.
//!
//! Same definition as `matcher::coarse` (read its module docs): `S = <a, b> / τ` on
//! optionally L2-normalised descriptors, `ln P = 2S − lse_row − lse_col`, mutual argmax
//! of `P`, kept when `P ≥ θc`, lowest index on ties, sorted by `idx_a`.
//!
//! Decided:
//! - Preparation (checks, normalisation in f64, the `1/τ` scale folded into A) is done
//!   on the CPU exactly as the CPU path does it.
//! - Four streamed GPU passes (`coarse.wgsl`): row log-sum-exp (A against B), column
//!   log-sum-exp (B against A), row argmax of `S − lse_col/2`, column argmax of
//!   `S − lse_row/2`. Workgroup `(x, y)` keeps 64 rows in registers and streams chunk
//!   `y` ([`COLUMN_CHUNK`] rows) of the other set through 64-row workgroup-memory
//!   tiles, giving per-chunk partials (online maximum and sum in f32, or the chunk's
//!   winner) that the CPU merges (f64 log-sum-exp; argmax in chunk order, so the
//!   lowest index wins ties). GPU memory is O((N + M)·d + N·M/256); the N×M matrix is
//!   never stored.
//! - Columns in chunks, never all M in one invocation: on Mesa lavapipe an unchunked
//!   walk returned wrong row sums once M passed about 1,000 (see
//!   docs/decisions/145-gpu-coarse-column-chunks.md).
//! - The mutual check and `P` (f64 dot product, the merged f64 normalisers) run on the
//!   CPU.
//!
//! Assumed: 64-d descriptors (XFeat's); other dimensions are refused.
use super::context::{dispatch, GpuContext, WORKGROUP};
use super::GpuError;
use crate::matcher::coarse::{
    self, CoarseError, CoarseMatch, CoarseOptions, DescriptorSet, LogNormalizers,
    MAX_ABS_SIMILARITY,
};
use crate::matcher::network::DESC_DIM;

/// The CPU path's checks, normalisation and scaling, for 64-d descriptors.
fn prepare(
    set: DescriptorSet,
    desc: &[f32],
    normalize: bool,
    scale: f32,
) -> Result<(Vec<f32>, f64), CoarseError> {
    let (prepared, max_norm) = coarse::prepare(set, desc, DESC_DIM, normalize, scale)?;
    Ok((prepared.data, max_norm))
}

struct Prepared {
    a: Vec<f32>,
    b: Vec<f32>,
    n: usize,
    m: usize,
}

fn prepare_pair(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<Prepared, GpuError> {
    options.check()?;
    if dim != DESC_DIM {
        return Err(GpuError::Dimension(dim));
    }
    let inv_tau = 1.0 / options.temperature;
    let (a, norm_a) = prepare(DescriptorSet::A, desc_a, options.normalize, inv_tau)?;
    let (b, norm_b) = prepare(DescriptorSet::B, desc_b, options.normalize, 1.0)?;
    let bound = norm_a * norm_b;
    if !(bound <= f64::from(MAX_ABS_SIMILARITY)) {
        return Err(CoarseError::SimilarityOverflow { bound }.into());
    }
    let (n, m) = (a.len() / DESC_DIM, b.len() / DESC_DIM);
    Ok(Prepared { a, b, n, m })
}

/// Columns (rows of Y) per workgroup in the y direction of the grid.
pub const COLUMN_CHUNK: usize = 256;

struct Uploaded {
    a: wgpu::Buffer,
    b: wgpu::Buffer,
}

fn upload(ctx: &GpuContext, p: &Prepared) -> Result<Uploaded, GpuError> {
    ctx.check_size("descriptor set A", (p.a.len() * 4) as u64)?;
    ctx.check_size("descriptor set B", (p.b.len() * 4) as u64)?;
    Ok(Uploaded {
        a: ctx.upload_f32("coarse A", &p.a),
        b: ctx.upload_f32("coarse B", &p.b),
    })
}

/// The `(x, y)` grid: 64 rows per workgroup along x, one column chunk along y.
fn grid_for(ctx: &GpuContext, n: usize, m: usize) -> Result<((u32, u32), usize), GpuError> {
    let gx = n.div_ceil(WORKGROUP as usize).max(1);
    let chunks = m.div_ceil(COLUMN_CHUNK).max(1);
    if gx > 65_535 || chunks > 65_535 {
        return Err(GpuError::TooLarge {
            what: "the coarse grid",
            bytes: (n * m * 4) as u64,
            limit: 0,
        });
    }
    ctx.check_size("the coarse partial results", (chunks * n * 4) as u64)?;
    Ok(((gx as u32, chunks as u32), chunks))
}

/// `ln Σ_j exp S(i, j)` for every row of X: per-chunk (max, sum) on the GPU, merged
/// here in f64.
fn lse_pass(
    ctx: &GpuContext,
    xs: &wgpu::Buffer,
    n: usize,
    ys: &wgpu::Buffer,
    m: usize,
) -> Result<Vec<f64>, GpuError> {
    let (groups, chunks) = grid_for(ctx, n, m)?;
    let out_max = ctx.storage("lse max", chunks * n);
    let out_sum = ctx.storage("lse sum", chunks * n);
    let params = ctx.uniform(&[n as u32, m as u32, COLUMN_CHUNK as u32]);
    let pl = &ctx.pipelines.lse;
    let bind = ctx.bind(
        pl,
        &[(0, &params), (1, xs), (2, ys), (4, &out_max), (6, &out_sum)],
    );
    let mut enc = ctx.encoder();
    dispatch(&mut enc, pl, &bind, groups);
    let maxes = ctx.read_back::<f32>(enc, &out_max, chunks * n)?;
    let sums = ctx.read_back::<f32>(ctx.encoder(), &out_sum, chunks * n)?;
    Ok((0..n)
        .map(|i| {
            let top = (0..chunks)
                .map(|c| f64::from(maxes[c * n + i]))
                .fold(f64::NEG_INFINITY, f64::max);
            let total: f64 = (0..chunks)
                .map(|c| f64::from(sums[c * n + i]) * (f64::from(maxes[c * n + i]) - top).exp())
                .sum();
            top + total.ln()
        })
        .collect())
}

/// `argmax_j (S(i, j) − half_y[j])` for every row of X (lowest `j` on ties): per-chunk
/// winners on the GPU, merged here in chunk order.
fn argmax_pass(
    ctx: &GpuContext,
    xs: &wgpu::Buffer,
    n: usize,
    ys: &wgpu::Buffer,
    m: usize,
    half_y: &[f32],
) -> Result<Vec<u32>, GpuError> {
    let (groups, chunks) = grid_for(ctx, n, m)?;
    let out_val = ctx.storage("argmax value", chunks * n);
    let out_idx = ctx.storage("argmax index", chunks * n);
    let halves = ctx.upload_f32("half lse", half_y);
    let params = ctx.uniform(&[n as u32, m as u32, COLUMN_CHUNK as u32]);
    let pl = &ctx.pipelines.argmax;
    let bind = ctx.bind(
        pl,
        &[
            (0, &params),
            (1, xs),
            (2, ys),
            (3, &halves),
            (4, &out_val),
            (5, &out_idx),
        ],
    );
    let mut enc = ctx.encoder();
    dispatch(&mut enc, pl, &bind, groups);
    let vals = ctx.read_back::<f32>(enc, &out_val, chunks * n)?;
    let idx = ctx.read_back::<u32>(ctx.encoder(), &out_idx, chunks * n)?;
    Ok((0..n)
        .map(|i| {
            let mut best = (f32::NEG_INFINITY, 0u32);
            for c in 0..chunks {
                if vals[c * n + i] > best.0 {
                    best = (vals[c * n + i], idx[c * n + i]);
                }
            }
            best.1
        })
        .collect())
}

/// Row and column log-sum-exp of `S` computed on the GPU (f32, widened).
pub fn log_normalizers(
    ctx: &GpuContext,
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<LogNormalizers, GpuError> {
    let p = prepare_pair(desc_a, desc_b, dim, options)?;
    let up = upload(ctx, &p)?;
    let lse_row = lse_pass(ctx, &up.a, p.n, &up.b, p.m)?;
    let lse_col = lse_pass(ctx, &up.b, p.m, &up.a, p.n)?;
    Ok(LogNormalizers { lse_row, lse_col })
}

/// The coarse matches of `desc_a` (N × `dim`) against `desc_b` (M × `dim`), as
/// `matcher::coarse::match_coarse` defines them.
pub fn match_coarse(
    ctx: &GpuContext,
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<Vec<CoarseMatch>, GpuError> {
    let p = prepare_pair(desc_a, desc_b, dim, options)?;
    if p.n == 0 || p.m == 0 {
        return Ok(Vec::new());
    }
    let up = upload(ctx, &p)?;
    let lse_row = lse_pass(ctx, &up.a, p.n, &up.b, p.m)?;
    let lse_col = lse_pass(ctx, &up.b, p.m, &up.a, p.n)?;
    let half_row: Vec<f32> = lse_row.iter().map(|v| (0.5 * v) as f32).collect();
    let half_col: Vec<f32> = lse_col.iter().map(|v| (0.5 * v) as f32).collect();
    let row_best = argmax_pass(ctx, &up.a, p.n, &up.b, p.m, &half_col)?;
    let col_best = argmax_pass(ctx, &up.b, p.m, &up.a, p.n, &half_row)?;
    let mut matches = Vec::new();
    for (i, &j) in row_best.iter().enumerate() {
        let j = j as usize;
        if j >= p.m || col_best[j] as usize != i {
            continue;
        }
        let s: f64 = p.a[i * DESC_DIM..(i + 1) * DESC_DIM]
            .iter()
            .zip(&p.b[j * DESC_DIM..(j + 1) * DESC_DIM])
            .map(|(&x, &y)| f64::from(x) * f64::from(y))
            .sum();
        let log_p = 2.0 * s - lse_row[i] - lse_col[j];
        let prob = log_p.exp().min(1.0);
        if prob >= f64::from(options.threshold) {
            matches.push(CoarseMatch {
                idx_a: i as u32,
                idx_b: j as u32,
                confidence: prob as f32,
            });
        }
    }
    Ok(matches)
}
