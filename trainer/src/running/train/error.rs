//! Why training failed.

use super::{bytes, CHANGEABLE_ON_RESUME};
use crate::running::checkpoint;
use std::path::PathBuf;
use thiserror::Error;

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
    /// A line of the run's `metrics.jsonl` that is not a metrics record (a
    /// torn last line, cut short by a crash, is dropped instead: the resume
    /// rewinds past it).
    #[error("{} line {line}: not a metrics record ({reason}); the run's history is damaged: repair or remove that line, or train the run again", .path.display())]
    BadMetrics {
        /// The file.
        path: PathBuf,
        /// The line, from 1.
        line: usize,
        /// The parser's message.
        reason: String,
    },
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
    /// A model file of the run folder (best.sfc, model.sfc) that is not this run's.
    #[error("{}: {reason}", .path.display())]
    NotThisRunsModel {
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
