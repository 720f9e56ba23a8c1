//! The learner: soft policy iteration on successor features (`spec/method.md`
//! section 5), shared by every composition agent and by the SAC baseline.
//!
//! A composition agent has `n = d` primitives; primitive `i` is trained on the
//! base task `e_i`. SAC is the same learner with one head and one "feature",
//! the reward `r = phi(s') . w`: its SF is the Q function. One update, with a
//! mini-batch `(s, f, a, s', terminal)` (`f = phi(s')` or `r`):
//!
//! ```text
//! a'_i   = mu_i(s')  (reference; or a sample tanh(mu_i + sigma_i eps))         every head at once
//! y_i    = f + gamma (1 - terminal) [min_t target-psi^t_i(s', a'_i) (- alpha_i log pi_i(a'_i|s'))]
//! L_sf   = mean_{b, i, f} (psi^t(s, a)_{i f} - y_{i f})^2,  for each twin t
//! a_i    = tanh(mu_i(s) + sigma_i(s) eps)                                       reparameterised
//! L_pi   = mean_{b, i} [alpha_i log pi_i(a_i|s) - min_t psi^t_i(s, a_i) . e_i]
//! L_alpha = -mean_{b, i} log_alpha_i (log pi_i(a_i|s) + target_entropy)
//! Adam on each loss, then target <- tau online + (1 - tau) target
//! ```
//!
//! with `log pi = sum_k [-eps_k^2 / 2 - log sigma_k - log(2 pi) / 2 - log(1 - a_k^2 + 1e-6)]`.
//! Both losses are computed with the networks as they were before this update
//! (as the reference does); timeouts are not terminal (the replay buffer's business).
//!
//! All heads go through the networks in one pass: the `n B` (head, state) pairs
//! are cut into chunks of [`CHUNK_ROWS`] rows that run in parallel, each through
//! every layer while its activations are in cache (no loop over heads, no
//! `[n B, 128]` arrays in memory). Matrix products are candle's; the elementwise
//! parts of each layer (bias, dropout, LayerNorm, activation and their
//! derivatives) are the fused kernels of [`crate::learning::kernels`].
//! The gradients are written out by hand and checked against candle's autograd
//! on [`crate::learning::nets`]' modules (tests below).

use crate::learning::adam::{Adam, AdamParams};
use crate::learning::kernels::{
    self, bias_silu_fwd, col_sums, ln_relu_bwd, ln_relu_fwd, row, row_dot, silu_bwd, tensor,
    with_f32, with_f32_2, Dropout, GradIn, LnCache, LnParams, PreAct, Row,
};
use crate::learning::nets::{values, GaussianPolicy, SfNet, TwinSf};
use candle_core::{Result, Tensor, Var};
use rayon::prelude::*;
use sfcomp_core::nets::{LOG_STD_MAX, LOG_STD_MIN};

const H: usize = kernels::H;
const LOG_PI_EPS: f32 = 1e-6;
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
    /// Dropout after each hidden Linear of the SF nets (0 = off).
    pub dropout: f32,
    /// Seed of the initial weights and of the learner's noise.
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
}

impl BatchRef<'_> {
    fn len(&self) -> usize {
        self.terminal.len()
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
}

fn sizes(vars: &[&Var]) -> Vec<usize> {
    vars.iter().map(|v| v.elem_count()).collect()
}

/// Rows per chunk of the SF passes. Each chunk runs all layers of a net for its
/// rows while they are in cache (about 256 KiB per activation array), and the
/// chunks run in parallel.
pub const CHUNK_ROWS: usize = 512;

/// The per-pass dropout of the two hidden layers of one chunk.
fn drops(p: f32, seed: u64) -> [Option<Dropout>; 2] {
    if p > 0.0 {
        [
            Some(Dropout {
                p,
                seed: kernels::mix64(seed),
            }),
            Some(Dropout {
                p,
                seed: kernels::mix64(seed ^ 0xD0),
            }),
        ]
    } else {
        [None, None]
    }
}

/// One SF net's parameters, read once per pass: the matrices as candle tensors
/// (shared, no copy), the vectors as plain values.
struct NetView {
    /// `[S + A, H]`: the input layer's weight transposed, for the kernel.
    w0_t: Vec<f32>,
    /// `[H, S]` observation columns of the input layer.
    w0_obs: Tensor,
    /// `[A, H]`: the action columns transposed.
    w_act_t: Vec<f32>,
    obs_dim: usize,
    act_dim: usize,
    w3: Tensor,
    w6: Tensor,
    b0: Row,
    g1: Row,
    be1: Row,
    b3: Row,
    g4: Row,
    be4: Row,
    b6: Vec<f32>,
    w6_vals: Vec<f32>,
    features: usize,
}

impl NetView {
    fn of(net: &SfNet) -> Result<Self> {
        let (s, a) = (net.obs_dim, net.act_dim);
        let w0_act = net.fc0.weight.narrow(1, s, a)?;
        Ok(Self {
            w0_t: kernels::to_vec(&net.fc0.weight.t()?)?,
            w0_obs: net.fc0.weight.narrow(1, 0, s)?,
            w_act_t: kernels::to_vec(&w0_act.t()?)?,
            obs_dim: s,
            act_dim: a,
            w3: net.fc3.weight.as_tensor().clone(),
            w6: net.fc6.weight.as_tensor().clone(),
            b0: row(&values(&net.fc0.bias)?)?,
            g1: row(&values(&net.ln1.weight)?)?,
            be1: row(&values(&net.ln1.bias)?)?,
            b3: row(&values(&net.fc3.bias)?)?,
            g4: row(&values(&net.ln4.weight)?)?,
            be4: row(&values(&net.ln4.bias)?)?,
            b6: values(&net.fc6.bias)?,
            w6_vals: values(&net.fc6.weight)?,
            features: net.features,
        })
    }

    /// `s W_s^T` for all states `[B, H]`: the observation part of the input
    /// layer once per state, shared by the `n` heads (worth it for `n > 1`).
    fn base(&self, obs: &Tensor) -> Result<Vec<f32>> {
        kernels::to_vec(&obs.matmul(&self.w0_obs.t()?)?)
    }

    /// Row `i d + j` of the output layer and its bias: head `i`'s feature `j`.
    fn out_row(&self, i: usize, j: usize) -> Result<(Row, f32)> {
        let r = i * self.features + j;
        Ok((row(&self.w6_vals[r * H..(r + 1) * H])?, self.b6[r]))
    }
}

/// Hidden activations of one chunk (and the backward caches).
struct Hidden {
    h1: Tensor,
    c1: LnCache,
    h2: Tensor,
    c2: LnCache,
}

/// What the input layer of a chunk starts from.
#[derive(Clone, Copy)]
enum Obs<'a> {
    /// The observations `[len, S]`.
    Rows(&'a [f32]),
    /// `s W_s^T` `[len, H]`, precomputed per state ([`NetView::base`]).
    Base(&'a [f32]),
}

/// The two hidden layers for `len` rows: observation `obs[r]` with action `act[r]`.
fn hidden(
    v: &NetView,
    obs: Obs<'_>,
    act: &[f32],
    len: usize,
    drop: [Option<Dropout>; 2],
    cache: bool,
) -> Result<Hidden> {
    let pre = match obs {
        Obs::Rows(obs) => PreAct::Input {
            obs,
            obs_dim: v.obs_dim,
            act,
            act_dim: v.act_dim,
            w_t: &v.w0_t,
        },
        Obs::Base(base) => PreAct::StateAction {
            base,
            act,
            w_act: &v.w_act_t,
        },
    };
    let (h1, c1) = ln_relu_fwd(
        pre,
        len,
        LnParams {
            bias: &v.b0,
            gamma: &v.g1,
            beta: &v.be1,
        },
        drop[0],
        cache,
    );
    let h1 = tensor(h1, &[len, H])?;
    let z3 = h1.matmul(&v.w3.t()?)?;
    let (h2, c2) = with_f32(&z3, |z3| {
        ln_relu_fwd(
            PreAct::Rows(z3),
            len,
            LnParams {
                bias: &v.b3,
                gamma: &v.g4,
                beta: &v.be4,
            },
            drop[1],
            cache,
        )
    })?;
    Ok(Hidden {
        h1,
        c1: c1.unwrap_or_default(),
        h2: tensor(h2, &[len, H])?,
        c2: c2.unwrap_or_default(),
    })
}

/// `dW3` and the two LayerNorm layers' gradients (ln4 with bias 3, ln1 with bias 0).
type HiddenGrads = (Vec<f32>, kernels::LnGrads, kernels::LnGrads);

/// Backward through both hidden layers from `dL/dh2` (given by `dy`): returns
/// `dL/dz0` `[len, H]` (before the input layer's bias) and, if `param_grads`,
/// the gradients `[dW3, ln4 (bias3, gamma, beta), ln1 (bias0, gamma, beta)]`.
fn hidden_backward(
    v: &NetView,
    hid: &Hidden,
    dy: GradIn<'_>,
    len: usize,
    drop: [Option<Dropout>; 2],
    param_grads: bool,
) -> Result<(Tensor, Option<HiddenGrads>)> {
    let (dz3, g4) = with_f32(&hid.h2, |h2| {
        ln_relu_bwd(dy, h2, &hid.c2, &v.g4, len, drop[1], param_grads)
    })?;
    let dz3 = tensor(dz3, &[len, H])?;
    let dw3 = if param_grads {
        Some(kernels::to_vec(&dz3.t()?.matmul(&hid.h1)?)?)
    } else {
        None
    };
    let dh1 = dz3.matmul(&v.w3)?;
    let (dz0, g1) = with_f32_2(&dh1, &hid.h1, |dh1, h1| {
        ln_relu_bwd(
            GradIn::Rows(dh1),
            h1,
            &hid.c1,
            &v.g1,
            len,
            drop[0],
            param_grads,
        )
    })?;
    let dz0 = tensor(dz0, &[len, H])?;
    Ok((dz0, dw3.map(|w| (w, g4, g1))))
}

/// The chunks of a pass over `n` heads and `b` states: `(head, first state, states)`.
fn chunks(n: usize, b: usize) -> Vec<(usize, usize, usize)> {
    (0..n)
        .flat_map(|i| {
            (0..b)
                .step_by(CHUNK_ROWS)
                .map(move |b0| (i, b0, CHUNK_ROWS.min(b - b0)))
        })
        .collect()
}

/// The policy over a batch in parallel chunks of [`CHUNK_ROWS`] states.
struct PolicyBatch {
    /// `(first state, the chunk's observations, its pass)`.
    parts: Vec<(usize, Tensor, PolicyPass)>,
    /// `[B, nA]` means.
    mean: Vec<f32>,
    /// `[B, nA]` log-stds.
    log_std: Vec<f32>,
}

fn policy_forward_batch(p: &GaussianPolicy, obs: &[f32], b: usize) -> Result<PolicyBatch> {
    let s = p.obs_dim;
    let parts = chunks(1, b)
        .into_par_iter()
        .map(|(_, b0, len)| -> Result<(usize, Tensor, PolicyPass)> {
            let o = tensor(obs[b0 * s..(b0 + len) * s].to_vec(), &[len, s])?;
            let pass = policy_forward(p, &o)?;
            Ok((b0, o, pass))
        })
        .collect::<Result<Vec<_>>>()?;
    let mean = parts
        .iter()
        .flat_map(|(_, _, q)| q.mean.iter().copied())
        .collect();
    let log_std = parts
        .iter()
        .flat_map(|(_, _, q)| q.log_std.iter().copied())
        .collect();
    Ok(PolicyBatch {
        parts,
        mean,
        log_std,
    })
}

fn policy_backward_batch(
    p: &GaussianPolicy,
    pb: &PolicyBatch,
    dmean: &[f32],
    dls: &[f32],
) -> Result<Vec<Vec<f32>>> {
    let ha = p.heads * p.act_dim;
    let grads = pb
        .parts
        .par_iter()
        .map(|(b0, o, pass)| {
            let len = o.dims()[0];
            let r = b0 * ha..(b0 + len) * ha;
            policy_backward(p, o, pass, &dmean[r.clone()], &dls[r])
        })
        .collect::<Result<Vec<_>>>()?;
    // Sum the chunks' gradients in chunk order (deterministic).
    let mut it = grads.into_iter();
    let mut total = it.next().unwrap_or_default();
    for g in it {
        for (acc, x) in total.iter_mut().zip(&g) {
            add_into(acc, x);
        }
    }
    Ok(total)
}

/// Head `i`'s actions of states `b0 .. b0 + len` from `[B, n, A]`.
fn head_actions(act: &[f32], n: usize, a: usize, i: usize, b0: usize, len: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(len * a);
    for b in b0..b0 + len {
        let at = (b * n + i) * a;
        out.extend_from_slice(&act[at..at + a]);
    }
    out
}

fn add_into(acc: &mut [f32], x: &[f32]) {
    for (a, b) in acc.iter_mut().zip(x) {
        *a += b;
    }
}

/// Policy activations at a batch of states (and the backward caches).
struct PolicyPass {
    /// `[B, nA]` means, row-major `(b, i, k)`.
    mean: Vec<f32>,
    /// `[B, nA]` log-stds.
    log_std: Vec<f32>,
    /// `tanh` outputs of the log-std half before the clamp (for the clamp mask).
    ls_raw: Vec<f32>,
    h1: Tensor,
    pre1: Vec<f32>,
    h2: Tensor,
    pre2: Vec<f32>,
}

fn policy_forward(p: &GaussianPolicy, obs: &Tensor) -> Result<PolicyPass> {
    let hd = sfcomp_core::nets::POLICY_HIDDEN;
    let b = obs.dims()[0];
    let ha = p.heads * p.act_dim;
    let (b1, b2, b3) = (
        values(&p.fc1.bias)?,
        values(&p.fc2.bias)?,
        values(&p.fc3.bias)?,
    );
    let z1 = obs.matmul(&p.fc1.weight.t()?)?;
    let (h1, pre1) = with_f32(&z1, |z| bias_silu_fwd(z, &b1, hd))?;
    let h1 = tensor(h1, &[b, hd])?;
    let z2 = h1.matmul(&p.fc2.weight.t()?)?;
    let (h2, pre2) = with_f32(&z2, |z| bias_silu_fwd(z, &b2, hd))?;
    let h2 = tensor(h2, &[b, hd])?;
    let z3 = kernels::to_vec(&h2.matmul(&p.fc3.weight.t()?)?)?;
    let mut mean = vec![0.0; b * ha];
    let mut log_std = vec![0.0; b * ha];
    let mut ls_raw = vec![0.0; b * ha];
    for r in 0..b {
        for j in 0..ha {
            mean[r * ha + j] = (z3[r * 2 * ha + j] + b3[j]).tanh();
            let t = (z3[r * 2 * ha + ha + j] + b3[ha + j]).tanh();
            ls_raw[r * ha + j] = t;
            log_std[r * ha + j] = t.clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
    }
    Ok(PolicyPass {
        mean,
        log_std,
        ls_raw,
        h1,
        pre1,
        h2,
        pre2,
    })
}

/// Gradients of the six policy parameters from `dL/dmean`, `dL/dlog_std` `[B, nA]`.
fn policy_backward(
    p: &GaussianPolicy,
    obs: &Tensor,
    pass: &PolicyPass,
    dmean: &[f32],
    dls: &[f32],
) -> Result<Vec<Vec<f32>>> {
    let hd = sfcomp_core::nets::POLICY_HIDDEN;
    let b = obs.dims()[0];
    let ha = p.heads * p.act_dim;
    let mut dz3 = vec![0.0; b * 2 * ha];
    for r in 0..b {
        for j in 0..ha {
            let m = pass.mean[r * ha + j];
            dz3[r * 2 * ha + j] = dmean[r * ha + j] * (1.0 - m * m);
            let t = pass.ls_raw[r * ha + j];
            let inside = (LOG_STD_MIN..=LOG_STD_MAX).contains(&t);
            dz3[r * 2 * ha + ha + j] = if inside {
                dls[r * ha + j] * (1.0 - t * t)
            } else {
                0.0
            };
        }
    }
    let db3 = col_sums(&dz3, 2 * ha);
    let dz3 = tensor(dz3, &[b, 2 * ha])?;
    let dw3 = kernels::to_vec(&dz3.t()?.matmul(&pass.h2)?)?;
    let dh2 = dz3.matmul(p.fc3.weight.as_tensor())?;
    let (dz2, db2) = with_f32(&dh2, |d| silu_bwd(d, &pass.pre2, hd))?;
    let dz2 = tensor(dz2, &[b, hd])?;
    let dw2 = kernels::to_vec(&dz2.t()?.matmul(&pass.h1)?)?;
    let dh1 = dz2.matmul(p.fc2.weight.as_tensor())?;
    let (dz1, db1) = with_f32(&dh1, |d| silu_bwd(d, &pass.pre1, hd))?;
    let dz1 = tensor(dz1, &[b, hd])?;
    let dw1 = kernels::to_vec(&dz1.t()?.matmul(obs)?)?;
    Ok(vec![dw1, db1, dw2, db2, dw3, db3])
}

/// Sampled actions `tanh(mu + sigma eps)` and `log pi` per (state, head).
fn sample(mean: &[f32], log_std: &[f32], eps: &[f32], a: usize) -> (Vec<f32>, Vec<f32>) {
    let act: Vec<f32> = mean
        .iter()
        .zip(log_std)
        .zip(eps)
        .map(|((m, ls), e)| (m + ls.exp() * e).tanh())
        .collect();
    let logp = act
        .chunks_exact(a)
        .zip(log_std.chunks_exact(a).zip(eps.chunks_exact(a)))
        .map(|(ak, (lk, ek))| {
            ak.iter()
                .zip(lk.iter().zip(ek))
                .map(|(av, (l, e))| {
                    -0.5 * e * e - l - HALF_LOG_2PI - (1.0 - av * av + LOG_PI_EPS).ln()
                })
                .sum()
        })
        .collect();
    (act, logp)
}

impl Learner {
    /// Freshly initialised networks (targets equal to the online SFs), zero
    /// optimiser state, `log alpha = init_log_alpha`.
    ///
    /// # Errors
    /// candle's.
    pub fn new(cfg: LearnerConfig) -> Result<Self> {
        kernels::prime_allocator();
        let policy = GaussianPolicy::new(cfg.obs_dim, cfg.act_dim, cfg.heads, cfg.seed)?;
        let sf = TwinSf::new(
            cfg.obs_dim,
            cfg.act_dim,
            cfg.heads,
            cfg.features,
            cfg.seed.wrapping_add(1),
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
        })
    }

    /// Temperatures `exp(log_alpha)`.
    pub fn alpha(&self) -> Vec<f32> {
        self.log_alpha.iter().map(|l| l.exp()).collect()
    }

    /// The SF targets `y`, `[B, n d]` (row `b`, head `i`, feature `f` at `b n d + i d + f`),
    /// with `eps` `[B, n, A]` the noise of sampled bootstrap actions (unused for `Mean`)
    /// and `seed` that of the target nets' dropout.
    ///
    /// # Errors
    /// candle's.
    pub fn targets(&self, batch: &BatchRef<'_>, eps: &[f32], seed: u64) -> Result<Vec<f32>> {
        let c = &self.cfg;
        let (b, n, d, a, sd) = (batch.len(), c.heads, c.features, c.act_dim, c.obs_dim);
        let pass = policy_forward_batch(&self.policy, batch.next_obs, b)?;
        let (act2, logp2) = match c.target_action {
            TargetAction::Mean => (pass.mean.clone(), vec![0.0; b * n]),
            TargetAction::Sample => sample(&pass.mean, &pass.log_std, eps, a),
        };
        let views = [
            NetView::of(&self.sf_target.nets[0])?,
            NetView::of(&self.sf_target.nets[1])?,
        ];
        let s2v = batch.next_obs;
        let bases = if n > 1 {
            let s2 = tensor(s2v.to_vec(), &[b, sd])?;
            Some([views[0].base(&s2)?, views[1].base(&s2)?])
        } else {
            None
        };
        // Every (head, state) pair at once, in parallel chunks: head i's bootstrap
        // action through both target nets, head i's block of d features, twin minimum.
        let parts = chunks(n, b)
            .into_par_iter()
            .enumerate()
            .map(|(ci, (i, b0, len))| -> Result<(usize, usize, Vec<f32>)> {
                let act = head_actions(&act2, n, a, i, b0, len);
                let mut best: Option<Vec<f32>> = None;
                for (t, v) in views.iter().enumerate() {
                    let drop = drops(
                        c.dropout,
                        seed ^ kernels::mix64((ci * 2 + t) as u64 + 0x100),
                    );
                    let obs = match &bases {
                        Some(bs) => Obs::Base(&bs[t][b0 * H..(b0 + len) * H]),
                        None => Obs::Rows(&s2v[b0 * sd..(b0 + len) * sd]),
                    };
                    let hid = hidden(v, obs, &act, len, drop, false)?;
                    let out = if d == 1 {
                        // One output (SAC's Q): a dot product per row, no matrix product.
                        let (w, bias) = v.out_row(i, 0)?;
                        with_f32(&hid.h2, |h2| row_dot(h2, &w, bias))?
                    } else {
                        let w6 = v.w6.narrow(0, i * d, d)?;
                        let out = kernels::to_vec(&hid.h2.matmul(&w6.t()?)?)?;
                        let bias = &v.b6[i * d..(i + 1) * d];
                        out.chunks_exact(d)
                            .flat_map(|r| r.iter().zip(bias).map(|(x, y)| x + y))
                            .collect::<Vec<f32>>()
                    };
                    best = Some(match best {
                        None => out,
                        Some(prev) => prev.iter().zip(&out).map(|(x, y)| x.min(*y)).collect(),
                    });
                }
                Ok((i, b0, best.unwrap_or_default()))
            })
            .collect::<Result<Vec<_>>>()?;
        let alpha = self.alpha();
        let mut y = vec![0.0; b * n * d];
        for (i, b0, next) in parts {
            for (j, row) in next.chunks_exact(d).enumerate() {
                let bi = b0 + j;
                // Bootstrap through timeouts: only a failure (terminal = 1) cuts the sum.
                let disc = c.gamma * (1.0 - batch.terminal[bi]);
                let bonus = if c.target_entropy_bonus {
                    alpha[i] * logp2[bi * n + i]
                } else {
                    0.0
                };
                for (f, nv) in row.iter().enumerate() {
                    y[(bi * n + i) * d + f] = batch.feat[bi * d + f] + disc * (nv - bonus);
                }
            }
        }
        Ok(y)
    }

    /// The SF loss of one twin against `y` `[B, n d]` and its gradients (in
    /// [`SfNet::vars`] order), with dropout `drop` (seeds per chunk derived from it).
    fn sf_grads(
        net: &SfNet,
        batch: &BatchRef<'_>,
        obs: &Tensor,
        y: &[f32],
        drop: [Option<Dropout>; 2],
    ) -> Result<(f32, Vec<Vec<f32>>)> {
        let b = batch.len();
        let (s, a) = (net.obs_dim, net.act_dim);
        let nd = net.heads * net.features;
        let v = NetView::of(net)?;
        let obs_v = batch.obs;
        let scale = 2.0 / (b * nd) as f32;
        let parts = chunks(1, b)
            .into_par_iter()
            .enumerate()
            .map(|(ci, (_, b0, len))| -> Result<(f64, Vec<Vec<f32>>)> {
                let drop = drop.map(|d| {
                    d.map(|d| Dropout {
                        seed: kernels::mix64(d.seed ^ ci as u64),
                        ..d
                    })
                });
                let act = &batch.act[b0 * a..(b0 + len) * a];
                let hid = hidden(
                    &v,
                    Obs::Rows(&obs_v[b0 * s..(b0 + len) * s]),
                    act,
                    len,
                    drop,
                    true,
                )?;
                let yc = &y[b0 * nd..(b0 + len) * nd];
                let mut loss = 0.0f64;
                let (dz0, g, dw6, db6) = if nd == 1 {
                    // One output (SAC's Q): dot products and a rank-1 gradient per
                    // row, fused, instead of three matrix products with a dimension of 1.
                    let (w, bias) = v.out_row(0, 0)?;
                    let (dpsi, dw6) = with_f32(&hid.h2, |h2| {
                        kernels::mse_row_dot(h2, &w, bias, yc, scale, &mut loss)
                    })?;
                    let db6 = vec![kernels::sum(&dpsi)];
                    let (dz0, g) = hidden_backward(
                        &v,
                        &hid,
                        GradIn::Scalar { dq: &dpsi, w: &w },
                        len,
                        drop,
                        true,
                    )?;
                    (dz0, g, dw6, db6)
                } else {
                    let psi = kernels::to_vec(&hid.h2.matmul(&v.w6.t()?)?)?;
                    let dpsi: Vec<f32> = psi
                        .iter()
                        .zip(yc)
                        .enumerate()
                        .map(|(j, (p, t))| {
                            let e = p + v.b6[j % nd] - t;
                            loss += f64::from(e * e);
                            scale * e
                        })
                        .collect();
                    let db6 = col_sums(&dpsi, nd);
                    let dpsi = tensor(dpsi, &[len, nd])?;
                    let dw6 = kernels::to_vec(&dpsi.t()?.matmul(&hid.h2)?)?;
                    let dh2 = dpsi.matmul(&v.w6)?;
                    let (dz0, g) = with_f32(&dh2, |dh2| {
                        hidden_backward(&v, &hid, GradIn::Rows(dh2), len, drop, true)
                    })??;
                    (dz0, g, dw6, db6)
                };
                let (dw3, g4, g1) = g.ok_or_else(|| candle_core::Error::Msg("no grads".into()))?;
                let obs_c = obs.narrow(0, b0, len)?;
                let x = Tensor::cat(&[&obs_c, &tensor(act.to_vec(), &[len, a])?], 1)?;
                let dw0 = kernels::to_vec(&dz0.t()?.matmul(&x)?)?;
                Ok((
                    loss,
                    vec![
                        dw0, g1.bias, g1.gamma, g1.beta, dw3, g4.bias, g4.gamma, g4.beta, dw6, db6,
                    ],
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        // Sum the chunks' partial gradients in chunk order (deterministic).
        let mut total: Option<Vec<Vec<f32>>> = None;
        let mut loss = 0.0f64;
        for (l, g) in parts {
            loss += l;
            match total.as_mut() {
                None => total = Some(g),
                Some(t) => {
                    for (acc, x) in t.iter_mut().zip(&g) {
                        add_into(acc, x);
                    }
                }
            }
        }
        let grads = total.unwrap_or_default();
        debug_assert_eq!(grads.first().map(Vec::len), Some(H * (s + a)));
        Ok(((loss / (b * nd) as f64) as f32, grads))
    }

    /// The policy's SF objective: for every (state, head) the min-twin value
    /// `q = min_t psi^t_i(s, a_i) . e_i` `[B, n]` and `dL/da` `[B, n, A]` of
    /// `L = -mean q` (the gradient goes to the smaller twin, twin 1 on a tie).
    fn policy_q(&self, obs: &Tensor, act: &[f32], seed: u64) -> Result<(Vec<f32>, Vec<f32>)> {
        let c = &self.cfg;
        let (b, n, a) = (obs.dims()[0], c.heads, c.act_dim);
        let views = [
            NetView::of(&self.sf.nets[0])?,
            NetView::of(&self.sf.nets[1])?,
        ];
        let obs_v = kernels::to_vec(obs)?;
        let bases = if n > 1 {
            Some([views[0].base(obs)?, views[1].base(obs)?])
        } else {
            None
        };
        let inv = 1.0 / (n * b) as f32;
        let parts = chunks(n, b)
            .into_par_iter()
            .enumerate()
            .map(
                |(ci, (i, b0, len))| -> Result<(usize, usize, Vec<f32>, Vec<f32>)> {
                    let act_c = head_actions(act, n, a, i, b0, len);
                    let mut fw = Vec::with_capacity(2);
                    for (t, v) in views.iter().enumerate() {
                        let drop = drops(
                            c.dropout,
                            seed ^ kernels::mix64((ci * 2 + t) as u64 + 0x200),
                        );
                        let o = match &bases {
                            Some(bs) => Obs::Base(&bs[t][b0 * H..(b0 + len) * H]),
                            None => Obs::Rows(&obs_v[b0 * c.obs_dim..(b0 + len) * c.obs_dim]),
                        };
                        let hid = hidden(v, o, &act_c, len, drop, true)?;
                        // Row (i d + i) of the output layer: head i's value of its own task e_i.
                        let (w, bias) = v.out_row(i, i)?;
                        let q = with_f32(&hid.h2, |h2| row_dot(h2, &w, bias))?;
                        fw.push((hid, q, drop));
                    }
                    let q: Vec<f32> = fw[0]
                        .1
                        .iter()
                        .zip(&fw[1].1)
                        .map(|(x, y)| x.min(*y))
                        .collect();
                    let mut da = vec![0.0f32; len * a];
                    for (t, (hid, qt, drop)) in fw.iter().enumerate() {
                        let other = &fw[1 - t].1;
                        let dq: Vec<f32> = qt
                            .iter()
                            .zip(other)
                            .map(|(x, y)| {
                                let mine = if t == 0 { x <= y } else { x < y };
                                if mine {
                                    -inv
                                } else {
                                    0.0
                                }
                            })
                            .collect();
                        let v = &views[t];
                        let (w, _) = v.out_row(i, i)?;
                        let (dz0, _) = hidden_backward(
                            v,
                            hid,
                            GradIn::Scalar { dq: &dq, w: &w },
                            len,
                            *drop,
                            false,
                        )?;
                        // dL/da = dz0 W_a (A columns: dot products, no matrix product).
                        with_f32(&dz0, |dz0| kernels::add_row_dots(dz0, &v.w_act_t, &mut da))?;
                    }
                    Ok((i, b0, q, da))
                },
            )
            .collect::<Result<Vec<_>>>()?;
        let mut q = vec![0.0f32; b * n];
        let mut da = vec![0.0f32; b * n * a];
        for (i, b0, qc, dac) in parts {
            for j in 0..qc.len() {
                let bi = b0 + j;
                q[bi * n + i] = qc[j];
                da[(bi * n + i) * a..(bi * n + i + 1) * a]
                    .copy_from_slice(&dac[j * a..(j + 1) * a]);
            }
        }
        Ok((q, da))
    }

    /// One update on a mini-batch (see the module docs): gradients of all three
    /// losses at the current networks, then the optimiser steps and Polyak averaging.
    ///
    /// # Errors
    /// candle's; a batch whose arrays disagree in length.
    pub fn update(&mut self, batch: &BatchRef<'_>) -> Result<UpdateStats> {
        let seed = kernels::mix64(self.cfg.seed ^ kernels::mix64(self.updates + 1));
        let g = self.gradients(batch, &Noise::from_seed(&self.cfg, batch.len(), seed))?;
        self.apply(&g)?;
        Ok(g.stats)
    }

    /// Applies `g`: Adam on the SFs, the policy and the temperatures, then Polyak.
    ///
    /// # Errors
    /// candle's.
    pub fn apply(&mut self, g: &Gradients) -> Result<()> {
        self.updates += 1;
        // Adam on the SFs and Polyak averaging of their targets in one pass.
        self.opt_sf.step_vars_polyak(
            &self.sf.vars(),
            &g.sf,
            &self.sf_target.vars(),
            self.cfg.tau,
        )?;
        self.opt_policy.step_vars(&self.policy.vars(), &g.policy)?;
        let mut la = vec![std::mem::take(&mut self.log_alpha)];
        self.opt_alpha
            .step_slices(&mut la, std::slice::from_ref(&g.log_alpha));
        self.log_alpha = la.pop().unwrap_or_default();
        Ok(())
    }

    /// The gradients of the three losses at the current parameters, with the
    /// given noise (nothing is changed).
    ///
    /// # Errors
    /// candle's; a batch whose arrays disagree in length.
    pub fn gradients(&self, batch: &BatchRef<'_>, noise: &Noise) -> Result<Gradients> {
        let c = self.cfg.clone();
        let (b, n, d, a, sd) = (batch.len(), c.heads, c.features, c.act_dim, c.obs_dim);
        let ok = batch.obs.len() == b * sd
            && batch.next_obs.len() == b * sd
            && batch.act.len() == b * a
            && batch.feat.len() == b * d
            && b > 0;
        if !ok {
            return Err(candle_core::Error::Msg(format!(
                "learner: inconsistent batch (B = {b}, S = {sd}, A = {a}, d = {d})"
            )));
        }
        if noise.policy.len() != b * n * a || noise.target.len() != b * n * a {
            return Err(candle_core::Error::Msg(
                "learner: noise of the wrong size".into(),
            ));
        }
        let seed = noise.seed;
        let alpha = self.alpha();

        // ---- SF targets (no gradient) ----
        let y = self.targets(batch, &noise.target, seed)?;
        let target_mean = y.iter().sum::<f32>() / y.len() as f32;

        // ---- SF loss of each twin against the same target ----
        let obs = tensor(batch.obs.to_vec(), &[b, sd])?;
        let mut sf_grads = Vec::with_capacity(20);
        let mut loss_sf = 0.0;
        for (t, net) in self.sf.nets.iter().enumerate() {
            let (l, g) = Self::sf_grads(
                net,
                batch,
                &obs,
                &y,
                drops(c.dropout, seed ^ (0x300 + t as u64)),
            )?;
            loss_sf += 0.5 * l;
            sf_grads.extend(g);
        }

        // ---- policy loss: every head's reparameterised sample, SF evaluated on its own task e_i ----
        let pass = policy_forward_batch(&self.policy, batch.obs, b)?;
        let eps = &noise.policy;
        let (act, logp) = sample(&pass.mean, &pass.log_std, eps, a);
        let (q, da_q) = self.policy_q(&obs, &act, seed)?;
        let inv = 1.0 / (n * b) as f32;
        let mut loss_policy = 0.0f64;
        let mut entropy = 0.0f64;
        for bi in 0..b {
            for i in 0..n {
                let lp = logp[bi * n + i];
                loss_policy += f64::from(alpha[i] * lp - q[bi * n + i]);
                entropy -= f64::from(lp);
            }
        }
        let loss_policy = (loss_policy * f64::from(inv)) as f32;
        let entropy = (entropy * f64::from(inv)) as f32;
        // Through a = tanh(mu + sigma eps) and log pi (its -log sigma and tanh terms).
        let mut dmean = vec![0.0f32; b * n * a];
        let mut dls = vec![0.0f32; b * n * a];
        for bi in 0..b {
            for (i, al) in alpha.iter().enumerate() {
                let dlogp = al * inv;
                for k in 0..a {
                    let j = (bi * n + i) * a + k;
                    let av = act[j];
                    let da = da_q[j] + dlogp * 2.0 * av / (1.0 - av * av + LOG_PI_EPS);
                    let du = da * (1.0 - av * av);
                    dmean[j] = du;
                    dls[j] = du * pass.log_std[j].exp() * eps[j] - dlogp;
                }
            }
        }
        let policy_grads = policy_backward_batch(&self.policy, &pass, &dmean, &dls)?;

        // ---- temperature: log_alpha_i toward the entropy target ----
        let mut dlog_alpha = vec![0.0f32; n];
        let mut loss_alpha = 0.0f64;
        for bi in 0..b {
            for i in 0..n {
                let e = logp[bi * n + i] + c.target_entropy;
                dlog_alpha[i] -= e * inv;
                loss_alpha -= f64::from(self.log_alpha[i] * e * inv);
            }
        }

        Ok(Gradients {
            sf: sf_grads,
            policy: policy_grads,
            log_alpha: dlog_alpha,
            stats: UpdateStats {
                loss_sf,
                loss_policy,
                loss_alpha: loss_alpha as f32,
                alpha: alpha.iter().sum::<f32>() / n as f32,
                entropy,
                target_mean,
            },
        })
    }

    /// `target <- tau online + (1 - tau) target` for every SF parameter.
    ///
    /// # Errors
    /// candle's.
    pub fn polyak(&mut self) -> Result<()> {
        let tau = self.cfg.tau;
        for (t, o) in self.sf_target.vars().iter().zip(self.sf.vars()) {
            let ov = values(o)?;
            let tv: Vec<f32> = values(t)?
                .iter()
                .zip(&ov)
                .map(|(x, y)| (1.0 - tau) * x + tau * y)
                .collect();
            t.set(&tensor(tv, t.dims())?)?;
        }
        Ok(())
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

/// Gradients of one update (and what it measured).
#[derive(Clone, Debug)]
pub struct Gradients {
    /// SF (Q) twins, in [`TwinSf::vars`] order.
    pub sf: Vec<Vec<f32>>,
    /// Policy, in [`GaussianPolicy::vars`] order.
    pub policy: Vec<Vec<f32>>,
    /// `log alpha` per head.
    pub log_alpha: Vec<f32>,
    /// Losses and statistics.
    pub stats: UpdateStats,
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, D};

    fn cfg(action: TargetAction, bonus: bool) -> LearnerConfig {
        LearnerConfig {
            obs_dim: 7,
            act_dim: 2,
            heads: 3,
            features: 3,
            gamma: 0.9,
            tau: 0.005,
            sf_adam: AdamParams::default(),
            policy_adam: AdamParams::default(),
            alpha_adam: AdamParams::default(),
            init_log_alpha: -0.7,
            target_entropy: -2.0,
            target_action: action,
            target_entropy_bonus: bonus,
            dropout: 0.0,
            seed: 5,
        }
    }

    /// Random values everywhere (LayerNorm weights near 1), so no gradient is trivially zero.
    fn randomise(vars: &[&Var], seed: u64) {
        let mut rng = sfcomp_core::rng::seeded(seed);
        for v in vars {
            let n = v.elem_count();
            let ln = v.dims().len() == 1 && n == H;
            let vals: Vec<f32> = (0..n)
                .map(|_| {
                    let z = sfcomp_core::rng::normal(&mut rng);
                    if ln {
                        1.0 + 0.2 * z
                    } else {
                        0.4 * z
                    }
                })
                .collect();
            v.set(&tensor(vals, v.dims()).unwrap()).unwrap();
        }
    }

    fn learner(action: TargetAction, bonus: bool) -> Learner {
        learner_of(cfg(action, bonus))
    }

    fn learner_of(c: LearnerConfig) -> Learner {
        let l = Learner::new(c).unwrap();
        randomise(&l.policy.vars(), 1);
        randomise(&l.sf.vars(), 2);
        randomise(&l.sf_target.vars(), 3);
        l
    }

    struct Data {
        obs: Vec<f32>,
        act: Vec<f32>,
        feat: Vec<f32>,
        next_obs: Vec<f32>,
        terminal: Vec<f32>,
    }

    fn data(b: usize, c: &LearnerConfig) -> Data {
        let mut rng = sfcomp_core::rng::seeded(11);
        let mut r = |n: usize, s: f32| -> Vec<f32> {
            (0..n)
                .map(|_| s * sfcomp_core::rng::normal(&mut rng))
                .collect()
        };
        Data {
            obs: r(b * c.obs_dim, 2.0),
            act: r(b * c.act_dim, 0.5).iter().map(|x| x.tanh()).collect(),
            feat: r(b * c.features, 1.0),
            next_obs: r(b * c.obs_dim, 2.0),
            terminal: (0..b).map(|i| if i % 3 == 1 { 1.0 } else { 0.0 }).collect(),
        }
    }

    impl Data {
        fn batch(&self) -> BatchRef<'_> {
            BatchRef {
                obs: &self.obs,
                act: &self.act,
                feat: &self.feat,
                next_obs: &self.next_obs,
                terminal: &self.terminal,
            }
        }
    }

    fn t(v: &[f32], dims: &[usize]) -> Tensor {
        tensor(v.to_vec(), dims).unwrap()
    }

    fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-3);
        let err = a
            .iter()
            .zip(b)
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(
            err <= tol * scale,
            "{what}: max error {err} (scale {scale})"
        );
    }

    /// The SF targets, written with candle's modules: per head, the head's own
    /// bootstrap action through both target nets, the head's block of features.
    fn targets_with_candle(l: &Learner, d: &Data, eps: &[f32]) -> Vec<f32> {
        let c = &l.cfg;
        let (b, n, f, a) = (d.terminal.len(), c.heads, c.features, c.act_dim);
        let s2 = t(&d.next_obs, &[b, c.obs_dim]);
        let (mean, ls) = l.policy.forward(&s2).unwrap();
        let act = match c.target_action {
            TargetAction::Mean => mean.clone(),
            TargetAction::Sample => (mean + (ls.exp().unwrap() * t(eps, &[b, n, a])).unwrap())
                .unwrap()
                .tanh()
                .unwrap(),
        };
        let logp = log_pi(&act, &l.policy.forward(&s2).unwrap().1, &t(eps, &[b, n, a]));
        let logp = kernels::to_vec(&logp).unwrap();
        let alpha = l.alpha();
        let mut y = vec![0.0; b * n * f];
        for i in 0..n {
            let ai = act
                .narrow(1, i, 1)
                .unwrap()
                .squeeze(1)
                .unwrap()
                .contiguous()
                .unwrap();
            let psi = l.sf_target.forward_min(&s2, &ai).unwrap();
            let psi = kernels::to_vec(&psi.narrow(1, i * f, f).unwrap()).unwrap();
            for bi in 0..b {
                let bonus = if c.target_entropy_bonus {
                    alpha[i] * logp[bi * n + i]
                } else {
                    0.0
                };
                for k in 0..f {
                    y[(bi * n + i) * f + k] = d.feat[bi * f + k]
                        + c.gamma * (1.0 - d.terminal[bi]) * (psi[bi * f + k] - bonus);
                }
            }
        }
        y
    }

    /// `log pi` `[B, n]` of squashed samples `a = tanh(u)`, in candle ops.
    fn log_pi(a: &Tensor, ls: &Tensor, eps: &Tensor) -> Tensor {
        let gauss = ((eps.sqr().unwrap() * -0.5).unwrap() - ls).unwrap();
        let squash = ((a.sqr().unwrap().neg().unwrap() + (1.0 + f64::from(LOG_PI_EPS)))
            .unwrap()
            .log())
        .unwrap();
        ((gauss - squash).unwrap() - f64::from(HALF_LOG_2PI))
            .unwrap()
            .sum(D::Minus1)
            .unwrap()
    }

    fn check_against_autograd(action: TargetAction, bonus: bool, b: usize) {
        check_learner(learner(action, bonus), b);
    }

    /// SAC's shape: one head, one "feature" (the reward).
    fn check_sac_shape(action: TargetAction, bonus: bool, b: usize) {
        let mut c = cfg(action, bonus);
        c.heads = 1;
        c.features = 1;
        check_learner(learner_of(c), b);
    }

    fn check_learner(l: Learner, b: usize) {
        let c = l.cfg.clone();
        let (n, a, f) = (c.heads, c.act_dim, c.features);
        let d = data(b, &c);
        let mut noise = Noise::from_seed(&c, b, 77);
        // Moderate noise keeps tanh away from +-1, where log(1 - a^2 + 1e-6)
        // amplifies the last bit of tanh (the two sides use different tanh code).
        for e in noise.policy.iter_mut().chain(noise.target.iter_mut()) {
            *e *= 0.3;
        }
        let g = l.gradients(&d.batch(), &noise).unwrap();

        // Targets.
        let y_ref = targets_with_candle(&l, &d, &noise.target);
        let y = l.targets(&d.batch(), &noise.target, noise.seed).unwrap();
        close("targets", &y, &y_ref, 1e-5);

        // SF losses of both twins against the (detached) targets.
        let s = t(&d.obs, &[b, c.obs_dim]);
        let act = t(&d.act, &[b, a]);
        let yt = t(&y_ref, &[b, n * f]);
        for (k, net) in l.sf.nets.iter().enumerate() {
            let loss = (net.forward(&s, &act).unwrap() - &yt)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap();
            let grads = loss.backward().unwrap();
            for (j, v) in net.vars().iter().enumerate() {
                let gr = kernels::to_vec(grads.get(v).unwrap()).unwrap();
                close(
                    &format!("sf twin {k} param {j}"),
                    &g.sf[10 * k + j],
                    &gr,
                    1e-4,
                );
            }
        }

        // Policy loss: reparameterised samples of every head, min-twin SF on e_i.
        let (mean, ls) = l.policy.forward(&s).unwrap();
        let eps = t(&noise.policy, &[b, n, a]);
        let u = (&mean + (ls.exp().unwrap() * &eps).unwrap()).unwrap();
        let act_s = u.tanh().unwrap();
        let logp = log_pi(&act_s, &ls, &eps);
        let mut qs = Vec::new();
        for i in 0..n {
            let ai = act_s.narrow(1, i, 1).unwrap().squeeze(1).unwrap();
            let col = i * f + i;
            let q1 = l.sf.nets[0]
                .forward(&s, &ai)
                .unwrap()
                .narrow(1, col, 1)
                .unwrap();
            let q2 = l.sf.nets[1]
                .forward(&s, &ai)
                .unwrap()
                .narrow(1, col, 1)
                .unwrap();
            qs.push(q1.minimum(&q2).unwrap());
        }
        let q = Tensor::cat(&qs, 1).unwrap();
        let alpha = t(&l.alpha(), &[1, n]);
        let loss = (logp.broadcast_mul(&alpha).unwrap() - &q)
            .unwrap()
            .mean_all()
            .unwrap();
        let lv = loss.to_scalar::<f32>().unwrap();
        assert!(
            (lv - g.stats.loss_policy).abs() < 1e-4 * lv.abs().max(1.0),
            "policy loss {lv} vs {}",
            g.stats.loss_policy
        );
        let grads = loss.backward().unwrap();
        for (j, v) in l.policy.vars().iter().enumerate() {
            let gr = kernels::to_vec(grads.get(v).unwrap()).unwrap();
            close(&format!("policy param {j}"), &g.policy[j], &gr, 1e-4);
        }

        // Temperatures: d/dlog_alpha_i of -mean(log_alpha_i (log pi + target)).
        let lp = kernels::to_vec(&logp).unwrap();
        let want: Vec<f32> = (0..n)
            .map(|i| {
                -(0..b)
                    .map(|bi| lp[bi * n + i] + c.target_entropy)
                    .sum::<f32>()
                    / (b * n) as f32
            })
            .collect();
        close("log_alpha", &g.log_alpha, &want, 1e-5);
    }

    #[test]
    fn gradients_match_candle_autograd_reference_target() {
        check_against_autograd(TargetAction::Mean, false, 6);
    }

    #[test]
    fn gradients_match_candle_autograd_over_several_chunks() {
        check_against_autograd(TargetAction::Mean, false, CHUNK_ROWS + 123);
    }

    #[test]
    fn sac_shape_gradients_match_candle_autograd() {
        check_sac_shape(TargetAction::Sample, true, 6);
        check_sac_shape(TargetAction::Sample, false, CHUNK_ROWS + 123);
        check_sac_shape(TargetAction::Mean, false, 7);
    }

    #[test]
    fn gradients_match_candle_autograd_sampled_soft_target() {
        check_against_autograd(TargetAction::Sample, true, 6);
    }

    #[test]
    fn targets_on_a_hand_made_batch() {
        // Output layers of the targets zeroed: psi' = their bias, whatever the input.
        let l = learner(TargetAction::Mean, false);
        let (n, f) = (3, 3);
        let biases = [
            [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
            [2.0f32, 1.0, 3.5, 4.0, 4.0, 6.0, 7.5, 8.0, 0.0],
        ];
        for (net, bias) in l.sf_target.nets.iter().zip(&biases) {
            let w = &net.fc6.weight;
            w.set(&Tensor::zeros(w.dims(), candle_core::DType::F32, &Device::Cpu).unwrap())
                .unwrap();
            net.fc6.bias.set(&t(bias, &[n * f])).unwrap();
        }
        // Two transitions: a timeout (bootstraps) and a failure (terminal).
        let obs = vec![0.1f32; 2 * 7];
        let batch = BatchRef {
            obs: &obs,
            act: &[0.0, 0.5, 0.2, -0.3],
            feat: &[-1.0, -2.0, 1.0, -0.5, 0.0, 0.0],
            next_obs: &obs,
            terminal: &[0.0, 1.0],
        };
        let y = l.targets(&batch, &[0.0; 12], 0).unwrap();
        // Row 0: phi + 0.9 * min(b1, b2) per (head, feature).
        let min: Vec<f32> = (0..9).map(|j| biases[0][j].min(biases[1][j])).collect();
        for i in 0..n {
            for k in 0..f {
                let want = batch.feat[k] + 0.9 * min[i * f + k];
                assert!((y[i * f + k] - want).abs() < 1e-6, "{i} {k}");
                // Row 1 is terminal: just phi.
                assert_eq!(y[9 + i * f + k], batch.feat[3 + k]);
            }
        }
    }

    #[test]
    fn polyak_moves_targets_by_tau() {
        let mut l = learner(TargetAction::Mean, false);
        let before: Vec<Vec<f32>> = l
            .sf_target
            .vars()
            .iter()
            .map(|v| values(v).unwrap())
            .collect();
        let online: Vec<Vec<f32>> = l.sf.vars().iter().map(|v| values(v).unwrap()).collect();
        l.polyak().unwrap();
        for ((t0, o), v) in before.iter().zip(&online).zip(l.sf_target.vars()) {
            let after = values(v).unwrap();
            for ((x, y), z) in t0.iter().zip(o).zip(&after) {
                assert!((z - (0.995 * x + 0.005 * y)).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn an_update_moves_every_parameter_group() {
        let mut l = learner(TargetAction::Sample, false);
        let d = data(8, &l.cfg);
        let p0 = values(&l.policy.fc3.weight).unwrap();
        let s0 = values(&l.sf.nets[1].fc0.weight).unwrap();
        let a0 = l.log_alpha.clone();
        let st = l.update(&d.batch()).unwrap();
        assert!(st.loss_sf.is_finite() && st.loss_policy.is_finite());
        assert_ne!(values(&l.policy.fc3.weight).unwrap(), p0);
        assert_ne!(values(&l.sf.nets[1].fc0.weight).unwrap(), s0);
        assert_ne!(l.log_alpha, a0);
        assert_eq!(
            (l.updates, l.opt_sf.t, l.opt_policy.t, l.opt_alpha.t),
            (1, 1, 1, 1)
        );
    }

    #[test]
    fn dropout_gradient_matches_finite_differences() {
        let mut c = cfg(TargetAction::Mean, false);
        c.dropout = 0.2;
        c.heads = 2;
        c.features = 2;
        let l = Learner::new(c.clone()).unwrap();
        randomise(&l.sf.vars(), 4);
        let d = data(5, &c);
        let y: Vec<f32> = (0..5 * 4).map(|i| (i as f32 * 0.3).sin()).collect();
        let s = t(&d.obs, &[5, 7]);
        let drop = drops(0.2, 99);
        let net = &l.sf.nets[0];
        let (_, g) = Learner::sf_grads(net, &d.batch(), &s, &y, drop).unwrap();
        // d loss / d (fc3.weight[0, 0..4]) by central differences, in f64 sums.
        let w = &net.fc3.weight;
        let base = values(w).unwrap();
        for j in 0..4 {
            let h = 1e-2f32;
            let mut lw = [0.0f32; 2];
            for (k, sgn) in [1.0f32, -1.0].iter().enumerate() {
                let mut p = base.clone();
                p[j] += sgn * h;
                w.set(&t(&p, w.dims())).unwrap();
                lw[k] = Learner::sf_grads(net, &d.batch(), &s, &y, drop).unwrap().0;
            }
            w.set(&t(&base, w.dims())).unwrap();
            let fd = (lw[0] - lw[1]) / (2.0 * h);
            assert!(
                (fd - g[4][j]).abs() < 2e-2 * g[4][j].abs().max(0.1),
                "{j}: fd {fd} vs {}",
                g[4][j]
            );
        }
    }
}
