//! Prometheus metrics, hand-written: a few atomics and fixed-bucket histograms rendered in the
//! text exposition format (version 0.0.4) at `GET /metrics`.

use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Histogram bucket bounds in seconds (render and encode times).
const BUCKETS_SECS: [f64; 14] =
    [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0];

#[derive(Default)]
pub struct Histogram {
    counts: [AtomicU64; BUCKETS_SECS.len()],
    count: AtomicU64,
    sum_nanos: AtomicU64,
}

impl Histogram {
    pub fn observe(&self, d: Duration) {
        let s = d.as_secs_f64();
        for (b, c) in BUCKETS_SECS.iter().zip(&self.counts) {
            if s <= *b {
                c.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_nanos.fetch_add(d.as_nanos().min(u64::MAX as u128) as u64, Ordering::Relaxed);
    }

    pub fn count(&self) -> u64 {
        self.count.load(Ordering::Relaxed)
    }

    fn write(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (b, c) in BUCKETS_SECS.iter().zip(&self.counts) {
            let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {}", c.load(Ordering::Relaxed));
        }
        let n = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {n}");
        let braces = if labels.is_empty() { String::new() } else { format!("{{{labels}}}") };
        let sum = self.sum_nanos.load(Ordering::Relaxed) as f64 * 1e-9;
        let _ = writeln!(out, "{name}_sum{braces} {sum}");
        let _ = writeln!(out, "{name}_count{braces} {n}");
    }
}

/// Every metric of the service. Counters only go up; gauges are set by their owners.
#[derive(Default)]
pub struct Metrics {
    pub sessions: AtomicU64,
    pub sessions_total: AtomicU64,
    pub sessions_refused_total: AtomicU64,
    pub frames_interactive_total: AtomicU64,
    pub frames_still_total: AtomicU64,
    pub frames_rest_total: AtomicU64,
    /// A newer scene replaced a pending one before it was rendered.
    pub frames_superseded_total: AtomicU64,
    /// A frame was encoded but its client had not taken the previous one yet.
    pub frames_dropped_slow_client_total: AtomicU64,
    pub frame_bytes_total: AtomicU64,
    pub render_errors_total: AtomicU64,
    /// Renders stopped between two slices: outdated, past the deadline, client gone, volume
    /// deleted, shutdown.
    pub renders_cancelled_total: AtomicU64,
    /// Refinement renders put back in the queue so that another session's interactive frame
    /// could go first.
    pub renders_preempted_total: AtomicU64,
    pub render_seconds: Histogram,
    pub encode_jpeg_seconds: Histogram,
    pub encode_png_seconds: Histogram,
    pub render_queue_depth: AtomicU64,
    pub gpu_bytes: AtomicU64,
    pub gpu_volume_bytes: AtomicU64,
    pub gpu_volumes: AtomicU64,
    /// Buffers / textures alive on the device and their device memory (wgpu's own counts).
    pub gpu_live_buffers: AtomicU64,
    pub gpu_live_textures: AtomicU64,
    pub gpu_device_bytes: AtomicU64,
    pub gpu_evictions_total: AtomicU64,
    pub jobs_running: AtomicU64,
    pub jobs_succeeded_total: AtomicU64,
    pub jobs_failed_total: AtomicU64,
    pub jobs_cancelled_total: AtomicU64,
    pub ws_messages_total: AtomicU64,
    pub ws_errors_total: AtomicU64,
    pub ws_rate_limited_total: AtomicU64,
    /// Requests refused by the `Host`/`Origin` checks (`service::origin`).
    pub requests_refused_origin_total: AtomicU64,
    /// WebSocket peers dropped for not answering pings.
    pub ws_dead_peers_total: AtomicU64,
    /// Frames refused by the per-token frame quota (`service::quota`), by token name.
    pub frame_quota_refusals: std::sync::Mutex<std::collections::BTreeMap<String, u64>>,
}

/// The process's resident memory (RSS) in bytes, from `VmRSS` in `/proc/self/status` (Linux;
/// `None` elsewhere). Read at every scrape of `/metrics`; the memory test and the soak bench
/// watch it.
pub fn process_resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

pub fn inc(c: &AtomicU64) {
    c.fetch_add(1, Ordering::Relaxed);
}

pub fn add(c: &AtomicU64, n: u64) {
    c.fetch_add(n, Ordering::Relaxed);
}

pub fn set(g: &AtomicU64, v: u64) {
    g.store(v, Ordering::Relaxed);
}

/// A label value in the text format: `\`, `"` and newlines escaped.
fn label_value(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

impl Metrics {
    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut o = String::with_capacity(4096);
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        let one = |o: &mut String, name: &str, kind: &str, help: &str, lines: &[(&str, u64)]| {
            let _ = writeln!(o, "# HELP {name} {help}");
            let _ = writeln!(o, "# TYPE {name} {kind}");
            for (labels, v) in lines {
                if labels.is_empty() {
                    let _ = writeln!(o, "{name} {v}");
                } else {
                    let _ = writeln!(o, "{name}{{{labels}}} {v}");
                }
            }
        };
        one(
            &mut o,
            "mmvi_build_info",
            "gauge",
            "Version of the running mmvi.",
            &[(&format!("version=\"{}\"", env!("CARGO_PKG_VERSION")), 1)],
        );
        one(&mut o, "mmvi_sessions", "gauge", "Open WebSocket sessions.", &[("", g(&self.sessions))]);
        one(
            &mut o,
            "mmvi_sessions_total",
            "counter",
            "WebSocket sessions opened.",
            &[("", g(&self.sessions_total))],
        );
        one(
            &mut o,
            "mmvi_sessions_refused_total",
            "counter",
            "WebSocket sessions refused at the session limit.",
            &[("", g(&self.sessions_refused_total))],
        );
        one(
            &mut o,
            "mmvi_frames_total",
            "counter",
            "Frames rendered, by kind.",
            &[
                ("kind=\"interactive\"", g(&self.frames_interactive_total)),
                ("kind=\"still\"", g(&self.frames_still_total)),
                ("kind=\"rest\"", g(&self.frames_rest_total)),
            ],
        );
        one(
            &mut o,
            "mmvi_frames_dropped_total",
            "counter",
            "Frames not delivered, by reason.",
            &[
                ("reason=\"superseded\"", g(&self.frames_superseded_total)),
                ("reason=\"slow_client\"", g(&self.frames_dropped_slow_client_total)),
            ],
        );
        one(
            &mut o,
            "mmvi_frame_bytes_total",
            "counter",
            "Encoded frame bytes sent to WebSocket clients.",
            &[("", g(&self.frame_bytes_total))],
        );
        one(
            &mut o,
            "mmvi_render_errors_total",
            "counter",
            "Renders that failed.",
            &[("", g(&self.render_errors_total))],
        );
        one(
            &mut o,
            "mmvi_renders_stopped_total",
            "counter",
            "Renders stopped before they finished, by reason.",
            &[
                ("reason=\"cancelled\"", g(&self.renders_cancelled_total)),
                ("reason=\"preempted\"", g(&self.renders_preempted_total)),
            ],
        );
        let _ = writeln!(o, "# HELP mmvi_render_seconds Time the render thread spent per frame.");
        let _ = writeln!(o, "# TYPE mmvi_render_seconds histogram");
        self.render_seconds.write(&mut o, "mmvi_render_seconds", "");
        let _ = writeln!(o, "# HELP mmvi_encode_seconds Time to encode one frame, by format.");
        let _ = writeln!(o, "# TYPE mmvi_encode_seconds histogram");
        self.encode_jpeg_seconds.write(&mut o, "mmvi_encode_seconds", "format=\"jpeg\"");
        self.encode_png_seconds.write(&mut o, "mmvi_encode_seconds", "format=\"png\"");
        one(
            &mut o,
            "mmvi_render_queue_depth",
            "gauge",
            "Frames waiting for the render thread.",
            &[("", g(&self.render_queue_depth))],
        );
        one(
            &mut o,
            "mmvi_gpu_bytes",
            "gauge",
            "GPU memory held by the renderer (volumes and frame buffers).",
            &[("", g(&self.gpu_bytes))],
        );
        one(
            &mut o,
            "mmvi_gpu_device_bytes",
            "gauge",
            "Device memory of the buffers and textures alive on the GPU, as the driver layer (wgpu) counts it.",
            &[("", g(&self.gpu_device_bytes))],
        );
        one(
            &mut o,
            "mmvi_gpu_live_objects",
            "gauge",
            "GPU objects alive on the device, by kind.",
            &[
                ("kind=\"buffer\"", g(&self.gpu_live_buffers)),
                ("kind=\"texture\"", g(&self.gpu_live_textures)),
            ],
        );
        one(
            &mut o,
            "mmvi_process_resident_bytes",
            "gauge",
            "Resident memory (RSS) of the mmvi process.",
            &[("", process_resident_bytes().unwrap_or(0))],
        );
        one(
            &mut o,
            "mmvi_gpu_volume_bytes",
            "gauge",
            "GPU memory held by resident volumes.",
            &[("", g(&self.gpu_volume_bytes))],
        );
        one(
            &mut o,
            "mmvi_gpu_volumes",
            "gauge",
            "Volumes resident on the GPU.",
            &[("", g(&self.gpu_volumes))],
        );
        one(
            &mut o,
            "mmvi_gpu_evictions_total",
            "counter",
            "Volumes evicted from the GPU (LRU, over budget).",
            &[("", g(&self.gpu_evictions_total))],
        );
        one(
            &mut o,
            "mmvi_jobs_running",
            "gauge",
            "Upload/transform jobs running.",
            &[("", g(&self.jobs_running))],
        );
        one(
            &mut o,
            "mmvi_jobs_total",
            "counter",
            "Finished upload/transform jobs, by outcome.",
            &[
                ("state=\"succeeded\"", g(&self.jobs_succeeded_total)),
                ("state=\"failed\"", g(&self.jobs_failed_total)),
                ("state=\"cancelled\"", g(&self.jobs_cancelled_total)),
            ],
        );
        one(
            &mut o,
            "mmvi_ws_messages_total",
            "counter",
            "WebSocket messages received.",
            &[("", g(&self.ws_messages_total))],
        );
        one(
            &mut o,
            "mmvi_ws_errors_total",
            "counter",
            "WebSocket error messages sent.",
            &[("", g(&self.ws_errors_total))],
        );
        one(
            &mut o,
            "mmvi_ws_rate_limited_total",
            "counter",
            "WebSocket messages dropped by the rate limit.",
            &[("", g(&self.ws_rate_limited_total))],
        );
        one(
            &mut o,
            "mmvi_requests_refused_origin_total",
            "counter",
            "Requests refused for a foreign Host or Origin header.",
            &[("", g(&self.requests_refused_origin_total))],
        );
        one(
            &mut o,
            "mmvi_ws_dead_peers_total",
            "counter",
            "WebSocket peers dropped for not answering pings.",
            &[("", g(&self.ws_dead_peers_total))],
        );
        let refusals: Vec<(String, u64)> = self
            .frame_quota_refusals
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .map(|(name, n)| (format!("token=\"{}\"", label_value(name)), *n))
            .collect();
        let lines: Vec<(&str, u64)> = refusals.iter().map(|(l, n)| (l.as_str(), *n)).collect();
        one(
            &mut o,
            "mmvi_frame_quota_refusals_total",
            "counter",
            "Frames refused by the per-token frame quota, by token name.",
            &lines,
        );
        o
    }

    /// Counts a frame refused by `token`'s frame quota.
    pub fn count_quota_refusal(&self, token: &str) {
        *self
            .frame_quota_refusals
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .entry(token.to_string())
            .or_default() += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_format_has_types_and_cumulative_buckets() {
        let m = Metrics::default();
        m.render_seconds.observe(Duration::from_millis(3));
        m.render_seconds.observe(Duration::from_millis(30));
        inc(&m.sessions_total);
        let t = m.render();
        assert!(t.contains("# TYPE mmvi_render_seconds histogram"));
        assert!(t.contains("mmvi_render_seconds_bucket{le=\"0.005\"} 1"));
        assert!(t.contains("mmvi_render_seconds_bucket{le=\"0.05\"} 2"));
        assert!(t.contains("mmvi_render_seconds_bucket{le=\"+Inf\"} 2"));
        assert!(t.contains("mmvi_render_seconds_count 2"));
        assert!(t.contains("mmvi_encode_seconds_count{format=\"png\"} 0"));
        assert!(t.contains("mmvi_sessions_total 1"));
        for line in t.lines().filter(|l| !l.starts_with('#')) {
            let (_, v) = line.rsplit_once(' ').unwrap();
            assert!(v.parse::<f64>().is_ok(), "{line}");
        }
    }
}
