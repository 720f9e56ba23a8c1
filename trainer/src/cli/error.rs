//! What the training subcommands refuse before the library is asked, as values a
//! caller (or a test) can match on.

use sfcomp_core::blob::BlobError;
use std::path::PathBuf;
use thiserror::Error;

/// A refusal of `sfcomp train`, `eval`, `export`, `bench train` or `experiment`.
#[derive(Debug, Error)]
pub enum CliError {
    /// `--resume` without the run folder to continue.
    #[error("--resume needs --out: the run folder to continue")]
    ResumeNeedsOut,
    /// `--resume` on a folder without a checkpoint.
    #[error("{} holds no checkpoint to resume", .0.display())]
    NoCheckpointToResume(PathBuf),
    /// An override that would change what the checkpoint was built for.
    #[error("field `{0}` cannot change when resuming (the checkpoint's networks and buffer depend on it)")]
    FixedOnResume(&'static str),
    /// A model file that cannot be read.
    #[error("{}: {}", .0.display(), .1)]
    Read(PathBuf, #[source] std::io::Error),
    /// A model file that is no valid blob.
    #[error("{}: {}", .0.display(), .1)]
    BadBlob(PathBuf, #[source] BlobError),
    /// `bench train --seconds` out of range.
    #[error("--seconds must be in (0, 3600]")]
    Seconds(f64),
    /// `eval --robots` (or the run's eval_robots) beyond the memory available.
    #[error("{robots} evaluation robots would need about {} of memory but only {} is available (MemAvailable); evaluate fewer (--robots)", crate::running::train::bytes(*.need), crate::running::train::bytes(*.available))]
    EvalMemory {
        /// Robots asked for.
        robots: usize,
        /// Estimated bytes.
        need: u64,
        /// Bytes available.
        available: u64,
    },
    /// `bench train --set` of a field that one of its flags sets.
    #[error("--set {key}: give it as {flag}, whose value the report names")]
    SetOfFlag {
        /// The field.
        key: String,
        /// The flag that sets it.
        flag: &'static str,
    },
    /// `bench train --loop-batch` out of range.
    #[error("--loop-batch: {0} is not a mini-batch size (between 1 and {max})", max = crate::config::MAX_BATCH_SIZE)]
    LoopBatch(usize),
    /// `bench train --batch-sizes` with a size outside the config's range.
    #[error("--batch-sizes: {0} is not a mini-batch size (batch_size must be between 1 and {max})", max = crate::config::MAX_BATCH_SIZE)]
    BatchSize(usize),
    /// An output path that is one of the command's inputs.
    #[error("{} is an input of this command (it reads {}); refusing to write over it", .0.display(), .1)]
    OutputIsInput(PathBuf, String),
    /// `train --resume --preset P` where P gives another run than the folder's.
    #[error("--preset {preset} with --resume: this command line (the preset and the flags given) describes another run than the folder's config.toml, which a resumed run keeps ({fields}); leave --preset out to resume with the folder's settings")]
    PresetOnResume {
        /// The preset given.
        preset: String,
        /// Where it differs, `field = preset's (checkpoint: run's)`.
        fields: String,
    },
    /// `sfcomp export` flags that do not go together.
    #[error("{0}")]
    ExportFlags(String),
    /// `-o -` of a binary file onto a terminal.
    #[error("-o -: standard output is a terminal, and {0} is binary: redirect it (-o - > FILE, or into a pipe) or give -o FILE")]
    BinaryToTerminal(&'static str),
    /// `train --resume` with fewer episodes than the checkpoint has trained.
    #[error("--episodes {episodes} ends at step {}, before the checkpoint's step {at}: a run cannot be shortened; resume with --episodes {} or more, or without --episodes", *.episodes as u64 * u64::from(sfcomp_core::env::EPISODE_STEPS), .at.div_ceil(u64::from(sfcomp_core::env::EPISODE_STEPS)))]
    EpisodesBelowCheckpoint {
        /// Episodes asked for.
        episodes: usize,
        /// The checkpoint's step.
        at: u64,
    },
    /// `experiment --jobs` out of range.
    #[error("--jobs must be between 1 and 256, got {0}")]
    Jobs(usize),
}

/// A failure of a command that says which exit status it stands for, where
/// its type alone would not (a file read as input, or a blob).
#[derive(Debug, Error)]
pub enum Failure {
    /// Bad input: a missing or unreadable input file, or its content (exit 2).
    #[error("{0}")]
    Input(String),
    /// The blob loader refused the model (exit 3).
    #[error("{0}")]
    Refused(String),
}

/// Exit status of success.
pub const EXIT_OK: u8 = 0;
/// Exit status of a failure while running, or an output that could not be written.
pub const EXIT_FAILURE: u8 = 1;
/// Exit status of a bad command line or input (including a missing or unreadable input file).
pub const EXIT_USAGE: u8 = 2;
/// Exit status of a blob refused by the loader.
pub const EXIT_REFUSED: u8 = 3;

/// The exit-status table of both binaries, as printed at the end of `--help`:
/// `docs/exit-status.txt`, the one text `sfcomp-firmware-sim` includes too (and
/// the README's table states; `tests/tests/docs.rs` checks all three).
pub const EXIT_TABLE: &str = include_str!("../../../docs/exit-status.txt").trim_ascii_end();

/// The exit status of a command's error: [`EXIT_USAGE`] for bad input,
/// [`EXIT_REFUSED`] for a refused blob, [`EXIT_FAILURE`] otherwise.
pub fn exit_code(e: &(dyn std::error::Error + 'static)) -> u8 {
    use crate::config::ConfigError;
    use crate::experiments::ExperimentError as X;
    use crate::model_io::act::ActError;
    use crate::model_io::import::ImportError;
    use crate::running::checkpoint::CheckpointError;
    use crate::running::train::TrainError as T;
    if let Some(f) = e.downcast_ref::<Failure>() {
        return match f {
            Failure::Input(_) => EXIT_USAGE,
            Failure::Refused(_) => EXIT_REFUSED,
        };
    }
    if let Some(t) = e.downcast_ref::<crate::tuning::TuneError>() {
        return if t.is_input() {
            EXIT_USAGE
        } else {
            EXIT_FAILURE
        };
    }
    if e.is::<BlobError>() {
        return EXIT_REFUSED;
    }
    if e.is::<ConfigError>() {
        return EXIT_USAGE;
    }
    if let Some(c) = e.downcast_ref::<CliError>() {
        return match c {
            CliError::BadBlob(..) => EXIT_REFUSED,
            _ => EXIT_USAGE,
        };
    }
    if let Some(a) = e.downcast_ref::<ActError>() {
        return match a {
            ActError::Blob(_) => EXIT_REFUSED,
            _ => EXIT_USAGE,
        };
    }
    if let Some(i) = e.downcast_ref::<ImportError>() {
        return match i {
            ImportError::Internal { .. } => EXIT_FAILURE,
            _ => EXIT_USAGE,
        };
    }
    if let Some(t) = e.downcast_ref::<T>() {
        return train_exit_code(t);
    }
    if let Some(c) = e.downcast_ref::<CheckpointError>() {
        return checkpoint_exit_code(c);
    }
    if let Some(x) = e.downcast_ref::<X>() {
        return match x {
            X::Seeds(_)
            | X::SetByExperiment(_)
            | X::NoAgents
            | X::FeatureSets { .. }
            | X::PrimitivesNeedComposition
            | X::KappaNeedsDac
            | X::KappaEnv
            | X::RunConfig { .. }
            | X::SavedConfig(..)
            | X::OtherConfig { .. }
            | X::ProbeRun { .. }
            | X::FromUnused(_)
            | X::NoProbe(_)
            | X::NotUtf8 { .. }
            | X::NotAFolder { .. }
            | X::OnlyRun { .. } => EXIT_USAGE,
            X::Blob(..) => EXIT_REFUSED,
            X::Train(t) => exit_code(t),
            _ => EXIT_FAILURE,
        };
    }
    if let Some(f) = e.downcast_ref::<crate::model_io::flash::FlashError>() {
        use crate::model_io::flash::FlashError as F;
        return match f {
            F::TooLarge { .. } => EXIT_USAGE,
            F::AddressSpace { .. } | F::Hex(_) => EXIT_FAILURE,
        };
    }
    if let Some(b) = e.downcast_ref::<crate::cli::bench::BenchError>() {
        return match b {
            crate::cli::bench::BenchError::Threads(_) => EXIT_FAILURE,
            _ => EXIT_USAGE,
        };
    }
    EXIT_FAILURE
}

/// The exit status of a training error: [`EXIT_USAGE`] where the command's
/// input is at fault (the config, the run folder: one that holds another run,
/// is not empty, is locked by another process, has no or a damaged
/// checkpoint, a resume that would change fixed fields, a best.sfc of another
/// run, buffers larger than the memory), [`EXIT_REFUSED`] for a best.sfc the
/// loader refuses, [`EXIT_FAILURE`] for what fails while running (writing,
/// threads, the learner, a diverged run).
///
/// Every variant is named, so that a new one has to be placed in the table.
pub fn train_exit_code(t: &crate::running::train::TrainError) -> u8 {
    use crate::running::train::TrainError as T;
    match t {
        T::Config(_)
        | T::Read(..)
        | T::BadMetrics { .. }
        | T::RunExists(_)
        | T::NotEmpty { .. }
        | T::Locked { .. }
        | T::ConfigMismatch { .. }
        | T::TooMuchMemory { .. }
        | T::NotThisRunsModel { .. }
        | T::NoCheckpoint(_)
        | T::Task(_) => EXIT_USAGE,
        T::BestRefused(..) => EXIT_REFUSED,
        T::Checkpoint(c) => checkpoint_exit_code(c),
        T::Io(..)
        | T::Threads { .. }
        | T::Metrics(_)
        | T::Candle(_)
        | T::Export(_)
        | T::Rollout(_)
        | T::Buffer(_)
        | T::Diverged { .. } => EXIT_FAILURE,
    }
}

/// The exit status of a checkpoint error: [`EXIT_USAGE`] for a checkpoint
/// that cannot be used (unreadable, damaged, of another format or run, not
/// decodable), [`EXIT_FAILURE`] for one that could not be written.
///
/// Every variant is named, so that a new one has to be placed in the table.
pub fn checkpoint_exit_code(c: &crate::running::checkpoint::CheckpointError) -> u8 {
    use crate::running::checkpoint::CheckpointError as C;
    match c {
        C::Read(..)
        | C::TooLarge(..)
        | C::Decode(..)
        | C::NotACheckpoint(_)
        | C::StateDecode(..)
        | C::AdamStepsMissing(_)
        | C::TensorMissing(_)
        | C::TensorSize { .. }
        | C::BufferArrayMissing(_)
        | C::Buffer(_)
        | C::Manifest(..)
        | C::Damaged { .. }
        | C::Legacy(_)
        | C::Config(..) => EXIT_USAGE,
        C::Io(..) | C::Write(..) | C::Safetensors(..) | C::State(..) | C::Candle(_) => EXIT_FAILURE,
    }
}
