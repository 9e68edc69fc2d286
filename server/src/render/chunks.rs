//! Frames in chunks: every pass is dispatched in slices of image rows, each slice its own
//! submission, and a [`CancelToken`] is checked between slices. A frame whose scene is outdated,
//! whose deadline passed or whose server is stopping is abandoned within one slice, not
//! finished.
//!
//! The slice size is paced: each pass of a frame starts with a slice of at most 4096
//! invocations, and [`ChunkPacer`] learns the pass's cost per invocation in this frame (an
//! exponential average over the slices it times) and sizes the next slice to take about
//! [`ChunkPacer::target`] (default 40 ms; `MMVI_SLICE_MS`; GPU timestamps for pass timing only when slicing is off). On a fast GPU a pass is a few
//! slices; on lavapipe a full-size light pass becomes hundreds. Slicing never changes
//! a pixel: every pass computes each pixel (or light texel) on its own, and the splats of the
//! light pass are order-independent sums.
//!
//! The shaders see the slice in `frame.first_row` and `frame.rows`
//! (`shaders/lib/common.wgsl`).

use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::error::{RenderError, Result};

/// A shared flag that stops a frame between two of its slices (and an optional deadline).
/// Cheap to clone; every clone sees [`CancelToken::cancel`].
#[derive(Clone, Debug, Default)]
pub struct CancelToken {
    flag: Arc<AtomicBool>,
    deadline: Option<Instant>,
}

impl CancelToken {
    /// A token that is never cancelled unless [`CancelToken::cancel`] is called.
    pub fn new() -> CancelToken {
        CancelToken::default()
    }

    /// The same flag, also cancelled once `deadline` has passed.
    pub fn with_deadline(&self, deadline: Instant) -> CancelToken {
        let deadline = Some(self.deadline.map_or(deadline, |d| d.min(deadline)));
        CancelToken { flag: self.flag.clone(), deadline }
    }

    pub fn cancel(&self) {
        self.flag.store(true, Ordering::Release);
    }

    pub fn is_cancelled(&self) -> bool {
        self.flag.load(Ordering::Acquire) || self.deadline.is_some_and(|d| Instant::now() >= d)
    }

    /// `Err(RenderError::Cancelled)` once cancelled (or past the deadline).
    pub fn check(&self, what: &str) -> Result<()> {
        if self.flag.load(Ordering::Acquire) {
            return Err(RenderError::Cancelled { what: what.into(), reason: "cancelled".into() });
        }
        if self.deadline.is_some_and(|d| Instant::now() >= d) {
            return Err(RenderError::Cancelled { what: what.into(), reason: "past its deadline".into() });
        }
        Ok(())
    }
}

/// The pass a slice belongs to (the pacer keeps one cost per pass).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SlicedPass {
    Standard,
    Reference,
    Visibility,
    Entry,
    Light,
    Resolve,
}

/// Sizes row slices so that each takes about `target` on this adapter.
#[derive(Debug)]
pub struct ChunkPacer {
    target: Duration,
    /// Seconds per invocation (one pixel or light texel), smoothed, per pass.
    cost: HashMap<SlicedPass, f64>,
}

/// Invocations of the first slice of a pass in a frame (at most 16 rows): small, so that a
/// pass whose cost is not known yet in this frame cannot run long unchecked.
const FIRST_INVOCATIONS: u32 = 4096;
/// Weight of the newest slice in the smoothed cost.
const SMOOTHING: f64 = 0.5;

impl Default for ChunkPacer {
    fn default() -> Self {
        ChunkPacer { target: Duration::from_millis(40), cost: HashMap::new() }
    }
}

impl ChunkPacer {
    /// The default pacer, or one aiming at `MMVI_SLICE_MS` milliseconds per slice when that is
    /// set (a positive number; `0` dispatches whole passes).
    pub fn from_env() -> ChunkPacer {
        let mut p = ChunkPacer::default();
        if let Some(ms) = std::env::var("MMVI_SLICE_MS").ok().and_then(|v| v.trim().parse::<u64>().ok()) {
            p.set_target(if ms == 0 { Duration::MAX } else { Duration::from_millis(ms) });
        }
        p
    }

    /// The slice duration aimed at (how late a cancellation can take effect).
    pub fn target(&self) -> Duration {
        self.target
    }

    /// Sets the slice duration; at least 1 ms. `Duration::MAX` dispatches whole passes.
    pub fn set_target(&mut self, target: Duration) {
        self.target = target.max(Duration::from_millis(1));
    }

    /// Rows of the next slice of `pass` over an image `width` invocations wide with `left`
    /// rows to go: a multiple of 8 (the workgroup height) unless it is the rest, at least 8.
    pub fn rows(&self, pass: SlicedPass, width: u32, left: u32) -> u32 {
        let rows = match self.cost.get(&pass) {
            Some(&c) if c > 0.0 => {
                let per_row = c * width.max(1) as f64;
                (self.target.as_secs_f64() / per_row).floor().clamp(1.0, u32::MAX as f64) as u32
            }
            Some(_) => u32::MAX,
            None => (FIRST_INVOCATIONS / width.max(1)).clamp(1, 16),
        };
        // Whole workgroups (8 rows) where the slice is that large.
        let rows = if rows >= left {
            left
        } else if rows >= 8 {
            rows / 8 * 8
        } else {
            rows
        };
        rows.clamp(1, left.max(1))
    }

    /// Forgets the costs learned: called at the start of every frame, since a pass's cost per
    /// invocation changes with the frame's quality (step, layers, light image) by orders of
    /// magnitude, and a slice sized from a cheaper frame could run for minutes.
    pub fn begin_frame(&mut self) {
        self.cost.clear();
    }

    /// Records that a slice of `rows` rows, `width` wide, took `elapsed`.
    pub fn record(&mut self, pass: SlicedPass, width: u32, rows: u32, elapsed: Duration) {
        let n = width as f64 * rows as f64;
        if n <= 0.0 {
            return;
        }
        let c = elapsed.as_secs_f64() / n;
        let e = self.cost.entry(pass).or_insert(c);
        *e = SMOOTHING * c + (1.0 - SMOOTHING) * *e;
    }
}

/// One pass to slice: its image is `width` invocations wide and `height` rows tall; no slice
/// has more than `max_rows` rows.
#[derive(Clone, Copy, Debug)]
pub struct PassShape {
    pub pass: SlicedPass,
    pub width: u32,
    pub height: u32,
    pub max_rows: u32,
}

/// Runs one pass in slices: for each slice `dispatch(first_row, rows)` records it (into an
/// encoder the callback submits and waits for), then the token is checked.
pub fn for_each_slice(
    pacer: &mut ChunkPacer,
    cancel: &CancelToken,
    shape: PassShape,
    what: &str,
    mut dispatch: impl FnMut(u32, u32) -> Result<()>,
) -> Result<()> {
    let PassShape { pass, width, height, max_rows } = shape;
    let mut row = 0;
    while row < height {
        cancel.check(what)?;
        let rows = pacer.rows(pass, width, height - row).min(max_rows.max(1));
        let t0 = Instant::now();
        dispatch(row, rows)?;
        pacer.record(pass, width, rows, t0.elapsed());
        row += rows;
    }
    cancel.check(what)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_cover_the_image_and_follow_the_cost() {
        let mut p = ChunkPacer::default();
        p.set_target(Duration::from_millis(40));
        assert_eq!(p.rows(SlicedPass::Light, 512, 512), 8, "an unknown pass starts small: 4096 invocations");
        assert_eq!(p.rows(SlicedPass::Light, 4000, 4000), 1);
        assert_eq!(p.rows(SlicedPass::Light, 64, 512), 16);
        // 1 µs per texel: 512 wide = 0.512 ms a row; 40 ms = 78 rows -> 72 (a multiple of 8).
        p.record(SlicedPass::Light, 512, 16, Duration::from_micros(512 * 16));
        assert_eq!(p.rows(SlicedPass::Light, 512, 512), 72);
        assert_eq!(p.rows(SlicedPass::Light, 512, 50), 50, "the rest in one slice");
        // A fast pass takes the whole image.
        p.record(SlicedPass::Resolve, 512, 16, Duration::from_nanos(10));
        assert_eq!(p.rows(SlicedPass::Resolve, 512, 512), 512);
        // A very slow pass moves one row at a time.
        p.record(SlicedPass::Entry, 512, 8, Duration::from_secs(10));
        assert_eq!(p.rows(SlicedPass::Entry, 512, 512), 1);
        // A new frame starts small again.
        p.begin_frame();
        assert_eq!(p.rows(SlicedPass::Resolve, 512, 512), 8);

        let mut rows = Vec::new();
        let mut q = ChunkPacer::default();
        let shape = PassShape { pass: SlicedPass::Standard, width: 64, height: 100, max_rows: 24 };
        for_each_slice(&mut q, &CancelToken::new(), shape, "t", |r, n| {
            rows.push((r, n));
            Ok(())
        })
        .unwrap();
        assert_eq!(rows.iter().map(|(_, n)| n).sum::<u32>(), 100);
        assert!(rows.windows(2).all(|w| w[0].0 + w[0].1 == w[1].0), "{rows:?}");
        assert!(rows.iter().all(|(_, n)| *n <= 24), "max_rows holds: {rows:?}");
    }

    #[test]
    fn a_cancelled_token_stops_between_slices() {
        let cancel = CancelToken::new();
        let mut p = ChunkPacer::default();
        let mut done = 0;
        let shape = PassShape { pass: SlicedPass::Light, width: 8, height: 64, max_rows: 8 };
        let r = for_each_slice(&mut p, &cancel, shape, "frame", |_, _| {
            done += 1;
            if done == 2 {
                cancel.clone().cancel();
            }
            Ok(())
        });
        assert!(matches!(r, Err(RenderError::Cancelled { .. })), "{r:?}");
        assert_eq!(done, 2, "no slice after the cancellation");
        let past = CancelToken::new().with_deadline(Instant::now());
        assert!(past.is_cancelled());
        assert!(past.check("x").unwrap_err().to_string().contains("deadline"));
    }
}
