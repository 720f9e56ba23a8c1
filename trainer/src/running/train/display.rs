//! Running sums between two metrics lines, and the progress display on stderr.

use super::Progress;
use crate::learning::learner::UpdateStats;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

/// Running sums between two metrics lines.
#[derive(Default)]
pub(super) struct Window {
    pub(super) returns: Vec<f32>,
    pub(super) loss_sf: f64,
    pub(super) loss_policy: f64,
    pub(super) loss_alpha: f64,
    pub(super) updates: u64,
    pub(super) last: Option<UpdateStats>,
    pub(super) steps: u64,
    pub(super) robot_steps: u64,
    pub(super) act: Duration,
    pub(super) env: Duration,
    pub(super) learn: Duration,
    pub(super) started: Option<Instant>,
}

impl Window {
    pub(super) fn add(&mut self, s: &UpdateStats) {
        self.loss_sf += f64::from(s.loss_sf);
        self.loss_policy += f64::from(s.loss_policy);
        self.loss_alpha += f64::from(s.loss_alpha);
        self.updates += 1;
        self.last = Some(*s);
    }
    pub(super) fn mean(&self, x: f64) -> Option<f32> {
        (self.updates > 0).then(|| (x / self.updates as f64) as f32)
    }
}

/// The run's display: a bar on a terminal, log lines otherwise.
pub(super) struct Display {
    pub(super) bar: Option<ProgressBar>,
    pub(super) lines: bool,
    pub(super) last_line: Instant,
}

impl Display {
    pub(super) fn new(p: Progress, total: u64, done: u64) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (p == Progress::Auto && terminal).then(|| {
            // No `{eta}`: indicatif's extrapolates from the warm-up steps; the
            // message carries [`Pace`]'s.
            let style = ProgressStyle::with_template("{elapsed_precise} [{bar:16}] ep {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> ");
            let b =
                ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(4))
                    .with_style(style);
            b.set_position(done);
            b
        });
        Self {
            bar,
            lines: p == Progress::Lines || (p == Progress::Auto && !terminal),
            last_line: Instant::now(),
        }
    }

    pub(super) fn update(&mut self, step: u64, msg: String) {
        if let Some(b) = &self.bar {
            b.set_position(step);
            b.set_message(msg);
        } else if self.lines && self.last_line.elapsed() > Duration::from_secs(30) {
            crate::errln!("ep {msg}");
            self.last_line = Instant::now();
        }
    }

    pub(super) fn line(&mut self, text: &str) {
        if let Some(b) = &self.bar {
            b.println(text);
        } else if self.lines {
            crate::errln!("{text}");
            self.last_line = Instant::now();
        }
    }

    pub(super) fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}
