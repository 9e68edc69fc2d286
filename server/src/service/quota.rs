//! Per-token frame quotas: the estimated cost of every frame a token is served (REST renders
//! and WebSocket frames, [`super::frame_cost`]) summed over a sliding window of one minute,
//! against the token's quota (`frame_quota_per_minute` in the tokens file, else the server's
//! `frame_quota_per_minute`; 0 or absent: no quota). `max_frame_cost` bounds one frame; the
//! quota bounds what one token asks of the shared render thread over time, so that one viewer
//! cannot take it from everyone by asking for many frames each under the per-frame limit.
//!
//! A frame is charged when it is admitted (before it is rendered); a refused frame costs
//! nothing. Over the quota, REST answers 429 `quota` with `Retry-After`, and a WebSocket
//! session's frames pause until the window has room (`ws.rs`).

use std::collections::{HashMap, VecDeque};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::Value;

use super::AppState;
use super::auth::Principal;
use super::error::ApiError;
use super::volumes::VolumeMeta;

/// The sliding window a quota is counted over.
pub const WINDOW: Duration = Duration::from_secs(60);

/// Frames a token was served in the window: (when, cost), oldest first.
type Charges = VecDeque<(Instant, f64)>;

/// The quotas of every token, by token name (names are unique in the tokens file).
pub struct FrameQuotas {
    /// The server's default quota per window; 0: none.
    default_per_window: f64,
    charges: Mutex<HashMap<String, Charges>>,
}

/// A frame the quota has no room for.
#[derive(Clone, Debug, PartialEq)]
pub struct QuotaExceeded {
    /// The token's quota per minute.
    pub quota: f64,
    /// What the token was served in the last minute.
    pub used: f64,
    /// The refused frame's cost.
    pub cost: f64,
    /// When the window has room for this frame again (a frame costlier than the whole quota
    /// never fits: the full window).
    pub retry_after: Duration,
}

impl QuotaExceeded {
    /// The REST error: 429 `quota` with `Retry-After`.
    pub fn to_api_error(&self) -> ApiError {
        let message = if self.cost > self.quota {
            format!(
                "this frame's estimated cost {:.3e} exceeds the token's whole frame quota of {:.3e} per minute: use a smaller frame or a coarser quality",
                self.cost, self.quota
            )
        } else {
            format!(
                "frame quota exceeded: {:.3e} of {:.3e} per minute used, this frame costs {:.3e}; retry in {} s",
                self.used,
                self.quota,
                self.cost,
                retry_secs(self.retry_after)
            )
        };
        ApiError::Quota { message, retry_after_secs: retry_secs(self.retry_after) }
    }
}

/// Whole seconds for `Retry-After`, rounded up, at least 1.
pub fn retry_secs(d: Duration) -> u64 {
    (d.as_secs() + u64::from(d.subsec_nanos() > 0)).max(1)
}

impl FrameQuotas {
    /// `default_per_minute`: the quota of tokens without their own; 0: none.
    pub fn new(default_per_minute: f64) -> FrameQuotas {
        FrameQuotas { default_per_window: default_per_minute, charges: Mutex::new(HashMap::new()) }
    }

    /// The quota of `who` per minute, or `None` when it has none.
    pub fn quota_of(&self, who: &Principal) -> Option<f64> {
        let q = who.frame_quota_per_minute.unwrap_or(self.default_per_window);
        (q > 0.0).then_some(q)
    }

    /// Charges a frame of `cost` to `who` if its quota has room, else says when it will.
    pub fn charge(&self, who: &Principal, cost: f64) -> Result<(), QuotaExceeded> {
        self.charge_at(who, cost, Instant::now())
    }

    /// [`FrameQuotas::charge`] at `now` (for tests).
    pub fn charge_at(&self, who: &Principal, cost: f64, now: Instant) -> Result<(), QuotaExceeded> {
        let Some(quota) = self.quota_of(who) else { return Ok(()) };
        let cost = if cost.is_finite() { cost.max(0.0) } else { f64::MAX };
        let mut all = self.charges.lock().unwrap_or_else(|p| p.into_inner());
        // Forget charges that left the window, of every token (so the map stays small).
        all.retain(|_, c| {
            while c.front().is_some_and(|(t, _)| now.saturating_duration_since(*t) >= WINDOW) {
                c.pop_front();
            }
            !c.is_empty()
        });
        let charges = all.entry(who.name.clone()).or_default();
        let used: f64 = charges.iter().map(|(_, c)| c).sum();
        if used + cost <= quota {
            charges.push_back((now, cost));
            return Ok(());
        }
        let retry_after = if cost > quota {
            WINDOW
        } else {
            // The oldest charges leave the window first: wait until enough of them have.
            let mut left = used;
            let mut at = now;
            for (t, c) in charges.iter() {
                left -= c;
                at = *t + WINDOW;
                if left + cost <= quota {
                    break;
                }
            }
            at.saturating_duration_since(now)
        };
        Err(QuotaExceeded { quota, used, cost, retry_after })
    }
}

/// Charges a frame (its scene as rendered, its size) to `who`'s quota at its estimated cost
/// ([`super::frame_cost`]); a refusal is counted in `/metrics` by token name.
pub fn charge_frame(
    state: &AppState,
    who: &Principal,
    scene: &Value,
    meta: &VolumeMeta,
    (width, height): (u32, u32),
    algorithm: &str,
) -> Result<(), QuotaExceeded> {
    if state.quotas.quota_of(who).is_none() {
        return Ok(());
    }
    let input = super::frame_cost::input_from_scene(scene, meta.dims, width, height, algorithm);
    state
        .quotas
        .charge(who, super::frame_cost::frame_cost(&input))
        .inspect_err(|_| state.metrics.count_quota_refusal(&who.name))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::auth::Role;

    fn token(name: &str, quota: Option<f64>) -> Principal {
        Principal { name: name.into(), role: Role::Viewer, volumes: None, frame_quota_per_minute: quota }
    }

    #[test]
    fn quotas_slide_per_token() {
        let q = FrameQuotas::new(10.0);
        let (a, b) = (token("a", None), token("b", None));
        let t0 = Instant::now();
        let s = |n: u64| t0 + Duration::from_secs(n);
        assert!(q.charge_at(&a, 4.0, s(0)).is_ok());
        assert!(q.charge_at(&a, 4.0, s(10)).is_ok());
        // 8 used: a frame of 4 waits until the first charge leaves the window (t = 60).
        let e = q.charge_at(&a, 4.0, s(20)).unwrap_err();
        assert_eq!((e.used, e.quota, e.cost, e.retry_after), (8.0, 10.0, 4.0, Duration::from_secs(40)));
        assert!(e.to_api_error().to_string().contains("retry in 40 s"), "{}", e.to_api_error());
        // Another token is not affected; a frame of 2 still fits.
        assert!(q.charge_at(&b, 10.0, s(20)).is_ok());
        assert!(q.charge_at(&a, 2.0, s(20)).is_ok());
        // 10 used: a frame of 6 needs the first two charges gone (t = 70), one of 9 all three.
        assert_eq!(q.charge_at(&a, 6.0, s(21)).unwrap_err().retry_after, Duration::from_secs(49));
        assert_eq!(q.charge_at(&a, 9.0, s(21)).unwrap_err().retry_after, Duration::from_secs(59));
        assert!(q.charge_at(&a, 4.0, s(60)).is_ok(), "the first charge left the window");
        // A frame over the whole quota never fits.
        let e = q.charge_at(&a, 11.0, s(200)).unwrap_err();
        assert_eq!(e.retry_after, WINDOW);
        assert!(e.to_api_error().to_string().contains("whole frame quota"));
        assert!(q.charge_at(&a, f64::NAN, s(200)).is_err());
    }

    #[test]
    fn a_tokens_own_quota_overrides_the_default_and_zero_is_none() {
        let q = FrameQuotas::new(0.0);
        let free = token("free", None);
        let t0 = Instant::now();
        for _ in 0..1000 {
            assert!(q.charge_at(&free, 1e30, t0).is_ok());
        }
        assert!(q.charges.lock().unwrap().is_empty(), "unlimited tokens keep no record");
        let tiny = token("tiny", Some(1.0));
        assert!(q.charge_at(&tiny, 1.0, t0).is_ok());
        assert!(q.charge_at(&tiny, 0.5, t0).is_err());
        let q = FrameQuotas::new(1.0);
        assert_eq!(q.quota_of(&token("x", Some(0.0))), None, "0: no quota for this token");
        assert_eq!(q.quota_of(&token("x", None)), Some(1.0));
    }

    #[test]
    fn retry_after_rounds_up_to_whole_seconds() {
        assert_eq!(retry_secs(Duration::ZERO), 1);
        assert_eq!(retry_secs(Duration::from_millis(1)), 1);
        assert_eq!(retry_secs(Duration::from_secs(2)), 2);
        assert_eq!(retry_secs(Duration::from_millis(2001)), 3);
    }
}
