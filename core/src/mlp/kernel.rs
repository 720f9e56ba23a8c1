//! The matrix kernel's shared parts: the borrowed weight view [`Matrix`], the
//! reductions (`sum`, `dot`, pairwise tree sums) every layer shares so that
//! all paths add in the same order, and how a kernel multiplies and adds
//! ([`Arithmetic`]). The register tiles themselves are in `tiles.rs`, once per
//! instruction set; `dispatch.rs` picks one at run time.

use super::dispatch::{self, Kernel};

/// Pairwise reduction of a fixed-size array: at each level the upper part is
/// added onto the lower (`t[i] += t[rest + i]`), halving the length, so 128
/// values are 7 dependent additions rather than a serial chain. `add` is the
/// element's `+=`; [`tree_sum`] (scalars) and the one-row partial sums (arrays
/// of lanes) both go through here, so they add in the same order.
#[inline(always)]
pub(super) fn pairwise<T: Copy, const N: usize>(x: &[T; N], add: impl Fn(&mut T, T)) -> Option<T> {
    let mut t = *x;
    let mut len = N;
    while len > 1 {
        let half = len / 2;
        let rest = len - half;
        for i in 0..half {
            let upper = t[rest + i];
            add(&mut t[i], upper);
        }
        len = rest;
    }
    t.first().copied()
}

/// Lanes of the vectorised reductions below.
const LANES: usize = 16;

/// `sum(x)` with `LANES` partial sums, so the compiler can vectorise it (a plain
/// left-to-right float sum cannot be reordered).
#[inline(always)]
pub fn sum(x: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut chunks = x.chunks_exact(LANES);
    for c in &mut chunks {
        for (a, v) in acc.iter_mut().zip(c) {
            *a += v;
        }
    }
    for (a, v) in acc.iter_mut().zip(chunks.remainder()) {
        *a += v;
    }
    tree_sum(&acc)
}

/// Pairwise sum of a fixed-size array ([`pairwise`]). Every LayerNorm path
/// (forward, batched, JVP) takes its mean and variance from here, so they agree
/// bit for bit; [`sum`] and [`dot`] end their `LANES` partial sums with it too,
/// and the trainer's LayerNorm rows take theirs from here (its first levels add
/// contiguous halves, which vectorise as whole vector additions).
#[inline(always)]
pub fn tree_sum<const N: usize>(x: &[f32; N]) -> f32 {
    pairwise(x, |a, b| *a += b).unwrap_or(0.0)
}

/// `sum(x * y)`, vectorisable like [`sum`].
#[inline(always)]
pub fn dot(x: &[f32], y: &[f32]) -> f32 {
    let mut acc = [0.0f32; LANES];
    let mut xc = x.chunks_exact(LANES);
    let mut yc = y.chunks_exact(LANES);
    for (a, b) in (&mut xc).zip(&mut yc) {
        for ((s, u), v) in acc.iter_mut().zip(a).zip(b) {
            *s += u * v;
        }
    }
    for ((s, u), v) in acc.iter_mut().zip(xc.remainder()).zip(yc.remainder()) {
        *s += u * v;
    }
    tree_sum(&acc)
}

/// How the matrix kernel multiplies and adds. The two give different last
/// bits, so which one a build uses is a choice, made by the core's `fma`
/// feature and stated here: firmware builds, and everything that claims to
/// reproduce them bit for bit (firmware-sim, the QEMU parity checks), use
/// [`Arithmetic::Separate`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arithmetic {
    /// `a * b + c` rounded twice, as on a Cortex-M4F.
    Separate,
    /// Fused multiply-add, rounded once (hosts with FMA, core feature `fma`).
    Fused,
}

#[inline(always)]
pub(crate) fn le_f32(c: &[u8]) -> f32 {
    // Callers pass 4-byte chunks; any other length decodes as 0 rather than panicking.
    match <[u8; 4]>::try_from(c) {
        Ok(b) => f32::from_le_bytes(b),
        Err(_) => 0.0,
    }
}

/// Decodes little-endian `f32` bytes into `out`, as many as both hold.
#[inline]
pub fn decode_le(bytes: &[u8], out: &mut [f32]) {
    for (o, c) in out.iter_mut().zip(bytes.chunks_exact(4)) {
        *o = le_f32(c);
    }
}

/// The transpose of a `[OUT, IN]` weight matrix, i.e. `IN` rows of `OUT`
/// contiguous little-endian `f32`, borrowed. Row `m` may be a window
/// (`col_offset`, width `OUT`) of a wider stored row of `stride` values, which lets
/// one stored tensor be viewed as several matrices (the observation and action
/// parts of the SF input layer, the mean and log-std parts of the policy output).
///
/// `IN` is a const generic; `OUT` is fixed at construction (the typed layers
/// [`Linear`] and [`HeadLinear`] pin it to their const sizes), so that a
/// multi-head output `[H][F]` needs no `H * F` const expression.
#[derive(Clone, Copy, Debug)]
pub struct Matrix<'a, const IN: usize> {
    pub(super) bytes: &'a [u8],
    pub(super) stride: usize,
    pub(super) col_offset: usize,
    pub(super) out: usize,
}

impl<'a, const IN: usize> Matrix<'a, IN> {
    /// A view of exactly `4 IN out` bytes.
    pub fn new(bytes: &'a [u8], out: usize) -> Option<Self> {
        (bytes.len() == 4 * IN * out).then_some(Self {
            bytes,
            stride: out,
            col_offset: 0,
            out,
        })
    }

    /// A window of `IN` rows starting at `row_offset` and `out` columns starting at
    /// `col_offset` of a stored `[rows][stride]` matrix held in `bytes`.
    pub fn window(
        bytes: &'a [u8],
        stride: usize,
        row_offset: usize,
        col_offset: usize,
        out: usize,
    ) -> Option<Self> {
        if col_offset.checked_add(out)? > stride {
            return None;
        }
        let start = 4 * row_offset.checked_mul(stride)?;
        let len = 4 * IN.checked_mul(stride)?;
        let bytes = bytes.get(start..start.checked_add(len)?)?;
        Some(Self {
            bytes,
            stride,
            col_offset,
            out,
        })
    }

    /// Output size.
    #[inline]
    pub fn out_dim(&self) -> usize {
        self.out
    }

    /// Element `W[o][i]` of the (untransposed) `[OUT, IN]` matrix.
    #[inline]
    pub fn get(&self, o: usize, i: usize) -> f32 {
        let at = 4 * (i * self.stride + self.col_offset + o);
        self.bytes.get(at..at + 4).map_or(0.0, le_f32)
    }

    /// Column `k` of `W` (the derivative of `W x` w.r.t. `x_k`): the JVP seed for a
    /// unit tangent on input `k`. Writes zeros if `k >= IN`.
    #[inline]
    pub fn column_into(&self, k: usize, out: &mut [f32]) {
        let start = 4 * (k * self.stride + self.col_offset);
        match self.bytes.get(start..start + 4 * self.out) {
            Some(row) if k < IN => {
                for (o, c) in out.iter_mut().zip(row.chunks_exact(4)) {
                    *o = le_f32(c);
                }
            }
            _ => out.iter_mut().for_each(|o| *o = 0.0),
        }
    }

    /// `y[r] += W x[r]` for every row `r` (no bias); `y` is row-major with rows
    /// of `out_dim()` values. Rows beyond the shorter of `x` and `y` are ignored.
    /// Runs the kernel chosen for this CPU ([`Kernel::active`]).
    #[inline]
    pub fn matmul_acc(&self, x: &[[f32; IN]], y: &mut [f32]) {
        dispatch::matmul_acc_active(self, x, y);
    }

    /// [`matmul_acc`](Self::matmul_acc) with a chosen kernel; one this CPU
    /// cannot run ([`Kernel::is_supported`]) falls back to
    /// [`Kernel::Portable`]. For tests and benchmarks of each path.
    #[inline]
    pub fn matmul_acc_with(&self, kernel: Kernel, x: &[[f32; IN]], y: &mut [f32]) {
        dispatch::matmul_acc(kernel, self, x, y);
    }

    /// Input rows whose `ow` weights from byte `first` of the row all lie inside
    /// the matrix: all `IN` unless a padded tile reaches past its end (its
    /// lanes then run into the next row, and are never stored).
    #[inline(always)]
    pub(super) fn full_rows(&self, first: usize, ow: usize) -> usize {
        match self.bytes.len().checked_sub(first + 4 * ow) {
            Some(spare) => (spare / (4 * self.stride) + 1).min(IN),
            None => 0,
        }
    }
}
