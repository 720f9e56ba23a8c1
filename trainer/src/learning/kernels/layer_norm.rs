//! The SF networks' fused hidden layer: bias, dropout, LayerNorm and ReLU
//! of a row in one pass, forward and backward.
//!
//! Per row of width `H` (PyTorch `LayerNorm(H)`, eps
//! `arch::LAYER_NORM_EPS`):
//!
//! ```text
//! forward:  v = z + b (then v *= mask / (1 - p) under dropout)
//!           mu = mean(v), rstd = 1 / sqrt(var(v) + eps), xhat = (v - mu) rstd
//!           y = relu(gamma xhat + beta)
//! backward: g = dy [y > 0],  dgamma += g xhat,  dbeta += g
//!           dxhat = g gamma
//!           dv = rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat))
//!           dz = dv (mask / (1 - p) under dropout),  dbias += dz
//! ```

// Fixed-size rows in index loops, as in the parent module (why: see there).
#![allow(clippy::needless_range_loop)]

use super::{row_at, Dropout, GradIn, PreAct, Row, RowSet, H};
use sfcomp_core::arch::LAYER_NORM_EPS;
use sfcomp_core::mlp::{tree_sum, vectorised};

/// What a LayerNorm forward keeps for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct LnCache {
    /// Normalised rows `[R, H]`.
    pub xhat: Vec<f32>,
    /// `1 / sqrt(var + eps)` per row `[R]`.
    pub rstd: Vec<f32>,
}

/// LayerNorm parameters and the preceding Linear's bias.
#[derive(Clone, Copy, Debug)]
pub struct LnParams<'a> {
    /// Bias of the Linear layer before the norm.
    pub bias: &'a Row,
    /// LayerNorm weight.
    pub gamma: &'a Row,
    /// LayerNorm bias.
    pub beta: &'a Row,
}

/// One row: `v = z + bias`, dropout, LayerNorm into `xhat`, ReLU into `y`;
/// returns `rstd`. The means are the core's pairwise [`tree_sum`]s: their
/// levels add contiguous halves of a row, which LLVM turns into whole vector
/// additions (sequential lane accumulators were compiled to scalar adds through
/// the stack; docs/benchmarks.md, "The learner's LayerNorm rows").
#[inline(always)]
fn ln_relu_row(
    z: &Row,
    row: usize,
    p: &LnParams<'_>,
    drop: Option<&Dropout>,
    xhat: &mut Row,
    y: &mut Row,
) -> f32 {
    let mut v = [0.0f32; H];
    for c in 0..H {
        v[c] = z[c] + p.bias[c];
    }
    if let Some(d) = drop {
        for (c, x) in v.iter_mut().enumerate() {
            *x *= d.factor(row, c);
        }
    }
    let mean = tree_sum(&v) / H as f32;
    let mut sq = [0.0f32; H];
    for c in 0..H {
        v[c] -= mean;
        sq[c] = v[c] * v[c];
    }
    let rstd = 1.0 / (tree_sum(&sq) / H as f32 + LAYER_NORM_EPS).sqrt();
    for c in 0..H {
        let xh = v[c] * rstd;
        xhat[c] = xh;
        y[c] = (p.gamma[c] * xh + p.beta[c]).max(0.0);
    }
    rstd
}

/// Bias, dropout, LayerNorm and ReLU of `rows` rows (one chunk, sequential: the
/// chunks run in parallel). Returns the activations `[rows, H]` and, if `cache`,
/// what the backward pass needs.
pub fn ln_relu_fwd(
    z: PreAct<'_>,
    rows: usize,
    p: LnParams<'_>,
    drop: Option<Dropout>,
    cache: bool,
) -> (Vec<f32>, Option<LnCache>) {
    super::count_multiply_adds(rows * z.multiply_adds_per_row());
    vectorised(
        #[inline(always)]
        || {
            let mut y = vec![[0.0f32; H]; rows];
            let mut tmp = [0.0f32; H];
            if cache {
                let mut xhat = vec![[0.0f32; H]; rows];
                let mut rstd = Vec::with_capacity(rows);
                for (r, (yr, xr)) in y.iter_mut().zip(xhat.iter_mut()).enumerate() {
                    let zr = z.row(r, &mut tmp);
                    rstd.push(ln_relu_row(zr, r, &p, drop.as_ref(), xr, yr));
                }
                let xhat = xhat.into_flattened();
                (y.into_flattened(), Some(LnCache { xhat, rstd }))
            } else {
                let mut xr = [0.0f32; H];
                for (r, yr) in y.iter_mut().enumerate() {
                    let zr = z.row(r, &mut tmp);
                    ln_relu_row(zr, r, &p, drop.as_ref(), &mut xr, yr);
                }
                (y.into_flattened(), None)
            }
        },
    )
}

/// Parameter gradients of one LayerNorm layer and the bias before it.
#[derive(Clone, Debug, PartialEq)]
pub struct LnGrads {
    /// `dL / d bias` of the Linear before the norm.
    pub bias: Vec<f32>,
    /// `dL / d gamma`.
    pub gamma: Vec<f32>,
    /// `dL / d beta`.
    pub beta: Vec<f32>,
}

/// Backward of [`ln_relu_fwd`] (one chunk, sequential) on the rows `rows` of
/// the forward's `y` and `cache`: `dz` `[rows.len(), H]` (gradient w.r.t. the
/// matrix product's output, before the bias) and, if `param_grads`, the
/// gradients of the bias, gamma and beta (else empty vectors). `dy` is indexed
/// like `dz`.
///
/// # Panics
/// If `rows` names a row that `y` and `cache` do not have (the learner's
/// `hidden_backward` checks this first and returns an error).
#[allow(clippy::too_many_arguments)]
pub fn ln_relu_bwd(
    dy: GradIn<'_>,
    y: &[f32],
    cache: &LnCache,
    gamma: &Row,
    rows: RowSet<'_>,
    drop: Option<Dropout>,
    param_grads: bool,
) -> (Vec<f32>, LnGrads) {
    vectorised(
        #[inline(always)]
        || {
            let mut dz = vec![[0.0f32; H]; rows.len()];
            let (mut dbias, mut dgamma, mut dbeta) = ([0.0f32; H], [0.0f32; H], [0.0f32; H]);
            let mut tmp = [0.0f32; H];
            for (k_out, d) in dz.iter_mut().enumerate() {
                let r = rows.source(k_out);
                let (Some(yr), Some(xr)) = (row_at(y, r), row_at(&cache.xhat, r)) else {
                    panic!("ln_relu_bwd: row {r} is not a row of the forward pass");
                };
                let dyr = dy.row(k_out, &mut tmp);
                // g = dy through the ReLU; dxhat = g gamma and its two means.
                // (The parameter sums in a loop of their own: inside the
                // others' loop, LLVM predicated them as masked stores.)
                let mut g = [0.0f32; H];
                for c in 0..H {
                    g[c] = if yr[c] <= 0.0 { 0.0 } else { dyr[c] };
                }
                if param_grads {
                    for c in 0..H {
                        dgamma[c] += g[c] * xr[c];
                        dbeta[c] += g[c];
                    }
                }
                let (mut dx, mut dxx) = ([0.0f32; H], [0.0f32; H]);
                for c in 0..H {
                    dx[c] = g[c] * gamma[c];
                    dxx[c] = dx[c] * xr[c];
                }
                let m1 = tree_sum(&dx) / H as f32;
                let m2 = tree_sum(&dxx) / H as f32;
                let rstd = cache.rstd[r];
                for c in 0..H {
                    d[c] = rstd * (dx[c] - m1 - xr[c] * m2);
                }
                if let Some(dp) = drop.as_ref() {
                    for (c, dv) in d.iter_mut().enumerate() {
                        *dv *= dp.factor(r, c);
                    }
                }
                if param_grads {
                    for c in 0..H {
                        dbias[c] += d[c];
                    }
                }
            }
            let dz = dz.into_flattened();
            let grads = if param_grads {
                LnGrads {
                    bias: dbias.to_vec(),
                    gamma: dgamma.to_vec(),
                    beta: dbeta.to_vec(),
                }
            } else {
                LnGrads {
                    bias: Vec::new(),
                    gamma: Vec::new(),
                    beta: Vec::new(),
                }
            };
            (dz, grads)
        },
    )
}
