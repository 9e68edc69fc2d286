//! The headless wgpu context: adapter choice, device, limits, error capture, device loss and
//! polls with a timeout.
//!
//! Adapter choice: `MMVI_ADAPTER` (or [`GpuOptions::adapter`]) picks the first adapter whose
//! name or driver contains it (case-insensitive); otherwise discrete, then integrated, then
//! virtual, then CPU (lavapipe), Vulkan before other backends. Tests prefer the CPU adapter
//! ([`GpuOptions::for_tests`]) for repeatable images.

use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use super::volume_gpu::Sampling;
use super::{RenderError, Result};

/// Live GPU objects of a device ([`GpuContext::live_objects`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct LiveGpuObjects {
    pub buffers: u64,
    pub textures: u64,
    pub bind_groups: u64,
    pub query_sets: u64,
    /// Device memory allocated for buffers.
    pub buffer_bytes: u64,
    /// Device memory allocated for textures.
    pub texture_bytes: u64,
}

/// Seconds a device poll waits by default (`MMVI_GPU_TIMEOUT_SECS` overrides).
pub const DEFAULT_TIMEOUT_SECS: u64 = 600;
/// GPU memory budget when nothing better is known (discrete GPUs), in MiB.
pub const DEFAULT_DISCRETE_BUDGET_MIB: u64 = 8 * 1024;

/// How to pick and set up the adapter.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Substring of the adapter name or driver (case-insensitive); `None` = best available.
    pub adapter: Option<String>,
    /// Prefer a CPU adapter when no name is given (tests).
    pub prefer_cpu: bool,
    /// Turn on backend validation layers (where installed).
    pub validation: bool,
    /// Poll timeout; `None` = `MMVI_GPU_TIMEOUT_SECS` or [`DEFAULT_TIMEOUT_SECS`].
    pub timeout: Option<Duration>,
    /// Budget for volume data in bytes; `None` = `MMVI_GPU_MEMORY_MB` or an estimate.
    pub memory_budget: Option<u64>,
    /// Force a sampling variant; `None` = `MMVI_SAMPLING` or the best the adapter has
    /// (filtered where the 16-bit unorm formats are filterable, else manual).
    pub sampling: Option<Sampling>,
}

impl GpuOptions {
    /// Options from the environment: `MMVI_ADAPTER`, `MMVI_GPU_TIMEOUT_SECS`, `MMVI_GPU_MEMORY_MB`.
    pub fn from_env() -> GpuOptions {
        GpuOptions {
            adapter: std::env::var("MMVI_ADAPTER").ok().filter(|s| !s.trim().is_empty()),
            sampling: std::env::var("MMVI_SAMPLING").ok().and_then(|s| s.parse().ok()),
            ..Default::default()
        }
    }

    /// [`GpuOptions::from_env`], preferring the CPU adapter and turning on validation.
    pub fn for_tests() -> GpuOptions {
        GpuOptions { prefer_cpu: true, validation: true, ..GpuOptions::from_env() }
    }
}

/// One line about an adapter, for listings and errors.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} ({}, {}, {})", self.name, self.backend, self.device_type, self.driver)
    }
}

fn summary(info: &wgpu::AdapterInfo) -> AdapterSummary {
    AdapterSummary {
        name: info.name.clone(),
        backend: format!("{:?}", info.backend),
        device_type: format!("{:?}", info.device_type),
        driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
    }
}

#[derive(Default)]
struct Shared {
    lost: Option<String>,
    errors: Vec<(bool, String)>,
}

/// A device and queue on the chosen adapter. Cheap to clone (the wgpu handles are shared).
#[derive(Clone)]
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    features: wgpu::Features,
    timeout: Duration,
    memory_budget: u64,
    sampling: Sampling,
    shared: Arc<Mutex<Shared>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext").field("adapter", &summary(&self.info)).finish_non_exhaustive()
    }
}

fn type_rank(t: wgpu::DeviceType, prefer_cpu: bool) -> u32 {
    use wgpu::DeviceType::*;
    let r = match t {
        DiscreteGpu => 0,
        IntegratedGpu => 1,
        VirtualGpu => 2,
        Cpu => 3,
        Other => 4,
    };
    if prefer_cpu && t == Cpu { 0 } else { r + 1 }
}

fn backend_rank(b: wgpu::Backend) -> u32 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        wgpu::Backend::Gl => 1,
        _ => 2,
    }
}

fn env_u64(name: &str) -> Option<u64> {
    std::env::var(name).ok().and_then(|s| s.trim().parse().ok())
}

/// MemAvailable from /proc/meminfo (Linux), in bytes.
pub(crate) fn available_system_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

impl GpuContext {
    /// A context on the adapter chosen by the environment (`MMVI_ADAPTER`).
    pub fn new() -> Result<GpuContext> {
        GpuContext::with_options(&GpuOptions::from_env())
    }

    /// Every adapter wgpu finds, in preference order.
    pub fn list_adapters() -> Vec<AdapterSummary> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        adapters.sort_by_key(|a| {
            let i = a.get_info();
            (type_rank(i.device_type, false), backend_rank(i.backend))
        });
        adapters.iter().map(|a| summary(&a.get_info())).collect()
    }

    pub fn with_options(opts: &GpuOptions) -> Result<GpuContext> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        if opts.validation {
            desc.flags |= wgpu::InstanceFlags::VALIDATION;
        }
        let instance = wgpu::Instance::new(desc);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        if adapters.is_empty() {
            return Err(RenderError::NoAdapter {
                detail: " (wgpu enumerated no Vulkan, GL, Metal or DX12 adapter)".into(),
            });
        }
        adapters.sort_by_key(|a| {
            let i = a.get_info();
            (type_rank(i.device_type, opts.prefer_cpu), backend_rank(i.backend))
        });
        let adapter = match &opts.adapter {
            Some(wanted) => {
                let w = wanted.to_lowercase();
                let found = adapters.iter().position(|a| {
                    let i = a.get_info();
                    i.name.to_lowercase().contains(&w) || i.driver.to_lowercase().contains(&w)
                });
                match found {
                    Some(i) => adapters.swap_remove(i),
                    None => {
                        let available = adapters
                            .iter()
                            .map(|a| summary(&a.get_info()).to_string())
                            .collect::<Vec<_>>()
                            .join("; ");
                        return Err(RenderError::AdapterNotFound { wanted: wanted.clone(), available });
                    }
                }
            }
            None => adapters.swap_remove(0),
        };
        let info = adapter.get_info();
        let wanted_features = wgpu::Features::SHADER_FLOAT32_ATOMIC
            | wgpu::Features::TIMESTAMP_QUERY
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS
            | wgpu::Features::TEXTURE_FORMAT_16BIT_NORM;
        let features = adapter.features() & wanted_features;
        // The raw textures are r16unorm, rg16unorm or rgba16unorm (by the modalities packed).
        let filterable_16bit = features.contains(wgpu::Features::TEXTURE_FORMAT_16BIT_NORM)
            && [
                wgpu::TextureFormat::R16Unorm,
                wgpu::TextureFormat::Rg16Unorm,
                wgpu::TextureFormat::Rgba16Unorm,
            ]
            .iter()
            .all(|&f| {
                adapter
                    .get_texture_format_features(f)
                    .flags
                    .contains(wgpu::TextureFormatFeatureFlags::FILTERABLE)
            });
        let sampling = match opts.sampling {
            Some(Sampling::Filtered) if !filterable_16bit => {
                return Err(RenderError::RequestDevice {
                    adapter: info.name.clone(),
                    message: "sampling `filtered` needs filterable r16unorm, rg16unorm and rgba16unorm (TEXTURE_FORMAT_16BIT_NORM)"
                        .into(),
                });
            }
            Some(s) => s,
            None if filterable_16bit => Sampling::Filtered,
            None => Sampling::Manual,
        };
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("GpuContext::device"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| RenderError::RequestDevice { adapter: info.name.clone(), message: e.to_string() })?;

        let shared = Arc::new(Mutex::new(Shared::default()));
        {
            let s = shared.clone();
            device.set_device_lost_callback(move |reason, message| {
                if let Ok(mut s) = s.lock() {
                    s.lost = Some(format!("{reason:?}: {message}"));
                }
            });
            let s = shared.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                let oom = matches!(e, wgpu::Error::OutOfMemory { .. });
                tracing::error!("uncaptured wgpu error: {e}");
                if let Ok(mut s) = s.lock() {
                    s.errors.push((oom, e.to_string()));
                }
            }));
        }
        let timeout = opts.timeout.unwrap_or_else(|| {
            Duration::from_secs(env_u64("MMVI_GPU_TIMEOUT_SECS").unwrap_or(DEFAULT_TIMEOUT_SECS))
        });
        let memory_budget = opts
            .memory_budget
            .or_else(|| env_u64("MMVI_GPU_MEMORY_MB").map(|m| m << 20))
            .unwrap_or_else(|| match info.device_type {
                wgpu::DeviceType::Cpu | wgpu::DeviceType::IntegratedGpu => {
                    available_system_memory().map(|b| b / 2).unwrap_or(DEFAULT_DISCRETE_BUDGET_MIB << 20)
                }
                _ => DEFAULT_DISCRETE_BUDGET_MIB << 20,
            });
        tracing::info!(
            adapter = %summary(&info),
            float32_atomics = features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC),
            sampling = sampling.name(),
            "GPU context"
        );
        Ok(GpuContext { device, queue, info, limits, features, timeout, memory_budget, sampling, shared })
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    /// The GPU objects and bytes alive on the device, as wgpu counts them (its `counters`
    /// feature): what the memory test and `GET /metrics` watch for growth.
    pub fn live_objects(&self) -> LiveGpuObjects {
        let c = self.device.get_internal_counters().hal;
        let n = |v: isize| v.max(0) as u64;
        LiveGpuObjects {
            buffers: n(c.buffers.read()),
            textures: n(c.textures.read()),
            bind_groups: n(c.bind_groups.read()),
            query_sets: n(c.query_sets.read()),
            buffer_bytes: n(c.buffer_memory.read()),
            texture_bytes: n(c.texture_memory.read()),
        }
    }

    /// The adapter's name (e.g. `llvmpipe (LLVM 15.0.6, 256 bits)`).
    pub fn adapter_name(&self) -> &str {
        &self.info.name
    }

    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    pub fn adapter_summary(&self) -> AdapterSummary {
        summary(&self.info)
    }

    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    pub fn features(&self) -> wgpu::Features {
        self.features
    }

    /// Whether `SHADER_FLOAT32_ATOMIC` was requested and granted (float `atomicAdd` on storage).
    pub fn has_float32_atomics(&self) -> bool {
        self.features.contains(wgpu::Features::SHADER_FLOAT32_ATOMIC)
    }

    /// Whether timestamp queries are available.
    pub fn has_timestamps(&self) -> bool {
        self.features.contains(wgpu::Features::TIMESTAMP_QUERY)
    }

    /// How the raw-volume passes sample the modalities on this adapter.
    pub fn sampling(&self) -> Sampling {
        self.sampling
    }

    /// Budget for volume data in bytes.
    pub fn memory_budget(&self) -> u64 {
        self.memory_budget
    }

    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Destroys the device, as a driver reset would: every later call reports
    /// [`RenderError::DeviceLost`]. For tests of the recovery path.
    #[doc(hidden)]
    pub fn simulate_device_loss(&self) {
        self.device.destroy();
        let _ = self.device.poll(wgpu::PollType::Poll);
        if let Ok(mut s) = self.shared.lock() {
            s.lost.get_or_insert_with(|| "Destroyed: simulated device loss".into());
        }
    }

    /// `Err(DeviceLost)` once the device is gone.
    pub fn check_lost(&self) -> Result<()> {
        let s =
            self.shared.lock().map_err(|_| RenderError::DeviceLost { reason: "state poisoned".into() })?;
        match &s.lost {
            Some(reason) => Err(RenderError::DeviceLost { reason: reason.clone() }),
            None => Ok(()),
        }
    }

    /// Takes the errors wgpu reported outside error scopes since the last call; the first one
    /// becomes an error naming `what`.
    pub fn take_errors(&self, what: &str) -> Result<()> {
        self.check_lost()?;
        let errors = match self.shared.lock() {
            Ok(mut s) => std::mem::take(&mut s.errors),
            Err(_) => return Err(RenderError::DeviceLost { reason: "state poisoned".into() }),
        };
        match errors.into_iter().next() {
            None => Ok(()),
            Some((true, message)) => Err(RenderError::GpuOutOfMemory { what: what.into(), message }),
            Some((false, message)) => Err(RenderError::Gpu { what: what.into(), message }),
        }
    }

    /// Runs `f` inside out-of-memory and validation error scopes; an error in either becomes
    /// a `RenderError` naming `what`.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let value = f();
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        self.check_lost()?;
        if let Some(e) = o {
            return Err(RenderError::GpuOutOfMemory { what: what.into(), message: e.to_string() });
        }
        if let Some(e) = v {
            return Err(RenderError::Gpu { what: what.into(), message: e.to_string() });
        }
        Ok(value)
    }

    /// Blocks until `submission` is done, at most the context's timeout.
    pub fn wait(&self, submission: wgpu::SubmissionIndex, what: &str) -> Result<()> {
        let r = self
            .device
            .poll(wgpu::PollType::Wait { submission_index: Some(submission), timeout: Some(self.timeout) });
        self.check_lost()?;
        match r {
            Ok(_) => self.take_errors(what),
            Err(wgpu::PollError::Timeout) => {
                Err(RenderError::Timeout { what: what.into(), secs: self.timeout.as_secs() })
            }
            Err(e) => Err(RenderError::Gpu { what: what.into(), message: e.to_string() }),
        }
    }

    /// Checks that a volume of `dims` with `modalities` channels taking `bytes_per_voxel`
    /// bytes per voxel in all fits the adapter's 3D texture limit and the memory budget.
    pub fn check_volume_fits(&self, dims: [usize; 3], modalities: usize, bytes_per_voxel: u64) -> Result<()> {
        let limit = self.limits.max_texture_dimension_3d;
        if dims.iter().any(|&d| d == 0 || d > limit as usize) {
            return Err(RenderError::DimsTooLarge { dims, limit });
        }
        let voxels = dims.iter().map(|&d| d as u64).product::<u64>();
        let needed = voxels.saturating_mul(bytes_per_voxel);
        if needed > self.memory_budget {
            return Err(RenderError::OverMemoryBudget {
                needed_mib: needed as f64 / (1u64 << 20) as f64,
                budget_mib: self.memory_budget as f64 / (1u64 << 20) as f64,
                dims,
                modalities,
            });
        }
        Ok(())
    }

    /// Maps readback buffers whose copies were submitted, waits for the GPU (up to the poll
    /// timeout) and returns each buffer's bytes, unmapping it again. `what` names the frame
    /// in errors ("the frame", "the deferred frame").
    pub fn read_buffers(&self, bufs: &[&wgpu::Buffer], what: &str) -> Result<Vec<Vec<u8>>> {
        let (tx, rx) = mpsc::channel();
        for (i, b) in bufs.iter().enumerate() {
            let tx = tx.clone();
            b.map_async(wgpu::MapMode::Read, .., move |r| {
                let _ = tx.send((i, r.is_ok()));
            });
        }
        drop(tx);
        let r = self
            .device()
            .poll(wgpu::PollType::Wait { submission_index: None, timeout: Some(self.timeout()) });
        self.check_lost()?;
        if let Err(wgpu::PollError::Timeout) = r {
            return Err(RenderError::Timeout {
                what: format!("reading {what} back"),
                secs: self.timeout().as_secs(),
            });
        }
        let results: Vec<(usize, bool)> = rx.iter().collect();
        if results.len() != bufs.len() || results.iter().any(|(_, ok)| !ok) {
            let mapping = format!("mapping {what}'s buffers");
            self.take_errors(&mapping)?;
            return Err(RenderError::Gpu { what: mapping, message: "map_async failed".into() });
        }
        let mut out = Vec::with_capacity(bufs.len());
        for b in bufs {
            let view = b.get_mapped_range(..).map_err(|e| RenderError::Gpu {
                what: format!("reading {what} back"),
                message: e.to_string(),
            })?;
            out.push(view.to_vec());
            drop(view);
            b.unmap();
        }
        Ok(out)
    }

    /// Checks a storage buffer size against `max_storage_buffer_binding_size` and
    /// `max_buffer_size`.
    pub fn check_buffer(&self, what: &str, bytes: u64) -> Result<()> {
        let binding = self.limits.max_storage_buffer_binding_size;
        if bytes > binding {
            return Err(RenderError::BufferTooLarge {
                what: what.into(),
                bytes,
                limit: binding,
                limit_name: "max_storage_buffer_binding_size",
            });
        }
        if bytes > self.limits.max_buffer_size {
            return Err(RenderError::BufferTooLarge {
                what: what.into(),
                bytes,
                limit: self.limits.max_buffer_size,
                limit_name: "max_buffer_size",
            });
        }
        Ok(())
    }
}
