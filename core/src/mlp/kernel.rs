//! The matrix kernel: `y += W x` over a batch of rows, with `W` borrowed as
//! little-endian `f32` bytes stored transposed (`[IN][OUT]`), and the
//! reductions (`sum`, `dot`, pairwise tree sums) every layer shares so that
//! all paths add in the same order.
//!
//! Register tiles are sized at compile time for the vector width the code is
//! generated for; with the core's `fma` feature on a target with FMA the
//! products fuse (different last bits from a firmware build).

/// 512-bit vectors with fused multiply-adds: AVX-512 and a build that lifts
/// LLVM's 256-bit preference (see build.rs); the core's `fma` feature is what
/// lets [`mul_add`] fuse.
const ZMM: bool = cfg!(all(
    sfcomp_zmm,
    target_feature = "avx512f",
    feature = "fma",
    target_feature = "fma"
));
/// AVX with fused multiply-adds (any vector width).
pub(crate) const AVX_FMA: bool = cfg!(all(
    target_feature = "avx",
    feature = "fma",
    target_feature = "fma"
));
const AVX: bool = cfg!(target_feature = "avx");
/// 32 vector registers (AVX-512VL gives ymm16-31 too): room for a padded
/// 32 x 5 remainder tile's 20 accumulators, which spill with AVX2's 16.
const REGS32: bool = cfg!(target_feature = "avx512vl");

/// Outputs x rows of the matrix kernel's register tile. With AVX: 32 outputs
/// (4 vector registers) x 6 rows = 24 vector accumulators, which fit AVX-512VL's
/// 32 registers with room for the weights (the best of 16 x 6, 8 x 6, 8 x 8,
/// 16 x 4 and 32 x 4 in docs/benchmarks.md) when the kernel fuses multiply-adds; 16 x 4 when it does not (see below). Without
/// SIMD (Cortex-M4F: 32 single-precision registers) 4 x 5 = 20 scalar
/// accumulators stay in registers instead of being reloaded for every multiply.
/// With zmm: 64 outputs = 4 zmm x 6 rows, the same 24 accumulators.
/// AVX without fused multiply-add (the core without `fma`): LLVM leaves the
/// 32 x 6 tile of separate multiplies and adds scalar (docs/benchmarks.md);
/// 16 x 4 vectorises.
const OUT_TILE: usize = if ZMM {
    64
} else if AVX_FMA {
    32
} else if AVX {
    16
} else {
    4
};
const ROW_TILE: usize = if AVX_FMA {
    6
} else if AVX {
    4
} else {
    5
};

/// Outputs of the register tile when the batch is a single row and the build
/// has no fused multiply-add (AVX: 8 vector accumulators, enough independent
/// chains to hide the latency; with FMA, [`Matrix::one_row`] splits instead).
const WIDE_ONE_ROW: usize = if AVX { 64 } else { OUT_TILE };

/// `f32` lanes of one vector register of the build.
const VEC: usize = if ZMM {
    16
} else if AVX {
    8
} else {
    1
};

/// Partial sums of a one-row product ([`Matrix::one_row`]), and the outputs of
/// its full tile: 4 zmm x 4 sums, or 8 ymm x 2, i.e. 16 multiply-add chains in
/// flight and 16 accumulators within the 32 vector registers either way: the
/// fastest split of the MSF step in docs/benchmarks.md for each width.
const ONE_ROW_SPLIT: usize = if ZMM { 4 } else { 2 };
/// See [`ONE_ROW_SPLIT`].
const ONE_ROW_TILE: usize = if ZMM { 4 * VEC } else { 8 * VEC };

/// Pairwise reduction of a fixed-size array: at each level the upper part is
/// added onto the lower (`t[i] += t[rest + i]`), halving the length, so 128
/// values are 7 dependent additions rather than a serial chain. `add` is the
/// element's `+=`; [`tree_sum`] (scalars) and the one-row partial sums (arrays
/// of lanes) both go through here, so they add in the same order.
#[inline(always)]
fn pairwise<T: Copy, const N: usize>(x: &[T; N], add: impl Fn(&mut T, T)) -> Option<T> {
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
/// bit for bit; [`sum`] and [`dot`] end their `LANES` partial sums with it too.
#[inline(always)]
pub(crate) fn tree_sum<const N: usize>(x: &[f32; N]) -> f32 {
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

/// `a b + c`: one fused instruction where the target has FMA and the `fma`
/// feature is on (`f32::mul_add` is std-only on stable Rust; without hardware
/// FMA it would be a slow software call, hence the target-feature guard).
/// The matrix kernel's arithmetic in this build (see [`Arithmetic`]).
pub const ARITHMETIC: Arithmetic = if cfg!(all(feature = "fma", target_feature = "fma")) {
    Arithmetic::Fused
} else {
    Arithmetic::Separate
};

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
fn mul_add(a: f32, b: f32, c: f32) -> f32 {
    #[cfg(all(feature = "fma", target_feature = "fma"))]
    {
        a.mul_add(b, c)
    }
    #[cfg(not(all(feature = "fma", target_feature = "fma")))]
    {
        a * b + c
    }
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
    bytes: &'a [u8],
    stride: usize,
    col_offset: usize,
    out: usize,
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
    #[inline]
    pub fn matmul_acc(&self, x: &[[f32; IN]], y: &mut [f32]) {
        let out = self.out;
        if out == 0 {
            return;
        }
        let rows = x.len().min(y.len() / out);
        let (x, y) = (&x[..rows], &mut y[..rows * out]);
        let mut o0 = 0;
        // One row (the policy, the SF observation block): a tile of `OUT_TILE`
        // outputs would be a chain of only `OUT_TILE / lanes` dependent
        // multiply-adds per input, bound by their latency. With fused
        // multiply-adds the inputs are split over partial sums (`one_row`);
        // without, a wider tile keeps the plain order, so one row gives the
        // bits of a batch (the M4F check's host reference relies on it).
        if rows == 1 && AVX_FMA {
            return self.one_row(&x[0], y);
        }
        if rows == 1 && WIDE_ONE_ROW > OUT_TILE {
            while o0 + WIDE_ONE_ROW <= out {
                self.tile::<WIDE_ONE_ROW, 1>(o0, WIDE_ONE_ROW, x, y, out, o0);
                o0 += WIDE_ONE_ROW;
            }
        }
        while o0 + OUT_TILE <= out {
            self.tile_cols::<OUT_TILE>(o0, OUT_TILE, x, y);
            o0 += OUT_TILE;
        }
        // The last `out - o0 < OUT_TILE` outputs (the SF heads' 25 or 36): one
        // padded tile rather than a run of narrow ones. Every tile costs at least
        // `IN` dependent multiply-adds of latency, however narrow, so 16 + 8 + 1
        // columns took three times the latency of one 32-wide tile. The padding
        // lanes read the next weight row (or zeros past the end) and are never
        // stored; the live lanes see exactly the narrow tiles' operations.
        // With 256-bit vectors only for more than one vector's worth and with 32
        // registers: a remainder of one narrow tile is faster unpadded, and with
        // AVX2's 16 registers the padded tile spills (docs/benchmarks.md).
        if ZMM || (AVX_FMA && REGS32 && out - o0 > 8) {
            let live = out - o0;
            match live {
                0 => {}
                1..=8 => self.tile_cols::<8>(o0, live, x, y),
                9..=16 => self.tile_cols::<16>(o0, live, x, y),
                17..=32 => self.tile_cols::<32>(o0, live, x, y),
                33..=48 => self.tile_cols::<48>(o0, live, x, y),
                _ => self.tile_cols::<64>(o0, live, x, y),
            }
            return;
        }
        if o0 + 16 <= out {
            self.tile_cols::<16>(o0, 16, x, y);
            o0 += 16;
        }
        if o0 + 8 <= out {
            self.tile_cols::<8>(o0, 8, x, y);
            o0 += 8;
        }
        while o0 + 4 <= out {
            self.tile_cols::<4>(o0, 4, x, y);
            o0 += 4;
        }
        while o0 < out {
            self.tile_cols::<1>(o0, 1, x, y);
            o0 += 1;
        }
    }

    /// `y += W x` for a single row with fused multiply-adds. A tile of `OW`
    /// outputs has `OW / VEC` accumulators, each a chain of `IN` dependent
    /// multiply-adds: with fewer than the 8 chains that two FMA ports of 4
    /// cycles' latency need, the policy's layers waited on latency. So the
    /// inputs are split over [`ONE_ROW_SPLIT`] interleaved partial sums (input
    /// `m` into sum `m % P`, the last `IN % P` inputs into one more), added at
    /// the end. The order depends on `IN` only, not on the tile an output falls
    /// in, so a window of a matrix gives the bits of the whole (the policy's
    /// means-only path relies on it). It differs from a batch of rows (equal
    /// within rounding, tested), and only here: batched products and builds
    /// without fused multiply-adds (the Cortex-M4F check's host reference among
    /// them) keep the plain order.
    #[inline(always)]
    fn one_row(&self, x: &[f32; IN], y: &mut [f32]) {
        const P: usize = ONE_ROW_SPLIT;
        let out = self.out;
        let mut o0 = 0;
        while o0 + ONE_ROW_TILE <= out {
            self.split_row::<ONE_ROW_TILE, P>(o0, ONE_ROW_TILE, x, y);
            o0 += ONE_ROW_TILE;
        }
        let live = out - o0;
        match live {
            0 => {}
            l if l <= VEC => self.split_row::<VEC, P>(o0, live, x, y),
            l if l <= 2 * VEC => self.split_row::<{ 2 * VEC }, P>(o0, live, x, y),
            l if l <= 4 * VEC => self.split_row::<{ 4 * VEC }, P>(o0, live, x, y),
            _ => self.split_row::<ONE_ROW_TILE, P>(o0, live, x, y),
        }
    }

    /// Outputs `o0 .. o0 + live` (`live <= OW`) of `y += W x` for one row, with
    /// `P` partial sums (see [`one_row`](Self::one_row)).
    #[inline(always)]
    fn split_row<const OW: usize, const P: usize>(
        &self,
        o0: usize,
        live: usize,
        x: &[f32; IN],
        y: &mut [f32],
    ) {
        let live = live.min(OW);
        let Some(yt) = y.get_mut(o0..o0 + live) else {
            return;
        };
        let mut acc = [[0.0f32; OW]; P];
        if let Ok(full_tile) = <&[f32; OW]>::try_from(&*yt) {
            acc[0] = *full_tile;
        } else {
            for (c, a) in acc[0].iter_mut().enumerate() {
                if let Some(v) = yt.get(c) {
                    *a = *v;
                }
            }
        }
        let first = 4 * (self.col_offset + o0);
        let row_bytes = 4 * self.stride;
        // Rows past `full` read only the live weights.
        let full = self.full_rows(first, OW);
        let seg = |m: usize, width: usize| {
            let start = m * row_bytes + first;
            self.bytes.get(start..start + 4 * width)
        };
        let (xc, xr) = x.as_chunks::<P>();
        let wide = (full / P).min(xc.len());
        for (c, xs) in xc[..wide].iter().enumerate() {
            for (p, (a, xm)) in acc.iter_mut().zip(xs).enumerate() {
                let Some(seg) = seg(c * P + p, OW) else {
                    return;
                };
                Self::fma_one(a, *xm, &Self::decode::<OW>(seg));
            }
        }
        for (c, xs) in xc.iter().enumerate().skip(wide) {
            for (p, (a, xm)) in acc.iter_mut().zip(xs).enumerate() {
                let m = c * P + p;
                let Some(seg) = seg(m, if m < full { OW } else { live }) else {
                    return;
                };
                Self::fma_one(a, *xm, &Self::decode::<OW>(seg));
            }
        }
        // The last `IN % P` inputs, in a sum of their own (kept static, so the
        // partial sums stay in registers).
        let mut tail = [0.0f32; OW];
        for (k, xm) in xr.iter().enumerate() {
            let m = xc.len() * P + k;
            let Some(seg) = seg(m, if m < full { OW } else { live }) else {
                return;
            };
            Self::fma_one(&mut tail, *xm, &Self::decode::<OW>(seg));
        }
        let mut total = pairwise(&acc, |a: &mut [f32; OW], b| {
            for (a, b) in a.iter_mut().zip(b) {
                *a += b;
            }
        })
        .unwrap_or([0.0; OW]);
        for (t, v) in total.iter_mut().zip(tail) {
            *t += v;
        }
        if let Ok(full_tile) = <&mut [f32; OW]>::try_from(&mut *yt) {
            *full_tile = total;
        } else {
            for (c, v) in yt.iter_mut().enumerate() {
                if let Some(t) = total.get(c) {
                    *v = *t;
                }
            }
        }
    }

    /// Columns `o0 .. o0 + OW` of `y += W x`, all rows, up to `ROW_TILE` rows at a
    /// time (a remainder gets a tile of its own size, so no row runs alone).
    #[inline(always)]
    fn tile_cols<const OW: usize>(&self, o0: usize, live: usize, x: &[[f32; IN]], y: &mut [f32]) {
        let out = self.out;
        let mut xs = x.chunks_exact(ROW_TILE);
        let mut ys = y.chunks_exact_mut(ROW_TILE * out);
        for (xt, yt) in (&mut xs).zip(&mut ys) {
            self.tile_rows::<OW, ROW_TILE>(o0, live, xt, yt);
        }
        let (xr, yr) = (xs.remainder(), ys.into_remainder());
        match xr.len() {
            1 => self.tile_rows::<OW, 1>(o0, live, xr, yr),
            2 => self.tile_rows::<OW, 2>(o0, live, xr, yr),
            3 => self.tile_rows::<OW, 3>(o0, live, xr, yr),
            4 => self.tile_rows::<OW, 4>(o0, live, xr, yr),
            5 => self.tile_rows::<OW, 5>(o0, live, xr, yr),
            _ => {}
        }
    }

    /// One tile of `RW` rows; a padded one (`live < OW`) works on a copy of the
    /// live outputs, so that the tile itself has only compile-time shapes and its
    /// accumulators stay in registers.
    #[inline(always)]
    fn tile_rows<const OW: usize, const RW: usize>(
        &self,
        o0: usize,
        live: usize,
        x: &[[f32; IN]],
        y: &mut [f32],
    ) {
        let out = self.out;
        if live >= OW {
            return self.tile::<OW, RW>(o0, OW, x, y, out, o0);
        }
        // Fixed-length loops with a lane condition (masked moves), not
        // `copy_from_slice` of `live` values, which becomes a `memcpy` call.
        let mut tmp = [[0.0f32; OW]; RW];
        for (t, yr) in tmp.iter_mut().zip(y.chunks_exact(out)) {
            let src = &yr[o0..o0 + live];
            for (c, v) in t.iter_mut().enumerate() {
                if let Some(s) = src.get(c) {
                    *v = *s;
                }
            }
        }
        self.tile::<OW, RW>(o0, live, x, tmp.as_flattened_mut(), OW, 0);
        for (t, yr) in tmp.iter().zip(y.chunks_exact_mut(out)) {
            let dst = &mut yr[o0..o0 + live];
            for (c, v) in t.iter().enumerate() {
                if let Some(d) = dst.get_mut(c) {
                    *d = *v;
                }
            }
        }
    }

    /// The register tile: `RW` rows by the `OW` outputs from `o0`, accumulated over
    /// all `IN` inputs into `y[r][yo..yo + OW]` (rows `ystride` apart). A padded
    /// tile (`live < OW`) reads only `live` weights per input where the others
    /// would lie past the matrix (see [`matmul_acc`](Self::matmul_acc)).
    #[inline(always)]
    fn tile<const OW: usize, const RW: usize>(
        &self,
        o0: usize,
        live: usize,
        x: &[[f32; IN]],
        y: &mut [f32],
        ystride: usize,
        yo: usize,
    ) {
        let live = live.min(OW);
        let mut acc = [[0.0f32; OW]; RW];
        for (a, yr) in acc.iter_mut().zip(y.chunks_exact(ystride)) {
            a.copy_from_slice(&yr[yo..yo + OW]);
        }
        let first = 4 * (self.col_offset + o0);
        let row_bytes = 4 * self.stride;
        if live == OW {
            for (m, wrow) in self.bytes.chunks_exact(row_bytes).take(IN).enumerate() {
                let Some(seg) = wrow.get(first..first + 4 * OW) else {
                    return;
                };
                Self::fma_row(&mut acc, x, m, &Self::decode::<OW>(seg));
            }
        } else {
            // Padded: the input rows whose `OW` weights all lie inside the
            // matrix, then the rest with only the live weights (zeros beyond).
            let full = self.full_rows(first, OW);
            for m in 0..full {
                let start = m * row_bytes + first;
                let Some(seg) = self.bytes.get(start..start + 4 * OW) else {
                    return;
                };
                Self::fma_row(&mut acc, x, m, &Self::decode::<OW>(seg));
            }
            for m in full..IN {
                let start = m * row_bytes + first;
                let Some(seg) = self.bytes.get(start..start + 4 * live) else {
                    return;
                };
                Self::fma_row(&mut acc, x, m, &Self::decode::<OW>(seg));
            }
        }
        for (a, yr) in acc.iter().zip(y.chunks_exact_mut(ystride)) {
            yr[yo..yo + OW].copy_from_slice(a);
        }
    }

    /// Up to `OW` little-endian weights, zeros after the last.
    #[inline(always)]
    fn decode<const OW: usize>(seg: &[u8]) -> [f32; OW] {
        let mut wv = [0.0f32; OW];
        for (v, c) in wv.iter_mut().zip(seg.chunks_exact(4)) {
            *v = le_f32(c);
        }
        wv
    }

    /// `acc += xm w`.
    #[inline(always)]
    fn fma_one<const OW: usize>(acc: &mut [f32; OW], xm: f32, wv: &[f32; OW]) {
        for (av, wv) in acc.iter_mut().zip(wv.iter()) {
            *av = mul_add(xm, *wv, *av);
        }
    }

    /// `acc[r] += x[r][m] w` for the rows of a tile.
    #[inline(always)]
    fn fma_row<const OW: usize, const RW: usize>(
        acc: &mut [[f32; OW]; RW],
        x: &[[f32; IN]],
        m: usize,
        wv: &[f32; OW],
    ) {
        for (a, xr) in acc.iter_mut().zip(x.iter()) {
            Self::fma_one(a, xr[m], wv);
        }
    }

    /// Input rows whose `ow` weights from byte `first` of the row all lie inside
    /// the matrix: all `IN` unless a padded tile reaches past its end (its
    /// lanes then run into the next row, and are never stored).
    #[inline(always)]
    fn full_rows(&self, first: usize, ow: usize) -> usize {
        match self.bytes.len().checked_sub(first + 4 * ow) {
            Some(spare) => (spare / (4 * self.stride) + 1).min(IN),
            None => 0,
        }
    }
}
