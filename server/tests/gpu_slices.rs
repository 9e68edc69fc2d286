//! Frames in slices (issue #12, `render/chunks.rs`), on lavapipe by default: a frame cut into
//! many row slices is the frame rendered in whole passes, for every algorithm, and a cancelled
//! token stops a frame between slices with `RenderError::Cancelled`, leaving the renderer
//! ready for the next frame.

use std::time::{Duration, Instant};

use mmvi::render::{Algorithm, CancelToken, GpuContext, GpuOptions, RenderError, Renderer, Scene};
use mmvi::transform::{self, ClusterTarget, NoProgress, TransformOptions};
use mmvi::volume::{phantom, resample};
use serde_json::json;

fn setup() -> (Renderer, mmvi::render::VolumeHandle) {
    let ctx =
        GpuContext::with_options(&GpuOptions::for_tests()).unwrap_or_else(|e| panic!("no GPU context: {e}"));
    let mut renderer = Renderer::new(&ctx).expect("renderer");
    let mv = phantom::phantom(24);
    let v = resample::to_reference(&mv, 24 * 24 * 24).expect("resample");
    let opts = TransformOptions { target: ClusterTarget::Clusters(128), ..Default::default() };
    let clustered = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
    let handle = renderer.upload_with_clusters("demo", &v, &clustered).expect("upload");
    (renderer, handle)
}

fn max_diff(a: &[u8], b: &[u8]) -> u8 {
    a.iter().zip(b).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0)
}

#[test]
fn gpu_a_frame_in_many_slices_is_the_frame_in_whole_passes() {
    let (mut renderer, handle) = setup();
    let scene = Scene::from_value(&json!({
        "camera": {"azimuth_deg": 30, "elevation_deg": 20},
        "lights": [{"type": "directional", "azimuth_deg": -40, "elevation_deg": 35},
                   {"type": "directional", "azimuth_deg": 120, "elevation_deg": 10, "color": [0.4, 0.6, 1.0]}],
    }))
    .expect("scene");
    for algorithm in [Algorithm::Standard, Algorithm::Deferred, Algorithm::Reference] {
        renderer.set_slice_target(Duration::MAX);
        let whole = renderer.render(&handle, &scene, algorithm, 72, 56).expect("whole passes");
        // 1 ms slices: a few rows each on lavapipe.
        renderer.set_slice_target(Duration::from_millis(1));
        let sliced = renderer.render(&handle, &scene, algorithm, 72, 56).expect("sliced");
        assert_eq!(whole.stats.samples, sliced.stats.samples, "{algorithm}: the same samples");
        // Light contributions are float sums in a GPU-chosen order: at most one step of 255.
        let d = max_diff(&whole.rgba8, &sliced.rgba8);
        assert!(d <= 1, "{algorithm}: slicing changed a pixel by {d}");
        assert!(whole.rgba8.iter().any(|&c| c > 0), "{algorithm}: the frame shows something");
    }
}

#[test]
fn gpu_a_cancelled_frame_stops_and_the_renderer_goes_on() {
    let (mut renderer, handle) = setup();
    let scene = Scene::from_value(&json!({"camera": {"azimuth_deg": 10}})).expect("scene");
    renderer.set_slice_target(Duration::from_millis(1));
    for algorithm in [Algorithm::Standard, Algorithm::Deferred, Algorithm::Reference] {
        // Cancelled before it starts.
        let cancel = CancelToken::new();
        cancel.cancel();
        let r = renderer.render_cancellable(&handle, &scene, algorithm, 64, 64, &cancel);
        assert!(matches!(r, Err(RenderError::Cancelled { .. })), "{algorithm}: {r:?}");
        if algorithm == Algorithm::Reference {
            // Past its deadline mid-frame: a brute-force 1024² frame (seconds even on a fast
            // GPU) stops between slices.
            let late = CancelToken::new().with_deadline(Instant::now() + Duration::from_millis(30));
            let t0 = Instant::now();
            let r = renderer.render_cancellable(&handle, &scene, algorithm, 1024, 1024, &late);
            match r {
                Err(e @ RenderError::Cancelled { .. }) => assert!(e.is_cancelled() && !e.is_bad_input()),
                other => {
                    panic!("{algorithm}: a 1024² reference frame finished in {:?}? {other:?}", t0.elapsed())
                }
            }
        }
        // The next frame renders as usual.
        let f = renderer
            .render_cancellable(&handle, &scene, algorithm, 32, 32, &CancelToken::new())
            .unwrap_or_else(|e| panic!("{algorithm} after a cancelled frame: {e}"));
        assert_eq!(f.rgba8.len(), 32 * 32 * 4);
    }
}
