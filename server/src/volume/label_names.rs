//! Names of the labels of a label modality (an atlas, a mask): a lookup table from label
//! value to name, from a manifest's `label_names` (an inline table or a file) or from a
//! `.txt`, `.csv` or `.ctbl` file beside the label file with the same stem (`aal.nii.gz` →
//! `aal.txt`).
//!
//! One reader takes the common layouts: lines of fields separated by commas, semicolons or
//! tabs (`.csv`: also a header line) or by spaces; `#` starts a comment line; a line without
//! an integer field (a header) is skipped. The label value is the first field when it is an
//! integer (FreeSurfer and 3D Slicer colour tables: `value name r g b a`; `value,name`),
//! else the last integer field (AAL's `abbreviation name value`); the name is the first
//! field after the value that is no number (`value name ...`) or, with the value last, the
//! second field when there are three or more (`abbreviation name value`), else the first.
//! Duplicate values, empty names and values outside ±2³¹ are refused with the line named.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::{Result, VolumeError};

/// Label value → name.
pub type LabelNames = BTreeMap<i64, String>;

/// Largest lookup table read.
pub const MAX_TABLE_BYTES: u64 = 4 << 20;
/// Most labels in one table.
pub const MAX_LABELS: usize = 65_536;
/// Longest name kept (characters).
pub const MAX_NAME_CHARS: usize = 256;
/// File extensions of lookup tables, in the order they are looked for beside a file.
pub const TABLE_EXTENSIONS: [&str; 3] = ["txt", "csv", "ctbl"];

fn table_err(path: &Path, message: impl Into<String>) -> VolumeError {
    VolumeError::format(path, format!("label table: {}", message.into()))
}

fn integer(s: &str) -> Option<i64> {
    let s = s.trim();
    if s.is_empty() || !s.trim_start_matches(['+', '-']).bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse::<i64>().ok()
}

fn is_number(s: &str) -> bool {
    s.trim().parse::<f64>().is_ok()
}

/// Parses the lookup table `text` (`path` names it in errors).
pub fn parse_label_table(path: &Path, text: &str) -> Result<LabelNames> {
    let mut out = LabelNames::new();
    for (i, line) in text.lines().enumerate() {
        let at = |m: String| table_err(path, format!("line {}: {m}", i + 1));
        let line = line.trim().trim_start_matches('\u{feff}');
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = if line.contains([',', ';', '\t']) {
            line.split([',', ';', '\t']).map(|f| f.trim().trim_matches('"').trim()).collect()
        } else {
            line.split_whitespace().collect()
        };
        let (value_at, value) = match fields.first().and_then(|f| integer(f)) {
            Some(v) => (0, v),
            None => match fields.iter().enumerate().rev().find_map(|(j, f)| integer(f).map(|v| (j, v))) {
                Some(x) => x,
                None => continue, // a header
            },
        };
        if value.unsigned_abs() > 1 << 31 {
            return Err(at(format!("label value {value} is out of range")));
        }
        let name = if value_at == 0 {
            fields[1..].iter().find(|f| !f.is_empty() && !is_number(f)).copied()
        } else if fields.len() >= 3 {
            Some(fields[1])
        } else {
            fields.first().copied()
        };
        let name = match name.map(str::trim) {
            Some(n) if !n.is_empty() => n,
            _ => return Err(at(format!("label {value} has no name"))),
        };
        let name: String = name.chars().take(MAX_NAME_CHARS).collect();
        if out.insert(value, name).is_some() {
            return Err(at(format!("label {value} is named twice")));
        }
        if out.len() > MAX_LABELS {
            return Err(table_err(path, format!("more than {MAX_LABELS} labels")));
        }
    }
    if out.is_empty() {
        return Err(table_err(path, "no labels (lines of a label value and a name)"));
    }
    Ok(out)
}

/// Reads and parses the lookup table at `path`.
pub fn read_label_table(path: &Path) -> Result<LabelNames> {
    use std::io::Read;
    let f = std::fs::File::open(path).map_err(|e| VolumeError::io(path, e))?;
    let mut bytes = Vec::new();
    f.take(MAX_TABLE_BYTES + 1).read_to_end(&mut bytes).map_err(|e| VolumeError::io(path, e))?;
    if bytes.len() as u64 > MAX_TABLE_BYTES {
        return Err(table_err(path, format!("larger than {MAX_TABLE_BYTES} bytes")));
    }
    // Tables from other tools are often Latin-1: keep what is readable.
    let text = String::from_utf8_lossy(&bytes);
    parse_label_table(path, &text)
}

/// The lookup table beside `file` (same folder, same stem, `.txt`, `.csv` or `.ctbl`), if any.
pub fn table_beside(file: &Path) -> Option<PathBuf> {
    let name = file.file_name()?.to_str()?;
    let stem = name.strip_suffix(".gz").unwrap_or(name);
    let stem = stem.rsplit_once('.').map(|(s, _)| s).unwrap_or(stem);
    TABLE_EXTENSIONS
        .iter()
        .map(|ext| file.with_file_name(format!("{stem}.{ext}")))
        .find(|p| p.is_file() && p.as_path() != file)
}

/// Checks the names of an inline table (manifest `label_names = { "1" = "name" }`).
pub fn check_inline(path: &Path, field: &str, names: &BTreeMap<String, String>) -> Result<LabelNames> {
    let mut out = LabelNames::new();
    for (k, v) in names {
        let value = integer(k).filter(|v| v.unsigned_abs() <= 1 << 31).ok_or_else(|| {
            VolumeError::field(path, field, format!("`{k}` is not a label value (an integer)"))
        })?;
        let name = v.trim();
        if name.is_empty() {
            return Err(VolumeError::field(path, format!("{field}.{k}"), "empty name"));
        }
        if out.insert(value, name.chars().take(MAX_NAME_CHARS).collect()).is_some() {
            return Err(VolumeError::field(path, field, format!("label {value} is named twice")));
        }
    }
    if out.len() > MAX_LABELS {
        return Err(VolumeError::field(path, field, format!("more than {MAX_LABELS} labels")));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn parse(text: &str) -> Result<LabelNames> {
        parse_label_table(Path::new("t.txt"), text)
    }

    #[test]
    fn freesurfer_and_slicer_colour_tables() {
        let t = parse("# No. Label Name: R G B A\n0  Unknown 0 0 0 0\n2 Left-Cerebral-White-Matter 245 245 245 0\n\n17\tLeft-Hippocampus\t220\t216\t20\t0\n").unwrap();
        assert_eq!(t.len(), 3);
        assert_eq!(t[&2], "Left-Cerebral-White-Matter");
        assert_eq!(t[&17], "Left-Hippocampus");
    }

    #[test]
    fn aal_layout_value_last() {
        let t = parse("PreCG.L\tPrecentral_L\t2001\nPreCG.R\tPrecentral_R\t2002\nVermis_10 9170\n").unwrap();
        assert_eq!(t[&2001], "Precentral_L");
        assert_eq!(t[&2002], "Precentral_R");
        assert_eq!(t[&9170], "Vermis_10");
    }

    #[test]
    fn csv_with_a_header_and_quotes() {
        let t = parse("value,name,colour\n1,\"left, lobe\",#ff0000\n2;right\n").unwrap();
        // The quoted comma splits (a simple reader): the name is the first text field.
        assert_eq!(t[&1], "left");
        assert_eq!(t[&2], "right");
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("1 a\n1 b\n").unwrap_err().to_string();
        assert!(e.contains("line 2") && e.contains("named twice"), "{e}");
        let e = parse("1\n").unwrap_err().to_string();
        assert!(e.contains("line 1") && e.contains("no name"), "{e}");
        let e = parse("99999999999 big\n").unwrap_err().to_string();
        assert!(e.contains("out of range"), "{e}");
        let e = parse("# nothing\nname,value\n").unwrap_err().to_string();
        assert!(e.contains("no labels"), "{e}");
    }

    #[test]
    fn table_beside_the_file_by_stem() {
        let dir = tempfile::tempdir().unwrap();
        let nii = dir.path().join("aal.nii.gz");
        std::fs::write(&nii, b"x").unwrap();
        assert_eq!(table_beside(&nii), None);
        std::fs::write(dir.path().join("aal.csv"), "1,a\n").unwrap();
        assert_eq!(table_beside(&nii), Some(dir.path().join("aal.csv")));
        std::fs::write(dir.path().join("aal.txt"), "1 a\n").unwrap();
        assert_eq!(table_beside(&nii), Some(dir.path().join("aal.txt")));
        assert_eq!(read_label_table(&dir.path().join("aal.txt")).unwrap()[&1], "a");
    }

    #[test]
    fn inline_names_are_checked() {
        let p = Path::new("m.toml");
        let ok = check_inline(
            p,
            "modality[0].label_names",
            &[("1".into(), " a ".into()), ("-2".into(), "b".into())].into(),
        )
        .unwrap();
        assert_eq!(ok[&1], "a");
        assert_eq!(ok[&-2], "b");
        let e = check_inline(p, "modality[0].label_names", &[("x".into(), "a".into())].into())
            .unwrap_err()
            .to_string();
        assert!(e.contains("modality[0].label_names") && e.contains("`x`"), "{e}");
        assert!(check_inline(p, "f", &[("1".into(), " ".into())].into()).is_err());
    }

    proptest! {
        #[test]
        fn parser_never_panics(s in "\\PC{0,400}") {
            let _ = parse(&s);
        }
    }
}
