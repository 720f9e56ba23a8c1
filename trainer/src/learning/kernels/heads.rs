//! The networks' one-output heads over hidden rows of width `H`: a dot
//! product per row, and the squared error of it against a target with its
//! gradients in the same pass.

#![allow(clippy::needless_range_loop)]

use super::{dot, rows_of, Row, H};
use sfcomp_core::mlp::vectorised;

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
