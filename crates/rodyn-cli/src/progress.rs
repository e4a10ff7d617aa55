//! Progress of a long run: a live line on a terminal (frames, frames/s, ETA, running ATE),
//! plain lines every few seconds otherwise (logs, CI).

use rodyn_eval::{ate, AteOptions};
use rodyn_io::{StampedPose, Trajectory};
use rodyn_slam::FrameReport;
use std::io::{IsTerminal, Write};
use std::time::Instant;

/// Plain-line mode prints at most this often, seconds.
const PLAIN_EVERY_S: f64 = 10.0;

/// The progress display of a run of `total` frames.
pub struct Progress {
    total: usize,
    started: Instant,
    /// When frame 0 (the long map initialisation) finished: the rate counts from there.
    after_first: Option<(Instant, usize)>,
    last_print: Option<Instant>,
    tty: bool,
    with_ate: bool,
    ate_cm: Option<f64>,
}

impl Progress {
    /// Progress over `total` frames (0: not known; `with_ate`: ground truth exists).
    pub fn new(total: usize, with_ate: bool) -> Self {
        Self {
            total,
            started: Instant::now(),
            after_first: None,
            last_print: None,
            tty: std::io::stderr().is_terminal(),
            with_ate,
            ate_cm: None,
        }
    }

    /// After frame `done` (1-based count) with its report and the trajectory so far.
    pub fn update(&mut self, done: usize, report: &FrameReport, gt: &Trajectory, trajectory: &[StampedPose]) {
        let now = Instant::now();
        if self.after_first.is_none() {
            self.after_first = Some((now, done));
        }
        let due =
            self.last_print.is_none_or(|t| (now - t).as_secs_f64() >= if self.tty { 0.25 } else { PLAIN_EVERY_S });
        if !(due || done == self.total) {
            return;
        }
        self.last_print = Some(now);
        if self.with_ate && trajectory.len() >= 3 {
            self.ate_cm = ate(gt, &Trajectory::new(trajectory.to_vec()), &AteOptions::default())
                .ok()
                .map(|r| 100.0 * r.stats.rmse);
        }
        let (t0, n0) = self.after_first.unwrap_or((self.started, 0));
        let rate = if done > n0 { (done - n0) as f64 / (now - t0).as_secs_f64().max(1e-9) } else { 0.0 };
        let ate = self.ate_cm.map(|a| format!(", ATE {a:.2} cm")).unwrap_or_default();
        // Total 0: frames as they come (`--follow`), no end to estimate.
        let of = match self.total {
            0 => " (following)".to_string(),
            n => {
                let eta = if rate > 0.0 { n.saturating_sub(done) as f64 / rate } else { f64::NAN };
                format!("/{n} | ETA {}", clock(eta))
            }
        };
        let line = format!(
            "frame {done}{of} | {rate:.2} frames/s | last: track {:.0} ms, map {:.0} ms{}{ate}",
            report.tracking.ms,
            report.mapping.ms,
            if report.keyframe { " (keyframe)" } else { "" },
        );
        let mut err = std::io::stderr();
        if self.tty {
            let _ = write!(err, "\r\x1b[2K{line}");
        } else {
            let _ = writeln!(err, "{line}");
        }
        let _ = err.flush();
    }

    /// Prints `line` on a line of its own (over the live line on a terminal, which the next
    /// update redraws).
    pub fn say(&self, line: &str) {
        let start = if self.tty { "\r\x1b[2K" } else { "" };
        eprintln!("{start}{line}");
    }

    /// Ends the live line.
    pub fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// `s` seconds as `m:ss` (or `h:mm:ss`).
fn clock(s: f64) -> String {
    if !s.is_finite() {
        return "--".into();
    }
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
    } else {
        format!("{}:{:02}", s / 60, s % 60)
    }
}
