//! Concurrent composition: one action for task `w` from `D` primitives and their
//! successor features, without retraining. THE composition code of sfcomp: the
//! trainer's rollouts and the firmware use this module.
//!
//! Candidates `a_i` (one per head): the means `mu_i` (exploit) or samples
//! `tanh(mu_i + sigma_i eps)` (explore). `Psi[i][j] = min-twin psi^{pi_j}(s, a_i)`.
//!
//! - [`Rule::SfGpi`]: `Q[i][j] = Psi[i][j] . w`; act with `a_{i*}`,
//!   `i* = argmax_i max_j Q[i][j]` (first maximum).
//! - [`Rule::Msf`]: product of the primitives' Gaussians with gating
//!   `g = w / ||w||_1` ([`mcp`]): precision `P = sum_i g_i / sigma_i^2`,
//!   mean `sum_i g_i mu_i / sigma_i^2 / P`, std `P^-1/2`.
//! - [`Rule::Sfcpi`]: like MSF, gating `softmax(mean_j Q[i][j] / n)`.
//! - [`Rule::Dac`]: impact `P[f][k] = |d psi_bar_f / d a_k|` (analytic JVP, mean
//!   over candidates and SF heads, smoothed per robot `P_t = (P_{t-1} + P_now) / 2`),
//!   advantage `Gamma[j][f] = mean_i Psi[i][j][f] - mean_{i,j} Psi[i][j][f]`
//!   clipped at 0, `kappa[j][k] = sum_f Gamma[j][f] w_f P[f][k]`, then per action
//!   component a product of Gaussians gated by `kappa[.][k]` normalised over heads.
//!   Candidates are the means.
//! - [`Rule::DacGpi`]: per component `k`, the candidate of head `argmax_j kappa[j][k]`.
//!
//! Reference-compatible mode ([`ComposeConfig::reference_compat`]) reproduces the
//! published code: gating `softmax(g / n)` and `1/sigma` weighting with
//! `std = 1 / (sum g / sigma + 1e-6)` (see `docs/design.md`).
//!
//! Every call costs the same for a given rule and mode (no data-dependent loop
//! bounds), allocates nothing, and never returns a non-finite action.

use core::fmt;

use rand_core::Rng;

use crate::math;
use crate::nets::{CompositionModel, Gaussians};

/// Epsilon of the reference's composed std, `1 / (sum r + 1e-6)`.
pub const REFERENCE_CPI_EPS: f32 = 1e-6;

/// A composition rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rule {
    /// Generalised policy improvement over SF-evaluated candidates.
    SfGpi,
    /// Multiplicative composition of the primitives' Gaussians, gated by `w`.
    Msf,
    /// Multiplicative composition gated by the candidates' Q values.
    Sfcpi,
    /// Per-action-component composition through the impact matrix.
    Dac,
    /// Per-action-component GPI through the impact matrix.
    DacGpi,
}

impl Rule {
    /// All rules, in the order used by reports.
    pub const ALL: [Rule; 5] = [Rule::SfGpi, Rule::Msf, Rule::Sfcpi, Rule::Dac, Rule::DacGpi];

    /// Lower-case name (`sfgpi`, `msf`, `sfcpi`, `dac`, `dacgpi`).
    pub const fn name(self) -> &'static str {
        match self {
            Rule::SfGpi => "sfgpi",
            Rule::Msf => "msf",
            Rule::Sfcpi => "sfcpi",
            Rule::Dac => "dac",
            Rule::DacGpi => "dacgpi",
        }
    }

    /// Parses a [`name`](Self::name).
    pub fn from_name(s: &str) -> Option<Rule> {
        Rule::ALL.iter().copied().find(|r| r.name() == s)
    }

    /// Whether the rule computes the impact matrix (and keeps per-robot state).
    pub const fn uses_impact(self) -> bool {
        matches!(self, Rule::Dac | Rule::DacGpi)
    }
}

/// Sampled (training, exploration) or deterministic (evaluation, deployment).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Deterministic: candidates are the means; composed Gaussians return their mean.
    Exploit,
    /// Sampled: candidates are samples; composed Gaussians are sampled and squashed.
    Explore,
}

/// Options of a [`Composer`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ComposeConfig {
    /// Reproduce the published implementation's gating (`softmax(g / n)`) and
    /// `1/sigma` weighting instead of the paper's.
    pub reference_compat: bool,
}

/// Why no action was composed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ComposeError {
    /// The observation holds a NaN or infinity.
    NonFiniteObservation {
        /// First bad component.
        index: usize,
    },
    /// The task `w` holds a NaN or infinity.
    NonFiniteTask {
        /// First bad component.
        index: usize,
    },
    /// MSF (paper gating `w / ||w||_1`) needs `w >= 0`.
    NegativeTaskWeight {
        /// First negative component.
        index: usize,
    },
    /// MSF (paper gating `w / ||w||_1`) needs `w != 0`.
    ZeroTask,
    /// A value on the way to the action is NaN or infinite: the networks'
    /// outputs far outside their training range, or a task `w` so large that
    /// `Q = Psi . w` or `kappa` overflows (scale `w` down: every rule but SFCPI
    /// chooses the same for `c w`, `c > 0`).
    NonFinite {
        /// Where it first appeared.
        stage: Stage,
    },
}

/// A step of the composition whose values are checked before they are used.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// The primitives' means and log-stds, or the candidate actions.
    Policy,
    /// The successor features `Psi` (and their Jacobian, for DAC).
    Psi,
    /// `Q = Psi . w`.
    Q,
    /// The impact matrix.
    Impact,
    /// The advantage `Gamma`.
    Advantage,
    /// `kappa`.
    Kappa,
    /// The gating and composed Gaussian (MSF, SFCPI, DAC).
    Gating,
    /// The action itself.
    Action,
}

impl Stage {
    /// Lower-case name (`policy`, `psi`, `q`, `impact`, `advantage`, `kappa`,
    /// `gating`, `action`).
    pub const fn name(self) -> &'static str {
        match self {
            Stage::Policy => "policy",
            Stage::Psi => "psi",
            Stage::Q => "q",
            Stage::Impact => "impact",
            Stage::Advantage => "advantage",
            Stage::Kappa => "kappa",
            Stage::Gating => "gating",
            Stage::Action => "action",
        }
    }
}

impl fmt::Display for ComposeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ComposeError::NonFiniteObservation { index } => {
                write!(f, "observation component {index} is not finite")
            }
            ComposeError::NonFiniteTask { index } => {
                write!(f, "task weight w[{index}] is not finite")
            }
            ComposeError::NegativeTaskWeight { index } => write!(
                f,
                "MSF gating w/||w||_1 needs w >= 0, but w[{index}] < 0 (use reference-compatible mode or another rule)"
            ),
            ComposeError::ZeroTask => write!(f, "MSF gating w/||w||_1 needs w != 0"),
            // The policy and the SFs do not depend on w: scaling it would not help.
            ComposeError::NonFinite {
                stage: stage @ (Stage::Policy | Stage::Psi),
            } => write!(
                f,
                "composition produced a non-finite {}: the model's networks overflow at this observation (weights or observation out of range; w is not used there)",
                stage.name()
            ),
            ComposeError::NonFinite { stage } => write!(
                f,
                "composition produced a non-finite {} (network outputs out of range, or task weights too large: scale w down)",
                stage.name()
            ),
        }
    }
}

impl core::error::Error for ComposeError {}

/// What the last call computed, for plots and traces. Fields a rule does not
/// compute are left at zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Diagnostics<const A: usize, const D: usize> {
    /// Candidate actions `a_i`.
    pub candidates: [[f32; A]; D],
    /// `Q[i][j] = Psi[i][j] . w` (candidate `i`, SF head `j`).
    pub q: [[f32; D]; D],
    /// Impact matrix used (smoothed), `[feature][action]`.
    pub impact: [[f32; A]; D],
    /// Advantage before clipping, `[SF head][feature]`.
    pub advantage: [[f32; D]; D],
    /// `kappa[head][action]`.
    pub kappa: [[f32; A]; D],
    /// Normalised gating `[head][action]` (MSF, SFCPI, DAC).
    pub gating: [[f32; A]; D],
    /// Std of the composed Gaussian per action component (MSF, SFCPI, DAC).
    pub composed_std: [f32; A],
    /// Head whose candidate supplied each action component (SF-GPI: the same for all; DAC-GPI).
    pub chosen: [u8; A],
}

impl<const A: usize, const D: usize> Diagnostics<A, D> {
    const ZERO: Self = Self {
        candidates: [[0.0; A]; D],
        q: [[0.0; D]; D],
        impact: [[0.0; A]; D],
        advantage: [[0.0; D]; D],
        kappa: [[0.0; A]; D],
        gating: [[0.0; A]; D],
        composed_std: [0.0; A],
        chosen: [0; A],
    };
}

/// Per-robot composition state (the smoothed impact matrix) and last diagnostics.
///
/// ```
/// use sfcomp_core::compose::{ComposeConfig, Composer};
/// let mut c = Composer::<7, 2, 6>::new(ComposeConfig::default());
/// c.reset(); // at every episode start
/// assert_eq!(c.impact_state(), &[[0.0; 2]; 6]);
/// ```
#[derive(Clone, Copy, Debug)]
pub struct Composer<const S: usize, const A: usize, const D: usize> {
    config: ComposeConfig,
    impact: [[f32; A]; D],
    diag: Diagnostics<A, D>,
}

impl<const S: usize, const A: usize, const D: usize> Composer<S, A, D> {
    /// A composer at episode start.
    pub const fn new(config: ComposeConfig) -> Self {
        Self {
            config,
            impact: [[0.0; A]; D],
            diag: Diagnostics::ZERO,
        }
    }

    /// Episode start: the smoothed impact goes back to zero.
    pub fn reset(&mut self) {
        self.impact = [[0.0; A]; D];
    }

    /// Options.
    pub fn config(&self) -> ComposeConfig {
        self.config
    }

    /// The smoothed impact matrix `P_{t-1}` that the next DAC/DAC-GPI call starts from.
    pub fn impact_state(&self) -> &[[f32; A]; D] {
        &self.impact
    }

    /// Sets the smoothed impact state (e.g. to replay a recorded sequence).
    pub fn set_impact_state(&mut self, impact: [[f32; A]; D]) {
        self.impact = impact;
    }

    /// What the last successful call computed.
    pub fn diagnostics(&self) -> &Diagnostics<A, D> {
        &self.diag
    }

    /// Composes the action for task `w` at observation `obs`.
    ///
    /// Errors (the state is left unchanged): non-finite `obs` or `w`; for MSF in
    /// paper mode a negative or all-zero `w`; a non-finite network output.
    pub fn compose<R: Rng + ?Sized>(
        &mut self,
        model: &CompositionModel<'_, S, A, D>,
        obs: &[f32; S],
        w: &[f32; D],
        rule: Rule,
        mode: Mode,
        rng: &mut R,
    ) -> Result<[f32; A], ComposeError> {
        check_inputs(obs, w)?;
        let compat = self.config.reference_compat;
        let msf_gate = if rule == Rule::Msf {
            Some(msf_gating(w, compat)?)
        } else {
            None
        };
        let mut diag = Diagnostics::ZERO;
        // Deterministic SF-GPI and DAC-GPI act with a candidate mean: no log-stds.
        let means_only = mode == Mode::Exploit && matches!(rule, Rule::SfGpi | Rule::DacGpi);
        let pi = if means_only {
            Gaussians {
                mean: model.policy.means(obs),
                log_std: [[0.0; A]; D],
            }
        } else {
            model.policy.forward(obs)
        };
        let sampled = mode == Mode::Explore && !matches!(rule, Rule::Dac | Rule::Msf);
        let cand = if sampled {
            sample_candidates(&pi.mean, &pi.log_std, rng)
        } else {
            pi.mean
        };
        diag.candidates = cand;
        let mut psi = [[[0.0f32; D]; D]; D];
        let mut new_impact = self.impact;
        let action = match rule {
            Rule::Msf => {
                let g = msf_gate.unwrap_or([0.0; D]);
                let gating: [[f32; A]; D] = core::array::from_fn(|i| [g[i]; A]);
                self.mcp_act(&pi.mean, &pi.log_std, &gating, mode, rng, &mut diag)
            }
            Rule::SfGpi | Rule::Sfcpi => {
                model.sf.psi_min(obs, &cand, &mut psi);
                diag.q = q_values(&psi, w);
                if rule == Rule::SfGpi {
                    let i = gpi_argmax(&diag.q);
                    diag.chosen = [i as u8; A];
                    cand[i]
                } else {
                    let qbar: [f32; D] =
                        core::array::from_fn(|i| diag.q[i].iter().sum::<f32>() / D as f32);
                    let g = softmax_scaled(&qbar, D as f32);
                    let gating: [[f32; A]; D] = core::array::from_fn(|i| [g[i]; A]);
                    self.mcp_act(&pi.mean, &pi.log_std, &gating, mode, rng, &mut diag)
                }
            }
            Rule::Dac | Rule::DacGpi => {
                let mut dpsi = [[[[0.0f32; D]; D]; A]; D];
                model.sf.psi_min_jvp(obs, &cand, &mut psi, &mut dpsi);
                diag.q = q_values(&psi, w);
                let now = impact_now(&dpsi);
                for (p, n) in new_impact
                    .as_flattened_mut()
                    .iter_mut()
                    .zip(now.as_flattened())
                {
                    *p = 0.5 * (*p + n);
                }
                diag.impact = new_impact;
                diag.advantage = advantage(&psi);
                diag.kappa = kappa(&diag.advantage, w, &new_impact);
                if rule == Rule::DacGpi {
                    let (a, chosen) = dacgpi_action(&cand, &diag.kappa);
                    diag.chosen = chosen;
                    a
                } else {
                    let gating = dac_gating(&diag.kappa, compat);
                    self.mcp_act(&pi.mean, &pi.log_std, &gating, mode, rng, &mut diag)
                }
            }
        };
        check_finite(rule, &diag, &psi, &action)?;
        if rule.uses_impact() {
            self.impact = new_impact;
        }
        self.diag = diag;
        Ok(action)
    }

    /// Product of Gaussians with `gating`, then the mean (exploit) or a squashed sample.
    fn mcp_act<R: Rng + ?Sized>(
        &self,
        mean: &[[f32; A]; D],
        log_std: &[[f32; A]; D],
        gating: &[[f32; A]; D],
        mode: Mode,
        rng: &mut R,
        diag: &mut Diagnostics<A, D>,
    ) -> [f32; A] {
        // The product's exp/log per head and component vectorise: compiled
        // for the matrix kernel's instruction set.
        let compat = self.config.reference_compat;
        let (m, s) = crate::mlp::with_active_kernel(
            #[inline(always)]
            || mcp(mean, log_std, gating, compat),
        );
        diag.gating = *gating;
        diag.composed_std = s;
        match mode {
            Mode::Exploit => m,
            Mode::Explore => {
                core::array::from_fn(|k| math::tanh(m[k] + s[k] * crate::rng::normal(rng)))
            }
        }
    }
}

/// Observation and task weights must be finite, whatever acts on them.
pub(crate) fn check_inputs(obs: &[f32], w: &[f32]) -> Result<(), ComposeError> {
    if let Some(index) = obs.iter().position(|v| !v.is_finite()) {
        return Err(ComposeError::NonFiniteObservation { index });
    }
    if let Some(index) = w.iter().position(|v| !v.is_finite()) {
        return Err(ComposeError::NonFiniteTask { index });
    }
    Ok(())
}

/// The first stage of `rule`'s values, in the order they are computed, that
/// holds a NaN or infinity. What a rule does not compute is zero.
fn check_finite<const A: usize, const D: usize>(
    rule: Rule,
    diag: &Diagnostics<A, D>,
    psi: &[[[f32; D]; D]; D],
    action: &[f32; A],
) -> Result<(), ComposeError> {
    fn all(v: &[f32]) -> bool {
        v.iter().all(|x| x.is_finite())
    }
    let uses_sf = rule != Rule::Msf;
    let stages = [
        (Stage::Policy, all(diag.candidates.as_flattened())),
        (
            Stage::Psi,
            !uses_sf || all(psi.as_flattened().as_flattened()),
        ),
        (Stage::Q, all(diag.q.as_flattened())),
        (Stage::Impact, all(diag.impact.as_flattened())),
        (Stage::Advantage, all(diag.advantage.as_flattened())),
        (Stage::Kappa, all(diag.kappa.as_flattened())),
        (
            Stage::Gating,
            all(diag.gating.as_flattened()) && all(&diag.composed_std),
        ),
        (Stage::Action, all(action)),
    ];
    match stages.iter().find(|(_, ok)| !ok) {
        Some((stage, _)) => Err(ComposeError::NonFinite { stage: *stage }),
        None => Ok(()),
    }
}

/// Candidates `tanh(mu_i + sigma_i eps)`, one normal draw per head and component.
pub fn sample_candidates<R: Rng + ?Sized, const A: usize, const H: usize>(
    mean: &[[f32; A]; H],
    log_std: &[[f32; A]; H],
    rng: &mut R,
) -> [[f32; A]; H] {
    let mut c = [[0.0; A]; H];
    for i in 0..H {
        for k in 0..A {
            c[i][k] = math::tanh(mean[i][k] + math::exp(log_std[i][k]) * crate::rng::normal(rng));
        }
    }
    c
}

/// Gating of MSF: `w / ||w||_1` (paper; `w >= 0`, `w != 0`) or `softmax(w / n)` (reference).
pub fn msf_gating<const D: usize>(
    w: &[f32; D],
    reference_compat: bool,
) -> Result<[f32; D], ComposeError> {
    if reference_compat {
        return Ok(softmax_scaled(w, D as f32));
    }
    if let Some(index) = w.iter().position(|v| *v < 0.0) {
        return Err(ComposeError::NegativeTaskWeight { index });
    }
    let norm: f32 = w.iter().sum();
    if norm <= 0.0 {
        return Err(ComposeError::ZeroTask);
    }
    if !norm.is_finite() {
        // Finite weights whose sum overflows: the same gating from w scaled
        // down by its largest entry (the gating does not depend on the scale).
        let max = w.iter().fold(0.0f32, |m, v| m.max(*v));
        let scaled = w.map(|v| v / max);
        let norm: f32 = scaled.iter().sum();
        return Ok(scaled.map(|v| v / norm));
    }
    Ok(w.map(|v| v / norm))
}

/// `Q[i][j] = Psi[i][j] . w`.
pub fn q_values<const H: usize, const F: usize, const R: usize>(
    psi: &[[[f32; F]; H]; R],
    w: &[f32; F],
) -> [[f32; H]; R] {
    core::array::from_fn(|i| {
        core::array::from_fn(|j| psi[i][j].iter().zip(w.iter()).map(|(p, w)| p * w).sum())
    })
}

/// Index of the first maximum.
pub fn argmax<const N: usize>(x: &[f32; N]) -> usize {
    let mut best = 0;
    for i in 1..N {
        if x[i] > x[best] {
            best = i;
        }
    }
    best
}

/// SF-GPI's choice: the candidate holding the first maximum of the flattened `Q`.
pub fn gpi_argmax<const H: usize, const R: usize>(q: &[[f32; H]; R]) -> usize {
    let (mut bi, mut bv) = (0, f32::NEG_INFINITY);
    for (i, row) in q.iter().enumerate() {
        for v in row {
            if *v > bv {
                (bi, bv) = (i, *v);
            }
        }
    }
    bi
}

/// DAC-GPI's action: component `k` from the candidate of head `argmax_j kappa[j][k]`
/// (first maximum). Returns the action and the chosen head per component.
pub fn dacgpi_action<const A: usize, const H: usize>(
    cand: &[[f32; A]; H],
    kappa: &[[f32; A]; H],
) -> ([f32; A], [u8; A]) {
    let mut a = [0.0; A];
    let mut chosen = [0u8; A];
    for k in 0..A {
        let col: [f32; H] = core::array::from_fn(|j| kappa[j][k]);
        let j = argmax(&col);
        chosen[k] = j as u8;
        a[k] = cand[j][k];
    }
    (a, chosen)
}

/// `softmax(x / t)`, max-shifted so it never overflows.
pub fn softmax_scaled<const N: usize>(x: &[f32; N], t: f32) -> [f32; N] {
    let m = x.iter().fold(f32::NEG_INFINITY, |a, b| a.max(*b));
    let e = x.map(|v| math::exp((v - m) / t));
    let s: f32 = e.iter().sum();
    e.map(|v| v / s)
}

/// Multiplicative composition of Gaussians per action component with exponents
/// `gating[i][k]`. Returns the composed mean and std.
///
/// Paper: precision `P = sum_i g_i / sigma_i^2`, mean `sum_i g_i mu_i / sigma_i^2 / P`,
/// std `P^-1/2`. Reference: `r_i = g_i / sigma_i`, std `1 / (sum r + 1e-6)`,
/// mean `std sum_i mu_i r_i`.
#[inline(always)]
pub fn mcp<const A: usize, const H: usize>(
    mean: &[[f32; A]; H],
    log_std: &[[f32; A]; H],
    gating: &[[f32; A]; H],
    reference_compat: bool,
) -> ([f32; A], [f32; A]) {
    let mut m = [0.0; A];
    let mut s = [0.0; A];
    for k in 0..A {
        let (mut num, mut den) = (0.0f32, 0.0f32);
        for i in 0..H {
            let r = if reference_compat {
                gating[i][k] * math::exp(-log_std[i][k])
            } else {
                gating[i][k] * math::exp(-2.0 * log_std[i][k])
            };
            num += mean[i][k] * r;
            den += r;
        }
        if reference_compat {
            s[k] = 1.0 / (den + REFERENCE_CPI_EPS);
            m[k] = s[k] * num;
        } else {
            m[k] = num / den;
            s[k] = math::rsqrt(den);
        }
    }
    (m, s)
}

/// `P_now[f][k] = |mean_{i,j} d Psi[i][j][f] / d a_k|` from `dpsi[i][k][j][f]`.
pub fn impact_now<const A: usize, const H: usize, const F: usize, const R: usize>(
    dpsi: &[[[[f32; F]; H]; A]; R],
) -> [[f32; A]; F] {
    let mut p = [[0.0; A]; F];
    let n = (R * H) as f32;
    for (f, pf) in p.iter_mut().enumerate() {
        for (k, pfk) in pf.iter_mut().enumerate() {
            let mut s = 0.0;
            for di in dpsi.iter() {
                for head in di[k].iter() {
                    s += head[f];
                }
            }
            *pfk = (s / n).abs();
        }
    }
    p
}

/// `Gamma[j][f] = mean_i Psi[i][j][f] - mean_{i,j} Psi[i][j][f]` (before clipping).
pub fn advantage<const H: usize, const F: usize, const R: usize>(
    psi: &[[[f32; F]; H]; R],
) -> [[f32; F]; H] {
    let mut per_head = [[0.0; F]; H];
    for pi in psi.iter() {
        for (acc, head) in per_head.iter_mut().zip(pi.iter()) {
            for (a, v) in acc.iter_mut().zip(head.iter()) {
                *a += v;
            }
        }
    }
    let mut all = [0.0; F];
    for head in per_head.iter_mut() {
        for (a, v) in all.iter_mut().zip(head.iter_mut()) {
            *v /= R as f32;
            *a += *v;
        }
    }
    for head in per_head.iter_mut() {
        for (v, a) in head.iter_mut().zip(all.iter()) {
            *v -= a / H as f32;
        }
    }
    per_head
}

/// `kappa[j][k] = sum_f max(Gamma[j][f], 0) w_f P[f][k]`.
pub fn kappa<const A: usize, const H: usize, const F: usize>(
    advantage: &[[f32; F]; H],
    w: &[f32; F],
    impact: &[[f32; A]; F],
) -> [[f32; A]; H] {
    core::array::from_fn(|j| {
        core::array::from_fn(|k| {
            (0..F)
                .map(|f| advantage[j][f].max(0.0) * w[f] * impact[f][k])
                .sum()
        })
    })
}

/// DAC gating per action component: `kappa[.][k]` normalised over heads (paper;
/// negative entries clipped, uniform if nothing is positive) or `softmax(kappa[.][k] / n)`.
pub fn dac_gating<const A: usize, const H: usize>(
    kappa: &[[f32; A]; H],
    reference_compat: bool,
) -> [[f32; A]; H] {
    let mut g = [[0.0; A]; H];
    for k in 0..A {
        let col: [f32; H] = core::array::from_fn(|j| kappa[j][k]);
        let gk = if reference_compat {
            softmax_scaled(&col, H as f32)
        } else {
            let pos = col.map(|v| v.max(0.0));
            let s: f32 = pos.iter().sum();
            if s > 0.0 && s.is_finite() {
                pos.map(|v| v / s)
            } else {
                [1.0 / H as f32; H]
            }
        };
        for j in 0..H {
            g[j][k] = gk[j];
        }
    }
    g
}
