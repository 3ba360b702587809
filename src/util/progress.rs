//! Progress of a long loop that a user watches: indicatif's bar (items done, rate,
//! ETA) when stderr is a terminal; otherwise (logs, the demo, batch jobs) a plain
//! line with the same numbers every [`PLAIN_INTERVAL`], so a log never goes quiet
//! for minutes.
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// How often the plain line is printed: often enough that a log shows a live job,
/// rarely enough that a long one stays readable (one line per 10 s).
pub const PLAIN_INTERVAL: Duration = Duration::from_secs(10);

/// A progress display for `total` items called `unit` (e.g. "pairs").
pub struct Progress {
    label: String,
    unit: String,
    total: u64,
    bar: Option<ProgressBar>,
    plain: Mutex<Plain>,
}

struct Plain {
    started: Instant,
    last_line: Instant,
    position: u64,
}

impl Progress {
    /// A bar on a terminal, plain lines otherwise.
    pub fn new(label: &str, unit: &str, total: u64) -> Self {
        Self::with_terminal(label, unit, total, std::io::stderr().is_terminal())
    }

    fn with_terminal(label: &str, unit: &str, total: u64, terminal: bool) -> Self {
        let bar = terminal.then(|| {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template(&format!(
                    "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{per_sec}}, {{elapsed}} elapsed, ETA {{eta}} {{msg}}"
                ))
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_prefix(label.to_string());
            bar
        });
        let now = Instant::now();
        Self {
            label: label.to_string(),
            unit: unit.to_string(),
            total,
            bar,
            plain: Mutex::new(Plain {
                started: now,
                last_line: now,
                position: 0,
            }),
        }
    }

    /// One more item done; prints the plain line when it is due.
    pub fn inc(&self) {
        if let Some(bar) = &self.bar {
            bar.inc(1);
            return;
        }
        let mut plain = self.plain.lock().unwrap_or_else(|e| e.into_inner());
        plain.position += 1;
        let now = Instant::now();
        if now.duration_since(plain.last_line) >= PLAIN_INTERVAL {
            plain.last_line = now;
            eprintln!(
                "{}",
                plain_line(
                    &self.label,
                    &self.unit,
                    plain.position,
                    self.total,
                    now.duration_since(plain.started)
                )
            );
        }
    }

    /// The item being worked on (shown on the bar only).
    pub fn set_message(&self, message: String) {
        if let Some(bar) = &self.bar {
            bar.set_message(message);
        }
    }

    /// Prints `line` on stderr without breaking the bar.
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }

    /// Removes the bar.
    pub fn finish(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// `label: done/total unit (percent), rate unit/s, elapsed E, ETA T`; the ETA
/// assumes the remaining items go at the rate so far.
pub fn plain_line(label: &str, unit: &str, done: u64, total: u64, elapsed: Duration) -> String {
    let seconds = elapsed.as_secs_f64();
    let percent = if total == 0 {
        100.0
    } else {
        100.0 * done as f64 / total as f64
    };
    let rate = if seconds > 0.0 {
        done as f64 / seconds
    } else {
        0.0
    };
    let eta = if done == 0 {
        "unknown".to_string()
    } else {
        duration_text(seconds * total.saturating_sub(done) as f64 / done as f64)
    };
    format!(
        "{label}: {done}/{total} {unit} ({percent:.0} %), {rate:.2} {unit}/s, elapsed {}, ETA {eta}",
        duration_text(seconds)
    )
}

/// `1h02m03s`, `4m05s` or `6s`.
fn duration_text(seconds: f64) -> String {
    let s = seconds.round().max(0.0) as u64;
    let (h, m, s) = (s / 3600, s / 60 % 60, s % 60);
    if h > 0 {
        format!("{h}h{m:02}m{s:02}s")
    } else if m > 0 {
        format!("{m}m{s:02}s")
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_line_gives_rate_and_remaining_time() {
        // 30 of 120 pairs in 60 s: 0.5 pairs/s, 90 pairs left at that rate = 180 s.
        let line = plain_line("match", "pairs", 30, 120, Duration::from_secs(60));
        assert_eq!(
            line,
            "match: 30/120 pairs (25 %), 0.50 pairs/s, elapsed 1m00s, ETA 3m00s"
        );
        let start = plain_line("match", "pairs", 0, 10, Duration::from_secs(5));
        assert!(start.ends_with("ETA unknown"), "{start}");
        assert_eq!(duration_text(3723.0), "1h02m03s");
    }

    #[test]
    fn without_a_terminal_no_bar_is_drawn_and_positions_count() {
        let p = Progress::with_terminal("match", "pairs", 3, false);
        assert!(p.bar.is_none());
        p.inc();
        p.inc();
        assert_eq!(p.plain.lock().unwrap().position, 2);
        p.finish();
    }
}
