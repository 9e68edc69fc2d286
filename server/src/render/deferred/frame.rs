//! Per-frame buffers of the deferred renderer (bind group 1 of its passes) and their
//! readback. Nothing here depends on the number of lights: the entry-point image and the
//! accumulation buffer are reused by every light pass, the per-light uniforms have a fixed
//! [`MAX_LIGHTS`] slots, so a frame's GPU bytes are the same with 1 light or 16.

use super::super::Result;
use super::super::gpu::GpuContext;
use super::super::scene::MAX_LIGHTS;
use super::super::uniforms::FrameUniform;
use super::uniforms::{DeferredUniform, LIGHT_SLOT_OFFSET, LightSlot, SLOT_STRIDE, counter};
use super::visibility::VisibilityPass;

/// Compute passes that get timestamps: pre-classification, visibility, resolve, per light the
/// entry and light passes, and the light volumes.
pub const TIMED_PASSES: u32 = 4 + 2 * MAX_LIGHTS as u32;

/// The layout of group 1 of the deferred passes (`shaders/deferred_*.wgsl`).
pub fn frame_layout(device: &wgpu::Device) -> wgpu::BindGroupLayout {
    // The frame's parameters are read-only *storage* buffers, not uniforms: lavapipe (Mesa
    // 22.3) inlines uniform values into the shader and JIT-compiles a new variant whenever a
    // uniform buffer is bound, without ever freeing the machine code: ~1 MB per pass per
    // frame, the leak of docs/operations.md's "memory" section. Storage buffers are not
    // inlined; on GPUs both are plain loads.
    let uniform = |binding: u32, size: usize| wgpu::BindGroupLayoutEntry {
        binding,
        visibility: wgpu::ShaderStages::COMPUTE,
        ty: wgpu::BindingType::Buffer {
            ty: wgpu::BufferBindingType::Storage { read_only: true },
            has_dynamic_offset: false,
            min_binding_size: wgpu::BufferSize::new(size as u64),
        },
        count: None,
    };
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
        label: Some("DeferredFrame::layout"),
        entries: &[
            uniform(0, std::mem::size_of::<FrameUniform>()),
            uniform(1, std::mem::size_of::<DeferredUniform>()),
            storage(3),
            storage(4),
            storage(5),
            storage(6),
            storage(7),
            storage(8),
        ],
    })
}

/// What decides the sizes of a frame's buffers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameKey {
    pub width: u32,
    pub height: u32,
    pub layers: u32,
    pub side: u32,
    pub keep_linear: bool,
    pub debug: bool,
    pub timestamps: bool,
}

/// The buffers of one frame configuration.
pub struct DeferredFrame {
    pub key: FrameKey,
    pub frame_uniform: wgpu::Buffer,
    pub deferred_uniform: wgpu::Buffer,
    /// Every light's [`LightSlot`], [`SLOT_STRIDE`] apart; one is copied into the deferred
    /// uniform before that light's passes (no light arrays indexed at run time, no fifth
    /// uniform buffer in the light pass: either crashed lavapipe 22.3's compiler).
    pub light_slots: wgpu::Buffer,
    pub nodes: wgpu::Buffer,
    pub base: wgpu::Buffer,
    pub accum: wgpu::Buffer,
    pub entry: wgpu::Buffer,
    pub counters: wgpu::Buffer,
    pub rgba8: wgpu::Buffer,
    read_rgba8: wgpu::Buffer,
    read_counters: wgpu::Buffer,
    read_linear: Option<wgpu::Buffer>,
    read_debug: Option<[wgpu::Buffer; 3]>,
    pub queries: Option<wgpu::QuerySet>,
    query_resolve: Option<wgpu::Buffer>,
    read_queries: Option<wgpu::Buffer>,
    pub bind_group: wgpu::BindGroup,
    /// Rows per counter slot: max(height, side).
    pub counter_rows: u32,
    bytes: u64,
    visibility_bytes: u64,
}

/// What one frame read back.
pub struct FrameReadback {
    pub rgba8: Vec<u8>,
    pub linear: Option<Vec<f32>>,
    /// Per counter slot, the sum over rows.
    pub counters: [u64; counter::SLOTS],
    /// Raw timestamps (ticks), when the frame had them.
    pub timestamps: Option<Vec<u64>>,
    /// Nodes, the last light's entry image, the accumulation buffer (debug readback).
    pub debug: Option<DebugReadback>,
}

/// The debug readback: nodes, the last light's entry image, the raw accumulation buffer.
pub type DebugReadback = (Vec<[f32; 2]>, Vec<[u32; 2]>, Vec<u32>);

fn buffer(device: &wgpu::Device, label: &str, size: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size.max(16).div_ceil(4) * 4,
        usage,
        mapped_at_creation: false,
    })
}

impl DeferredFrame {
    pub fn new(ctx: &GpuContext, layout: &wgpu::BindGroupLayout, key: FrameKey) -> Result<DeferredFrame> {
        let pixels = key.width as u64 * key.height as u64;
        let node_bytes = VisibilityPass::node_bytes(key.width, key.height, key.layers);
        let base_bytes = pixels * 16;
        let accum_bytes = pixels * 12;
        let entry_bytes = key.side as u64 * key.side as u64 * 8;
        let counter_rows = key.height.max(key.side);
        let counter_bytes = counter::SLOTS as u64 * counter_rows as u64 * 4;
        let rgba8_bytes = pixels * 4;
        for (what, b) in [
            ("the visibility functions", node_bytes),
            ("the base colour", base_bytes),
            ("the light accumulation", accum_bytes),
            ("the entry-point image", entry_bytes),
        ] {
            ctx.check_buffer(what, b)?;
        }
        let device = ctx.device();
        use wgpu::BufferUsages as U;
        ctx.scoped("allocating the deferred frame buffers", || {
            let frame_uniform = buffer(
                device,
                "DeferredFrame::frame_uniform",
                std::mem::size_of::<FrameUniform>() as u64,
                U::STORAGE | U::COPY_DST,
            );
            let deferred_uniform = buffer(
                device,
                "DeferredFrame::deferred_uniform",
                std::mem::size_of::<DeferredUniform>() as u64,
                U::STORAGE | U::COPY_DST,
            );
            let light_slots = buffer(
                device,
                "DeferredFrame::light_slots",
                SLOT_STRIDE * MAX_LIGHTS as u64,
                U::COPY_SRC | U::COPY_DST,
            );
            let nodes = buffer(device, "VisibilityPass::nodes", node_bytes, U::STORAGE | U::COPY_SRC);
            let base = buffer(device, "VisibilityPass::base", base_bytes, U::STORAGE | U::COPY_SRC);
            let accum =
                buffer(device, "LightPass::accum", accum_bytes, U::STORAGE | U::COPY_SRC | U::COPY_DST);
            let entry =
                buffer(device, "EntryPass::image", entry_bytes, U::STORAGE | U::COPY_SRC | U::COPY_DST);
            let counters = buffer(
                device,
                "DeferredFrame::counters",
                counter_bytes,
                U::STORAGE | U::COPY_SRC | U::COPY_DST,
            );
            let rgba8 = buffer(device, "ResolvePass::rgba8", rgba8_bytes, U::STORAGE | U::COPY_SRC);
            let read_rgba8 =
                buffer(device, "DeferredFrame::read_rgba8", rgba8_bytes, U::MAP_READ | U::COPY_DST);
            let read_counters =
                buffer(device, "DeferredFrame::read_counters", counter_bytes, U::MAP_READ | U::COPY_DST);
            let read_linear = key
                .keep_linear
                .then(|| buffer(device, "DeferredFrame::read_linear", base_bytes, U::MAP_READ | U::COPY_DST));
            let read_debug = key.debug.then(|| {
                [
                    buffer(device, "DeferredFrame::read_nodes", node_bytes, U::MAP_READ | U::COPY_DST),
                    buffer(device, "DeferredFrame::read_entry", entry_bytes, U::MAP_READ | U::COPY_DST),
                    buffer(device, "DeferredFrame::read_accum", accum_bytes, U::MAP_READ | U::COPY_DST),
                ]
            });
            let query_count = 2 * TIMED_PASSES;
            let queries = key.timestamps.then(|| {
                device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("DeferredFrame::timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count: query_count,
                })
            });
            let query_bytes = query_count as u64 * 8;
            let query_resolve = key.timestamps.then(|| {
                buffer(device, "DeferredFrame::query_resolve", query_bytes, U::QUERY_RESOLVE | U::COPY_SRC)
            });
            let read_queries = key.timestamps.then(|| {
                buffer(device, "DeferredFrame::read_queries", query_bytes, U::MAP_READ | U::COPY_DST)
            });
            let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("DeferredFrame::bind_group"),
                layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: frame_uniform.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: deferred_uniform.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 3, resource: nodes.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 4, resource: base.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 5, resource: accum.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 6, resource: entry.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 7, resource: counters.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 8, resource: rgba8.as_entire_binding() },
                ],
            });
            let all: Vec<&wgpu::Buffer> = [
                &frame_uniform,
                &deferred_uniform,
                &light_slots,
                &nodes,
                &base,
                &accum,
                &entry,
                &counters,
                &rgba8,
                &read_rgba8,
                &read_counters,
            ]
            .into_iter()
            .chain(read_linear.iter())
            .chain(read_debug.iter().flatten())
            .chain(query_resolve.iter())
            .chain(read_queries.iter())
            .collect();
            let bytes =
                all.iter().map(|b| b.size()).sum::<u64>() + if key.timestamps { query_bytes } else { 0 };
            DeferredFrame {
                key,
                frame_uniform,
                deferred_uniform,
                light_slots,
                nodes,
                base,
                accum,
                entry,
                counters,
                rgba8,
                read_rgba8,
                read_counters,
                read_linear,
                read_debug,
                queries,
                query_resolve,
                read_queries,
                bind_group,
                counter_rows,
                bytes,
                visibility_bytes: node_bytes,
            }
        })
    }

    /// GPU bytes of every buffer of this frame (readback included).
    pub fn gpu_bytes(&self) -> u64 {
        self.bytes
    }

    /// Bytes of the visibility functions (W × H × L × 8).
    pub fn visibility_bytes(&self) -> u64 {
        self.visibility_bytes
    }

    /// Records the copy that makes light `l` the current one (before its passes).
    pub fn select_light(&self, encoder: &mut wgpu::CommandEncoder, l: usize) {
        let size = std::mem::size_of::<LightSlot>() as u64;
        encoder.copy_buffer_to_buffer(
            &self.light_slots,
            l as u64 * SLOT_STRIDE,
            &self.deferred_uniform,
            LIGHT_SLOT_OFFSET,
            size,
        );
    }

    /// Records the copies of the outputs into the readback buffers (and the timestamp
    /// resolve).
    pub fn record_copies(&self, encoder: &mut wgpu::CommandEncoder) {
        encoder.copy_buffer_to_buffer(&self.rgba8, 0, &self.read_rgba8, 0, self.read_rgba8.size());
        encoder.copy_buffer_to_buffer(&self.counters, 0, &self.read_counters, 0, self.read_counters.size());
        if let Some(r) = &self.read_linear {
            encoder.copy_buffer_to_buffer(&self.base, 0, r, 0, r.size());
        }
        if let Some([n, e, a]) = &self.read_debug {
            encoder.copy_buffer_to_buffer(&self.nodes, 0, n, 0, n.size());
            encoder.copy_buffer_to_buffer(&self.entry, 0, e, 0, e.size());
            encoder.copy_buffer_to_buffer(&self.accum, 0, a, 0, a.size());
        }
        if let (Some(q), Some(res), Some(read)) = (&self.queries, &self.query_resolve, &self.read_queries) {
            encoder.resolve_query_set(q, 0..2 * TIMED_PASSES, res, 0);
            encoder.copy_buffer_to_buffer(res, 0, read, 0, read.size());
        }
    }

    /// Maps the readback buffers (after the copies were submitted) and reads them.
    pub fn read(&self, ctx: &GpuContext) -> Result<FrameReadback> {
        let mut bufs: Vec<&wgpu::Buffer> = vec![&self.read_rgba8, &self.read_counters];
        bufs.extend(self.read_linear.iter());
        bufs.extend(self.read_queries.iter());
        bufs.extend(self.read_debug.iter().flatten());
        let data = ctx.read_buffers(&bufs, "the deferred frame")?;
        let pixels = self.key.width as usize * self.key.height as usize;
        let mut it = data.into_iter();
        let mut next = || it.next().unwrap_or_default();
        let mut rgba8 = next();
        rgba8.truncate(pixels * 4);
        let raw: Vec<u32> = bytemuck::pod_collect_to_vec(&next());
        let rows = self.counter_rows as usize;
        let mut counters = [0u64; counter::SLOTS];
        for (s, c) in counters.iter_mut().enumerate() {
            *c = raw.get(s * rows..(s + 1) * rows).map_or(0, |r| r.iter().map(|&v| v as u64).sum());
        }
        let linear = self.read_linear.as_ref().map(|_| {
            let mut v: Vec<f32> = bytemuck::pod_collect_to_vec(&next());
            v.truncate(pixels * 4);
            v
        });
        let timestamps = self.read_queries.as_ref().map(|_| bytemuck::pod_collect_to_vec::<u8, u64>(&next()));
        let debug = self.read_debug.as_ref().map(|_| {
            let layers = self.key.layers as usize;
            let mut nodes: Vec<[f32; 2]> = bytemuck::pod_collect_to_vec(&next());
            nodes.truncate(pixels * layers);
            let side = self.key.side as usize;
            let mut entry: Vec<[u32; 2]> = bytemuck::pod_collect_to_vec(&next());
            entry.truncate(side * side);
            let mut accum: Vec<u32> = bytemuck::pod_collect_to_vec(&next());
            accum.truncate(pixels * 3);
            (nodes, entry, accum)
        });
        Ok(FrameReadback { rgba8, linear, counters, timestamps, debug })
    }
}
