//! `--device cpu|gpu|auto`: where `tiepoint match` runs the network and the matching.
//!
//! Decided:
//! - `cpu`: the CPU path (the reference). `gpu`: the first GPU adapter wgpu opens,
//!   software ones (Mesa's lavapipe) included; none is an error. `auto` (the default):
//!   a hardware GPU when one opens, else the CPU, and says why (see `crate::gpu`).
//! - A binary built without the `gpu` feature knows no GPU: `--device gpu` is an error
//!   saying how to build one, and `auto` means the CPU.
//! - The choice is printed on stderr (`device: ...`, with the adapter for a GPU).
//! - The match store does not record the device: stored pairs and features are reused
//!   by either backend (they agree within the tolerances of `tests/gpu_matcher.rs`).
use std::path::Path;

use thiserror::Error;

use crate::matcher::compute::MatchCompute;
use crate::matcher::features::Extractor;

/// The user's choice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Device {
    /// The CPU path.
    Cpu,
    /// A GPU adapter (Vulkan, Metal or DX12; software Vulkan too); an error if none.
    Gpu,
    /// A hardware GPU when one opens, else the CPU.
    #[default]
    Auto,
}

/// Why a device could not be opened.
#[derive(Debug, Error)]
pub enum DeviceError {
    #[error(
        "--device gpu: this tiepoint was built without GPU support; build it with \
         `cargo build --release --features gpu`, or use --device cpu"
    )]
    NotBuilt,
    #[cfg(feature = "gpu")]
    #[error("--device {wanted}")]
    Select {
        wanted: crate::gpu::Device,
        #[source]
        source: crate::gpu::GpuError,
    },
    #[cfg(feature = "gpu")]
    #[error("loading the XFeat weights {}", path.display())]
    Weights {
        path: std::path::PathBuf,
        #[source]
        source: crate::matcher::network::WeightsError,
    },
    #[cfg(feature = "gpu")]
    #[error("uploading the network to {adapter}")]
    Upload {
        adapter: String,
        #[source]
        source: crate::gpu::GpuError,
    },
}

/// The resolved device: `None` runs the CPU path.
pub struct Compute {
    backend: Option<Box<dyn MatchCompute>>,
}

impl Compute {
    /// One line naming what runs the matcher.
    pub fn describe(&self) -> String {
        match &self.backend {
            Some(b) => b.describe(),
            None => "CPU".to_owned(),
        }
    }

    /// `extractor` running on this device.
    pub fn attach<'a>(&'a self, extractor: Extractor<'a>) -> Extractor<'a> {
        match &self.backend {
            Some(b) => extractor.with_compute(b.as_ref()),
            None => extractor,
        }
    }
}

/// Resolves `device`, loading the GPU's copy of the weights at `weights` when it runs
/// there; prints the choice on stderr.
pub fn open(device: Device, weights: &Path) -> Result<Compute, DeviceError> {
    let compute = resolve(device, weights)?;
    eprintln!("device: {}", compute.describe());
    Ok(compute)
}

#[cfg(feature = "gpu")]
fn resolve(device: Device, weights: &Path) -> Result<Compute, DeviceError> {
    use crate::gpu::{select, Backend, GpuMatcher};
    use crate::matcher::network::StateDict;

    let wanted = match device {
        Device::Cpu => crate::gpu::Device::Cpu,
        Device::Gpu => crate::gpu::Device::Gpu,
        Device::Auto => crate::gpu::Device::Auto,
    };
    let (backend, note) =
        select(wanted).map_err(|source| DeviceError::Select { wanted, source })?;
    if let Some(note) = note {
        eprintln!("{note}");
    }
    match backend {
        Backend::Cpu => Ok(Compute { backend: None }),
        Backend::Gpu(ctx) => {
            let sd = StateDict::load(weights).map_err(|source| DeviceError::Weights {
                path: weights.to_path_buf(),
                source,
            })?;
            let adapter = ctx.adapter().to_string();
            let matcher = GpuMatcher::new(ctx, &sd)
                .map_err(|source| DeviceError::Upload { adapter, source })?;
            Ok(Compute {
                backend: Some(Box::new(matcher)),
            })
        }
    }
}

#[cfg(not(feature = "gpu"))]
fn resolve(device: Device, _weights: &Path) -> Result<Compute, DeviceError> {
    match device {
        Device::Gpu => Err(DeviceError::NotBuilt),
        Device::Auto => {
            eprintln!("built without the gpu feature: running on the CPU");
            Ok(Compute { backend: None })
        }
        Device::Cpu => Ok(Compute { backend: None }),
    }
}
