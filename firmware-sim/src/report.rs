//! The run report: built from a [`FlightLog`], printed as text or as one JSON
//! object (`--json`; schema in `docs/firmware-sim.md`).

use std::fmt::Write as _;

use serde::Serialize;
use sfcomp_core::env::StepOutcome;
use sfcomp_core::returns::{return_scale, ScaleText, ScoredTask};
use sfcomp_core::task::{EnvId, FeatureSet};

use crate::schedule::SegmentInfo;
use crate::sim::{deadline_misses, FlightLog, TimingStats};

/// Value of the report's `schema` field.
pub const SCHEMA: &str = "sfcomp-firmware-sim/report/v1";

/// The blob that flew.
#[derive(Clone, Debug, Serialize)]
pub struct ModelSummary {
    /// File it was read from (or `embedded`).
    pub path: String,
    /// Size in bytes.
    pub bytes: usize,
    /// Stored CRC-32, hex.
    pub crc32: String,
    /// `composition` or `sac`.
    pub kind: String,
    /// Robot.
    pub env: String,
    /// Feature set.
    pub features: String,
    /// S.
    pub obs_dim: usize,
    /// A.
    pub action_dim: usize,
    /// d.
    pub feature_dim: usize,
    /// Primitives (policy heads).
    pub n_heads: usize,
}

impl ModelSummary {
    /// `composition pointmass2d/regular (S=7 A=2 d=6 heads=6)`: what the blob
    /// is, in `info`'s first line and the report's model line alike.
    pub fn shape_text(&self) -> String {
        format!(
            "{} {}/{} (S={} A={} d={} heads={})",
            self.kind,
            self.env,
            self.features,
            self.obs_dim,
            self.action_dim,
            self.feature_dim,
            self.n_heads
        )
    }
}

/// The settings of the run.
#[derive(Clone, Debug, Serialize)]
pub struct RunConfig {
    /// Composition rule name, or `sac` for a SAC blob (its own policy; the task only scores it).
    pub policy: String,
    /// `exploit` or `explore`.
    pub mode: String,
    /// Reference-compatible gating.
    pub reference_compat: bool,
    /// The `--task` text.
    pub task: String,
    /// The `--schedule` file, if any.
    pub schedule: Option<String>,
    /// Episodes flown.
    pub episodes: u32,
    /// Seed.
    pub seed: u64,
    /// Control rate (Hz).
    pub rate_hz: u32,
    /// Plant rate (Hz).
    pub plant_hz: u32,
    /// Plant steps per control tick.
    pub hold_steps: u32,
    /// Compute budget per tick (us).
    pub budget_us: f64,
    /// The faults, as canonical specs.
    pub faults: Vec<String>,
}

/// Return of one episode within one plan segment.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeSegment {
    /// Segment index.
    pub index: usize,
    /// Return within the segment.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Plant steps within the segment.
    pub steps: u32,
}

/// One episode.
#[derive(Clone, Debug, Serialize)]
pub struct EpisodeReport {
    /// Index.
    pub index: u32,
    /// Return under the task (sum of `phi(s') . w` over plant steps).
    #[serde(rename = "return")]
    pub ret: f64,
    /// Fraction of plant steps ending within 1 m of the goal.
    pub success_fraction: f64,
    /// Goal distance at the end (m).
    pub final_distance: f64,
    /// Plant steps flown.
    pub steps: u32,
    /// Control ticks flown.
    pub ticks: u32,
    /// `timeout` (500 steps) or `failure`.
    pub outcome: String,
    /// Safe actions commanded.
    pub safe_actions: u64,
    /// Return per plan segment.
    pub segments: Vec<EpisodeSegment>,
}

/// Across episodes.
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    /// Episodes.
    pub episodes: usize,
    /// Mean return.
    pub mean_return: f64,
    /// Standard deviation of the return (population).
    pub std_return: f64,
    /// Lowest return.
    pub min_return: f64,
    /// Highest return.
    pub max_return: f64,
    /// Mean success fraction.
    pub mean_success_fraction: f64,
    /// Mean final distance (m).
    pub mean_final_distance: f64,
    /// Episodes that ended in failure.
    pub failures: usize,
}

/// One plan segment across episodes.
#[derive(Clone, Debug, Serialize)]
pub struct SegmentReport {
    /// Index.
    pub index: usize,
    /// Start (s after episode start).
    pub start_s: f64,
    /// First control tick.
    pub start_tick: u32,
    /// The task as given.
    pub task: String,
    /// The weights it resolved to.
    pub weights: String,
    /// Mean return within the segment over the episodes that reached it;
    /// `None` (JSON `null`) when no episode reached it: a mean of nothing is
    /// no number, and 0.0 would read as a measured return.
    pub mean_return: Option<f64>,
    /// Episodes that reached it.
    pub episodes_reached: usize,
}

/// The control loop.
#[derive(Clone, Debug, Serialize)]
pub struct LoopReport {
    /// Ticks run.
    pub ticks: usize,
    /// Compute time per tick (us): sense check, task selection, composition.
    pub step_us: TimingStats,
    /// Budget per tick (us).
    pub budget_us: f64,
    /// Control period (us).
    pub period_us: f64,
    /// Ticks over budget.
    pub deadline_misses: u64,
}

/// Fault counts: injected (by kind) and the on-board reactions.
#[derive(Clone, Debug, Serialize)]
pub struct FaultReport {
    /// Ticks with NaN injected.
    #[serde(rename = "sensor-nan")]
    pub sensor_nan: u64,
    /// Stale ticks.
    #[serde(rename = "sensor-dropout")]
    pub sensor_dropout: u64,
    /// Frozen ticks.
    #[serde(rename = "sensor-stuck")]
    pub sensor_stuck: u64,
    /// Noisy ticks.
    pub noise: u64,
    /// Clipped commands.
    pub saturate: u64,
    /// Ticks the firmware found a non-finite reading.
    pub nonfinite_readings: u64,
    /// Ticks the composition refused.
    pub compose_errors: u64,
    /// Safe actions commanded.
    pub safe_actions: u64,
}

/// The whole report.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// [`SCHEMA`].
    pub schema: &'static str,
    /// The blob.
    pub model: ModelSummary,
    /// The settings.
    pub config: RunConfig,
    /// Per episode.
    pub episodes: Vec<EpisodeReport>,
    /// Across episodes.
    pub summary: Summary,
    /// Per plan segment.
    pub segments: Vec<SegmentReport>,
    /// Loop timing.
    #[serde(rename = "loop")]
    pub loop_: LoopReport,
    /// Fault counts.
    pub faults: FaultReport,
}

/// `1 episode`, `2 episodes`: `n` and the noun in the number it needs.
fn count(n: impl Into<u64>, one: &str, many: &str) -> String {
    let n = n.into();
    format!("{n} {}", if n == 1 { one } else { many })
}

/// The scale of this report's returns (docs/robots.md), from the blob's robot
/// and feature set and the `--task` (none for `w=...` or a schedule).
fn scale_text(m: &ModelSummary, c: &RunConfig) -> String {
    let scale = match (
        EnvId::from_name(&m.env),
        FeatureSet::from_name(&m.features),
        ScoredTask::from_name(&c.task),
    ) {
        (Some(env), Some(features), Some(task)) if c.schedule.is_none() => {
            return_scale(env, features, task)
        }
        _ => None,
    };
    ScaleText(scale, false).to_string()
}

fn outcome_name(o: StepOutcome) -> &'static str {
    match o {
        StepOutcome::Running => "running",
        StepOutcome::Timeout => "timeout",
        StepOutcome::Failure => "failure",
    }
}

impl Report {
    /// Builds the report of a flight.
    pub fn build(
        model: ModelSummary,
        config: RunConfig,
        segments: &[SegmentInfo],
        log: &FlightLog,
    ) -> Self {
        let episodes: Vec<EpisodeReport> = log
            .episodes
            .iter()
            .map(|e| EpisodeReport {
                index: e.index,
                ret: e.ret,
                success_fraction: e.success_fraction(),
                final_distance: f64::from(e.final_distance),
                steps: e.steps,
                ticks: e.ticks,
                outcome: outcome_name(e.outcome).into(),
                safe_actions: e.safe_actions,
                segments: e
                    .segment_returns
                    .iter()
                    .zip(&e.segment_steps)
                    .enumerate()
                    .map(|(index, (&ret, &steps))| EpisodeSegment { index, ret, steps })
                    .collect(),
            })
            .collect();
        let n = episodes.len().max(1) as f64;
        let rets: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
        let mean = rets.iter().sum::<f64>() / n;
        let var = rets.iter().map(|r| (r - mean) * (r - mean)).sum::<f64>() / n;
        let summary = Summary {
            episodes: episodes.len(),
            mean_return: mean,
            std_return: var.sqrt(),
            min_return: rets.iter().copied().fold(f64::INFINITY, f64::min).min(mean),
            max_return: rets
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
                .max(mean),
            mean_success_fraction: episodes.iter().map(|e| e.success_fraction).sum::<f64>() / n,
            mean_final_distance: episodes.iter().map(|e| e.final_distance).sum::<f64>() / n,
            failures: episodes.iter().filter(|e| e.outcome == "failure").count(),
        };
        let segments = segments
            .iter()
            .enumerate()
            .map(|(index, s)| {
                let reached: Vec<f64> = log
                    .episodes
                    .iter()
                    .filter(|e| e.segment_steps.get(index).is_some_and(|&n| n > 0))
                    .map(|e| e.segment_returns[index])
                    .collect();
                SegmentReport {
                    index,
                    start_s: s.start_s,
                    start_tick: s.start_tick,
                    task: s.label.clone(),
                    weights: s.description.clone(),
                    mean_return: (!reached.is_empty())
                        .then(|| reached.iter().sum::<f64>() / reached.len() as f64),
                    episodes_reached: reached.len(),
                }
            })
            .collect();
        let period_us = 1e6 / f64::from(config.rate_hz.max(1));
        let loop_ = LoopReport {
            ticks: log.tick_ns.len(),
            step_us: TimingStats::of_ns(&log.tick_ns),
            budget_us: config.budget_us,
            period_us,
            deadline_misses: deadline_misses(&log.tick_ns, config.budget_us),
        };
        let f = &log.faults;
        let faults = FaultReport {
            sensor_nan: f.sensor_nan,
            sensor_dropout: f.sensor_dropout,
            sensor_stuck: f.sensor_stuck,
            noise: f.noise,
            saturate: f.saturate,
            nonfinite_readings: log.onboard.nonfinite_readings,
            compose_errors: log.onboard.compose_errors,
            safe_actions: log.onboard.safe_actions,
        };
        Self {
            schema: SCHEMA,
            model,
            config,
            episodes,
            summary,
            segments,
            loop_,
            faults,
        }
    }

    /// The report as one JSON object.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// The human-readable report.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let m = &self.model;
        let c = &self.config;
        let _ = writeln!(
            s,
            "model    {}: {}, {} bytes, crc32 {}",
            m.path,
            m.shape_text(),
            m.bytes,
            m.crc32
        );
        let _ = writeln!(
            s,
            "policy   {} ({}{}); task {}{}",
            c.policy,
            c.mode,
            if c.reference_compat {
                ", reference-compatible"
            } else {
                ""
            },
            c.task,
            c.schedule
                .as_ref()
                .map(|p| format!(", schedule {p}"))
                .unwrap_or_default()
        );
        let _ = writeln!(
            s,
            "loop     {} Hz control ({} of 1/{} s per tick), seed {}, budget {:.1} us{}",
            c.rate_hz,
            count(c.hold_steps, "plant step", "plant steps"),
            c.plant_hz,
            c.seed,
            c.budget_us,
            if c.faults.is_empty() {
                String::new()
            } else {
                format!(", faults {}", c.faults.join(" "))
            }
        );
        let _ = writeln!(
            s,
            "returns  one robot, {} of up to 500 plant steps from seed {}; an episode ends",
            count(c.episodes, "episode", "episodes"),
            c.seed
        );
        let _ = writeln!(
            s,
            "         at its first failure: no respawn, unlike sfcomp eval (docs/robots.md)"
        );
        let _ = writeln!(s, "scale    {}", scale_text(m, c));
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "{:>7}  {:>11}  {:>8}  {:>10}  {:>5}  {:>8}  {:>5}",
            "episode", "return", "success", "final dist", "steps", "outcome", "safe"
        );
        for e in &self.episodes {
            let _ = writeln!(
                s,
                "{:>7}  {:>11.2}  {:>8.3}  {:>8.2} m  {:>5}  {:>8}  {:>5}",
                e.index,
                e.ret,
                e.success_fraction,
                e.final_distance,
                e.steps,
                e.outcome,
                e.safe_actions
            );
        }
        let u = &self.summary;
        let _ = writeln!(
            s,
            "{:>7}  {:>11.2}  {:>8.3}  {:>8.2} m  (return std {:.2}, {})",
            "mean",
            u.mean_return,
            u.mean_success_fraction,
            u.mean_final_distance,
            u.std_return,
            count(u.failures as u64, "failure", "failures")
        );
        if self.segments.len() > 1 {
            let _ = writeln!(s);
            let _ = writeln!(
                s,
                "segments (return per schedule segment, mean over the episodes that reached it)"
            );
            for g in &self.segments {
                let mean = g
                    .mean_return
                    .map_or_else(|| "-".to_string(), |m| format!("{m:.2}"));
                let _ = writeln!(
                    s,
                    "  {:>2}  from {:>6.3} s (tick {:>3})  {:<12}  mean return {:>10}  ({})  {}",
                    g.index,
                    g.start_s,
                    g.start_tick,
                    g.task,
                    mean,
                    count(g.episodes_reached as u64, "episode", "episodes"),
                    g.weights
                );
            }
        }
        let l = &self.loop_;
        let t = &l.step_us;
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "timing   {} ticks, compute per tick: min {:.1} / median {:.1} / p99 {:.1} / max {:.1} us (mean {:.1}); period {:.1} us",
            l.ticks, t.min, t.median, t.p99, t.max, t.mean, l.period_us
        );
        let _ = writeln!(
            s,
            "deadline {} against a budget of {:.1} us",
            count(l.deadline_misses, "miss", "misses"),
            l.budget_us
        );
        let f = &self.faults;
        let _ = writeln!(
            s,
            "faults   sensor-nan {}, sensor-dropout {}, sensor-stuck {}, noise {}, saturate {}; on board: {}, {}, {}",
            f.sensor_nan, f.sensor_dropout, f.sensor_stuck, f.noise, f.saturate,
            count(f.nonfinite_readings, "non-finite reading", "non-finite readings"),
            count(f.compose_errors, "composition error", "composition errors"),
            count(f.safe_actions, "safe action", "safe actions")
        );
        s
    }
}
