//! The training loop (`sfcomp train`), readable top to bottom as the algorithm:
//!
//! ```text
//! for every vector step:
//!     act     uniform actions during warm-up, else the composite (explore) of the current
//!             networks, composed per robot by the core (its Composer), under the training task
//!     step    N robots; store (s, a, phi(s'), s', terminal) with s' the TRUE final observation
//!             of robots whose episode ended, and timeouts not terminal
//!     reset   the composer state of robots that start a new episode
//!     learn   `updates_per_step` updates on mini-batches (once warm-up is over)
//!     every `eval_every` episodes: evaluate the deterministic composite on freshly reset
//!             robots (own seed) on the evaluation task, log a metrics line, checkpoint
//! finally: model.sfc, the core's blob
//! ```
//!
//! Run folder (`--out`): `config.toml` (the resolved config), `metrics.jsonl`
//! (one JSON object per evaluation, see [`Metrics`]), `checkpoint/` (see
//! [`crate::running::checkpoint`]), `best.sfc` (the networks of the best evaluation so
//! far), `model.sfc` (the final networks) at the end. A stop request (Ctrl-C)
//! writes a checkpoint before returning; [`train`] with `resume` continues from it.

use crate::config::{Agent, Config};
use crate::learning::adam::AdamParams;
use crate::learning::learner::{BatchRef, Learner, LearnerConfig, UpdateStats};
use crate::model_io::export::{export_blob, model_meta};
use crate::running::buffer::{Batch, ReplayBuffer};
use crate::running::checkpoint::{self, TrainState};
use crate::running::progress::{count, eval_line, eval_over, eval_scale, Pace};
use crate::running::rollout::{evaluate, make_actor, Actor, EvalResult, EvalSetup, Policy};
use crate::running::vecenv::AnyVecEnv;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::{Deserialize, Serialize};
use sfcomp_core::blob::writer::BlobMeta;
use sfcomp_core::blob::ModelKind;
use sfcomp_core::compose::{ComposeConfig, Mode};
use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{Task, Weights};
use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;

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

/// Why training failed.
#[derive(Debug, Error)]
pub enum TrainError {
    /// Configuration.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// File system: a file the run writes (its folder, lock, metrics).
    #[error("{}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// A file of the run folder that the command reads (metrics, best.sfc) could not be read.
    #[error("{}: {}", .0.display(), .1)]
    Read(PathBuf, #[source] std::io::Error),
    /// A new run asked for in a folder that already holds one.
    #[error("{} already holds a run; use --resume to continue it or another --out", .0.display())]
    RunExists(PathBuf),
    /// A new run asked for in a folder that holds files (of another run or not).
    #[error("{} is not empty (it holds {}); a new run needs an empty or new folder: choose another --out, --resume a run, or --force to start over there", .dir.display(), .file.display())]
    NotEmpty {
        /// The run folder.
        dir: PathBuf,
        /// One of its files.
        file: PathBuf,
    },
    /// Another process trains in the folder.
    #[error("{} is in use by another sfcomp process{}; one process per run folder", .dir.display(), .pid.map(|p| format!(" (pid {p})")).unwrap_or_default())]
    Locked {
        /// The run folder.
        dir: PathBuf,
        /// The holder's pid, as it wrote it into the lock file.
        pid: Option<u32>,
    },
    /// A config that disagrees with the checkpoint's in fields that cannot change on resume.
    #[error("{} disagrees with the checkpoint's config in {}: {}; only {} may change on resume", .what, if .fields.len() == 1 { "field" } else { "fields" }, .fields.join(", "), CHANGEABLE_ON_RESUME.join(", "))]
    ConfigMismatch {
        /// What disagrees: `<run>/config.toml` or `the command line`.
        what: String,
        /// `field: value here, value in the checkpoint`.
        fields: Vec<String>,
    },
    /// Buffers that would not fit in memory.
    #[error("the run would need about {} of memory ({detail}) but only {} is available (MemAvailable); lower buffer_size, robots, eval_robots or batch_size", bytes(*.need), bytes(*.available))]
    TooMuchMemory {
        /// Estimated bytes.
        need: u64,
        /// Bytes available.
        available: u64,
        /// The estimate's parts.
        detail: String,
    },
    /// `export --best` of a best.sfc that is not this run's.
    #[error("{}: {reason}", .path.display())]
    NotThisRunsBest {
        /// The file.
        path: PathBuf,
        /// What does not match.
        reason: String,
    },
    /// `export --best` of a best.sfc that the blob loader refuses (damaged or no blob).
    #[error("{}: {}", .0.display(), .1)]
    BestRefused(PathBuf, #[source] sfcomp_core::blob::BlobError),
    /// A run folder without the checkpoint the command needs.
    #[error("{} holds no checkpoint", .0.display())]
    NoCheckpoint(PathBuf),
    /// The worker thread pool could not be built.
    #[error("cannot start {threads} worker threads: {source}")]
    Threads {
        /// Threads asked for.
        threads: usize,
        /// rayon's reason.
        source: rayon::ThreadPoolBuildError,
    },
    /// A task that does not fit the env and feature set, or a reward that could not be computed.
    #[error(transparent)]
    Task(#[from] sfcomp_core::task::TaskError),
    /// A metrics line could not be encoded.
    #[error("metrics: {0}")]
    Metrics(#[from] serde_json::Error),
    /// Networks or learner.
    #[error("learner: {0}")]
    Candle(#[from] candle_core::Error),
    /// Export to the blob.
    #[error(transparent)]
    Export(#[from] crate::model_io::export::ExportError),
    /// Rollout or evaluation.
    #[error(transparent)]
    Rollout(#[from] crate::running::rollout::RolloutError),
    /// Replay buffer.
    #[error(transparent)]
    Buffer(#[from] crate::running::buffer::BufferError),
    /// Checkpoint.
    #[error(transparent)]
    Checkpoint(#[from] checkpoint::CheckpointError),
    /// The learner diverged (non-finite loss).
    #[error("training diverged: non-finite loss at step {step} (sf {loss_sf}, policy {loss_policy}); try smaller learning rates")]
    Diverged {
        /// Vector step of the update.
        step: u64,
        /// Its SF (Q) loss.
        loss_sf: f32,
        /// Its policy loss.
        loss_policy: f32,
    },
}

impl From<crate::running::vecenv::VecEnvError> for TrainError {
    fn from(e: crate::running::vecenv::VecEnvError) -> Self {
        TrainError::Rollout(e.into())
    }
}

/// Makes candle run each matrix product on the calling thread (unless the user
/// set `RAYON_NUM_THREADS`): the learner already runs its chunks in parallel,
/// and candle otherwise re-reads the CPU topology (`/proc/cpuinfo`) before
/// every product to size its split (the gain is in docs/benchmarks.md, "Trainer
/// figures formerly in code comments"). Call it before starting threads (it sets
/// an environment variable).
pub fn prefer_sequential_matmul() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
}

/// The blob kind of an agent.
pub fn model_kind(agent: Agent) -> ModelKind {
    if agent == Agent::Sac {
        ModelKind::Sac
    } else {
        ModelKind::Composition
    }
}

/// The learner's sizes and hyper-parameters for `cfg`.
pub fn learner_config(cfg: &Config) -> LearnerConfig {
    let env = cfg.env;
    let d = cfg.feature_dim();
    // SAC learns one Q: one head, one "feature", the reward phi . w.
    let (heads, features) = if cfg.agent == Agent::Sac {
        (1, 1)
    } else {
        (d, d)
    };
    let adam = |lr| AdamParams {
        lr,
        beta1: cfg.adam_beta1,
        beta2: cfg.adam_beta2,
        eps: cfg.adam_eps,
    };
    LearnerConfig {
        obs_dim: env.obs_dim(),
        act_dim: env.action_dim(),
        heads,
        features,
        gamma: cfg.gamma as f32,
        tau: cfg.tau as f32,
        sf_adam: adam(cfg.lr_sf),
        policy_adam: adam(cfg.lr_policy),
        alpha_adam: adam(cfg.lr_alpha),
        init_log_alpha: cfg.init_log_alpha as f32,
        target_entropy: cfg.target_entropy() as f32,
        target_action: cfg.target_action(),
        target_entropy_bonus: cfg.target_entropy_bonus,
        dropout: cfg.dropout as f32,
        seed: cfg.seed,
    }
}

/// The blob header of `cfg`'s model: the core's presets, with the run's own
/// training and evaluation tasks.
///
/// # Errors
/// [`TrainError::Export`] where the env has no such feature set.
pub fn blob_meta(cfg: &Config) -> Result<BlobMeta, TrainError> {
    let (env, features) = (cfg.env, cfg.features);
    let mut meta = model_meta(model_kind(cfg.agent), env, features)?;
    let task = |t: crate::config::TaskName| t.task(env, features).map_err(TrainError::from);
    if let Task::Fixed(w) = task(cfg.train_task)? {
        meta.train = w.as_slice().to_vec();
    }
    match task(cfg.eval_task)? {
        Task::Fixed(w) => {
            meta.eval_nav = w.as_slice().to_vec();
            meta.eval_hov = w.as_slice().to_vec();
        }
        Task::Mixture(m) => {
            meta.eval_nav = m.nav().as_slice().to_vec();
            meta.eval_hov = m.hov().as_slice().to_vec();
        }
    }
    Ok(meta)
}

/// The evaluation setup of `cfg`.
///
/// # Errors
/// Where the env has no such feature set.
pub fn eval_setup(cfg: &Config) -> Result<EvalSetup, TrainError> {
    let (env, features) = (cfg.env, cfg.features);
    Ok(EvalSetup {
        env,
        features,
        task: cfg.eval_task.task(env, features)?,
        robots: cfg.eval_robots,
        seed: cfg.eval_seed,
        steps: EPISODE_STEPS as usize,
    })
}

/// The actor policy of an agent.
pub fn actor_policy(agent: Agent) -> Policy {
    agent.rule().map_or(Policy::Sac, Policy::Compose)
}

/// Evaluates `blob` (a model of `cfg`) with the deterministic composite.
///
/// # Errors
/// [`TrainError`] from the actor or the robots.
pub fn evaluate_blob(
    cfg: &Config,
    setup: &EvalSetup,
    blob: Vec<u8>,
    policy: Policy,
) -> Result<EvalResult, TrainError> {
    let compose = ComposeConfig {
        reference_compat: cfg.reference_compat,
    };
    let mut actor = make_actor(
        policy,
        setup.env,
        setup.features,
        setup.robots,
        setup.seed,
        compose,
    )?;
    actor.load(blob)?;
    Ok(evaluate(actor.as_mut(), setup, Mode::Exploit)?)
}

fn io(p: &Path) -> impl Fn(std::io::Error) -> TrainError + '_ {
    move |e| TrainError::Io(p.to_path_buf(), e)
}

/// Config fields that may differ from the checkpoint's on `--resume` (set in
/// config.toml or on the command line): the run's length, how often it is
/// evaluated, what else is evaluated, threads, and whether the buffer is saved.
/// Every other field shapes the networks, the buffer or the learning and is fixed.
pub const CHANGEABLE_ON_RESUME: &[&str] = &[
    "episodes",
    "eval_every",
    "also_eval",
    "threads",
    "save_buffer",
];

/// The fields, other than [`CHANGEABLE_ON_RESUME`], in which `now` differs from
/// `ck` (the checkpoint's), as `field: now, ck`.
pub fn fixed_diff(ck: &Config, now: &Config) -> Vec<String> {
    let effective = |c: &Config| Config {
        target_action: Some(c.target_action()),
        ..c.clone()
    };
    let (Ok(a), Ok(b)) = (
        toml::Table::try_from(effective(ck)),
        toml::Table::try_from(effective(now)),
    ) else {
        return vec!["config".into()];
    };
    let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| !CHANGEABLE_ON_RESUME.contains(&k.as_str()) && a.get(*k) != b.get(*k))
        .map(|k| {
            let v = |t: &toml::Table| t.get(k).map_or("-".into(), ToString::to_string);
            format!("{k} = {} (checkpoint: {})", v(&b), v(&a))
        })
        .collect()
}

/// The lock file of a run folder (holds the pid of the process training there).
pub const LOCK_FILE: &str = ".sfcomp.lock";

/// An advisory lock on a run folder, held while a process trains there
/// (released by the OS when the process ends, however it ends).
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
}

impl RunLock {
    /// Takes the lock of `run` (creating the folder), or says who holds it.
    ///
    /// # Errors
    /// [`TrainError::Locked`] with the holder's pid, or [`TrainError::Io`].
    pub fn acquire(run: &Path) -> Result<Self, TrainError> {
        use std::io::{Read, Seek};
        std::fs::create_dir_all(run).map_err(io(run))?;
        let path = run.join(LOCK_FILE);
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io(&path))?;
        match f.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut s = String::new();
                let _ = f.read_to_string(&mut s);
                return Err(TrainError::Locked {
                    dir: run.to_path_buf(),
                    pid: s.trim().parse().ok(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(&path)(e)),
        }
        f.set_len(0).map_err(io(&path))?;
        f.rewind().map_err(io(&path))?;
        writeln!(f, "{}", std::process::id()).map_err(io(&path))?;
        Ok(Self { _file: f })
    }
}

/// The first file of `run` other than the lock file, if any.
fn some_file(run: &Path) -> Result<Option<PathBuf>, TrainError> {
    match std::fs::read_dir(run) {
        Ok(entries) => {
            for e in entries {
                let e = e.map_err(io(run))?;
                if e.file_name() != LOCK_FILE {
                    return Ok(Some(e.path()));
                }
            }
            Ok(None)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(io(run)(e)),
    }
}

/// Bytes for people: `1.5 GiB`.
pub fn bytes(n: u64) -> String {
    let units = ["bytes", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"];
    let mut x = n as f64;
    let mut u = 0;
    while x >= 1024.0 && u + 1 < units.len() {
        x /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{n} bytes")
    } else {
        format!("{x:.1} {} ({n} bytes)", units[u])
    }
}

/// The memory a run's buffers take, estimated before anything is allocated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The replay buffer: `buffer_size` transitions.
    pub buffer: u64,
    /// The training robots' state, observations, actions and composers.
    pub robots: u64,
    /// The evaluation robots'.
    pub eval_robots: u64,
    /// One mini-batch and the learner's activations on it.
    pub batch: u64,
}

impl MemoryEstimate {
    /// All of it.
    pub fn total(&self) -> u64 {
        self.buffer
            .saturating_add(self.robots)
            .saturating_add(self.eval_robots)
            .saturating_add(self.batch)
    }
}

/// Estimates the memory of `cfg`'s buffers (an over- rather than an under-estimate).
pub fn memory_estimate(cfg: &Config) -> MemoryEstimate {
    let env = cfg.env;
    let (s, a, d) = (env.obs_dim(), env.action_dim(), cfg.feature_dim());
    let row = (2 * s + a + d + 1) as u64 * 4;
    // Per robot: simulator state, obs / next obs / phi / actions / weights, composer.
    let per_robot = 4096 + 4 * row;
    let heads = if cfg.agent == Agent::Sac { 1 } else { d } as u64;
    // Per batch row: the sampled transition, and forward + backward activations of
    // both SF nets, their targets and the policy.
    let hidden = (sfcomp_core::nets::SF_HIDDEN + sfcomp_core::nets::POLICY_HIDDEN) as u64;
    let per_batch_row = row + heads * hidden * 4 * 16;
    let m = |n: usize, per: u64| (n as u64).saturating_mul(per);
    MemoryEstimate {
        buffer: m(cfg.buffer_size, row),
        robots: m(cfg.robots, per_robot),
        eval_robots: m(cfg.eval_robots, per_robot),
        batch: m(cfg.batch_size, per_batch_row),
    }
}

/// `MemAvailable` of /proc/meminfo in bytes (Linux; `None` elsewhere).
pub fn mem_available() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}

/// Refuses `cfg` if its estimated memory exceeds `available` bytes.
///
/// # Errors
/// [`TrainError::TooMuchMemory`] with the estimate.
pub fn check_memory(cfg: &Config, available: Option<u64>) -> Result<MemoryEstimate, TrainError> {
    let e = memory_estimate(cfg);
    if let Some(available) = available {
        if e.total() > available {
            return Err(TrainError::TooMuchMemory {
                need: e.total(),
                available,
                detail: format!(
                    "buffer_size {}: {}, robots {}: {}, eval_robots {}: {}, batch_size {}: {}",
                    cfg.buffer_size,
                    bytes(e.buffer),
                    cfg.robots,
                    bytes(e.robots),
                    cfg.eval_robots,
                    bytes(e.eval_robots),
                    cfg.batch_size,
                    bytes(e.batch)
                ),
            });
        }
    }
    Ok(e)
}

/// The worker threads of `cfg` on a machine with `cores`: 0 means one per core,
/// more than the cores is clamped to them (with a warning on stderr).
pub fn worker_threads(cfg: &Config, cores: usize) -> usize {
    if cfg.threads == 0 {
        cores
    } else if cfg.threads > cores {
        eprintln!(
            "warning: threads = {} but this machine has {cores} cores; using {cores}",
            cfg.threads
        );
        cores
    } else {
        cfg.threads
    }
}

/// Keeps the metrics lines up to `step` (a resumed run rewinds to its checkpoint).
fn truncate_metrics(path: &Path, step: u64) -> Result<(), TrainError> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(());
    };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| serde_json::from_str::<Metrics>(l).is_ok_and(|m| m.step <= step))
        .collect();
    let mut out = kept.join("\n");
    if !out.is_empty() {
        out.push('\n');
    }
    checkpoint::write_atomic(path, out.as_bytes())?;
    Ok(())
}

/// Reads every line of a run's `metrics.jsonl`.
///
/// # Errors
/// [`TrainError::Read`] if the file cannot be read.
pub fn read_metrics(run: &Path) -> Result<Vec<Metrics>, TrainError> {
    let path = run.join("metrics.jsonl");
    let text = std::fs::read_to_string(&path).map_err(|e| TrainError::Read(path.clone(), e))?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

/// Running sums between two metrics lines.
#[derive(Default)]
struct Window {
    returns: Vec<f32>,
    loss_sf: f64,
    loss_policy: f64,
    loss_alpha: f64,
    updates: u64,
    last: Option<UpdateStats>,
    steps: u64,
    robot_steps: u64,
    act: Duration,
    env: Duration,
    learn: Duration,
    started: Option<Instant>,
}

impl Window {
    fn add(&mut self, s: &UpdateStats) {
        self.loss_sf += f64::from(s.loss_sf);
        self.loss_policy += f64::from(s.loss_policy);
        self.loss_alpha += f64::from(s.loss_alpha);
        self.updates += 1;
        self.last = Some(*s);
    }
    fn mean(&self, x: f64) -> Option<f32> {
        (self.updates > 0).then(|| (x / self.updates as f64) as f32)
    }
}

/// The run's display: a bar on a terminal, log lines otherwise.
struct Display {
    bar: Option<ProgressBar>,
    lines: bool,
    last_line: Instant,
}

impl Display {
    fn new(p: Progress, total: u64, done: u64) -> Self {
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

    fn update(&mut self, step: u64, msg: String) {
        if let Some(b) = &self.bar {
            b.set_position(step);
            b.set_message(msg);
        } else if self.lines && self.last_line.elapsed() > Duration::from_secs(30) {
            eprintln!("ep {msg}");
            self.last_line = Instant::now();
        }
    }

    fn line(&mut self, text: &str) {
        if let Some(b) = &self.bar {
            b.println(text);
        } else if self.lines {
            eprintln!("{text}");
            self.last_line = Instant::now();
        }
    }

    fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Trains `cfg` into the run folder `run` (fresh: the folder must not hold a
/// checkpoint; `resume`: continue from the folder's checkpoint with `cfg`,
/// which the caller read from the folder's `config.toml`).
///
/// # Errors
/// [`TrainError`]; configuration errors before anything is written.
pub fn train(
    cfg: &Config,
    run: &Path,
    resume: bool,
    opts: &TrainOptions,
) -> Result<Summary, TrainError> {
    // Everything that can be refused is refused before anything is written.
    cfg.validate()?;
    check_memory(cfg, mem_available())?;
    if resume {
        if !checkpoint::exists(run) {
            return Err(TrainError::NoCheckpoint(run.to_path_buf()));
        }
    } else if let (Some(file), false) = (some_file(run)?, opts.force) {
        return Err(TrainError::NotEmpty {
            dir: run.to_path_buf(),
            file,
        });
    }
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = worker_threads(cfg, cores);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| TrainError::Threads { threads, source })?;
    let _lock = RunLock::acquire(run)?;
    if !resume {
        match some_file(run)? {
            Some(file) if !opts.force => {
                return Err(TrainError::NotEmpty {
                    dir: run.to_path_buf(),
                    file,
                })
            }
            Some(_) => {
                // --force: the run's own artefacts go; other files stay.
                for f in ["metrics.jsonl", "best.sfc", "model.sfc", "config.toml"] {
                    let p = run.join(f);
                    if p.is_file() {
                        std::fs::remove_file(&p).map_err(io(&p))?;
                    }
                }
                let c = checkpoint::dir(run);
                if c.is_dir() {
                    std::fs::remove_dir_all(&c).map_err(io(&c))?;
                }
            }
            None => {}
        }
    }
    // The whole loop runs on the pool's threads: the vector env, the composers and
    // the learner's chunks then never hand work across to the pool and back.
    pool.install(|| train_loop(cfg, run, resume, opts))
}

/// Refuses a resume whose config.toml or command line disagree with the
/// checkpoint's config outside [`CHANGEABLE_ON_RESUME`].
fn check_resume_config(
    cfg: &Config,
    run: &Path,
    m: &checkpoint::Manifest,
) -> Result<(), TrainError> {
    let ck = m.config(&checkpoint::dir(run).join(checkpoint::MANIFEST))?;
    let path = run.join("config.toml");
    let saved = crate::config::load(&path)?;
    let d = fixed_diff(&ck, &saved);
    if !d.is_empty() {
        return Err(TrainError::ConfigMismatch {
            what: path.display().to_string(),
            fields: d,
        });
    }
    let d = fixed_diff(&ck, cfg);
    if !d.is_empty() {
        return Err(TrainError::ConfigMismatch {
            what: "the command line".into(),
            fields: d,
        });
    }
    Ok(())
}

#[allow(clippy::too_many_lines)]
fn train_loop(
    cfg: &Config,
    run: &Path,
    resume: bool,
    opts: &TrainOptions,
) -> Result<Summary, TrainError> {
    // ---------------- setup ----------------
    let (env_id, features) = (cfg.env, cfg.features);
    let (s_dim, a_dim, d) = (env_id.obs_dim(), env_id.action_dim(), cfg.feature_dim());
    let kind = model_kind(cfg.agent);
    let cfg_path = run.join("config.toml");
    let metrics_path = run.join("metrics.jsonl");
    let best_path = run.join("best.sfc");

    let mut learner = Learner::new(learner_config(cfg))?;
    let mut buffer = ReplayBuffer::new(cfg.buffer_size, s_dim, a_dim, d)?;
    let mut state = TrainState::default();
    // The networks of the best evaluation so far, as a blob (kept in every checkpoint).
    let mut best_blob: Option<Vec<u8>> = None;
    if resume {
        let verified = checkpoint::verify(run)?;
        check_resume_config(cfg, run, &verified.manifest)?;
        let buf = if cfg.save_buffer {
            Some(&mut buffer)
        } else {
            None
        };
        state = checkpoint::load(&verified, kind, &mut learner, buf)?;
        best_blob = verified.files.get("best.sfc").cloned();
        drop(verified);
        state.resumes += 1;
        // Every check passed: now the folder may change.
        checkpoint::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
        if let Some(b) = &best_blob {
            // best.sfc is the checkpoint's best (a crash may have left an older or newer one).
            if std::fs::read(&best_path).ok().as_ref() != Some(b) {
                checkpoint::write_atomic(&best_path, b)?;
            }
        }
        truncate_metrics(&metrics_path, state.steps)?;
    } else {
        checkpoint::write_atomic(&cfg_path, cfg.to_toml().as_bytes())?;
        if metrics_path.exists() {
            std::fs::remove_file(&metrics_path).map_err(io(&metrics_path))?;
        }
    }
    let total = cfg.total_steps();
    let eval_period = cfg.eval_every as u64 * u64::from(EPISODE_STEPS);

    // Robots and exploration noise; a resumed session reseeds them (its robots start fresh episodes).
    let session = crate::learning::kernels::mix64(cfg.seed ^ state.resumes.wrapping_mul(0x9E37));
    let train_task = cfg.train_task.task(env_id, features)?;
    let mut env = AnyVecEnv::new(env_id, cfg.robots, session, features, train_task)?;
    let compose = ComposeConfig {
        reference_compat: cfg.reference_compat,
    };
    let policy = actor_policy(cfg.agent);
    let mut actor: Box<dyn Actor> = make_actor(
        policy,
        env_id,
        features,
        cfg.robots,
        session ^ 0xAC,
        compose,
    )?;
    let mut rng = seeded(session ^ 0xBA7C);
    let meta = blob_meta(cfg)?;
    let setup = eval_setup(cfg)?;
    let also: Vec<(String, EvalSetup)> = cfg
        .also_eval
        .iter()
        .map(|t| {
            let task = t.task(env_id, features)?;
            Ok((t.name().to_string(), EvalSetup { task, ..setup }))
        })
        .collect::<Result<_, TrainError>>()?;

    let n = cfg.robots;
    let mut obs = vec![0.0f32; n * s_dim];
    let mut w = vec![0.0f32; n * d];
    let mut actions = vec![0.0f32; n * a_dim];
    let mut batch = Batch::default();
    let mut reward = Vec::new();
    let mut window = Window::default();
    let mut display = Display::new(opts.progress, total, state.steps);
    let mut last_eval: Option<EvalResult> = None;
    let session_start = Instant::now();
    let wall_before = state.wall_secs;
    let mut session_steps = 0u64;
    let mut blob_step: Option<u64> = None;
    let mut pace = Pace::default();
    display.line(&format!(
        "{} {} on {} ({}), {}, {}, mini-batch {}, run folder {}{}",
        if resume { "resuming" } else { "training" },
        cfg.agent,
        env_id,
        features,
        count(n as u64, "robot", "robots"),
        count(cfg.episodes as u64, "episode", "episodes"),
        cfg.batch_size,
        run.display(),
        if resume {
            format!(" at step {}", state.steps)
        } else {
            String::new()
        }
    ));
    display.line(&eval_over(cfg.eval_robots, cfg.eval_seed, cfg.eval_task));
    display.line(&eval_scale(env_id, features, cfg.eval_task));
    display.line(&format!(
        "train: mean return of the training episodes ended since the last line ({} task)",
        cfg.train_task.name()
    ));

    // Evaluate, log a metrics line and checkpoint.
    let report = |learner: &Learner,
                  buffer: &ReplayBuffer,
                  state: &mut TrainState,
                  window: &mut Window,
                  display: &mut Display,
                  best_blob: &mut Option<Vec<u8>>|
     -> Result<EvalResult, TrainError> {
        let t = Instant::now();
        let blob = export_blob(&meta, &learner.policy, &learner.sf)?;
        let mut eval_also = BTreeMap::new();
        for (name, s) in &also {
            let r = evaluate_blob(cfg, s, blob.clone(), policy)?;
            eval_also.insert(name.clone(), r.mean_return);
        }
        let ev = evaluate_blob(cfg, &setup, blob.clone(), policy)?;
        let improved = state.best_eval.is_none_or(|b| ev.mean_return > b);
        if improved {
            *best_blob = Some(blob.clone());
        }
        let eval_s = t.elapsed().as_secs_f64();
        state.evals += 1;
        state.wall_secs = wall_before + session_start.elapsed().as_secs_f64();
        state.best_eval = Some(
            state
                .best_eval
                .map_or(ev.mean_return, |b| b.max(ev.mean_return)),
        );
        let secs = window
            .started
            .map_or(0.0, |s| s.elapsed().as_secs_f64() - eval_s)
            .max(1e-9);
        let returns = &window.returns;
        let m = Metrics {
            step: state.steps,
            robot_steps: state.robot_steps,
            episode: state.steps as f64 / f64::from(EPISODE_STEPS),
            updates: state.updates,
            wall_s: state.wall_secs,
            train_return: (!returns.is_empty())
                .then(|| returns.iter().sum::<f32>() / returns.len() as f32),
            train_episodes: returns.len(),
            eval_return: ev.mean_return,
            eval_return_std: ev.std_return,
            eval_failure_rate: ev.failure_rate,
            eval_also,
            loss_sf: window.mean(window.loss_sf),
            loss_policy: window.mean(window.loss_policy),
            loss_alpha: window.mean(window.loss_alpha),
            alpha: window.last.map(|s| s.alpha),
            entropy: window.last.map(|s| s.entropy),
            robot_steps_per_s: window.robot_steps as f64 / secs,
            updates_per_s: window.updates as f64 / secs,
            time_act_s: window.act.as_secs_f64(),
            time_env_s: window.env.as_secs_f64(),
            time_learn_s: window.learn.as_secs_f64(),
            time_eval_s: eval_s,
        };
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&metrics_path)
            .map_err(io(&metrics_path))?;
        let line = serde_json::to_string(&m)?;
        writeln!(f, "{line}").map_err(io(&metrics_path))?;
        display.line(&eval_line(&m));
        // The checkpoint (which holds the best networks) first, then best.sfc: a
        // crash between the two is repaired by the resume.
        checkpoint::save(
            run,
            cfg,
            kind,
            learner,
            state,
            cfg.save_buffer.then_some(buffer),
            best_blob.as_deref(),
        )?;
        if improved {
            checkpoint::write_atomic(&best_path, &blob)?;
        }
        *window = Window {
            started: Some(Instant::now()),
            ..Window::default()
        };
        Ok(ev)
    };

    if state.steps == 0 && state.evals == 0 {
        // The starting point of every curve: the untrained networks.
        last_eval = Some(report(
            &learner,
            &buffer,
            &mut state,
            &mut window,
            &mut display,
            &mut best_blob,
        )?);
    }
    window.started = Some(Instant::now());

    // ---------------- the loop ----------------
    let mut outcome = Outcome::Finished;
    while state.steps < total {
        // 1. Act: uniform actions during warm-up, then the composite of the current networks.
        let t = Instant::now();
        obs.copy_from_slice(env.obs());
        if state.robot_steps < cfg.warmup as u64 {
            for a in actions.iter_mut() {
                *a = uniform(&mut rng, -1.0, 1.0);
            }
        } else {
            if blob_step.is_none_or(|s| state.steps >= s + cfg.sync_every as u64) {
                actor.load(export_blob(&meta, &learner.policy, &learner.sf)?)?;
                blob_step = Some(state.steps);
            }
            env.task_weights(&mut w)?;
            actor.act(&obs, &w, Mode::Explore, &mut actions)?;
        }
        window.act += t.elapsed();

        // 2. Step the robots and store the transitions. For a robot whose episode ended,
        //    next_obs() is its true final observation (the robot is already reset), and
        //    only a failure is terminal: timeouts bootstrap.
        let t = Instant::now();
        env.step(&actions)?;
        buffer.push_many(&obs, env.phi(), &actions, env.next_obs(), env.outcomes())?;
        // 3. A robot that starts a new episode starts with fresh composer state.
        for e in env.finished() {
            actor.reset(e.robot);
            window.returns.push(e.ret);
        }
        state.steps += 1;
        state.robot_steps += n as u64;
        session_steps += 1;
        if let Some(c) = &opts.steps_done {
            c.fetch_add(1, Ordering::Relaxed);
        }
        window.steps += 1;
        window.robot_steps += n as u64;
        window.env += t.elapsed();

        // 4. Learn, once warm-up is over.
        let t = Instant::now();
        if state.robot_steps >= cfg.warmup as u64 && !buffer.is_empty() {
            for _ in 0..cfg.updates_per_step {
                buffer.sample(cfg.batch_size, &mut rng, &mut batch)?;
                let feat = if cfg.agent == Agent::Sac {
                    // SAC's single "feature" is the reward phi(s') . w(s) of the training task.
                    rewards(&train_task, &batch, s_dim, d, &mut reward)?;
                    &reward[..]
                } else {
                    &batch.phi[..]
                };
                let stats = learner.update(&BatchRef {
                    obs: &batch.obs,
                    act: &batch.act,
                    feat,
                    next_obs: &batch.next_obs,
                    terminal: &batch.terminal,
                })?;
                if !(stats.loss_sf.is_finite() && stats.loss_policy.is_finite()) {
                    return Err(TrainError::Diverged {
                        step: state.steps,
                        loss_sf: stats.loss_sf,
                        loss_policy: stats.loss_policy,
                    });
                }
                window.add(&stats);
                state.updates += 1;
            }
        }
        window.learn += t.elapsed();

        let learning = state.robot_steps >= cfg.warmup as u64;
        display.update(
            state.steps,
            format!(
                "{:.1}/{} | eval {}{}",
                state.steps as f64 / f64::from(EPISODE_STEPS),
                cfg.episodes,
                last_eval.map_or("-".into(), |e| format!("{:.1}", e.mean_return)),
                Some(pace.text(state.steps, total, n, learning))
                    .filter(|t| !t.is_empty())
                    .map(|t| format!(" | {t}"))
                    .unwrap_or_default()
            ),
        );
        // 5. Evaluate and checkpoint every `eval_every` episodes, and at the end.
        let stop = opts.stop.load(Ordering::Relaxed)
            || opts.stop_after.is_some_and(|k| session_steps >= k);
        let due = (eval_period > 0 && state.steps % eval_period == 0) || state.steps == total;
        if due {
            last_eval = Some(report(
                &learner,
                &buffer,
                &mut state,
                &mut window,
                &mut display,
                &mut best_blob,
            )?);
        } else if stop {
            state.wall_secs = wall_before + session_start.elapsed().as_secs_f64();
            checkpoint::save(
                run,
                cfg,
                kind,
                &learner,
                &state,
                cfg.save_buffer.then_some(&buffer),
                best_blob.as_deref(),
            )?;
        }
        if stop && state.steps < total {
            outcome = Outcome::Stopped;
            break;
        }
    }
    display.finish();

    if outcome == Outcome::Finished {
        let blob = export_blob(&meta, &learner.policy, &learner.sf)?;
        checkpoint::write_atomic(&run.join("model.sfc"), &blob)?;
        if !checkpoint::exists(run) {
            checkpoint::save(
                run,
                cfg,
                kind,
                &learner,
                &state,
                cfg.save_buffer.then_some(&buffer),
                best_blob.as_deref(),
            )?;
        }
    }
    Ok(Summary {
        outcome,
        state,
        last_eval,
        run: run.to_path_buf(),
    })
}

/// `r = phi(s') . w(s)` of each transition of `batch` under `task`, into `out`.
fn rewards(
    task: &Task,
    batch: &Batch,
    s_dim: usize,
    d: usize,
    out: &mut Vec<f32>,
) -> Result<(), TrainError> {
    out.clear();
    for (s, phi) in batch.obs.chunks_exact(s_dim).zip(batch.phi.chunks_exact(d)) {
        let w: &Weights = task.weights(s)?;
        out.push(w.reward(phi)?);
    }
    Ok(())
}

/// The learner of a run folder, restored from its checkpoint.
///
/// # Errors
/// [`TrainError`] if the folder has no usable checkpoint.
pub fn load_learner(cfg: &Config, run: &Path) -> Result<(Learner, TrainState), TrainError> {
    if !checkpoint::exists(run) {
        return Err(TrainError::NoCheckpoint(run.to_path_buf()));
    }
    let verified = checkpoint::verify(run)?;
    let ck = verified
        .manifest
        .config(&checkpoint::dir(run).join(checkpoint::MANIFEST))?;
    let d = fixed_diff(&ck, cfg);
    if !d.is_empty() {
        return Err(TrainError::ConfigMismatch {
            what: run.join("config.toml").display().to_string(),
            fields: d,
        });
    }
    let mut learner = Learner::new(learner_config(cfg))?;
    let state = checkpoint::load(&verified, model_kind(cfg.agent), &mut learner, None)?;
    Ok((learner, state))
}

/// The run's best.sfc, checked to be the best model its checkpoint recorded
/// (same bytes as the checkpoint's copy, same agent and blob kind).
///
/// # Errors
/// [`TrainError::NotThisRunsBest`], [`TrainError::BestRefused`] for a file the
/// loader refuses, or an unverifiable checkpoint.
pub fn best_of_run(cfg: &Config, run: &Path) -> Result<Vec<u8>, TrainError> {
    let path = run.join("best.sfc");
    let b = std::fs::read(&path).map_err(|e| TrainError::Read(path.clone(), e))?;
    let not = |reason: String| TrainError::NotThisRunsBest {
        path: path.clone(),
        reason,
    };
    let blob =
        sfcomp_core::blob::Blob::parse(&b).map_err(|e| TrainError::BestRefused(path.clone(), e))?;
    let (kind, want) = (blob.header().kind, model_kind(cfg.agent));
    if kind != want {
        return Err(not(format!(
            "a {} model, but the run's agent {} makes {} models",
            kind.name(),
            cfg.agent,
            want.name()
        )));
    }
    let h = blob.header();
    if (h.env, h.features) != (cfg.env, cfg.features) {
        return Err(not(format!(
            "a model of {}/{}, but the run is on {}/{}",
            h.env, h.features, cfg.env, cfg.features
        )));
    }
    let m = checkpoint::read_manifest(run)?;
    if m.agent != cfg.agent.name() {
        return Err(not(format!(
            "the checkpoint is of agent {}, config.toml says {}",
            m.agent, cfg.agent
        )));
    }
    match m.file("best.sfc") {
        Some(f) if f.crc64 == checkpoint::crc64(&b) && f.bytes == b.len() as u64 => Ok(b),
        Some(_) => Err(not(format!(
            "not the best model this run's checkpoint recorded (agent {}, best eval {})",
            m.agent,
            m.state.best_eval.map_or("-".into(), |e| format!("{e:.1}"))
        ))),
        None => Err(not("the run's checkpoint records no best model".into())),
    }
}

/// The blob of a run: its checkpoint's networks, exported.
///
/// # Errors
/// [`TrainError`] if the folder has no usable checkpoint.
pub fn export_run(cfg: &Config, run: &Path) -> Result<Vec<u8>, TrainError> {
    let (learner, _) = load_learner(cfg, run)?;
    Ok(export_blob(&blob_meta(cfg)?, &learner.policy, &learner.sf)?)
}
