//! The matcher on a GPU through wgpu (Vulkan, Metal, DX12), behind the `gpu` feature.
//!
//! The CPU path (`crate::matcher`) is the reference and the fallback; this module runs
//! the same arithmetic in WGSL compute kernels:
//! - [`conv`]: XFeat's dense-descriptor forward (every convolution with its folded batch
//!   norm and ReLU, the 4×4 average pool of `skip1`, the residual add, the bilinear
//!   fusion upsampling) on the GPU. The input's instance norm (one mean and variance
//!   per image, accumulated in f64) is computed on the CPU before upload. The heatmap and
//!   keypoint heads are not run: the matcher uses only the descriptors.
//! - [`coarse`]: the dual softmax + mutual nearest neighbour, streamed through
//!   workgroup-memory tiles; the N×M similarity matrix never exists. Row and column
//!   log-sum-exp and argmax run on the GPU, the mutual check and the final `P` (f64) on
//!   the CPU.
//! - [`fine`]: the fine head's MLP as tiled matrix products.
//!
//! [`Device`] (`matcher::device`) is the user's choice (`cpu`, `gpu`, `auto`); [`select`] resolves it to a
//! [`Backend`]: `gpu` fails when no adapter exists, `auto` falls back to the CPU and says
//! so. `auto` takes a hardware adapter only: a software one (Mesa's lavapipe, wgpu's
//! device type `Cpu`) runs on the same CPU cores as the CPU path, slower, so `auto`
//! runs the CPU path beside it and only `--device gpu` uses it (as the tests do; see
//! docs/decisions/146-gpu-software-vulkan-speed.md).
//! [`GpuMatcher`] is the backend `tiepoint match` hands to the pipeline
//! (`matcher::compute::MatchCompute`): backbone, coarse and fine head on the GPU.
//! Agreement with the CPU path (within 1e-3 relative; coarse match sets identical but
//! for ties) is checked by `tests/gpu_*.rs`, on software Vulkan (Mesa lavapipe) where no
//! GPU exists.
pub mod coarse;
mod context;
pub mod conv;
pub mod fine;

pub use coarse::match_coarse;
pub use context::{AdapterDescription, GpuContext};
pub use conv::{GpuBackbone, GpuDescriptors};
pub use fine::GpuFineHead;

use crate::matcher::coarse::{CoarseError, CoarseMatch, CoarseOptions};
use crate::matcher::compute::{ComputeError, MatchCompute};
use crate::matcher::device::Device;
use crate::matcher::network::{StateDict, WeightsError, DESC_DIM};
use crate::matcher::preprocess::GrayImage32;

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter found (Vulkan, Metal or DX12): {0}")]
    NoAdapter(String),
    #[error("adapter {adapter}: the device could not be opened: {reason}")]
    RequestDevice { adapter: String, reason: String },
    #[error("GPU device error: {0}")]
    Device(String),
    #[error("{what} needs {bytes} bytes in one GPU buffer; this device allows {limit}")]
    TooLarge {
        what: &'static str,
        bytes: u64,
        limit: u64,
    },
    #[error("network input is {width}x{height}: both sides must be positive multiples of 32")]
    InputSize { width: u32, height: u32 },
    #[error("the GPU coarse matcher takes 64-d descriptors, got dimension {0}")]
    Dimension(usize),
    #[error(
        "fine head: descriptor buffers hold {len_a} and {len_b} values, expected {n} x 64 each"
    )]
    FineInput {
        len_a: usize,
        len_b: usize,
        n: usize,
    },
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error(transparent)]
    Coarse(#[from] CoarseError),
}

/// The resolved backend.
#[derive(Debug)]
pub enum Backend {
    Cpu,
    Gpu(GpuContext),
}

impl Backend {
    /// One line naming what runs the matcher (the adapter for a GPU).
    pub fn describe(&self) -> String {
        match self {
            Backend::Cpu => "CPU".to_owned(),
            Backend::Gpu(ctx) => format!("GPU: {}", ctx.adapter()),
        }
    }
}

/// Resolves `device`: `Cpu` → CPU; `Gpu` → the adapter (software ones too) or an
/// error; `Auto` → a hardware adapter when one opens, else the CPU (the reason is in
/// the returned note).
pub fn select(device: Device) -> Result<(Backend, Option<String>), GpuError> {
    match device {
        Device::Cpu => Ok((Backend::Cpu, None)),
        Device::Gpu => Ok((Backend::Gpu(GpuContext::new()?), None)),
        Device::Auto => match GpuContext::new() {
            Ok(ctx) if ctx.adapter().is_software() => Ok((
                Backend::Cpu,
                Some(format!(
                    "the only GPU adapter is a software one ({}); running on the CPU (--device gpu uses it)",
                    ctx.adapter()
                )),
            )),
            Ok(ctx) => Ok((Backend::Gpu(ctx), None)),
            Err(e) => Ok((
                Backend::Cpu,
                Some(format!("no GPU, running on the CPU: {e}")),
            )),
        },
    }
}

/// The matcher's heavy steps on a GPU: XFeat's backbone and fine head with weights
/// uploaded once, and the tiled coarse matcher.
pub struct GpuMatcher {
    ctx: GpuContext,
    backbone: GpuBackbone,
    head: GpuFineHead,
}

impl GpuMatcher {
    /// Uploads the backbone and fine head of `sd` (XFeat's state dict) to `ctx`.
    pub fn new(ctx: GpuContext, sd: &StateDict) -> Result<GpuMatcher, GpuError> {
        let backbone = GpuBackbone::from_state_dict(&ctx, sd)?;
        let head = GpuFineHead::from_state_dict(&ctx, sd)?;
        Ok(GpuMatcher {
            ctx,
            backbone,
            head,
        })
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }
}

impl MatchCompute for GpuMatcher {
    fn describe(&self) -> String {
        format!("GPU {}", self.ctx.adapter())
    }

    fn dense_descriptors(
        &self,
        image: &GrayImage32,
    ) -> Result<(usize, usize, Vec<f32>), ComputeError> {
        let d = self.backbone.descriptors(&self.ctx, image)?;
        Ok((d.h8, d.w8, d.desc))
    }

    fn coarse_matches(
        &self,
        desc_a: &[f32],
        desc_b: &[f32],
        options: &CoarseOptions,
    ) -> Result<Vec<CoarseMatch>, ComputeError> {
        Ok(match_coarse(&self.ctx, desc_a, desc_b, DESC_DIM, options)?)
    }

    fn fine_logits(&self, fa: &[f32], fb: &[f32], n: usize) -> Result<Vec<f32>, ComputeError> {
        Ok(self.head.logits(&self.ctx, fa, fb, n)?)
    }
}
