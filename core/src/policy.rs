//! One acting entry point for every front end, as Stable-Baselines3 has one
//! `predict`: a [`Policy`] is a composition model with its rule, or a SAC
//! model; [`Policy::act`] maps an observation and task weights to an action.
//! `sfcomp act`, the trainer's rollouts and evaluation, firmware-sim and the
//! Cortex-M4F image all act through it.
//!
//! A policy is read-only and shared by any number of robots; what a robot
//! carries from step to step (DAC's smoothed impact matrix, the last
//! diagnostics) is its [`Composer`]. [`Agent`] bundles the two for a single
//! robot: `agent.act(obs, w, mode, rng)`.
//!
//! Every call checks its inputs and every intermediate (the primitives'
//! outputs, `Psi`, `Q`, the impact matrix, the advantage, `kappa`, the gating):
//! a non-finite value is a typed [`ComposeError`], never an action.
//!
//! ```
//! use sfcomp_core::blob::writer::{random_model, BlobMeta};
//! use sfcomp_core::{Agent, Blob, EnvId, FeatureSet, ModelKind, Mode, Policy, Rule};
//! let meta = BlobMeta::new(ModelKind::Composition, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
//! let bytes = random_model(&meta, 1).unwrap();
//! let blob = Blob::parse(&bytes).unwrap();
//! let policy = Policy::<7, 2, 6>::from_blob(&blob, Some(Rule::DacGpi)).unwrap();
//! let mut agent = Agent::new(policy, Default::default());
//! let mut rng = sfcomp_core::rng::seeded(0);
//! let a = agent.act(&[1.0; 7], &[1.0, 0.0, 0.0, 0.0, 0.0, 10.0], Mode::Exploit, &mut rng).unwrap();
//! assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
//! ```

use core::fmt;

use rand_core::Rng;

use crate::arch::ModelKind;
use crate::blob::{Blob, BlobError};
use crate::compose::Diagnostics;
use crate::compose::{check_inputs, sample_candidates, ComposeConfig, ComposeError, Composer};
use crate::compose::{Mode, Rule, Stage};
use crate::nets::{CompositionModel, ModelInfo, SacModel};

/// What acts: a composition model with the rule that composes its
/// primitives, or the SAC baseline's policy.
#[derive(Clone, Copy, Debug)]
pub enum Policy<'a, const S: usize, const A: usize, const D: usize> {
    /// `D` primitives and their successor features, composed by `rule`.
    Composition {
        /// The model, borrowed from the blob's bytes.
        model: CompositionModel<'a, S, A, D>,
        /// The composition rule.
        rule: Rule,
    },
    /// The SAC baseline; the task weights are not used.
    Sac(SacModel<'a, S, A, D>),
}

/// Why a blob and a rule do not make a policy.
#[derive(Clone, Debug, PartialEq)]
pub enum PolicyError {
    /// The loader refused the blob.
    Blob(BlobError),
    /// A composition model needs a rule.
    NeedsRule,
    /// A SAC model has one policy and no composition rule.
    SacHasNoRule {
        /// The rule asked for.
        rule: Rule,
    },
}

impl fmt::Display for PolicyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyError::Blob(e) => e.fmt(f),
            PolicyError::NeedsRule => f.write_str(
                "a composition model needs a composition rule (sfgpi, msf, sfcpi, dac or dacgpi)",
            ),
            PolicyError::SacHasNoRule { rule } => write!(
                f,
                "this is a SAC model: it has one policy and no composition rules (got {})",
                rule.name()
            ),
        }
    }
}

impl core::error::Error for PolicyError {}

impl From<BlobError> for PolicyError {
    fn from(e: BlobError) -> Self {
        PolicyError::Blob(e)
    }
}

impl<'a, const S: usize, const A: usize, const D: usize> Policy<'a, S, A, D> {
    /// The policy of a parsed blob: a composition model acting by `rule`, or a
    /// SAC model (`rule` must then be `None`).
    ///
    /// # Errors
    /// A blob of other sizes or inconsistent tensors ([`PolicyError::Blob`]), a
    /// composition model without a rule, a SAC model with one.
    pub fn from_blob(blob: &Blob<'a>, rule: Option<Rule>) -> Result<Self, PolicyError> {
        match (blob.header().kind, rule) {
            (ModelKind::Composition, Some(rule)) => Ok(Policy::Composition {
                model: CompositionModel::from_blob(blob)?,
                rule,
            }),
            (ModelKind::Composition, None) => Err(PolicyError::NeedsRule),
            (ModelKind::Sac, None) => Ok(Policy::Sac(SacModel::from_blob(blob)?)),
            (ModelKind::Sac, Some(rule)) => Err(PolicyError::SacHasNoRule { rule }),
        }
    }

    /// [`from_blob`](Self::from_blob) on raw bytes (parsed and checked here).
    ///
    /// # Errors
    /// As [`Blob::parse`] and [`from_blob`](Self::from_blob).
    pub fn from_bytes(bytes: &'a [u8], rule: Option<Rule>) -> Result<Self, PolicyError> {
        Self::from_blob(&Blob::parse(bytes)?, rule)
    }

    /// The model's env, feature set and task presets.
    pub const fn info(&self) -> &ModelInfo<D> {
        match self {
            Policy::Composition { model, .. } => &model.info,
            Policy::Sac(model) => &model.info,
        }
    }

    /// The composition rule (`None` for SAC).
    pub const fn rule(&self) -> Option<Rule> {
        match self {
            Policy::Composition { rule, .. } => Some(*rule),
            Policy::Sac(_) => None,
        }
    }

    /// The action for task `w` at observation `obs`, for the robot whose
    /// per-step state is `state` (reset it at every episode start).
    ///
    /// Exploit: deterministic (composition: the rule on the primitives'
    /// means; SAC: its mean). Explore: sampled from `rng`. `w` is checked
    /// but not used by SAC. On an error `state` is left unchanged.
    ///
    /// # Errors
    /// Non-finite `obs` or `w`, MSF's task rules in paper mode, and any
    /// non-finite intermediate ([`ComposeError::NonFinite`] names the stage).
    pub fn act<R: Rng + ?Sized>(
        &self,
        state: &mut Composer<S, A, D>,
        obs: &[f32; S],
        w: &[f32; D],
        mode: Mode,
        rng: &mut R,
    ) -> Result<[f32; A], ComposeError> {
        match self {
            Policy::Composition { model, rule } => state.compose(model, obs, w, *rule, mode, rng),
            Policy::Sac(model) => sac_act(model, obs, w, mode, rng),
        }
    }
}

fn sac_act<R: Rng + ?Sized, const S: usize, const A: usize, const D: usize>(
    model: &SacModel<'_, S, A, D>,
    obs: &[f32; S],
    w: &[f32; D],
    mode: Mode,
    rng: &mut R,
) -> Result<[f32; A], ComposeError> {
    check_inputs(obs, w)?;
    let action = match mode {
        Mode::Exploit => model.policy.means(obs)[0],
        Mode::Explore => {
            let pi = model.policy.forward(obs);
            sample_candidates(&pi.mean, &pi.log_std, rng)[0]
        }
    };
    if action.iter().all(|v| v.is_finite()) {
        Ok(action)
    } else {
        Err(ComposeError::NonFinite {
            stage: Stage::Action,
        })
    }
}

/// One robot: a [`Policy`] and that robot's [`Composer`] state.
#[derive(Clone, Copy, Debug)]
pub struct Agent<'a, const S: usize, const A: usize, const D: usize> {
    /// What acts.
    pub policy: Policy<'a, S, A, D>,
    state: Composer<S, A, D>,
}

impl<'a, const S: usize, const A: usize, const D: usize> Agent<'a, S, A, D> {
    /// A robot at episode start.
    pub const fn new(policy: Policy<'a, S, A, D>, config: ComposeConfig) -> Self {
        Self {
            policy,
            state: Composer::new(config),
        }
    }

    /// Episode start: the per-robot state goes back to zero.
    pub fn reset(&mut self) {
        self.state.reset();
    }

    /// [`Policy::act`] with this robot's state.
    ///
    /// # Errors
    /// As [`Policy::act`]; the state is then unchanged.
    #[inline]
    pub fn act<R: Rng + ?Sized>(
        &mut self,
        obs: &[f32; S],
        w: &[f32; D],
        mode: Mode,
        rng: &mut R,
    ) -> Result<[f32; A], ComposeError> {
        self.policy.act(&mut self.state, obs, w, mode, rng)
    }

    /// What the last successful composition computed (zeros for SAC).
    pub fn diagnostics(&self) -> &Diagnostics<A, D> {
        self.state.diagnostics()
    }

    /// The robot's composition state.
    pub fn state(&self) -> &Composer<S, A, D> {
        &self.state
    }

    /// The robot's composition state, mutable (e.g. to replay a recorded impact).
    pub fn state_mut(&mut self) -> &mut Composer<S, A, D> {
        &mut self.state
    }
}
