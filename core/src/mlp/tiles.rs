//! The matrix kernel's register tiles: `y += W x` over a batch of rows,
//! written once (the macro below) and compiled once per instruction set, each
//! copy with the tile sizes that fit its registers. `portable` is compiled for
//! the build's target as it is (the no_std core, the Cortex-M4F, any host);
//! on x86-64 hosts `avx2` and `avx512` are compiled for those instruction sets
//! with `#[target_feature]`, and `dispatch.rs` calls the one the CPU has.
//!
//! With fused multiply-adds (the core's `fma` feature) the products fuse, which
//! gives different last bits from a firmware build; without, every copy adds
//! in the same plain order and gives the same bits (tested).

/// `a * b + c` rounded twice, as on a Cortex-M4F.
#[inline(always)]
#[allow(dead_code)] // unused where every x86 copy fuses
fn separate_mul_add(a: f32, b: f32, c: f32) -> f32 {
    a * b + c
}

/// `a b + c` rounded once: one instruction inside a function compiled for FMA
/// (`f32::mul_add` is std-only on stable Rust; elsewhere it would be a slow
/// software call).
#[cfg(feature = "fma")]
#[inline(always)]
fn fused_mul_add(a: f32, b: f32, c: f32) -> f32 {
    a.mul_add(b, c)
}

/// The portable copy's multiply-add: fused only where the build's own target
/// has FMA and the `fma` feature is on (a host built with `target-cpu=native`).
#[inline(always)]
fn portable_mul_add(a: f32, b: f32, c: f32) -> f32 {
    #[cfg(all(feature = "fma", target_feature = "fma"))]
    {
        fused_mul_add(a, b, c)
    }
    #[cfg(not(all(feature = "fma", target_feature = "fma")))]
    {
        separate_mul_add(a, b, c)
    }
}

/// One copy of the tiles, as a module `$name` with the constants below and a
/// `matmul_acc` entry point (compiled with `target_feature` when given).
///
/// - `split_one_row`: a single row splits its inputs over `one_row_split`
///   partial sums (fused multiply-adds only; see `one_row`).
/// - `zmm`, `regs32`: 512-bit vectors; 32 vector registers (AVX-512VL).
/// - `out_tile` x `row_tile`: the register tile of a batch, outputs x rows.
///   With AVX and FMA 32 x 6 = 24 vector accumulators (the best of 16 x 6, 8 x 6,
///   8 x 8, 16 x 4 and 32 x 4, docs/benchmarks.md); with zmm 64 x 6, the same 24;
///   AVX without FMA 16 x 4 (LLVM leaves a 32 x 6 tile of separate multiplies and
///   adds scalar); without SIMD (Cortex-M4F: 32 single-precision registers) 4 x 5
///   = 20 scalar accumulators.
/// - `wide_one_row`: outputs of a one-row tile without fused multiply-adds (AVX:
///   8 vector accumulators, enough independent chains to hide the latency).
/// - `vec`: `f32` lanes of one vector register.
/// - `one_row_tile`: outputs of a full one-row tile, 4 zmm x 4 sums or 8 ymm x
///   2: 16 multiply-add chains in flight either way (the fastest split of the
///   MSF step in docs/benchmarks.md for each width).
macro_rules! register_tiles {
    (
        $(#[$meta:meta])*
        mod $name:ident {
            $(target_feature: $tf:literal,)?
            arithmetic: $arith:expr,
            mul_add: $mul_add:path,
            split_one_row: $split:expr,
            zmm: $zmm:expr,
            regs32: $regs32:expr,
            out_tile: $out_tile:expr,
            row_tile: $row_tile:expr,
            wide_one_row: $wide:expr,
            vec: $vec:expr,
            one_row_split: $p:expr,
            one_row_tile: $ort:expr $(,)?
        }
    ) => {
        $(#[$meta])*
        pub(super) mod $name {
            use super::super::kernel::{le_f32, pairwise, Arithmetic, Matrix};
            use core::ops::Deref;

            /// How this copy multiplies and adds.
            pub(in crate::mlp) const ARITHMETIC: Arithmetic = $arith;
            const SPLIT_ONE_ROW: bool = $split;
            const ZMM: bool = $zmm;
            const REGS32: bool = $regs32;
            const OUT_TILE: usize = $out_tile;
            const ROW_TILE: usize = $row_tile;
            const WIDE_ONE_ROW: usize = $wide;
            const VEC: usize = $vec;
            const ONE_ROW_SPLIT: usize = $p;
            const ONE_ROW_TILE: usize = $ort;

            #[inline(always)]
            fn mul_add(a: f32, b: f32, c: f32) -> f32 {
                $mul_add(a, b, c)
            }

            /// `y[r] += W x[r]` for every row `r` with this copy's tiles.
            $(#[target_feature(enable = $tf)])?
            #[inline]
            pub(in crate::mlp) fn matmul_acc<const IN: usize>(
                m: &Matrix<'_, IN>,
                x: &[[f32; IN]],
                y: &mut [f32],
            ) {
                Tiles(m).matmul_acc(x, y)
            }

            /// Runs `f` compiled for this copy's instruction set (what `f`
            /// inlines gets it too).
            $(#[target_feature(enable = $tf)])?
            #[inline]
            #[allow(dead_code)] // the portable copy runs `f` directly
            pub(in crate::mlp) fn run<R>(f: impl FnOnce() -> R) -> R {
                f()
            }

            /// The tile code's view of a matrix.
            struct Tiles<'m, 'a, const IN: usize>(&'m Matrix<'a, IN>);

            impl<'a, const IN: usize> Deref for Tiles<'_, 'a, IN> {
                type Target = Matrix<'a, IN>;
                #[inline(always)]
                fn deref(&self) -> &Matrix<'a, IN> {
                    self.0
                }
            }

            impl<const IN: usize> Tiles<'_, '_, IN> {
            /// `y[r] += W x[r]` for every row `r` (no bias); `y` is row-major with rows
            /// of `out_dim()` values. Rows beyond the shorter of `x` and `y` are ignored.
            #[inline(always)]
            pub(in crate::mlp) fn matmul_acc(&self, x: &[[f32; IN]], y: &mut [f32]) {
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
                if rows == 1 && SPLIT_ONE_ROW {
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
                if ZMM || (SPLIT_ONE_ROW && REGS32 && out - o0 > 8) {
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
            }
        }
    };
}

register_tiles! {
    /// The build target's own instruction set (no run-time choice).
    mod portable {
        arithmetic: if cfg!(all(feature = "fma", target_feature = "fma")) {
            Arithmetic::Fused
        } else {
            Arithmetic::Separate
        },
        mul_add: super::portable_mul_add,
        split_one_row: cfg!(all(target_feature = "avx", feature = "fma", target_feature = "fma")),
        zmm: false,
        regs32: cfg!(target_feature = "avx512vl"),
        out_tile: if cfg!(all(target_feature = "avx", feature = "fma", target_feature = "fma")) {
            32
        } else if cfg!(target_feature = "avx") {
            16
        } else {
            4
        },
        row_tile: if cfg!(all(target_feature = "avx", feature = "fma", target_feature = "fma")) {
            6
        } else if cfg!(target_feature = "avx") {
            4
        } else {
            5
        },
        wide_one_row: if cfg!(target_feature = "avx") { 64 } else { OUT_TILE },
        vec: if cfg!(target_feature = "avx") { 8 } else { 1 },
        one_row_split: 2,
        one_row_tile: 8 * VEC,
    }
}

register_tiles! {
    /// AVX2 and FMA, 256-bit vectors, 16 registers.
    #[cfg(all(feature = "fma", target_arch = "x86_64"))]
    mod avx2 {
        target_feature: "avx2,fma",
        arithmetic: Arithmetic::Fused,
        mul_add: super::fused_mul_add,
        split_one_row: true,
        zmm: false,
        regs32: false,
        out_tile: 16,
        row_tile: 6,
        wide_one_row: 16,
        vec: 8,
        one_row_split: 2,
        one_row_tile: 64,
    }
}

register_tiles! {
    /// AVX2 with separate multiplies and adds (a build without `fma`: the
    /// firmware's arithmetic, with 256-bit vectors).
    #[cfg(all(feature = "std", not(feature = "fma"), target_arch = "x86_64"))]
    mod avx2 {
        target_feature: "avx2",
        arithmetic: Arithmetic::Separate,
        mul_add: super::separate_mul_add,
        split_one_row: false,
        zmm: false,
        regs32: false,
        out_tile: 16,
        row_tile: 4,
        wide_one_row: 64,
        vec: 8,
        one_row_split: 2,
        one_row_tile: 64,
    }
}

register_tiles! {
    /// AVX-512 (F and VL) with FMA: 512-bit vectors, 32 registers.
    #[cfg(all(feature = "fma", target_arch = "x86_64"))]
    mod avx512 {
        target_feature: "avx512f,avx512vl,avx2,fma",
        arithmetic: Arithmetic::Fused,
        mul_add: super::fused_mul_add,
        split_one_row: true,
        zmm: true,
        regs32: true,
        out_tile: 64,
        row_tile: 6,
        wide_one_row: 64,
        vec: 16,
        one_row_split: 4,
        one_row_tile: 64,
    }
}
