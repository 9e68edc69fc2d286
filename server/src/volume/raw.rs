//! Raw voxels with a JSON sidecar (`scan.raw` + `scan.raw.json` or `scan.json`).
//!
//! The sidecar (or a manifest entry, inline) says
//! `{"dims":[x,y,z],"type":"u16","endian":"little","spacing":[...],"origin":[...]}`; the voxels
//! are x fastest, then y, then z, from `offset` (default 0) to the end of the file, which must
//! hold exactly that many bytes. Placement is in mmvi's world (RAS+ mm): voxel (i, j, k) at
//! `origin + (i, j, k) · spacing`, or a full `world_from_voxel` (row-major, 4 rows of 4) instead
//! of spacing + origin. Without a spacing, the caller's ([`ReadOptions::spacing`]) or 1 mm is
//! used and recorded in `Modality::notes`.

use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, DVec4};
use serde::{Deserialize, Serialize};

use super::model::{mat4_from_rows, mat4_rows};
use super::read::{
    check_affine, check_dims, check_spacing, decode_voxels, read_data, spacing_or_default, write_atomic,
};
use super::{Modality, ReadOptions, Result, VolumeError, VoxelType};

/// Largest sidecar we read (it is a few lines of JSON).
const MAX_SIDECAR_BYTES: u64 = 1 << 20;

/// The sidecar's fields (also accepted inline in a manifest entry).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSpec {
    pub dims: [u64; 3],
    /// `u8`, `i8`, `u16`, `i16`, `u32`, `i32`, `f32`, `f64` (or an alias such as `uint16`).
    #[serde(rename = "type")]
    pub voxel_type: String,
    /// `little` (default) or `big`.
    #[serde(default = "default_endian")]
    pub endian: String,
    /// Voxel size in mm along x, y, z.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spacing: Option<[f64; 3]>,
    /// World position (RAS mm) of the centre of voxel (0, 0, 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub origin: Option<[f64; 3]>,
    /// The raw file relative to the sidecar; default: the sidecar's name without `.json`
    /// (`scan.raw.json` → `scan.raw`; `scan.json` → `scan`, else `scan.raw`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// Bytes before the first voxel (a foreign header).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub offset: u64,
    /// Full voxel-to-world affine (RAS mm), row-major, instead of spacing + origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub world_from_voxel: Option<[[f64; 4]; 4]>,
    /// Real value = slope · stored + inter (default 1 and 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_slope: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale_inter: Option<f64>,
}

fn default_endian() -> String {
    "little".into()
}

fn is_zero(v: &u64) -> bool {
    *v == 0
}

impl Default for RawSpec {
    fn default() -> RawSpec {
        RawSpec::new([1, 1, 1], VoxelType::U8)
    }
}

/// A raw description resolved and checked: what the reader needs.
#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedRaw {
    pub voxel_type: VoxelType,
    pub little_endian: bool,
    pub world_from_voxel: DMat4,
    pub scaling: (f64, f64),
    pub notes: Vec<String>,
}

impl RawSpec {
    /// A little-endian spec with no placement (spacing from the options, else 1 mm).
    pub fn new(dims: [u64; 3], ty: VoxelType) -> RawSpec {
        RawSpec {
            dims,
            voxel_type: ty.name().into(),
            endian: default_endian(),
            spacing: None,
            origin: None,
            file: None,
            offset: 0,
            world_from_voxel: None,
            scale_slope: None,
            scale_inter: None,
        }
    }

    /// Checks every field; `path` names the sidecar or manifest in errors.
    pub fn resolve(&self, path: &Path, opts: &ReadOptions) -> Result<ResolvedRaw> {
        let voxel_type = VoxelType::parse(&self.voxel_type).ok_or_else(|| VolumeError::UnknownType {
            path: path.to_path_buf(),
            name: self.voxel_type.clone(),
        })?;
        let little_endian = match self.endian.trim().to_ascii_lowercase().as_str() {
            "little" | "le" => true,
            "big" | "be" => false,
            other => {
                return Err(VolumeError::field(path, "endian", format!("`{other}`: expected little or big")));
            }
        };
        let mut notes = Vec::new();
        let world = if let Some(rows) = self.world_from_voxel {
            if self.spacing.is_some() || self.origin.is_some() {
                return Err(VolumeError::field(
                    path,
                    "world_from_voxel",
                    "give either world_from_voxel or spacing/origin, not both",
                ));
            }
            if rows[3] != [0.0, 0.0, 0.0, 1.0] {
                return Err(VolumeError::field(
                    path,
                    "world_from_voxel",
                    "the last row must be [0, 0, 0, 1]",
                ));
            }
            let m = mat4_from_rows(&rows);
            check_affine(path, "world_from_voxel", &m)?;
            m
        } else {
            let spacing = match self.spacing {
                Some(s) => {
                    check_spacing(path, "spacing", s)?;
                    s
                }
                None => spacing_or_default(opts, path, &mut notes),
            };
            let origin = self.origin.unwrap_or([0.0; 3]);
            if origin.iter().any(|v| !v.is_finite()) {
                return Err(VolumeError::field(path, "origin", format!("{origin:?} is not finite")));
            }
            let m = DMat4::from_cols(
                DVec4::new(spacing[0], 0.0, 0.0, 0.0),
                DVec4::new(0.0, spacing[1], 0.0, 0.0),
                DVec4::new(0.0, 0.0, spacing[2], 0.0),
                DVec3::from(origin).extend(1.0),
            );
            check_affine(path, "spacing", &m)?;
            m
        };
        let slope = self.scale_slope.unwrap_or(1.0);
        let inter = self.scale_inter.unwrap_or(0.0);
        if !slope.is_finite() || slope == 0.0 {
            return Err(VolumeError::field(
                path,
                "scale_slope",
                format!("{slope}: need a finite, non-zero number"),
            ));
        }
        if !inter.is_finite() {
            return Err(VolumeError::field(path, "scale_inter", format!("{inter} is not finite")));
        }
        Ok(ResolvedRaw { voxel_type, little_endian, world_from_voxel: world, scaling: (slope, inter), notes })
    }
}

/// Parses sidecar JSON; `path` names the sidecar in errors.
pub fn parse_sidecar(path: &Path, text: &str) -> Result<RawSpec> {
    serde_json::from_str(text).map_err(|e| VolumeError::format(path, format!("raw sidecar JSON: {e}")))
}

fn read_sidecar(path: &Path) -> Result<RawSpec> {
    let f = File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut text = String::new();
    f.take(MAX_SIDECAR_BYTES + 1).read_to_string(&mut text).map_err(|e| match e.kind() {
        std::io::ErrorKind::InvalidData => VolumeError::format(path, "raw sidecar is not UTF-8 text"),
        _ => VolumeError::io(path, e),
    })?;
    if text.len() as u64 > MAX_SIDECAR_BYTES {
        return Err(VolumeError::format(path, format!("raw sidecar larger than {MAX_SIDECAR_BYTES} bytes")));
    }
    parse_sidecar(path, &text)
}

fn with_name(path: &Path, name: String) -> PathBuf {
    path.with_file_name(name)
}

/// Where the voxels of sidecar `json` are: its `file` field, else its name without `.json`
/// (then with `.raw` added when that one exists).
fn data_path_of_sidecar(json: &Path, spec: &RawSpec, confine: Option<&Path>) -> Result<PathBuf> {
    let p = data_path_beside_sidecar(json, spec)?;
    match (confine, &spec.file) {
        (Some(root), Some(f)) => super::confine::confined_path(root, json, "file", f),
        (Some(root), None) => super::confine::check_inside(root, json, "file", &p.to_string_lossy(), &p),
        (None, _) => Ok(p),
    }
}

fn data_path_beside_sidecar(json: &Path, spec: &RawSpec) -> Result<PathBuf> {
    if let Some(f) = &spec.file {
        let p = PathBuf::from(f);
        return Ok(if p.is_absolute() { p } else { json.parent().unwrap_or(Path::new(".")).join(p) });
    }
    let name = json.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = match name.len().checked_sub(5) {
        Some(n) if name.is_char_boundary(n) && name[n..].eq_ignore_ascii_case(".json") => {
            name[..n].to_string()
        }
        _ => {
            return Err(VolumeError::field(
                json,
                "file",
                "missing, and the sidecar's name does not end in .json",
            ));
        }
    };
    let direct = with_name(json, stem.clone());
    if direct.is_file() || stem.to_ascii_lowercase().ends_with(".raw") {
        return Ok(direct);
    }
    let with_raw = with_name(json, format!("{stem}.raw"));
    if with_raw.is_file() {
        return Ok(with_raw);
    }
    Err(VolumeError::field(
        json,
        "file",
        format!("missing, and neither {} nor {} exists", direct.display(), with_raw.display()),
    ))
}

/// The sidecar of raw file `raw`: `scan.raw.json`, else `scan.json`.
fn sidecar_of(raw: &Path) -> Result<PathBuf> {
    let name = raw.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let a = with_name(raw, format!("{name}.json"));
    let b = raw.with_extension("json");
    for c in [&a, &b] {
        if c.is_file() {
            return Ok(c.clone());
        }
    }
    if !raw.exists() {
        return Err(VolumeError::NotFound { path: raw.to_path_buf() });
    }
    Err(VolumeError::format(
        raw,
        format!(
            "no JSON sidecar: looked for {} and {} (or give dims and type in the manifest entry)",
            a.display(),
            b.display()
        ),
    ))
}

/// Reads raw voxels: `path` is the raw file (sidecar beside it, or `opts.raw` inline) or the
/// sidecar JSON.
pub fn read_raw(path: &Path, opts: &ReadOptions) -> Result<Modality> {
    let is_json = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json"));
    let (spec, spec_path, data_path) = match &opts.raw {
        Some(spec) => (spec.clone(), path.to_path_buf(), path.to_path_buf()),
        None if is_json => {
            let spec = read_sidecar(path)?;
            let data = data_path_of_sidecar(path, &spec, opts.confine.as_deref())?;
            (spec, path.to_path_buf(), data)
        }
        None => {
            let json = sidecar_of(path)?;
            (read_sidecar(&json)?, json, path.to_path_buf())
        }
    };
    let r = spec.resolve(&spec_path, opts)?;
    let (dims, _count, nbytes) =
        check_dims(&spec_path, "dims", spec.dims, r.voxel_type, opts.voxel_budget())?;

    super::confine::check_regular(&data_path)?;
    let file = File::open(&data_path).map_err(|e| VolumeError::io(&data_path, e))?;
    let len = file.metadata().map_err(|e| VolumeError::io(&data_path, e))?.len();
    let found = len.saturating_sub(spec.offset);
    if found < nbytes {
        return Err(VolumeError::Truncated { path: data_path, expected: nbytes, found });
    }
    if found > nbytes {
        return Err(VolumeError::field(
            &spec_path,
            "dims",
            format!(
                "{} holds {found} bytes after offset {}, but dims {:?} of {} need {nbytes}: wrong dims or type?",
                data_path.display(),
                spec.offset,
                spec.dims,
                r.voxel_type.name()
            ),
        ));
    }
    let mut reader = BufReader::new(file);
    reader.seek(SeekFrom::Start(spec.offset)).map_err(|e| VolumeError::io(&data_path, e))?;
    let bytes = read_data(&mut reader, nbytes, &data_path, false, &opts.cancel)?;
    let voxels = decode_voxels(r.voxel_type, &bytes, r.little_endian);
    drop(bytes);

    let mut m = Modality::new(super::read::file_stem(&data_path), dims, voxels, r.world_from_voxel);
    m.file_space = "RAS".into();
    m.file_space_from_voxel = r.world_from_voxel;
    m.notes = r.notes;
    if r.scaling != (1.0, 0.0) {
        m = m.with_scaling(r.scaling.0, r.scaling.1);
    }
    Ok(m)
}

/// True when the affine is a positive axis scale plus a translation.
fn is_spacing_origin(m: &DMat4) -> bool {
    let c = m.to_cols_array_2d();
    (0..3).all(|i| (0..4).all(|j| i == j || c[i][j] == 0.0))
        && c[0][0] > 0.0
        && c[1][1] > 0.0
        && c[2][2] > 0.0
        && c[3][3] == 1.0
}

/// Writes `m` as `path` (raw voxels, little endian) plus `path.json` (its sidecar), each
/// atomically (temporary file, sync, rename), the voxels first so that a sidecar never points
/// at missing data. Placement is the world affine (RAS), as spacing + origin where it is one.
pub fn write_raw(path: &Path, m: &Modality) -> Result<()> {
    if m.voxels.len() != m.voxel_count() {
        return Err(VolumeError::Invalid {
            message: format!("modality `{}`: {} voxels for dims {:?}", m.name, m.voxels.len(), m.dims),
        });
    }
    check_affine(path, "world_from_voxel", &m.world_from_voxel)?;
    let mut spec = RawSpec::new(m.dims.map(|d| d as u64), m.voxel_type());
    let w = m.world_from_voxel;
    if is_spacing_origin(&w) {
        spec.spacing = Some([w.x_axis.x, w.y_axis.y, w.z_axis.z]);
        spec.origin = Some(w.w_axis.truncate().to_array());
    } else {
        spec.world_from_voxel = Some(mat4_rows(&w));
    }
    if (m.scale_slope, m.scale_inter) != (1.0, 0.0) {
        if !m.scale_slope.is_finite() || m.scale_slope == 0.0 || !m.scale_inter.is_finite() {
            return Err(VolumeError::Invalid {
                message: format!(
                    "modality `{}`: scaling {} / {} is not usable",
                    m.name, m.scale_slope, m.scale_inter
                ),
            });
        }
        spec.scale_slope = Some(m.scale_slope);
        spec.scale_inter = Some(m.scale_inter);
    }
    let json = serde_json::to_string_pretty(&spec)
        .map_err(|e| VolumeError::Invalid { message: format!("raw sidecar: {e}") })?;
    let data = m.voxels.to_bytes(true);
    write_atomic(path, |w| w.write_all(&data))?;
    let name = path.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let json_path = path.with_file_name(format!("{name}.json"));
    write_atomic(&json_path, |w| {
        w.write_all(json.as_bytes())?;
        w.write_all(b"\n")
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn raw_sidecar_fields_and_errors() {
        let p = Path::new("s.json");
        let s = parse_sidecar(
            p,
            r#"{"dims":[2,3,4],"type":"uint16","endian":"big","spacing":[1,2,3],"origin":[4,5,6]}"#,
        )
        .unwrap();
        let r = s.resolve(p, &ReadOptions::default()).unwrap();
        assert_eq!(r.voxel_type, VoxelType::U16);
        assert!(!r.little_endian);
        assert_eq!(r.world_from_voxel.transform_point3(DVec3::ONE), DVec3::new(5.0, 7.0, 9.0));
        let e = parse_sidecar(p, r#"{"dims":[2,3,4],"type":"u8","colour":1}"#).unwrap_err().to_string();
        assert!(e.contains("s.json") && e.contains("colour"), "{e}");
        let bad = |t: &str| {
            parse_sidecar(p, t).unwrap().resolve(p, &ReadOptions::default()).unwrap_err().to_string()
        };
        assert!(bad(r#"{"dims":[1,1,1],"type":"u64"}"#).contains("unknown voxel type `u64`"));
        assert!(bad(r#"{"dims":[1,1,1],"type":"u8","endian":"middle"}"#).contains("endian"));
        assert!(bad(r#"{"dims":[1,1,1],"type":"u8","spacing":[1,0,1]}"#).contains("spacing"));
        assert!(bad(r#"{"dims":[1,1,1],"type":"u8","scale_slope":0}"#).contains("scale_slope"));
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

        #[test]
        fn raw_sidecar_parser_never_panics(s in "\\PC{0,200}") {
            let p = Path::new("r.json");
            if let Ok(spec) = parse_sidecar(p, &s) {
                let _ = spec.resolve(p, &ReadOptions::default());
            }
        }

        #[test]
        fn raw_sidecar_mutations_never_panic(
            dims in proptest::array::uniform3(any::<u64>()),
            ty in "[a-z0-9]{1,8}",
            sp in proptest::array::uniform3(any::<f64>()),
            origin in proptest::array::uniform3(-1e300f64..1e300),
            cut in 0usize..200,
        ) {
            let text = format!(
                r#"{{"dims":{dims:?},"type":"{ty}","spacing":[{},{},{}],"origin":{origin:?}}}"#,
                sp[0], sp[1], sp[2]
            );
            let cut = cut.min(text.len());
            let p = Path::new("m.json");
            for t in [&text[..], &text[..cut]] {
                if let Ok(spec) = parse_sidecar(p, t) {
                    if let Ok(r) = spec.resolve(p, &ReadOptions::default()) {
                        prop_assert!(r.world_from_voxel.to_cols_array().iter().all(|v| v.is_finite()));
                        let _ = check_dims(p, "dims", spec.dims, r.voxel_type, 1 << 20);
                    }
                }
            }
        }
    }
}
