//! One hidden layer's elementwise part for any architecture switch: the bias,
//! dropout, an optional LayerNorm and any activation, forward and backward,
//! for rows of any width.
//!
//! ```text
//! forward:  v = z + b (then v *= mask / (1 - p) under dropout)
//!           with LayerNorm: xhat = (v - mean v) rstd, u = gamma xhat + beta; else u = v
//!           y = f(u)
//! backward: g = dy f'(u)
//!           with LayerNorm: dgamma += g xhat, dbeta += g, dxhat = g gamma,
//!                           dv = rstd (dxhat - mean(dxhat) - xhat mean(dxhat xhat)); else dv = g
//!           dz = dv (mask / (1 - p) under dropout),  dbias += dz
//! ```
//!
//! The reference's layers (LayerNorm + ReLU in the SF nets, SiLU alone in the
//! policy) have fused, vectorised kernels of their own ([`super::ln_relu_fwd`],
//! [`super::bias_silu_fwd`]); this is the path of every other switch, checked
//! against them and against candle's autograd. `f` and `f'` are the core's
//! ([`Activation::apply`], [`Activation::derivative`]), so a trained network
//! is the network the core flies.

use super::{Dropout, LnGrads, RowSet};
use sfcomp_core::arch::{Activation, LAYER_NORM_EPS};
use sfcomp_core::mlp::vectorised;

/// `$body` once per activation, with `$f` bound to it as a constant, so that
/// each loop is compiled (and vectorised) for one activation.
macro_rules! per_activation {
    ($act:expr, |$f:ident| $body:expr) => {
        per_activation!(@arms $act, $f, $body, Silu, Relu, Tanh, Selu)
    };
    (@arms $act:expr, $f:ident, $body:expr, $($v:ident),*) => {
        match $act {
            $(Activation::$v => {
                let $f = Activation::$v;
                $body
            })*
        }
    };
}

/// `y = f(u)`, elementwise.
#[inline(always)]
fn activate(act: Activation, u: &[f32], y: &mut [f32]) {
    per_activation!(act, |f| {
        for (yk, uk) in y.iter_mut().zip(u) {
            *yk = f.apply(*uk);
        }
    })
}

/// `g = dy f'(u)`, elementwise.
#[inline(always)]
fn gate(act: Activation, dy: &[f32], u: &[f32], g: &mut [f32]) {
    per_activation!(act, |f| {
        for (gk, (d, uk)) in g.iter_mut().zip(dy.iter().zip(u)) {
            *gk = d * f.derivative(*uk);
        }
    })
}

/// One hidden layer's parameters after its Linear's product.
#[derive(Clone, Copy, Debug)]
pub struct Block<'a> {
    /// The Linear's bias `[W]`.
    pub bias: &'a [f32],
    /// The LayerNorm's weight and bias `[W]` each, if the layer has one.
    pub norm: Option<(&'a [f32], &'a [f32])>,
    /// The activation.
    pub act: Activation,
}

/// What [`block_fwd`] keeps for [`block_bwd`].
#[derive(Clone, Debug, Default)]
pub struct BlockCache {
    /// The activation's inputs `u` `[R, W]`.
    pub pre: Vec<f32>,
    /// With LayerNorm: the normalised rows `[R, W]` (else empty).
    pub xhat: Vec<f32>,
    /// With LayerNorm: `1 / sqrt(var + eps)` per row `[R]` (else empty).
    pub rstd: Vec<f32>,
}

/// The layer on the rows of `z` `[R, width]` (the product, before the bias):
/// the activations and, if `cache`, what the backward pass needs.
pub fn block_fwd(
    z: &[f32],
    width: usize,
    blk: Block<'_>,
    drop: Option<Dropout>,
    cache: bool,
) -> (Vec<f32>, Option<BlockCache>) {
    vectorised(
        #[inline(always)]
        || block_fwd_here(z, width, blk, drop, cache),
    )
}

#[inline(always)]
fn block_fwd_here(
    z: &[f32],
    width: usize,
    blk: Block<'_>,
    drop: Option<Dropout>,
    cache: bool,
) -> (Vec<f32>, Option<BlockCache>) {
    let rows = z.len() / width.max(1);
    let mut y = vec![0.0f32; z.len()];
    let mut c = BlockCache::default();
    if cache {
        c.pre = vec![0.0; z.len()];
        if blk.norm.is_some() {
            c.xhat = vec![0.0; z.len()];
            c.rstd = vec![0.0; rows];
        }
    }
    let mut v = vec![0.0f32; width];
    let mut xhat = vec![0.0f32; width];
    for r in 0..rows {
        let span = r * width..(r + 1) * width;
        for (k, (vk, (zk, bk))) in v
            .iter_mut()
            .zip(z[span.clone()].iter().zip(blk.bias))
            .enumerate()
        {
            *vk = zk + bk;
            if let Some(d) = drop.as_ref() {
                *vk *= d.factor(r, k);
            }
        }
        if let Some((gamma, beta)) = blk.norm {
            let n = width as f32;
            let mean = v.iter().sum::<f32>() / n;
            let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f32>() / n;
            let rstd = 1.0 / (var + LAYER_NORM_EPS).sqrt();
            for k in 0..width {
                xhat[k] = (v[k] - mean) * rstd;
                v[k] = gamma[k] * xhat[k] + beta[k];
            }
            if cache {
                c.xhat[span.clone()].copy_from_slice(&xhat);
                c.rstd[r] = rstd;
            }
        }
        if cache {
            c.pre[span.clone()].copy_from_slice(&v);
        }
        activate(blk.act, &v, &mut y[span]);
    }
    (y, cache.then_some(c))
}

/// Backward of [`block_fwd`] on the rows `rows` of the forward's cache `c`,
/// from `dy` `[rows.len(), width]`: `dz` (the gradient of the product, before
/// the bias, indexed like `dy`) and, if `param_grads`, the gradients of the
/// bias and of the LayerNorm's weight and bias (empty without LayerNorm, or
/// without `param_grads`).
///
/// # Panics
/// If `rows` names a row that `c` does not have (the learner's
/// `hidden_backward` checks this first and returns an error).
pub fn block_bwd(
    dy: &[f32],
    c: &BlockCache,
    width: usize,
    rows: RowSet<'_>,
    blk: Block<'_>,
    drop: Option<Dropout>,
    param_grads: bool,
) -> (Vec<f32>, LnGrads) {
    vectorised(
        #[inline(always)]
        || block_bwd_here(dy, c, width, rows, blk, drop, param_grads),
    )
}

#[inline(always)]
fn block_bwd_here(
    dy: &[f32],
    c: &BlockCache,
    width: usize,
    rows: RowSet<'_>,
    blk: Block<'_>,
    drop: Option<Dropout>,
    param_grads: bool,
) -> (Vec<f32>, LnGrads) {
    let n_out = rows.len();
    let mut dz = vec![0.0f32; n_out * width];
    let (mut dbias, mut dgamma, mut dbeta) = (
        vec![0.0f32; width],
        vec![0.0f32; width],
        vec![0.0f32; width],
    );
    let mut g = vec![0.0f32; width];
    for k_out in 0..n_out {
        let r = rows.source(k_out);
        let out_span = k_out * width..(k_out + 1) * width;
        let span = r * width..(r + 1) * width;
        let (Some(pre), Some(out)) = (c.pre.get(span.clone()), dz.get_mut(out_span.clone())) else {
            panic!("block_bwd: row {r} is not a row of the forward pass");
        };
        let Some(dy_row) = dy.get(out_span) else {
            panic!("block_bwd: output row {k_out} has no gradient row");
        };
        gate(blk.act, dy_row, pre, &mut g);
        if let Some((gamma, _)) = blk.norm {
            let Some(xr) = c.xhat.get(span.clone()) else {
                panic!("block_bwd: row {r} is not a row of the forward pass");
            };
            if param_grads {
                for k in 0..width {
                    dgamma[k] += g[k] * xr[k];
                    dbeta[k] += g[k];
                }
            }
            let n = width as f32;
            let (mut m1, mut m2) = (0.0f32, 0.0f32);
            for k in 0..width {
                g[k] *= gamma[k];
                m1 += g[k];
                m2 += g[k] * xr[k];
            }
            let (m1, m2) = (m1 / n, m2 / n);
            let rstd = c.rstd[r];
            for k in 0..width {
                out[k] = rstd * (g[k] - m1 - xr[k] * m2);
            }
        } else {
            out.copy_from_slice(&g);
        }
        if let Some(d) = drop.as_ref() {
            for (k, o) in out.iter_mut().enumerate() {
                *o *= d.factor(r, k);
            }
        }
        if param_grads {
            for (b, o) in dbias.iter_mut().zip(out.iter()) {
                *b += o;
            }
        }
    }
    let grads = match (param_grads, blk.norm.is_some()) {
        (false, _) => LnGrads {
            bias: Vec::new(),
            gamma: Vec::new(),
            beta: Vec::new(),
        },
        (true, true) => LnGrads {
            bias: dbias,
            gamma: dgamma,
            beta: dbeta,
        },
        (true, false) => LnGrads {
            bias: dbias,
            gamma: Vec::new(),
            beta: Vec::new(),
        },
    };
    (dz, grads)
}

#[cfg(test)]
mod tests {
    use super::super::{
        bias_silu_fwd, ln_relu_bwd, ln_relu_fwd, silu_bwd, GradIn, LnParams, PreAct, H,
    };
    use super::*;

    fn wave(n: usize, a: f32, b: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32) * a + b).sin() * 1.5).collect()
    }

    fn close(x: &[f32], y: &[f32], tol: f32, what: &str) {
        assert_eq!(x.len(), y.len(), "{what}");
        for (i, (a, b)) in x.iter().zip(y).enumerate() {
            assert!(
                (a - b).abs() <= tol * (1.0 + b.abs()),
                "{what}[{i}]: {a} vs {b}"
            );
        }
    }

    /// With the reference's switches the generic layer is the fused one: the
    /// SF nets' LayerNorm + ReLU (with dropout) and the policy's SiLU.
    #[test]
    fn the_generic_layer_equals_the_fused_kernels_on_the_reference_switches() {
        let rows = 5;
        let z = wave(rows * H, 0.37, 0.1);
        let (bias, gamma, beta) = (wave(H, 0.11, 0.5), wave(H, 0.07, 1.9), wave(H, 0.13, 0.3));
        let drop = Some(Dropout { p: 0.2, seed: 9 });
        let params = LnParams {
            bias: bias.as_slice().try_into().unwrap(),
            gamma: gamma.as_slice().try_into().unwrap(),
            beta: beta.as_slice().try_into().unwrap(),
        };
        let (y_fused, cache) = ln_relu_fwd(PreAct::Rows(&z), rows, params, drop, true);
        let blk = Block {
            bias: &bias,
            norm: Some((&gamma, &beta)),
            act: Activation::Relu,
        };
        let (y, c) = block_fwd(&z, H, blk, drop, true);
        close(&y, &y_fused, 1e-5, "LayerNorm + ReLU forward");
        let dy = wave(rows * H, 0.29, 0.7);
        let (dz_fused, g_fused) = ln_relu_bwd(
            GradIn::Rows(&dy),
            &y_fused,
            &cache.unwrap(),
            params.gamma,
            RowSet::All(rows),
            drop,
            true,
        );
        let c = c.unwrap();
        let (dz, g) = block_bwd(&dy, &c, H, RowSet::All(rows), blk, drop, true);
        close(&dz, &dz_fused, 1e-4, "LayerNorm + ReLU dz");
        close(&g.bias, &g_fused.bias, 1e-4, "bias gradient");
        close(&g.gamma, &g_fused.gamma, 1e-4, "gamma gradient");
        close(&g.beta, &g_fused.beta, 1e-4, "beta gradient");
        // Picked rows (in another order): each output row is that source row's
        // gradient, the dropout masks included, on both paths.
        let picked = [3, 0, 4];
        let dy_p: Vec<f32> = picked
            .iter()
            .flat_map(|&r| dy[r * H..(r + 1) * H].to_vec())
            .collect();
        let cache_f = ln_relu_fwd(PreAct::Rows(&z), rows, params, drop, true)
            .1
            .unwrap();
        let (dz_p, _) = ln_relu_bwd(
            GradIn::Rows(&dy_p),
            &y_fused,
            &cache_f,
            params.gamma,
            RowSet::Picked(&picked),
            drop,
            false,
        );
        let (dz_pg, _) = block_bwd(&dy_p, &c, H, RowSet::Picked(&picked), blk, drop, false);
        for (k, &r) in picked.iter().enumerate() {
            let want = &dz_fused[r * H..(r + 1) * H];
            assert_eq!(&dz_p[k * H..(k + 1) * H], want, "fused, picked row {r}");
            assert_eq!(
                &dz_pg[k * H..(k + 1) * H],
                &dz[r * H..(r + 1) * H],
                "generic, row {r}"
            );
        }

        let w = 64;
        let z = wave(rows * w, 0.41, 0.2);
        let bias = wave(w, 0.17, 0.9);
        let (y_fused, pre) = bias_silu_fwd(&z, &bias, w);
        let blk = Block {
            bias: &bias,
            norm: None,
            act: Activation::Silu,
        };
        let (y, c) = block_fwd(&z, w, blk, None, true);
        close(&y, &y_fused, 1e-6, "SiLU forward");
        let dy = wave(rows * w, 0.23, 0.4);
        let (dz_fused, db_fused) = silu_bwd(&dy, &pre, w);
        let (dz, g) = block_bwd(&dy, &c.unwrap(), w, RowSet::All(rows), blk, None, true);
        close(&dz, &dz_fused, 1e-6, "SiLU dz");
        close(&g.bias, &db_fused, 1e-5, "SiLU bias gradient");
        assert!(g.gamma.is_empty() && g.beta.is_empty());
    }
}
