//! Work split for the CPU passes: pixels in tiles of whole rows (about [`TILE_PIXELS`] each)
//! through rayon, the [`CancelToken`] checked before every tile, so that a cancelled frame
//! stops within about one tile per thread.

use rayon::prelude::*;

use super::super::chunks::CancelToken;
use super::super::error::{RenderError, Result};

/// Pixels per tile: small enough that a tile takes a few milliseconds (cancellation, load
/// balance), large enough that rayon's per-task cost does not show.
pub const TILE_PIXELS: u32 = 1024;

/// Rows per tile of an image `width` pixels wide.
pub fn rows_per_tile(width: u32) -> u32 {
    (TILE_PIXELS / width.max(1)).max(1)
}

/// `f(x, y)` for every pixel of a `width` × `height` image, row-major, tiles in parallel.
/// `Err(Cancelled)` once `cancel` is cancelled.
pub fn map_pixels<T: Send>(
    width: u32,
    height: u32,
    cancel: &CancelToken,
    what: &str,
    f: impl Fn(u32, u32) -> T + Sync,
) -> Result<Vec<T>> {
    let rows = rows_per_tile(width);
    let tiles: Vec<Option<Vec<T>>> = (0..height.div_ceil(rows))
        .into_par_iter()
        .map(|t| {
            if cancel.is_cancelled() {
                return None;
            }
            let (y0, y1) = (t * rows, ((t + 1) * rows).min(height));
            Some((y0..y1).flat_map(|y| (0..width).map(move |x| (x, y))).map(|(x, y)| f(x, y)).collect())
        })
        .collect();
    join_tiles(tiles, width as usize * height as usize, cancel, what)
}

/// The tiles' results in order; `Err(Cancelled)` where the token is cancelled (a tile is
/// skipped, `None`, only once it is, which `check` reports).
fn join_tiles<S>(
    tiles: Vec<Option<Vec<S>>>,
    items: usize,
    cancel: &CancelToken,
    what: &str,
) -> Result<Vec<S>> {
    cancel.check(what)?;
    let mut out = Vec::with_capacity(items);
    for t in tiles {
        out.extend(
            t.ok_or_else(|| RenderError::Cancelled { what: what.into(), reason: "cancelled".into() })?,
        );
    }
    Ok(out)
}

/// `f(x, y, out)` for every pixel of a `width` × `height` image, tiles in parallel, where
/// `out` is the pixel's `per_pixel` items of `buf` (row-major): a pass whose per-pixel result
/// is large writes it in place instead of into a vector per pixel. Returns what `f` returns
/// per pixel, row-major; `Err(Cancelled)` once `cancel` is cancelled (`buf` then holds a part).
pub fn fill_pixels<T: Send, S: Send>(
    width: u32,
    height: u32,
    per_pixel: usize,
    buf: &mut [T],
    cancel: &CancelToken,
    what: &str,
    f: impl Fn(u32, u32, &mut [T]) -> S + Sync,
) -> Result<Vec<S>> {
    let rows = rows_per_tile(width);
    let tile_items = (rows * width) as usize * per_pixel;
    assert_eq!(buf.len(), width as usize * height as usize * per_pixel, "fill_pixels: buffer size");
    let tiles: Vec<Option<Vec<S>>> = buf
        .par_chunks_mut(tile_items.max(1))
        .enumerate()
        .map(|(t, chunk)| {
            if cancel.is_cancelled() {
                return None;
            }
            let y0 = t as u32 * rows;
            Some(
                chunk
                    .chunks_exact_mut(per_pixel)
                    .enumerate()
                    .map(|(i, out)| f(i as u32 % width, y0 + i as u32 / width, out))
                    .collect(),
            )
        })
        .collect();
    join_tiles(tiles, width as usize * height as usize, cancel, what)
}

/// How many independent accumulation buffers a pass splits its work into: one per rayon
/// thread (at most 8, which bounds the memory), so that the same machine sums in the same
/// order every frame.
pub fn groups() -> usize {
    rayon::current_num_threads().clamp(1, 8)
}
