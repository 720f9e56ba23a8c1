//! The policy loss and its gradients, every head on its own base task `e_i`:
//!
//! ```text
//! a_i  = tanh(mu_i(s) + sigma_i(s) eps)            reparameterised sample
//! L_pi = mean_{b, i} [alpha_i log pi_i(a_i|s) - min_t psi^t_i(s, a_i) . e_i]
//! ```
//!
//! with `log pi` as in [`sample`](super::passes::sample). The SFs are those of
//! the networks as they are when it is called: [`Learner::update`] calls it after
//! the SF step, so the policy climbs the SFs just fitted (as the reference does).
//! `alpha` is a constant here (its own loss is in `temperature`).

use super::passes::{
    chunks, drops, head_actions, hidden, hidden_backward, policy_backward_batch,
    policy_forward_batch, sample, NetView, Obs, H,
};
use super::{BatchRef, Learner, LOG_PI_EPS};
use crate::learning::kernels::{self, row_dot, tensor, with_f32, GradIn, RowSet};
use crate::learning::nets::PolicyGrads;
use candle_core::{Result, Tensor};
use rayon::prelude::*;

/// The policy loss and what the temperature and the statistics need of it.
#[derive(Clone, Debug)]
pub struct PolicyLoss {
    /// `L_pi`.
    pub loss: f32,
    /// Its gradients.
    pub grads: PolicyGrads,
    /// `log pi_i(a_i|s)` of the samples, `[B, n]`.
    pub log_pi: Vec<f32>,
    /// Mean of `-log pi` over the batch and heads.
    pub entropy: f32,
}

impl Learner {
    /// The policy loss at the current policy and online SFs, and its gradients,
    /// with `eps` `[B, n, A]` the noise of the samples and `seed` that of the
    /// SF passes' dropout.
    ///
    /// # Errors
    /// candle's.
    pub fn policy_loss(&self, batch: &BatchRef<'_>, eps: &[f32], seed: u64) -> Result<PolicyLoss> {
        let c = &self.cfg;
        let (b, n, a) = (batch.len(), c.heads, c.act_dim);
        let alpha = self.alpha();
        let pass = policy_forward_batch(&self.policy, batch.obs, b)?;
        let (act, logp) = sample(&pass.mean, &pass.log_std, eps, a);
        let obs = tensor(batch.obs.to_vec(), &[b, c.obs_dim])?;
        let (q, da_q) = self.policy_q(&obs, &act, seed)?;
        let inv = 1.0 / (n * b) as f32;
        let mut loss = 0.0f64;
        let mut entropy = 0.0f64;
        for bi in 0..b {
            for i in 0..n {
                let lp = logp[bi * n + i];
                loss += f64::from(alpha[i] * lp - q[bi * n + i]);
                entropy -= f64::from(lp);
            }
        }
        // Back through a = tanh(u), u = mu + sigma eps, and through log pi, which
        // depends on the parameters twice: through a (its tanh term) and directly
        // through its -log sigma term (eps is fixed: the reparameterisation).
        // Per state, over rayon's pool (its exp per element on one thread left
        // the other core idle).
        let mut dmean = vec![0.0f32; b * n * a];
        let mut dls = vec![0.0f32; b * n * a];
        let row = n * a;
        dmean
            .par_chunks_mut(row)
            .zip(dls.par_chunks_mut(row))
            .enumerate()
            .for_each(|(bi, (dm, dl))| {
                for (i, al) in alpha.iter().enumerate() {
                    let dlogp = al * inv;
                    for k in 0..a {
                        let (jr, j) = (i * a + k, bi * row + i * a + k);
                        let av = act[j];
                        // d/da of -log(1 - a^2 + 1e-6) is 2a / (1 - a^2 + 1e-6).
                        let da = da_q[j] + dlogp * 2.0 * av / (1.0 - av * av + LOG_PI_EPS);
                        let du = da * (1.0 - av * av);
                        dm[jr] = du;
                        // du/dlog_sigma = sigma eps; the Gaussian's -log sigma adds -1.
                        dl[jr] = du * pass.log_std[j].exp() * eps[j] - dlogp;
                    }
                }
            });
        let grads = policy_backward_batch(&self.policy, &pass, &dmean, &dls)?;
        Ok(PolicyLoss {
            loss: (loss * f64::from(inv)) as f32,
            grads,
            log_pi: logp,
            entropy: (entropy * f64::from(inv)) as f32,
        })
    }

    /// The policy's SF objective: for every (state, head) the min-twin value
    /// `q = min_t psi^t_i(s, a_i) . e_i` `[B, n]` and `dL/da` `[B, n, A]` of
    /// `L = -mean q` (the gradient goes to the smaller twin, twin 1 on a tie).
    pub(super) fn policy_q(
        &self,
        obs: &Tensor,
        act: &[f32],
        seed: u64,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let c = &self.cfg;
        let (b, n, a) = (obs.dims()[0], c.heads, c.act_dim);
        let views = [
            NetView::of(&self.sf.nets[0])?,
            NetView::of(&self.sf.nets[1])?,
        ];
        let obs_v = kernels::to_vec(obs)?;
        let bases = if n > 1 {
            Some([views[0].base(&obs_v), views[1].base(&obs_v)])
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
                        // Row (i d + i) of the output layer: head i's value of its own
                        // task e_i, psi_i . e_i (no [len, n d] product for one column).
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
                        // The min passes its gradient to the smaller twin only (on an
                        // exact tie, to twin 1): each twin's backward runs on its own
                        // rows, the other rows' gradients being exact zeros.
                        let mine: Vec<usize> = qt
                            .iter()
                            .zip(other)
                            .enumerate()
                            .filter(|(_, (x, y))| if t == 0 { x <= y } else { x < y })
                            .map(|(r, _)| r)
                            .collect();
                        if mine.is_empty() {
                            continue;
                        }
                        let dq = vec![-inv; mine.len()];
                        let v = &views[t];
                        let (w, _) = v.out_row(i, i)?;
                        let (dz0, _) = hidden_backward(
                            v,
                            hid,
                            GradIn::Scalar { dq: &dq, w: &w },
                            RowSet::Picked(&mine),
                            *drop,
                            false,
                        )?;
                        // dL/da = dz0 W_a (A columns: dot products, no matrix product),
                        // into the picked rows.
                        let mut da_t = vec![0.0f32; mine.len() * a];
                        with_f32(&dz0, |dz0| {
                            kernels::add_row_dots(dz0, &v.w_act_t, &mut da_t)
                        })?;
                        for (&r, d) in mine.iter().zip(da_t.chunks_exact(a)) {
                            for (o, x) in da[r * a..(r + 1) * a].iter_mut().zip(d) {
                                *o += x;
                            }
                        }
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
}
