//! The SF (Q) loss and its gradients:
//!
//! ```text
//! L_sf = mean_{b, i, f} (psi^t(s, a)_{i f} - y_{i f})^2,  for each twin t
//! ```
//!
//! Both twins regress on the same target `y` ([`Learner::targets`]), each with
//! its own dropout masks; the loss reported is the mean of the two. With
//! prioritised replay each row `b` is weighted by its importance weight
//! `w_b` ([`BatchRef::weights`]):
//!
//! ```text
//! L_sf = mean_b w_b mean_{i, f} (psi^t(s, a)_{i f} - y_{i f})^2
//! ```
//!
//! and each row's TD error, `mean_{t, i, f} |psi^t_{i f} - y_{i f}|`, becomes its
//! new priority.

use super::passes::{chunks, drops, hidden, hidden_backward, NetView, Obs, H};
use super::{BatchRef, Learner};
use crate::learning::kernels::{self, col_sums, tensor, with_f32, Dropout, GradIn, RowSet};
use crate::learning::nets::{SfGrads, SfNet};
use candle_core::{Result, Tensor};
use rayon::prelude::*;

/// The SF loss of both twins and its gradients.
#[derive(Clone, Debug)]
pub struct SfLoss {
    /// Mean of the two twins' MSE.
    pub loss: f32,
    /// Gradients of twin 1 and twin 2.
    pub grads: [SfGrads; 2],
    /// Each row's TD error, averaged over both twins and every entry (empty
    /// without importance weights).
    pub row_errors: Vec<f32>,
}

impl Learner {
    /// The SF loss of both twins against the targets `y` `[B, n d]` at the
    /// online networks, and its gradients; `seed` fixes the dropout masks.
    ///
    /// # Errors
    /// candle's.
    pub fn sf_loss(&self, batch: &BatchRef<'_>, y: &[f32], seed: u64) -> Result<SfLoss> {
        let obs = tensor(batch.obs.to_vec(), &[batch.len(), self.cfg.obs_dim])?;
        let twin = |t: usize| {
            let drop = drops(self.cfg.dropout, seed ^ (0x300 + t as u64));
            Self::sf_grads_weighted(&self.sf.nets[t], batch, &obs, y, drop)
        };
        let ((l1, g1, e1), (l2, g2, e2)) = (twin(0)?, twin(1)?);
        Ok(SfLoss {
            // Each twin's gradient is that of its own MSE (the reference sums the two
            // losses, which gives the same gradients); the mean is what is reported.
            loss: 0.5 * l1 + 0.5 * l2,
            grads: [g1, g2],
            row_errors: e1.iter().zip(&e2).map(|(a, b)| 0.5 * (a + b)).collect(),
        })
    }

    /// [`Self::sf_grads_weighted`] without the rows' errors.
    #[cfg(test)]
    pub(super) fn sf_grads(
        net: &SfNet,
        batch: &BatchRef<'_>,
        obs: &Tensor,
        y: &[f32],
        drop: [Option<Dropout>; 2],
    ) -> Result<(f32, SfGrads)> {
        Self::sf_grads_weighted(net, batch, obs, y, drop).map(|(l, g, _)| (l, g))
    }

    /// The SF loss of one twin against `y` `[B, n d]` and its gradients, with
    /// dropout `drop` (seeds per chunk derived from it), and, with the batch's
    /// importance weights, each row's mean `|psi - y|`.
    pub(super) fn sf_grads_weighted(
        net: &SfNet,
        batch: &BatchRef<'_>,
        obs: &Tensor,
        y: &[f32],
        drop: [Option<Dropout>; 2],
    ) -> Result<(f32, SfGrads, Vec<f32>)> {
        let b = batch.len();
        let (s, a) = (net.obs_dim, net.act_dim);
        let nd = net.heads * net.features;
        let v = NetView::of(net)?;
        let obs_v = batch.obs;
        // d/dpsi of mean (psi - y)^2 over the B n d entries of this twin.
        let scale = 2.0 / (b * nd) as f32;
        let parts = chunks(1, b)
            .into_par_iter()
            .enumerate()
            .map(|(ci, (_, b0, len))| -> Result<(f64, Vec<f32>, SfGrads)> {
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
                let wc = batch.weights.map(|w| &w[b0..b0 + len]);
                let mut errors = Vec::new();
                let mut loss = 0.0f64;
                let (dz0, g, dw6, db6) = if nd == 1 {
                    // One output (SAC's Q): dot products and a rank-1 gradient per
                    // row, fused, instead of three matrix products with a dimension of 1.
                    let (w, bias) = v.out_row(0, 0)?;
                    let (dpsi, dw6) = with_f32(&hid.h2, |h2| match wc {
                        None => kernels::mse_row_dot(h2, &w, bias, yc, scale, &mut loss),
                        Some(wc) => {
                            let (dpsi, dw6, e) = kernels::mse_row_dot_weighted(
                                h2, &w, bias, yc, scale, wc, &mut loss,
                            );
                            errors = e;
                            (dpsi, dw6)
                        }
                    })?;
                    let db6 = vec![kernels::sum(&dpsi)];
                    let (dz0, g) = hidden_backward(
                        &v,
                        &hid,
                        GradIn::Scalar { dq: &dpsi, w: &w },
                        RowSet::All(len),
                        drop,
                        true,
                    )?;
                    (dz0, g, dw6, db6)
                } else {
                    let psi = kernels::to_vec(&kernels::matmul(&hid.h2, &v.w6.t()?)?)?;
                    let dpsi: Vec<f32> = psi
                        .iter()
                        .zip(yc)
                        .enumerate()
                        .map(|(j, (p, t))| {
                            let e = p + v.b6[j % nd] - t;
                            let w = wc.map_or(1.0, |wc| wc[j / nd]);
                            loss += f64::from(w * e * e);
                            scale * w * e
                        })
                        .collect();
                    if wc.is_some() {
                        errors = psi
                            .chunks_exact(nd)
                            .zip(yc.chunks_exact(nd))
                            .map(|(pr, tr)| {
                                let sum: f32 = pr
                                    .iter()
                                    .zip(tr)
                                    .zip(&v.b6)
                                    .map(|((p, t), bias)| (p + bias - t).abs())
                                    .sum();
                                sum / nd as f32
                            })
                            .collect();
                    }
                    let db6 = col_sums(&dpsi, nd);
                    let dpsi = tensor(dpsi, &[len, nd])?;
                    let dw6 = kernels::to_vec(&kernels::matmul(&dpsi.t()?, &hid.h2)?)?;
                    let dh2 = kernels::matmul(&dpsi, &v.w6)?;
                    let (dz0, g) = with_f32(&dh2, |dh2| {
                        hidden_backward(&v, &hid, GradIn::Rows(dh2), RowSet::All(len), drop, true)
                    })??;
                    (dz0, g, dw6, db6)
                };
                let hg = g.ok_or_else(|| candle_core::Error::Msg("no grads".into()))?;
                let obs_c = obs.narrow(0, b0, len)?;
                let x = Tensor::cat(&[&obs_c, &tensor(act.to_vec(), &[len, a])?], 1)?;
                let dw0 = kernels::to_vec(&kernels::matmul(&dz0.t()?, &x)?)?;
                Ok((
                    loss,
                    errors,
                    SfGrads {
                        fc0_w: dw0,
                        fc0_b: hg.ln1.bias,
                        ln1_w: hg.ln1.gamma,
                        ln1_b: hg.ln1.beta,
                        fc3_w: hg.fc3_w,
                        fc3_b: hg.ln4.bias,
                        ln4_w: hg.ln4.gamma,
                        ln4_b: hg.ln4.beta,
                        fc6_w: dw6,
                        fc6_b: db6,
                    },
                ))
            })
            .collect::<Result<Vec<_>>>()?;
        // Sum the chunks' partial gradients in chunk order (deterministic).
        let mut total: Option<SfGrads> = None;
        let mut loss = 0.0f64;
        let mut row_errors = Vec::new();
        for (l, e, g) in parts {
            loss += l;
            row_errors.extend(e);
            match total.as_mut() {
                None => total = Some(g),
                Some(t) => t.add(&g),
            }
        }
        let grads = total.unwrap_or_default();
        debug_assert_eq!(grads.fc0_w.len(), H * (s + a));
        Ok(((loss / (b * nd) as f64) as f32, grads, row_errors))
    }
}
