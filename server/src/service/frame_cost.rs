//! The cost budget of one frame: an estimate of the work a frame asks of the one render
//! thread, from the numbers that drive it (pixels × samples per ray × light passes, and for
//! the deferred renderer its light images and visibility layers), checked against
//! `max_frame_cost` before the frame is queued, so that one viewer cannot stall everyone
//! with a 4096² frame, 16 lights, step 0.05, 63 layers and oversampling 4.
//!
//! A small pure function on purpose: the interactive budget's learned cost model can take the
//! same inputs and replace the constants later.

use serde_json::Value;

use super::error::ApiError;
use crate::render::scene::DEFAULT_LIGHT_OVERSAMPLING;

/// What the estimate reads of a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameCostInput {
    pub width: u32,
    pub height: u32,
    /// Reference-grid dims (the rays' length in voxels is at most the grid's diagonal).
    pub dims: [usize; 3],
    /// `quality.step_voxels`.
    pub step_voxels: f64,
    /// Number of lights in the scene.
    pub lights: usize,
    /// The deferred renderer (light images and visibility layers) rather than `standard` or
    /// `reference`.
    pub deferred: bool,
    /// `quality.layers` (deferred).
    pub layers: u32,
    /// `quality.light_oversampling` (deferred).
    pub light_oversampling: f64,
}

/// The default budget: about 25 times a 1024² deferred frame of a 256³ volume with two lights
/// at the default quality (step 0.5, 31 layers, oversampling 2), and 200 times less than the
/// worst frame the scene ranges allow at 4096².
pub const DEFAULT_MAX_FRAME_COST: f64 = 2e11;

/// Estimated cost in sample-light units: `pixels × samples × (1 + lights)`, times
/// `oversampling² × (layers + 1) / 32` for the deferred renderer (its light images have
/// `oversampling²` times the pixels, and its visibility lists grow with the layers; 31 layers
/// count 1). `samples` is the grid's diagonal in voxels over the step.
pub fn frame_cost(i: &FrameCostInput) -> f64 {
    let pixels = i.width as f64 * i.height as f64;
    let [x, y, z] = i.dims.map(|d| d as f64);
    let diagonal = (x * x + y * y + z * z).sqrt().max(1.0);
    let samples = diagonal / i.step_voxels.max(1e-3);
    let mut cost = pixels * samples * (1.0 + i.lights as f64);
    if i.deferred {
        cost *= i.light_oversampling.max(0.0).powi(2).max(1.0 / 16.0) * (i.layers as f64 + 1.0) / 32.0;
    }
    cost
}

/// The estimate's inputs from a validated scene (defaults where it leaves a field out).
pub fn input_from_scene(
    scene: &Value,
    dims: [usize; 3],
    width: u32,
    height: u32,
    algorithm: &str,
) -> FrameCostInput {
    let q = scene.get("quality");
    let num = |k: &str, d: f64| q.and_then(|q| q.get(k)).and_then(Value::as_f64).unwrap_or(d);
    FrameCostInput {
        width,
        height,
        dims,
        step_voxels: num("step_voxels", 0.5),
        lights: scene.get("lights").and_then(Value::as_array).map_or(0, Vec::len),
        deferred: algorithm == "deferred",
        layers: num("layers", 31.0) as u32,
        light_oversampling: num("light_oversampling", DEFAULT_LIGHT_OVERSAMPLING as f64),
    }
}

/// Refuses a frame whose estimate passes `limit`, saying what to lower.
pub fn check(input: &FrameCostInput, limit: f64) -> Result<(), ApiError> {
    let cost = frame_cost(input);
    if cost > limit {
        return Err(ApiError::invalid(
            "frame",
            format!(
                "estimated cost {cost:.3e} exceeds the server's max_frame_cost {limit:.3e}: use a smaller frame, a larger quality.step_voxels, fewer lights, layers or light_oversampling"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn base() -> FrameCostInput {
        FrameCostInput {
            width: 1024,
            height: 1024,
            dims: [256, 256, 256],
            step_voxels: 0.5,
            lights: 2,
            deferred: true,
            layers: 31,
            light_oversampling: 2.0,
        }
    }

    #[test]
    fn the_issue_frame_is_over_the_default_and_ordinary_frames_are_under() {
        assert!(check(&base(), DEFAULT_MAX_FRAME_COST).is_ok());
        let small = FrameCostInput { width: 512, height: 512, dims: [128; 3], ..base() };
        assert!(check(&small, DEFAULT_MAX_FRAME_COST).is_ok());
        let worst = FrameCostInput {
            width: 4096,
            height: 4096,
            dims: [128; 3],
            step_voxels: 0.05,
            lights: 16,
            layers: 63,
            light_oversampling: 4.0,
            deferred: true,
        };
        let e = check(&worst, DEFAULT_MAX_FRAME_COST).unwrap_err().to_string();
        assert!(e.contains("max_frame_cost"), "{e}");
        // Monotone in every input that costs.
        let c = frame_cost(&base());
        assert!(frame_cost(&FrameCostInput { lights: 3, ..base() }) > c);
        assert!(frame_cost(&FrameCostInput { step_voxels: 0.25, ..base() }) > c);
        assert!(frame_cost(&FrameCostInput { layers: 63, ..base() }) > c);
        assert!(frame_cost(&FrameCostInput { width: 2048, ..base() }) > c);
    }

    #[test]
    fn reads_the_scene() {
        let s = serde_json::json!({"lights": [{}, {}, {}], "quality": {"step_voxels": 0.1, "layers": 63, "light_oversampling": 4}});
        let i = input_from_scene(&s, [10, 10, 10], 64, 32, "deferred");
        assert_eq!(
            (i.lights, i.layers, i.step_voxels, i.light_oversampling, i.deferred),
            (3, 63, 0.1, 4.0, true)
        );
        assert!(!input_from_scene(&s, [10, 10, 10], 64, 32, "standard").deferred);
    }
}
