//! Which renderer draws: `--backend auto | gpu | cpu` (env `MMVI_BACKEND`, config key
//! `backend`). `auto` takes a hardware GPU where wgpu finds one and the native CPU backend
//! ([`super::cpu`]) where the only adapters are software ones (llvmpipe, SwiftShader, WARP)
//! or there are none; the choice comes with its reason, for logs, `/api/health`, stats and
//! frame headers. [`AnyRenderer`] is the one renderer type the CLI drives.

use serde::{Deserialize, Serialize};

use super::cpu::CpuRenderer;
use super::deferred::DeferredOptions;
use super::gpu::AdapterSummary;
use super::{Algorithm, Frame, GpuContext, GpuOptions, Renderer, Result, Scene, VolumeHandle};
use crate::transform::ClusteredVolume;
use crate::volume::ResampledVolume;

/// What the user asked for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// A hardware GPU if there is one, else the CPU backend.
    #[default]
    Auto,
    /// The wgpu renderer on the adapter `MMVI_ADAPTER` names (or the best one), software
    /// adapters included.
    Gpu,
    /// The native CPU backend (no wgpu device).
    Cpu,
}

impl BackendChoice {
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Gpu => "gpu",
            BackendChoice::Cpu => "cpu",
        }
    }

    /// `MMVI_BACKEND`, else `auto`. An unparsable value is an error naming it.
    pub fn from_env() -> std::result::Result<BackendChoice, String> {
        match std::env::var("MMVI_BACKEND") {
            Ok(v) if !v.trim().is_empty() => v.parse().map_err(|e| format!("MMVI_BACKEND: {e}")),
            _ => Ok(BackendChoice::Auto),
        }
    }
}

impl std::fmt::Display for BackendChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "auto" => Ok(BackendChoice::Auto),
            "gpu" => Ok(BackendChoice::Gpu),
            "cpu" => Ok(BackendChoice::Cpu),
            other => Err(format!("unknown backend `{other}` (auto, gpu, cpu)")),
        }
    }
}

/// The backend that draws.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    Gpu,
    Cpu,
}

impl BackendKind {
    pub fn name(self) -> &'static str {
        match self {
            BackendKind::Gpu => "gpu",
            BackendKind::Cpu => "cpu",
        }
    }
}

impl std::fmt::Display for BackendKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Whether an adapter is a software rasterizer (the CPU pretending to be a GPU).
pub fn is_software(a: &AdapterSummary) -> bool {
    let name = format!("{} {}", a.name, a.driver).to_lowercase();
    a.device_type == "Cpu"
        || ["llvmpipe", "lavapipe", "swiftshader", "warp", "microsoft basic render", "softpipe"]
            .iter()
            .any(|s| name.contains(s))
}

/// What `choice` means on this machine, and why: `(kind, reason)`. Looks at the adapters
/// wgpu lists (no device is created); `adapter` is `MMVI_ADAPTER` (a name to match).
pub fn resolve(choice: BackendChoice, adapter: Option<&str>) -> (BackendKind, String) {
    match choice {
        BackendChoice::Gpu => (BackendKind::Gpu, "asked for (backend = gpu)".into()),
        BackendChoice::Cpu => (BackendKind::Cpu, "asked for (backend = cpu)".into()),
        BackendChoice::Auto => resolve_auto(&GpuContext::list_adapters(), adapter),
    }
}

/// `auto` over a list of adapters (preference order) and an optional `MMVI_ADAPTER`.
pub fn resolve_auto(adapters: &[AdapterSummary], wanted: Option<&str>) -> (BackendKind, String) {
    let matches = |a: &&AdapterSummary| match wanted {
        Some(w) => {
            let w = w.to_lowercase();
            a.name.to_lowercase().contains(&w) || a.driver.to_lowercase().contains(&w)
        }
        None => true,
    };
    let candidates: Vec<&AdapterSummary> = adapters.iter().filter(matches).collect();
    if let Some(hw) = candidates.iter().find(|a| !is_software(a)) {
        return (BackendKind::Gpu, format!("auto: hardware adapter {hw}"));
    }
    let why = match (candidates.first(), wanted) {
        (Some(sw), Some(w)) => format!("auto: MMVI_ADAPTER={w:?} picks the software adapter {sw}"),
        (Some(sw), None) => format!("auto: the only adapters are software ones ({sw})"),
        (None, Some(w)) => format!("auto: MMVI_ADAPTER={w:?} matches no adapter"),
        (None, None) => "auto: wgpu finds no adapter".into(),
    };
    (BackendKind::Cpu, why)
}

/// The GPU or the CPU renderer, behind one surface (what the CLI commands use).
#[allow(clippy::large_enum_variant)] // one per process
pub enum AnyRenderer {
    Gpu(Renderer),
    Cpu(CpuRenderer),
}

impl AnyRenderer {
    /// The renderer of `kind` (a GPU context from `options` for `gpu`).
    pub fn new(kind: BackendKind, options: &GpuOptions) -> Result<AnyRenderer> {
        Ok(match kind {
            BackendKind::Gpu => AnyRenderer::Gpu(Renderer::new(&GpuContext::with_options(options)?)?),
            BackendKind::Cpu => AnyRenderer::Cpu(CpuRenderer::new()),
        })
    }

    pub fn kind(&self) -> BackendKind {
        match self {
            AnyRenderer::Gpu(_) => BackendKind::Gpu,
            AnyRenderer::Cpu(_) => BackendKind::Cpu,
        }
    }

    /// The adapter the frames name.
    pub fn adapter(&self) -> String {
        match self {
            AnyRenderer::Gpu(r) => r.context().adapter_summary().to_string(),
            AnyRenderer::Cpu(r) => r.adapter().to_string(),
        }
    }

    pub fn upload(&mut self, id: &str, v: &ResampledVolume) -> Result<VolumeHandle> {
        match self {
            AnyRenderer::Gpu(r) => r.upload(id, v),
            AnyRenderer::Cpu(r) => r.upload(id, v),
        }
    }

    pub fn upload_clustered(&mut self, id: &str, v: &ClusteredVolume) -> Result<VolumeHandle> {
        match self {
            AnyRenderer::Gpu(r) => r.upload_clustered(id, v),
            AnyRenderer::Cpu(r) => r.upload_clustered(id, v),
        }
    }

    pub fn upload_with_clusters(
        &mut self,
        id: &str,
        raw: &ResampledVolume,
        clustered: &ClusteredVolume,
    ) -> Result<VolumeHandle> {
        match self {
            AnyRenderer::Gpu(r) => r.upload_with_clusters(id, raw, clustered),
            AnyRenderer::Cpu(r) => r.upload_with_clusters(id, raw, clustered),
        }
    }

    pub fn release(&mut self, h: &VolumeHandle) -> bool {
        match self {
            AnyRenderer::Gpu(r) => r.release(h),
            AnyRenderer::Cpu(r) => r.release(h),
        }
    }

    pub fn set_deferred_options(&mut self, o: DeferredOptions) -> Result<()> {
        match self {
            AnyRenderer::Gpu(r) => r.set_deferred_options(o),
            AnyRenderer::Cpu(r) => r.set_deferred_options(o),
        }
    }

    pub fn render(&mut self, h: &VolumeHandle, s: &Scene, a: Algorithm, w: u32, ht: u32) -> Result<Frame> {
        match self {
            AnyRenderer::Gpu(r) => r.render(h, s, a, w, ht),
            AnyRenderer::Cpu(r) => r.render(h, s, a, w, ht),
        }
    }

    pub fn render_linear(
        &mut self,
        h: &VolumeHandle,
        s: &Scene,
        a: Algorithm,
        w: u32,
        ht: u32,
    ) -> Result<Frame> {
        match self {
            AnyRenderer::Gpu(r) => r.render_linear(h, s, a, w, ht),
            AnyRenderer::Cpu(r) => r.render_linear(h, s, a, w, ht),
        }
    }

    /// Bytes held: GPU memory, or the CPU backend's memory.
    pub fn gpu_bytes(&self) -> u64 {
        match self {
            AnyRenderer::Gpu(r) => r.gpu_bytes(),
            AnyRenderer::Cpu(r) => r.gpu_bytes(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn adapter(name: &str, device_type: &str) -> AdapterSummary {
        AdapterSummary {
            name: name.into(),
            backend: "Vulkan".into(),
            device_type: device_type.into(),
            driver: String::new(),
        }
    }

    #[test]
    fn auto_takes_hardware_else_cpu() {
        let lavapipe = adapter("llvmpipe (LLVM 15.0.6, 256 bits)", "Cpu");
        let nvidia = adapter("NVIDIA H100", "DiscreteGpu");
        assert_eq!(resolve_auto(&[], None).0, BackendKind::Cpu);
        assert_eq!(resolve_auto(std::slice::from_ref(&lavapipe), None).0, BackendKind::Cpu);
        let both = [nvidia.clone(), lavapipe.clone()];
        let (k, why) = resolve_auto(&both, None);
        assert_eq!(k, BackendKind::Gpu);
        assert!(why.contains("H100"), "{why}");
        // MMVI_ADAPTER naming the software adapter means the CPU backend.
        let (k, why) = resolve_auto(&both, Some("llvmpipe"));
        assert_eq!(k, BackendKind::Cpu);
        assert!(why.contains("MMVI_ADAPTER"), "{why}");
        // SwiftShader / WARP report themselves by name even where the type is not Cpu.
        assert!(is_software(&adapter("SwiftShader Device (Subzero)", "Other")));
        assert!(is_software(&adapter("Microsoft Basic Render Driver", "Other")));
        assert!(!is_software(&nvidia));
    }

    #[test]
    fn choices_parse_and_name_bad_values() {
        assert_eq!("CPU".parse::<BackendChoice>(), Ok(BackendChoice::Cpu));
        assert_eq!(" auto ".parse::<BackendChoice>(), Ok(BackendChoice::Auto));
        let e = "tpu".parse::<BackendChoice>().unwrap_err();
        assert!(e.contains("tpu") && e.contains("auto, gpu, cpu"), "{e}");
        assert_eq!(resolve(BackendChoice::Cpu, None).0, BackendKind::Cpu);
    }
}
