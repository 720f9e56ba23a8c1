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

/// `K` rows at once: `v = z + bias`, dropout, and the deviations `v - mu`
/// into `v`; returns each row's `rstd`. A row is a chain of dependent steps
/// (mean, deviations, variance, square root); the `K` rows' steps are
/// interleaved so that one row's chain runs while another's waits. The means
/// are the core's pairwise [`tree_sum`]s: their levels add contiguous halves of
/// a row, which LLVM turns into whole vector additions (sequential lane
/// accumulators were compiled to scalar adds through the stack). Both are
/// measured in docs/benchmarks.md, "The learner's LayerNorm rows".
#[inline(always)]
fn ln_deviations<const K: usize>(
    z: [&Row; K],
    first: usize,
    p: &LnParams<'_>,
    drop: Option<&Dropout>,
    v: &mut [Row; K],
) -> [f32; K] {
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
    rstd
}

/// Appends a row's outputs: `xhat = v rstd` (if `xhat` is given) and
/// `y = relu(gamma xhat + beta)`. Each output element is written once, by
/// `extend` of an exact-length iterator: a zero-filled array written over
/// afterwards cost a `memset` of every output (docs/benchmarks.md, "The
/// LayerNorm rows' outputs written once").
#[inline(always)]
fn push_outputs(
    v: &Row,
    rstd: f32,
    p: &LnParams<'_>,
    xhat: Option<&mut Vec<f32>>,
    y: &mut Vec<f32>,
) {
    if let Some(x) = xhat {
        x.extend(v.iter().map(|&d| d * rstd));
    }
    y.extend(
        v.iter()
            .zip(p.gamma)
            .zip(p.beta)
            .map(|((&d, &g), &b)| (g * (d * rstd) + b).max(0.0)),
    );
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
            let mut y = Vec::with_capacity(rows * H);
            let mut xhat = Vec::with_capacity(if cache { rows * H } else { 0 });
            let mut rstd = Vec::with_capacity(if cache { rows } else { 0 });
            let (mut t, mut v) = ([[0.0f32; H]; 2], [[0.0f32; H]; 2]);
            let drop = drop.as_ref();
            let mut r = 0;
            while r + 2 <= rows {
                let [t0, t1] = &mut t;
                let s = ln_deviations([z.row(r, t0), z.row(r + 1, t1)], r, &p, drop, &mut v);
                for k in 0..2 {
                    push_outputs(&v[k], s[k], &p, cache.then_some(&mut xhat), &mut y);
                }
                if cache {
                    rstd.extend(s);
                }
                r += 2;
            }
            if r < rows {
                let [v0, _] = &mut v;
                let v0 = std::array::from_mut(v0);
                let s = ln_deviations([z.row(r, &mut t[0])], r, &p, drop, v0);
                push_outputs(&v0[0], s[0], &p, cache.then_some(&mut xhat), &mut y);
                if cache {
                    rstd.extend(s);
                }
            }
            (y, cache.then_some(LnCache { xhat, rstd }))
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

/// Backward of `K` rows at once (interleaved like [`ln_deviations`]): the
/// parameter sums into `acc` if given, `dxhat = g gamma` into `dx`, and the
/// two means of `dz`'s formula; [`push_dz`] then appends `dz`.
#[inline(always)]
fn ln_relu_bwd_rows<const K: usize>(
    b: &BwdRows<'_, K>,
    gamma: &Row,
    acc: Option<&mut Sums>,
    dx: &mut [Row; K],
) -> ([f32; K], [f32; K]) {
    // g = dy through the ReLU, into `dx` for now. (The parameter sums in
    // loops of their own: inside the others' loop, LLVM predicated them as
    // masked stores.)
    for k in 0..K {
        for c in 0..H {
            dx[k][c] = if b.y[k][c] <= 0.0 { 0.0 } else { b.dy[k][c] };
        }
    }
    if let Some(a) = acc {
        for k in 0..K {
            for c in 0..H {
                a.dgamma[c] += dx[k][c] * b.xhat[k][c];
                a.dbeta[c] += dx[k][c];
            }
        }
    }
    // dxhat = g gamma and its two means.
    let mut dxx = [[0.0f32; H]; K];
    for k in 0..K {
        for c in 0..H {
            dx[k][c] *= gamma[c];
            dxx[k][c] = dx[k][c] * b.xhat[k][c];
        }
    }
    let (mut m1, mut m2) = ([0.0f32; K], [0.0f32; K]);
    for k in 0..K {
        m1[k] = tree_sum(&dx[k]) / H as f32;
        m2[k] = tree_sum(&dxx[k]) / H as f32;
    }
    (m1, m2)
}

/// Appends a row's `dz = rstd (dxhat - m1 - xhat m2)` (times the dropout
/// factors) to `dz`, each element written once (as in [`push_outputs`]), and
/// adds it to the bias gradient if given.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn push_dz(
    dx: &Row,
    xhat: &Row,
    rstd: f32,
    (m1, m2): (f32, f32),
    drop: Option<(&Dropout, usize)>,
    dbias: Option<&mut Row>,
    dz: &mut Vec<f32>,
) {
    let dv = dx.iter().zip(xhat).map(|(&d, &x)| rstd * (d - m1 - x * m2));
    match drop {
        None => dz.extend(dv),
        Some((dp, src)) => dz.extend(dv.enumerate().map(|(c, v)| v * dp.factor(src, c))),
    }
    if let (Some(db), Some(row)) = (dbias, dz.rchunks_exact(H).next()) {
        for c in 0..H {
            db[c] += row[c];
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
            let mut dz = Vec::with_capacity(rows.len() * H);
            let mut acc = param_grads.then_some(Sums {
                dbias: [0.0; H],
                dgamma: [0.0; H],
                dbeta: [0.0; H],
            });
            let (mut t, mut dx) = ([[0.0f32; H]; 2], [[0.0f32; H]; 2]);
            let fwd = |r: usize| match (row_at(y, r), row_at(&cache.xhat, r), cache.rstd.get(r)) {
                (Some(yr), Some(xr), Some(&s)) => (yr, xr, s),
                _ => panic!("ln_relu_bwd: row {r} is not a row of the forward pass"),
            };
            let drop = drop.as_ref();
            let mut k = 0;
            while k + 2 <= rows.len() {
                let [t0, t1] = &mut t;
                let (r0, r1) = (rows.source(k), rows.source(k + 1));
                let ((y0, x0, s0), (y1, x1, s1)) = (fwd(r0), fwd(r1));
                let b = BwdRows {
                    dy: [dy.row(k, t0), dy.row(k + 1, t1)],
                    y: [y0, y1],
                    xhat: [x0, x1],
                    rstd: [s0, s1],
                    src: [r0, r1],
                };
                let (m1, m2) = ln_relu_bwd_rows(&b, gamma, acc.as_mut(), &mut dx);
                for j in 0..2 {
                    let dbias = acc.as_mut().map(|a| &mut a.dbias);
                    let d = drop.map(|dp| (dp, b.src[j]));
                    push_dz(
                        &dx[j],
                        b.xhat[j],
                        b.rstd[j],
                        (m1[j], m2[j]),
                        d,
                        dbias,
                        &mut dz,
                    );
                }
                k += 2;
            }
            if k < rows.len() {
                let r0 = rows.source(k);
                let (y0, x0, s0) = fwd(r0);
                let b = BwdRows {
                    dy: [dy.row(k, &mut t[0])],
                    y: [y0],
                    xhat: [x0],
                    rstd: [s0],
                    src: [r0],
                };
                let [dx0, _] = &mut dx;
                let dx0 = std::array::from_mut(dx0);
                let (m1, m2) = ln_relu_bwd_rows(&b, gamma, acc.as_mut(), dx0);
                let dbias = acc.as_mut().map(|a| &mut a.dbias);
                let d = drop.map(|dp| (dp, r0));
                push_dz(&dx0[0], x0, s0, (m1[0], m2[0]), d, dbias, &mut dz);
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
            (dz, grads)
        },
    )
}
