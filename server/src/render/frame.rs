//! Per-frame GPU buffers of the ray-casting passes (bind group 1: the frame uniform, the
//! RGBA8 and linear outputs, the per-row sample counters) and their readback. Reused while
//! the image size stays the same (rerun's Renderer/DrawData split).

use super::gpu::GpuContext;
use super::uniforms::FrameUniform;
use super::{RenderError, Result};

/// The layout of group 1 of the ray-casting passes (`standard.wgsl`, `reference.wgsl`).
pub fn frame_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    let storage = |binding: u32| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only: false },
            has_dynamic_offset: false,
            min_binding_size: None,
        },
        count: None,
    };
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("FrameResources::layout"),
        entries: &[
            wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: true },
                    has_dynamic_offset: false,
                    min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<FrameUniform>() as u64),
                },
                count: None,
            },
            storage(1),
            storage(2),
            storage(3),
        ],
    })
}

/// The buffers of one image size.
pub struct FrameResources {
    pub width: u32,
    pub height: u32,
    pub keep_linear: bool,
    pub uniform: wgpu::Buffer,
    pub rgba8: wgpu::Buffer,
    pub linear: wgpu::Buffer,
    pub counters: wgpu::Buffer,
    read_rgba8: wgpu::Buffer,
    read_linear: Option<wgpu::Buffer>,
    read_counters: wgpu::Buffer,
    pub bind_group: wgpu::BindGroup,
    bytes: u64,
}

/// What a frame read back.
pub struct Readback {
    pub rgba8: Vec<u8>,
    pub linear: Option<Vec<f32>>,
    pub view_samples: u64,
    pub shadow_samples: u64,
}

fn buffer(device: &wgpu::Device, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16),
        usage,
        mapped_at_creation: false,
    })
}

impl FrameResources {
    pub fn new(
        ctx: &GpuContext,
        layout: &wgpu::BindGroupLayout,
        width: u32,
        height: u32,
        keep_linear: bool,
    ) -> Result<Self> {
        let pixels = width as u64 * height as u64;
        let rgba8_bytes = pixels * 4;
        let linear_bytes = if keep_linear { pixels * 16 } else { 16 };
        let counter_bytes = height as u64 * 8;
        ctx.check_buffer("the RGBA8 output", rgba8_bytes)?;
        ctx.check_buffer("the linear output", linear_bytes)?;
        let device = ctx.device();
        use wgpu::BufferUsages as U;
        ctx.scoped("allocating the frame buffers", || {
            let uniform = buffer(
                device,
                "FrameResources::uniform",
                std::mem::size_of::<FrameUniform>() as u64,
                U::STORAGE | U::COPY_DST,
            );
            let rgba8 = buffer(device, "FrameResources::rgba8", rgba8_bytes, U::STORAGE | U::COPY_SRC);
            let linear = buffer(device, "FrameResources::linear", linear_bytes, U::STORAGE | U::COPY_SRC);
            let counters = buffer(
                device,
                "FrameResources::counters",
                counter_bytes,
                U::STORAGE | U::COPY_SRC | U::COPY_DST,
            );
            let read_rgba8 =
                buffer(device, "FrameResources::read_rgba8", rgba8_bytes, U::MAP_READ | U::COPY_DST);
            let read_linear = keep_linear.then(|| {
                buffer(device, "FrameResources::read_linear", linear_bytes, U::MAP_READ | U::COPY_DST)
            });
            let read_counters =
                buffer(device, "FrameResources::read_counters", counter_bytes, U::MAP_READ | U::COPY_DST);
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("FrameResources::bind_group"),
                layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: rgba8.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 2, resource: linear.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 3, resource: counters.as_entire_binding() },
                ],
            });
            let bytes = 2 * (rgba8_bytes + counter_bytes) + linear_bytes * if keep_linear { 2 } else { 1 };
            FrameResources {
                width,
                height,
                keep_linear,
                uniform,
                rgba8,
                linear,
                counters,
                read_rgba8,
                read_linear,
                read_counters,
                bind_group,
                bytes,
            }
        })
    }

    pub fn fits(&self, width: u32, height: u32, keep_linear: bool) -> bool {
        self.width == width && self.height == height && self.keep_linear == keep_linear
    }

    /// GPU bytes of these buffers.
    pub fn gpu_bytes(&self) -> u64 {
        self.bytes
    }

    /// Records the copies of the outputs into the readback buffers.
    pub fn record_copies(&self, encoder: &mut wgpu::CommandEncoder) {
        encoder.copy_buffer_to_buffer(&self.rgba8, 0, &self.read_rgba8, 0, self.read_rgba8.size());
        encoder.copy_buffer_to_buffer(&self.counters, 0, &self.read_counters, 0, self.read_counters.size());
        if let Some(r) = &self.read_linear {
            encoder.copy_buffer_to_buffer(&self.linear, 0, r, 0, r.size());
        }
    }

    /// Maps the readback buffers (after the copies were submitted) and reads them.
    pub fn read(&self, ctx: &GpuContext) -> Result<Readback> {
        let mut bufs: Vec<&wgpu::Buffer> = vec![&self.read_rgba8, &self.read_counters];
        if let Some(r) = &self.read_linear {
            bufs.push(r);
        }
        let mut data = ctx.read_buffers(&bufs, "the frame")?.into_iter();
        let pixels = self.width as usize * self.height as usize;
        let mut read = |len: usize| -> Result<Vec<u8>> {
            let mut v = data.next().unwrap_or_default();
            if v.len() < len {
                return Err(RenderError::Gpu {
                    what: "reading the frame back".into(),
                    message: format!("a readback buffer holds {} bytes, {len} expected", v.len()),
                });
            }
            v.truncate(len);
            Ok(v)
        };
        let rgba8 = read(pixels * 4)?;
        let counters = read(self.height as usize * 8)?;
        let linear = match &self.read_linear {
            Some(_) => Some(bytemuck::pod_collect_to_vec::<u8, f32>(&read(pixels * 16)?)),
            None => None,
        };
        let counts: Vec<u32> = bytemuck::pod_collect_to_vec(&counters);
        let view_samples = counts.iter().step_by(2).map(|&c| c as u64).sum();
        let shadow_samples = counts.iter().skip(1).step_by(2).map(|&c| c as u64).sum();
        Ok(Readback { rgba8, linear, view_samples, shadow_samples })
    }
}
