//! The forward and backward passes of the networks over a mini-batch: the
//! fused fast path that the losses are built from.
//!
//! All heads go through the networks in one pass: the `n B` (head, state) pairs
//! are cut into chunks of [`CHUNK_ROWS`] rows that run in parallel, each through
//! every layer while its activations are in cache (no loop over heads, no
//! `[n B, 128]` arrays in memory). Matrix products are candle's; the elementwise
//! parts of each layer (bias, dropout, LayerNorm, activation and their
//! derivatives) are the fused kernels of [`crate::learning::kernels`].
//!
//! The passes follow the core's description of the layers
//! ([`sfcomp_core::arch::SfArch::layers`], [`sfcomp_core::arch::PolicyArch::layers`]):
//! the reference's layer sequences run on fused kernels (the kernels' row
//! width [`kernels::H`] is `SF_HIDDEN`), every other architecture switch on
//! the generic layer [`kernels::block_fwd`], which is checked against them.

use super::{HALF_LOG_2PI, LOG_PI_EPS};
use crate::learning::kernels::{
    self, bias_silu_fwd, block_bwd, block_fwd, col_sums, ln_relu_bwd, ln_relu_fwd, row, silu_bwd,
    tensor, with_f32, with_f32_2, Block, BlockCache, Dropout, GradIn, LnCache, LnGrads, LnParams,
    PreAct, Row, RowSet,
};
use crate::learning::nets::{values, GaussianPolicy, LayerNorm, PolicyGrads, SfNet};
use candle_core::{Result, Tensor};
use rayon::prelude::*;
use sfcomp_core::arch::{Activation, Layer, LOG_STD_MAX, LOG_STD_MIN, POLICY_HIDDEN, SF_HIDDEN};

pub(super) const H: usize = kernels::H;

/// Whether `l` is the SF sequence the fused kernels implement (the
/// reference's): `Linear -> LayerNorm(H) -> ReLU -> Linear(H, H) ->
/// LayerNorm(H) -> ReLU -> Linear(H, _)`. Any other switch takes the generic
/// layer ([`kernels::block_fwd`]).
fn fits_fused_sf(l: &[Layer]) -> bool {
    matches!(
        l,
        [
            Layer::Linear {
                outputs: SF_HIDDEN,
                ..
            },
            Layer::LayerNorm { width: SF_HIDDEN },
            Layer::Act(Activation::Relu),
            Layer::Linear {
                inputs: SF_HIDDEN,
                outputs: SF_HIDDEN
            },
            Layer::LayerNorm { width: SF_HIDDEN },
            Layer::Act(Activation::Relu),
            Layer::Linear {
                inputs: SF_HIDDEN,
                ..
            },
        ]
    )
}

/// Whether `l` is the policy sequence of the fused SiLU kernels (the
/// reference's): `Linear -> SiLU -> Linear -> SiLU -> Linear -> tanh`, hidden
/// width `POLICY_HIDDEN`.
fn fits_fused_policy(l: &[Layer]) -> bool {
    matches!(
        l,
        [
            Layer::Linear {
                outputs: POLICY_HIDDEN,
                ..
            },
            Layer::Act(Activation::Silu),
            Layer::Linear {
                inputs: POLICY_HIDDEN,
                outputs: POLICY_HIDDEN
            },
            Layer::Act(Activation::Silu),
            Layer::Linear {
                inputs: POLICY_HIDDEN,
                ..
            },
            Layer::Act(Activation::Tanh),
        ]
    )
}

/// Rows per chunk of the SF passes. Each chunk runs all layers of a net for its
/// rows while they are in cache (about 256 KiB per activation array), and the
/// chunks run in parallel.
pub const CHUNK_ROWS: usize = 512;

/// The per-pass dropout of the two hidden layers of one chunk.
pub(super) fn drops(p: f32, seed: u64) -> [Option<Dropout>; 2] {
    if p > 0.0 {
        [
            Some(Dropout {
                p,
                seed: kernels::mix64(seed),
            }),
            Some(Dropout {
                p,
                seed: kernels::mix64(seed ^ 0xD0),
            }),
        ]
    } else {
        [None, None]
    }
}

/// One SF net's parameters, read once per pass: the matrices as candle tensors
/// (shared, no copy), the vectors as plain values.
pub(super) struct NetView {
    /// `[S + A, H]`: the input layer's weight transposed, for the kernel.
    w0_t: Vec<f32>,
    /// `[A, H]`: the action columns transposed.
    pub(super) w_act_t: Vec<f32>,
    obs_dim: usize,
    act_dim: usize,
    w3: Tensor,
    /// The output layer's weight `[n d, H]`.
    pub(super) w6: Tensor,
    b0: Row,
    b3: Row,
    /// The two hidden LayerNorms' `(gamma, beta)`, when the net has them.
    norms: Option<[(Row, Row); 2]>,
    act: Activation,
    /// The reference's layers: the fused kernels apply.
    fused: bool,
    /// The output layer's bias `[n d]`.
    pub(super) b6: Vec<f32>,
    w6_vals: Vec<f32>,
    features: usize,
}

impl NetView {
    pub(super) fn of(net: &SfNet) -> Result<Self> {
        let (s, a) = (net.obs_dim, net.act_dim);
        let w0_act = net.fc0.weight.narrow(1, s, a)?;
        let norm = |ln: &Option<LayerNorm>| -> Result<Option<(Row, Row)>> {
            ln.as_ref()
                .map(|l| Ok((row(&values(&l.weight)?)?, row(&values(&l.bias)?)?)))
                .transpose()
        };
        let norms = match (norm(&net.ln1)?, norm(&net.ln4)?) {
            (Some(n1), Some(n4)) => Some([n1, n4]),
            _ => None,
        };
        Ok(Self {
            w0_t: kernels::to_vec(&net.fc0.weight.t()?)?,
            w_act_t: kernels::to_vec(&w0_act.t()?)?,
            obs_dim: s,
            act_dim: a,
            w3: net.fc3.weight.as_tensor().clone(),
            w6: net.fc6.weight.as_tensor().clone(),
            b0: row(&values(&net.fc0.bias)?)?,
            b3: row(&values(&net.fc3.bias)?)?,
            norms,
            act: net.opts.activation,
            fused: fits_fused_sf(&net.arch().layers()),
            b6: values(&net.fc6.bias)?,
            w6_vals: values(&net.fc6.weight)?,
            features: net.features,
        })
    }

    /// `s W_s^T` for all states `[B, H]` of `obs` `[B, S]`: the observation part
    /// of the input layer once per state, shared by the `n` heads (worth it for
    /// `n > 1`).
    pub(super) fn base(&self, obs: &[f32]) -> Vec<f32> {
        let s = self.obs_dim;
        kernels::small_inner_product(obs, s, &self.w0_t[..s * H])
    }

    /// Hidden layer `i`'s parameters for the generic layer.
    fn block(&self, i: usize) -> Block<'_> {
        Block {
            bias: if i == 0 { &self.b0 } else { &self.b3 },
            norm: self.norms.as_ref().map(|n| (&n[i].0[..], &n[i].1[..])),
            act: self.act,
        }
    }

    /// Hidden layer `i`'s parameters for the fused LayerNorm + ReLU kernel
    /// (an error unless the net has norms).
    fn ln_params(&self, i: usize) -> Result<LnParams<'_>> {
        let n = self.norms.as_ref().ok_or_else(|| {
            candle_core::Error::Msg("passes: the fused kernel needs the LayerNorms".into())
        })?;
        Ok(LnParams {
            bias: if i == 0 { &self.b0 } else { &self.b3 },
            gamma: &n[i].0,
            beta: &n[i].1,
        })
    }

    /// Row `i d + j` of the output layer and its bias: head `i`'s feature `j`.
    pub(super) fn out_row(&self, i: usize, j: usize) -> Result<(Row, f32)> {
        let r = i * self.features + j;
        Ok((row(&self.w6_vals[r * H..(r + 1) * H])?, self.b6[r]))
    }
}

/// What one hidden layer's forward keeps for its backward.
enum LayerCache {
    /// The fused LayerNorm + ReLU kernel's.
    Fused(LnCache),
    /// The generic layer's.
    Generic(BlockCache),
}

/// Hidden activations of one chunk (and the backward caches).
pub(super) struct Hidden {
    pub(super) h1: Tensor,
    c1: LayerCache,
    /// The last hidden layer's activations `[len, H]` (input of the output layer).
    pub(super) h2: Tensor,
    c2: LayerCache,
}

/// What the input layer of a chunk starts from.
#[derive(Clone, Copy)]
pub(super) enum Obs<'a> {
    /// The observations `[len, S]`.
    Rows(&'a [f32]),
    /// `s W_s^T` `[len, H]`, precomputed per state ([`NetView::base`]).
    Base(&'a [f32]),
}

/// The two hidden layers for `len` rows: observation `obs[r]` with action `act[r]`.
pub(super) fn hidden(
    v: &NetView,
    obs: Obs<'_>,
    act: &[f32],
    len: usize,
    drop: [Option<Dropout>; 2],
    cache: bool,
) -> Result<Hidden> {
    let pre = match obs {
        Obs::Rows(obs) => PreAct::Input {
            obs,
            obs_dim: v.obs_dim,
            act,
            act_dim: v.act_dim,
            w_t: &v.w0_t,
        },
        Obs::Base(base) => PreAct::StateAction {
            base,
            act,
            w_act: &v.w_act_t,
        },
    };
    if !v.fused {
        let z0 = kernels::pre_rows(pre, len);
        let (h1, c1) = block_fwd(&z0, H, v.block(0), drop[0], cache);
        let h1 = tensor(h1, &[len, H])?;
        let z3 = kernels::matmul(&h1, &v.w3.t()?)?;
        let (h2, c2) = with_f32(&z3, |z3| block_fwd(z3, H, v.block(1), drop[1], cache))?;
        return Ok(Hidden {
            h1,
            c1: LayerCache::Generic(c1.unwrap_or_default()),
            h2: tensor(h2, &[len, H])?,
            c2: LayerCache::Generic(c2.unwrap_or_default()),
        });
    }
    let (h1, c1) = ln_relu_fwd(pre, len, v.ln_params(0)?, drop[0], cache);
    let h1 = tensor(h1, &[len, H])?;
    let z3 = kernels::matmul(&h1, &v.w3.t()?)?;
    let p1 = v.ln_params(1)?;
    let (h2, c2) = with_f32(&z3, |z3| {
        ln_relu_fwd(PreAct::Rows(z3), len, p1, drop[1], cache)
    })?;
    Ok(Hidden {
        h1,
        c1: LayerCache::Fused(c1.unwrap_or_default()),
        h2: tensor(h2, &[len, H])?,
        c2: LayerCache::Fused(c2.unwrap_or_default()),
    })
}

/// Parameter gradients of the two hidden layers.
pub(super) struct HiddenGrads {
    /// The hidden Linear's weight (`3.weight`).
    pub(super) fc3_w: Vec<f32>,
    /// Its bias and the second LayerNorm (`3.bias`, `4.weight`, `4.bias`).
    pub(super) ln4: LnGrads,
    /// The input Linear's bias and the first LayerNorm (`0.bias`, `1.weight`, `1.bias`).
    pub(super) ln1: LnGrads,
}

/// Backward through both hidden layers on the rows `rows` of the forward `hid`,
/// from `dL/dh2` of those rows (given by `dy`, indexed like the output):
/// returns `dL/dz0` `[rows.len(), H]` (before the input layer's bias) and, if
/// `param_grads`, the hidden layers' parameter gradients (all rows only: the
/// weight gradient `dz3^T h1` is a product over the chunk's rows).
pub(super) fn hidden_backward(
    v: &NetView,
    hid: &Hidden,
    dy: GradIn<'_>,
    rows: RowSet<'_>,
    drop: [Option<Dropout>; 2],
    param_grads: bool,
) -> Result<(Tensor, Option<HiddenGrads>)> {
    let len = rows.len();
    if param_grads && matches!(rows, RowSet::Picked(_)) {
        return Err(candle_core::Error::Msg(
            "passes: parameter gradients need every row of the chunk".into(),
        ));
    }
    let forward = hid.h2.dims()[0];
    let outside = match rows {
        RowSet::All(n) => (n > forward).then_some(n - 1),
        RowSet::Picked(p) => p.iter().copied().find(|&r| r >= forward),
    };
    if let Some(r) = outside {
        return Err(candle_core::Error::Msg(format!(
            "passes: row {r} is not one of the forward pass's {forward} rows"
        )));
    }
    if dy.rows() < len {
        return Err(candle_core::Error::Msg(format!(
            "passes: {} gradient rows for {len} rows",
            dy.rows()
        )));
    }
    let dw3 = |dz3: &Tensor| -> Result<Option<Vec<f32>>> {
        if param_grads {
            Ok(Some(kernels::to_vec(&kernels::matmul(
                &dz3.t()?,
                &hid.h1,
            )?)?))
        } else {
            Ok(None)
        }
    };
    let (dz0, dw3, g4, g1) = match (&hid.c1, &hid.c2) {
        (LayerCache::Fused(c1), LayerCache::Fused(c2)) => {
            let (g1_gamma, g4_gamma) = (v.ln_params(0)?.gamma, v.ln_params(1)?.gamma);
            let (dz3, g4) = with_f32(&hid.h2, |h2| {
                ln_relu_bwd(dy, h2, c2, g4_gamma, rows, drop[1], param_grads)
            })?;
            let dz3 = tensor(dz3, &[len, H])?;
            let dw3 = dw3(&dz3)?;
            let dh1 = kernels::matmul(&dz3, &v.w3)?;
            let (dz0, g1) = with_f32_2(&dh1, &hid.h1, |dh1, h1| {
                ln_relu_bwd(
                    GradIn::Rows(dh1),
                    h1,
                    c1,
                    g1_gamma,
                    rows,
                    drop[0],
                    param_grads,
                )
            })?;
            (dz0, dw3, g4, g1)
        }
        (LayerCache::Generic(c1), LayerCache::Generic(c2)) => {
            let dy = kernels::grad_rows(dy, len);
            let (dz3, g4) = block_bwd(&dy, c2, H, rows, v.block(1), drop[1], param_grads);
            let dz3 = tensor(dz3, &[len, H])?;
            let dw3 = dw3(&dz3)?;
            let dh1 = kernels::matmul(&dz3, &v.w3)?;
            let (dz0, g1) = with_f32(&dh1, |dh1| {
                block_bwd(dh1, c1, H, rows, v.block(0), drop[0], param_grads)
            })?;
            (dz0, dw3, g4, g1)
        }
        _ => {
            return Err(candle_core::Error::Msg(
                "passes: the hidden layers' caches come from two kinds of kernel".into(),
            ))
        }
    };
    let dz0 = tensor(dz0, &[len, H])?;
    Ok((
        dz0,
        dw3.map(|fc3_w| HiddenGrads {
            fc3_w,
            ln4: g4,
            ln1: g1,
        }),
    ))
}

/// The chunks of a pass over `n` heads and `b` states: `(head, first state, states)`.
pub(super) fn chunks(n: usize, b: usize) -> Vec<(usize, usize, usize)> {
    (0..n)
        .flat_map(|i| {
            (0..b)
                .step_by(CHUNK_ROWS)
                .map(move |b0| (i, b0, CHUNK_ROWS.min(b - b0)))
        })
        .collect()
}

/// The policy over a batch in parallel chunks of [`CHUNK_ROWS`] states.
pub(super) struct PolicyBatch {
    /// `(first state, the chunk's observations, its pass)`.
    parts: Vec<(usize, Tensor, PolicyPass)>,
    /// `[B, nA]` means.
    pub(super) mean: Vec<f32>,
    /// `[B, nA]` log-stds.
    pub(super) log_std: Vec<f32>,
}

/// The policy's means and log-stds at the states `obs` `[b, S]` (and the caches
/// of its backward pass).
pub(super) fn policy_forward_batch(
    p: &GaussianPolicy,
    obs: &[f32],
    b: usize,
) -> Result<PolicyBatch> {
    let s = p.obs_dim;
    let parts = chunks(1, b)
        .into_par_iter()
        .map(|(_, b0, len)| -> Result<(usize, Tensor, PolicyPass)> {
            let o = tensor(obs[b0 * s..(b0 + len) * s].to_vec(), &[len, s])?;
            let pass = policy_forward(p, &o)?;
            Ok((b0, o, pass))
        })
        .collect::<Result<Vec<_>>>()?;
    let mean = parts
        .iter()
        .flat_map(|(_, _, q)| q.mean.iter().copied())
        .collect();
    let log_std = parts
        .iter()
        .flat_map(|(_, _, q)| q.log_std.iter().copied())
        .collect();
    Ok(PolicyBatch {
        parts,
        mean,
        log_std,
    })
}

/// The policy's parameter gradients from `dL/dmean`, `dL/dlog_std` `[B, nA]`.
pub(super) fn policy_backward_batch(
    p: &GaussianPolicy,
    pb: &PolicyBatch,
    dmean: &[f32],
    dls: &[f32],
) -> Result<PolicyGrads> {
    let ha = p.heads * p.act_dim;
    let grads = pb
        .parts
        .par_iter()
        .map(|(b0, o, pass)| {
            let len = o.dims()[0];
            let r = b0 * ha..(b0 + len) * ha;
            policy_backward(p, o, pass, &dmean[r.clone()], &dls[r])
        })
        .collect::<Result<Vec<_>>>()?;
    // Sum the chunks' gradients in chunk order (deterministic).
    let mut it = grads.into_iter();
    let mut total = it.next().unwrap_or_default();
    for g in it {
        total.add(&g);
    }
    Ok(total)
}

/// Head `i`'s actions of states `b0 .. b0 + len` from `[B, n, A]`.
pub(super) fn head_actions(
    act: &[f32],
    n: usize,
    a: usize,
    i: usize,
    b0: usize,
    len: usize,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(len * a);
    for b in b0..b0 + len {
        let at = (b * n + i) * a;
        out.extend_from_slice(&act[at..at + a]);
    }
    out
}

/// Policy activations at a batch of states (and the backward caches).
struct PolicyPass {
    /// `[B, nA]` means, row-major `(b, i, k)`.
    mean: Vec<f32>,
    /// `[B, nA]` log-stds.
    log_std: Vec<f32>,
    /// `tanh` outputs of the log-std half before the clamp (for the clamp mask).
    ls_raw: Vec<f32>,
    h1: Tensor,
    c1: PolicyCache,
    h2: Tensor,
    c2: PolicyCache,
}

/// What one hidden layer of the policy keeps for its backward.
enum PolicyCache {
    /// The fused SiLU kernel's pre-activations.
    Silu(Vec<f32>),
    /// The generic layer's.
    Generic(BlockCache),
}

/// The policy's hidden layer `i` for the generic layer, over `bias` and the
/// values of its LayerNorm (if any).
fn policy_block<'a>(
    p: &GaussianPolicy,
    bias: &'a [f32],
    norm: &'a Option<(Vec<f32>, Vec<f32>)>,
) -> Block<'a> {
    Block {
        bias,
        norm: norm.as_ref().map(|(g, b)| (&g[..], &b[..])),
        act: p.opts.activation,
    }
}

/// A LayerNorm's `(weight, bias)` values, if the layer has one.
fn norm_values(ln: &Option<LayerNorm>) -> Result<Option<(Vec<f32>, Vec<f32>)>> {
    ln.as_ref()
        .map(|l| Ok((values(&l.weight)?, values(&l.bias)?)))
        .transpose()
}

/// One hidden layer of the policy on the product `z` `[b, hd]`.
fn policy_layer(
    p: &GaussianPolicy,
    z: &Tensor,
    bias: &[f32],
    norm: &Option<(Vec<f32>, Vec<f32>)>,
) -> Result<(Tensor, PolicyCache)> {
    let (b, hd) = (z.dims()[0], POLICY_HIDDEN);
    let (h, c) = if fits_fused_policy(&p.arch().layers()) {
        let (h, pre) = with_f32(z, |z| bias_silu_fwd(z, bias, hd))?;
        (h, PolicyCache::Silu(pre))
    } else {
        let blk = policy_block(p, bias, norm);
        let (h, c) = with_f32(z, |z| block_fwd(z, hd, blk, None, true))?;
        (h, PolicyCache::Generic(c.unwrap_or_default()))
    };
    Ok((tensor(h, &[b, hd])?, c))
}

/// Backward of [`policy_layer`]: `dz` and the gradients of the bias and of
/// the LayerNorm (empty without one).
fn policy_layer_backward(
    p: &GaussianPolicy,
    dh: &Tensor,
    c: &PolicyCache,
    bias: &[f32],
    norm: &Option<(Vec<f32>, Vec<f32>)>,
) -> Result<(Tensor, LnGrads)> {
    let (b, hd) = (dh.dims()[0], POLICY_HIDDEN);
    let (dz, g) = match c {
        PolicyCache::Silu(pre) => {
            let (dz, db) = with_f32(dh, |d| silu_bwd(d, pre, hd))?;
            let g = LnGrads {
                bias: db,
                gamma: Vec::new(),
                beta: Vec::new(),
            };
            (dz, g)
        }
        PolicyCache::Generic(c) => {
            let blk = policy_block(p, bias, norm);
            with_f32(dh, |d| block_bwd(d, c, hd, RowSet::All(b), blk, None, true))?
        }
    };
    Ok((tensor(dz, &[b, hd])?, g))
}

fn policy_forward(p: &GaussianPolicy, obs: &Tensor) -> Result<PolicyPass> {
    let b = obs.dims()[0];
    let ha = p.heads * p.act_dim;
    let (b1, b2, b3) = (
        values(&p.fc1.bias)?,
        values(&p.fc2.bias)?,
        values(&p.fc3.bias)?,
    );
    let (n1, n2) = (norm_values(&p.ln1)?, norm_values(&p.ln2)?);
    let z1 = kernels::matmul(obs, &p.fc1.weight.t()?)?;
    let (h1, c1) = policy_layer(p, &z1, &b1, &n1)?;
    let z2 = kernels::matmul(&h1, &p.fc2.weight.t()?)?;
    let (h2, c2) = policy_layer(p, &z2, &b2, &n2)?;
    let z3 = kernels::to_vec(&kernels::matmul(&h2, &p.fc3.weight.t()?)?)?;
    let mut mean = vec![0.0; b * ha];
    let mut log_std = vec![0.0; b * ha];
    let mut ls_raw = vec![0.0; b * ha];
    for r in 0..b {
        for j in 0..ha {
            mean[r * ha + j] = (z3[r * 2 * ha + j] + b3[j]).tanh();
            let t = (z3[r * 2 * ha + ha + j] + b3[ha + j]).tanh();
            ls_raw[r * ha + j] = t;
            log_std[r * ha + j] = t.clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
    }
    Ok(PolicyPass {
        mean,
        log_std,
        ls_raw,
        h1,
        c1,
        h2,
        c2,
    })
}

/// Gradients of the policy parameters from `dL/dmean`, `dL/dlog_std` `[B, nA]`.
fn policy_backward(
    p: &GaussianPolicy,
    obs: &Tensor,
    pass: &PolicyPass,
    dmean: &[f32],
    dls: &[f32],
) -> Result<PolicyGrads> {
    let b = obs.dims()[0];
    let ha = p.heads * p.act_dim;
    let mut dz3 = vec![0.0; b * 2 * ha];
    for r in 0..b {
        for j in 0..ha {
            let m = pass.mean[r * ha + j];
            dz3[r * 2 * ha + j] = dmean[r * ha + j] * (1.0 - m * m);
            let t = pass.ls_raw[r * ha + j];
            let inside = (LOG_STD_MIN..=LOG_STD_MAX).contains(&t);
            dz3[r * 2 * ha + ha + j] = if inside {
                dls[r * ha + j] * (1.0 - t * t)
            } else {
                0.0
            };
        }
    }
    let db3 = col_sums(&dz3, 2 * ha);
    let dz3 = tensor(dz3, &[b, 2 * ha])?;
    let dw3 = kernels::to_vec(&kernels::matmul(&dz3.t()?, &pass.h2)?)?;
    let dh2 = kernels::matmul(&dz3, p.fc3.weight.as_tensor())?;
    let (b1, b2) = (values(&p.fc1.bias)?, values(&p.fc2.bias)?);
    let (n1, n2) = (norm_values(&p.ln1)?, norm_values(&p.ln2)?);
    let (dz2, g2) = policy_layer_backward(p, &dh2, &pass.c2, &b2, &n2)?;
    let dw2 = kernels::to_vec(&kernels::matmul(&dz2.t()?, &pass.h1)?)?;
    let dh1 = kernels::matmul(&dz2, p.fc2.weight.as_tensor())?;
    let (dz1, g1) = policy_layer_backward(p, &dh1, &pass.c1, &b1, &n1)?;
    let dw1 = kernels::to_vec(&kernels::matmul(&dz1.t()?, obs)?)?;
    Ok(PolicyGrads {
        fc1_w: dw1,
        fc1_b: g1.bias,
        fc2_w: dw2,
        fc2_b: g2.bias,
        fc3_w: dw3,
        fc3_b: db3,
        ln1_w: g1.gamma,
        ln1_b: g1.beta,
        ln2_w: g2.gamma,
        ln2_b: g2.beta,
    })
}

/// Sampled actions `a = tanh(mu + sigma eps)` and `log pi(a|s)` per (state, head):
/// the Gaussian's log-density of `u = mu + sigma eps` minus the log-Jacobian of
/// the tanh, `log(1 - a^2 + 1e-6)` (the epsilon keeps it finite at `|a| = 1`).
///
/// Elementwise (per row for `log pi`), over rayon's pool: on one thread its
/// exp, tanh and log left the other core idle.
pub(super) fn sample(mean: &[f32], log_std: &[f32], eps: &[f32], a: usize) -> (Vec<f32>, Vec<f32>) {
    let act: Vec<f32> = mean
        .par_iter()
        .zip(log_std)
        .zip(eps)
        .map(|((m, ls), e)| (m + ls.exp() * e).tanh())
        .collect();
    let logp = act
        .par_chunks_exact(a)
        .zip(log_std.par_chunks_exact(a).zip(eps.par_chunks_exact(a)))
        .map(|(ak, (lk, ek))| {
            ak.iter()
                .zip(lk.iter().zip(ek))
                .map(|(av, (l, e))| {
                    -0.5 * e * e - l - HALF_LOG_2PI - (1.0 - av * av + LOG_PI_EPS).ln()
                })
                .sum()
        })
        .collect();
    (act, logp)
}
