//! Procedural multimodal volumes for benchmarks and tests, made directly on a reference grid.
//!
//! [`hurricane`] imitates the Hurricane Isabel set of the paper (500×500×100, three
//! modalities): a spiral cloud field around an eye, precipitation inside the densest bands,
//! and terrain (solid below a height field over part of the domain). Like the real data it is
//! mostly empty (zero) with smooth fields where it is not, so many voxels share vectors.

use rayon::prelude::*;

use crate::volume::{Channel, ReferenceGrid, ResampledVolume, VoxelType};

/// Parses `WxHxD` (e.g. `500x500x100`).
pub fn parse_dims(s: &str) -> Option<[usize; 3]> {
    let v: Vec<usize> = s.split(['x', 'X', '×']).map(|p| p.trim().parse().ok()).collect::<Option<_>>()?;
    match v[..] {
        [x, y, z] if x > 0 && y > 0 && z > 0 => Some([x, y, z]),
        _ => None,
    }
}

#[inline]
fn hash(mut x: u64) -> u64 {
    x ^= x >> 33;
    x = x.wrapping_mul(0xff51_afd7_ed55_8ccd);
    x ^= x >> 33;
    x = x.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    x ^ (x >> 33)
}

/// Value noise in [0, 1]: trilinear interpolation of hashed lattice values.
fn value_noise(seed: u64, p: [f32; 3]) -> f32 {
    let f = p.map(|v| v.floor());
    let t = [p[0] - f[0], p[1] - f[1], p[2] - f[2]].map(|t| t * t * (3.0 - 2.0 * t));
    let i = f.map(|v| v as i64);
    let lattice = |dx: i64, dy: i64, dz: i64| {
        let h = hash(
            seed ^ ((i[0] + dx) as u64).wrapping_mul(0x9E37_79B9)
                ^ ((i[1] + dy) as u64).wrapping_mul(0x85EB_CA6B_0000)
                ^ ((i[2] + dz) as u64).wrapping_mul(0xC2B2_AE35_0000_0000),
        );
        (h >> 40) as f32 / (1u64 << 24) as f32
    };
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let x00 = lerp(lattice(0, 0, 0), lattice(1, 0, 0), t[0]);
    let x10 = lerp(lattice(0, 1, 0), lattice(1, 1, 0), t[0]);
    let x01 = lerp(lattice(0, 0, 1), lattice(1, 0, 1), t[0]);
    let x11 = lerp(lattice(0, 1, 1), lattice(1, 1, 1), t[0]);
    lerp(lerp(x00, x10, t[1]), lerp(x01, x11, t[1]), t[2])
}

fn fbm(seed: u64, p: [f32; 3], octaves: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, p);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(o as u64 * 7919), q);
        norm += amp;
        amp *= 0.5;
        q = q.map(|v| v * 2.0);
    }
    sum / norm
}

fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn channel(name: &str, data: Vec<f32>, unit: Option<&str>) -> Channel {
    Channel {
        name: name.into(),
        data,
        window: [0.0, 1.0],
        value_range: [0.0, 1.0],
        unit: unit.map(Into::into),
        labels: false,
        source_type: VoxelType::F32,
    }
}

/// A Hurricane-Isabel-like volume: `cloud`, `precip`, `terrain`, deterministic in `seed`.
pub fn hurricane(dims: [usize; 3], seed: u64) -> ResampledVolume {
    let [nx, ny, nz] = dims;
    let slice = nx * ny;
    let n = slice * nz;
    let (fx, fy, fz) = (nx.max(2) as f32 - 1.0, ny.max(2) as f32 - 1.0, nz.max(2) as f32 - 1.0);
    // Height field of the terrain, once per column.
    let height: Vec<f32> = (0..slice)
        .into_par_iter()
        .map(|i| {
            let (u, v) = ((i % nx) as f32 / fx, (i / nx) as f32 / fy);
            // Land in the west and the north-west corner, ocean elsewhere.
            let land = smoothstep(
                0.45,
                0.25,
                u + 0.3 * (v - 0.5).abs() + 0.1 * fbm(seed ^ 11, [u * 6.0, v * 6.0, 0.0], 3),
            );
            land * (0.05 + 0.2 * fbm(seed ^ 13, [u * 12.0, v * 12.0, 0.5], 4))
        })
        .collect();
    let mut cloud = vec![0f32; n];
    let mut precip = vec![0f32; n];
    let mut terrain = vec![0f32; n];
    cloud
        .par_chunks_mut(slice)
        .zip(precip.par_chunks_mut(slice))
        .zip(terrain.par_chunks_mut(slice))
        .enumerate()
        .for_each(|(z, ((c, p), t))| {
            let w = z as f32 / fz;
            // Clouds live between 5 % and 85 % of the height, densest at a third.
            let profile = smoothstep(0.05, 0.2, w) * smoothstep(0.85, 0.5, w);
            for i in 0..slice {
                let (u, v) = ((i % nx) as f32 / fx, (i / nx) as f32 / fy);
                let h = height[i];
                t[i] = smoothstep(h + 0.02, h - 0.02, w) * (h > 0.0) as u8 as f32;
                if profile <= 0.0 {
                    continue;
                }
                let (dx, dy) = (u - 0.55, v - 0.5);
                let r = (dx * dx + dy * dy).sqrt();
                let base = smoothstep(0.03, 0.07, r) * (-((r - 0.18) / 0.17).powi(2)).exp() * profile;
                // The arms and the noise scale `base` by at most 1.4: below the cloud threshold
                // the voxel stays empty whatever they are.
                if base * 1.4 <= 0.12 {
                    continue;
                }
                let theta = dy.atan2(dx);
                let arms = 0.5 + 0.5 * (3.0 * theta + 18.0 * r - 4.0 * w).sin();
                let noise = fbm(seed ^ 17, [u * 10.0, v * 10.0, w * 4.0], 4);
                let density = base * (0.35 + 0.65 * arms) * (0.6 + 0.8 * noise);
                let cv = smoothstep(0.12, 0.9, density);
                c[i] = cv;
                if cv > 0.55 && w < 0.6 {
                    let rain = smoothstep(0.55, 0.95, cv)
                        * smoothstep(0.6, 0.3, w)
                        * fbm(seed ^ 19, [u * 20.0, v * 20.0, w * 3.0], 2);
                    p[i] = smoothstep(0.15, 0.6, rain);
                }
            }
        });
    ResampledVolume {
        name: format!("synthetic-hurricane-{nx}x{ny}x{nz}"),
        grid: ReferenceGrid { dims, spacing: [1.0; 3], origin: [0.0; 3] },
        channels: vec![
            channel("cloud", cloud, None),
            channel("precip", precip, None),
            channel("terrain", terrain, None),
        ],
    }
}

/// [`hurricane`] with white noise of ±`amplitude` added to every voxel of every modality
/// (clamped to [0, 1]), like a sensor's noise floor: most voxels get their own vector, which is
/// what a K-in-the-millions clustering needs to be tested on.
pub fn noisy_hurricane(dims: [usize; 3], seed: u64, amplitude: f32) -> ResampledVolume {
    let mut v = hurricane(dims, seed);
    for (c, ch) in v.channels.iter_mut().enumerate() {
        let s = hash(seed ^ (0xA5A5 + c as u64));
        ch.data.par_iter_mut().enumerate().for_each(|(i, x)| {
            let h = hash(s ^ i as u64);
            let r = (h >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
            *x = (*x + amplitude * r).clamp(0.0, 1.0);
        });
    }
    v.name = format!("{}-noise-{amplitude}", v.name);
    v
}

/// A standard normal deviate from two hashes (Box–Muller), deterministic per `(seed, i)`.
#[inline]
fn gaussian(seed: u64, i: u64) -> f32 {
    let a = hash(seed ^ i.wrapping_mul(2));
    let b = hash(seed ^ i.wrapping_mul(2).wrapping_add(1));
    // u in (0, 1]: never 0, so the logarithm is finite.
    let u = ((a >> 40) as f32 + 1.0) / (1u64 << 24) as f32;
    let v = (b >> 40) as f32 / (1u64 << 24) as f32;
    (-2.0 * u.ln()).sqrt() * (std::f32::consts::TAU * v).cos()
}

/// [`hurricane`] as a simulation or an instrument writes it: float fields with Gaussian
/// measurement noise of standard deviation `sigma` (in units of the fields' [0, 1] range) on
/// every voxel of every modality, **not** clamped, on a grid of `spacing_mm` voxels. The
/// values are not normalized: reading them back from files windows them (percentiles) like
/// any data. Nearly every voxel gets its own quantized vector (at σ = 0.1: about 21 M distinct
/// vectors of 25 M voxels at 500×500×100), which is what the scalable clustering path is
/// for.
pub fn measured_hurricane(dims: [usize; 3], seed: u64, sigma: f32, spacing_mm: f32) -> ResampledVolume {
    let mut v = hurricane(dims, seed);
    for (c, ch) in v.channels.iter_mut().enumerate() {
        let s = hash(seed ^ (0x5EED_0000 + c as u64));
        ch.data.par_iter_mut().enumerate().for_each(|(i, x)| *x += sigma * gaussian(s, i as u64));
        let (lo, hi) = ch
            .data
            .par_iter()
            .fold(|| (f32::INFINITY, f32::NEG_INFINITY), |(l, h), &x| (l.min(x), h.max(x)))
            .reduce(|| (f32::INFINITY, f32::NEG_INFINITY), |a, b| (a.0.min(b.0), a.1.max(b.1)));
        ch.value_range = [lo as f64, hi as f64];
    }
    v.grid.spacing = [spacing_mm as f64; 3];
    v.name = format!("{}-sigma-{sigma}", v.name);
    v
}

/// The volume as file modalities (float32, `world_from_voxel` from its grid), for writing
/// files.
pub fn to_modalities(v: &ResampledVolume) -> crate::volume::MultiVolume {
    let g = &v.grid;
    let world_from_voxel = glam::DMat4::from_cols(
        glam::DVec4::new(g.spacing[0], 0.0, 0.0, 0.0),
        glam::DVec4::new(0.0, g.spacing[1], 0.0, 0.0),
        glam::DVec4::new(0.0, 0.0, g.spacing[2], 0.0),
        glam::DVec4::new(g.origin[0], g.origin[1], g.origin[2], 1.0),
    );
    crate::volume::MultiVolume {
        name: v.name.clone(),
        modalities: v
            .channels
            .iter()
            .map(|c| {
                crate::volume::Modality::new(
                    c.name.clone(),
                    g.dims,
                    crate::volume::Voxels::F32(c.data.clone()),
                    world_from_voxel,
                )
            })
            .collect(),
    }
}

/// `modalities` soft blobs and shells on a `dims` grid: modality i is a sum of Gaussian blobs
/// at its own positions plus a spherical shell, so the modalities are only partly
/// correlated. Deterministic in `seed`.
pub fn blobs(dims: [usize; 3], modalities: usize, seed: u64) -> ResampledVolume {
    let [nx, ny, nz] = dims;
    let n = nx * ny * nz;
    let channels = (0..modalities)
        .map(|m| {
            let s = hash(seed ^ (m as u64 + 1).wrapping_mul(0x1234_5678_9ABC));
            let centres: Vec<[f32; 4]> = (0..5)
                .map(|b| {
                    let h = hash(s.wrapping_add(b));
                    let f = |k: u32| ((h >> (k * 12)) & 0xfff) as f32 / 4095.0;
                    [0.2 + 0.6 * f(0), 0.2 + 0.6 * f(1), 0.2 + 0.6 * f(2), 0.08 + 0.15 * f(3)]
                })
                .collect();
            let shell_r = 0.3 + 0.1 * (m as f32 % 3.0);
            let data = (0..n)
                .into_par_iter()
                .map(|i| {
                    let p = [
                        (i % nx) as f32 / nx.max(1) as f32,
                        ((i / nx) % ny) as f32 / ny.max(1) as f32,
                        (i / (nx * ny)) as f32 / nz.max(1) as f32,
                    ];
                    let mut v = 0.0;
                    for c in &centres {
                        let d2 = (p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2);
                        v += (-d2 / (c[3] * c[3])).exp() * 0.6;
                    }
                    let r = ((p[0] - 0.5).powi(2) + (p[1] - 0.5).powi(2) + (p[2] - 0.5).powi(2)).sqrt();
                    v += 0.5 * (-((r - shell_r) / 0.03).powi(2)).exp();
                    v += 0.05 * value_noise(s, [p[0] * 9.0, p[1] * 9.0, p[2] * 9.0]);
                    v.clamp(0.0, 1.0)
                })
                .collect();
            channel(&format!("m{m}"), data, None)
        })
        .collect();
    ResampledVolume {
        name: format!("synthetic-blobs-{modalities}"),
        grid: ReferenceGrid { dims, spacing: [1.0; 3], origin: [0.0; 3] },
        channels,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dims_parse() {
        assert_eq!(parse_dims("500x500x100"), Some([500, 500, 100]));
        assert_eq!(parse_dims("5x5"), None);
        assert_eq!(parse_dims("0x5x5"), None);
    }

    #[test]
    fn hurricane_is_deterministic_normalized_and_mostly_empty() {
        let a = hurricane([40, 40, 10], 1);
        let b = hurricane([40, 40, 10], 1);
        for (x, y) in a.channels.iter().zip(&b.channels) {
            assert_eq!(x.data, y.data);
            assert!(x.data.iter().all(|v| (0.0..=1.0).contains(v)));
        }
        let cloud = &a.channels[0].data;
        let nonzero = cloud.iter().filter(|&&v| v > 0.0).count();
        assert!(nonzero > cloud.len() / 20 && nonzero < cloud.len() / 2, "{nonzero} of {}", cloud.len());
        assert!(a.channels[2].data.contains(&1.0));
    }
}
