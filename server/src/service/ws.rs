//! WebSocket sessions (`/ws`): the protocol of `docs/protocol.md`, version [`PROTOCOL_VERSION`].
//!
//! Each connection runs two tasks. The **session** task reads client messages, keeps the
//! session's scene, asks the render thread for frames and encodes them (on blocking threads);
//! the **writer** task owns the socket's sending half and sends text messages and frames.
//! Between them sits the [`Outbox`], one slot for the newest encoded frame: a frame that
//! replaces an unsent one drops it, and while the slot is full the session asks for no new
//! frames, so a client that does not read only stops its own frames and never holds up the
//! render thread or other sessions.
//!
//! Frame policy (`docs/protocol.md`, "When frames come"): while scene updates arrive, frames
//! are *interactive*: the quality level that fits the frame-time budget on this adapter
//! (`budget.rs`: a smaller frame, a coarser step, fewer layers), JPEG at
//! `interactive_quality`. `still_delay_ms` after the last update, and after `hello`, a
//! *refinement* follows: frames each up to 4× the cost of the one before, ending with the
//! full-quality *still* (full size, PNG by default; `still` asks for it at once). A newer
//! update stops a refinement in flight (the render thread cuts it at its next slice) and
//! starts again from the budget level; a refinement frame finished for an outdated scene is
//! dropped, never sent. A session has at most one frame being rendered; updates that arrive
//! meanwhile are merged into the scene, and the next frame shows all of them (newest wins).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use axum::body::Bytes;
use axum::extract::State;
use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::http::{HeaderMap, Uri};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use tokio::sync::{Notify, mpsc};
use tokio::task::JoinSet;

use super::AppState;
use super::auth::{Principal, request_token};
use super::backend::BackendError;
use super::budget::{self, Pick};
use super::encode::{self, Format};
use super::error::ApiError;
use super::metrics;
use super::render_thread::{Priority, RenderDone, RenderJob};
use super::request::{algorithm, check_frame_cost, frame_size, prepare_scene};
use super::volumes::VolumeData;

/// The protocol version this server speaks (`hello.protocol`, `ready.protocol`).
pub const PROTOCOL_VERSION: u32 = 1;

/// Default frame size when `hello` names none.
const DEFAULT_SIZE: (u32, u32) = (512, 512);

/// Text messages waiting for the writer; beyond this the client is not reading and further
/// text messages (stats, errors) are dropped.
const TEXT_QUEUE: usize = 32;

/// `GET /ws`. A token may come with the upgrade (`Authorization: Bearer`, `?token=`) or in
/// `hello`. A session slot is taken only once the client is authenticated: at the upgrade when
/// it brings a valid token (or authentication is off), refused with 503 at the session limit;
/// otherwise after `hello` authenticates, refused with an `overloaded` error and close code
/// 1013. A connection without `hello` is closed after `hello_timeout_secs` and never holds a
/// slot.
pub async fn handler(
    State(state): State<AppState>,
    headers: HeaderMap,
    uri: Uri,
    ws: WebSocketUpgrade,
) -> Response {
    let upgrade_principal = match request_token(&headers, uri.query()) {
        Some(t) => match state.auth.authenticate(Some(&t)) {
            Ok(p) => Some(p),
            Err(e) => return e.into_response(),
        },
        None => None,
    };
    if state.is_shutting_down() {
        return ApiError::Unavailable("the server is shutting down".into()).into_response();
    }
    // Authenticated already (a valid token, or authentication off): take the slot now, so
    // that a full server answers 503 before the upgrade.
    let guard = if upgrade_principal.is_some() || !state.auth.enabled() {
        match SessionGuard::acquire(&state) {
            Ok(g) => Some(g),
            Err(e) => return e.into_response(),
        }
    } else {
        None
    };
    // The socket's own limit is a hard cap well above the protocol's, so that an oversized
    // message gets an error message rather than a dropped connection.
    let hard_cap = state.config.max_message_bytes.saturating_mul(4).max(16 << 10);
    ws.max_message_size(hard_cap)
        .max_frame_size(hard_cap)
        .on_upgrade(move |socket| async move { run(state, socket, upgrade_principal, guard).await })
        .into_response()
}

/// Counts an open session; decrements on drop.
struct SessionGuard(AppState);

impl SessionGuard {
    /// Takes a session slot, or the `overloaded` error at the limit.
    fn acquire(state: &AppState) -> Result<SessionGuard, ApiError> {
        let max = state.config.max_sessions;
        let acquired = state
            .sessions
            .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| (n < max).then_some(n + 1))
            .is_ok();
        if !acquired {
            metrics::inc(&state.metrics.sessions_refused_total);
            return Err(ApiError::Overloaded(format!("{max} sessions are open (the limit); retry later")));
        }
        metrics::inc(&state.metrics.sessions_total);
        metrics::set(&state.metrics.sessions, state.sessions.load(Ordering::SeqCst) as u64);
        Ok(SessionGuard(state.clone()))
    }
}

impl Drop for SessionGuard {
    fn drop(&mut self) {
        self.0.sessions.fetch_sub(1, Ordering::SeqCst);
        metrics::set(&self.0.metrics.sessions, self.0.sessions.load(Ordering::SeqCst) as u64);
    }
}

/// The newest encoded frame, waiting for the writer.
#[derive(Default)]
struct Outbox {
    slot: std::sync::Mutex<Option<(u64, Bytes)>>,
    /// A frame was put into the slot.
    ready: Notify,
    /// The writer took a frame and sent it.
    drained: Notify,
}

impl Outbox {
    fn lock(&self) -> std::sync::MutexGuard<'_, Option<(u64, Bytes)>> {
        self.slot.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn is_empty(&self) -> bool {
        self.lock().is_none()
    }

    /// Puts a frame in; returns true when it replaced an unsent one.
    fn put(&self, frame: u64, bytes: Bytes) -> bool {
        let replaced = self.lock().replace((frame, bytes)).is_some();
        self.ready.notify_one();
        replaced
    }

    fn take(&self) -> Option<(u64, Bytes)> {
        self.lock().take()
    }
}

/// A token bucket: `rate` per second, `burst` at most.
struct Bucket {
    tokens: f64,
    rate: f64,
    burst: f64,
    at: Instant,
}

impl Bucket {
    fn take(&mut self) -> bool {
        let now = Instant::now();
        self.tokens = (self.tokens + now.duration_since(self.at).as_secs_f64() * self.rate).min(self.burst);
        self.at = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// What kind of frame a session wants next, or has in flight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// While the user interacts: within the budget.
    Interactive,
    /// A refinement step after the user stopped (more follow).
    Refine,
    /// The full-quality still (the end of a refinement, or asked for).
    Still,
}

/// What a frame in flight was asked for.
#[derive(Clone, Debug)]
struct FrameMeta {
    frame: u64,
    /// The scene version it shows (count of accepted scene/resize messages).
    scene_seq: u64,
    kind: Kind,
    still: bool,
    /// The quality level, as sent in the header.
    quality: Value,
    /// The frame's work (`budget::work`), for the cost model.
    work: f64,
    width: u32,
    height: u32,
    format: Format,
    /// JPEG quality (1–100).
    quality_jpeg: u8,
    /// The algorithm that renders it.
    algorithm: String,
}

struct Encoded {
    meta: FrameMeta,
    bytes: Result<(Vec<u8>, Duration), String>,
    render_time: Duration,
    queue_time: Duration,
    stats: Value,
}

enum Flow {
    Continue,
    Close(u16, &'static str),
}

struct Session {
    state: AppState,
    slot: u64,
    principal: Option<Principal>,
    volume: Option<Arc<VolumeData>>,
    scene: Arc<Value>,
    algorithm: String,
    width: u32,
    height: u32,
    scene_seq: u64,
    next_frame: u64,
    /// The newest frame put into the outbox (older encodes that finish later are dropped).
    last_out_frame: u64,
    /// What to render next, if anything.
    want: Option<Kind>,
    /// The frame being rendered, if any (replies for other frames are stale).
    in_flight: Option<(u64, Kind)>,
    /// The finest level sent (or in flight) for the current scene version: where a
    /// refinement continues from.
    refined: Option<usize>,
    still_deadline: Option<tokio::time::Instant>,
    /// Scene version of the last still asked for.
    still_seq: Option<u64>,
    /// Frames pause until then: the token's frame quota had no room (`quota.rs`).
    quota_wait: Option<tokio::time::Instant>,
    text_tx: mpsc::Sender<Message>,
    outbox: Arc<Outbox>,
    render_tx: mpsc::UnboundedSender<(FrameMeta, RenderDone)>,
    bucket: Bucket,
    last_rate_error: Option<Instant>,
    last_stats: Instant,
    frames_sent: u64,
    frames_dropped: u64,
    /// The session slot, once authenticated.
    counted: Option<SessionGuard>,
    /// Slice views asked for (`slice.rs`), one pending per axis.
    slices: super::slice::SliceQueue,
}

async fn run(
    state: AppState,
    socket: WebSocket,
    upgrade_principal: Option<Principal>,
    counted: Option<SessionGuard>,
) {
    let (mut sink, mut stream) = socket.split();
    let (text_tx, mut text_rx) = mpsc::channel::<Message>(TEXT_QUEUE);
    let outbox = Arc::new(Outbox::default());
    let out = outbox.clone();
    let m = state.metrics.clone();
    let writer = tokio::spawn(async move {
        loop {
            tokio::select! {
                biased;
                msg = text_rx.recv() => match msg {
                    Some(msg) => {
                        let close = matches!(msg, Message::Close(_));
                        if sink.send(msg).await.is_err() || close {
                            break;
                        }
                    }
                    None => break,
                },
                _ = out.ready.notified() => {
                    if let Some((_, bytes)) = out.take() {
                        let n = bytes.len() as u64;
                        if sink.send(Message::Binary(bytes)).await.is_err() {
                            break;
                        }
                        metrics::add(&m.frame_bytes_total, n);
                    }
                    out.drained.notify_one();
                }
            }
        }
        let _ = sink.close().await;
    });

    let (render_tx, mut render_rx) = mpsc::unbounded_channel();
    let cfg = &state.config;
    let mut s = Session {
        slot: state.render.slot(),
        principal: upgrade_principal,
        volume: None,
        scene: Arc::new(Value::Null),
        algorithm: state.render.info().default_algorithm.clone(),
        width: DEFAULT_SIZE.0,
        height: DEFAULT_SIZE.1,
        scene_seq: 0,
        next_frame: 1,
        last_out_frame: 0,
        want: None,
        in_flight: None,
        refined: None,
        still_deadline: None,
        still_seq: None,
        quota_wait: None,
        text_tx,
        outbox,
        render_tx,
        bucket: Bucket {
            tokens: cfg.message_burst as f64,
            rate: cfg.max_messages_per_sec,
            burst: cfg.message_burst as f64,
            at: Instant::now(),
        },
        last_rate_error: None,
        last_stats: Instant::now(),
        frames_sent: 0,
        frames_dropped: 0,
        counted,
        slices: Default::default(),
        state: state.clone(),
    };
    let mut encodes: JoinSet<Encoded> = JoinSet::new();
    let mut shutdown = state.shutdown_signal();
    let hello_secs = state.config.hello_timeout_secs;
    let hello_deadline = tokio::time::Instant::now() + Duration::from_secs(hello_secs);
    // Pings: a peer that sends nothing (not even a pong) between two pings is gone.
    let ping_every = Duration::from_secs(state.config.ping_interval_secs);
    let mut ping = tokio::time::interval_at(tokio::time::Instant::now() + ping_every, ping_every);
    // A tick delayed by a long `hello` (a volume loading) must not be followed by a burst that
    // would call a live peer dead.
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut heard_since_ping = true;
    tracing::debug!(session = s.slot, "session opened");

    let close: Option<(u16, &'static str)> = loop {
        s.try_submit(encodes.len());
        let still_at = s.still_deadline;
        let quota_at = s.quota_wait;
        let flow = tokio::select! {
            msg = stream.next() => match msg {
                Some(Ok(msg)) => {
                    heard_since_ping = true;
                    s.on_message(msg).await
                }
                Some(Err(e)) => {
                    tracing::debug!(session = s.slot, "socket error: {e}");
                    // Over the hard size cap, or a protocol violation: tell the client if we can.
                    s.error("message_too_large", &format!("{e}"));
                    Flow::Close(close_code::SIZE, "message too large or malformed")
                }
                None => break None,
            },
            Some((meta, done)) = render_rx.recv() => {
                s.on_rendered(meta, done, &mut encodes);
                Flow::Continue
            }
            Some(res) = encodes.join_next(), if !encodes.is_empty() => {
                match res {
                    Ok(e) => s.on_encoded(e),
                    Err(e) => s.error("internal", &format!("encoding task failed: {e}")),
                }
                Flow::Continue
            }
            _ = tokio::time::sleep_until(still_at.unwrap_or_else(tokio::time::Instant::now)), if still_at.is_some() => {
                s.on_still_timer();
                Flow::Continue
            }
            _ = s.outbox.drained.notified() => Flow::Continue,
            _ = tokio::time::sleep_until(quota_at.unwrap_or_else(tokio::time::Instant::now)), if quota_at.is_some() => {
                s.quota_wait = None;
                Flow::Continue
            }
            _ = tokio::time::sleep_until(hello_deadline), if s.volume.is_none() => {
                s.error("hello_timeout", &format!("no hello within {hello_secs} s"));
                Flow::Close(close_code::POLICY, "no hello")
            }
            _ = ping.tick() => {
                if heard_since_ping {
                    heard_since_ping = false;
                    let _ = s.text_tx.try_send(Message::Ping(Bytes::from_static(b"mmvi")));
                    Flow::Continue
                } else {
                    metrics::inc(&state.metrics.ws_dead_peers_total);
                    tracing::debug!(session = s.slot, "no answer to ping: dropping the peer");
                    Flow::Close(close_code::AWAY, "no answer to ping")
                }
            }
            _ = shutdown.changed() => Flow::Close(close_code::AWAY, "server shutting down"),
        };
        if let Flow::Close(code, reason) = flow {
            break Some((code, reason));
        }
    };
    state.render.cancel(s.slot);
    state.costs.forget_session(s.slot);
    encodes.abort_all();
    if let Some((code, reason)) = close {
        let frame = Message::Close(Some(CloseFrame { code, reason: reason.into() }));
        let _ = tokio::time::timeout(Duration::from_secs(2), s.text_tx.send(frame)).await;
    }
    drop(s);
    // The writer ends when its channels close (or after sending the close frame).
    let mut writer = writer;
    if tokio::time::timeout(Duration::from_secs(5), &mut writer).await.is_err() {
        writer.abort();
    }
    tracing::debug!("session closed");
}

impl Session {
    /// Sends a text message unless the client is so far behind that the queue is full.
    fn send_json(&self, v: Value) {
        let _ = self.text_tx.try_send(Message::Text(v.to_string().into()));
    }

    fn error(&self, code: &str, message: &str) {
        metrics::inc(&self.state.metrics.ws_errors_total);
        self.send_json(json!({ "type": "error", "code": code, "message": message }));
    }

    fn api_error(&self, e: &ApiError) {
        self.error(e.code(), &e.to_string());
    }

    async fn on_message(&mut self, msg: Message) -> Flow {
        metrics::inc(&self.state.metrics.ws_messages_total);
        let text = match msg {
            Message::Text(t) => t,
            Message::Binary(_) => {
                self.error("unexpected_binary", "clients send JSON text messages only");
                return Flow::Continue;
            }
            Message::Close(_) => return Flow::Close(close_code::NORMAL, "bye"),
            Message::Ping(_) | Message::Pong(_) => return Flow::Continue,
        };
        if !self.bucket.take() {
            metrics::inc(&self.state.metrics.ws_rate_limited_total);
            let now = Instant::now();
            if self.last_rate_error.is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1)) {
                self.last_rate_error = Some(now);
                self.error(
                    "rate_limited",
                    &format!(
                        "more than {} messages per second; messages are being dropped",
                        self.state.config.max_messages_per_sec
                    ),
                );
            }
            return Flow::Continue;
        }
        let limit = self.state.config.max_message_bytes;
        if text.len() > limit {
            self.error("message_too_large", &format!("{} bytes; the limit is {limit}", text.len()));
            return Flow::Continue;
        }
        let v: Value = match serde_json::from_str(text.as_str()) {
            Ok(v) => v,
            Err(e) => {
                self.error("bad_json", &format!("malformed JSON: {e}"));
                return Flow::Continue;
            }
        };
        let Some(kind) = v.get("type").and_then(Value::as_str) else {
            self.error("bad_request", "a message is a JSON object with a string field `type`");
            return Flow::Continue;
        };
        match kind {
            "hello" => return self.on_hello(&v).await,
            "scene" | "resize" | "still" | "slice" | "probe" if self.volume.is_none() => {
                self.error("hello_required", "send hello first");
            }
            "scene" => self.on_scene(&v),
            "resize" => self.on_resize(&v),
            "still" => {
                self.want = Some(Kind::Still);
                self.still_deadline = None;
            }
            "slice" | "probe" => self.on_slice_or_probe(kind == "slice", &v),
            other => {
                let other: String = other.chars().take(64).collect();
                self.error(
                    "unknown_type",
                    &format!("unknown message type `{other}` (hello, scene, resize, still, slice, probe)"),
                );
            }
        }
        Flow::Continue
    }

    /// A slice view (rendered on the CPU, sent as a frame with `kind: "slice"`) or a probe
    /// (answered at once), both of the current volume and scene (`slice.rs`).
    fn on_slice_or_probe(&mut self, slice: bool, v: &Value) {
        let Some(volume) = self.volume.clone() else { return };
        let r = if slice {
            let edge = self.state.config.max_frame_edge;
            self.slices.on_message(v, edge, volume, self.scene.clone(), self.scene_seq, &self.text_tx)
        } else {
            super::slice::on_probe_message(v, &volume).map(|answer| self.send_json(answer))
        };
        if let Err(e) = r {
            self.api_error(&e);
        }
    }

    async fn on_hello(&mut self, v: &Value) -> Flow {
        if let Some(p) = v.get("protocol")
            && p.as_u64() != Some(PROTOCOL_VERSION as u64)
        {
            self.error(
                "unsupported_protocol",
                &format!("this server speaks protocol {PROTOCOL_VERSION}, the client asked for {p}"),
            );
            return Flow::Close(close_code::PROTOCOL, "unsupported protocol");
        }
        // Authentication: a token in hello wins over one given with the upgrade.
        let auth = &self.state.auth;
        match v.get("token") {
            Some(Value::String(t)) => match auth.authenticate(Some(t)) {
                Ok(p) => self.principal = Some(p),
                Err(e) => {
                    self.api_error(&e);
                    return Flow::Close(close_code::POLICY, "unauthorized");
                }
            },
            Some(Value::Null) | None => {
                if self.principal.is_none() {
                    match auth.authenticate(None) {
                        Ok(p) => self.principal = Some(p),
                        Err(e) => {
                            self.api_error(&e);
                            return Flow::Close(close_code::POLICY, "unauthorized");
                        }
                    }
                }
            }
            Some(_) => {
                self.error("unauthorized", "token must be a string");
                return Flow::Close(close_code::POLICY, "unauthorized");
            }
        }
        let principal = self.principal.clone().expect("authenticated above");
        if self.counted.is_none() {
            match SessionGuard::acquire(&self.state) {
                Ok(g) => self.counted = Some(g),
                Err(e) => {
                    self.api_error(&e);
                    return Flow::Close(close_code::AGAIN, "too many sessions");
                }
            }
        }
        if let Err(e) = self.apply_hello(v, &principal).await {
            self.api_error(&e);
        }
        Flow::Continue
    }

    async fn apply_hello(&mut self, v: &Value, who: &Principal) -> Result<(), ApiError> {
        let id =
            v.get("volume").and_then(Value::as_str).ok_or_else(|| ApiError::invalid("volume", "missing"))?;
        who.require_volume(id)?;
        let (width, height) = match (v.get("width"), v.get("height")) {
            (None, None) => DEFAULT_SIZE,
            (w, h) => frame_size(
                w.unwrap_or(&Value::Null),
                h.unwrap_or(&Value::Null),
                self.state.config.max_frame_edge,
            )?,
        };
        let algorithm = algorithm(&self.state, v.get("algorithm"))?;
        let volume = self.state.registry.get(id).await?;
        let scene = prepare_scene(&**self.state.render.scene_model(), &volume.meta, None, v.get("scene"))?;
        check_frame_cost(&self.state, &scene, &volume.meta, width, height, &algorithm)?;
        let info = self.state.render.info();
        let cfg = &self.state.config;
        self.send_json(json!({
            "type": "ready",
            "protocol": PROTOCOL_VERSION,
            "session": self.slot,
            "volume": &*volume.meta,
            "scene": scene,
            "algorithm": algorithm,
            "algorithms": info.algorithms,
            "renderer": info.name,
            "backend": info.backend,
            "adapter": info.adapter,
            "width": width,
            "height": height,
            "role": who.role,
            "still_delay_ms": cfg.still_delay_ms,
            "interactive_scale": cfg.interactive_scale,
            "interactive_budget_ms": cfg.interactive_budget_ms,
            "limits": {
                "max_frame_edge": cfg.max_frame_edge,
                "max_message_bytes": cfg.max_message_bytes,
                "max_messages_per_sec": cfg.max_messages_per_sec,
                "message_burst": cfg.message_burst,
            },
        }));
        tracing::info!(session = self.slot, volume = id, user = who.name, width, height, "session ready");
        self.volume = Some(volume);
        self.scene = Arc::new(scene);
        self.algorithm = algorithm;
        self.width = width;
        self.height = height;
        self.scene_seq += 1;
        // A preview within the budget first, then the refinement up to the still.
        self.want = Some(Kind::Refine);
        self.refined = None;
        self.still_deadline = None;
        Ok(())
    }

    fn on_scene(&mut self, v: &Value) {
        let Some(volume) = self.volume.clone() else { return };
        let r = (|| -> Result<(Value, String), ApiError> {
            let algorithm = match v.get("algorithm") {
                None | Some(Value::Null) => self.algorithm.clone(),
                a => algorithm(&self.state, a)?,
            };
            // `scene` may be left out when only the algorithm changes.
            let empty = Value::Object(Default::default());
            let patch = match (v.get("scene"), v.get("algorithm")) {
                (Some(p), _) => p,
                (None, Some(_)) => &empty,
                (None, None) => return Err(ApiError::invalid("scene", "missing")),
            };
            let scene = prepare_scene(
                &**self.state.render.scene_model(),
                &volume.meta,
                Some(&self.scene),
                Some(patch),
            )?;
            check_frame_cost(&self.state, &scene, &volume.meta, self.width, self.height, &algorithm)?;
            Ok((scene, algorithm))
        })();
        match r {
            Ok((scene, algorithm)) => {
                self.scene = Arc::new(scene);
                self.algorithm = algorithm;
                self.updated();
            }
            Err(e) => self.api_error(&e),
        }
    }

    fn on_resize(&mut self, v: &Value) {
        let null = Value::Null;
        match frame_size(
            v.get("width").unwrap_or(&null),
            v.get("height").unwrap_or(&null),
            self.state.config.max_frame_edge,
        ) {
            Ok((w, h)) => {
                if let Some(volume) = &self.volume
                    && let Err(e) =
                        check_frame_cost(&self.state, &self.scene, &volume.meta, w, h, &self.algorithm)
                {
                    self.api_error(&e);
                    return;
                }
                self.width = w;
                self.height = h;
                self.quota_wait = None; // a smaller frame may fit the quota now
                self.updated();
            }
            Err(e) => self.api_error(&e),
        }
    }

    /// The scene (or size) changed: an interactive frame now, a refinement after the idle
    /// delay. A refinement in flight is outdated: it is stopped.
    fn updated(&mut self) {
        self.scene_seq += 1;
        self.want = Some(Kind::Interactive);
        self.refined = None;
        if matches!(self.in_flight, Some((_, kind)) if kind != Kind::Interactive) {
            self.state.render.cancel(self.slot);
            self.in_flight = None;
        }
        self.still_deadline =
            Some(tokio::time::Instant::now() + Duration::from_millis(self.state.config.still_delay_ms));
    }

    fn on_still_timer(&mut self) {
        self.still_deadline = None;
        if self.still_seq != Some(self.scene_seq) {
            self.want = Some(Kind::Refine);
        }
    }

    /// The level of the next frame of kind `want`, and what it turns out to be (a refinement
    /// that reaches full quality is the still).
    fn choose(&self, want: Kind, volume: &VolumeData) -> (Pick, Kind, Option<f64>) {
        let cfg = &self.state.config;
        let costs = &self.state.costs;
        let frame = budget::Frame {
            key: volume.key,
            dims: volume.meta.dims,
            algorithm: &self.algorithm,
            scene: &self.scene,
            width: self.width,
            height: self.height,
        };
        if cfg.interactive_budget_ms == 0 {
            // No budget: interactive frames at `interactive_scale`, then the still.
            let ladder = budget::fixed_ladder(&self.scene, cfg.interactive_scale);
            let i = usize::from(want != Kind::Interactive);
            let p = Pick { level: ladder[i].clone(), work: 0.0, predicted_ms: None };
            return (p, if i == 1 { Kind::Still } else { Kind::Interactive }, None);
        }
        // The render thread is shared: each interacting session gets its share of the budget.
        let budget_ms = cfg.interactive_budget_ms as f64 / costs.interacting() as f64;
        let ladder = budget::ladder(&self.scene, cfg.interactive_scale);
        let pick = match (want, self.refined) {
            (Kind::Interactive, _) => frame.within(costs, &ladder, budget_ms, cfg.interactive_scale >= 1.0),
            (Kind::Still, _) => frame.within(costs, &ladder[ladder.len() - 1..], f64::INFINITY, true),
            (Kind::Refine, None) => frame.within(costs, &ladder, budget_ms, true),
            (Kind::Refine, Some(done)) => frame.refine_after(costs, &ladder, done, 4.0),
        };
        let kind = match want {
            Kind::Interactive => Kind::Interactive,
            _ if pick.level.is_full() => Kind::Still,
            _ => Kind::Refine,
        };
        (pick, kind, Some(budget_ms))
    }

    /// Asks the render thread for the wanted frame when this session has none in flight and
    /// its client has taken the previous one.
    fn try_submit(&mut self, encoding: usize) {
        let Some(want) = self.want else { return };
        let Some(volume) = self.volume.clone() else { return };
        if self.in_flight.is_some() || encoding >= 2 || !self.outbox.is_empty() || self.quota_wait.is_some() {
            return;
        }
        if want == Kind::Interactive {
            self.state.costs.note_interactive(self.slot);
        }
        // The first frame of a scene version (a preview after hello) is as urgent as an
        // interactive one: it is what the user waits for.
        let urgent = want == Kind::Interactive || self.refined.is_none();
        let (pick, kind, budget_ms) = self.choose(want, &volume);
        let cfg = &self.state.config;
        let (width, height) = pick.level.size(self.width, self.height);
        let scene = if pick.level.is_full() {
            self.scene.clone()
        } else {
            Arc::new(budget::apply(&self.scene, &pick.level))
        };
        // Over the token's frame quota: no frame until the window has room (the wanted frame
        // stays wanted; the newest scene is rendered then).
        if let Some(who) = &self.principal
            && let Err(e) = super::quota::charge_frame(
                &self.state,
                who,
                &scene,
                &volume.meta,
                (width, height),
                &self.algorithm,
            )
        {
            self.quota_wait = Some(tokio::time::Instant::now() + e.retry_after);
            self.api_error(&e.to_api_error());
            return;
        }
        let (format, quality) = match kind {
            Kind::Still => (Format::from(cfg.still_format), cfg.still_quality),
            _ => (Format::Jpeg, cfg.interactive_quality),
        };
        let meta = FrameMeta {
            frame: self.next_frame,
            scene_seq: self.scene_seq,
            kind,
            still: kind == Kind::Still,
            quality: pick.level.to_json(budget_ms, pick.predicted_ms),
            work: pick.work,
            width,
            height,
            format,
            quality_jpeg: quality,
            algorithm: self.algorithm.clone(),
        };
        self.next_frame += 1;
        self.refined = Some(pick.level.level);
        self.want = match kind {
            Kind::Refine => Some(Kind::Refine),
            Kind::Interactive | Kind::Still => None,
        };
        if kind == Kind::Still {
            self.still_seq = Some(self.scene_seq);
        }
        let tx = self.render_tx.clone();
        self.in_flight = Some((meta.frame, kind));
        let job = RenderJob {
            volume,
            scene,
            algorithm: self.algorithm.clone(),
            width,
            height,
            submitted: Instant::now(),
            priority: if urgent && kind != Kind::Still { Priority::Interactive } else { Priority::Refine },
            deadline: None,
            reply: Box::new(move |done| {
                let _ = tx.send((meta, done));
            }),
        };
        self.state.render.submit(self.slot, job);
    }

    fn on_rendered(&mut self, meta: FrameMeta, done: RenderDone, encodes: &mut JoinSet<Encoded>) {
        if self.in_flight.map(|(f, _)| f) != Some(meta.frame) {
            // Stopped or replaced before: a newer frame is on its way.
            return;
        }
        self.in_flight = None;
        let out = match done.result {
            Ok(out) => out,
            Err(BackendError::Cancelled(why)) => {
                tracing::debug!(session = self.slot, frame = meta.frame, "frame stopped: {why}");
                return;
            }
            Err(e) => {
                self.error("render_failed", &e.to_string());
                return;
            }
        };
        if let Some(v) = &self.volume {
            let t = done.render_time.saturating_sub(done.upload_time);
            self.state.costs.observe(v.key, &meta.algorithm, meta.work, t);
        }
        if self.outdated(&meta) {
            metrics::inc(&self.state.metrics.frames_superseded_total);
            self.frames_dropped += 1;
            return;
        }
        let (render_time, queue_time) = (done.render_time, done.queue_time);
        encodes.spawn_blocking(move || {
            let bytes = encode::encode(&out.image, meta.format, meta.quality_jpeg).map_err(|e| e.to_string());
            Encoded { meta, bytes, render_time, queue_time, stats: out.stats }
        });
    }

    /// A refinement or still of a scene the user has moved on from: never sent.
    fn outdated(&self, meta: &FrameMeta) -> bool {
        meta.kind != Kind::Interactive && meta.scene_seq != self.scene_seq
    }

    fn on_encoded(&mut self, e: Encoded) {
        let m = &self.state.metrics;
        let (bytes, encode_time) = match e.bytes {
            Ok(b) => b,
            Err(msg) => {
                self.error("internal", &msg);
                return;
            }
        };
        match e.meta.format {
            Format::Jpeg => m.encode_jpeg_seconds.observe(encode_time),
            Format::Png => m.encode_png_seconds.observe(encode_time),
        }
        metrics::inc(if e.meta.still { &m.frames_still_total } else { &m.frames_interactive_total });
        if e.meta.frame < self.last_out_frame || self.outdated(&e.meta) {
            // A newer frame was encoded first (JPEG is quicker than PNG): this one is stale.
            metrics::inc(&m.frames_superseded_total);
            self.frames_dropped += 1;
            return;
        }
        self.last_out_frame = e.meta.frame;
        let ms = |d: Duration| (d.as_secs_f64() * 1e6).round() / 1e3;
        let header = json!({
            "kind": "view",
            "frame": e.meta.frame,
            "format": e.meta.format.name(),
            "width": e.meta.width,
            "height": e.meta.height,
            "render_ms": ms(e.render_time),
            "encode_ms": ms(encode_time),
            "queue_ms": ms(e.queue_time),
            "still": e.meta.still,
            "refining": e.meta.kind == Kind::Refine,
            "scene_seq": e.meta.scene_seq,
            "algorithm": e.meta.algorithm,
            "quality": e.meta.quality,
            "backend": self.state.render.info().backend,
            "adapter": self.state.render.info().adapter,
        })
        .to_string();
        let mut msg = Vec::with_capacity(4 + header.len() + bytes.len());
        msg.extend_from_slice(&(header.len() as u32).to_le_bytes());
        msg.extend_from_slice(header.as_bytes());
        msg.extend_from_slice(&bytes);
        let n = bytes.len();
        if self.outbox.put(e.meta.frame, Bytes::from(msg)) {
            metrics::inc(&m.frames_dropped_slow_client_total);
            self.frames_dropped += 1;
        } else {
            self.frames_sent += 1;
        }
        let now = Instant::now();
        if e.meta.still || now.duration_since(self.last_stats) >= Duration::from_secs(1) {
            self.last_stats = now;
            self.send_json(json!({
                "type": "stats",
                "frame": e.meta.frame,
                "still": e.meta.still,
                "algorithm": e.meta.algorithm,
                "width": e.meta.width,
                "height": e.meta.height,
                "bytes": n,
                "render_ms": ms(e.render_time),
                "encode_ms": ms(encode_time),
                "queue_ms": ms(e.queue_time),
                "frames_sent": self.frames_sent,
                "frames_dropped": self.frames_dropped,
                "queue_depth": self.state.render.queue_depth(),
                "quality": e.meta.quality,
                "refining": e.meta.kind == Kind::Refine,
                "renderer": e.stats,
            }));
        }
    }
}
