//! Warm-up at start (`mmvi serve`): loads the volumes a server offers first (the demo), makes
//! them resident, compiles every algorithm's pipelines and teaches the cost model
//! (`budget.rs`) what a frame costs on this adapter, so that the first user's first frame comes
//! within the budget instead of after seconds of shader compilation and a blind guess.
//!
//! Each algorithm renders its default scene twice at the coarsest quality level of a 640×400
//! window and once at the next level: only the second frame is timed (the others compile
//! pipelines and upload). The jobs are refinement-priority: a user's interactive frame preempts
//! them.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::AppState;
use super::backend::BackendError;
use super::budget;
use super::render_thread::{Priority, RenderDone, RenderJob};
use super::request::prepare_scene;

/// The window the warm-up frames are sized for.
const WINDOW: (u32, u32) = (640, 400);

/// Warms `id` up; logs and returns on any error (a server without it still works).
pub async fn warm_up(state: AppState, id: &str) {
    let t0 = Instant::now();
    let volume = match state.registry.get(id).await {
        Ok(v) => v,
        Err(e) => {
            tracing::warn!(volume = id, "warm-up: {e}");
            return;
        }
    };
    let scene = match prepare_scene(&**state.render.scene_model(), &volume.meta, None, None) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(volume = id, "warm-up: {e}");
            return;
        }
    };
    let ladder = budget::ladder(&scene, 1.0);
    let slot = state.render.slot();
    for algorithm in state.render.info().algorithms.clone() {
        // The coarsest level (timed on its second frame) and the next one, to compile its
        // pipelines (with gradient shading, which the coarsest leaves out; not timed).
        for (pass, level) in [(0, &ladder[0]), (1, &ladder[0]), (2, &ladder[1.min(ladder.len() - 1)])] {
            let scene = Arc::new(budget::apply(&scene, level));
            let (width, height) = level.size(WINDOW.0, WINDOW.1);
            let work = budget::work(&algorithm, &scene, level, WINDOW.0, WINDOW.1, volume.meta.dims);
            if state.is_shutting_down() {
                return;
            }
            let (tx, rx) = tokio::sync::oneshot::channel::<RenderDone>();
            let job = RenderJob {
                volume: volume.clone(),
                scene: scene.clone(),
                algorithm: algorithm.clone(),
                width,
                height,
                submitted: Instant::now(),
                priority: Priority::Refine,
                deadline: Some(Instant::now() + Duration::from_secs(600)),
                reply: Box::new(move |d| {
                    let _ = tx.send(d);
                }),
            };
            state.render.submit(slot, job);
            let Ok(done) = rx.await else { return };
            match done.result {
                Ok(_) if pass == 1 => {
                    let t = done.render_time.saturating_sub(done.upload_time);
                    state.costs.observe(volume.key, &algorithm, work, t);
                    tracing::info!(
                        volume = id,
                        algorithm,
                        width,
                        height,
                        ms = t.as_secs_f64() * 1e3,
                        "warm-up frame"
                    );
                }
                Ok(_) => {}
                Err(BackendError::Cancelled(_)) => return,
                Err(e) => {
                    tracing::warn!(volume = id, algorithm, "warm-up: {e}");
                    break;
                }
            }
        }
    }
    tracing::info!(volume = id, secs = t0.elapsed().as_secs_f64(), "warmed up");
}
