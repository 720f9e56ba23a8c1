//! The networks as candle modules, built from the core's one description of
//! them ([`sfcomp_core::arch`]: layers, widths, tensor names and their order),
//! so that export maps every tensor 1:1 onto the blob.
//!
//! - [`SfNet`]: [`SfArch::layers`] on `concat(s, a)`, output `[M, H F]` read as
//!   `[M, H, F]` (head-major); parameters named by [`SEQUENTIAL_SUFFIXES`] after
//!   a prefix such as `sf1.SF.`. With `H = F = 1` it is SAC's Q network
//!   (`critic1.Q.`).
//! - [`GaussianPolicy`]: [`PolicyArch::layers`] on `s`; columns `0 .. H A` of
//!   the output are the means (head-major), `H A .. 2 H A` the log-stds, clamped
//!   to `[LOG_STD_MIN, LOG_STD_MAX]`.
//!
//! Weights are PyTorch layout (`[out, in]`, `y = x W^T + b`) in candle [`Var`]s.
//! `forward` uses plain candle ops, so candle's autograd differentiates it; the
//! learner's fast path (`learner`) reads the same `Var`s and is tested against it.
//! Gradients travel in [`SfGrads`] / [`PolicyGrads`], one named field per
//! parameter; `with_grads` is the one place that pairs them with the `Var`s
//! (and so fixes the order Adam's moments and the checkpoints use).
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use sfcomp_core::arch::NetOptions;
//! use sfcomp_trainer::learning::nets::SfNet;
//! let net = SfNet::new(7, 2, 6, 6, NetOptions::SF_REFERENCE, 0).unwrap();
//! let s = Tensor::zeros((3, 7), candle_core::DType::F32, &Device::Cpu).unwrap();
//! let a = Tensor::zeros((3, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
//! assert_eq!(net.forward(&s, &a).unwrap().dims(), &[3, 36]);
//! ```

use crate::learning::kernels::{mix64, tensor, to_vec};
use candle_core::{Result, Tensor, Var, D};
use sfcomp_core::arch::{
    Activation, Layer, NetOptions, PolicyArch, SfArch, LAYER_NORM_EPS, LOG_STD_MAX, LOG_STD_MIN,
    SELU_ALPHA, SELU_LAMBDA,
};
use sfcomp_core::rng::{seeded, uniform, DefaultRng};

/// The seed of stream `role` of a run seeded with `seed`.
///
/// Every random initialisation draws from its own `(seed, role)` stream, so
/// that no two roles of two runs share a stream: with `seed + k` offsets twin 2
/// of seed `k` started equal to twin 1 of seed `k + 1`. `mix64` is a bijection,
/// so for one role distinct seeds give distinct streams.
pub fn stream(seed: u64, role: u64) -> u64 {
    mix64(mix64(seed) ^ role)
}

/// Roles of [`stream`].
pub mod role {
    /// The policy's initial weights.
    pub const POLICY: u64 = 0x9011_C700;
    /// The twin SF (Q) networks' initial weights (twin `t` is `stream(.., t)` of it).
    pub const SF: u64 = 0x5F00_0000;
}

/// `y = x W^T + b`, `W` `[out, in]`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// `[out, in]`.
    pub weight: Var,
    /// `[out]`.
    pub bias: Var,
}

impl Linear {
    /// Xavier-uniform weights (`U(-a, a)`, `a = sqrt(6 / (in + out))`) and zero
    /// bias, as the reference initialises its layers.
    ///
    /// # Errors
    /// candle's.
    pub fn new(inp: usize, out: usize, rng: &mut DefaultRng) -> Result<Self> {
        let a = (6.0 / (inp + out) as f32).sqrt();
        let w: Vec<f32> = (0..inp * out).map(|_| uniform(rng, -a, a)).collect();
        Ok(Self {
            weight: Var::from_tensor(&tensor(w, &[out, inp])?)?,
            bias: Var::from_tensor(&tensor(vec![0.0; out], &[out])?)?,
        })
    }

    /// `x W^T + b` for `x` `[M, in]`.
    ///
    /// # Errors
    /// candle's (shape mismatch).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.matmul(&self.weight.t()?)?.broadcast_add(&self.bias)
    }

    /// Output size.
    pub fn out_dim(&self) -> usize {
        self.weight.dims()[0]
    }
}

/// `LayerNorm(H)`: `(x - mean) / sqrt(var + eps) * weight + bias` per row
/// (eps [`LAYER_NORM_EPS`]).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    /// `[H]`, initialised to 1.
    pub weight: Var,
    /// `[H]`, initialised to 0.
    pub bias: Var,
}

impl LayerNorm {
    /// Identity affine part (weight 1, bias 0).
    ///
    /// # Errors
    /// candle's.
    pub fn new(h: usize) -> Result<Self> {
        Ok(Self {
            weight: Var::from_tensor(&tensor(vec![1.0; h], &[h])?)?,
            bias: Var::from_tensor(&tensor(vec![0.0; h], &[h])?)?,
        })
    }

    /// Normalises the last dimension.
    ///
    /// # Errors
    /// candle's.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let c = x.broadcast_sub(&mean)?;
        let var = c.sqr()?.mean_keepdim(D::Minus1)?;
        let xhat = c.broadcast_div(&(var + f64::from(LAYER_NORM_EPS))?.sqrt()?)?;
        xhat.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// The `(inputs, outputs)` of the Linear layers and the widths of the
/// LayerNorm layers of `layers`, in order.
fn widths(layers: &[Layer]) -> (Vec<(usize, usize)>, Vec<usize>) {
    let mut linear = Vec::new();
    let mut norm = Vec::new();
    for l in layers {
        match *l {
            Layer::Linear { inputs, outputs } => linear.push((inputs, outputs)),
            Layer::LayerNorm { width } => norm.push(width),
            Layer::Act(_) => {}
        }
    }
    (linear, norm)
}

/// The two hidden layers' LayerNorms of widths `norms` (none, or one per
/// hidden layer).
fn two_norms(norms: &[usize]) -> Result<[Option<LayerNorm>; 2]> {
    match *norms {
        [] => Ok([None, None]),
        [a, b] => Ok([Some(LayerNorm::new(a)?), Some(LayerNorm::new(b)?)]),
        _ => Err(candle_core::Error::Msg(format!(
            "nets: a network has no LayerNorm or one per hidden layer, the architecture {}",
            norms.len()
        ))),
    }
}

/// `layers` applied to `x`, taking the Linear and LayerNorm modules in order.
fn run(layers: &[Layer], linear: &[&Linear], norm: &[&LayerNorm], x: Tensor) -> Result<Tensor> {
    let (mut li, mut ni) = (linear.iter(), norm.iter());
    let missing = || candle_core::Error::Msg("nets: fewer modules than the architecture".into());
    let mut h = x;
    for l in layers {
        h = match l {
            Layer::Linear { .. } => li.next().ok_or_else(missing)?.forward(&h)?,
            Layer::LayerNorm { .. } => ni.next().ok_or_else(missing)?.forward(&h)?,
            Layer::Act(Activation::Relu) => h.relu()?,
            Layer::Act(Activation::Silu) => candle_nn::ops::silu(&h)?,
            Layer::Act(Activation::Tanh) => h.tanh()?,
            Layer::Act(Activation::Selu) => {
                (h.elu(f64::from(SELU_ALPHA))? * f64::from(SELU_LAMBDA))?
            }
        };
    }
    Ok(h)
}

/// Gradients of one [`SfNet`], one field per parameter (PyTorch shapes, flat).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SfGrads {
    /// Input Linear's weight `[128, S + A]` (`0.weight`).
    pub fc0_w: Vec<f32>,
    /// Input Linear's bias (`0.bias`).
    pub fc0_b: Vec<f32>,
    /// First LayerNorm's weight (`1.weight`).
    pub ln1_w: Vec<f32>,
    /// First LayerNorm's bias (`1.bias`).
    pub ln1_b: Vec<f32>,
    /// Hidden Linear's weight `[128, 128]` (`3.weight`).
    pub fc3_w: Vec<f32>,
    /// Hidden Linear's bias (`3.bias`).
    pub fc3_b: Vec<f32>,
    /// Second LayerNorm's weight (`4.weight`).
    pub ln4_w: Vec<f32>,
    /// Second LayerNorm's bias (`4.bias`).
    pub ln4_b: Vec<f32>,
    /// Output Linear's weight `[H F, 128]` (`6.weight`).
    pub fc6_w: Vec<f32>,
    /// Output Linear's bias (`6.bias`).
    pub fc6_b: Vec<f32>,
}
// Without LayerNorm the `ln*` fields stay empty and the Linear layers are
// `0.`, `2.` and `4.` (the names come from the core's table).

/// Gradients of a [`GaussianPolicy`], one field per parameter.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PolicyGrads {
    /// `fc1.weight` `[64, S]`.
    pub fc1_w: Vec<f32>,
    /// `fc1.bias`.
    pub fc1_b: Vec<f32>,
    /// `fc2.weight` `[64, 64]`.
    pub fc2_w: Vec<f32>,
    /// `fc2.bias`.
    pub fc2_b: Vec<f32>,
    /// `fc3.weight` `[2 H A, 64]`.
    pub fc3_w: Vec<f32>,
    /// `fc3.bias`.
    pub fc3_b: Vec<f32>,
    /// `ln1.weight` (empty without LayerNorm).
    pub ln1_w: Vec<f32>,
    /// `ln1.bias`.
    pub ln1_b: Vec<f32>,
    /// `ln2.weight`.
    pub ln2_w: Vec<f32>,
    /// `ln2.bias`.
    pub ln2_b: Vec<f32>,
}

/// Elementwise `acc += x` over the fields of two gradient structs (any order,
/// as long as both sides list the same fields in the same order).
fn add_fields(acc: &mut [&mut Vec<f32>], x: &[&Vec<f32>]) {
    for (a, b) in acc.iter_mut().zip(x) {
        for (u, v) in a.iter_mut().zip(b.iter()) {
            *u += v;
        }
    }
}

impl SfGrads {
    /// `self += other`, field by field (summing the chunks of a pass).
    pub fn add(&mut self, o: &SfGrads) {
        let Self {
            fc0_w,
            fc0_b,
            ln1_w,
            ln1_b,
            fc3_w,
            fc3_b,
            ln4_w,
            ln4_b,
            fc6_w,
            fc6_b,
        } = self;
        add_fields(
            &mut [
                fc0_w, fc0_b, ln1_w, ln1_b, fc3_w, fc3_b, ln4_w, ln4_b, fc6_w, fc6_b,
            ],
            &[
                &o.fc0_w, &o.fc0_b, &o.ln1_w, &o.ln1_b, &o.fc3_w, &o.fc3_b, &o.ln4_w, &o.ln4_b,
                &o.fc6_w, &o.fc6_b,
            ],
        );
    }
}

impl PolicyGrads {
    /// `self += other`, field by field (summing the chunks of a pass).
    pub fn add(&mut self, o: &PolicyGrads) {
        let Self {
            fc1_w,
            fc1_b,
            fc2_w,
            fc2_b,
            fc3_w,
            fc3_b,
            ln1_w,
            ln1_b,
            ln2_w,
            ln2_b,
        } = self;
        add_fields(
            &mut [
                fc1_w, fc1_b, fc2_w, fc2_b, fc3_w, fc3_b, ln1_w, ln1_b, ln2_w, ln2_b,
            ],
            &[
                &o.fc1_w, &o.fc1_b, &o.fc2_w, &o.fc2_b, &o.fc3_w, &o.fc3_b, &o.ln1_w, &o.ln1_b,
                &o.ln2_w, &o.ln2_b,
            ],
        );
    }
}

/// One successor-feature (or Q) network: `psi(s, a)` `[M, H F]`.
#[derive(Clone, Debug)]
pub struct SfNet {
    /// Input Linear (`0.`).
    pub fc0: Linear,
    /// First LayerNorm (`1.`), when the network has norms.
    pub ln1: Option<LayerNorm>,
    /// Hidden Linear (`3.`; `2.` without norms).
    pub fc3: Linear,
    /// Second LayerNorm (`4.`), when the network has norms.
    pub ln4: Option<LayerNorm>,
    /// Output Linear (`6.`; `4.` without norms).
    pub fc6: Linear,
    /// LayerNorm and activation of the hidden layers.
    pub opts: NetOptions,
    /// S.
    pub obs_dim: usize,
    /// A.
    pub act_dim: usize,
    /// Heads H (primitives; 1 for a Q net).
    pub heads: usize,
    /// Features F per head (1 for a Q net).
    pub features: usize,
}

impl SfNet {
    /// A freshly initialised network with the switches `opts`; `seed` fixes
    /// its weights.
    ///
    /// # Errors
    /// candle's; an architecture other than three Linear layers (and none or
    /// two LayerNorm layers).
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        heads: usize,
        features: usize,
        opts: NetOptions,
        seed: u64,
    ) -> Result<Self> {
        let arch = SfArch {
            inputs: obs_dim + act_dim,
            outputs: heads * features,
            opts,
        };
        let (linear, norm) = widths(&arch.layers());
        let (&[l0, l3, l6], norms) = (&linear[..], &norm[..]) else {
            return Err(candle_core::Error::Msg(format!(
                "nets: SfNet holds 3 Linear layers, the architecture {}",
                linear.len()
            )));
        };
        let [ln1, ln4] = two_norms(norms)?;
        let mut rng = seeded(seed);
        Ok(Self {
            fc0: Linear::new(l0.0, l0.1, &mut rng)?,
            ln1,
            fc3: Linear::new(l3.0, l3.1, &mut rng)?,
            ln4,
            fc6: Linear::new(l6.0, l6.1, &mut rng)?,
            opts,
            obs_dim,
            act_dim,
            heads,
            features,
        })
    }

    /// The core's description of this network.
    pub fn arch(&self) -> SfArch {
        SfArch {
            inputs: self.obs_dim + self.act_dim,
            outputs: self.heads * self.features,
            opts: self.opts,
        }
    }

    /// `psi` for `s` `[M, S]` and `a` `[M, A]`: `[M, H F]` (no dropout).
    ///
    /// # Errors
    /// candle's (shape mismatch).
    pub fn forward(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let norms: Vec<&LayerNorm> = self.ln1.iter().chain(&self.ln4).collect();
        run(
            &self.arch().layers(),
            &[&self.fc0, &self.fc3, &self.fc6],
            &norms,
            Tensor::cat(&[s, a], 1)?,
        )
    }

    /// Each parameter with its gradient in `g`, in blob order
    /// ([`SfArch::suffixes`]): the one place where SF gradients meet their
    /// variables.
    pub fn with_grads<'a, 'g>(&'a self, g: &'g SfGrads) -> Vec<(&'a Var, &'g [f32])> {
        let mut out = vec![(&self.fc0.weight, &g.fc0_w[..]), (&self.fc0.bias, &g.fc0_b)];
        if let Some(ln) = &self.ln1 {
            out.extend([(&ln.weight, &g.ln1_w[..]), (&ln.bias, &g.ln1_b)]);
        }
        out.extend([(&self.fc3.weight, &g.fc3_w[..]), (&self.fc3.bias, &g.fc3_b)]);
        if let Some(ln) = &self.ln4 {
            out.extend([(&ln.weight, &g.ln4_w[..]), (&ln.bias, &g.ln4_b)]);
        }
        out.extend([(&self.fc6.weight, &g.fc6_w[..]), (&self.fc6.bias, &g.fc6_b)]);
        out
    }

    /// The parameters in blob order (see [`SfArch::suffixes`]).
    pub fn vars(&self) -> Vec<&Var> {
        let none = SfGrads::default();
        self.with_grads(&none).into_iter().map(|(v, _)| v).collect()
    }

    /// `(prefix + suffix, var)` for the parameters.
    pub fn named(&self, prefix: &str) -> Vec<(String, &Var)> {
        self.arch()
            .suffixes()
            .iter()
            .zip(self.vars())
            .map(|(s, v)| (format!("{prefix}{s}"), v))
            .collect()
    }
}

/// The multi-head Gaussian policy (the primitives; one head for SAC).
#[derive(Clone, Debug)]
pub struct GaussianPolicy {
    /// Input Linear (`fc1`).
    pub fc1: Linear,
    /// Hidden Linear (`fc2`).
    pub fc2: Linear,
    /// Output Linear (`fc3`), means then log-stds.
    pub fc3: Linear,
    /// LayerNorm after `fc1` (`ln1`), when the network has norms.
    pub ln1: Option<LayerNorm>,
    /// LayerNorm after `fc2` (`ln2`).
    pub ln2: Option<LayerNorm>,
    /// LayerNorm and activation of the hidden layers.
    pub opts: NetOptions,
    /// S.
    pub obs_dim: usize,
    /// A.
    pub act_dim: usize,
    /// Heads H.
    pub heads: usize,
}

impl GaussianPolicy {
    /// A freshly initialised policy with the switches `opts`; `seed` fixes
    /// its weights.
    ///
    /// # Errors
    /// candle's; an architecture other than three Linear layers (and none or
    /// two LayerNorm layers).
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        heads: usize,
        opts: NetOptions,
        seed: u64,
    ) -> Result<Self> {
        let arch = PolicyArch {
            obs: obs_dim,
            action: act_dim,
            heads,
            opts,
        };
        let (linear, norm) = widths(&arch.layers());
        let &[l1, l2, l3] = &linear[..] else {
            return Err(candle_core::Error::Msg(format!(
                "nets: GaussianPolicy holds 3 Linear layers, the architecture {}",
                linear.len()
            )));
        };
        let [ln1, ln2] = two_norms(&norm)?;
        let mut rng = seeded(seed);
        Ok(Self {
            fc1: Linear::new(l1.0, l1.1, &mut rng)?,
            fc2: Linear::new(l2.0, l2.1, &mut rng)?,
            fc3: Linear::new(l3.0, l3.1, &mut rng)?,
            ln1,
            ln2,
            opts,
            obs_dim,
            act_dim,
            heads,
        })
    }

    /// The core's description of this network.
    pub fn arch(&self) -> PolicyArch {
        PolicyArch {
            obs: self.obs_dim,
            action: self.act_dim,
            heads: self.heads,
            opts: self.opts,
        }
    }

    /// Means and log-stds `[M, H, A]` at `s` `[M, S]`.
    ///
    /// # Errors
    /// candle's (shape mismatch).
    pub fn forward(&self, s: &Tensor) -> Result<(Tensor, Tensor)> {
        let norms: Vec<&LayerNorm> = self.ln1.iter().chain(&self.ln2).collect();
        let out = run(
            &self.arch().layers(),
            &[&self.fc1, &self.fc2, &self.fc3],
            &norms,
            s.clone(),
        )?;
        let ha = self.heads * self.act_dim;
        let m = s.dims()[0];
        let mean = out
            .narrow(1, 0, ha)?
            .reshape((m, self.heads, self.act_dim))?;
        let log_std = out
            .narrow(1, ha, ha)?
            .clamp(LOG_STD_MIN, LOG_STD_MAX)?
            .reshape((m, self.heads, self.act_dim))?;
        Ok((mean, log_std))
    }

    /// Each parameter with its gradient in `g`, in blob order
    /// ([`PolicyArch::tensors`]): the one place where policy gradients meet
    /// their variables.
    pub fn with_grads<'a, 'g>(&'a self, g: &'g PolicyGrads) -> Vec<(&'a Var, &'g [f32])> {
        let mut out = vec![
            (&self.fc1.weight, &g.fc1_w[..]),
            (&self.fc1.bias, &g.fc1_b),
            (&self.fc2.weight, &g.fc2_w),
            (&self.fc2.bias, &g.fc2_b),
            (&self.fc3.weight, &g.fc3_w),
            (&self.fc3.bias, &g.fc3_b),
        ];
        if let (Some(l1), Some(l2)) = (&self.ln1, &self.ln2) {
            out.extend([
                (&l1.weight, &g.ln1_w[..]),
                (&l1.bias, &g.ln1_b),
                (&l2.weight, &g.ln2_w),
                (&l2.bias, &g.ln2_b),
            ]);
        }
        out
    }

    /// The parameters in blob order.
    pub fn vars(&self) -> Vec<&Var> {
        let none = PolicyGrads::default();
        self.with_grads(&none).into_iter().map(|(v, _)| v).collect()
    }

    /// `(policy.<tensor>, var)` for the parameters.
    pub fn named(&self) -> Vec<(String, &Var)> {
        self.arch()
            .tensors()
            .iter()
            .zip(self.vars())
            .map(|(n, v)| ((*n).to_string(), v))
            .collect()
    }
}

/// Twin SF (or Q) networks; decisions and targets use their elementwise minimum.
#[derive(Clone, Debug)]
pub struct TwinSf {
    /// The two independent networks.
    pub nets: [SfNet; 2],
}

impl TwinSf {
    /// Two freshly initialised networks, twin `t` from `stream(seed, t)`.
    ///
    /// # Errors
    /// candle's.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        heads: usize,
        features: usize,
        opts: NetOptions,
        seed: u64,
    ) -> Result<Self> {
        let net = |t| SfNet::new(obs_dim, act_dim, heads, features, opts, stream(seed, t));
        Ok(Self {
            nets: [net(0)?, net(1)?],
        })
    }

    /// `min(psi_1, psi_2)`, `[M, H F]`.
    ///
    /// # Errors
    /// candle's.
    pub fn forward_min(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        self.nets[0]
            .forward(s, a)?
            .minimum(&self.nets[1].forward(s, a)?)
    }

    /// A deep copy: new `Var`s holding the same values (for target networks).
    ///
    /// # Errors
    /// candle's.
    pub fn deep_clone(&self) -> Result<Self> {
        let mut out = self.clone();
        for net in out.nets.iter_mut() {
            for l in [&mut net.fc0, &mut net.fc3, &mut net.fc6] {
                l.weight = Var::from_tensor(&l.weight.as_tensor().copy()?)?;
                l.bias = Var::from_tensor(&l.bias.as_tensor().copy()?)?;
            }
            for l in [&mut net.ln1, &mut net.ln4].into_iter().flatten() {
                l.weight = Var::from_tensor(&l.weight.as_tensor().copy()?)?;
                l.bias = Var::from_tensor(&l.bias.as_tensor().copy()?)?;
            }
        }
        Ok(out)
    }

    /// Both twins' parameters with their gradients, twin 1 then twin 2.
    pub fn with_grads<'a, 'g>(&'a self, g: &'g [SfGrads; 2]) -> Vec<(&'a Var, &'g [f32])> {
        self.nets
            .iter()
            .zip(g)
            .flat_map(|(n, g)| n.with_grads(g))
            .collect()
    }

    /// All twenty parameters, twin 1 then twin 2.
    pub fn vars(&self) -> Vec<&Var> {
        self.nets.iter().flat_map(|n| n.vars()).collect()
    }
}

/// Values of a var (copy).
///
/// # Errors
/// candle's.
pub fn values(v: &Var) -> Result<Vec<f32>> {
    to_vec(v.as_tensor())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use candle_core::Device;

    use sfcomp_core::arch::Arch;

    /// Every architecture switch, the same on both networks.
    pub(crate) fn every_arch() -> Vec<Arch> {
        NetOptions::ALL.map(|o| Arch { policy: o, sf: o }).to_vec()
    }

    #[test]
    fn shapes_follow_the_core_tables() {
        for arch in every_arch() {
            let pol = GaussianPolicy::new(7, 2, 6, arch.policy, 1).unwrap();
            let sf = TwinSf::new(7, 2, 6, 6, arch.sf, 2).unwrap();
            let table = sfcomp_core::arch::model_table(
                sfcomp_core::arch::ModelKind::Composition,
                7,
                2,
                6,
                arch,
            );
            let mut named = pol.named();
            named.extend(sf.nets[0].named("sf1.SF."));
            named.extend(sf.nets[1].named("sf2.SF."));
            assert_eq!(named.len(), table.len());
            for ((n, v), (tn, [r, c])) in named.iter().zip(table.iter()) {
                assert_eq!(n, tn);
                let numel: usize = v.dims().iter().product();
                assert_eq!(numel, (*r * *c) as usize, "{n}");
                assert_eq!(v.dims()[0], *r as usize, "{n}");
            }
        }
    }

    #[test]
    fn policy_outputs_are_bounded() {
        let pol = GaussianPolicy::new(7, 2, 6, NetOptions::POLICY_REFERENCE, 1).unwrap();
        let s = Tensor::randn(0f32, 3.0, (5, 7), &Device::Cpu).unwrap();
        let (m, ls) = pol.forward(&s).unwrap();
        assert_eq!(m.dims(), &[5, 6, 2]);
        for v in to_vec(&m).unwrap() {
            assert!(v.abs() < 1.0);
        }
        for v in to_vec(&ls).unwrap() {
            assert!((LOG_STD_MIN..=LOG_STD_MAX).contains(&v));
        }
    }

    #[test]
    fn deep_clone_is_independent() {
        let sf = TwinSf::new(7, 2, 2, 2, NetOptions::SF_REFERENCE, 3).unwrap();
        let t = sf.deep_clone().unwrap();
        let w = &t.nets[0].fc0.bias;
        w.set(&Tensor::ones(w.dims(), candle_core::DType::F32, &Device::Cpu).unwrap())
            .unwrap();
        assert!(values(&sf.nets[0].fc0.bias)
            .unwrap()
            .iter()
            .all(|v| *v == 0.0));
    }
}
