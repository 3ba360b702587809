//! XFeat's fine head on the GPU: five fully connected layers (128 → 512 ×4 → 64,
//! batch norm folded, ReLU but after the last) as 16 × 16-tiled matrix products
//! (`linear.wgsl`), all recorded in one command buffer.
//!
//! Decided: layers are built by the CPU path's `Linear::from_torch` and
//! `fold_batch_norm`, so both backends use the same folded weights; the pair
//! concatenation `(f_a, f_b)` is done on the CPU. Output: `n × 64` logits, row `k` the
//! 8×8 window (`dy * 8 + dx`) of `MLP(concat(fa[k], fb[k]))`, as
//! `XFeat::fine_logits`.
use std::path::Path;

use super::context::GpuContext;
use super::GpuError;
use crate::matcher::network::{StateDict, DESC_DIM};

struct GpuLinear {
    n_in: usize,
    n_out: usize,
    relu: bool,
    weight: wgpu::Buffer,
    bias: wgpu::Buffer,
}

/// The fine head with weights on the GPU.
pub struct GpuFineHead {
    layers: Vec<GpuLinear>,
}

/// Pairs per dispatch chunk (bounds the 512-wide hidden buffers).
const CHUNK: usize = 65_536;

impl GpuFineHead {
    pub fn load(ctx: &GpuContext, path: &Path) -> Result<GpuFineHead, GpuError> {
        let sd = StateDict::load(path)?;
        GpuFineHead::from_state_dict(ctx, &sd)
    }

    pub fn from_state_dict(ctx: &GpuContext, sd: &StateDict) -> Result<GpuFineHead, GpuError> {
        let fine = crate::matcher::network::xfeat::fine_head_layers(sd)?;
        let mut layers = Vec::with_capacity(fine.len());
        for lin in fine {
            layers.push(GpuLinear {
                n_in: lin.n_in,
                n_out: lin.n_out,
                relu: lin.relu,
                weight: ctx.upload_f32("fine weight", &lin.weight_t),
                bias: ctx.upload_f32("fine bias", &lin.bias),
            });
        }
        Ok(GpuFineHead { layers })
    }

    /// Logits of `n` pairs: `fa`, `fb` are `n × 64` raw descriptors.
    pub fn logits(
        &self,
        ctx: &GpuContext,
        fa: &[f32],
        fb: &[f32],
        n: usize,
    ) -> Result<Vec<f32>, GpuError> {
        if fa.len() != n * DESC_DIM || fb.len() != n * DESC_DIM {
            return Err(GpuError::FineInput {
                len_a: fa.len(),
                len_b: fb.len(),
                n,
            });
        }
        let out_dim = self.layers.last().map_or(0, |l| l.n_out);
        let mut out = Vec::with_capacity(n * out_dim);
        let mut start = 0;
        while start < n {
            let cn = CHUNK.min(n - start);
            let mut x = Vec::with_capacity(cn * 2 * DESC_DIM);
            for k in start..start + cn {
                x.extend_from_slice(&fa[k * DESC_DIM..(k + 1) * DESC_DIM]);
                x.extend_from_slice(&fb[k * DESC_DIM..(k + 1) * DESC_DIM]);
            }
            out.extend(self.run_chunk(ctx, &x, cn)?);
            start += cn;
        }
        Ok(out)
    }

    fn run_chunk(&self, ctx: &GpuContext, x: &[f32], n: usize) -> Result<Vec<f32>, GpuError> {
        ctx.check_size("the fine head's hidden layer", (n * 512 * 4) as u64)?;
        let mut enc = ctx.encoder();
        let mut cur = ctx.upload_f32("fine input", x);
        let pl = &ctx.pipelines.linear;
        for l in &self.layers {
            let y = ctx.storage("fine hidden", n * l.n_out);
            let params = ctx.uniform(&[n as u32, l.n_in as u32, l.n_out as u32, u32::from(l.relu)]);
            let bind = ctx.bind(
                pl,
                &[
                    (0, &params),
                    (1, &cur),
                    (2, &l.weight),
                    (3, &l.bias),
                    (4, &y),
                ],
            );
            let groups = (l.n_out.div_ceil(16) as u32, n.div_ceil(16) as u32);
            super::context::dispatch(&mut enc, pl, &bind, groups);
            cur = y;
        }
        let out_dim = self.layers.last().map_or(0, |l| l.n_out);
        ctx.read_back::<f32>(enc, &cur, n * out_dim)
    }
}
