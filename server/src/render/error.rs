//! Errors of the renderers. Every variant carries the numbers that explain it.

use super::Algorithm;

#[derive(Debug, Clone, thiserror::Error)]
pub enum RenderError {
    #[error(
        "no GPU adapter found{detail}. Without a GPU, install Mesa's Vulkan CPU driver (lavapipe): \
         `apt-get install mesa-vulkan-drivers` on Debian/Ubuntu (scripts/install-deps does it)"
    )]
    NoAdapter { detail: String },
    #[error("MMVI_ADAPTER={wanted:?} matches no adapter; available: {available}")]
    AdapterNotFound { wanted: String, available: String },
    #[error("requesting a device from adapter `{adapter}` failed: {message}")]
    RequestDevice { adapter: String, message: String },
    #[error("volume dims {dims:?} exceed the adapter's max_texture_dimension_3d of {limit}")]
    DimsTooLarge { dims: [usize; 3], limit: u32 },
    #[error(
        "volume needs {needed_mib:.1} MiB of GPU memory ({modalities} modalities of {dims:?} voxels), \
         more than the budget of {budget_mib:.1} MiB (set MMVI_GPU_MEMORY_MB to change it)"
    )]
    OverMemoryBudget { needed_mib: f64, budget_mib: f64, dims: [usize; 3], modalities: usize },
    #[error("{what} needs a buffer of {bytes} bytes; the adapter allows {limit} ({limit_name})")]
    BufferTooLarge { what: String, bytes: u64, limit: u64, limit_name: &'static str },
    #[error("volume has {count} modalities; the renderer binds at most {max}")]
    TooManyModalities { count: usize, max: usize },
    #[error("invalid volume: {message}")]
    InvalidVolume { message: String },
    #[error("scene: {field}{}{message}", if .field.is_empty() { "" } else { ": " })]
    Scene { field: String, message: String },
    #[error("image size {width}x{height} is out of range: each side must be in 1..={max}")]
    ImageSize { width: u32, height: u32, max: u32 },
    #[error(
        "algorithm `{algorithm}` is not available in this renderer (the CPU renderer draws `reference` and `standard` only)"
    )]
    NotAvailable { algorithm: Algorithm },
    #[error("volume handle `{id}` is not loaded in this renderer (released, or from another one)")]
    UnknownVolume { id: String },
    #[error("the GPU device was lost ({reason}); recreate the GpuContext and the Renderer")]
    DeviceLost { reason: String },
    #[error("the GPU did not finish {what} within {secs} s (MMVI_GPU_TIMEOUT_SECS raises the limit)")]
    Timeout { what: String, secs: u64 },
    #[error("the GPU ran out of memory while {what}: {message}")]
    GpuOutOfMemory { what: String, message: String },
    #[error("GPU error while {what}: {message}")]
    Gpu { what: String, message: String },
    /// The caller's [`CancelToken`](super::CancelToken) stopped the frame between two slices.
    #[error("{what}: stopped ({reason})")]
    Cancelled { what: String, reason: String },
}

impl RenderError {
    /// Whether the context is gone and must be recreated (`GpuContext::new`, `Renderer::new`,
    /// and every volume uploaded again).
    pub fn is_device_lost(&self) -> bool {
        matches!(self, RenderError::DeviceLost { .. })
    }

    /// Whether the frame was stopped by its [`CancelToken`](super::CancelToken).
    pub fn is_cancelled(&self) -> bool {
        matches!(self, RenderError::Cancelled { .. })
    }

    /// Whether the request itself was bad (scene, size, volume) rather than the GPU.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            RenderError::Scene { .. }
                | RenderError::ImageSize { .. }
                | RenderError::NotAvailable { .. }
                | RenderError::UnknownVolume { .. }
                | RenderError::DimsTooLarge { .. }
                | RenderError::OverMemoryBudget { .. }
                | RenderError::BufferTooLarge { .. }
                | RenderError::TooManyModalities { .. }
                | RenderError::InvalidVolume { .. }
        )
    }
}

pub type Result<T, E = RenderError> = std::result::Result<T, E>;
