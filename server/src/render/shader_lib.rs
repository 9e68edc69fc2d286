//! The WGSL sources, embedded in the binary, and a tiny `#include` resolver.
//!
//! A line `#include "lib/x.wgsl"` (path relative to `shaders/`) is replaced by that file,
//! resolved recursively; every file is included at most once per shader (like
//! `#pragma once`), so the library files can include what they need. Unknown files and
//! include cycles are errors. A pipeline variant maps a virtual include to a real file
//! ([`resolve_variant`]): `lib/raw_sampling.wgsl` is the sampling variant of the raw-volume
//! passes.

use std::collections::HashSet;

/// Every WGSL file under `shaders/`, by path relative to that folder.
pub const SOURCES: &[(&str, &str)] = &[
    ("lib/constants.wgsl", include_str!("../../../shaders/lib/constants.wgsl")),
    ("lib/common.wgsl", include_str!("../../../shaders/lib/common.wgsl")),
    ("lib/ray.wgsl", include_str!("../../../shaders/lib/ray.wgsl")),
    ("lib/tf.wgsl", include_str!("../../../shaders/lib/tf.wgsl")),
    ("lib/fusion.wgsl", include_str!("../../../shaders/lib/fusion.wgsl")),
    ("lib/shading.wgsl", include_str!("../../../shaders/lib/shading.wgsl")),
    ("lib/light.wgsl", include_str!("../../../shaders/lib/light.wgsl")),
    ("lib/output.wgsl", include_str!("../../../shaders/lib/output.wgsl")),
    ("lib/raw_volume.wgsl", include_str!("../../../shaders/lib/raw_volume.wgsl")),
    ("lib/deferred_common.wgsl", include_str!("../../../shaders/lib/deferred_common.wgsl")),
    ("lib/clustered.wgsl", include_str!("../../../shaders/lib/clustered.wgsl")),
    ("lib/deferred_raw.wgsl", include_str!("../../../shaders/lib/deferred_raw.wgsl")),
    ("lib/avf.wgsl", include_str!("../../../shaders/lib/avf.wgsl")),
    ("lib/avf_query.wgsl", include_str!("../../../shaders/lib/avf_query.wgsl")),
    ("lib/accum_fixed.wgsl", include_str!("../../../shaders/lib/accum_fixed.wgsl")),
    ("lib/accum_float.wgsl", include_str!("../../../shaders/lib/accum_float.wgsl")),
    ("lib/raw_sampling_filtered.wgsl", include_str!("../../../shaders/lib/raw_sampling_filtered.wgsl")),
    ("lib/raw_sampling_manual.wgsl", include_str!("../../../shaders/lib/raw_sampling_manual.wgsl")),
    ("standard.wgsl", include_str!("../../../shaders/standard.wgsl")),
    ("reference.wgsl", include_str!("../../../shaders/reference.wgsl")),
    ("deferred_preclassify.wgsl", include_str!("../../../shaders/deferred_preclassify.wgsl")),
    ("deferred_light_volumes.wgsl", include_str!("../../../shaders/deferred_light_volumes.wgsl")),
    ("deferred_visibility.wgsl", include_str!("../../../shaders/deferred_visibility.wgsl")),
    ("deferred_entry.wgsl", include_str!("../../../shaders/deferred_entry.wgsl")),
    ("deferred_light.wgsl", include_str!("../../../shaders/deferred_light.wgsl")),
    ("deferred_resolve.wgsl", include_str!("../../../shaders/deferred_resolve.wgsl")),
    ("transform_assign.wgsl", include_str!("../../../shaders/transform_assign.wgsl")),
];

/// The shaders that are pipelines (the rest, under `lib/`, are only included).
pub fn pipeline_shaders() -> impl Iterator<Item = &'static str> {
    SOURCES.iter().map(|(p, _)| *p).filter(|p| !p.starts_with("lib/"))
}

/// An include that cannot be resolved.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IncludeError {
    #[error("shader `{0}` is not embedded (see render::shader_lib::SOURCES)")]
    Unknown(String),
    #[error("{file}:{line}: malformed #include (expected #include \"path\")")]
    Malformed { file: String, line: usize },
    #[error("include cycle: {0}")]
    Cycle(String),
}

fn source_of<'a>(sources: &'a [(&'a str, &'a str)], path: &str) -> Option<&'a str> {
    sources.iter().find(|(p, _)| *p == path).map(|(_, s)| *s)
}

/// The shader `path` with its includes resolved, from the embedded sources.
pub fn resolve(path: &str) -> Result<String, IncludeError> {
    resolve_in(SOURCES, path, &[])
}

/// [`resolve`] with virtual includes: each `(name, file)` makes `#include "name"` include
/// `file` (pipeline variants).
pub fn resolve_variant(path: &str, aliases: &[(&str, &str)]) -> Result<String, IncludeError> {
    resolve_in(SOURCES, path, aliases)
}

/// [`resolve_variant`] over a given set of sources (tests use their own).
pub fn resolve_in(
    sources: &[(&str, &str)],
    path: &str,
    aliases: &[(&str, &str)],
) -> Result<String, IncludeError> {
    let mut out = String::new();
    let mut done = HashSet::new();
    let mut stack = Vec::new();
    expand(sources, aliases, path, &mut out, &mut done, &mut stack)?;
    Ok(out)
}

fn expand<'a>(
    sources: &[(&'a str, &'a str)],
    aliases: &[(&str, &str)],
    path: &str,
    out: &mut String,
    done: &mut HashSet<String>,
    stack: &mut Vec<String>,
) -> Result<(), IncludeError> {
    let path = aliases.iter().find(|(n, _)| *n == path).map_or(path, |(_, f)| *f);
    if stack.iter().any(|p| p == path) {
        let mut chain = stack.clone();
        chain.push(path.to_string());
        return Err(IncludeError::Cycle(chain.join(" -> ")));
    }
    if !done.insert(path.to_string()) {
        return Ok(());
    }
    let text = source_of(sources, path).ok_or_else(|| IncludeError::Unknown(path.to_string()))?;
    stack.push(path.to_string());
    for (i, line) in text.lines().enumerate() {
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix("#include") {
            let rest = rest.trim();
            let inner = rest
                .strip_prefix('"')
                .and_then(|r| r.strip_suffix('"'))
                .ok_or_else(|| IncludeError::Malformed { file: path.to_string(), line: i + 1 })?;
            expand(sources, aliases, inner, out, done, stack)?;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    stack.pop();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn includes_resolve_once_and_detect_cycles() {
        let src = [
            ("a.wgsl", "#include \"lib/x.wgsl\"\n#include \"lib/y.wgsl\"\nfn a() {}"),
            ("lib/x.wgsl", "fn x() {}"),
            ("lib/y.wgsl", "#include \"lib/x.wgsl\"\nfn y() {}"),
            ("c.wgsl", "#include \"c2.wgsl\""),
            ("c2.wgsl", "#include \"c.wgsl\""),
            ("bad.wgsl", "#include lib/x.wgsl"),
        ];
        let a = resolve_in(&src, "a.wgsl", &[]).unwrap();
        assert_eq!(a.matches("fn x()").count(), 1);
        assert!(a.find("fn x()").unwrap() < a.find("fn y()").unwrap());
        assert!(matches!(resolve_in(&src, "c.wgsl", &[]), Err(IncludeError::Cycle(_))));
        assert!(matches!(resolve_in(&src, "bad.wgsl", &[]), Err(IncludeError::Malformed { line: 1, .. })));
        assert!(matches!(resolve_in(&src, "nope.wgsl", &[]), Err(IncludeError::Unknown(_))));
        let v = resolve_in(&src, "a.wgsl", &[("lib/y.wgsl", "lib/x.wgsl")]).unwrap();
        assert!(!v.contains("fn y()") && v.matches("fn x()").count() == 1);
    }

    /// Every embedded file is the file on disk (nothing under shaders/ is left out).
    #[test]
    fn every_shader_file_is_embedded() {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shaders");
        let mut on_disk = Vec::new();
        for dir in [root.clone(), root.join("lib")] {
            for e in std::fs::read_dir(&dir).unwrap() {
                let p = e.unwrap().path();
                if p.extension().is_some_and(|x| x == "wgsl") {
                    on_disk.push(p.strip_prefix(&root).unwrap().to_string_lossy().replace('\\', "/"));
                }
            }
        }
        on_disk.sort();
        let mut embedded: Vec<String> = SOURCES.iter().map(|(p, _)| p.to_string()).collect();
        embedded.sort();
        assert_eq!(on_disk, embedded);
    }

    /// No shader reads a uniform buffer: lavapipe (Mesa 22.3) inlines uniform values into a
    /// freshly compiled shader variant at every bind and never frees the machine code (the
    /// deferred renderer leaked ~2.5 MB a frame that way). Parameters are `var<storage, read>`.
    #[test]
    fn no_shader_reads_a_uniform_buffer() {
        for (path, text) in SOURCES {
            assert!(
                !text.contains("var<uniform>"),
                "{path} declares a var<uniform>; use var<storage, read> (see docs/operations.md, sizing)"
            );
        }
    }

    /// Parses and validates every pipeline shader with naga (shaders compile lazily; a broken
    /// one would otherwise only fail when someone reaches its path).
    #[test]
    fn shader_validation() {
        let variants = [
            ("lib/raw_sampling.wgsl", "lib/raw_sampling_filtered.wgsl"),
            ("lib/raw_sampling.wgsl", "lib/raw_sampling_manual.wgsl"),
        ];
        for (path, alias) in pipeline_shaders().flat_map(|p| variants.iter().map(move |v| (p, *v))) {
            let text = resolve_variant(path, &[alias]).unwrap_or_else(|e| panic!("{path}: {e}"));
            let path = &format!("{path} with {}", alias.1);
            let module = naga::front::wgsl::parse_str(&text)
                .unwrap_or_else(|e| panic!("{path}: {}", e.emit_to_string_with_path(&text, path.as_str())));
            let mut v = naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::default(),
            );
            v.validate(&module)
                .unwrap_or_else(|e| panic!("{path}: {}", e.emit_to_string_with_path(&text, path.as_str())));
        }
    }
}
