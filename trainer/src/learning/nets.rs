//! The networks as candle modules, with the core's shapes and parameter names
//! (`sfcomp_core::nets`), so that export maps every tensor 1:1 onto the blob.
//!
//! - [`SfNet`]: `concat(s, a) -> Linear(S + A, 128) -> LayerNorm -> ReLU ->
//!   Linear(128, 128) -> LayerNorm -> ReLU -> Linear(128, H F)`, output `[M, H F]`
//!   read as `[M, H, F]` (head-major). Parameters `0.weight, 0.bias, 1.weight,
//!   1.bias, 3.weight, 3.bias, 4.weight, 4.bias, 6.weight, 6.bias` after a prefix
//!   such as `sf1.SF.` (the reference's `nn.Sequential` indices). With `H = F = 1`
//!   it is SAC's Q network (`critic1.Q.`).
//! - [`GaussianPolicy`]: `s -> Linear(S, 64) -> SiLU -> Linear(64, 64) -> SiLU ->
//!   Linear(64, 2 H A) -> tanh`; columns `0 .. H A` are the means (head-major),
//!   `H A .. 2 H A` the log-stds, clamped to `[-5, 2]`.
//!
//! Weights are PyTorch layout (`[out, in]`, `y = x W^T + b`) in candle [`Var`]s.
//! `forward` uses plain candle ops, so candle's autograd differentiates it; the
//! learner's fast path (`learner`) reads the same `Var`s and is tested against it.
//!
//! ```
//! use candle_core::{Device, Tensor};
//! use sfcomp_trainer::learning::nets::SfNet;
//! let net = SfNet::new(7, 2, 6, 6, 0).unwrap();
//! let s = Tensor::zeros((3, 7), candle_core::DType::F32, &Device::Cpu).unwrap();
//! let a = Tensor::zeros((3, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
//! assert_eq!(net.forward(&s, &a).unwrap().dims(), &[3, 36]);
//! ```

use crate::learning::kernels::{tensor, to_vec};
use candle_core::{Result, Tensor, Var, D};
use sfcomp_core::nets::{LOG_STD_MAX, LOG_STD_MIN, POLICY_HIDDEN, SEQUENTIAL_SUFFIXES, SF_HIDDEN};
use sfcomp_core::rng::{seeded, uniform, DefaultRng};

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

/// `LayerNorm(H)`: `(x - mean) / sqrt(var + 1e-5) * weight + bias` per row.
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
        let xhat =
            c.broadcast_div(&(var + f64::from(crate::learning::kernels::LN_EPS))?.sqrt()?)?;
        xhat.broadcast_mul(&self.weight)?.broadcast_add(&self.bias)
    }
}

/// One successor-feature (or Q) network: `psi(s, a)` `[M, H F]`.
#[derive(Clone, Debug)]
pub struct SfNet {
    /// `Linear(S + A, 128)` (`0.`).
    pub fc0: Linear,
    /// `LayerNorm(128)` (`1.`).
    pub ln1: LayerNorm,
    /// `Linear(128, 128)` (`3.`).
    pub fc3: Linear,
    /// `LayerNorm(128)` (`4.`).
    pub ln4: LayerNorm,
    /// `Linear(128, H F)` (`6.`).
    pub fc6: Linear,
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
    /// A freshly initialised network; `seed` fixes its weights.
    ///
    /// # Errors
    /// candle's.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        heads: usize,
        features: usize,
        seed: u64,
    ) -> Result<Self> {
        let mut rng = seeded(seed);
        Ok(Self {
            fc0: Linear::new(obs_dim + act_dim, SF_HIDDEN, &mut rng)?,
            ln1: LayerNorm::new(SF_HIDDEN)?,
            fc3: Linear::new(SF_HIDDEN, SF_HIDDEN, &mut rng)?,
            ln4: LayerNorm::new(SF_HIDDEN)?,
            fc6: Linear::new(SF_HIDDEN, heads * features, &mut rng)?,
            obs_dim,
            act_dim,
            heads,
            features,
        })
    }

    /// `psi` for `s` `[M, S]` and `a` `[M, A]`: `[M, H F]` (no dropout).
    ///
    /// # Errors
    /// candle's (shape mismatch).
    pub fn forward(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[s, a], 1)?;
        let h = self.ln1.forward(&self.fc0.forward(&x)?)?.relu()?;
        let h = self.ln4.forward(&self.fc3.forward(&h)?)?.relu()?;
        self.fc6.forward(&h)
    }

    /// The ten parameters in blob order (see [`SEQUENTIAL_SUFFIXES`]).
    pub fn vars(&self) -> [&Var; 10] {
        [
            &self.fc0.weight,
            &self.fc0.bias,
            &self.ln1.weight,
            &self.ln1.bias,
            &self.fc3.weight,
            &self.fc3.bias,
            &self.ln4.weight,
            &self.ln4.bias,
            &self.fc6.weight,
            &self.fc6.bias,
        ]
    }

    /// `(prefix + suffix, var)` for the ten parameters.
    pub fn named(&self, prefix: &str) -> Vec<(String, &Var)> {
        SEQUENTIAL_SUFFIXES
            .iter()
            .zip(self.vars())
            .map(|(s, v)| (format!("{prefix}{s}"), v))
            .collect()
    }
}

/// The multi-head Gaussian policy (the primitives; one head for SAC).
#[derive(Clone, Debug)]
pub struct GaussianPolicy {
    /// `Linear(S, 64)`.
    pub fc1: Linear,
    /// `Linear(64, 64)`.
    pub fc2: Linear,
    /// `Linear(64, 2 H A)`.
    pub fc3: Linear,
    /// S.
    pub obs_dim: usize,
    /// A.
    pub act_dim: usize,
    /// Heads H.
    pub heads: usize,
}

impl GaussianPolicy {
    /// A freshly initialised policy; `seed` fixes its weights.
    ///
    /// # Errors
    /// candle's.
    pub fn new(obs_dim: usize, act_dim: usize, heads: usize, seed: u64) -> Result<Self> {
        let mut rng = seeded(seed);
        Ok(Self {
            fc1: Linear::new(obs_dim, POLICY_HIDDEN, &mut rng)?,
            fc2: Linear::new(POLICY_HIDDEN, POLICY_HIDDEN, &mut rng)?,
            fc3: Linear::new(POLICY_HIDDEN, 2 * heads * act_dim, &mut rng)?,
            obs_dim,
            act_dim,
            heads,
        })
    }

    /// Means and log-stds `[M, H, A]` at `s` `[M, S]`.
    ///
    /// # Errors
    /// candle's (shape mismatch).
    pub fn forward(&self, s: &Tensor) -> Result<(Tensor, Tensor)> {
        let h = candle_nn::ops::silu(&self.fc1.forward(s)?)?;
        let h = candle_nn::ops::silu(&self.fc2.forward(&h)?)?;
        let out = self.fc3.forward(&h)?.tanh()?;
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

    /// The six parameters in blob order.
    pub fn vars(&self) -> [&Var; 6] {
        [
            &self.fc1.weight,
            &self.fc1.bias,
            &self.fc2.weight,
            &self.fc2.bias,
            &self.fc3.weight,
            &self.fc3.bias,
        ]
    }

    /// `(policy.fcN.weight|bias, var)` for the six parameters.
    pub fn named(&self) -> Vec<(String, &Var)> {
        sfcomp_core::nets::POLICY_TENSORS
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
    /// Two freshly initialised networks (seeds `seed`, `seed + 1`).
    ///
    /// # Errors
    /// candle's.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        heads: usize,
        features: usize,
        seed: u64,
    ) -> Result<Self> {
        Ok(Self {
            nets: [
                SfNet::new(obs_dim, act_dim, heads, features, seed)?,
                SfNet::new(obs_dim, act_dim, heads, features, seed.wrapping_add(1))?,
            ],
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
            for l in [&mut net.ln1, &mut net.ln4] {
                l.weight = Var::from_tensor(&l.weight.as_tensor().copy()?)?;
                l.bias = Var::from_tensor(&l.bias.as_tensor().copy()?)?;
            }
        }
        Ok(out)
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
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn shapes_follow_the_core_tables() {
        let pol = GaussianPolicy::new(7, 2, 6, 1).unwrap();
        let sf = TwinSf::new(7, 2, 6, 6, 2).unwrap();
        let table = sfcomp_core::nets::composition_table(7, 2, 6);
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

    #[test]
    fn policy_outputs_are_bounded() {
        let pol = GaussianPolicy::new(7, 2, 6, 1).unwrap();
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
        let sf = TwinSf::new(7, 2, 2, 2, 3).unwrap();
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
