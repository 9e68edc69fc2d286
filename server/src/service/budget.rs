//! The interactive frame-time budget (`interactive_budget_ms`): which quality an interactive
//! or refinement frame gets, learned from the frames this adapter renders.
//!
//! A **quality level** changes only what the scene's own quality knobs allow: the frame scale
//! (1/8 of the window at the coarsest), the ray step, the deferred renderer's visibility layers
//! and light oversampling, and at the very coarsest the gradient shading. The algorithm,
//! lights and transfer functions are never changed, so every level shows the same picture,
//! only coarser. The last level is the scene
//! itself at the window's size: the still, equal to `POST /api/render`.
//!
//! The **cost model** predicts a frame's render time as `c × work`, where `work` counts the
//! ray samples a frame takes at a level (pixels × samples per ray, plus the light rays of
//! `deferred` and the shadow rays of `reference`) and `c` is learned per volume and
//! algorithm from every finished frame (an average of `log c`, so that one frame slowed by a
//! shader compile or a busy machine does not swing it far). A volume never rendered yet gets
//! the coarsest level; its first frame teaches the model.
//!
//! Sessions share the one render thread, so the budget of a frame is the budget divided by
//! the number of sessions interacting at the moment: with 8 dragging users each frame is made
//! an eighth as expensive, and each user still gets a frame about every budget period.

use std::collections::HashMap;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::volumes::VolumeKey;
use crate::render::scene::DEFAULT_LIGHT_OVERSAMPLING;

/// One quality level of a scene.
#[derive(Clone, Debug, PartialEq)]
pub struct QualityLevel {
    /// Index in the ladder, 0 = coarsest; `levels - 1` = the full-quality still.
    pub level: usize,
    pub levels: usize,
    /// Frame size ÷ window size.
    pub scale: f64,
    pub step_voxels: f64,
    pub layers: u64,
    pub light_oversampling: f64,
    pub gradient_shading: f64,
}

impl QualityLevel {
    pub fn is_full(&self) -> bool {
        self.level + 1 == self.levels
    }

    /// The frame size for a `width` × `height` window.
    pub fn size(&self, width: u32, height: u32) -> (u32, u32) {
        let s = |x: u32| ((x as f64 * self.scale).round() as u32).clamp(1, x.max(1));
        (s(width), s(height))
    }

    /// The `quality` object of a frame header.
    pub fn to_json(&self, budget_ms: Option<f64>, predicted_ms: Option<f64>) -> Value {
        let r3 = |x: f64| (x * 1e3).round() / 1e3;
        json!({
            "level": self.level,
            "levels": self.levels,
            "scale": r3(self.scale),
            "step_voxels": r3(self.step_voxels),
            "layers": self.layers,
            "light_oversampling": r3(self.light_oversampling),
            "gradient_shading": r3(self.gradient_shading),
            "budget_ms": budget_ms.map(r3),
            "predicted_ms": predicted_ms.map(r3),
        })
    }
}

/// (scale, step factor, most layers, most light oversampling, gradient shading kept) of the
/// levels below full. The three coarsest share the smallest frame (1/8): on a slow adapter the
/// step and the light image go coarser first, and at the very coarsest the gradient shading
/// (six more samples per shaded sample) is left out.
const LADDER: [(f64, f64, u64, f64, bool); 8] = [
    (0.125, 16.0, 7, 0.25, false),
    (0.125, 8.0, 7, 0.25, true),
    (0.125, 4.0, 7, 0.5, true),
    (1.0 / 6.0, 3.0, 7, 0.75, true),
    (0.25, 2.0, 15, 1.0, true),
    (1.0 / 3.0, 2.0, 15, 1.0, true),
    (0.5, 1.5, 15, 1.5, true),
    (std::f64::consts::FRAC_1_SQRT_2, 1.0, 63, 4.0, true),
];

/// The ray step's largest value in a scene (`Quality::step_voxels`).
const MAX_STEP: f64 = 16.0;

fn num(v: &Value, path: &[&str], default: f64) -> f64 {
    path.iter().try_fold(v, |v, k| v.get(k)).and_then(Value::as_f64).unwrap_or(default)
}

/// The quality levels of a (validated) scene, coarsest first. Levels above `max_scale` are
/// left out, except the full still, always last.
pub fn ladder(scene: &Value, max_scale: f64) -> Vec<QualityLevel> {
    let step = num(scene, &["quality", "step_voxels"], 0.5);
    let layers = num(scene, &["quality", "layers"], 31.0) as u64;
    let over = num(scene, &["quality", "light_oversampling"], DEFAULT_LIGHT_OVERSAMPLING as f64);
    let gradient = num(scene, &["shading", "gradient_shading"], 0.5);
    let mut out: Vec<QualityLevel> = Vec::new();
    let mut push = |scale: f64, step: f64, layers: u64, over: f64, keep_gradient: bool| {
        out.push(QualityLevel {
            level: 0,
            levels: 0,
            scale,
            step_voxels: step,
            layers,
            light_oversampling: over,
            gradient_shading: if keep_gradient { gradient } else { 0.0 },
        })
    };
    let cap = max_scale.clamp(0.01, 1.0);
    for (i, &(s, f, l, o, g)) in LADDER.iter().enumerate() {
        if s >= cap {
            // The first rung at or above the cap, at the cap.
            if cap < 1.0 {
                push(cap, (step * f).min(MAX_STEP), layers.min(l), over.min(o), g);
            }
            break;
        }
        push(s, (step * f).min(MAX_STEP), layers.min(l), over.min(o), g);
        if i + 1 == LADDER.len() && cap < 1.0 {
            push(cap, step, layers, over, true);
        }
    }
    push(1.0, step, layers, over, true);
    let n = out.len();
    for (i, l) in out.iter_mut().enumerate() {
        l.level = i;
        l.levels = n;
    }
    out
}

/// The two levels used without a budget (`interactive_budget_ms = 0`): the scene at `scale`
/// for interactive frames, and the still.
pub fn fixed_ladder(scene: &Value, scale: f64) -> Vec<QualityLevel> {
    let full = ladder(scene, 1.0).pop().expect("a ladder ends with the full level");
    let interactive = QualityLevel { level: 0, levels: 2, scale: scale.clamp(0.01, 1.0), ..full.clone() };
    vec![interactive, QualityLevel { level: 1, levels: 2, ..full }]
}

/// The scene as rendered at `level`: its quality knobs replaced, and the deferred
/// visibility pass pre-classified (the nearest voxel's fused row: about half the visibility
/// pass's cost; the still keeps the scene's, post-classified by default). The full level is
/// the scene itself, unchanged.
pub fn apply(scene: &Value, level: &QualityLevel) -> Value {
    if level.is_full() {
        return scene.clone();
    }
    let mut s = scene.clone();
    if let Some(q) = s.as_object_mut().map(|o| o.entry("quality").or_insert_with(|| json!({}))) {
        if let Some(q) = q.as_object_mut() {
            q.insert("step_voxels".into(), json!(level.step_voxels));
            q.insert("layers".into(), json!(level.layers));
            q.insert("light_oversampling".into(), json!(level.light_oversampling));
            q.insert("vis_classification".into(), json!("pre"));
        }
    }
    if let Some(sh) = s.as_object_mut().map(|o| o.entry("shading").or_insert_with(|| json!({}))) {
        if let Some(sh) = sh.as_object_mut() {
            sh.insert("gradient_shading".into(), json!(level.gradient_shading));
        }
    }
    s
}

/// The work of a frame at `level` in a `width` × `height` window: ray samples, weighted.
pub fn work(
    algorithm: &str,
    scene: &Value,
    level: &QualityLevel,
    width: u32,
    height: u32,
    dims: [usize; 3],
) -> f64 {
    let (w, h) = level.size(width, height);
    let pixels = w as f64 * h as f64;
    let longest = dims.iter().copied().max().unwrap_or(1).max(1) as f64;
    // Gradient shading: six more fetches per shaded sample.
    let per_ray =
        longest / level.step_voxels.max(0.05) * if level.gradient_shading > 0.0 { 1.0 } else { 0.6 };
    let lights = scene.get("lights").and_then(Value::as_array).map_or(1, |l| l.len()).max(1) as f64;
    match algorithm {
        // One shadow ray per view sample and light.
        "reference" => pixels * per_ray * (1.0 + 0.5 * lights * per_ray),
        // The view pass (pre-classified, cheap) and one light image per light, about
        // oversampling² × the pixels, each texel a ray through the volume.
        "deferred" => {
            let o = level.light_oversampling;
            pixels * per_ray * (0.3 + lights * o * o * (level.layers as f64 / 31.0).max(0.25).sqrt())
        }
        _ => pixels * per_ray,
    }
}

/// Learned render cost per unit of [`work`], per volume and algorithm, shared by sessions.
#[derive(Default)]
pub struct CostModel {
    log_cost: Mutex<HashMap<(VolumeKey, String), f64>>,
    /// Sessions that asked for an interactive frame, and when.
    active: Mutex<HashMap<u64, Instant>>,
}

/// Weight of the newest frame in the average of `log c`.
const LEARN: f64 = 0.5;
/// A session counts as interacting this long after its last interactive frame.
const ACTIVE_FOR: Duration = Duration::from_secs(1);

impl CostModel {
    /// Learns from a finished frame (cancelled frames teach nothing).
    pub fn observe(&self, key: VolumeKey, algorithm: &str, work: f64, render: Duration) {
        let ms = render.as_secs_f64() * 1e3;
        if !(work > 0.0 && ms > 0.0 && ms.is_finite()) {
            return;
        }
        let lc = (ms / work).ln();
        let mut m = self.log_cost.lock().unwrap_or_else(|p| p.into_inner());
        let e = m.entry((key, algorithm.to_string())).or_insert(lc);
        *e = LEARN * lc + (1.0 - LEARN) * *e;
    }

    /// Predicted render time (ms) of `work`, once this volume and algorithm have been seen.
    pub fn predict_ms(&self, key: VolumeKey, algorithm: &str, work: f64) -> Option<f64> {
        let m = self.log_cost.lock().unwrap_or_else(|p| p.into_inner());
        m.get(&(key, algorithm.to_string())).map(|lc| lc.exp() * work)
    }

    /// Forgets a volume (deleted or replaced).
    pub fn forget_volume(&self, key: VolumeKey) {
        self.log_cost.lock().unwrap_or_else(|p| p.into_inner()).retain(|(k, _), _| *k != key);
    }

    /// Notes that `session` asked for an interactive frame now.
    pub fn note_interactive(&self, session: u64) {
        let now = Instant::now();
        let mut a = self.active.lock().unwrap_or_else(|p| p.into_inner());
        a.retain(|_, t| now.duration_since(*t) < ACTIVE_FOR);
        a.insert(session, now);
    }

    /// A session ended.
    pub fn forget_session(&self, session: u64) {
        self.active.lock().unwrap_or_else(|p| p.into_inner()).remove(&session);
    }

    /// Sessions interacting now (at least 1).
    pub fn interacting(&self) -> usize {
        let now = Instant::now();
        let a = self.active.lock().unwrap_or_else(|p| p.into_inner());
        a.values().filter(|t| now.duration_since(**t) < ACTIVE_FOR).count().max(1)
    }
}

/// A level picked for a frame, with what was predicted for it.
#[derive(Clone, Debug)]
pub struct Pick {
    pub level: QualityLevel,
    pub work: f64,
    pub predicted_ms: Option<f64>,
}

/// What a frame is being chosen for.
pub struct Frame<'a> {
    pub key: VolumeKey,
    /// The volume's reference grid.
    pub dims: [usize; 3],
    pub algorithm: &'a str,
    pub scene: &'a Value,
    pub width: u32,
    pub height: u32,
}

impl Frame<'_> {
    fn pick(&self, costs: &CostModel, level: &QualityLevel) -> Pick {
        let work = work(self.algorithm, self.scene, level, self.width, self.height, self.dims);
        Pick { level: level.clone(), work, predicted_ms: costs.predict_ms(self.key, self.algorithm, work) }
    }

    /// The finest level below full whose predicted time fits `budget_ms` (the coarsest when
    /// none does or nothing is known yet). `allow_full` lets a cheap scene go at full quality.
    pub fn within(
        &self,
        costs: &CostModel,
        ladder: &[QualityLevel],
        budget_ms: f64,
        allow_full: bool,
    ) -> Pick {
        let candidates = if allow_full { ladder } else { &ladder[..ladder.len().saturating_sub(1).max(1)] };
        let mut best = self.pick(costs, &candidates[0]);
        for l in &candidates[1..] {
            let p = self.pick(costs, l);
            match p.predicted_ms {
                Some(ms) if ms <= budget_ms => best = p,
                _ => break,
            }
        }
        best
    }

    /// The next refinement after `done`: the finest level costing at most `factor` × `done`'s
    /// predicted time (at least one level finer), or the full level when nothing is known.
    pub fn refine_after(&self, costs: &CostModel, ladder: &[QualityLevel], done: usize, factor: f64) -> Pick {
        let last = ladder.len() - 1;
        let from = self.pick(costs, &ladder[done.min(last)]);
        let Some(limit) = from.predicted_ms.map(|ms| ms.max(1.0) * factor) else {
            return self.pick(costs, &ladder[last]);
        };
        let mut best = self.pick(costs, &ladder[(done + 1).min(last)]);
        for l in &ladder[(done + 2).min(last + 1)..] {
            let p = self.pick(costs, l);
            match p.predicted_ms {
                Some(ms) if ms <= limit => best = p,
                _ => break,
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Value {
        json!({"quality": {"step_voxels": 0.5, "layers": 31, "light_oversampling": 2.0},
               "shading": {"gradient_shading": 0.5}, "lights": [{}]})
    }

    #[test]
    fn the_ladder_goes_from_an_eighth_to_the_scene_itself() {
        let l = ladder(&scene(), 1.0);
        assert_eq!(l.first().unwrap().scale, 0.125);
        assert_eq!(l.last().unwrap().scale, 1.0);
        assert!(l.windows(2).all(|w| w[0].scale <= w[1].scale && w[0].step_voxels >= w[1].step_voxels));
        let knobs = |q: &QualityLevel| (q.scale, q.step_voxels, q.light_oversampling, q.gradient_shading);
        assert!(l.windows(2).all(|w| knobs(&w[0]) != knobs(&w[1])), "no two levels alike");
        assert!(l.iter().enumerate().all(|(i, q)| q.level == i && q.levels == l.len()));
        let full = l.last().unwrap();
        assert_eq!(apply(&scene(), full), scene(), "the still is the scene, unchanged");
        let coarse = apply(&scene(), &l[0]);
        assert_eq!(coarse["quality"]["step_voxels"], 8.0);
        assert_eq!(coarse["shading"]["gradient_shading"], 0.0, "the coarsest drops gradient shading");
        assert_eq!(
            coarse["quality"]["vis_classification"], "pre",
            "interactive frames pre-classify visibility"
        );
        assert_eq!(apply(&scene(), &l[1])["shading"]["gradient_shading"], 0.5);
        assert_eq!(coarse["quality"]["layers"], 7);
        assert_eq!(coarse["lights"], scene()["lights"], "lights are never changed");
        // A cap: nothing above it but the still, and a level exactly at it.
        let capped = ladder(&scene(), 0.3);
        let n = capped.len();
        assert_eq!(capped[n - 2].scale, 0.3);
        assert!(capped[..n - 1].iter().all(|q| q.scale <= 0.3));
        assert_eq!(ladder(&scene(), 0.5).iter().filter(|q| q.scale == 0.5).count(), 1);
    }

    #[test]
    fn a_slow_adapter_gets_a_coarser_level_and_refinement_climbs_to_the_still() {
        let costs = CostModel::default();
        let sc = scene();
        let l = ladder(&sc, 1.0);
        let f = Frame {
            key: VolumeKey(1),
            dims: [64; 3],
            algorithm: "deferred",
            scene: &sc,
            width: 800,
            height: 600,
        };
        // Nothing known: the coarsest.
        assert_eq!(f.within(&costs, &l, 100.0, false).level.level, 0);
        // Teach it that level 0 costs 200 ms: still level 0 (nothing fits).
        let p0 = f.within(&costs, &l, 100.0, false);
        costs.observe(VolumeKey(1), "deferred", p0.work, Duration::from_millis(200));
        assert_eq!(f.within(&costs, &l, 100.0, false).level.level, 0);
        // 10⁶× faster (a GPU): the finest level below full, or full when allowed.
        let fast = CostModel::default();
        fast.observe(VolumeKey(1), "deferred", p0.work, Duration::from_nanos(200));
        assert_eq!(f.within(&fast, &l, 100.0, false).level.level, l.len() - 2);
        assert!(f.within(&fast, &l, 100.0, true).level.is_full());
        // In between: a level whose prediction fits.
        let mid = CostModel::default();
        mid.observe(VolumeKey(1), "deferred", p0.work, Duration::from_millis(20));
        let p = f.within(&mid, &l, 100.0, false);
        assert!(p.level.level > 0 && p.predicted_ms.unwrap() <= 100.0, "{p:?}");
        // Refinement: each step at most 4× the last, ending at the still.
        let mut at = p.level.level;
        let mut steps = 0;
        while at + 1 < l.len() {
            let next = f.refine_after(&mid, &l, at, 4.0);
            assert!(next.level.level > at);
            at = next.level.level;
            steps += 1;
        }
        assert!((1..l.len()).contains(&steps));
    }

    #[test]
    fn the_budget_is_shared_by_the_sessions_interacting() {
        let costs = CostModel::default();
        assert_eq!(costs.interacting(), 1);
        for s in 0..8 {
            costs.note_interactive(s);
        }
        assert_eq!(costs.interacting(), 8);
        costs.forget_session(3);
        assert_eq!(costs.interacting(), 7);
    }
}
