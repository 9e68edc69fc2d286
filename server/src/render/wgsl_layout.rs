//! Every struct a shader reads from a uniform or storage buffer has a `#[repr(C)]` +
//! `bytemuck::Pod` twin in Rust; this test compares the two through naga's reflection: the
//! WGSL struct's size and each member's name and offset against `size_of` and `offset_of!`
//! of the Rust twin. It also fails when a pipeline binds a struct the table does not name,
//! so a new uniform cannot slip past it.

use std::collections::BTreeSet;
use std::mem::{offset_of, size_of};

use super::clip::ClipUniform;
use super::deferred::uniforms::{ClusterUniform, DeferredUniform, LightCamera};
use super::deferred::{DeferredKey, DeferredPass};
use super::shader_lib;
use super::uniforms::{FrameUniform, LightUniform, VolumeUniform};
use super::volume_gpu::Sampling;
use crate::transform::gpu_kmeans::AssignUniform;

/// A Rust twin: WGSL struct name, Rust type name, size, and (member, offset) in order.
struct Twin {
    wgsl: &'static str,
    rust: &'static str,
    size: usize,
    members: Vec<(&'static str, usize)>,
}

macro_rules! twin {
    ($wgsl:literal, $ty:ty, [$($field:ident),* $(,)?]) => {
        Twin {
            wgsl: $wgsl,
            rust: stringify!($ty),
            size: size_of::<$ty>(),
            members: vec![$((stringify!($field), offset_of!($ty, $field))),*],
        }
    };
}

fn twins() -> Vec<Twin> {
    vec![
        twin!(
            "VolumeInfo",
            VolumeUniform,
            [
                dims, modalities, bricks, brick_edge, spacing, ds_ref, origin, box_min, box_max, label_mask,
                pad0, pad1, pad2
            ]
        ),
        twin!("LightInfo", LightUniform, [vector, point, radiance, distance2]),
        twin!("AssignInfo", AssignUniform, [queries, centres, groups_x, pad0]),
        twin!("ClipInfo", ClipUniform, [lo, plane_count, hi, pad0, planes]),
        twin!(
            "FrameInfo",
            FrameUniform,
            [
                eye,
                perspective,
                forward,
                pad0,
                right,
                half_width,
                up,
                half_height,
                background,
                ambient,
                width,
                height,
                light_count,
                flags,
                step_voxels,
                phase_g,
                gradient_shading,
                pad1,
                first_row,
                rows,
                visible_mask,
                pad2,
                clip,
                lights
            ]
        ),
        twin!(
            "LightCamera",
            LightCamera,
            [origin, point, forward, half_extent, right, texel_footprint, up, pad0]
        ),
        twin!(
            "DeferredInfo",
            DeferredUniform,
            [
                layers,
                light_side,
                flags,
                counter_rows,
                node_threshold,
                fixed_scale,
                negligible_visibility,
                light_termination,
                pixel_area,
                light_depth_pad,
                view_pad,
                splat_gate,
                light_step,
                attenuation_stride,
                pad0,
                pad1,
                dilation,
                light_index,
                pad2,
                pad3,
                cam,
                light
            ]
        ),
        twin!(
            "ClusterInfo",
            ClusterUniform,
            [
                count,
                per_line,
                texels_per_cluster,
                label_mask,
                error_unit,
                error_strength,
                has_error_volume,
                pad0,
                visible_mask,
                pad1,
                pad2,
                pad3
            ]
        ),
    ]
}

/// Every pipeline's resolved WGSL: the ray casters with both sampling variants, every
/// deferred pass with every variant the pipeline cache can build.
fn pipeline_sources() -> Vec<(String, String)> {
    let mut out = Vec::new();
    for sampling in ["lib/raw_sampling_filtered.wgsl", "lib/raw_sampling_manual.wgsl"] {
        for p in shader_lib::pipeline_shaders() {
            let text = shader_lib::resolve_variant(p, &[("lib/raw_sampling.wgsl", sampling)])
                .unwrap_or_else(|e| panic!("{p}: {e}"));
            out.push((format!("{p} with {sampling}"), text));
        }
    }
    let passes = [
        DeferredPass::Preclassify,
        DeferredPass::LightVolumes,
        DeferredPass::Visibility,
        DeferredPass::Entry,
        DeferredPass::Light,
        DeferredPass::Resolve,
    ];
    for raw in [None, Some(Sampling::Filtered), Some(Sampling::Manual)] {
        for (float_accum, light_pre) in [(false, false), (false, true), (true, true)] {
            for pass in passes {
                if matches!(pass, DeferredPass::Preclassify | DeferredPass::LightVolumes) && raw.is_some() {
                    continue;
                }
                let key = DeferredKey {
                    pass,
                    gradient_shading: true,
                    vis_post: true,
                    light_pre,
                    error_aware: true,
                    float_accum,
                    raw,
                };
                out.push((format!("{key:?}"), key.source().unwrap()));
            }
        }
    }
    out
}

/// The name of `ty`, looking through arrays (a storage buffer of structs).
fn struct_name(module: &naga::Module, mut ty: naga::Handle<naga::Type>) -> Option<String> {
    loop {
        let t = &module.types[ty];
        match &t.inner {
            naga::TypeInner::Struct { .. } => return t.name.clone(),
            naga::TypeInner::Array { base, .. } | naga::TypeInner::BindingArray { base, .. } => ty = *base,
            _ => return None,
        }
    }
}

#[test]
fn every_uniform_struct_matches_its_rust_twin() {
    let twins = twins();
    let mut seen = BTreeSet::new();
    for (what, text) in pipeline_sources() {
        let module = naga::front::wgsl::parse_str(&text)
            .unwrap_or_else(|e| panic!("{what}: {}", e.emit_to_string_with_path(&text, what.as_str())));
        // Every struct bound as a uniform or storage buffer has a twin.
        for (_, var) in module.global_variables.iter() {
            let bound = matches!(var.space, naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. });
            if let (true, Some(name)) = (bound, struct_name(&module, var.ty)) {
                assert!(
                    twins.iter().any(|t| t.wgsl == name),
                    "{what}: `{name}` is bound as a buffer but has no Rust twin in render::wgsl_layout"
                );
            }
        }
        // Every twin this module declares has the same size and members at the same offsets.
        for (_, ty) in module.types.iter() {
            let (Some(name), naga::TypeInner::Struct { members, span }) = (&ty.name, &ty.inner) else {
                continue;
            };
            let Some(twin) = twins.iter().find(|t| t.wgsl == name) else { continue };
            seen.insert(twin.wgsl);
            assert_eq!(
                *span as usize, twin.size,
                "{what}: WGSL `{name}` is {span} bytes, Rust `{}` {}",
                twin.rust, twin.size
            );
            let wgsl: Vec<(String, usize)> =
                members.iter().map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize)).collect();
            let rust: Vec<(String, usize)> = twin.members.iter().map(|(n, o)| (n.to_string(), *o)).collect();
            assert_eq!(wgsl, rust, "{what}: members (name, offset) of WGSL `{name}` vs Rust `{}`", twin.rust);
        }
    }
    let all: BTreeSet<&str> = twins.iter().map(|t| t.wgsl).collect();
    assert_eq!(seen, all, "every twin is declared by some pipeline");
}
