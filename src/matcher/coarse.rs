//! Detector-free coarse matching: every 1/8 cell of image A against every cell of
//! image B (paper §3.1, eqs. 1–3).
//!
//! # What is computed
//! With descriptors `a_i` (N rows) and `b_j` (M rows), optionally L2-normalised,
//! `S(i, j) = <a_i, b_j> / τ`, the dual-softmax confidence
//! `P(i, j) = softmax_row(S)(i, j) · softmax_col(S)(i, j)`, i.e.
//! `ln P(i, j) = 2 S(i, j) − lse_row(i) − lse_col(j)` with `lse_row(i) = ln Σ_j e^{S(i, j)}`
//! and `lse_col(j) = ln Σ_i e^{S(i, j)}`. A pair `(i, j)` is kept when `j` is the argmax of
//! `P` in row `i`, `i` is the argmax of `P` in column `j` (mutual nearest neighbours) and
//! `P(i, j) ≥ θc`. Ties are broken by the lowest index, so the output is a deterministic
//! function of the inputs (independent of the thread count) and sorted by `idx_a`.
//! Mutual nearest neighbours make the result one-to-one.
//!
//! # How (never materialising N×M)
//! At 1440 px a pair has N = M ≈ 21,600 cells: the full matrix would be 1.9 GB. The
//! matcher streams over `TILE_ROWS × TILE_COLS` tiles of `S`, each computed by the `gemm`
//! crate (single-threaded per tile; rayon runs blocks of row tiles in parallel):
//! - pass 1 computes every row's and every column's log-sum-exp with an online max:
//!   per tile, `e^{S − T}` once per element against the tile's maximum `T`, summed along
//!   rows and columns in f32 (a row or column whose own maximum is more than 60 below
//!   `T` is re-summed against its own maximum, so no term leaves f32's normal range),
//!   merged into f64 running values; column statistics are reduced per row block and
//!   merged in block order;
//! - pass 1 also keeps, per row and per column, the `K = ⌊1/θc⌋ + 1` largest
//!   similarities ([`candidates_per_line`]). That is enough to decide every match: a
//!   kept pair has `P ≥ θc`, so its row softmax is at least θc, and at most `⌊1/θc⌋`
//!   entries of a row (the largest `S`: the softmax is monotone in `S`) can reach that;
//!   any rival with `P ≥ θc` is among them too, and one outside has `P < θc`. So each
//!   row's best among its candidates is the row's argmax whenever a match can come
//!   from the row; the same for columns. They are compared as pass 2 compares, so the
//!   output is pass 2's bit for bit. One gemm pass instead of two;
//! - only when θc is so small that `K` would exceed [`MAX_CANDIDATES`], a pass 2
//!   recomputes the tiles and finds per row `argmax_j (S − lse_col/2)` and per column
//!   `argmax_i (S − lse_row/2)` (both equal to the argmax of `ln P`);
//! - the mutual pairs get `P` from an f64 dot product and the f64 normalisers.
//!
//! Memory is O((N + M)·d + blocks·M + threads·tile): the row blocks are capped at
//! [`MAX_ROW_BLOCKS`], so nothing grows with N×M. The exponential is a branch-free
//! Cody–Waite + degree-6 polynomial (relative error ≤ 2.5e-7 on [−87, 0], checked in
//! the tests against `f64::exp`; it moves `ln P` by under 1e-6), vectorised by the
//! compiler inside kernels compiled for AVX-512 / AVX2+FMA and chosen at run time (a
//! portable build otherwise). The final `P`'s error is dominated by the f32 similarities
//! (relative ≈ 1e-6·|S|, measured against an f64 reference in the tests).
//!
//! # Cost
//! Close to the `gemm` crate's own rate on the same tiles, in memory that does not grow
//! with N×M; see docs/decisions/141-coarse-streamed-cost.md.
//!
//! # Normalisation and temperature (decided, with the reason)
//! The default is L2-normalised descriptors with τ = 0.02 and the paper's θc = 0.2: the
//! paper's τ = 0.1 belongs to its own network and keeps nothing with XFeat's descriptors,
//! and τ = 0.02 keeps more consistent matches than raw τ = 5 (how XFeat was trained);
//! see docs/decisions/140-coarse-normalised-temperature.md.
//! [`CoarseOptions::raw_as_trained`] gives raw τ = 5. All three are options.
//!
//! # Assumed
//! Descriptors are contiguous f32, row-major, one row per cell, cell (r, c) of a grid
//! `w8` cells wide at index `r·w8 + c`. The matcher does not know the grid; indices
//! out are row indices into the inputs.
use rayon::prelude::*;
use thiserror::Error;

/// Rows of A per tile (the gemm `m`).
pub const TILE_ROWS: usize = 256;
/// Columns (rows of B) per tile (the gemm `n`).
pub const TILE_COLS: usize = 512;
/// Upper bound on the number of row blocks (each holds O(M) column statistics).
pub const MAX_ROW_BLOCKS: usize = 32;
/// Largest |S| accepted, so that `2S` and the exponentials stay finite in f32.
pub const MAX_ABS_SIMILARITY: f32 = 1.0e30;
/// Most candidates per row and column the one-pass matcher keeps (θc ≥ 1/16); a smaller
/// θc takes the second pass instead, whose cost does not grow with it.
pub const MAX_CANDIDATES: usize = 16;

/// Candidates per row and per column that decide every match at threshold θc:
/// `⌊1/θc⌋ + 1` (at most `⌊1/θc⌋` entries of a softmax reach θc; one more against
/// rounding at the boundary). `None` when that exceeds [`MAX_CANDIDATES`] (or θc = 0).
pub fn candidates_per_line(threshold: f32) -> Option<usize> {
    if !(threshold > 0.0) {
        return None;
    }
    let k = (1.0 / f64::from(threshold)).floor() + 1.0;
    (k <= MAX_CANDIDATES as f64).then_some(k as usize)
}

/// Options of the coarse matcher.
#[derive(Clone, Debug, PartialEq)]
pub struct CoarseOptions {
    /// τ in `S = <a, b> / τ` (eq. 1). Default 0.02 on L2-normalised descriptors
    /// (the paper's 0.1 keeps nothing with XFeat; see
    /// docs/decisions/140-coarse-normalised-temperature.md).
    pub temperature: f32,
    /// θc: keep mutual pairs with `P ≥ θc` (eq. 3). Default 0.2 (paper).
    pub threshold: f32,
    /// L2-normalise every descriptor before the product. Default true.
    /// A zero descriptor stays zero.
    pub normalize: bool,
}

impl Default for CoarseOptions {
    /// L2-normalised descriptors, τ = 0.02, θc = 0.2.
    fn default() -> Self {
        Self {
            temperature: 0.02,
            threshold: 0.2,
            normalize: true,
        }
    }
}

impl CoarseOptions {
    /// Raw descriptors with τ = 5, as XFeat's dual-softmax loss was trained; θc = 0.2.
    pub fn raw_as_trained() -> Self {
        Self {
            temperature: 5.0,
            threshold: 0.2,
            normalize: false,
        }
    }

    /// Checks the option values.
    pub fn check(&self) -> Result<(), CoarseError> {
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return Err(CoarseError::BadTemperature(self.temperature));
        }
        if !(self.threshold >= 0.0 && self.threshold <= 1.0) {
            return Err(CoarseError::BadThreshold(self.threshold));
        }
        Ok(())
    }
}

/// One coarse match: row `idx_a` of A with row `idx_b` of B, confidence `P_c`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoarseMatch {
    pub idx_a: u32,
    pub idx_b: u32,
    /// Dual-softmax confidence in (0, 1].
    pub confidence: f32,
}

/// Row and column log-sum-exp of `S` (natural log), the dual softmax's normalisers.
#[derive(Clone, Debug)]
pub struct LogNormalizers {
    /// `lse_row[i] = ln Σ_j exp S(i, j)`, one per row of A.
    pub lse_row: Vec<f64>,
    /// `lse_col[j] = ln Σ_i exp S(i, j)`, one per row of B.
    pub lse_col: Vec<f64>,
}

/// Which descriptor set an error is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DescriptorSet {
    A,
    B,
}

impl std::fmt::Display for DescriptorSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            DescriptorSet::A => "A",
            DescriptorSet::B => "B",
        })
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum CoarseError {
    #[error("descriptor dimension must be positive")]
    ZeroDimension,
    #[error("descriptor set {set} holds {len} values, not a multiple of the dimension {dim}")]
    RaggedDescriptors {
        set: DescriptorSet,
        len: usize,
        dim: usize,
    },
    #[error("descriptor set {set}, row {row}: non-finite value")]
    NonFinite { set: DescriptorSet, row: usize },
    #[error("descriptor set {set} has {rows} rows; at most {max} are supported", max = u32::MAX)]
    TooManyRows { set: DescriptorSet, rows: usize },
    #[error("temperature must be finite and positive, got {0}")]
    BadTemperature(f32),
    #[error("threshold must lie in [0, 1], got {0}")]
    BadThreshold(f32),
    #[error(
        "similarities up to {bound:e} would overflow (limit {limit:e}): \
         normalise the descriptors or raise the temperature",
        limit = MAX_ABS_SIMILARITY
    )]
    SimilarityOverflow { bound: f64 },
}

/// Descriptors checked, optionally normalised and scaled, ready for the products.
pub(crate) struct Prepared {
    pub(crate) data: Vec<f32>,
    rows: usize,
}

/// Checks, optionally normalises and scales one descriptor set; also returns the
/// largest row norm after scaling (for the similarity bound). Shared with the GPU path.
pub(crate) fn prepare(
    set: DescriptorSet,
    desc: &[f32],
    dim: usize,
    normalize: bool,
    scale: f32,
) -> Result<(Prepared, f64), CoarseError> {
    if desc.len() % dim != 0 {
        return Err(CoarseError::RaggedDescriptors {
            set,
            len: desc.len(),
            dim,
        });
    }
    let rows = desc.len() / dim;
    if rows > u32::MAX as usize {
        return Err(CoarseError::TooManyRows { set, rows });
    }
    let mut data = desc.to_vec();
    let mut max_norm = 0.0f64;
    for (row, chunk) in data.chunks_exact_mut(dim).enumerate() {
        if chunk.iter().any(|v| !v.is_finite()) {
            return Err(CoarseError::NonFinite { set, row });
        }
        let norm = chunk
            .iter()
            .map(|&v| f64::from(v) * f64::from(v))
            .sum::<f64>()
            .sqrt();
        let factor = if normalize && norm > 0.0 {
            f64::from(scale) / norm
        } else {
            f64::from(scale)
        };
        for v in chunk.iter_mut() {
            *v = (f64::from(*v) * factor) as f32;
        }
        let out_norm = if normalize && norm > 0.0 {
            f64::from(scale)
        } else {
            norm * f64::from(scale)
        };
        max_norm = max_norm.max(out_norm);
    }
    Ok((Prepared { data, rows }, max_norm))
}

fn prepare_pair(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<(Prepared, Prepared), CoarseError> {
    options.check()?;
    if dim == 0 {
        return Err(CoarseError::ZeroDimension);
    }
    // 1/τ is folded into A.
    let inv_tau = 1.0 / options.temperature;
    let (a, norm_a) = prepare(DescriptorSet::A, desc_a, dim, options.normalize, inv_tau)?;
    let (b, norm_b) = prepare(DescriptorSet::B, desc_b, dim, options.normalize, 1.0)?;
    let bound = norm_a * norm_b;
    if !(bound <= f64::from(MAX_ABS_SIMILARITY)) {
        return Err(CoarseError::SimilarityOverflow { bound });
    }
    Ok((a, b))
}

/// The dual softmax's row and column normalisers of `S` (pass 1 alone).
///
/// `desc_a` is N×`dim`, `desc_b` M×`dim`, both row-major.
pub fn log_normalizers(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<LogNormalizers, CoarseError> {
    let (a, b) = prepare_pair(desc_a, desc_b, dim, options)?;
    Ok(pass_normalizers(&a, &b, dim, 0).0)
}

/// Coarse mutual-nearest-neighbour matches of the dual softmax (eqs. 1–3).
///
/// `desc_a` is N×`dim`, `desc_b` M×`dim`, both row-major f32. Returns the matches sorted
/// by `idx_a`; empty when either set is empty. Runs on the current rayon pool.
pub fn match_coarse(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<Vec<CoarseMatch>, CoarseError> {
    match_with(
        desc_a,
        desc_b,
        dim,
        options,
        candidates_per_line(options.threshold),
    )
}

/// [`match_coarse`] always with the second pass (the matcher before the candidates),
/// for tests and the benchmark to compare against.
pub fn match_coarse_two_pass(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
) -> Result<Vec<CoarseMatch>, CoarseError> {
    match_with(desc_a, desc_b, dim, options, None)
}

/// The matcher with `k` candidates per line in one pass, or the second pass (`None`).
fn match_with(
    desc_a: &[f32],
    desc_b: &[f32],
    dim: usize,
    options: &CoarseOptions,
    k: Option<usize>,
) -> Result<Vec<CoarseMatch>, CoarseError> {
    let (a, b) = prepare_pair(desc_a, desc_b, dim, options)?;
    if a.rows == 0 || b.rows == 0 {
        return Ok(Vec::new());
    }
    let (norms, row_best, col_best) = match k {
        Some(k) => {
            let (norms, candidates) = pass_normalizers(&a, &b, dim, k);
            let candidates = candidates.expect("k > 0 keeps candidates");
            let (row_best, col_best) = best_of_candidates(&norms, &candidates);
            (norms, row_best, col_best)
        }
        None => two_pass_argmax(&a, &b, dim),
    };
    Ok(mutual_matches(
        &a, &b, dim, &norms, &row_best, &col_best, options,
    ))
}

fn two_pass_argmax(a: &Prepared, b: &Prepared, dim: usize) -> (LogNormalizers, Vec<u32>, Vec<u32>) {
    let (norms, _) = pass_normalizers(a, b, dim, 0);
    let (row_best, col_best) = pass_argmax(a, b, dim, &norms);
    (norms, row_best, col_best)
}

/// Half of every row's and every column's log-sum-exp in f32: what both ways of finding
/// the argmax subtract, one rounding for both so that they agree bit for bit.
fn half_normalizers(norms: &LogNormalizers) -> (Vec<f32>, Vec<f32>) {
    let half = |v: &[f64]| v.iter().map(|&x| (0.5 * x) as f32).collect();
    (half(&norms.lse_row), half(&norms.lse_col))
}

/// `S(i, j)` in f64 from the prepared (scaled) descriptors.
fn similarity_f64(a: &Prepared, b: &Prepared, dim: usize, i: usize, j: usize) -> f64 {
    a.data[i * dim..(i + 1) * dim]
        .iter()
        .zip(&b.data[j * dim..(j + 1) * dim])
        .map(|(&x, &y)| f64::from(x) * f64::from(y))
        .sum()
}

/// Per row the candidate column of the largest `ln P`, per column the candidate row;
/// `u32::MAX` for a line without candidates. Compared as pass 2 compares (the tile's
/// f32 `S` less half the other side's f32 normaliser, the lowest index on ties), so
/// both paths choose the same matches bit for bit.
fn best_of_candidates(norms: &LogNormalizers, candidates: &Candidates) -> (Vec<u32>, Vec<u32>) {
    let k = candidates.k;
    let (half_row, half_col) = half_normalizers(norms);
    let best = |vals: &[f32], idxs: &[u32], half: &[f32]| {
        let mut best = (f32::NEG_INFINITY, u32::MAX);
        for (&v, &idx) in vals.iter().zip(idxs).filter(|(_, &idx)| idx != u32::MAX) {
            let x = v - half[idx as usize];
            if x > best.0 || (x == best.0 && idx < best.1) {
                best = (x, idx);
            }
        }
        best.1
    };
    let lines = |vals: &[f32], idxs: &[u32], half: &[f32]| -> Vec<u32> {
        vals.par_chunks(k)
            .zip(idxs.par_chunks(k))
            .map(|(v, i)| best(v, i, half))
            .collect()
    };
    (
        lines(&candidates.row_val, &candidates.row_idx, &half_col),
        lines(&candidates.col_val, &candidates.col_idx, &half_row),
    )
}

/// The mutual pairs of the row and column bests with `P ≥ θc`, sorted by row.
fn mutual_matches(
    a: &Prepared,
    b: &Prepared,
    dim: usize,
    norms: &LogNormalizers,
    row_best: &[u32],
    col_best: &[u32],
    options: &CoarseOptions,
) -> Vec<CoarseMatch> {
    let mut matches = Vec::new();
    for (i, &j) in row_best.iter().enumerate() {
        if j == u32::MAX {
            continue;
        }
        let j = j as usize;
        if col_best[j] as usize != i {
            continue;
        }
        let s = similarity_f64(a, b, dim, i, j);
        let log_p = 2.0 * s - norms.lse_row[i] - norms.lse_col[j];
        // P ≤ 1 in exact arithmetic; rounding may put it a few ulps above.
        let p = log_p.exp().min(1.0);
        if p >= f64::from(options.threshold) {
            matches.push(CoarseMatch {
                idx_a: i as u32,
                idx_b: j as u32,
                confidence: p as f32,
            });
        }
    }
    matches
}

/// The `k` largest similarities of every row and every column (values descending, the
/// lower index first among equals; unfilled slots `−∞` / `u32::MAX`), flat `lines × k`.
struct Candidates {
    k: usize,
    row_val: Vec<f32>,
    row_idx: Vec<u32>,
    col_val: Vec<f32>,
    col_idx: Vec<u32>,
}

/// Inserts `(v, idx)` into the descending list `vals`/`idxs` when it beats the last
/// entry; strict comparisons keep the earlier (lower) index ahead among equal values.
#[inline]
fn insert_candidate(vals: &mut [f32], idxs: &mut [u32], v: f32, idx: u32) {
    let k = vals.len();
    if !(v > vals[k - 1]) {
        return;
    }
    let mut p = k - 1;
    while p > 0 && v > vals[p - 1] {
        vals[p] = vals[p - 1];
        idxs[p] = idxs[p - 1];
        p -= 1;
    }
    vals[p] = v;
    idxs[p] = idx;
}

/// Row blocks: a fixed partition of A's rows that depends on N only, so that the order
/// of floating-point merges (and hence the output) does not depend on the thread count.
fn row_blocks(rows: usize) -> Vec<(usize, usize)> {
    let tiles = rows.div_ceil(TILE_ROWS);
    let tiles_per_block = tiles.div_ceil(MAX_ROW_BLOCKS).max(1);
    let block_rows = tiles_per_block * TILE_ROWS;
    (0..rows.div_ceil(block_rows))
        .map(|k| (k * block_rows, ((k + 1) * block_rows).min(rows)))
        .collect()
}

/// `dst (tr×tc, row-major) = a_rows (tr×dim) · b_rows (tc×dim)ᵀ` with the `gemm` crate,
/// single-threaded (the caller runs tiles in parallel). A register-blocked AVX-512
/// kernel on B packed in 16-column panels was tried on this project's Xeon and cost
/// 3.06 CPU s per 21,600² pair against gemm's (AVX2) 2.41, so it was dropped.
fn gemm_tile(a_rows: &[f32], b_rows: &[f32], dim: usize, dst: &mut [f32]) {
    let tr = a_rows.len() / dim;
    let tc = b_rows.len() / dim;
    debug_assert!(dst.len() >= tr * tc);
    // SAFETY: all pointers address live slices of the stated shapes: dst is tr×tc with
    // row stride tc, lhs tr×dim with row stride dim, rhs is dim×tc read from b_rows with
    // element (k, j) at j·dim + k. read_dst = false, so dst's contents are not read.
    unsafe {
        gemm::gemm(
            tr,
            tc,
            dim,
            dst.as_mut_ptr(),
            1,
            tc as isize,
            false,
            a_rows.as_ptr(),
            1,
            dim as isize,
            b_rows.as_ptr(),
            dim as isize,
            1,
            0.0f32,
            1.0f32,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[derive(Clone, Copy)]
struct Lse {
    max: f64,
    sum: f64,
}

impl Lse {
    const EMPTY: Lse = Lse {
        max: f64::NEG_INFINITY,
        sum: 0.0,
    };

    #[inline]
    fn merge(&mut self, max: f64, sum: f64) {
        if max > self.max {
            self.sum = self.sum * (self.max - max).exp() + sum;
            self.max = max;
        } else {
            self.sum += sum * (max - self.max).exp();
        }
    }

    fn value(&self) -> f64 {
        self.max + self.sum.ln()
    }
}

/// Pass 1: the row and column log-sum-exp, and with `k > 0` the `k` candidates of
/// every row and column.
fn pass_normalizers(
    a: &Prepared,
    b: &Prepared,
    dim: usize,
    k: usize,
) -> (LogNormalizers, Option<Candidates>) {
    let (n, m) = (a.rows, b.rows);
    let blocks = row_blocks(n);
    type BlockOut = (Vec<f64>, Vec<Lse>, Option<Candidates>);
    let results: Vec<BlockOut> = blocks
        .par_iter()
        .map(|&(r0, r1)| {
            let mut tile = vec![0.0f32; TILE_ROWS * TILE_COLS];
            let mut t_row_ref = vec![0.0f32; TILE_ROWS];
            let mut t_row_sum = vec![0.0f32; TILE_ROWS];
            let mut t_col_ref = vec![0.0f32; TILE_COLS];
            let mut t_col_sum = vec![0.0f32; TILE_COLS];
            let mut col = vec![Lse::EMPTY; m];
            let mut lse_rows = Vec::with_capacity(r1 - r0);
            let mut cand = (k > 0).then(|| Candidates {
                k,
                row_val: vec![f32::NEG_INFINITY; (r1 - r0) * k],
                row_idx: vec![u32::MAX; (r1 - r0) * k],
                col_val: vec![f32::NEG_INFINITY; m * k],
                col_idx: vec![u32::MAX; m * k],
            });
            let mut col_last = vec![f32::NEG_INFINITY; if k > 0 { m } else { 0 }];
            let mut rt = r0;
            while rt < r1 {
                let tr = TILE_ROWS.min(r1 - rt);
                let a_rows = &a.data[rt * dim..(rt + tr) * dim];
                let mut row = vec![Lse::EMPTY; tr];
                let mut ct = 0;
                while ct < m {
                    let tc = TILE_COLS.min(m - ct);
                    let s = &mut tile[..tr * tc];
                    gemm_tile(a_rows, &b.data[ct * dim..(ct + tc) * dim], dim, s);
                    if let Some(c) = cand.as_mut() {
                        let rows = (rt - r0) * k..(rt - r0 + tr) * k;
                        kernels::tile_candidates(
                            s,
                            tr,
                            tc,
                            rt as u32,
                            ct as u32,
                            k,
                            &mut c.row_val[rows.clone()],
                            &mut c.row_idx[rows],
                            &mut c.col_val[ct * k..(ct + tc) * k],
                            &mut c.col_idx[ct * k..(ct + tc) * k],
                            &mut col_last[ct..ct + tc],
                        );
                    }
                    kernels::tile_stats(
                        s,
                        tr,
                        tc,
                        &mut t_row_ref[..tr],
                        &mut t_row_sum[..tr],
                        &mut t_col_ref[..tc],
                        &mut t_col_sum[..tc],
                    );
                    for (r, acc) in row.iter_mut().enumerate() {
                        acc.merge(f64::from(t_row_ref[r]), f64::from(t_row_sum[r]));
                    }
                    for (c, acc) in col[ct..ct + tc].iter_mut().enumerate() {
                        acc.merge(f64::from(t_col_ref[c]), f64::from(t_col_sum[c]));
                    }
                    ct += tc;
                }
                lse_rows.extend(row.iter().map(Lse::value));
                rt += tr;
            }
            (lse_rows, col, cand)
        })
        .collect();
    let mut lse_row = Vec::with_capacity(n);
    let mut col = vec![Lse::EMPTY; m];
    let mut merged = (k > 0).then(|| Candidates {
        k,
        row_val: Vec::with_capacity(n * k),
        row_idx: Vec::with_capacity(n * k),
        col_val: vec![f32::NEG_INFINITY; m * k],
        col_idx: vec![u32::MAX; m * k],
    });
    // Blocks in increasing row order: candidates of a later block enter a column's
    // list only when strictly larger, so the lower row stays ahead among equals.
    for (rows, cols, cand) in &results {
        lse_row.extend_from_slice(rows);
        for (acc, part) in col.iter_mut().zip(cols) {
            acc.merge(part.max, part.sum);
        }
        if let (Some(all), Some(c)) = (merged.as_mut(), cand.as_ref()) {
            all.row_val.extend_from_slice(&c.row_val);
            all.row_idx.extend_from_slice(&c.row_idx);
            for j in 0..m {
                let (lo, hi) = (j * k, (j + 1) * k);
                for p in lo..hi {
                    if c.col_idx[p] == u32::MAX {
                        break;
                    }
                    insert_candidate(
                        &mut all.col_val[lo..hi],
                        &mut all.col_idx[lo..hi],
                        c.col_val[p],
                        c.col_idx[p],
                    );
                }
            }
        }
    }
    (
        LogNormalizers {
            lse_row,
            lse_col: col.iter().map(Lse::value).collect(),
        },
        merged,
    )
}

/// Pass 2: per row of A the column of the largest P, per column the row (lowest index
/// on ties).
fn pass_argmax(
    a: &Prepared,
    b: &Prepared,
    dim: usize,
    norms: &LogNormalizers,
) -> (Vec<u32>, Vec<u32>) {
    let (n, m) = (a.rows, b.rows);
    let (half_row, half_col) = half_normalizers(norms);
    let blocks = row_blocks(n);
    let results: Vec<(Vec<u32>, Vec<f32>, Vec<u32>)> = blocks
        .par_iter()
        .map(|&(r0, r1)| {
            let mut tile = vec![0.0f32; TILE_ROWS * TILE_COLS];
            let mut col_val = vec![f32::NEG_INFINITY; m];
            let mut col_idx = vec![u32::MAX; m];
            let mut row_idx_out = Vec::with_capacity(r1 - r0);
            let mut row_val = vec![f32::NEG_INFINITY; TILE_ROWS];
            let mut row_idx = vec![u32::MAX; TILE_ROWS];
            let mut rt = r0;
            while rt < r1 {
                let tr = TILE_ROWS.min(r1 - rt);
                let a_rows = &a.data[rt * dim..(rt + tr) * dim];
                row_val[..tr].fill(f32::NEG_INFINITY);
                row_idx[..tr].fill(u32::MAX);
                let mut ct = 0;
                while ct < m {
                    let tc = TILE_COLS.min(m - ct);
                    let s = &mut tile[..tr * tc];
                    gemm_tile(a_rows, &b.data[ct * dim..(ct + tc) * dim], dim, s);
                    kernels::tile_argmax(
                        s,
                        tr,
                        tc,
                        rt as u32,
                        ct as u32,
                        &half_row[rt..rt + tr],
                        &half_col[ct..ct + tc],
                        &mut row_val[..tr],
                        &mut row_idx[..tr],
                        &mut col_val[ct..ct + tc],
                        &mut col_idx[ct..ct + tc],
                    );
                    ct += tc;
                }
                row_idx_out.extend_from_slice(&row_idx[..tr]);
                rt += tr;
            }
            (row_idx_out, col_val, col_idx)
        })
        .collect();
    let mut row_best = Vec::with_capacity(n);
    let mut col_val = vec![f32::NEG_INFINITY; m];
    let mut col_best = vec![u32::MAX; m];
    // Blocks in increasing row order: a strict `>` keeps the lowest row on ties.
    for (rows, vals, idxs) in &results {
        row_best.extend_from_slice(rows);
        for j in 0..m {
            if vals[j] > col_val[j] {
                col_val[j] = vals[j];
                col_best[j] = idxs[j];
            }
        }
    }
    (row_best, col_best)
}

/// The per-tile kernels, compiled for the best vector extension found at run time.
mod kernels {
    /// Lanes the kernels are written for (one AVX-512 register of f32).
    const LANES: usize = 16;

    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    /// 1.5·2^23: adding it rounds to the nearest integer, held in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;

    #[inline(always)]
    fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
        if FMA {
            a.mul_add(b, c)
        } else {
            a * b + c
        }
    }

    /// e^x for x ≤ 0 down to −87 (clamped below), relative error ≈ 2.5e-7. `FMA` only in
    /// kernels compiled with FMA (elsewhere `mul_add` would be a library call).
    #[inline(always)]
    pub(super) fn exp_neg<const FMA: bool>(x: f32) -> f32 {
        let x = if x < -87.0 { -87.0 } else { x };
        let k = madd::<FMA>(x, LOG2E, ROUND);
        let n = k - ROUND;
        let r = madd::<FMA>(n, -LN2_LO, madd::<FMA>(n, -LN2_HI, x));
        let p = 1.0 / 720.0;
        let p = madd::<FMA>(p, r, 1.0 / 120.0);
        let p = madd::<FMA>(p, r, 1.0 / 24.0);
        let p = madd::<FMA>(p, r, 1.0 / 6.0);
        let p = madd::<FMA>(p, r, 0.5);
        let p = madd::<FMA>(p, r, 1.0);
        let p = madd::<FMA>(p, r, 1.0);
        // k's bits are those of ROUND plus n; the biased exponent of 2^n is n + 127.
        let n_int = (k.to_bits() as i32).wrapping_sub(0x4B40_0000);
        let two_n = f32::from_bits((n_int.wrapping_add(127) << 23) as u32);
        p * two_n
    }

    #[inline(always)]
    fn exp_slice_body<const FMA: bool>(xs: &[f32], out: &mut [f32]) {
        for (o, &x) in out.iter_mut().zip(xs) {
            *o = exp_neg::<FMA>(x);
        }
    }

    #[inline(always)]
    fn max_f(a: f32, b: f32) -> f32 {
        if b > a {
            b
        } else {
            a
        }
    }

    /// Rows or columns whose tile maximum lies more than this below the tile's maximum
    /// get their sum recomputed against their own maximum (the shared one could leave
    /// their terms below f32's normal range, e^−87).
    const SHARED_REFERENCE_GAP: f32 = 60.0;

    /// Per row and per column of the tile, a reference value `ref` and `Σ e^{S − ref}`.
    /// One exponential per element: `ref` is the tile's maximum, except for rows and
    /// columns far below it (see [`SHARED_REFERENCE_GAP`]), which use their own maximum.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn tile_stats_body<const FMA: bool>(
        s: &[f32],
        tr: usize,
        tc: usize,
        row_ref: &mut [f32],
        row_sum: &mut [f32],
        col_ref: &mut [f32],
        col_sum: &mut [f32],
    ) {
        col_ref.fill(f32::NEG_INFINITY);
        col_sum.fill(0.0);
        // Sweep 1: maxima.
        for r in 0..tr {
            let row = &s[r * tc..(r + 1) * tc];
            let mut lanes = [f32::NEG_INFINITY; LANES];
            let mut chunks = row.chunks_exact(LANES);
            let mut cmax_chunks = col_ref.chunks_exact_mut(LANES);
            for (v, cm) in (&mut chunks).zip(&mut cmax_chunks) {
                for l in 0..LANES {
                    lanes[l] = max_f(lanes[l], v[l]);
                    cm[l] = max_f(cm[l], v[l]);
                }
            }
            let mut m = lanes.iter().copied().fold(f32::NEG_INFINITY, max_f);
            for (v, cm) in chunks.remainder().iter().zip(cmax_chunks.into_remainder()) {
                m = max_f(m, *v);
                *cm = max_f(*cm, *v);
            }
            row_ref[r] = m;
        }
        let top = row_ref[..tr].iter().copied().fold(f32::NEG_INFINITY, max_f);
        let floor = top - SHARED_REFERENCE_GAP;
        // Sweep 2: one exponential per element, against the tile's maximum.
        for r in 0..tr {
            let row = &s[r * tc..(r + 1) * tc];
            let mut lanes = [0.0f32; LANES];
            let mut chunks = row.chunks_exact(LANES);
            let mut csum_chunks = col_sum.chunks_exact_mut(LANES);
            for (v, cs) in (&mut chunks).zip(&mut csum_chunks) {
                for l in 0..LANES {
                    let e = exp_neg::<FMA>(v[l] - top);
                    lanes[l] += e;
                    cs[l] += e;
                }
            }
            let mut sum: f32 = lanes.iter().sum();
            for (v, cs) in chunks.remainder().iter().zip(csum_chunks.into_remainder()) {
                let e = exp_neg::<FMA>(*v - top);
                sum += e;
                *cs += e;
            }
            if row_ref[r] >= floor {
                row_sum[r] = sum;
                row_ref[r] = top;
            } else {
                let own = row_ref[r];
                row_sum[r] = row.iter().map(|&v| exp_neg::<FMA>(v - own)).sum();
            }
        }
        for c in 0..tc {
            if col_ref[c] >= floor {
                col_ref[c] = top;
            } else {
                let own = col_ref[c];
                col_sum[c] = (0..tr).map(|r| exp_neg::<FMA>(s[r * tc + c] - own)).sum();
            }
        }
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn tile_argmax_body<const FMA: bool>(
        s: &[f32],
        tr: usize,
        tc: usize,
        row0: u32,
        col0: u32,
        half_row: &[f32],
        half_col: &[f32],
        row_val: &mut [f32],
        row_idx: &mut [u32],
        col_val: &mut [f32],
        col_idx: &mut [u32],
    ) {
        for r in 0..tr {
            let row = &s[r * tc..(r + 1) * tc];
            let hr = half_row[r];
            let ri = row0 + r as u32;
            let mut best = [f32::NEG_INFINITY; LANES];
            let mut best_j = [u32::MAX; LANES];
            let mut chunks = row.chunks_exact(LANES);
            let mut hc_chunks = half_col.chunks_exact(LANES);
            let mut cv_chunks = col_val.chunks_exact_mut(LANES);
            let mut ci_chunks = col_idx.chunks_exact_mut(LANES);
            let mut j0 = 0u32;
            for (((v, hc), cv), ci) in (&mut chunks)
                .zip(&mut hc_chunks)
                .zip(&mut cv_chunks)
                .zip(&mut ci_chunks)
            {
                for l in 0..LANES {
                    let vr = v[l] - hc[l];
                    let take = vr > best[l];
                    best[l] = if take { vr } else { best[l] };
                    best_j[l] = if take { j0 + l as u32 } else { best_j[l] };
                    let vc = v[l] - hr;
                    let take_c = vc > cv[l];
                    cv[l] = if take_c { vc } else { cv[l] };
                    ci[l] = if take_c { ri } else { ci[l] };
                }
                j0 += LANES as u32;
            }
            // Lanes hold the first maximum of their residue class; the lowest j wins ties.
            let mut bv = f32::NEG_INFINITY;
            let mut bj = u32::MAX;
            for l in 0..LANES {
                if best[l] > bv || (best[l] == bv && best_j[l] < bj) {
                    bv = best[l];
                    bj = best_j[l];
                }
            }
            for (k, (((v, hc), cv), ci)) in chunks
                .remainder()
                .iter()
                .zip(hc_chunks.remainder())
                .zip(cv_chunks.into_remainder())
                .zip(ci_chunks.into_remainder())
                .enumerate()
            {
                let vr = *v - *hc;
                if vr > bv {
                    bv = vr;
                    bj = j0 + k as u32;
                }
                let vc = *v - hr;
                if vc > *cv {
                    *cv = vc;
                    *ci = ri;
                }
            }
            // Tiles arrive in increasing column order: strict `>` keeps the lowest j.
            if bv > row_val[r] {
                row_val[r] = bv;
                row_idx[r] = col0 + bj;
            }
        }
    }

    /// Adds a tile's entries to the row lists (`tr × k`, the tile's rows) and the
    /// column lists (`tc × k`, the tile's columns, `col_last` their last values). A
    /// lane-wide comparison skips the runs of entries that beat neither their row's nor
    /// their column's last candidate (nearly all, once the lists fill).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn tile_candidates_body<const FMA: bool>(
        s: &[f32],
        tr: usize,
        tc: usize,
        row0: u32,
        col0: u32,
        k: usize,
        row_val: &mut [f32],
        row_idx: &mut [u32],
        col_val: &mut [f32],
        col_idx: &mut [u32],
        col_last: &mut [f32],
    ) {
        for r in 0..tr {
            let row = &s[r * tc..(r + 1) * tc];
            let rv = &mut row_val[r * k..(r + 1) * k];
            let ri = &mut row_idx[r * k..(r + 1) * k];
            let mut row_last = rv[k - 1];
            let mut c0 = 0;
            while c0 < tc {
                let len = LANES.min(tc - c0);
                let v = &row[c0..c0 + len];
                // Bit l: entry c0 + l beats its row's or its column's last candidate.
                let mut hits = 0u32;
                if len == LANES {
                    let cl = &col_last[c0..c0 + LANES];
                    for l in 0..LANES {
                        hits |= u32::from((v[l] > row_last) | (v[l] > cl[l])) << l;
                    }
                } else {
                    hits = (1u32 << len) - 1;
                }
                while hits != 0 {
                    let l = hits.trailing_zeros() as usize;
                    hits &= hits - 1;
                    let (x, c) = (v[l], c0 + l);
                    if x > row_last {
                        super::insert_candidate(rv, ri, x, col0 + c as u32);
                        row_last = rv[k - 1];
                    }
                    if x > col_last[c] {
                        let cv = &mut col_val[c * k..(c + 1) * k];
                        let ci = &mut col_idx[c * k..(c + 1) * k];
                        super::insert_candidate(cv, ci, x, row0 + r as u32);
                        col_last[c] = cv[k - 1];
                    }
                }
                c0 += len;
            }
        }
    }

    macro_rules! dispatch {
        ($name:ident, $body:ident, ($($arg:ident: $ty:ty),*)) => {
            #[allow(clippy::too_many_arguments)]
            pub(super) fn $name($($arg: $ty),*) {
                #[cfg(target_arch = "x86_64")]
                {
                    #[target_feature(enable = "avx512f")]
                    #[allow(clippy::too_many_arguments)]
                    unsafe fn avx512($($arg: $ty),*) {
                        $body::<true>($($arg),*)
                    }
                    #[target_feature(enable = "avx2,fma")]
                    #[allow(clippy::too_many_arguments)]
                    unsafe fn avx2($($arg: $ty),*) {
                        $body::<true>($($arg),*)
                    }
                    if std::is_x86_feature_detected!("avx512f") {
                        // SAFETY: the CPU supports AVX-512F (checked just above).
                        return unsafe { avx512($($arg),*) };
                    }
                    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                        // SAFETY: the CPU supports AVX2 and FMA (checked just above).
                        return unsafe { avx2($($arg),*) };
                    }
                }
                $body::<false>($($arg),*)
            }
        };
    }

    dispatch!(tile_stats, tile_stats_body, (
        s: &[f32], tr: usize, tc: usize, row_max: &mut [f32], row_sum: &mut [f32],
        col_max: &mut [f32], col_sum: &mut [f32]
    ));

    dispatch!(exp_slice, exp_slice_body, (xs: &[f32], out: &mut [f32]));

    dispatch!(tile_candidates, tile_candidates_body, (
        s: &[f32], tr: usize, tc: usize, row0: u32, col0: u32, k: usize,
        row_val: &mut [f32], row_idx: &mut [u32], col_val: &mut [f32],
        col_idx: &mut [u32], col_last: &mut [f32]
    ));

    dispatch!(tile_argmax, tile_argmax_body, (
        s: &[f32], tr: usize, tc: usize, row0: u32, col0: u32, half_row: &[f32],
        half_col: &[f32], row_val: &mut [f32], row_idx: &mut [u32], col_val: &mut [f32],
        col_idx: &mut [u32]
    ));
}

/// The vectorised exponential used by the kernels, for its accuracy test
/// (`e^x` for `x ≤ 0`, clamped at −87), as compiled for this CPU.
pub fn exp_nonpositive(x: f32) -> f32 {
    let mut out = [0.0f32];
    kernels::exp_slice(&[x], &mut out);
    out[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_blocks_cover_rows_once_and_are_capped() {
        for n in [0usize, 1, 255, 256, 257, 5_400, 21_600, 100_000] {
            let blocks = row_blocks(n);
            assert!(blocks.len() <= MAX_ROW_BLOCKS, "n = {n}");
            let mut next = 0;
            for &(r0, r1) in &blocks {
                assert_eq!(r0, next);
                assert!(r1 > r0);
                next = r1;
            }
            assert_eq!(next, n);
        }
    }

    #[test]
    fn exp_matches_f64_exp() {
        let mut worst = 0.0f64;
        let mut x = -87.0f32;
        while x <= 0.0 {
            let got = f64::from(exp_nonpositive(x));
            let want = f64::from(x).exp();
            worst = worst.max(((got - want) / want).abs());
            x += 0.00137;
        }
        assert!(worst < 5e-7, "worst relative error {worst:e}");
    }
}
