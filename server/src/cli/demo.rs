//! `mmvi demo`: the procedural phantom; `--export DIR` writes it as NRRD files plus a manifest.

use std::path::PathBuf;
use std::time::Instant;

use clap::Args;

use crate::volume::phantom;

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
        anyhow::bail!(
            "{}: exporting needs the NRRD writer of the readers work (not merged yet)",
            dir.display()
        );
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
