//! Fixed-size MLP layers evaluated over weights borrowed from a blob.
//!
//! A firmware keeps the blob in flash, so no layer copies its weights: every
//! layer is a view of little-endian `f32` bytes, decoded as it is read (on a
//! little-endian core the decode is a plain load). Sizes are const generics,
//! so buffers live on the stack and every loop bound is known at compile time.
//!
//! Math (PyTorch conventions, so that weights interchange):
//! - [`Linear`]: `y = W x + b`, `W` of shape `[OUT, IN]`. In the blob `W` is
//!   stored *transposed* (`[IN][OUT]`, see `docs/blob-format.md`) so that the
//!   inner loop runs over contiguous outputs, which the compiler vectorises.
//! - [`LayerNorm`]: `y = gamma (x - mean) / sqrt(var + 1e-5) + beta`, biased variance.
//! - [`Activation`]: ReLU, SiLU `x sigmoid(x)`, tanh, SELU.
//!
//! Forward-mode JVP: every layer also maps tangent rows `t = dx` to `dy`
//! (`Linear`: `W t`, no bias; `LayerNorm`: `gamma/sigma (t - mean t - xhat mean(xhat t))`;
//! activations: `f'(x) t`). [`Matrix::column_into`] seeds the JVP with respect to a
//! chosen slice of the input: a unit tangent on input `k` is column `k` of `W`.
//!
//! ```
//! use sfcomp_core::mlp::{Linear, Matrix, Vector};
//! // y = W x + b with W = [[1, 2], [3, 4]] ([OUT, IN]); stored transposed: [1, 3, 2, 4].
//! let w: Vec<u8> = [1.0f32, 3.0, 2.0, 4.0].iter().flat_map(|v| v.to_le_bytes()).collect();
//! let b: Vec<u8> = [0.5f32, -0.5].iter().flat_map(|v| v.to_le_bytes()).collect();
//! let layer = Linear::<2, 2>::new(Matrix::new(&w, 2).unwrap(), Vector::new(&b).unwrap()).unwrap();
//! assert_eq!(layer.forward(&[1.0, 1.0]), [3.5, 6.5]);
//! ```

mod dispatch;
mod kernel;
mod layers;
mod tiles;

pub use crate::arch::LAYER_NORM_EPS;
#[cfg(feature = "fma")]
pub use dispatch::fma_loop;
pub(crate) use dispatch::with_active_kernel;
pub use dispatch::{arithmetic, vectorised, Kernel, KernelError};
pub use kernel::{decode_le, dot, sum, tree_sum, Arithmetic, Matrix};
pub use layers::{Activation, HeadLinear, LayerNorm, Linear, Vector};

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// Transposed storage of a row-major [out][in] matrix.
    fn transposed(w: &[f32], out: usize, inp: usize) -> Vec<u8> {
        let mut t = Vec::new();
        for i in 0..inp {
            for o in 0..out {
                t.push(w[o * inp + i]);
            }
        }
        bytes(&t)
    }

    #[cfg(debug_assertions)]
    #[test]
    fn every_network_width_has_a_product_compiled_in_the_core() {
        use crate::arch::{POLICY_HIDDEN, SF_HIDDEN};
        let widths = dispatch::COMPILED_WIDTHS;
        for shape in crate::Shape::ALL {
            for w in [shape.obs_dim(), shape.action_dim()] {
                assert!(
                    widths.contains(&w),
                    "{shape:?}: width {w} is not in {widths:?}"
                );
            }
        }
        for w in [POLICY_HIDDEN, SF_HIDDEN] {
            assert!(widths.contains(&w), "hidden width {w} is not in {widths:?}");
        }
    }

    #[test]
    fn linear_matches_hand_computation_all_tile_paths() {
        // OUT = 21 exercises the 16-wide, 4-wide and 1-wide tiles; 6 rows the 4 + 1 row tiles.
        const IN: usize = 3;
        const OUT: usize = 21;
        let w: Vec<f32> = (0..OUT * IN).map(|k| (k as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..OUT).map(|k| k as f32 * 0.1 - 1.0).collect();
        let (wb, bb) = (transposed(&w, OUT, IN), bytes(&b));
        let layer =
            Linear::<IN, OUT>::new(Matrix::new(&wb, OUT).unwrap(), Vector::new(&bb).unwrap())
                .unwrap();
        let xs: [[f32; IN]; 6] =
            core::array::from_fn(|r| core::array::from_fn(|i| (r * 3 + i) as f32 * 0.25 - 1.0));
        let mut ys = [[0.0; OUT]; 6];
        layer.forward_batch(&xs, &mut ys);
        for r in 0..6 {
            for o in 0..OUT {
                let want = b[o] + (0..IN).map(|i| w[o * IN + i] * xs[r][i]).sum::<f32>();
                assert!(
                    (ys[r][o] - want).abs() < 1e-6,
                    "row {r} out {o}: {} vs {want}",
                    ys[r][o]
                );
            }
            let one = layer.forward(&xs[r]);
            for o in 0..OUT {
                assert!((one[o] - ys[r][o]).abs() < 1e-6, "row {r} out {o} alone");
            }
        }
        assert_eq!(layer.weight.get(4, 2), w[4 * IN + 2]);
    }

    /// Every output width around the tile sizes, every row count up to 13, for
    /// every kernel this CPU runs: the product matches the f64 sum; one row
    /// alone gives the batch's bits wherever one-row tiles keep the plain order
    /// (no fused multiply-add, the Cortex-M4F's host reference), and its own
    /// split-sum order otherwise. Kernels that do not fuse all give the same
    /// bits.
    fn tiles_match_the_plain_sum<const IN: usize>() {
        for kernel in Kernel::ALL.into_iter().filter(|k| k.is_supported()) {
            tiles_match_the_plain_sum_with::<IN>(kernel);
        }
    }

    fn tiles_match_the_plain_sum_with<const IN: usize>(kernel: Kernel) {
        let separate = kernel.arithmetic() == Arithmetic::Separate;
        // Widths around every tile size (a padded remainder reads past the last
        // live column, and past the end of the matrix on its last input rows).
        for out in [1, 3, 5, 8, 9, 20, 25, 31, 33, 36, 47, 63, 65, 100, 128, 130] {
            let w: Vec<f32> = (0..out * IN).map(|k| (k as f32 * 0.37).sin()).collect();
            let wb = transposed(&w, out, IN);
            let m = Matrix::<IN>::new(&wb, out).unwrap();
            // Up to two full row tiles and a remainder.
            let xs: [[f32; IN]; 13] = core::array::from_fn(|r| {
                core::array::from_fn(|i| ((r * 7 + i) as f32 * 0.1).sin() * 2.0)
            });
            for rows in 1..=13 {
                let init: Vec<f32> = (0..rows * out).map(|k| k as f32 * 0.01).collect();
                let mut y = init.clone();
                m.matmul_acc_with(kernel, &xs[..rows], &mut y);
                if separate {
                    let mut plain = init.clone();
                    m.matmul_acc_with(Kernel::Portable, &xs[..rows], &mut plain);
                    assert_eq!(y, plain, "{kernel}: out {out}, {rows} rows");
                }
                for r in 0..rows {
                    let mut one = init[r * out..(r + 1) * out].to_vec();
                    m.matmul_acc_with(kernel, core::slice::from_ref(&xs[r]), &mut one);
                    if separate {
                        assert_eq!(
                            one,
                            y[r * out..(r + 1) * out],
                            "{kernel} out {out}: row {r} of {rows}"
                        );
                    }
                    for o in 0..out {
                        let want = init[r * out + o] as f64
                            + (0..IN)
                                .map(|i| w[o * IN + i] as f64 * xs[r][i] as f64)
                                .sum::<f64>();
                        let scale = 1.0
                            + (0..IN)
                                .map(|i| (w[o * IN + i] * xs[r][i]).abs() as f64)
                                .sum::<f64>();
                        for (what, got) in [("batched", y[r * out + o]), ("one row", one[o])] {
                            assert!(
                                (got as f64 - want).abs() < 1e-6 * scale,
                                "{kernel} IN {IN} out {out} row {r} of {rows} col {o} {what}: {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn tiles_match_the_plain_sum_for_every_width_and_row_count() {
        tiles_match_the_plain_sum::<1>();
        tiles_match_the_plain_sum::<7>();
        tiles_match_the_plain_sum::<64>();
        tiles_match_the_plain_sum::<67>();
    }

    #[test]
    fn window_views_a_block_of_a_wider_matrix() {
        // Stored [3][5]; view rows 1..3, columns 2..4.
        let stored: Vec<f32> = (0..15).map(|k| k as f32).collect();
        let sb = bytes(&stored);
        let m = Matrix::<2>::window(&sb, 5, 1, 2, 2).unwrap();
        // W^T rows are inputs: input 0 = stored row 1, output 0 = column 2 -> 7.
        assert_eq!(m.get(0, 0), 7.0);
        assert_eq!(m.get(1, 1), 13.0);
        let mut y = [0.0; 2];
        m.matmul_acc(&[[1.0, 10.0]], &mut y);
        assert_eq!(y, [7.0 + 120.0, 8.0 + 130.0]);
        let mut col = [0.0; 2];
        m.column_into(1, &mut col);
        assert_eq!(col, [12.0, 13.0]);
        assert!(Matrix::<2>::window(&sb, 5, 1, 2, 4).is_none());
        assert!(Matrix::<3>::window(&sb, 5, 1, 0, 2).is_none());
    }

    #[test]
    fn layer_norm_matches_pytorch_formula() {
        let g = bytes(&[1.0, 2.0, 0.5, -1.0]);
        let b = bytes(&[0.0, 1.0, -1.0, 0.25]);
        let ln = LayerNorm::<4>::new(Vector::new(&g).unwrap(), Vector::new(&b).unwrap());
        let mut x = [1.0f32, 2.0, 3.0, 6.0];
        ln.forward(&mut x);
        // mean 3, biased var (4 + 1 + 0 + 9) / 4 = 3.5.
        let s = (3.5f64 + 1e-5).sqrt();
        let want = [-2.0 / s, 2.0 * (-1.0 / s) + 1.0, -1.0, -(3.0 / s) + 0.25];
        for (a, b) in x.iter().zip(want.iter()) {
            assert!((*a as f64 - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    fn fd_check<const N: usize>(
        f: impl Fn(&[f32; N]) -> [f32; N],
        jvp: impl Fn(&[f32; N], &[f32; N]) -> [f32; N],
    ) {
        let x: [f32; N] = core::array::from_fn(|i| (i as f32 * 1.3 + 0.4).sin() * 2.0);
        let t: [f32; N] = core::array::from_fn(|i| (i as f32 * 0.7).cos());
        let h = 1e-2f32;
        let xp: [f32; N] = core::array::from_fn(|i| x[i] + h * t[i]);
        let xm: [f32; N] = core::array::from_fn(|i| x[i] - h * t[i]);
        let (fp, fm) = (f(&xp), f(&xm));
        let got = jvp(&x, &t);
        for i in 0..N {
            let fd = (fp[i] - fm[i]) / (2.0 * h);
            assert!(
                (fd - got[i]).abs() < 2e-3 * (1.0 + fd.abs()),
                "component {i}: fd {fd} vs jvp {}",
                got[i]
            );
        }
    }

    #[test]
    fn layer_norm_jvp_matches_finite_differences() {
        let g = bytes(&[1.0, 2.0, 0.5, -1.0, 0.3]);
        let b = bytes(&[0.0, 1.0, -1.0, 0.25, 0.0]);
        let ln = LayerNorm::<5>::new(Vector::new(&g).unwrap(), Vector::new(&b).unwrap());
        fd_check::<5>(
            |x| {
                let mut y = *x;
                ln.forward(&mut y);
                y
            },
            |x, t| {
                let mut y = *x;
                let mut dt = [*t];
                ln.forward_jvp(&mut y, &mut dt);
                dt[0]
            },
        );
    }

    /// The fused LayerNorm + ReLU JVP of a batch gives each row's one-row
    /// result bit for bit, and that is the generic path's (`forward_jvp`,
    /// then the ReLU's JVP), whatever the number of rows.
    #[test]
    fn fused_jvp_rows_equal_one_row_at_a_time_and_the_generic_path() {
        const N: usize = 128;
        let val = |i: usize, s: f32| ((i as f32 * 0.731 + s).sin() * 1.7) + 0.1;
        let g = bytes(&core::array::from_fn::<f32, N, _>(|i| {
            1.0 + val(i, 0.3) * 0.2
        }));
        let b = bytes(&core::array::from_fn::<f32, N, _>(|i| val(i, 2.0) * 0.3));
        let ln = LayerNorm::<N>::new(Vector::new(&g).unwrap(), Vector::new(&b).unwrap());
        let rows: Vec<[f32; N]> = (0..5)
            .map(|r| core::array::from_fn(|i| val(i, r as f32)))
            .collect();
        let tangents: Vec<[[f32; N]; 2]> = (0..5)
            .map(|r| {
                core::array::from_fn(|k| {
                    core::array::from_fn(|i| val(i, 10.0 + (2 * r + k) as f32))
                })
            })
            .collect();
        for len in 1..=5 {
            let mut x = rows[..len].to_vec();
            let mut t = tangents[..len].to_vec();
            ln.forward_relu_jvp_rows(&mut x, &mut t);
            for r in 0..len {
                let mut x1 = [rows[r]];
                let mut t1 = [tangents[r]];
                ln.forward_relu_jvp_rows(&mut x1, &mut t1);
                assert_eq!(
                    x[r].map(f32::to_bits),
                    x1[0].map(f32::to_bits),
                    "{len} rows, row {r}"
                );
                for k in 0..2 {
                    assert_eq!(
                        t[r][k].map(f32::to_bits),
                        t1[0][k].map(f32::to_bits),
                        "{len} rows, row {r}, tangent {k}"
                    );
                }
                let mut xg = rows[r];
                let mut tg = tangents[r];
                ln.forward_jvp(&mut xg, &mut tg);
                Activation::Relu.forward_jvp_slice(&mut xg, tg.as_flattened_mut());
                assert_eq!(x[r], xg, "{len} rows, row {r}: the generic path");
                assert_eq!(t[r], tg, "{len} rows, row {r}: the generic path's tangents");
            }
        }
    }

    #[test]
    fn activation_jvps_match_finite_differences() {
        for act in Activation::ALL {
            fd_check::<6>(
                |x| {
                    let mut y = *x;
                    act.forward(&mut y);
                    y
                },
                |x, t| {
                    let mut y = *x;
                    let mut dt = [*t];
                    act.forward_jvp(&mut y, &mut dt);
                    dt[0]
                },
            );
        }
        // The slice versions give the fixed-size versions' bits.
        for act in Activation::ALL {
            let x: [f32; 6] = core::array::from_fn(|i| (i as f32 * 1.3 + 0.4).sin() * 2.0);
            let t: [[f32; 6]; 2] = [x.map(|v| v * 0.5 + 0.1), x.map(|v| 1.0 - v)];
            let (mut a, mut ta) = (x, t);
            act.forward_jvp(&mut a, &mut ta);
            let (mut b, mut tb) = (x, t);
            act.forward_jvp_slice(&mut b, tb.as_flattened_mut());
            assert_eq!((a, ta), (b, tb), "{act:?}");
            let mut c = x;
            act.forward_slice(&mut c);
            assert_eq!(a, c, "{act:?}");
        }
        assert_eq!(Activation::Silu.apply(1.0), 1.0 / (1.0 + (-1.0f32).exp()));
        assert_eq!(Activation::Relu.apply(-2.0), 0.0);
    }

    #[test]
    fn views_reject_wrong_lengths() {
        assert!(Vector::<3>::new(&[0u8; 11]).is_none());
        assert!(Matrix::<2>::new(&[0u8; 25], 3).is_none());
        assert_eq!(Vector::<2>::new(&[0u8; 8]).unwrap().get(5), 0.0);
    }
}
