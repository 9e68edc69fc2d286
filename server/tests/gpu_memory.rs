//! Memory stays flat over many deferred frames (issue #21): a moving camera, lights that come,
//! go and change colour, on lavapipe by default. The process's resident memory and the live
//! GPU objects that wgpu counts must not grow after a warm-up. Before the fix, lavapipe
//! compiled a new shader variant for every pass of every frame (it inlines uniform-buffer
//! values into the shader) and never freed the machine code: about 1 MB per pass per frame,
//! so these 240 frames grew the process by several hundred MB.
//!
//! One test in its own binary, so that no other test's allocations share the process.

use mmvi::render::{Algorithm, GpuContext, GpuOptions, Renderer, Scene};
use mmvi::service::metrics::process_resident_bytes;
use mmvi::transform::{self, ClusterTarget, NoProgress, TransformOptions};
use mmvi::volume::{phantom, resample};
use serde_json::json;

const WARM_UP: usize = 48;
/// The scenes repeat every 12 frames (lights every 3, camera distance and oversampling, so
/// the frame buffers' sizes, every 4): each frame is compared with the warm-up frame of its
/// phase.
const PERIOD: usize = 12;
const FRAMES: usize = 240;

fn scene(i: usize) -> Scene {
    let colours = [[1.0, 0.9, 0.8], [0.3, 0.5, 1.0], [1.0, 0.3, 0.2]];
    let lights: Vec<_> = (0..1 + i % 3)
        .map(|l| {
            json!({
                "type": "directional",
                "azimuth_deg": (i * 7 + l * 120) % 360,
                "elevation_deg": 30 - (l as i64) * 20,
                "color": colours[(i + l) % 3],
                "intensity": 1.0 + 0.1 * (i % 5) as f64,
            })
        })
        .collect();
    let mut v = json!({
        "camera": {"azimuth_deg": (i as f64) * 3.7, "elevation_deg": 10.0 + (i % 20) as f64, "distance": 3.5 + (i % 4) as f64 * 0.25},
        "lights": lights,
    });
    if i % 2 == 1 {
        v["quality"] = json!({"light_oversampling": 1.0});
    }
    Scene::from_value(&v).unwrap_or_else(|e| panic!("bad test scene: {e}"))
}

#[test]
fn gpu_deferred_memory_stays_flat_over_hundreds_of_frames() {
    let ctx =
        GpuContext::with_options(&GpuOptions::for_tests()).unwrap_or_else(|e| panic!("no GPU context: {e}"));
    let mut renderer = Renderer::new(&ctx).expect("renderer");
    let mv = phantom::phantom(24);
    let v = resample::to_reference(&mv, 24 * 24 * 24).expect("resample");
    let opts = TransformOptions { target: ClusterTarget::Clusters(256), ..Default::default() };
    let clustered = transform::transform(&v, &opts, &NoProgress).expect("transform").0;
    let handle = renderer.upload_clustered("demo", &clustered).expect("upload");

    let mut baseline = vec![None; PERIOD];
    let mut rss0 = 0;
    let mut peak_rss = 0u64;
    for i in 0..FRAMES {
        let f = renderer.render(&handle, &scene(i), Algorithm::Deferred, 48, 40).expect("deferred frame");
        assert_eq!(f.stats.lights as usize, 1 + i % 3);
        let rss = process_resident_bytes().expect("this test reads /proc/self/status (Linux)");
        let live = ctx.live_objects();
        if i < WARM_UP {
            if i + PERIOD >= WARM_UP {
                baseline[i % PERIOD] = Some((live, renderer.gpu_bytes()));
            }
            rss0 = rss;
        } else {
            peak_rss = peak_rss.max(rss);
            let (live0, bytes0) = baseline[i % PERIOD].expect("warm-up recorded");
            assert_eq!(
                live.buffers, live0.buffers,
                "frame {i}: live GPU buffers changed ({live:?} vs {live0:?})"
            );
            assert_eq!(live.textures, live0.textures, "frame {i}: live GPU textures changed");
            assert_eq!(live.bind_groups, live0.bind_groups, "frame {i}: live bind groups changed");
            assert!(
                live.buffer_bytes <= live0.buffer_bytes,
                "frame {i}: GPU buffer memory grew from {} to {} bytes",
                live0.buffer_bytes,
                live.buffer_bytes
            );
            assert_eq!(renderer.gpu_bytes(), bytes0, "frame {i}: the renderer's GPU bytes changed");
        }
    }
    let (live0, _) = baseline[0].expect("warm-up recorded");
    assert!(live0.buffers > 0, "wgpu's counters are on (the `counters` feature): {live0:?}");
    // 200 frames after the warm-up: the leak gave ~2.5 MB a frame (500 MB); allow 24 MB of
    // allocator noise.
    let growth = peak_rss.saturating_sub(rss0);
    assert!(
        growth < 24 << 20,
        "resident memory grew by {:.1} MB over {} frames after the warm-up ({:.1} → {:.1} MB peak)",
        growth as f64 / 1e6,
        FRAMES - WARM_UP,
        rss0 as f64 / 1e6,
        peak_rss as f64 / 1e6
    );
}
