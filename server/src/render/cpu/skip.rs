//! Empty-space skipping for the CPU deferred passes: a grid of bricks of [`BRICK`]³ voxels,
//! each marked *clear* when it and its 26 neighbours hold no voxel with opacity. A sample
//! whose voxel lies in a clear brick has every voxel within [`BRICK`] of it empty (Chebyshev
//! distance), so the samples of the next [`SkipGrid::reach`] voxels along any ray read
//! opacity 0 — whether they take the nearest voxel (visibility) or the 8 corners of a
//! trilinear cell (light rays) — and can be stepped over without changing a pixel.

use glam::Vec3;
use rayon::prelude::*;

/// Brick edge in voxels.
pub const BRICK: u32 = 8;

/// Per brick, whether it and its neighbours are empty.
pub struct SkipGrid {
    dims: [u32; 3],
    bricks: [u32; 3],
    clear: Vec<bool>,
}

impl SkipGrid {
    /// The grid of a volume of `dims` voxels where `occupied(i)` says whether voxel `i`
    /// (x-fastest index) has opacity.
    pub fn new(dims: [u32; 3], occupied: impl Fn(usize) -> bool + Sync) -> SkipGrid {
        let bricks = dims.map(|d| d.div_ceil(BRICK).max(1));
        let nb = (bricks[0] * bricks[1] * bricks[2]) as usize;
        let brick_index = |b: [u32; 3]| (b[0] + bricks[0] * (b[1] + bricks[1] * b[2])) as usize;
        // Any voxel with opacity, per brick (a z-slab of bricks per task).
        let slabs: Vec<Vec<bool>> = (0..bricks[2])
            .into_par_iter()
            .map(|bz| {
                let mut any = vec![false; (bricks[0] * bricks[1]) as usize];
                for z in bz * BRICK..((bz + 1) * BRICK).min(dims[2]) {
                    for y in 0..dims[1] {
                        for x in 0..dims[0] {
                            let i = (x + dims[0] * (y + dims[1] * z)) as usize;
                            if occupied(i) {
                                any[(x / BRICK + bricks[0] * (y / BRICK)) as usize] = true;
                            }
                        }
                    }
                }
                any
            })
            .collect();
        let any: Vec<bool> = slabs.concat();
        let clear = (0..nb)
            .map(|b| {
                let b = b as u32;
                let c = [b % bricks[0], (b / bricks[0]) % bricks[1], b / (bricks[0] * bricks[1])];
                let range = |k: usize| c[k].saturating_sub(1)..=(c[k] + 1).min(bricks[k] - 1);
                !range(2).any(|z| range(1).any(|y| range(0).any(|x| any[brick_index([x, y, z])])))
            })
            .collect();
        SkipGrid { dims, bricks, clear }
    }

    /// Whether the voxel of (clamped) voxel coordinates `pv` lies in a clear brick.
    #[inline]
    pub fn is_clear(&self, pv: Vec3) -> bool {
        let v = |k: usize, p: f32| (p.max(0.0) as u32).min(self.dims[k] - 1) / BRICK;
        let b = [v(0, pv.x), v(1, pv.y), v(2, pv.z)];
        self.clear[(b[0] + self.bricks[0] * (b[1] + self.bricks[1] * b[2])) as usize]
    }

    /// How far (voxels, Chebyshev) from a sample in a clear brick every sample still reads
    /// opacity 0: the brick less one voxel for rounding to the nearest voxel and one for the
    /// upper corner of a trilinear cell.
    pub const fn reach() -> f32 {
        (BRICK - 2) as f32
    }

    /// Samples to step over after one in a clear brick, for a ray advancing `step` voxel
    /// coordinates per sample.
    #[inline]
    pub fn samples_within_reach(step: Vec3) -> u32 {
        let s = step.abs().max_element();
        if s > 0.0 { (Self::reach() / s).floor().min(1e6) as u32 } else { 1_000_000 }
    }

    /// Bytes held.
    pub fn bytes(&self) -> u64 {
        self.clear.len() as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_brick_is_clear_only_with_empty_neighbours() {
        let dims = [40, 24, 16];
        // One occupied voxel at (20, 3, 3): brick (2, 0, 0).
        let g = SkipGrid::new(dims, |i| i == (20 + 40 * (3 + 24 * 3)));
        assert!(!g.is_clear(Vec3::new(20.0, 3.0, 3.0)));
        assert!(!g.is_clear(Vec3::new(8.0, 12.0, 12.0)), "a neighbour brick");
        assert!(g.is_clear(Vec3::new(0.0, 0.0, 0.0)), "two bricks away");
        assert!(g.is_clear(Vec3::new(39.0, 23.0, 15.0)));
        // Every voxel within reach of a clear brick's voxels is empty.
        for z in 0..16u32 {
            for y in 0..24u32 {
                for x in 0..40u32 {
                    let p = Vec3::new(x as f32, y as f32, z as f32);
                    if g.is_clear(p) {
                        let d = [x.abs_diff(20), y.abs_diff(3), z.abs_diff(3)];
                        assert!(d.iter().any(|&d| d > BRICK), "{p}");
                    }
                }
            }
        }
        // Outside the grid the position clamps to the edge voxel.
        assert_eq!(g.is_clear(Vec3::new(-5.0, -5.0, -5.0)), g.is_clear(Vec3::ZERO));
        assert_eq!(g.is_clear(Vec3::new(f32::NAN, 0.0, 0.0)), g.is_clear(Vec3::ZERO));
    }

    #[test]
    fn the_skip_never_leaves_the_reach() {
        assert_eq!(SkipGrid::samples_within_reach(Vec3::new(0.5, 0.1, -0.2)), 12);
        assert_eq!(SkipGrid::samples_within_reach(Vec3::new(0.0, 0.0, 7.0)), 0);
        assert!(SkipGrid::samples_within_reach(Vec3::ZERO) > 0);
    }
}
