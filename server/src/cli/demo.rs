//! `mmvi demo`: the procedural phantom; `--export DIR` writes it as NRRD files plus a manifest.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use clap::Args;

use crate::volume::manifest::{ManifestEntry, write_manifest};
use crate::volume::nrrd::write_nrrd;
use crate::volume::{MultiVolume, phantom};

#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Edge length of the phantom in voxels.
    #[arg(long, default_value_t = phantom::DEFAULT_DEMO_SIZE as u64, value_parser = clap::value_parser!(u64).range(2..=1024))]
    pub demo_size: u64,
    /// Write the phantom as one NRRD file per modality plus `manifest.toml` into this folder.
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let t = Instant::now();
    let volume = phantom::phantom(args.demo_size as usize);
    let build_s = t.elapsed().as_secs_f64();
    if let Some(dir) = &args.export {
        return export(&volume, dir);
    }
    println!(
        "phantom {n}³ voxels, 1 mm isotropic, centred at the origin, built in {build_s:.3} s:",
        n = args.demo_size
    );
    for m in &volume.modalities {
        println!(
            "  {:<8} {:<4} {:>6} .. {:<6} {}",
            m.name,
            m.voxel_type().name(),
            m.value_range[0],
            m.value_range[1],
            if m.labels { "labels" } else { m.unit.as_deref().unwrap_or("") }
        );
    }
    println!("write it as NRRD files plus a manifest with `mmvi demo --export DIR`");
    Ok(())
}

/// Writes each modality as `DIR/<name>.nrrd` and `DIR/manifest.toml` naming them (relative
/// paths, labels flagged), so `mmvi info --manifest DIR/manifest.toml` reads the phantom back.
fn export(volume: &MultiVolume, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create the folder", dir.display()))?;
    let mut entries = Vec::with_capacity(volume.modalities.len());
    for m in &volume.modalities {
        let file = format!("{}.nrrd", m.name);
        let path = dir.join(&file);
        write_nrrd(&path, m).with_context(|| format!("writing modality `{}`", m.name))?;
        println!("wrote {}", path.display());
        entries.push(ManifestEntry {
            name: m.name.clone(),
            path: PathBuf::from(file),
            labels: m.labels,
            window: m.window,
            ..Default::default()
        });
    }
    let manifest = dir.join("manifest.toml");
    write_manifest(&manifest, &volume.name, &entries).context("writing the manifest")?;
    println!("wrote {}", manifest.display());
    Ok(())
}
