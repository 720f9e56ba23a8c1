//! sfcomp-trainer: learns successor features and primitives on many simulated robots.
//!
//! - [`vecenv`]: thousands of robots over the core's env code, in parallel.
//! - [`bench`]: throughput figures (`sfcomp bench ...`).
//! - [`cli`]: the `sfcomp` command line.

pub mod act;
pub mod adam;
pub mod bench;
pub mod buffer;
pub mod checkpoint;
pub mod cli;
pub mod config;
pub mod experiments;
pub mod export;
pub mod import;
pub mod kernels;
pub mod learner;
pub mod nets;
pub mod rollout;
pub mod train;
pub mod train_cli;
pub mod vecenv;
