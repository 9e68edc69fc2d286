//! Wall and CPU time of a phase.
//!
//! On a machine shared with other work the wall time of a phase says little; the CPU time the
//! process spent in it (user + system, all threads) does not depend on the load, and CPU ÷
//! wall on an idle machine is the phase's parallel speed-up. The CPU time is read from
//! `/proc/self/stat` (Linux); elsewhere it is reported as 0.

use std::time::Instant;

/// Clock ticks per second of `/proc/*/stat` (`USER_HZ`: 100 on every Linux ABI).
const USER_HZ: f64 = 100.0;

/// CPU seconds (user + system, all threads) the process has used so far; `None` where
/// `/proc/self/stat` cannot be read or parsed.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: count from after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    let mut fields = rest.split_whitespace();
    // After the name: state (3), ppid, pgrp, session, tty_nr, tpgid, flags, minflt, cminflt,
    // majflt, cmajflt, utime (14), stime (15).
    let utime: u64 = fields.nth(11)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / USER_HZ)
}

/// Started at a point in time; reads the wall and CPU seconds since.
pub struct Stopwatch {
    wall: Instant,
    cpu: Option<f64>,
}

impl Stopwatch {
    pub fn start() -> Stopwatch {
        Stopwatch { wall: Instant::now(), cpu: process_cpu_seconds() }
    }

    pub fn wall(&self) -> f64 {
        self.wall.elapsed().as_secs_f64()
    }

    /// CPU seconds of the process since the start (0 where unknown).
    pub fn cpu(&self) -> f64 {
        match (self.cpu, process_cpu_seconds()) {
            (Some(a), Some(b)) => (b - a).max(0.0),
            _ => 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_grows_with_work() {
        let before = process_cpu_seconds();
        if cfg!(target_os = "linux") {
            assert!(before.is_some(), "/proc/self/stat unreadable on Linux");
        }
        // Only Linux has /proc; elsewhere the figure is reported as 0.
        let Some(before) = before else { return };
        let t = Stopwatch::start();
        // Spin until the process clock has ticked (work, not sleep: sleeping uses no CPU).
        let mut x = 0u64;
        while process_cpu_seconds().unwrap() < before + 0.05 {
            for i in 0..100_000u64 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
            }
        }
        std::hint::black_box(x);
        assert!(t.cpu() >= 0.04, "{}", t.cpu());
        assert!(t.wall() > 0.0);
    }
}
