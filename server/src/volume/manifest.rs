//! The TOML manifest that makes one multimodal data set out of files.
//!
//! ```toml
//! name = "colin27"
//!
//! [[modality]]
//! name = "T1"
//! path = "ch2.nii.gz"          # relative to the manifest
//! window = [0.0, 200.0]        # optional, raw units
//!
//! [[modality]]
//! name = "atlas"
//! path = "aal.nii.gz"
//! labels = true
//! label_names = "aal.txt"      # optional: a lookup table (.txt, .csv, .ctbl), relative to
//!                              # the manifest, or inline: label_names = { 1 = "Precentral_L" };
//!                              # without it, a table beside the file with its stem (aal.txt)
//!
//! [[modality]]
//! name = "scan"
//! path = "scan.bin"            # raw voxels described inline (no sidecar needed)
//! dims = [64, 64, 32]
//! type = "u16"
//! endian = "little"
//! spacing = [0.5, 0.5, 1.0]    # also for TIFF stacks
//! origin = [0.0, 0.0, 0.0]
//!
//! [[modality]]
//! name = "cells"
//! path = "cells.ome.zarr"      # an OME-Zarr folder: one modality per channel (cells-DAPI, ...)
//! channel = "DAPI"             # optional: only this channel (index or omero label)
//! level = 1                    # optional: this multiscale level (default: finest that fits)
//! time = 0                     # optional: the time point (needed with a time axis)
//! ```

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::label_names::{LabelNames, check_inline, read_label_table, table_beside};
use super::raw::RawSpec;
use super::read::{check_spacing, check_window, file_stem, write_atomic};
use super::{LoadLimits, MultiVolume, ReadOptions, Result, VolumeError};

/// Largest manifest we read.
const MAX_MANIFEST_BYTES: u64 = 1 << 20;

/// One modality of a manifest, as [`write_manifest`] writes it (and [`parse_manifest`] reads
/// it, together with any inline raw description).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ManifestEntry {
    pub name: String,
    /// The file, relative to the manifest (or absolute).
    pub path: PathBuf,
    pub labels: bool,
    /// Explicit window in raw units.
    pub window: Option<[f64; 2]>,
    /// Spacing in mm for files that carry none (TIFF, raw).
    pub spacing: Option<[f64; 3]>,
    /// Names of a label modality's labels given inline (`label_names = { 1 = "..." }`).
    pub label_names: Option<LabelNames>,
    /// A lookup table of a label modality's names (`label_names = "aal.txt"`), relative to
    /// the manifest (or absolute).
    pub label_table: Option<PathBuf>,
}

/// A parsed and checked manifest (files not yet read).
#[derive(Clone, Debug, PartialEq)]
pub struct Manifest {
    pub name: String,
    pub modalities: Vec<ManifestModality>,
}

/// One entry of a parsed manifest.
#[derive(Clone, Debug, PartialEq)]
pub struct ManifestModality {
    pub entry: ManifestEntry,
    /// The file's path resolved against the manifest's folder.
    pub resolved_path: PathBuf,
    /// Raw description given inline (`dims`, `type`, `endian`, `origin` and `spacing`).
    pub raw: Option<RawSpec>,
    /// `series`: which series of a DICOM folder (UID or description).
    pub series: Option<String>,
    /// `channel`, `level`, `time`: an OME-Zarr image's channel (index or label), multiscale
    /// level and time point.
    pub channel: Option<String>,
    pub level: Option<usize>,
    pub time: Option<u64>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct ManifestToml {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    #[serde(default)]
    modality: Vec<EntryToml>,
}

#[derive(Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct EntryToml {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    name: Option<String>,
    path: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    window: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "is_false")]
    labels: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    spacing: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    label_names: Option<LabelNamesToml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    dims: Option<[u64; 3]>,
    #[serde(default, rename = "type", skip_serializing_if = "Option::is_none")]
    voxel_type: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    endian: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    origin: Option<[f64; 3]>,
    /// A DICOM folder's series: Series Instance UID or Series Description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    series: Option<String>,
    /// An OME-Zarr image's channel (index or `omero` label); without it every channel is a
    /// modality (named `NAME-LABEL`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    channel: Option<ChannelToml>,
    /// An OME-Zarr multiscale level (0 = finest); without it, the finest that fits.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    level: Option<usize>,
    /// An OME-Zarr image's time point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    time: Option<u64>,
}

/// `channel`: an index or a label.
#[derive(Debug, Deserialize, Serialize)]
#[serde(untagged)]
enum ChannelToml {
    Index(u64),
    Label(String),
}

/// `label_names`: a lookup table's path, or the names inline (label value → name).
#[derive(Debug, Deserialize, Serialize)]
#[serde(untagged)]
enum LabelNamesToml {
    File(String),
    Inline(BTreeMap<String, String>),
}

fn is_false(b: &bool) -> bool {
    !*b
}

fn manifest_err(path: &Path, message: impl Into<String>) -> VolumeError {
    VolumeError::Manifest { path: path.to_path_buf(), message: message.into() }
}

/// Parses and checks manifest `text`; `path` is the manifest (for messages and to resolve the
/// files' paths). Does not read the files.
pub fn parse_manifest(path: &Path, text: &str) -> Result<Manifest> {
    let doc: ManifestToml =
        toml::from_str(text).map_err(|e| manifest_err(path, e.to_string().trim_end().to_string()))?;
    if doc.modality.is_empty() {
        return Err(manifest_err(path, "no modalities: add at least one [[modality]] with a `path`"));
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = doc.name.clone().unwrap_or_else(|| file_stem(path));
    let mut seen = HashSet::new();
    let mut modalities = Vec::new();
    for (i, e) in doc.modality.into_iter().enumerate() {
        let at = |field: &str| format!("modality[{i}].{field}");
        if e.path.trim().is_empty() {
            return Err(VolumeError::field(path, at("path"), "empty"));
        }
        let rel = PathBuf::from(&e.path);
        let mod_name = match e.name {
            Some(n) if n.trim().is_empty() => return Err(VolumeError::field(path, at("name"), "empty")),
            Some(n) => n,
            None => file_stem(&rel),
        };
        if !seen.insert(mod_name.clone()) {
            return Err(VolumeError::field(
                path,
                at("name"),
                format!("duplicate modality name `{mod_name}`"),
            ));
        }
        if let Some(w) = e.window {
            check_window(path, &at("window"), w)?;
        }
        if let Some(s) = e.spacing {
            check_spacing(path, &at("spacing"), s)?;
        }
        let raw = if e.dims.is_some() || e.voxel_type.is_some() || e.endian.is_some() || e.origin.is_some() {
            let dims = e.dims.ok_or_else(|| {
                VolumeError::field(path, at("dims"), "missing: inline raw fields need `dims` and `type`")
            })?;
            let ty = e.voxel_type.ok_or_else(|| {
                VolumeError::field(path, at("type"), "missing: inline raw fields need `dims` and `type`")
            })?;
            Some(RawSpec {
                dims,
                voxel_type: ty,
                endian: e.endian.unwrap_or_else(|| "little".into()),
                spacing: e.spacing,
                origin: e.origin,
                ..RawSpec::default()
            })
        } else {
            None
        };
        let (label_names, label_table) = match e.label_names {
            None => (None, None),
            Some(_) if !e.labels => {
                return Err(VolumeError::field(
                    path,
                    at("label_names"),
                    "only for a label modality (`labels = true`)",
                ));
            }
            Some(LabelNamesToml::File(f)) if f.trim().is_empty() => {
                return Err(VolumeError::field(path, at("label_names"), "empty"));
            }
            Some(LabelNamesToml::File(f)) => (None, Some(PathBuf::from(f))),
            Some(LabelNamesToml::Inline(n)) => (Some(check_inline(path, &at("label_names"), &n)?), None),
        };
        let resolved_path = if rel.is_absolute() { rel.clone() } else { dir.join(&rel) };
        modalities.push(ManifestModality {
            entry: ManifestEntry {
                name: mod_name,
                path: rel,
                labels: e.labels,
                window: e.window,
                spacing: e.spacing,
                label_names,
                label_table,
            },
            resolved_path,
            raw,
            series: e.series,
            channel: e.channel.map(|c| match c {
                ChannelToml::Index(i) => i.to_string(),
                ChannelToml::Label(l) => l,
            }),
            level: e.level,
            time: e.time,
        });
    }
    Ok(Manifest { name, modalities })
}

/// Reads the manifest at `path` and every file it names (paths relative to the manifest).
/// `max_voxels_per_file` is the budget of each file, checked before its voxels are read.
pub fn load_manifest(path: &Path, max_voxels_per_file: u64) -> Result<MultiVolume> {
    load_manifest_with(path, &LoadLimits::per_file(max_voxels_per_file))
}

/// [`load_manifest`] under `limits`: the modality count is checked before any file is opened,
/// every entry's path must stay inside `limits.confine` (when set), and each file's voxel
/// budget is what the load's memory budget has left after the files before it.
pub fn load_manifest_with(path: &Path, limits: &LoadLimits) -> Result<MultiVolume> {
    let text = read_text(path)?;
    let manifest = parse_manifest(path, &text)?;
    limits
        .check_modalities(&path.display().to_string(), manifest.modalities.len())
        .map_err(|e| manifest_err(path, e.to_string()))?;
    let mut modalities = Vec::with_capacity(manifest.modalities.len());
    let mut used_bytes = 0u64;
    for (index, m) in manifest.modalities.iter().enumerate() {
        limits.cancel.check()?;
        let opts = ReadOptions {
            name: Some(m.entry.name.clone()),
            spacing: m.entry.spacing,
            window: m.entry.window,
            labels: m.entry.labels,
            raw: m.raw.clone(),
            max_voxels: Some(limits.next_file_voxels(used_bytes)),
            confine: limits.confine.clone(),
            series: m.series.clone(),
            channel: m.channel.clone(),
            level: m.level,
            time: m.time,
            cancel: limits.cancel.clone(),
        };
        let wrap = |source: VolumeError| VolumeError::InManifest {
            path: path.to_path_buf(),
            index,
            modality: m.entry.name.clone(),
            source: Box::new(source),
        };
        if !m.resolved_path.exists() {
            return Err(wrap(VolumeError::NotFound { path: m.resolved_path.clone() }));
        }
        let file = match &limits.confine {
            Some(root) => super::confine::check_inside_file_or_folder(
                root,
                path,
                &format!("modality[{index}].path"),
                &m.entry.path.to_string_lossy(),
                &m.resolved_path,
            )
            .map_err(wrap)?,
            None => m.resolved_path.clone(),
        };
        // One entry is one modality, or one per channel of an OME-Zarr image.
        for mut modality in super::read_modalities(&file, &opts).map_err(wrap)? {
            modality.label_names = m.label_names(path).map_err(wrap)?;
            used_bytes = used_bytes.saturating_add(
                (modality.voxels.len() as u64).saturating_mul(super::limits::HOST_BYTES_PER_FILE_VOXEL),
            );
            if modalities.iter().any(|o: &super::Modality| o.name == modality.name) {
                return Err(wrap(VolumeError::Invalid {
                    message: format!("a second modality named `{}`", modality.name),
                }));
            }
            modalities.push(modality);
        }
        limits
            .check_modalities(&path.display().to_string(), modalities.len())
            .map_err(|e| manifest_err(path, e.to_string()))?;
    }
    Ok(MultiVolume { name: manifest.name, modalities })
}

impl ManifestModality {
    /// The names of this label modality's labels: the manifest's (inline, or its lookup table,
    /// relative to the manifest at `manifest`), else a table beside the file with the file's
    /// stem (`aal.nii.gz` → `aal.txt`, `.csv` or `.ctbl`); `None` for an intensity modality
    /// or a label modality without names. A table that is named but unreadable or malformed
    /// is an error naming it; one found beside the file is used only when it parses.
    pub fn label_names(&self, manifest: &Path) -> Result<Option<LabelNames>> {
        if !self.entry.labels {
            return Ok(None);
        }
        if let Some(n) = &self.entry.label_names {
            return Ok(Some(n.clone()));
        }
        if let Some(t) = &self.entry.label_table {
            let dir = manifest.parent().unwrap_or(Path::new("."));
            let file = if t.is_absolute() { t.clone() } else { dir.join(t) };
            return read_label_table(&file).map(Some);
        }
        Ok(table_beside(&self.resolved_path).and_then(|t| read_label_table(&t).ok()))
    }
}

fn read_text(path: &Path) -> Result<String> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut text = String::new();
    f.take(MAX_MANIFEST_BYTES + 1).read_to_string(&mut text).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidData => manifest_err(path, "not UTF-8 text"),
        _ => VolumeError::io(path, e),
    })?;
    if text.len() as u64 > MAX_MANIFEST_BYTES {
        return Err(manifest_err(path, format!("larger than {MAX_MANIFEST_BYTES} bytes")));
    }
    Ok(text)
}

/// Writes a manifest named `name` with `entries` to `path`, atomically (temporary file in the
/// same folder, sync, rename). Entry paths are written as given (make them relative to the
/// manifest's folder). The same checks as reading apply: at least one entry, unique non-empty
/// names, windows min < max, positive spacings.
pub fn write_manifest(path: &Path, name: &str, entries: &[ManifestEntry]) -> Result<()> {
    let doc = ManifestToml {
        name: Some(name.to_string()),
        modality: entries
            .iter()
            .map(|e| EntryToml {
                name: Some(e.name.clone()),
                path: e.path.to_string_lossy().replace('\\', "/"),
                window: e.window,
                labels: e.labels,
                spacing: e.spacing,
                label_names: match (&e.label_names, &e.label_table) {
                    (Some(n), _) => Some(LabelNamesToml::Inline(
                        n.iter().map(|(k, v)| (k.to_string(), v.clone())).collect(),
                    )),
                    (None, Some(t)) => Some(LabelNamesToml::File(t.to_string_lossy().replace('\\', "/"))),
                    (None, None) => None,
                },
                dims: None,
                voxel_type: None,
                endian: None,
                origin: None,
                series: None,
                channel: None,
                level: None,
                time: None,
            })
            .collect(),
    };
    let text = toml::to_string(&doc).map_err(|e| manifest_err(path, e.to_string()))?;
    // Refuse to write what we would refuse to read.
    let parsed = parse_manifest(path, &text)?;
    if parsed.modalities.iter().zip(entries).any(|(p, e)| p.entry.name != e.name) {
        return Err(manifest_err(path, "entry names do not survive TOML"));
    }
    write_atomic(path, |w| w.write_all(text.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const GOOD: &str = r#"
name = "colin27"
[[modality]]
name = "T1"
path = "ch2.nii.gz"
window = [0.0, 200.0]
[[modality]]
name = "atlas"
path = "sub/aal.nii.gz"
labels = true
[[modality]]
path = "/abs/scan.bin"
dims = [4, 5, 6]
type = "u16"
spacing = [1.0, 2.0, 3.0]
"#;

    #[test]
    fn manifest_parses_entries() {
        let m = parse_manifest(Path::new("/data/set/m.toml"), GOOD).unwrap();
        assert_eq!(m.name, "colin27");
        assert_eq!(m.modalities.len(), 3);
        assert_eq!(m.modalities[0].entry.window, Some([0.0, 200.0]));
        assert_eq!(m.modalities[1].resolved_path, Path::new("/data/set/sub/aal.nii.gz"));
        assert!(m.modalities[1].entry.labels);
        let raw = m.modalities[2].raw.as_ref().unwrap();
        assert_eq!(raw.dims, [4, 5, 6]);
        assert_eq!(raw.spacing, Some([1.0, 2.0, 3.0]));
        assert_eq!(m.modalities[2].entry.name, "scan");
        assert_eq!(m.modalities[2].resolved_path, Path::new("/abs/scan.bin"));
    }

    #[test]
    fn manifest_errors_name_manifest_and_field() {
        let p = Path::new("/x/m.toml");
        let msg = |t: &str| parse_manifest(p, t).unwrap_err().to_string();
        assert!(msg("").contains("no modalities"));
        assert!(msg("name = \"a\"").contains("/x/m.toml"));
        let e = msg("[[modality]]\nname='a'\npath='a.nii'\n[[modality]]\nname='a'\npath='b.nii'\n");
        assert!(e.contains("modality[1].name") && e.contains("duplicate"), "{e}");
        let e = msg("[[modality]]\npath='a.nii'\nwindow=[5.0, 3.0]\n");
        assert!(e.contains("modality[0].window") && e.contains("min 5"), "{e}");
        let e = msg("[[modality]]\npath='a.nii'\nwindow=[nan, 3.0]\n");
        assert!(e.contains("modality[0].window"), "{e}");
        let e = msg("[[modality]]\npath='a.nii'\ncolour='red'\n");
        assert!(e.contains("colour"), "{e}");
        let e = msg("[[modality]]\npath='a.raw'\ntype='u8'\n");
        assert!(e.contains("modality[0].dims"), "{e}");
    }

    #[test]
    fn manifest_label_names_inline_file_or_beside() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.toml");
        std::fs::write(dir.path().join("aal.nii.gz"), b"x").unwrap();
        std::fs::write(dir.path().join("mask.nii"), b"x").unwrap();
        std::fs::write(dir.path().join("names.csv"), "value,name\n1,left\n2,right\n").unwrap();
        std::fs::write(
            dir.path().join("aal.txt"),
            "PreCG.L\tPrecentral_L\t2001\nPreCG.R\tPrecentral_R\t2002\n",
        )
        .unwrap();
        let text = r#"
[[modality]]
name = "inline"
path = "mask.nii"
labels = true
label_names = { 1 = "lesion", 2 = "oedema" }
[[modality]]
name = "file"
path = "mask.nii"
labels = true
label_names = "names.csv"
[[modality]]
name = "beside"
path = "aal.nii.gz"
labels = true
[[modality]]
name = "none"
path = "mask.nii"
labels = true
[[modality]]
name = "t1"
path = "aal.nii.gz"
"#;
        let m = parse_manifest(&p, text).unwrap();
        let names: Vec<Option<LabelNames>> =
            m.modalities.iter().map(|x| x.label_names(&p).unwrap()).collect();
        assert_eq!(names[0].as_ref().unwrap()[&2], "oedema");
        assert_eq!(names[1].as_ref().unwrap()[&1], "left");
        assert_eq!(names[2].as_ref().unwrap()[&2002], "Precentral_R");
        assert_eq!(names[3], None, "no table beside mask.nii");
        assert_eq!(names[4], None, "an intensity modality has no label names");
        // A named table that is missing or malformed is an error naming it.
        let bad = parse_manifest(&p, "[[modality]]\npath='mask.nii'\nlabels=true\nlabel_names='gone.txt'\n")
            .unwrap();
        let e = bad.modalities[0].label_names(&p).unwrap_err().to_string();
        assert!(e.contains("gone.txt"), "{e}");
        std::fs::write(dir.path().join("dup.txt"), "1 a\n1 b\n").unwrap();
        let dup = parse_manifest(&p, "[[modality]]\npath='mask.nii'\nlabels=true\nlabel_names='dup.txt'\n")
            .unwrap();
        let e = dup.modalities[0].label_names(&p).unwrap_err().to_string();
        assert!(e.contains("dup.txt") && e.contains("line 2"), "{e}");
        // Refused while parsing: names on an intensity modality, a key that is no label value.
        let e = parse_manifest(&p, "[[modality]]\npath='a.nii'\nlabel_names={ 1 = 'x' }\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("modality[0].label_names") && e.contains("labels = true"), "{e}");
        let e = parse_manifest(&p, "[[modality]]\npath='a.nii'\nlabels=true\nlabel_names={ one = 'x' }\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("modality[0].label_names") && e.contains("`one`"), "{e}");
        let e = parse_manifest(&p, "[[modality]]\npath='a.nii'\nlabels=true\nlabel_names=3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("label_names"), "{e}");
    }

    #[test]
    fn manifest_write_then_parse() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.toml");
        let entries = vec![
            ManifestEntry {
                name: "CT \"bone\"".into(),
                path: "ct.nrrd".into(),
                window: Some([-100.0, 900.5]),
                ..Default::default()
            },
            ManifestEntry {
                name: "mask".into(),
                path: "m/mask.nrrd".into(),
                labels: true,
                spacing: Some([0.5, 0.5, 2.0]),
                label_names: Some([(1, "lesion".to_string()), (-3, "x y".to_string())].into()),
                ..Default::default()
            },
            ManifestEntry {
                name: "atlas".into(),
                path: "aal.nii.gz".into(),
                labels: true,
                label_table: Some("tables/aal.txt".into()),
                ..Default::default()
            },
        ];
        write_manifest(&p, "phantom", &entries).unwrap();
        let m = parse_manifest(&p, &std::fs::read_to_string(&p).unwrap()).unwrap();
        assert_eq!(m.name, "phantom");
        let got: Vec<ManifestEntry> = m.modalities.into_iter().map(|x| x.entry).collect();
        assert_eq!(got, entries);
        let e = write_manifest(&p, "x", &[]).unwrap_err().to_string();
        assert!(e.contains("no modalities"), "{e}");
        let dup = [entries[0].clone(), entries[0].clone()];
        assert!(write_manifest(&p, "x", &dup).unwrap_err().to_string().contains("duplicate"));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn manifest_parser_never_panics_on_random_text(s in "\\PC{0,300}") {
            let _ = parse_manifest(Path::new("r.toml"), &s);
        }

        #[test]
        fn manifest_parser_never_panics_on_mutations(ops in proptest::collection::vec((any::<usize>(), any::<u8>(), 32u8..127), 1..16)) {
            let mut b = GOOD.as_bytes().to_vec();
            for (pos, op, v) in ops {
                if b.is_empty() { break; }
                let i = pos % b.len();
                match op % 3 {
                    0 => b[i] = v,
                    1 => { b.remove(i); }
                    _ => b.insert(i, v),
                }
            }
            let t = String::from_utf8_lossy(&b);
            if let Ok(m) = parse_manifest(Path::new("m.toml"), &t) {
                prop_assert!(!m.modalities.is_empty());
                for x in &m.modalities {
                    if let Some(w) = x.entry.window { prop_assert!(w[0] < w[1]); }
                }
            }
        }
    }
}
