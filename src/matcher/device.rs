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
use thiserror::Error;

use crate::matcher::compute::{CpuCompute, MatchCompute};
use crate::matcher::network::{StateDict, XFeat};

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

impl std::str::FromStr for Device {
    type Err = String;
    fn from_str(s: &str) -> Result<Device, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Device::Cpu),
            "gpu" => Ok(Device::Gpu),
            "auto" => Ok(Device::Auto),
            other => Err(format!(
                "unknown device {other:?}: expected cpu, gpu or auto"
            )),
        }
    }
}

impl std::fmt::Display for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Device::Cpu => "cpu",
            Device::Gpu => "gpu",
            Device::Auto => "auto",
        })
    }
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
        wanted: Device,
        #[source]
        source: crate::gpu::GpuError,
    },
    #[cfg(feature = "gpu")]
    #[error("uploading the network to {adapter}")]
    Upload {
        adapter: String,
        #[source]
        source: crate::gpu::GpuError,
    },
}

/// The resolved device: the backend every step of matching runs on.
pub struct Compute {
    backend: Box<dyn MatchCompute>,
}

impl Compute {
    /// One line naming what runs the matcher.
    pub fn describe(&self) -> String {
        self.backend.describe()
    }

    /// The backend, for [`crate::matcher::features::Extractor::new`].
    pub fn backend(&self) -> &dyn MatchCompute {
        self.backend.as_ref()
    }
}

/// Resolves `device`: the CPU runs `net`; a GPU gets its own copy of the weights
/// from `weights`. Prints the choice on stderr.
pub fn open(device: Device, net: XFeat, weights: &StateDict) -> Result<Compute, DeviceError> {
    let compute = resolve(device, net, weights)?;
    eprintln!("device: {}", compute.describe());
    Ok(compute)
}

fn cpu(net: XFeat) -> Compute {
    Compute {
        backend: Box::new(CpuCompute::new(net)),
    }
}

#[cfg(feature = "gpu")]
fn resolve(device: Device, net: XFeat, weights: &StateDict) -> Result<Compute, DeviceError> {
    use crate::gpu::{select, Backend, GpuMatcher};

    let (backend, note) = select(device).map_err(|source| DeviceError::Select {
        wanted: device,
        source,
    })?;
    if let Some(note) = note {
        eprintln!("{note}");
    }
    match backend {
        Backend::Cpu => Ok(cpu(net)),
        Backend::Gpu(ctx) => {
            let adapter = ctx.adapter().to_string();
            let matcher = GpuMatcher::new(ctx, weights)
                .map_err(|source| DeviceError::Upload { adapter, source })?;
            Ok(Compute {
                backend: Box::new(matcher),
            })
        }
    }
}

#[cfg(not(feature = "gpu"))]
fn resolve(device: Device, net: XFeat, _weights: &StateDict) -> Result<Compute, DeviceError> {
    match device {
        Device::Gpu => Err(DeviceError::NotBuilt),
        Device::Auto => {
            eprintln!("built without the gpu feature: running on the CPU");
            Ok(cpu(net))
        }
        Device::Cpu => Ok(cpu(net)),
    }
}
