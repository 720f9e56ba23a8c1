//! Adam (Kingma & Ba), PyTorch's formulation, over candle [`Var`]s, with its
//! moments in the open so that checkpoints can save and restore them
//! (candle-nn's `AdamW` keeps its state private).
//!
//! Per parameter, at step `t` (starting at 1), gradient `g`:
//!
//! ```text
//! m <- b1 m + (1 - b1) g
//! v <- b2 v + (1 - b2) g^2
//! p <- p - lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```
//!
//! ```
//! use sfcomp_trainer::learning::adam::{Adam, AdamParams};
//! let mut opt = Adam::new(AdamParams { lr: 0.1, ..AdamParams::default() }, &[1]);
//! let mut p = vec![vec![1.0f32]];
//! opt.step_slices(&mut p, &[vec![0.5]]);
//! // First step: m / sqrt(v) = sign(g), so p moves by lr (up to eps).
//! assert!((p[0][0] - 0.9).abs() < 1e-6);
//! ```

use crate::learning::kernels::tensor;
use candle_core::{Result, Var};

/// Hyper-parameters of [`Adam`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay (PyTorch default 0.9).
    pub beta1: f64,
    /// Second-moment decay (PyTorch default 0.999).
    pub beta2: f64,
    /// Denominator epsilon (PyTorch default 1e-8).
    pub eps: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam over a fixed list of parameters (given in the same order at every step).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    /// Hyper-parameters.
    pub params: AdamParams,
    /// Steps taken.
    pub t: u64,
    /// First moments, one vector per parameter.
    pub m: Vec<Vec<f32>>,
    /// Second moments, one vector per parameter.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments for parameters of `sizes` elements.
    pub fn new(params: AdamParams, sizes: &[usize]) -> Self {
        Self {
            params,
            t: 0,
            m: sizes.iter().map(|n| vec![0.0; *n]).collect(),
            v: sizes.iter().map(|n| vec![0.0; *n]).collect(),
        }
    }

    /// Sizes of the parameters this optimiser was made for.
    pub fn sizes(&self) -> Vec<usize> {
        self.m.iter().map(Vec::len).collect()
    }

    /// One step on plain vectors (`params[i]` and `grads[i]` of the same size).
    ///
    /// # Panics
    /// Never on data of the sizes given at construction; parameters beyond them are ignored.
    pub fn step_slices(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
        self.t += 1;
        let (c1, c2) = self.corrections();
        for (i, (p, g)) in params.iter_mut().zip(grads).enumerate() {
            if let (Some(m), Some(v)) = (self.m.get_mut(i), self.v.get_mut(i)) {
                update(p, g, m, v, &self.params, c1, c2);
            }
        }
    }

    /// One step on candle variables: each parameter is read, updated with its
    /// gradient and written back. `params` pairs every variable with its
    /// gradient (the networks' `with_grads`), always in the same order: the
    /// `i`-th pair owns the `i`-th moments.
    ///
    /// # Errors
    /// candle's; a variable or gradient of another size than at construction.
    pub fn step_vars(&mut self, params: &[(&Var, &[f32])]) -> Result<()> {
        self.step_vars_then(params, |_, _| Ok(()))
    }

    /// [`Adam::step_vars`], then Polyak averaging of `targets[i]` toward the
    /// updated `i`-th variable, `target <- (1 - tau) target + tau online`, in the
    /// same pass over the parameters (the values are those of a separate Polyak pass).
    ///
    /// # Errors
    /// As [`Adam::step_vars`]; a target of another size than its variable.
    pub fn step_vars_polyak(
        &mut self,
        params: &[(&Var, &[f32])],
        targets: &[&Var],
        tau: f32,
    ) -> Result<()> {
        self.step_vars_then(params, |i, p| {
            let Some(t) = targets.get(i) else {
                return Ok(());
            };
            let mut tv = crate::learning::nets::values(t)?;
            if tv.len() != p.len() {
                return Err(candle_core::Error::Msg(format!(
                    "polyak: target {i} has {} values, online {}",
                    tv.len(),
                    p.len()
                )));
            }
            for (x, y) in tv.iter_mut().zip(p) {
                *x = (1.0 - tau) * *x + tau * y;
            }
            t.set(&tensor(tv, t.dims())?)
        })
    }

    fn step_vars_then(
        &mut self,
        params: &[(&Var, &[f32])],
        mut then: impl FnMut(usize, &[f32]) -> Result<()>,
    ) -> Result<()> {
        self.t += 1;
        let (c1, c2) = self.corrections();
        for (i, (var, g)) in params.iter().enumerate() {
            let mut p = crate::learning::nets::values(var)?;
            if let (Some(m), Some(v)) = (self.m.get_mut(i), self.v.get_mut(i)) {
                if m.len() != p.len() || g.len() != p.len() {
                    return Err(candle_core::Error::Msg(format!(
                        "adam: parameter {i} has {} values, gradient {}, moments {}",
                        p.len(),
                        g.len(),
                        m.len()
                    )));
                }
                update(&mut p, g, m, v, &self.params, c1, c2);
            }
            then(i, &p)?;
            var.set(&tensor(p, var.dims())?)?;
        }
        Ok(())
    }

    /// Bias corrections `1 - b1^t`, `1 - b2^t` at the current step.
    fn corrections(&self) -> (f64, f64) {
        let t = self.t.min(i32::MAX as u64) as i32;
        (
            1.0 - self.params.beta1.powi(t),
            1.0 - self.params.beta2.powi(t),
        )
    }
}

#[inline]
fn update(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    h: &AdamParams,
    c1: f64,
    c2: f64,
) {
    let (b1, b2) = (h.beta1 as f32, h.beta2 as f32);
    let step = (h.lr / c1) as f32;
    let sc2 = c2.sqrt() as f32;
    let eps = h.eps as f32;
    sfcomp_core::mlp::vectorised(
        #[inline(always)]
        || {
            for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = b1 * *m + (1.0 - b1) * g;
                *v = b2 * *v + (1.0 - b2) * g * g;
                *p -= step * *m / (v.sqrt() / sc2 + eps);
            }
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_steps_match_a_hand_computation() {
        let h = AdamParams {
            lr: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        };
        let mut opt = Adam::new(h, &[2]);
        let mut p = vec![vec![1.0f32, -2.0]];
        let g1 = [0.3f64, -0.1];
        let g2 = [-0.2f64, 0.4];
        opt.step_slices(&mut p, &[vec![0.3, -0.1]]);
        opt.step_slices(&mut p, &[vec![-0.2, 0.4]]);
        for (k, p0) in [1.0f64, -2.0].iter().enumerate() {
            // Hand computation in f64.
            let (mut m, mut v, mut x) = (0.0f64, 0.0f64, *p0);
            for (t, g) in [(1, g1[k]), (2, g2[k])] {
                m = 0.9 * m + 0.1 * g;
                v = 0.999 * v + 0.001 * g * g;
                let mh = m / (1.0 - 0.9f64.powi(t));
                let vh = v / (1.0 - 0.999f64.powi(t));
                x -= 0.01 * mh / (vh.sqrt() + 1e-8);
            }
            assert!(
                (f64::from(p[0][k]) - x).abs() < 1e-6,
                "{k}: {} vs {x}",
                p[0][k]
            );
        }
        assert_eq!(opt.t, 2);
    }

    #[test]
    fn fused_polyak_matches_a_separate_pass() {
        let h = AdamParams::default();
        let mk = |v: Vec<f32>| Var::from_tensor(&tensor(v, &[3]).unwrap()).unwrap();
        let (p1, t1) = (mk(vec![0.5, 1.5, -1.0]), mk(vec![0.1, -0.2, 0.3]));
        let (p2, t2) = (mk(vec![0.5, 1.5, -1.0]), mk(vec![0.1, -0.2, 0.3]));
        let (mut a, mut b) = (Adam::new(h, &[3]), Adam::new(h, &[3]));
        let tau = 0.05f32;
        for g in [[0.1f32, 0.2, -0.3], [1.0, -1.0, 0.5]] {
            a.step_vars_polyak(&[(&p1, &g[..])], &[&t1], tau).unwrap();
            b.step_vars(&[(&p2, &g[..])]).unwrap();
            let (o, t) = (
                crate::learning::nets::values(&p2).unwrap(),
                crate::learning::nets::values(&t2).unwrap(),
            );
            let nt: Vec<f32> = t
                .iter()
                .zip(&o)
                .map(|(x, y)| (1.0 - tau) * x + tau * y)
                .collect();
            t2.set(&tensor(nt, &[3]).unwrap()).unwrap();
        }
        assert_eq!(
            crate::learning::nets::values(&p1).unwrap(),
            crate::learning::nets::values(&p2).unwrap()
        );
        assert_eq!(
            crate::learning::nets::values(&t1).unwrap(),
            crate::learning::nets::values(&t2).unwrap()
        );
    }

    #[test]
    fn vars_and_slices_agree() {
        let h = AdamParams::default();
        let var = Var::from_tensor(&tensor(vec![0.5, 1.5, -1.0], &[3]).unwrap()).unwrap();
        let mut a = Adam::new(h, &[3]);
        let mut b = Adam::new(h, &[3]);
        let mut p = vec![vec![0.5f32, 1.5, -1.0]];
        for g in [[0.1f32, 0.2, -0.3], [1.0, -1.0, 0.5]] {
            a.step_vars(&[(&var, &g[..])]).unwrap();
            b.step_slices(&mut p, &[g.to_vec()]);
        }
        assert_eq!(crate::learning::nets::values(&var).unwrap(), p[0]);
        assert_eq!(a, b);
    }
}
