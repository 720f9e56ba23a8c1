//! # sfcomp-core
//!
//! The onboard half of sfcomp: everything a robot needs to act on a task it was
//! never trained on, by composing primitive policies through their successor
//! features (SFs). `#![no_std]`, no heap, no panics on data, and no `unsafe`
//! outside the one module that picks the matrix kernel for the host's CPU.
//!
//! Vocabulary (used throughout, explained once here):
//! - `phi(s')` in R^d: the reward *features* of the observation after a step.
//! - `w` in R^d: a *task*; its reward is `r = phi . w`.
//! - `psi^{pi_j}(s, a)` in R^d: the *successor features* of primitive `j`, the
//!   expected discounted sum of future `phi` when taking `a` then following `pi_j`.
//!   `Q^{pi_j}_w(s, a) = psi^{pi_j}(s, a) . w` evaluates any task without retraining.
//! - primitive `i`: a Gaussian policy head trained on the base task `e_i`.
//! - *impact* `P[f][k] = |d psi_bar_f / d a_k|`: how much action component `k`
//!   moves feature `f`'s successor features.
//! - `kappa[j][k]`: how much head `j` should own action component `k` (DAC).
//!
//! Data flows one way: [`env`] -> [`task`] (features) -> [`nets`] (policy, SFs)
//! -> [`compose`] -> action. Weights come from a [`blob`] kept in flash and are
//! read in place; [`arch`] describes the networks once and [`shape`] lists the
//! model shapes a blob may hold. Front ends act through one entry point,
//! [`Policy`] (or [`Agent`] for one robot), after one dispatch from a blob's
//! (env, features) to the typed model, [`with_shape!`].
//!
//! The root re-exports what a user needs; the modules hold the rest.
#![no_std]
// `deny`, not `forbid`: the matrix kernel's run-time dispatch (mlp/dispatch.rs)
// is the one module allowed `unsafe`, to call code compiled for AVX2/AVX-512.
#![deny(unsafe_code)]
#![warn(missing_docs)]

#[cfg(feature = "alloc")]
extern crate alloc;
// For `f32::mul_add` (the `fma` feature), the one-instruction sqrt, and CPU
// detection (`mlp::Kernel`).
#[cfg(feature = "std")]
extern crate std;

pub mod arch;
pub mod blob;
pub mod compose;
pub mod env;
pub mod math;
pub mod mlp;
pub mod nets;
mod policy;
pub mod returns;
pub mod rng;
pub mod shape;
pub mod slot;
pub mod task;

pub use arch::ModelKind;
#[cfg(feature = "alloc")]
pub use blob::AlignedBytes;
pub use blob::{Blob, BlobError};
pub use compose::{ComposeConfig, ComposeError, Composer, Diagnostics, Mode, Rule, Stage};
pub use env::{Pointer2d, Pointmass2d, Pointmass3d, Robot, StepOutcome};
pub use mlp::{arithmetic, Arithmetic, Kernel};
pub use nets::{CompositionModel, ModelInfo, SacModel};
pub use policy::{Agent, Policy, PolicyError};
pub use shape::Shape;
pub use task::{EnvId, FeatureMap, FeatureSet, Mixture, Phase, Preset, Task, Weights};
