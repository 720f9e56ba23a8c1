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
use sfcomp_core::mlp::vectorised;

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

/// Eight lanes: the kernels below work on rows as `H / 8` lane groups with
/// explicit 8-wide accumulators, a shape LLVM turns into one vector register
/// per group (plain `iter().sum()` of `f32` stays a sequential chain).
const L: usize = 8;
/// Independent accumulators per reduction.
const U: usize = 4;

#[inline(always)]
fn lanes_sum(s: &[[f32; L]; U]) -> f32 {
    let mut t = [0.0f32; L];
    for su in s {
        for j in 0..L {
            t[j] += su[j];
        }
    }
    t.iter().sum()
}

/// One row: `v = z + bias` (in place), dropout, LayerNorm (`v` becomes `xhat`),
/// ReLU into `y`; returns `rstd`. Index loops over fixed-size arrays, so that
/// LLVM vectorises every one of them without bounds checks.
#[inline(always)]
fn ln_relu_row(
    v: &mut Row,
    row: usize,
    p: &LnParams<'_>,
    drop: Option<&Dropout>,
    y: &mut Row,
) -> f32 {
    for c in 0..H {
        v[c] += p.bias[c];
    }
    if let Some(d) = drop {
        for (c, x) in v.iter_mut().enumerate() {
            *x *= d.factor(row, c);
        }
    }
    // Four independent 8-wide accumulators per reduction (short dependency chains).
    let mut s = [[0.0f32; L]; U];
    for k in 0..H / (U * L) {
        for (u, su) in s.iter_mut().enumerate() {
            for j in 0..L {
                su[j] += v[(k * U + u) * L + j];
            }
        }
    }
    let mean = lanes_sum(&s) / H as f32;
    let mut q = [[0.0f32; L]; U];
    for k in 0..H / (U * L) {
        for (u, qu) in q.iter_mut().enumerate() {
            for j in 0..L {
                let i = (k * U + u) * L + j;
                let c = v[i] - mean;
                v[i] = c;
                qu[j] += c * c;
            }
        }
    }
    let var = lanes_sum(&q) / H as f32;
    let rstd = 1.0 / (var + LAYER_NORM_EPS).sqrt();
    for c in 0..H {
        let x = v[c] * rstd;
        v[c] = x;
        y[c] = (p.gamma[c] * x + p.beta[c]).max(0.0);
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
            // Rows are computed in place in the outputs (whole-array moves, no memcpy calls).
            let mut y = vec![[0.0f32; H]; rows];
            if cache {
                let mut xhat = vec![[0.0f32; H]; rows];
                let mut rstd = Vec::with_capacity(rows);
                for (r, (yr, v)) in y.iter_mut().zip(xhat.iter_mut()).enumerate() {
                    z.fill(r, v);
                    rstd.push(ln_relu_row(v, r, &p, drop.as_ref(), yr));
                }
                let xhat = xhat.into_flattened();
                (y.into_flattened(), Some(LnCache { xhat, rstd }))
            } else {
                let mut v = [0.0f32; H];
                for (r, yr) in y.iter_mut().enumerate() {
                    z.fill(r, &mut v);
                    ln_relu_row(&mut v, r, &p, drop.as_ref(), yr);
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
            let mut g = [0.0f32; H];
            for (k_out, d) in dz.iter_mut().enumerate() {
                let r = rows.source(k_out);
                let (Some(yr), Some(xr)) = (row_at(y, r), row_at(&cache.xhat, r)) else {
                    panic!("ln_relu_bwd: row {r} is not a row of the forward pass");
                };
                dy.fill(k_out, &mut g);
                for c in 0..H {
                    if yr[c] <= 0.0 {
                        g[c] = 0.0;
                    }
                }
                if param_grads {
                    for c in 0..H {
                        dgamma[c] += g[c] * xr[c];
                        dbeta[c] += g[c];
                    }
                }
                // dxhat = g gamma (in place) and its two means.
                let (mut s1, mut s2) = ([[0.0f32; L]; U], [[0.0f32; L]; U]);
                for k in 0..H / (U * L) {
                    for u in 0..U {
                        for j in 0..L {
                            let c = (k * U + u) * L + j;
                            let dx = g[c] * gamma[c];
                            g[c] = dx;
                            s1[u][j] += dx;
                            s2[u][j] += dx * xr[c];
                        }
                    }
                }
                let m1 = lanes_sum(&s1) / H as f32;
                let m2 = lanes_sum(&s2) / H as f32;
                let rstd = cache.rstd[r];
                for c in 0..H {
                    d[c] = rstd * (g[c] - m1 - xr[c] * m2);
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
