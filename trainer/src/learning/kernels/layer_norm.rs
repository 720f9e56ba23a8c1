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

/// `K` rows at once: `v = z + bias`, dropout, LayerNorm into `xhat`, ReLU
/// into `y`; returns each row's `rstd`. A row is a chain of dependent steps
/// (mean, deviations, variance, square root); the `K` rows' steps are
/// interleaved so that one row's chain runs while another's waits. The means
/// are the core's pairwise [`tree_sum`]s: their levels add contiguous halves of
/// a row, which LLVM turns into whole vector additions (sequential lane
/// accumulators were compiled to scalar adds through the stack). Both are
/// measured in docs/benchmarks.md, "The learner's LayerNorm rows".
#[inline(always)]
fn ln_relu_rows<const K: usize>(
    z: [&Row; K],
    first: usize,
    p: &LnParams<'_>,
    drop: Option<&Dropout>,
    xhat: [&mut Row; K],
    y: [&mut Row; K],
) -> [f32; K] {
    let mut v = [[0.0f32; H]; K];
    for k in 0..K {
        for c in 0..H {
            v[k][c] = z[k][c] + p.bias[c];
        }
    }
    if let Some(d) = drop {
        for (k, vk) in v.iter_mut().enumerate() {
            for (c, x) in vk.iter_mut().enumerate() {
                *x *= d.factor(first + k, c);
            }
        }
    }
    let mut mean = [0.0f32; K];
    for k in 0..K {
        mean[k] = tree_sum(&v[k]) / H as f32;
    }
    let mut sq = [[0.0f32; H]; K];
    for k in 0..K {
        for c in 0..H {
            v[k][c] -= mean[k];
            sq[k][c] = v[k][c] * v[k][c];
        }
    }
    let mut rstd = [0.0f32; K];
    for k in 0..K {
        rstd[k] = 1.0 / (tree_sum(&sq[k]) / H as f32 + LAYER_NORM_EPS).sqrt();
    }
    for (k, (xk, yk)) in xhat.into_iter().zip(y).enumerate() {
        for c in 0..H {
            let xh = v[k][c] * rstd[k];
            xk[c] = xh;
            yk[c] = (p.gamma[c] * xh + p.beta[c]).max(0.0);
        }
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
            // Without the cache, the normalised rows go to a scratch pair.
            let mut xhat = vec![[0.0f32; H]; if cache { rows } else { 2 }];
            let mut rstd = vec![0.0f32; if cache { rows } else { 2 }];
            let mut t = [[0.0f32; H]; 2];
            for (i, ys) in y.chunks_mut(2).enumerate() {
                let r = 2 * i;
                let n = ys.len();
                let (xs, ss) = if cache {
                    (&mut xhat[r..r + n], &mut rstd[r..r + n])
                } else {
                    (&mut xhat[..n], &mut rstd[..n])
                };
                let [t0, t1] = &mut t;
                match (ys, xs, ss) {
                    ([y0, y1], [x0, x1], [s0, s1]) => {
                        let z2 = [z.row(r, t0), z.row(r + 1, t1)];
                        [*s0, *s1] = ln_relu_rows(z2, r, &p, drop.as_ref(), [x0, x1], [y0, y1]);
                    }
                    ([y0], [x0], [s0]) => {
                        [*s0] = ln_relu_rows([z.row(r, t0)], r, &p, drop.as_ref(), [x0], [y0]);
                    }
                    _ => {}
                }
            }
            let y = y.into_flattened();
            if cache {
                let xhat = xhat.into_flattened();
                (y, Some(LnCache { xhat, rstd }))
            } else {
                (y, None)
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

/// The backward's parameter sums over a chunk's rows.
struct Sums {
    dbias: Row,
    dgamma: Row,
    dbeta: Row,
}

/// What the backward of `K` rows reads: the output gradients and the
/// forward's activations, normalised rows, `rstd`s and row numbers.
struct BwdRows<'a, const K: usize> {
    dy: [&'a Row; K],
    y: [&'a Row; K],
    xhat: [&'a Row; K],
    rstd: [f32; K],
    src: [usize; K],
}

/// Backward of `K` rows at once (interleaved like [`ln_relu_rows`]): `dz`
/// into `d`, and the parameter sums into `acc` if given.
#[inline(always)]
fn ln_relu_bwd_rows<const K: usize>(
    b: BwdRows<'_, K>,
    gamma: &Row,
    drop: Option<&Dropout>,
    mut acc: Option<&mut Sums>,
    d: [&mut Row; K],
) {
    // g = dy through the ReLU. (The parameter sums in loops of their own:
    // inside the others' loop, LLVM predicated them as masked stores.)
    let mut g = [[0.0f32; H]; K];
    for k in 0..K {
        for c in 0..H {
            g[k][c] = if b.y[k][c] <= 0.0 { 0.0 } else { b.dy[k][c] };
        }
    }
    if let Some(a) = acc.as_deref_mut() {
        for k in 0..K {
            for c in 0..H {
                a.dgamma[c] += g[k][c] * b.xhat[k][c];
                a.dbeta[c] += g[k][c];
            }
        }
    }
    // dxhat = g gamma and its two means.
    let (mut dx, mut dxx) = ([[0.0f32; H]; K], [[0.0f32; H]; K]);
    for k in 0..K {
        for c in 0..H {
            dx[k][c] = g[k][c] * gamma[c];
            dxx[k][c] = dx[k][c] * b.xhat[k][c];
        }
    }
    let (mut m1, mut m2) = ([0.0f32; K], [0.0f32; K]);
    for k in 0..K {
        m1[k] = tree_sum(&dx[k]) / H as f32;
        m2[k] = tree_sum(&dxx[k]) / H as f32;
    }
    for (k, dk) in d.into_iter().enumerate() {
        for c in 0..H {
            dk[c] = b.rstd[k] * (dx[k][c] - m1[k] - b.xhat[k][c] * m2[k]);
        }
        if let Some(dp) = drop {
            for (c, dv) in dk.iter_mut().enumerate() {
                *dv *= dp.factor(b.src[k], c);
            }
        }
        if let Some(a) = acc.as_deref_mut() {
            for c in 0..H {
                a.dbias[c] += dk[c];
            }
        }
    }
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
            let mut acc = param_grads.then_some(Sums {
                dbias: [0.0; H],
                dgamma: [0.0; H],
                dbeta: [0.0; H],
            });
            let mut t = [[0.0f32; H]; 2];
            let fwd = |r: usize| match (row_at(y, r), row_at(&cache.xhat, r), cache.rstd.get(r)) {
                (Some(yr), Some(xr), Some(&s)) => (yr, xr, s),
                _ => panic!("ln_relu_bwd: row {r} is not a row of the forward pass"),
            };
            for (i, ds) in dz.chunks_mut(2).enumerate() {
                let k = 2 * i;
                let [t0, t1] = &mut t;
                match ds {
                    [d0, d1] => {
                        let (r0, r1) = (rows.source(k), rows.source(k + 1));
                        let ((y0, x0, s0), (y1, x1, s1)) = (fwd(r0), fwd(r1));
                        let b = BwdRows {
                            dy: [dy.row(k, t0), dy.row(k + 1, t1)],
                            y: [y0, y1],
                            xhat: [x0, x1],
                            rstd: [s0, s1],
                            src: [r0, r1],
                        };
                        ln_relu_bwd_rows(b, gamma, drop.as_ref(), acc.as_mut(), [d0, d1]);
                    }
                    [d0] => {
                        let r0 = rows.source(k);
                        let (y0, x0, s0) = fwd(r0);
                        let b = BwdRows {
                            dy: [dy.row(k, t0)],
                            y: [y0],
                            xhat: [x0],
                            rstd: [s0],
                            src: [r0],
                        };
                        ln_relu_bwd_rows(b, gamma, drop.as_ref(), acc.as_mut(), [d0]);
                    }
                    _ => {}
                }
            }
            let grads = match acc {
                Some(a) => LnGrads {
                    bias: a.dbias.to_vec(),
                    gamma: a.dgamma.to_vec(),
                    beta: a.dbeta.to_vec(),
                },
                None => LnGrads {
                    bias: Vec::new(),
                    gamma: Vec::new(),
                    beta: Vec::new(),
                },
            };
            (dz.into_flattened(), grads)
        },
    )
}
