//! The learner: soft policy iteration on successor features (`spec/method.md`
//! section 5), shared by every composition agent and by the SAC baseline.
//!
//! A composition agent has `n = d` primitives; primitive `i` is trained on the
//! base task `e_i`. SAC is the same learner with one head and one "feature",
//! the reward `r = phi(s') . w`: its SF is the Q function. One update
//! ([`Learner::update`]), with a mini-batch `(s, f, a, s', terminal)`
//! (`f = phi(s')` or `r`), in this order:
//!
//! ```text
//! 1. targets      a'_i = mu_i(s')  (reference; or a sample tanh(mu_i + sigma_i eps))
//!                 y_i  = f + gamma (1 - terminal) [min_t target-psi^t_i(s', a'_i) (- alpha_i log pi_i(a'_i|s'))]
//! 2. SF loss      L_sf = mean_{b, i, f} (psi^t(s, a)_{i f} - y_{i f})^2,  for each twin t
//!                 Adam step of both twins, then target <- tau online + (1 - tau) target
//! 3. policy loss  a_i  = tanh(mu_i(s) + sigma_i(s) eps)                   reparameterised
//!                 L_pi = mean_{b, i} [alpha_i log pi_i(a_i|s) - min_t psi^t_i(s, a_i) . e_i]
//!                 on the SFs just stepped (as the reference); Adam step of the policy
//! 4. temperature  L_alpha = -mean_{b, i} log_alpha_i (log pi_i(a_i|s) + target_entropy)
//!                 with the log pi of step 3; Adam step of log_alpha
//! ```
//!
//! with `log pi = sum_k [-eps_k^2 / 2 - log sigma_k - log(2 pi) / 2 - log(1 - a_k^2 + 1e-6)]`.
//! Every head goes through the networks at once (`passes.rs`); timeouts are not
//! terminal (the replay buffer's business). The reference soft-updates the
//! targets at the start of each update, before the SF step; doing it right
//! after the SF step gives the same sequence of target networks.
//!
//! One file per concept: `targets.rs` (step 1), `critic.rs` (step 2's loss and
//! gradients), `policy.rs` (step 3), `temperature.rs` (step 4) and `passes.rs`
//! (the forward and backward passes they are built from). The gradients are
//! written out by hand and checked against candle's autograd on
//! [`crate::learning::nets`]' modules (`tests.rs`).

mod critic;
mod passes;
mod policy;
mod targets;
mod temperature;

pub use critic::SfLoss;
pub use passes::CHUNK_ROWS;
pub use policy::PolicyLoss;
pub use temperature::TemperatureLoss;

use crate::learning::adam::{Adam, AdamParams};
use crate::learning::kernels;
use crate::learning::nets::{role, stream, GaussianPolicy, PolicyGrads, SfGrads, TwinSf};
use candle_core::{Result, Var};
use sfcomp_core::arch::Arch;

/// Keeps `log(1 - a^2 + eps)` finite where `tanh` saturates (`spec/method.md` section 5).
const LOG_PI_EPS: f32 = 1e-6;
/// `log(2 pi) / 2`, the Gaussian's normalising constant.
const HALF_LOG_2PI: f32 = 0.918_938_5;

/// Which action the SF target bootstraps with at `s'`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetAction {
    /// The head's mean `mu_i(s')` (the reference's composition agents).
    Mean,
    /// A sample `tanh(mu_i + sigma_i eps)` (the paper's Upsilon; SAC).
    Sample,
}

/// Sizes and hyper-parameters of a [`Learner`].
#[derive(Clone, Debug, PartialEq)]
pub struct LearnerConfig {
    /// Observation size S.
    pub obs_dim: usize,
    /// Action size A.
    pub act_dim: usize,
    /// Policy heads n (= d for composition agents, 1 for SAC).
    pub heads: usize,
    /// Features per head d (1 for SAC: the reward).
    pub features: usize,
    /// Discount.
    pub gamma: f32,
    /// Polyak rate of the target networks.
    pub tau: f32,
    /// Adam of the SF (Q) networks.
    pub sf_adam: AdamParams,
    /// Adam of the policy.
    pub policy_adam: AdamParams,
    /// Adam of the temperatures.
    pub alpha_adam: AdamParams,
    /// Initial `log alpha` of every head.
    pub init_log_alpha: f32,
    /// Entropy target of every head (`-A` by default).
    pub target_entropy: f32,
    /// Bootstrap action.
    pub target_action: TargetAction,
    /// Subtract `alpha_i log pi_i(a'_i|s')` in the target (needs `Sample`).
    pub target_entropy_bonus: bool,
    /// Step the temperatures toward the entropy target (false: they stay at `init_log_alpha`).
    pub entropy_tuning: bool,
    /// Dropout after each hidden Linear of the SF nets (0 = off).
    pub dropout: f32,
    /// The networks' LayerNorm and activation switches.
    pub arch: Arch,
    /// Seed of the initial weights (one stream per network, see
    /// [`crate::learning::nets::stream`]) and of the learner's noise.
    pub seed: u64,
}

/// A mini-batch, row-major arrays of `B` rows.
#[derive(Clone, Copy, Debug)]
pub struct BatchRef<'a> {
    /// `s`, `[B, S]`.
    pub obs: &'a [f32],
    /// `a`, `[B, A]`.
    pub act: &'a [f32],
    /// What the SFs accumulate: `phi(s')` `[B, d]` (or the reward `[B, 1]` for SAC).
    pub feat: &'a [f32],
    /// `s'`, `[B, S]`.
    pub next_obs: &'a [f32],
    /// 1 for a terminal transition (failure), else 0. `[B]`.
    pub terminal: &'a [f32],
    /// Prioritised replay's importance weight of each row `[B]` (`None`: all 1).
    pub weights: Option<&'a [f32]>,
}

impl BatchRef<'_> {
    /// Rows `B`.
    pub fn len(&self) -> usize {
        self.terminal.len()
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// What one update measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// SF (Q) loss, mean of the two twins' MSE.
    pub loss_sf: f32,
    /// Policy loss.
    pub loss_policy: f32,
    /// Temperature loss.
    pub loss_alpha: f32,
    /// Mean temperature over heads (before this update's step).
    pub alpha: f32,
    /// Mean policy entropy estimate `-log pi` over the batch and heads.
    pub entropy: f32,
    /// Mean of the SF targets.
    pub target_mean: f32,
}

impl UpdateStats {
    /// What one update reports: its three losses, the temperatures `alpha`
    /// it used, the policy's entropy and the mean of the SF targets `y`.
    fn of(loss_sf: f32, pi: &PolicyLoss, loss_alpha: f32, alpha: &[f32], y: &[f32]) -> Self {
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        Self {
            loss_sf,
            loss_policy: pi.loss,
            loss_alpha,
            alpha: mean(alpha),
            entropy: pi.entropy,
            target_mean: mean(y),
        }
    }
}

/// Policy, twin SFs, their targets, temperatures and optimisers.
#[derive(Debug)]
pub struct Learner {
    /// Sizes and hyper-parameters.
    pub cfg: LearnerConfig,
    /// The primitives.
    pub policy: GaussianPolicy,
    /// Online twin SF (Q) networks.
    pub sf: TwinSf,
    /// Polyak-averaged copies of `sf`.
    pub sf_target: TwinSf,
    /// `log alpha` per head.
    pub log_alpha: Vec<f32>,
    /// Optimiser of both SF twins.
    pub opt_sf: Adam,
    /// Optimiser of the policy.
    pub opt_policy: Adam,
    /// Optimiser of `log_alpha`.
    pub opt_alpha: Adam,
    /// Updates done.
    pub updates: u64,
    /// The last update's TD error per row (with importance weights only):
    /// prioritised replay's new priorities.
    pub td_errors: Vec<f32>,
}

fn sizes(vars: &[&Var]) -> Vec<usize> {
    vars.iter().map(|v| v.elem_count()).collect()
}

impl Learner {
    /// Freshly initialised networks (targets equal to the online SFs), zero
    /// optimiser state, `log alpha = init_log_alpha`. The policy and the twins
    /// draw from their own streams of `cfg.seed` ([`stream`]).
    ///
    /// # Errors
    /// candle's.
    pub fn new(cfg: LearnerConfig) -> Result<Self> {
        kernels::prime_allocator();
        let (s, a, n) = (cfg.obs_dim, cfg.act_dim, cfg.heads);
        let policy = GaussianPolicy::new(s, a, n, cfg.arch.policy, stream(cfg.seed, role::POLICY))?;
        let sf = TwinSf::new(
            s,
            a,
            n,
            cfg.features,
            cfg.arch.sf,
            stream(cfg.seed, role::SF),
        )?;
        let sf_target = sf.deep_clone()?;
        let opt_sf = Adam::new(cfg.sf_adam, &sizes(&sf.vars()));
        let opt_policy = Adam::new(cfg.policy_adam, &sizes(&policy.vars()));
        let opt_alpha = Adam::new(cfg.alpha_adam, &[cfg.heads]);
        Ok(Self {
            log_alpha: vec![cfg.init_log_alpha; cfg.heads],
            cfg,
            policy,
            sf,
            sf_target,
            opt_sf,
            opt_policy,
            opt_alpha,
            updates: 0,
            td_errors: Vec::new(),
        })
    }

    /// Temperatures `exp(log_alpha)`.
    pub fn alpha(&self) -> Vec<f32> {
        self.log_alpha.iter().map(|l| l.exp()).collect()
    }

    /// One update on a mini-batch (see the module docs for the equations).
    ///
    /// # Errors
    /// candle's; a batch whose arrays disagree in length.
    pub fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats> {
        self.check(batch)?;
        let seed = kernels::mix64(self.cfg.seed ^ kernels::mix64(self.updates + 1));
        let noise = Noise::from_seed(&self.cfg, batch.len(), seed);
        // Both losses and the targets' entropy term use the temperature before this
        // update's step.
        let alpha = self.alpha();

        let y = self.targets(batch, &noise.target, seed)?;
        let sf = self.sf_loss(batch, &y, seed)?;
        self.step_sf(&sf.grads)?;
        self.td_errors = sf.row_errors;

        // After the SF step, as the reference: the policy follows the SFs just fitted.
        let pi = self.policy_loss(batch, &noise.policy, seed)?;
        self.step_policy(&pi.grads)?;

        let temp = self.temperature_loss(&pi.log_pi);
        if self.cfg.entropy_tuning {
            self.step_alpha(&temp.grad);
        }

        self.updates += 1;
        Ok(UpdateStats::of(sf.loss, &pi, temp.loss, &alpha, &y))
    }

    /// Adam on both SF twins and, in the same pass, Polyak averaging of their targets.
    ///
    /// # Errors
    /// candle's.
    pub fn step_sf(&mut self, grads: &[SfGrads; 2]) -> Result<()> {
        self.opt_sf.step_vars_polyak(
            &self.sf.with_grads(grads),
            &self.sf_target.vars(),
            self.cfg.tau,
        )
    }

    /// Adam on the policy.
    ///
    /// # Errors
    /// candle's.
    pub fn step_policy(&mut self, grads: &PolicyGrads) -> Result<()> {
        self.opt_policy.step_vars(&self.policy.with_grads(grads))
    }

    /// Adam on `log_alpha`.
    pub fn step_alpha(&mut self, grad: &[f32]) {
        let mut la = vec![std::mem::take(&mut self.log_alpha)];
        self.opt_alpha.step_slices(&mut la, &[grad.to_vec()]);
        self.log_alpha = la.pop().unwrap_or_default();
    }

    /// The gradients of the three losses, all at the current parameters with
    /// the given noise (nothing is changed). [`Learner::update`] computes the
    /// policy's after the SF step instead; this is the one-point view that the
    /// gradient checks compare with autograd.
    ///
    /// # Errors
    /// candle's; a batch whose arrays disagree in length.
    pub fn gradients(&self, batch: &BatchRef<'_>, noise: &Noise) -> Result<Gradients> {
        self.check(batch)?;
        let c = &self.cfg;
        if noise.policy.len() != batch.len() * c.heads * c.act_dim
            || noise.target.len() != noise.policy.len()
        {
            return Err(candle_core::Error::Msg(
                "learner: noise of the wrong size".into(),
            ));
        }
        let alpha = self.alpha();
        let y = self.targets(batch, &noise.target, noise.seed)?;
        let sf = self.sf_loss(batch, &y, noise.seed)?;
        let pi = self.policy_loss(batch, &noise.policy, noise.seed)?;
        let temp = self.temperature_loss(&pi.log_pi);
        let stats = UpdateStats::of(sf.loss, &pi, temp.loss, &alpha, &y);
        Ok(Gradients {
            sf: sf.grads,
            policy: pi.grads,
            log_alpha: temp.grad,
            stats,
        })
    }

    /// Checks that the batch's arrays agree with each other and with the sizes.
    fn check(&self, batch: &BatchRef<'_>) -> Result<()> {
        let c = &self.cfg;
        let (b, d, a, sd) = (batch.len(), c.features, c.act_dim, c.obs_dim);
        let ok = batch.obs.len() == b * sd
            && batch.next_obs.len() == b * sd
            && batch.act.len() == b * a
            && batch.feat.len() == b * d
            && batch.weights.is_none_or(|w| w.len() == b)
            && b > 0;
        if ok {
            Ok(())
        } else {
            Err(candle_core::Error::Msg(format!(
                "learner: inconsistent batch (B = {b}, S = {sd}, A = {a}, d = {d})"
            )))
        }
    }
}

/// The random numbers of one update.
#[derive(Clone, Debug, PartialEq)]
pub struct Noise {
    /// `eps` of the policy's reparameterised samples, `[B, n, A]`.
    pub policy: Vec<f32>,
    /// `eps` of sampled bootstrap actions, `[B, n, A]`.
    pub target: Vec<f32>,
    /// Seed of the dropout masks.
    pub seed: u64,
}

impl Noise {
    /// The noise of a batch of `b` rows drawn from `seed`.
    pub fn from_seed(cfg: &LearnerConfig, b: usize, seed: u64) -> Self {
        let n = b * cfg.heads * cfg.act_dim;
        Self {
            policy: kernels::normals(n, seed ^ 0xE5),
            target: if cfg.target_action == TargetAction::Sample {
                kernels::normals(n, seed ^ 0x7A)
            } else {
                vec![0.0; n]
            },
            seed,
        }
    }
}

/// Gradients of the three losses at one point (and what they measured).
#[derive(Clone, Debug)]
pub struct Gradients {
    /// SF (Q) twins.
    pub sf: [SfGrads; 2],
    /// Policy.
    pub policy: PolicyGrads,
    /// `log alpha` per head.
    pub log_alpha: Vec<f32>,
    /// Losses and statistics.
    pub stats: UpdateStats,
}

#[cfg(test)]
mod tests;
