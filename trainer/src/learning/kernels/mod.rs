//! Fused row kernels of the learner: the elementwise parts of the forward and
//! backward passes that sit between candle's matrix products.
//!
//! candle runs every elementwise op single-threaded and allocates a tensor per
//! op; an SF update at mini-batch 4096 moves `[6 * 4096, 128]` activations
//! through a dozen such ops per layer. These kernels do one layer's bias, dropout,
//! LayerNorm and activation (forward) or their derivatives (backward) in one pass
//! per row, over rayon's pool, and are checked against candle's autograd in
//! `learner`'s tests. One file per layer kind: `layer_norm` (the SF networks'
//! LayerNorm + ReLU), `silu` (the policy's), `block` (any other switch), and
//! `heads` (one output per row).
//!
//! Dropout masks are never stored: element `(row, col)` of pass `seed` is kept
//! when a hash of the three is at least `p`, so the backward pass recomputes
//! exactly the forward's mask.

// The row kernels index fixed-size arrays (`[f32; H]`) in plain `for` loops on
// purpose: with constant bounds LLVM vectorises them without bounds checks,
// which the iterator chains clippy prefers did not get (measured, see the docs).
#![allow(clippy::needless_range_loop)]

use rayon::prelude::*;
use sfcomp_core::mlp::vectorised;

mod block;
mod heads;
mod layer_norm;
mod silu;
mod tensors;
pub use block::{block_bwd, block_fwd, Block, BlockCache};
pub use heads::{add_row_dots, mse_row_dot, mse_row_dot_weighted, row_dot};
pub use layer_norm::{ln_relu_bwd, ln_relu_fwd, LnCache, LnGrads, LnParams};
pub use silu::{bias_silu_fwd, silu_bwd};
pub use tensors::{
    count_multiply_adds, matmul, multiply_adds, not_cpu, tensor, to_vec, with_f32, with_f32_2,
};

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

/// `acc += sum_k x_k w_t[k]` over the rows `w_t[k]` of `w_t` `[K, H]`, in `k`
/// order: the products of an inner dimension too small for a matrix product
/// (the SF input layer's `K = S + A`, a handful).
#[inline(always)]
fn add_products<'a>(acc: &mut Row, x: impl Iterator<Item = &'a f32>, w_t: &[f32]) {
    for (xk, wk) in x.zip(rows_of(w_t)) {
        for c in 0..H {
            acc[c] += xk * wk[c];
        }
    }
}

/// `x W^T` `[R, H]` for `x` `[R, K]` and `w_t = W^T` `[K, H]` with a small `K`
/// (the observation part of the SF input layer, shared by the heads): `K`
/// multiply-adds per output as in [`PreAct::Input`], rows over rayon's pool.
/// (candle's product of this shape ran on one thread, with the other core
/// idle, and its output was then copied out.)
pub fn small_inner_product(x: &[f32], k: usize, w_t: &[f32]) -> Vec<f32> {
    let k = k.max(1);
    count_multiply_adds(x.len() / k * k * H);
    // Collected in parallel: no zero-filled array written first on one thread.
    let rows: Vec<Row> = x
        .par_chunks_exact(k)
        .map(|xr| {
            vectorised(
                #[inline(always)]
                || {
                    let mut o = [0.0f32; H];
                    add_products(&mut o, xr.iter(), w_t);
                    o
                },
            )
        })
        .collect();
    rows.into_flattened()
}

/// A `Row` from a slice of exactly `H` values.
///
/// # Errors
/// If the slice has another length.
pub fn row(v: &[f32]) -> candle_core::Result<Row> {
    v.try_into()
        .map_err(|_| candle_core::Error::Msg(format!("expected {H} values, got {}", v.len())))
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
    /// Multiply-adds of [`fill`](Self::fill) for one row (the input layer's
    /// product where it is fused here).
    pub fn multiply_adds_per_row(&self) -> usize {
        match *self {
            PreAct::Rows(_) => 0,
            PreAct::StateAction { w_act, .. } => w_act.len(),
            PreAct::Input { w_t, .. } => w_t.len(),
        }
    }

    /// Row `r`: a borrow of the product's row, or computed into `tmp` (the
    /// fused input layer). Borrowing spares a 512-byte copy per row, which LLVM
    /// makes a `memcpy` call.
    #[inline(always)]
    fn row<'b>(&'b self, r: usize, tmp: &'b mut Row) -> &'b Row {
        match *self {
            PreAct::Rows(z) => row_at(z, r).unwrap_or(tmp),
            PreAct::StateAction { base, act, w_act } => {
                let a = w_act.len() / H;
                if let Some(br) = row_at(base, r) {
                    *tmp = *br;
                }
                add_products(tmp, act[r * a..(r + 1) * a].iter(), w_act);
                tmp
            }
            PreAct::Input {
                obs,
                obs_dim,
                act,
                act_dim,
                w_t,
            } => {
                *tmp = [0.0; H];
                let x = obs[r * obs_dim..(r + 1) * obs_dim]
                    .iter()
                    .chain(&act[r * act_dim..(r + 1) * act_dim]);
                add_products(tmp, x, w_t);
                tmp
            }
        }
    }
}

/// The pre-activation rows `[rows, H]` of `z` (before the bias), written out:
/// the input of [`block_fwd`], which takes plain rows.
pub fn pre_rows(z: PreAct<'_>, rows: usize) -> Vec<f32> {
    count_multiply_adds(rows * z.multiply_adds_per_row());
    let mut out = vec![[0.0f32; H]; rows];
    let mut tmp = [0.0f32; H];
    for (r, v) in out.iter_mut().enumerate() {
        *v = *z.row(r, &mut tmp);
    }
    out.into_flattened()
}

/// The output-gradient rows `[rows, H]` of `dy`, written out (for [`block_bwd`]).
pub fn grad_rows(dy: GradIn<'_>, rows: usize) -> Vec<f32> {
    let mut out = vec![[0.0f32; H]; rows];
    let mut tmp = [0.0f32; H];
    for (r, g) in out.iter_mut().enumerate() {
        *g = *dy.row(r, &mut tmp);
    }
    out.into_flattened()
}

/// The rows of a chunk that a backward pass runs on: all `len` of them, or
/// a picked subset. The policy loss takes the smaller of the two twins' values
/// per row, so each row's gradient goes through one twin only; the other
/// twin's pass on that row would carry exact zeros. Output row `k` of a
/// backward kernel is source row [`source`](Self::source)`(k)` of the forward
/// caches (and of the dropout masks); its input gradients are indexed by `k`.
#[derive(Clone, Copy, Debug)]
pub enum RowSet<'a> {
    /// Rows `0..len`.
    All(usize),
    /// These rows, in this order.
    Picked(&'a [usize]),
}

impl RowSet<'_> {
    /// Output rows.
    #[inline(always)]
    pub fn len(&self) -> usize {
        match *self {
            RowSet::All(n) => n,
            RowSet::Picked(p) => p.len(),
        }
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The forward row of output row `k`.
    #[inline(always)]
    pub fn source(&self, k: usize) -> usize {
        match *self {
            RowSet::All(_) => k,
            RowSet::Picked(p) => p[k],
        }
    }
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
    /// Rows of gradient it holds.
    pub fn rows(&self) -> usize {
        match *self {
            GradIn::Rows(d) => d.len() / H,
            GradIn::Scalar { dq, .. } => dq.len(),
        }
    }

    /// Row `r`: a borrow of the product's row, or `dq[r] w` computed into `tmp`.
    #[inline(always)]
    fn row<'b>(&'b self, r: usize, tmp: &'b mut Row) -> &'b Row {
        match *self {
            GradIn::Rows(d) => row_at(d, r).unwrap_or(tmp),
            GradIn::Scalar { dq, w } => {
                let s = dq[r];
                for c in 0..H {
                    tmp[c] = s * w[c];
                }
                tmp
            }
        }
    }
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
