//! Fused row kernels of the learner: the elementwise parts of the forward and
//! backward passes that sit between candle's matrix products.
//!
//! candle runs every elementwise op single-threaded and allocates a tensor per
//! op; an SF update at mini-batch 4096 moves `[6 * 4096, 128]` activations
//! through a dozen such ops per layer. These kernels do one layer's bias, dropout,
//! LayerNorm and activation (forward) or their derivatives (backward) in one pass
//! per row, over rayon's pool, and are checked against candle's autograd in
//! `learner`'s tests.
//!
//! LayerNorm + ReLU, per row of width `H` (PyTorch `LayerNorm(H)`, eps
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
//!
//! Dropout masks are never stored: element `(row, col)` of pass `seed` is kept
//! when a hash of the three is at least `p`, so the backward pass recomputes
//! exactly the forward's mask.

// The row kernels index fixed-size arrays (`[f32; H]`) in plain `for` loops on
// purpose: with constant bounds LLVM vectorises them without bounds checks,
// which the iterator chains clippy prefers did not get (measured, see the docs).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;
use sfcomp_core::arch::LAYER_NORM_EPS;
use sfcomp_core::mlp::vectorised;

mod block;
mod tensors;
pub use block::{block_bwd, block_fwd, Block, BlockCache};
pub use tensors::{not_cpu, tensor, to_vec, with_f32, with_f32_2};

/// Rows per rayon task: enough work (8 K values at H = 128) to amortise a task.
const ROWS: usize = 64;

/// Dropout of one pass: drop probability `p`, and the pass's seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dropout {
    /// Probability of zeroing an element, in `[0, 1)`.
    pub p: f32,
    /// Seed of this pass's masks (one per layer and pass).
    pub seed: u64,
}

impl Dropout {
    /// Scale of the kept elements, `1 / (1 - p)`.
    #[inline(always)]
    fn scale(&self) -> f32 {
        1.0 / (1.0 - self.p)
    }

    /// Multiplier of element `(row, col)`: 0 (dropped) or `1 / (1 - p)`.
    #[inline(always)]
    fn factor(&self, row: usize, col: usize) -> f32 {
        let h = mix64(self.seed ^ mix64(((row as u64) << 20) ^ col as u64));
        let u = (h >> 40) as f32 * (1.0 / 16_777_216.0);
        if u < self.p {
            0.0
        } else {
            self.scale()
        }
    }
}

/// Sum of a slice with four independent 8-wide accumulators, so that it
/// vectorises (a plain `iter().sum()` of `f32` is one sequential chain).
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [[0.0f32; 8]; 4];
    let mut it = x.chunks_exact(32);
    for c in &mut it {
        for (a, v) in acc.iter_mut().zip(c.chunks_exact(8)) {
            for j in 0..8 {
                a[j] += v[j];
            }
        }
    }
    let mut s = [0.0f32; 8];
    for a in &acc {
        for j in 0..8 {
            s[j] += a[j];
        }
    }
    s.iter().sum::<f32>() + it.remainder().iter().sum::<f32>()
}

/// Dot product with four independent 8-wide accumulators (see [`sum`]).
#[inline(always)]
pub fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [[0.0f32; 8]; 4];
    let mut ix = x.chunks_exact(32);
    let mut iy = y.chunks_exact(32);
    for (c, d) in (&mut ix).zip(&mut iy) {
        for (a, (u, v)) in acc.iter_mut().zip(c.chunks_exact(8).zip(d.chunks_exact(8))) {
            for j in 0..8 {
                a[j] += u[j] * v[j];
            }
        }
    }
    let mut s = [0.0f32; 8];
    for a in &acc {
        for j in 0..8 {
            s[j] += a[j];
        }
    }
    let tail: f32 = ix
        .remainder()
        .iter()
        .zip(iy.remainder())
        .map(|(u, v)| u * v)
        .sum();
    s.iter().sum::<f32>() + tail
}

/// SplitMix64's finaliser.
#[inline(always)]
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Width of the SF networks' hidden layers, from the core's description of
/// them: the LayerNorm kernels work on fixed-size rows of this width (constant
/// bounds are what lets LLVM vectorise them).
pub const H: usize = sfcomp_core::arch::SF_HIDDEN;

/// A hidden-layer-wide vector.
pub type Row = [f32; H];

/// Row `r` of a `[R, H]` array (`None` past the end).
#[inline(always)]
fn row_at(x: &[f32], r: usize) -> Option<&Row> {
    x.get(r * H..(r + 1) * H).and_then(|s| s.try_into().ok())
}

/// The rows of a `[R, H]` array.
#[inline(always)]
fn rows_of(x: &[f32]) -> impl Iterator<Item = &Row> {
    x.chunks_exact(H).filter_map(|s| s.try_into().ok())
}

/// A `Row` from a slice of exactly `H` values.
///
/// # Errors
/// If the slice has another length.
pub fn row(v: &[f32]) -> candle_core::Result<Row> {
    v.try_into()
        .map_err(|_| candle_core::Error::Msg(format!("expected {H} values, got {}", v.len())))
}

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

/// Where a layer's pre-activation rows come from.
#[derive(Clone, Copy, Debug)]
pub enum PreAct<'a> {
    /// A matrix product's output `[R, H]` (the bias is added by the kernel).
    Rows(&'a [f32]),
    /// The SF input layer of row `r` as `base[r] + a[r] W_a^T`, with
    /// `base = s W_s^T` `[R, H]` computed once per state and shared by the heads,
    /// `act` `[R, A]`, `w_act` the action columns transposed `[A, H]`.
    StateAction {
        /// `s W_s^T`, `[R, H]`.
        base: &'a [f32],
        /// Actions `[R, A]`.
        act: &'a [f32],
        /// Action columns of the weight, `[A, H]`.
        w_act: &'a [f32],
    },
    /// The SF input layer `z = [s, a] W^T` of row `r`, computed in the kernel
    /// (S + A multiply-adds per output; no matrix product with a tiny inner
    /// dimension, no `[R, H]` array): like `StateAction` with the observation
    /// part computed here too.
    Input {
        /// Observations `[R, S]`.
        obs: &'a [f32],
        /// S.
        obs_dim: usize,
        /// Actions `[R, A]`.
        act: &'a [f32],
        /// A.
        act_dim: usize,
        /// `W^T`, `[S + A, H]`.
        w_t: &'a [f32],
    },
}

impl PreAct<'_> {
    #[inline(always)]
    fn fill(&self, r: usize, v: &mut Row) {
        match *self {
            PreAct::Rows(z) => {
                if let Some(zr) = row_at(z, r) {
                    *v = *zr;
                }
            }
            PreAct::StateAction { base, act, w_act } => {
                if let Some(br) = row_at(base, r) {
                    *v = *br;
                }
                let a = w_act.len() / H;
                for (ak, wk) in act[r * a..(r + 1) * a].iter().zip(rows_of(w_act)) {
                    for c in 0..H {
                        v[c] += ak * wk[c];
                    }
                }
            }
            PreAct::Input {
                obs,
                obs_dim,
                act,
                act_dim,
                w_t,
            } => {
                *v = [0.0; H];
                let x = obs[r * obs_dim..(r + 1) * obs_dim]
                    .iter()
                    .chain(&act[r * act_dim..(r + 1) * act_dim]);
                for (xk, wk) in x.zip(rows_of(w_t)) {
                    for c in 0..H {
                        v[c] += xk * wk[c];
                    }
                }
            }
        }
    }
}

/// The pre-activation rows `[rows, H]` of `z` (before the bias), written out:
/// the input of [`block_fwd`], which takes plain rows.
pub fn pre_rows(z: PreAct<'_>, rows: usize) -> Vec<f32> {
    let mut out = vec![[0.0f32; H]; rows];
    for (r, v) in out.iter_mut().enumerate() {
        z.fill(r, v);
    }
    out.into_flattened()
}

/// The output-gradient rows `[rows, H]` of `dy`, written out (for [`block_bwd`]).
pub fn grad_rows(dy: GradIn<'_>, rows: usize) -> Vec<f32> {
    let mut out = vec![[0.0f32; H]; rows];
    for (r, g) in out.iter_mut().enumerate() {
        dy.fill(r, g);
    }
    out.into_flattened()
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

/// Where a layer's output gradient rows come from.
#[derive(Clone, Copy, Debug)]
pub enum GradIn<'a> {
    /// A matrix product's output `[R, H]`.
    Rows(&'a [f32]),
    /// The gradient of a scalar per row `q[r] = y[r] . w`: `dy[r] = dq[r] w`.
    Scalar {
        /// `dL / dq`, `[R]`.
        dq: &'a [f32],
        /// The weight row.
        w: &'a Row,
    },
}

impl GradIn<'_> {
    #[inline(always)]
    fn fill(&self, r: usize, g: &mut Row) {
        match *self {
            GradIn::Rows(d) => {
                if let Some(dr) = row_at(d, r) {
                    *g = *dr;
                }
            }
            GradIn::Scalar { dq, w } => {
                let s = dq[r];
                for (x, wv) in g.iter_mut().zip(w) {
                    *x = s * wv;
                }
            }
        }
    }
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

/// Backward of [`ln_relu_fwd`] (one chunk, sequential): `dz` `[rows, H]`
/// (gradient w.r.t. the matrix product's output, before the bias) and, if
/// `param_grads`, the gradients of the bias, gamma and beta (else empty vectors).
#[allow(clippy::too_many_arguments)]
pub fn ln_relu_bwd(
    dy: GradIn<'_>,
    y: &[f32],
    cache: &LnCache,
    gamma: &Row,
    rows: usize,
    drop: Option<Dropout>,
    param_grads: bool,
) -> (Vec<f32>, LnGrads) {
    vectorised(
        #[inline(always)]
        || {
            let mut dz = vec![[0.0f32; H]; rows];
            let (mut dbias, mut dgamma, mut dbeta) = ([0.0f32; H], [0.0f32; H], [0.0f32; H]);
            let mut g = [0.0f32; H];
            let ys = rows_of(y);
            let xs = rows_of(&cache.xhat);
            for (((r, yr), xr), d) in ys.enumerate().zip(xs).zip(dz.iter_mut()) {
                dy.fill(r, &mut g);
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

/// `q[r] = y[r] . w + b` for every row of `y` `[R, H]`.
pub fn row_dot(y: &[f32], w: &Row, b: f32) -> Vec<f32> {
    vectorised(
        #[inline(always)]
        || y.chunks_exact(H).map(|yr| dot(yr, w) + b).collect(),
    )
}

/// `out[r, k] += x[r] . w[k]` for `x` `[R, H]`, `w` `[K, H]`, `out` `[R, K]`.
pub fn add_row_dots(x: &[f32], w: &[f32], out: &mut [f32]) {
    vectorised(
        #[inline(always)]
        || {
            let k = w.len() / H;
            if k == 0 {
                return;
            }
            for (xr, o) in rows_of(x).zip(out.chunks_exact_mut(k)) {
                for (ov, wk) in o.iter_mut().zip(rows_of(w)) {
                    *ov += dot(xr, wk);
                }
            }
        },
    )
}

/// The squared error of one output per row, `psi[r] = y[r] . w + b` against
/// `target[r]`, in one pass over `y` `[R, H]`: returns `dpsi = scale (psi - target)`
/// and `dw = sum_r dpsi[r] y[r]`, and adds `sum_r (psi - target)^2` to `loss`.
pub fn mse_row_dot(
    y: &[f32],
    w: &Row,
    b: f32,
    target: &[f32],
    scale: f32,
    loss: &mut f64,
) -> (Vec<f32>, Vec<f32>) {
    vectorised(
        #[inline(always)]
        || {
            let mut dw = [0.0f32; H];
            let mut dpsi = Vec::with_capacity(target.len());
            for (yr, t) in rows_of(y).zip(target) {
                let e = dot(yr, w) + b - t;
                *loss += f64::from(e * e);
                let d = scale * e;
                for c in 0..H {
                    dw[c] += d * yr[c];
                }
                dpsi.push(d);
            }
            (dpsi, dw.to_vec())
        },
    )
}

/// [`mse_row_dot`] with a weight per row (prioritised replay's importance
/// weights): the loss sums `w_r e_r^2`, the gradient is `scale w_r e_r`;
/// returns `(dpsi, dw, |e_r|)`, the last each row's TD error.
pub fn mse_row_dot_weighted(
    y: &[f32],
    w: &Row,
    b: f32,
    target: &[f32],
    scale: f32,
    weights: &[f32],
    loss: &mut f64,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    vectorised(
        #[inline(always)]
        || {
            let mut dw = [0.0f32; H];
            let mut dpsi = Vec::with_capacity(target.len());
            let mut errors = Vec::with_capacity(target.len());
            for ((yr, t), wr) in rows_of(y).zip(target).zip(weights) {
                let e = dot(yr, w) + b - t;
                *loss += f64::from(wr * e * e);
                errors.push(e.abs());
                let d = scale * wr * e;
                for c in 0..H {
                    dw[c] += d * yr[c];
                }
                dpsi.push(d);
            }
            (dpsi, dw.to_vec(), errors)
        },
    )
}

/// Bias and SiLU of `rows` rows of width `h`: returns `(silu(z + b), z + b)`.
pub fn bias_silu_fwd(z: &[f32], bias: &[f32], h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut pre = z.to_vec();
    let mut out = vec![0.0f32; z.len()];
    pre.par_chunks_mut(ROWS * h)
        .zip(out.par_chunks_mut(ROWS * h))
        .for_each(|(pc, oc)| {
            vectorised(
                #[inline(always)]
                || {
                    for (pr, or) in pc.chunks_exact_mut(h).zip(oc.chunks_exact_mut(h)) {
                        for ((p, o), b) in pr.iter_mut().zip(or.iter_mut()).zip(bias) {
                            *p += b;
                            // The core's branch-free sigmoid vectorises; libm's expf does not.
                            *o = *p * sfcomp_core::math::sigmoid(*p);
                        }
                    }
                },
            )
        });
    (out, pre)
}

/// Backward of SiLU: `dz = dy silu'(pre)`, and the bias gradient (column sums of `dz`).
pub fn silu_bwd(dy: &[f32], pre: &[f32], h: usize) -> (Vec<f32>, Vec<f32>) {
    let mut dz = vec![0.0f32; dy.len()];
    let parts: Vec<Vec<f32>> = dz
        .par_chunks_mut(ROWS * h)
        .zip(dy.par_chunks(ROWS * h).zip(pre.par_chunks(ROWS * h)))
        .map(|(dc, (gc, pc))| {
            vectorised(
                #[inline(always)]
                || silu_bwd_chunk(dc, gc, pc, h),
            )
        })
        .collect();
    let mut db = vec![0.0f32; h];
    for p in &parts {
        for (a, b) in db.iter_mut().zip(p) {
            *a += b;
        }
    }
    (dz, db)
}

/// One chunk of [`silu_bwd`]: fills `dc` and returns its bias gradient.
#[inline(always)]
fn silu_bwd_chunk(dc: &mut [f32], gc: &[f32], pc: &[f32], h: usize) -> Vec<f32> {
    let mut db = vec![0.0f32; h];
    for ((dr, gr), pr) in dc
        .chunks_exact_mut(h)
        .zip(gc.chunks_exact(h))
        .zip(pc.chunks_exact(h))
    {
        for (((d, g), p), b) in dr.iter_mut().zip(gr).zip(pr).zip(db.iter_mut()) {
            let s = sfcomp_core::math::sigmoid(*p);
            *d = g * s * (1.0 + p * (1.0 - s));
            *b += *d;
        }
    }
    db
}

/// Column sums of a `[rows, h]` matrix.
pub fn col_sums(x: &[f32], h: usize) -> Vec<f32> {
    vectorised(
        #[inline(always)]
        || {
            let mut s = vec![0.0f32; h];
            for r in x.chunks_exact(h) {
                for (a, b) in s.iter_mut().zip(r) {
                    *a += b;
                }
            }
            s
        },
    )
}

/// Makes the system allocator keep the learner's working memory between passes.
///
/// The passes allocate and free arrays of a few hundred KiB per chunk. glibc's
/// malloc serves blocks above its mmap threshold (128 KiB at start) with fresh
/// pages, and returns the top of a heap to the system once more than its trim
/// threshold (also 128 KiB) is free there; either way the next chunk's arrays
/// are fresh pages, zeroed by the kernel one page fault at a time (a sixth of an
/// SAC update at mini-batch 4096 went to that). Freeing one block that was
/// served by mmap raises both thresholds (mmap to that block's size, trim to
/// twice it; glibc's documented dynamic thresholds, see mallopt(3)), so this
/// allocates and frees one block of [`PRIME_BYTES`] once per process. Elsewhere
/// (other allocators) it is one allocation and nothing else.
pub fn prime_allocator() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let v: Vec<u8> = Vec::with_capacity(PRIME_BYTES);
        drop(std::hint::black_box(v));
    });
}

/// Size of [`prime_allocator`]'s block: 16 MiB, under glibc's cap of 32 MiB for
/// the dynamic mmap threshold, above a chunk's working set.
pub const PRIME_BYTES: usize = 16 << 20;

/// Standard normal samples, `n` of them, from `seed`: fixed blocks of 4096 values,
/// each from its own generator, so the values do not depend on the thread count.
pub fn normals(n: usize, seed: u64) -> Vec<f32> {
    const BLOCK: usize = 4096;
    let mut out = vec![0.0f32; n];
    out.par_chunks_mut(BLOCK).enumerate().for_each(|(i, c)| {
        let mut rng = sfcomp_core::rng::seeded(mix64(seed ^ mix64(i as u64)));
        for v in c.iter_mut() {
            *v = sfcomp_core::rng::normal(&mut rng);
        }
    });
    out
}

#[cfg(test)]
mod tests;
