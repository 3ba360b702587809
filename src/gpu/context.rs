//! The wgpu device, its compiled kernels and buffer helpers.
//!
//! Decided:
//! - One [`GpuContext`] per process (or per thread pool): adapter, device, queue and
//!   every compute pipeline, compiled once at creation.
//! - The device asks for the adapter's own limits, so large feature maps fit where the
//!   hardware allows; sizes are checked against those limits before any buffer is made
//!   (wgpu reports validation failures by panicking, so none may reach it).
//! - Small per-dispatch parameters go in a fresh uniform buffer of `u32`s (padded to
//!   16 bytes); large dispatches use a 2-D grid (`x ≤ 65,535` workgroups) and the kernels
//!   rebuild the linear index from `row_threads`.
//! - Results come back through a `MAP_READ` staging buffer, waited on with
//!   `Device::poll(PollType::wait_indefinitely())`.
use wgpu::util::DeviceExt;

use super::GpuError;

/// Threads per workgroup of the 1-D kernels.
pub(crate) const WORKGROUP: u32 = 64;
const MAX_GROUPS_X: u32 = 65_535;

/// What the adapter is, as reported by the driver.
#[derive(Clone, Debug)]
pub struct AdapterDescription {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

impl AdapterDescription {
    /// A software rasteriser (Mesa's lavapipe, SwiftShader, WARP): wgpu's device type
    /// `Cpu`.
    pub fn is_software(&self) -> bool {
        self.device_type == format!("{:?}", wgpu::DeviceType::Cpu)
    }
}

impl std::fmt::Display for AdapterDescription {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}, driver {})",
            self.name, self.backend, self.device_type, self.driver
        )
    }
}

pub(crate) struct Pipelines {
    pub conv: wgpu::ComputePipeline,
    pub pool: wgpu::ComputePipeline,
    pub add: wgpu::ComputePipeline,
    pub upsample: wgpu::ComputePipeline,
    pub linear: wgpu::ComputePipeline,
    pub lse: wgpu::ComputePipeline,
    pub argmax: wgpu::ComputePipeline,
}

/// An open GPU: device, queue and the compiled kernels.
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) pipelines: Pipelines,
    pub(crate) max_binding: u64,
    adapter: AdapterDescription,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.adapter)
            .finish_non_exhaustive()
    }
}

impl GpuContext {
    /// Opens the adapter wgpu prefers (high performance; Vulkan, Metal or DX12) and
    /// compiles the kernels. Fails with [`GpuError::NoAdapter`] when there is none.
    pub fn new() -> Result<GpuContext, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::PRIMARY;
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let description = AdapterDescription {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info),
        };
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("tiepoint"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::RequestDevice {
            adapter: description.name.clone(),
            reason: e.to_string(),
        })?;
        let pipelines = Pipelines {
            conv: pipeline(&device, "conv", include_str!("conv.wgsl"), "main"),
            pool: pipeline(&device, "pool", include_str!("pool.wgsl"), "main"),
            add: pipeline(&device, "add", include_str!("add.wgsl"), "main"),
            upsample: pipeline(&device, "upsample", include_str!("upsample.wgsl"), "main"),
            linear: pipeline(&device, "linear", include_str!("linear.wgsl"), "main"),
            lse: pipeline(&device, "lse", include_str!("coarse.wgsl"), "lse"),
            argmax: pipeline(&device, "argmax", include_str!("coarse.wgsl"), "argmax"),
        };
        let max_binding =
            u64::from(limits.max_storage_buffer_binding_size).min(limits.max_buffer_size);
        Ok(GpuContext {
            device,
            queue,
            pipelines,
            max_binding,
            adapter: description,
        })
    }

    /// The adapter in use.
    pub fn adapter(&self) -> &AdapterDescription {
        &self.adapter
    }

    /// Fails when `bytes` exceed what one storage binding may hold on this device.
    pub(crate) fn check_size(&self, what: &'static str, bytes: u64) -> Result<(), GpuError> {
        if bytes > self.max_binding {
            return Err(GpuError::TooLarge {
                what,
                bytes,
                limit: self.max_binding,
            });
        }
        Ok(())
    }

    pub(crate) fn upload_f32(&self, label: &str, data: &[f32]) -> wgpu::Buffer {
        let bytes: &[u8] = if data.is_empty() {
            &[0u8; 4]
        } else {
            bytemuck::cast_slice(data)
        };
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytes,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    pub(crate) fn storage(&self, label: &str, elements: usize) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (elements.max(1) * 4) as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    pub(crate) fn uniform(&self, values: &[u32]) -> wgpu::Buffer {
        let mut v = values.to_vec();
        while v.len() % 4 != 0 {
            v.push(0);
        }
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::cast_slice(&v),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// A bind group for group 0 of `pipeline` with `buffers` at bindings 0, 1, …
    pub(crate) fn bind(
        &self,
        pipeline: &wgpu::ComputePipeline,
        buffers: &[(u32, &wgpu::Buffer)],
    ) -> wgpu::BindGroup {
        let layout = pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .map(|(binding, b)| wgpu::BindGroupEntry {
                binding: *binding,
                resource: b.as_entire_binding(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &entries,
        })
    }

    /// Reads `elements` 32-bit values of `buffer` back (after submitting `encoder`).
    pub(crate) fn read_back<T: bytemuck::Pod>(
        &self,
        mut encoder: wgpu::CommandEncoder,
        buffer: &wgpu::Buffer,
        elements: usize,
    ) -> Result<Vec<T>, GpuError> {
        let size = (elements.max(1) * 4) as u64;
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("staging"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.queue.submit(Some(encoder.finish()));
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Device(e.to_string()))?;
        rx.recv()
            .map_err(|e| GpuError::Device(e.to_string()))?
            .map_err(|e| GpuError::Device(e.to_string()))?;
        let view = slice
            .get_mapped_range()
            .map_err(|e| GpuError::Device(e.to_string()))?;
        let out: Vec<T> = bytemuck::cast_slice::<u8, T>(&view)[..elements].to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }

    pub(crate) fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }
}

fn pipeline(
    device: &wgpu::Device,
    label: &str,
    source: &str,
    entry: &str,
) -> wgpu::ComputePipeline {
    let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(label),
        layout: None,
        module: &module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    })
}

/// Workgroup grid for `threads` invocations of a 1-D kernel and the `row_threads`
/// the kernel needs to rebuild its linear index.
pub(crate) fn grid(threads: usize) -> (u32, u32, u32) {
    let groups = (threads.div_ceil(WORKGROUP as usize)).max(1) as u32;
    let gx = groups.min(MAX_GROUPS_X);
    let gy = groups.div_ceil(gx);
    (gx, gy, gx * WORKGROUP)
}

/// Records one dispatch of `pipeline` over a `(x, y)` workgroup grid.
pub(crate) fn dispatch(
    encoder: &mut wgpu::CommandEncoder,
    pipeline: &wgpu::ComputePipeline,
    bind: &wgpu::BindGroup,
    groups: (u32, u32),
) {
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: None,
        timestamp_writes: None,
    });
    pass.set_pipeline(pipeline);
    pass.set_bind_group(0, bind, &[]);
    pass.dispatch_workgroups(groups.0, groups.1, 1);
}
