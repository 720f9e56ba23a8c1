//! The bootstrap targets of the SF (Q) regression (`spec/method.md` section 5):
//!
//! ```text
//! a'_i = mu_i(s')                      (reference: the head's mean)
//!      | tanh(mu_i(s') + sigma_i(s') eps)  (the paper's Upsilon; SAC)
//! y_i  = f + gamma (1 - terminal) [min_t target-psi^t_i(s', a'_i) - alpha_i log pi_i(a'_i|s')]
//! ```
//!
//! the entropy term only with `target_entropy_bonus`. No gradient flows through
//! `y`: it is a constant of the SF loss.

use super::passes::{chunks, drops, head_actions, hidden, policy_forward_batch, sample};
use super::passes::{NetView, Obs, H};
use super::{BatchRef, Learner, TargetAction};
use crate::learning::kernels::{self, row_dot, with_f32};
use candle_core::Result;
use rayon::prelude::*;

impl Learner {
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
            Some([views[0].base(s2v), views[1].base(s2v)])
        } else {
            None
        };
        // Every (head, state) pair at once, in parallel chunks: head i's bootstrap
        // action through both target nets, head i's block of d features, twin
        // minimum. Head i bootstraps with its own action a'_i, not the composite's:
        // psi_i is the SF of primitive i's policy.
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
                        let out = kernels::to_vec(&kernels::matmul(&hid.h2, &w6.t()?)?)?;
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
                // Bootstrap through timeouts: only a failure (terminal = 1) cuts the
                // sum; the replay buffer stores a timeout as non-terminal.
                let disc = c.gamma * (1.0 - batch.terminal[bi]);
                // Soft value: minus alpha_i log pi_i(a'_i|s'), on every feature.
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
}
