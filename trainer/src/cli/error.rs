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
    #[error("--seconds must be in (0, 600]")]
    Seconds(f64),
    /// An output path that is one of the command's inputs.
    #[error("{} is an input of this command (it reads {}); refusing to write over it", .0.display(), .1)]
    OutputIsInput(PathBuf, &'static str),
    /// `experiment --jobs` out of range.
    #[error("--jobs must be between 1 and 256, got {0}")]
    Jobs(usize),
}
