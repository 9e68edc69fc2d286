//! The constants the shaders share with Rust, written once, here, in Rust: [`constants_wgsl`]
//! generates `shaders/lib/constants.wgsl` from them, which `lib/common.wgsl` includes (so
//! every pipeline sees them). A test keeps the file equal to the generated text;
//! `MMVI_UPDATE_WGSL=1 cargo test -p mmvi --lib wgsl_constants` rewrites it after a change.
//!
//! The matching check for structs (sizes and member offsets of every uniform against its
//! `bytemuck` twin, through naga's reflection) is `wgsl_layout`'s test.

use super::clip::{MAX_CLIP_PLANES, PLANE_EPS};
use super::deferred::uniforms::{
    DFLAG_FLOAT_ACCUM, DFLAG_KEEP_LINEAR, DFLAG_PAPER_ENTRY, MAX_LAYERS, NO_HIT, counter,
};
use super::scene::MAX_LIGHTS;
use super::uniforms::{FLAG_KEEP_LINEAR, MAX_MODALITIES, SHADOW_TERMINATION, TF_SIZE, VIEW_TERMINATION};

/// A constant's value, typed as WGSL will see it.
#[derive(Clone, Copy, Debug)]
enum Value {
    U32(u32),
    F32(f32),
}

/// (comment above a group or "", WGSL name, value), in the order they are written.
fn constants() -> Vec<(&'static str, &'static str, Value)> {
    use Value::{F32, U32};
    let slot = |n: usize| U32(n as u32);
    vec![
        ("Limits (render::scene, render::uniforms, render::clip).", "MAX_LIGHTS", slot(MAX_LIGHTS)),
        ("", "MAX_MODALITIES", slot(MAX_MODALITIES)),
        ("", "TF_SIZE", U32(TF_SIZE)),
        ("", "MAX_CLIP_PLANES", slot(MAX_CLIP_PLANES)),
        (
            "Normal · direction this small counts as parallel to a clip plane (render::clip).",
            "PLANE_EPS",
            F32(PLANE_EPS),
        ),
        ("Rays stop below these transmittances.", "VIEW_TERMINATION", F32(VIEW_TERMINATION)),
        ("", "SHADOW_TERMINATION", F32(SHADOW_TERMINATION)),
        ("FrameInfo.size.w flags of the ray casters.", "FLAG_KEEP_LINEAR", U32(FLAG_KEEP_LINEAR)),
        (
            "Most visibility nodes per pixel (quality.layers is 7, 15, 31 or 63).",
            "MAX_LAYERS",
            U32(MAX_LAYERS),
        ),
        ("Depth of the first node of a pixel whose ray hits nothing.", "NO_HIT", F32(NO_HIT)),
        ("DeferredInfo.config.z flags.", "DFLAG_PAPER_ENTRY", U32(DFLAG_PAPER_ENTRY)),
        ("", "DFLAG_FLOAT_ACCUM", U32(DFLAG_FLOAT_ACCUM)),
        ("", "DFLAG_KEEP_LINEAR", U32(DFLAG_KEEP_LINEAR)),
        (
            "Counter slots (render::deferred::uniforms::counter; DeferredInfo.config.w rows each,\n// row = camera row or light-image row).",
            "C_VIS_SAMPLES",
            slot(counter::VIS_SAMPLES),
        ),
        ("", "C_VIS_HIT_PIXELS", slot(counter::VIS_HIT_PIXELS)),
        ("", "C_VIS_MERGES", slot(counter::VIS_MERGES)),
        ("", "C_ENTRY_WRITES", slot(counter::ENTRY_WRITES)),
        ("", "C_RAYS_CAST", slot(counter::RAYS_CAST)),
        ("", "C_RAYS_SKIPPED", slot(counter::RAYS_SKIPPED)),
        ("", "C_ATTEN_SAMPLES", slot(counter::ATTEN_SAMPLES)),
        ("", "C_BAND_SAMPLES", slot(counter::BAND_SAMPLES)),
        ("", "C_SPLATS", slot(counter::SPLATS)),
        ("", "C_NEGLIGIBLE", slot(counter::NEGLIGIBLE)),
        ("", "C_RAYS_TERMINATED", slot(counter::RAYS_TERMINATED)),
        ("", "C_SPLAT_FLUSHES", slot(counter::SPLAT_FLUSHES)),
        ("", "COUNTER_SLOTS", slot(counter::SLOTS)),
    ]
}

/// The text of `shaders/lib/constants.wgsl`.
pub fn constants_wgsl() -> String {
    let mut out = String::from(
        "// GENERATED from Rust by render::wgsl_constants::constants_wgsl: do not edit.\n\
         // Regenerate: MMVI_UPDATE_WGSL=1 cargo test -p mmvi --lib wgsl_constants\n",
    );
    for (comment, name, value) in constants() {
        if !comment.is_empty() {
            out += &format!("\n// {comment}\n");
        }
        let (ty, lit) = match value {
            Value::U32(v) => ("u32", format!("{v}u")),
            // `{:?}` is the shortest text that reads back to the same f32 (1e-3 → "0.001",
            // 1e30 → "1e30"), always with a `.` or an exponent, so WGSL reads it as a float.
            Value::F32(v) => ("f32", format!("{v:?}")),
        };
        out += &format!("const {name}: {ty} = {lit};\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shaders/lib/constants.wgsl");

    #[test]
    fn wgsl_constants_file_is_generated_from_rust() {
        let want = constants_wgsl();
        if std::env::var_os("MMVI_UPDATE_WGSL").is_some() {
            let tmp = format!("{PATH}.tmp");
            std::fs::write(&tmp, &want).unwrap();
            std::fs::rename(&tmp, PATH).unwrap();
        }
        let have = std::fs::read_to_string(PATH).unwrap();
        assert_eq!(
            have, want,
            "shaders/lib/constants.wgsl is not what Rust generates: \
             run MMVI_UPDATE_WGSL=1 cargo test -p mmvi --lib wgsl_constants"
        );
        // The embedded copy is the file.
        assert_eq!(
            super::super::shader_lib::resolve("lib/constants.wgsl").unwrap().trim_end(),
            want.trim_end()
        );
    }

    #[test]
    fn wgsl_constants_are_defined_nowhere_else() {
        for (path, text) in super::super::shader_lib::SOURCES {
            if *path == "lib/constants.wgsl" {
                continue;
            }
            for (_, name, _) in constants() {
                let decl = format!("const {name}:");
                assert!(!text.contains(&decl), "{path} declares {name}, which lib/constants.wgsl owns");
            }
        }
    }
}
