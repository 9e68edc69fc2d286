//! Small synthetic volumes for tests and examples: blocks, slabs, spheres, soft blobs, a mini
//! multimodal phantom. Deterministic; built directly on a reference grid.

use crate::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};

/// A channel with the normalized `data` (window [0, 1]).
pub fn channel(name: &str, data: Vec<f32>) -> Channel {
    Channel {
        name: name.to_string(),
        data,
        window: [0.0, 1.0],
        value_range: [0.0, 1.0],
        unit: None,
        labels: false,
        source_type: VoxelType::F32,
    }
}

/// A grid with voxel (0, 0, 0) at the world origin.
pub fn grid(dims: [usize; 3], spacing: [f64; 3]) -> ReferenceGrid {
    ReferenceGrid { dims, spacing, origin: [0.0; 3] }
}

/// A volume whose modality `m` at voxel (i, j, k) is `f(i, j, k)[m]`.
pub fn from_fn(
    name: &str,
    dims: [usize; 3],
    spacing: [f64; 3],
    modalities: &[&str],
    f: impl Fn(usize, usize, usize) -> Vec<f32>,
) -> ResampledVolume {
    let g = grid(dims, spacing);
    let mut data = vec![Vec::with_capacity(g.voxel_count()); modalities.len()];
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let v = f(i, j, k);
                for (m, d) in data.iter_mut().enumerate() {
                    d.push(v.get(m).copied().unwrap_or(0.0));
                }
            }
        }
    }
    ResampledVolume {
        name: name.to_string(),
        grid: g,
        channels: modalities.iter().zip(data).map(|(n, d)| channel(n, d)).collect(),
    }
}

/// One modality `"density"` equal to `value` everywhere.
pub fn uniform_block(dims: [usize; 3], spacing: [f64; 3], value: f32) -> ResampledVolume {
    from_fn("block", dims, spacing, &["density"], |_, _, _| vec![value])
}

/// A smooth step from 0 to 1 over about one voxel as `d` goes from −0.5 to 0.5.
fn edge(d: f32) -> f32 {
    (0.5 - d).clamp(0.0, 1.0)
}

/// A mini multimodal phantom of `size`³ voxels: a skull-like shell (`shell`), soft tissue
/// with inner structure (`tissue`), a tube through both (`vessel`); they overlap only partly.
pub fn mini_phantom(size: usize) -> ResampledVolume {
    let n = size as f32;
    let c = 0.5 * (n - 1.0);
    from_fn("mini-phantom", [size; 3], [1.0; 3], &["shell", "tissue", "vessel"], |i, j, k| {
        let (x, y, z) = ((i as f32 - c) / n, (j as f32 - c) / n, (k as f32 - c) / n);
        let r = (x * x + y * y * 1.2 + z * z * 0.9).sqrt();
        let shell = edge(((r - 0.40).abs() - 0.04) * n) * 0.9;
        let inner = (1.0 - r / 0.36).clamp(0.0, 1.0);
        let lobes = 0.5 + 0.5 * (9.0 * x).sin() * (7.0 * y).cos() * (5.0 * z + 1.0).sin();
        let tissue = inner * (0.35 + 0.65 * lobes);
        let dx = x - 0.12 * (6.0 * z).sin();
        let dy = y + 0.1;
        let vessel = edge(((dx * dx + dy * dy).sqrt() - 0.06) * n);
        vec![shell, tissue, vessel]
    })
}

/// A slab across x-y (voxels with `z0 <= k < z1` are `value`) and a sphere of radius `r`
/// voxels at `centre`, both in one modality `"density"`.
pub fn sphere_over_slab(
    dims: [usize; 3],
    z0: usize,
    z1: usize,
    centre: [f32; 3],
    r: f32,
    value: f32,
) -> ResampledVolume {
    from_fn("sphere-over-slab", dims, [1.0; 3], &["density"], |i, j, k| {
        let slab = if (z0..z1).contains(&k) { value } else { 0.0 };
        let d = ((i as f32 - centre[0]).powi(2)
            + (j as f32 - centre[1]).powi(2)
            + (k as f32 - centre[2]).powi(2))
        .sqrt();
        let sphere = edge(d - r) * value;
        vec![slab.max(sphere)]
    })
}
