//! Where a command's data set comes from: `--demo`, `--manifest M`, `--volume F.mmvi` or files.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;

use crate::volume::{self, MultiVolume, ReadOptions, ResampledVolume, phantom, resample};

#[derive(Debug, Clone, Args)]
pub struct SourceArgs {
    /// Use the built-in procedural phantom.
    #[arg(long, conflicts_with_all = ["manifest", "files"])]
    pub demo: bool,
    /// Edge length of the demo phantom in voxels.
    #[arg(long, default_value_t = phantom::DEFAULT_DEMO_SIZE as u64, value_parser = clap::value_parser!(u64).range(2..=1024))]
    pub demo_size: u64,
    /// A TOML manifest naming the modalities' files.
    #[arg(long, conflicts_with = "files")]
    pub manifest: Option<PathBuf>,
    /// Voxel budget of the reference grid.
    #[arg(long, default_value_t = resample::DEFAULT_MAX_VOXELS)]
    pub max_voxels: u64,
    /// Spacing in mm for files that carry none (TIFF, raw), as X,Y,Z.
    #[arg(long, value_delimiter = ',', num_args = 3)]
    pub spacing: Option<Vec<f64>>,
    /// OME-Zarr: the multiscale level to read (0 = finest); default: the finest whose voxels
    /// fit `--max-voxels`.
    #[arg(long)]
    pub level: Option<usize>,
    /// OME-Zarr: the time point to read from an image with a `t` axis.
    #[arg(long)]
    pub time: Option<u64>,
    /// Volume files, one modality each (an OME-Zarr folder: one per channel).
    #[arg(value_name = "FILE")]
    pub files: Vec<PathBuf>,
}

impl SourceArgs {
    /// Loads the modalities as read from their files (not yet resampled).
    pub fn load(&self) -> anyhow::Result<MultiVolume> {
        if self.demo {
            return Ok(phantom::phantom(self.demo_size as usize));
        }
        if let Some(m) = &self.manifest {
            if self.level.is_some() || self.time.is_some() {
                bail!(
                    "--level and --time are for OME-Zarr files on the command line; a manifest gives `level` and `time` per entry"
                );
            }
            return Ok(volume::manifest::load_manifest(m, self.max_voxels)?);
        }
        if self.files.is_empty() {
            bail!("no data: give --demo, --manifest M or one or more volume files");
        }
        let spacing = self.spacing.as_ref().map(|s| [s[0], s[1], s[2]]);
        let mut modalities = Vec::new();
        for f in &self.files {
            let opts = ReadOptions {
                spacing,
                max_voxels: Some(self.max_voxels),
                level: self.level,
                time: self.time,
                ..Default::default()
            };
            modalities.extend(volume::read_modalities(f, &opts)?);
        }
        if modalities.len() > volume::MAX_MODALITIES {
            bail!("{} modalities; at most {} are allowed", modalities.len(), volume::MAX_MODALITIES);
        }
        let name = modalities.first().map(|m| m.name.clone()).unwrap_or_default();
        Ok(MultiVolume { name, modalities })
    }

    /// Loads and resamples onto the reference grid.
    pub fn load_resampled(&self) -> anyhow::Result<ResampledVolume> {
        Ok(self.load_resampled_with_label_names()?.0)
    }

    /// [`Self::load_resampled`], plus the label names of the modalities that have them
    /// (resampled channels carry none).
    pub fn load_resampled_with_label_names(
        &self,
    ) -> anyhow::Result<(ResampledVolume, Vec<(String, volume::label_names::LabelNames)>)> {
        let v = self.load()?;
        let names = v.label_names();
        let r = resample::to_reference(&v, self.max_voxels).context("resampling onto the reference grid")?;
        Ok((r, names))
    }
}
