//! The temperatures: one `alpha_i = exp(log_alpha_i)` per head, tuned toward
//! the entropy target (`-A` by default):
//!
//! ```text
//! L_alpha = -mean_{b, i} log_alpha_i (log pi_i(a_i|s) + target_entropy)
//! ```
//!
//! `log pi` is a constant here: that of the policy loss's samples, from the
//! policy before its step (as the reference, which reuses those entropies).

use super::Learner;

/// The temperature loss and its gradient.
#[derive(Clone, Debug, PartialEq)]
pub struct TemperatureLoss {
    /// `L_alpha`.
    pub loss: f32,
    /// `dL_alpha / dlog_alpha_i`, one per head.
    pub grad: Vec<f32>,
}

impl Learner {
    /// The temperature loss for the samples' `log_pi` `[B, n]`.
    pub fn temperature_loss(&self, log_pi: &[f32]) -> TemperatureLoss {
        let n = self.cfg.heads;
        let inv = 1.0 / log_pi.len().max(1) as f32;
        let mut grad = vec![0.0f32; n];
        let mut loss = 0.0f64;
        for row in log_pi.chunks_exact(n) {
            for (i, lp) in row.iter().enumerate() {
                // Entropy -log pi below the target (log pi + target > 0) pushes
                // log alpha up: more weight on the entropy bonus.
                let e = lp + self.cfg.target_entropy;
                grad[i] -= e * inv;
                loss -= f64::from(self.log_alpha[i] * e * inv);
            }
        }
        TemperatureLoss {
            loss: loss as f32,
            grad,
        }
    }
}
