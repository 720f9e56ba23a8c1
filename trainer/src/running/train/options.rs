//! What a training run is asked for and what it reports: progress display,
//! options, outcome, summary, and the metrics line of every evaluation.

use crate::running::checkpoint::TrainState;
use crate::running::rollout::EvalResult;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::Arc;

/// How progress is shown on stderr.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Progress {
    /// A bar on a terminal, plain lines otherwise.
    Auto,
    /// Plain log lines (one per evaluation and every 30 s).
    Lines,
    /// Nothing.
    Quiet,
}

/// Knobs of a training session that are not part of the run's config.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Progress display.
    pub progress: Progress,
    /// Set (e.g. by Ctrl-C) to stop after the current step with a checkpoint.
    pub stop: Arc<AtomicBool>,
    /// Stop like a Ctrl-C after this many vector steps of this session (tests, benchmarks).
    pub stop_after: Option<u64>,
    /// Incremented once per vector step (an experiment's overall progress over many runs).
    pub steps_done: Option<Arc<AtomicU64>>,
    /// A fresh run may start in a folder that holds other files (`--force`): the
    /// run's own artefacts there are removed first, other files are left alone.
    pub force: bool,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            progress: Progress::Auto,
            stop: Arc::new(AtomicBool::new(false)),
            stop_after: None,
            steps_done: None,
            force: false,
        }
    }
}

/// How a session ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The run is complete; `model.sfc` is written.
    Finished,
    /// Stopped on request; the checkpoint is written, `--resume` continues.
    Stopped,
}

/// What a session did.
#[derive(Clone, Debug)]
pub struct Summary {
    /// Finished or stopped.
    pub outcome: Outcome,
    /// Counters at the end.
    pub state: TrainState,
    /// The last evaluation.
    pub last_eval: Option<EvalResult>,
    /// The run folder.
    pub run: PathBuf,
}

/// One line of `metrics.jsonl`: written after every evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Vector steps taken.
    pub step: u64,
    /// Robot-steps taken (`step * robots`).
    pub robot_steps: u64,
    /// Episodes of 500 steps completed (`step / 500`).
    pub episode: f64,
    /// Learner updates done.
    pub updates: u64,
    /// Seconds of training so far (all sessions).
    pub wall_s: f64,
    /// Mean return (training task) of the training episodes that ended since the last line.
    pub train_return: Option<f32>,
    /// How many training episodes ended since the last line.
    pub train_episodes: usize,
    /// Mean over the evaluation robots of their return on the evaluation task (deterministic).
    pub eval_return: f32,
    /// Standard deviation of that return over robots.
    pub eval_return_std: f32,
    /// Fraction of evaluation robots that failed (strayed too far) at least once.
    pub eval_failure_rate: f32,
    /// Mean return on each task of the config's `also_eval` (same robots, deterministic).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub eval_also: BTreeMap<String, f32>,
    /// Mean SF (Q) loss since the last line.
    pub loss_sf: Option<f32>,
    /// Mean policy loss since the last line.
    pub loss_policy: Option<f32>,
    /// Mean temperature loss since the last line.
    pub loss_alpha: Option<f32>,
    /// Mean temperature over heads (last update).
    pub alpha: Option<f32>,
    /// Mean policy entropy estimate (last update).
    pub entropy: Option<f32>,
    /// Robot-steps per second since the last line (whole loop, evaluation excluded).
    pub robot_steps_per_s: f64,
    /// Learner updates per second since the last line (whole loop, evaluation excluded).
    pub updates_per_s: f64,
    /// Seconds since the last line spent composing actions (incl. weight sync).
    pub time_act_s: f64,
    /// Seconds since the last line spent stepping robots and storing transitions.
    pub time_env_s: f64,
    /// Seconds since the last line spent in learner updates (incl. sampling).
    pub time_learn_s: f64,
    /// Seconds this evaluation took.
    pub time_eval_s: f64,
}
