//! sfcomp-trainer: learns successor features and primitives on many simulated robots.
//!
//! The folders follow the architecture:
//! - [`cli`]: the `sfcomp` command line (one thin layer per subcommand).
//! - [`config`]: presets and the resolved run configuration.
//! - [`learning`]: the networks in candle, the learner (losses and their
//!   gradients), its fused kernels and the optimiser.
//! - [`running`]: the training loop, rollouts on the vector env, the replay
//!   buffer and checkpoints.
//! - [`model_io`]: blob export, PyTorch import, `sfcomp act`.
//! - [`experiments`]: multi-seed suites, aggregation and figures.
//! - [`tuning`]: hyper-parameter search with Optuna (`sfcomp tune`).
//! - [`slurm`]: job arrays for `sfcomp experiment --slurm` and `sfcomp tune --slurm`.
//! - [`input`]: the user's input files, read with a size limit.
#![forbid(unsafe_code)]

pub mod cli;
pub mod config;
pub mod experiments;
pub mod input;
pub mod learning;
pub mod model_io;
pub mod running;
pub mod slurm;
pub mod tuning;
