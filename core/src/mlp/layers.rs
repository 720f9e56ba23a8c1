//! The layers over borrowed weights: [`Vector`], [`Linear`], [`HeadLinear`],
//! [`LayerNorm`] and the activations, each with its forward-mode JVP, all
//! built on the matrix kernel.

use super::dispatch::with_active_kernel;
use super::kernel::{decode_le, dot, le_f32, sum, tree_sum, Matrix};
use crate::arch::{LAYER_NORM_EPS, SELU_ALPHA, SELU_LAMBDA};
use crate::math;

/// A length-`N` vector of little-endian `f32` in borrowed bytes.
#[derive(Clone, Copy, Debug)]
pub struct Vector<'a, const N: usize> {
    bytes: &'a [u8],
}

impl<'a, const N: usize> Vector<'a, N> {
    /// A view of `bytes`, which must hold exactly `4 N` bytes.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        (bytes.len() == 4 * N).then_some(Self { bytes })
    }

    /// Element `i` (0 past the end).
    #[inline]
    pub fn get(&self, i: usize) -> f32 {
        self.bytes.get(4 * i..4 * i + 4).map_or(0.0, le_f32)
    }

    /// All elements, decoded.
    #[inline(always)]
    pub fn to_array(&self) -> [f32; N] {
        let mut out = [0.0; N];
        decode_le(self.bytes, &mut out);
        out
    }
}

/// `x = relu(gamma (x - mean) / sigma + beta)` for `K` rows side by side: the
/// means of all rows, then their inverse deviations, then the affine map, so
/// that the rows' dependent chains (two reductions and a square root each)
/// overlap. The squares live in one row's buffer at a time: a `[K][N]` buffer
/// of them cost a `memset` call and a store and reload of every value
/// (docs/benchmarks.md). Every row gets exactly the operations it would
/// get alone. Compiled for the active kernel's instruction set, and inlined
/// only into that copy: inlined into its callers (when they looped over rows),
/// LLVM vectorised across the rows with gathers instead of along the row.
#[inline(never)]
fn layer_norm_relu_rows<const K: usize, const N: usize>(
    x: &mut [[f32; N]; K],
    g: &[f32; N],
    b: &[f32; N],
) {
    with_active_kernel(
        #[inline(always)]
        || layer_norm_relu_rows_here(x, g, b),
    )
}

#[inline(always)]
fn layer_norm_relu_rows_here<const K: usize, const N: usize>(
    x: &mut [[f32; N]; K],
    g: &[f32; N],
    b: &[f32; N],
) {
    let n = N as f32;
    // Plain loops, not `core::array::from_fn`: that one was not inlined, so
    // the means and deviations ran in an out-of-line copy compiled for the
    // baseline instruction set (SSE, 4 lanes) whatever the active kernel.
    let mut mean = [0.0f32; K];
    for (m, row) in mean.iter_mut().zip(x.iter()) {
        *m = tree_sum(row) / n;
    }
    let mut inv = [0.0f32; K];
    for ((s, row), m) in inv.iter_mut().zip(x.iter_mut()).zip(mean) {
        let mut q = [0.0f32; N];
        for (q, v) in q.iter_mut().zip(row.iter_mut()) {
            *v -= m;
            *q = *v * *v;
        }
        *s = 1.0 / math::sqrt(tree_sum(&q) / n + LAYER_NORM_EPS);
    }
    for (row, inv) in x.iter_mut().zip(inv) {
        for i in 0..N {
            row[i] = (g[i] * (row[i] * inv) + b[i]).max(0.0);
        }
    }
}

/// `y = W x + b`, PyTorch's `nn.Linear(IN, OUT)`.
#[derive(Clone, Copy, Debug)]
pub struct Linear<'a, const IN: usize, const OUT: usize> {
    /// Weight (transposed view).
    pub weight: Matrix<'a, IN>,
    /// Bias.
    pub bias: Vector<'a, OUT>,
}

impl<'a, const IN: usize, const OUT: usize> Linear<'a, IN, OUT> {
    /// A layer over borrowed weight and bias views (`None` if the weight's output
    /// size is not `OUT`).
    pub fn new(weight: Matrix<'a, IN>, bias: Vector<'a, OUT>) -> Option<Self> {
        (weight.out_dim() == OUT).then_some(Self { weight, bias })
    }

    /// `y = W x + b` for one input.
    #[inline]
    pub fn forward(&self, x: &[f32; IN]) -> [f32; OUT] {
        let mut y = self.bias.to_array();
        self.weight.matmul_acc(core::slice::from_ref(x), &mut y);
        y
    }

    /// `y[r] = W x[r] + b` for a batch of rows.
    #[inline]
    pub fn forward_batch(&self, x: &[[f32; IN]], y: &mut [[f32; OUT]]) {
        let b = self.bias.to_array();
        for yr in y.iter_mut() {
            *yr = b;
        }
        self.weight.matmul_acc(x, y.as_flattened_mut());
    }

    /// Tangents: `dy[r] = W dx[r]` (the bias does not move).
    #[inline]
    pub fn jvp_batch(&self, dx: &[[f32; IN]], dy: &mut [[f32; OUT]]) {
        for yr in dy.iter_mut() {
            *yr = [0.0; OUT];
        }
        self.weight.matmul_acc(dx, dy.as_flattened_mut());
    }
}

/// A linear layer whose `H * F` outputs are read as `H` heads of `F` values
/// (output `o = h F + f`, as PyTorch's `view(H, F)`).
#[derive(Clone, Copy, Debug)]
pub struct HeadLinear<'a, const IN: usize, const H: usize, const F: usize> {
    /// Weight (transposed view), `H F` outputs.
    pub weight: Matrix<'a, IN>,
    /// Bias, `H F` values.
    pub bias: &'a [u8],
}

impl<'a, const IN: usize, const H: usize, const F: usize> HeadLinear<'a, IN, H, F> {
    /// A layer over borrowed views (`None` unless both have `H F` outputs).
    pub fn new(weight: Matrix<'a, IN>, bias: &'a [u8]) -> Option<Self> {
        (weight.out_dim() == H * F && bias.len() == 4 * H * F).then_some(Self { weight, bias })
    }

    /// The bias as `[H][F]`.
    #[inline]
    pub fn bias_heads(&self) -> [[f32; F]; H] {
        let mut b = [[0.0; F]; H];
        decode_le(self.bias, b.as_flattened_mut());
        b
    }

    /// `y[r] = W x[r] + b` for a batch of rows.
    #[inline]
    pub fn forward_batch(&self, x: &[[f32; IN]], y: &mut [[[f32; F]; H]]) {
        let b = self.bias_heads();
        for yr in y.iter_mut() {
            *yr = b;
        }
        self.weight
            .matmul_acc(x, y.as_flattened_mut().as_flattened_mut());
    }

    /// Tangents: `dy[r] = W dx[r]`.
    #[inline]
    pub fn jvp_batch(&self, dx: &[[f32; IN]], dy: &mut [[[f32; F]; H]]) {
        for yr in dy.iter_mut() {
            *yr = [[0.0; F]; H];
        }
        self.weight
            .matmul_acc(dx, dy.as_flattened_mut().as_flattened_mut());
    }
}

/// PyTorch's `nn.LayerNorm(N)` with elementwise affine and eps = 1e-5.
#[derive(Clone, Copy, Debug)]
pub struct LayerNorm<'a, const N: usize> {
    /// Scale `gamma`.
    pub weight: Vector<'a, N>,
    /// Shift `beta`.
    pub bias: Vector<'a, N>,
}

impl<'a, const N: usize> LayerNorm<'a, N> {
    /// A layer over borrowed `gamma` and `beta`.
    pub const fn new(weight: Vector<'a, N>, bias: Vector<'a, N>) -> Self {
        Self { weight, bias }
    }

    /// Normalises `x` in place and returns `(xhat, 1/sigma)` for the JVP.
    #[inline(always)]
    fn normalise(x: &[f32; N]) -> ([f32; N], f32) {
        let n = N as f32;
        let mean = tree_sum(x) / n;
        let mut xhat = [0.0; N];
        let mut sq = [0.0; N];
        for ((h, q), v) in xhat.iter_mut().zip(sq.iter_mut()).zip(x.iter()) {
            *h = v - mean;
            *q = *h * *h;
        }
        let inv = 1.0 / math::sqrt(tree_sum(&sq) / n + LAYER_NORM_EPS);
        for h in xhat.iter_mut() {
            *h *= inv;
        }
        (xhat, inv)
    }

    /// `y = gamma xhat + beta`, in place.
    #[inline]
    pub fn forward(&self, x: &mut [f32; N]) {
        let (xhat, _) = Self::normalise(x);
        let (g, b) = (self.weight.to_array(), self.bias.to_array());
        for i in 0..N {
            x[i] = g[i] * xhat[i] + b[i];
        }
    }

    /// Forward on `x` and JVP on its tangents `dx`, both in place.
    #[inline]
    pub fn forward_jvp(&self, x: &mut [f32; N], dx: &mut [[f32; N]]) {
        let (xhat, inv) = Self::normalise(x);
        let (g, b) = (self.weight.to_array(), self.bias.to_array());
        let n = N as f32;
        for t in dx.iter_mut() {
            let mt = sum(t) / n;
            let mxt = dot(&xhat, t) / n;
            for i in 0..N {
                t[i] = g[i] * inv * (t[i] - mt - xhat[i] * mxt);
            }
        }
        for i in 0..N {
            x[i] = g[i] * xhat[i] + b[i];
        }
    }
}

impl<'a, const N: usize> LayerNorm<'a, N> {
    /// `relu(LayerNorm(x))` for a batch of `R` rows, in place (the SF nets'
    /// hidden block). Decodes `gamma`/`beta` once for all rows and fuses the ReLU.
    #[inline]
    pub fn forward_relu_rows<const R: usize>(&self, x: &mut [[f32; N]; R]) {
        let (g, b) = (self.weight.to_array(), self.bias.to_array());
        layer_norm_relu_rows(x, &g, &b);
    }

    /// [`forward_relu_rows`](Self::forward_relu_rows) plus the JVP of each row's
    /// `T` tangents: `dy = [y > 0] gamma/sigma (t - mean t - xhat mean(xhat t))`.
    #[inline]
    pub fn forward_relu_jvp_rows<const T: usize>(
        &self,
        x: &mut [[f32; N]],
        dx: &mut [[[f32; N]; T]],
    ) {
        with_active_kernel(
            #[inline(always)]
            || self.forward_relu_jvp_rows_here(x, dx),
        )
    }

    #[inline(always)]
    fn forward_relu_jvp_rows_here<const T: usize>(
        &self,
        x: &mut [[f32; N]],
        dx: &mut [[[f32; N]; T]],
    ) {
        let (g, b) = (self.weight.to_array(), self.bias.to_array());
        let n = N as f32;
        for (row, tr) in x.iter_mut().zip(dx.iter_mut()) {
            let (xhat, inv) = Self::normalise(row);
            let mut gate = [0.0f32; N];
            for i in 0..N {
                let y = g[i] * xhat[i] + b[i];
                row[i] = y.max(0.0);
                gate[i] = if y > 0.0 { g[i] * inv } else { 0.0 };
            }
            for t in tr.iter_mut() {
                let mt = sum(t) / n;
                let mxt = dot(&xhat, t) / n;
                for i in 0..N {
                    t[i] = gate[i] * (t[i] - mt - xhat[i] * mxt);
                }
            }
        }
    }
}

pub use crate::arch::Activation;

impl Activation {
    /// `f(x)`.
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::Relu => x.max(0.0),
            Activation::Silu => x * math::sigmoid(x),
            Activation::Tanh => math::tanh(x),
            Activation::Selu => {
                if x > 0.0 {
                    SELU_LAMBDA * x
                } else {
                    SELU_LAMBDA * SELU_ALPHA * (math::exp(x) - 1.0)
                }
            }
        }
    }

    /// `f'(x)` at the pre-activation `x`.
    #[inline(always)]
    pub fn derivative(self, x: f32) -> f32 {
        match self {
            Activation::Relu => {
                if x > 0.0 {
                    1.0
                } else {
                    0.0
                }
            }
            Activation::Silu => {
                let s = math::sigmoid(x);
                s * (1.0 + x * (1.0 - s))
            }
            Activation::Tanh => {
                let t = math::tanh(x);
                1.0 - t * t
            }
            Activation::Selu => {
                if x > 0.0 {
                    SELU_LAMBDA
                } else {
                    SELU_LAMBDA * SELU_ALPHA * math::exp(x)
                }
            }
        }
    }

    /// Applies `f` to every element in place (vectorised for the active
    /// kernel's instruction set).
    #[inline]
    pub fn forward<const N: usize>(self, x: &mut [f32; N]) {
        with_active_kernel(
            #[inline(always)]
            || {
                for v in x.iter_mut() {
                    *v = self.apply(*v);
                }
            },
        )
    }

    /// [`forward`](Self::forward) over a slice of any length, out of line:
    /// one copy of the code for every width (the fixed-size version is
    /// unrolled per width, which a firmware pays for in flash).
    #[inline(never)]
    pub fn forward_slice(self, x: &mut [f32]) {
        with_active_kernel(
            #[inline(always)]
            || {
                for v in x.iter_mut() {
                    *v = self.apply(*v);
                }
            },
        )
    }

    /// [`forward_jvp`](Self::forward_jvp) over a slice `x` and its tangents,
    /// rows of `x.len()` values one after another in `tangents`, out of line.
    #[inline(never)]
    pub fn forward_jvp_slice(self, x: &mut [f32], tangents: &mut [f32]) {
        let n = x.len();
        for (k, xv) in x.iter_mut().enumerate() {
            let d = self.derivative(*xv);
            for t in tangents.chunks_exact_mut(n.max(1)) {
                t[k] *= d;
            }
            *xv = self.apply(*xv);
        }
    }

    /// Applies `f` to `x` and `f'(x)` to each tangent row, in place.
    #[inline]
    pub fn forward_jvp<const N: usize>(self, x: &mut [f32; N], dx: &mut [[f32; N]]) {
        with_active_kernel(
            #[inline(always)]
            || self.forward_jvp_here(x, dx),
        )
    }

    #[inline(always)]
    fn forward_jvp_here<const N: usize>(self, x: &mut [f32; N], dx: &mut [[f32; N]]) {
        if self == Activation::Relu {
            // Cheaper than the generic path: a mask, no transcendental.
            for t in dx.iter_mut() {
                for (tv, xv) in t.iter_mut().zip(x.iter()) {
                    if *xv <= 0.0 {
                        *tv = 0.0;
                    }
                }
            }
        } else {
            let mut d = [0.0; N];
            for (dv, xv) in d.iter_mut().zip(x.iter()) {
                *dv = self.derivative(*xv);
            }
            for t in dx.iter_mut() {
                for (tv, dv) in t.iter_mut().zip(d.iter()) {
                    *tv *= dv;
                }
            }
        }
        self.forward(x);
    }
}
