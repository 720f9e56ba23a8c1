//! The networks of the method (reference architecture, so weights interchange).
//!
//! - [`GaussianPolicy`]: `obs -> Linear(S, 64) -> SiLU -> Linear(64, 64) -> SiLU ->
//!   Linear(64, 2 H A) -> tanh`, split into means `[H][A]` and log-stds `[H][A]`
//!   (clamped to `[-5, 2]`). Head `i` is primitive `pi_i`.
//! - [`SfNet`]: `concat(obs, a) -> Linear(S + A, 128) -> LayerNorm -> ReLU ->
//!   Linear(128, 128) -> LayerNorm -> ReLU -> Linear(128, H F)`, viewed `[H][F]`:
//!   `psi^{pi_j}(s, a)` for every head `j`. With `H = F = 1` it is SAC's Q net.
//! - Either network may have other switches ([`Arch`], from the blob's
//!   header): a LayerNorm in each hidden layer or none, and the hidden
//!   activation. The defaults above are the reference's.
//! - [`TwinSf`]: two independent [`SfNet`]s; the SF used for decisions is their
//!   elementwise minimum (`psi = min(psi_1, psi_2)`).
//! - [`CompositionModel`] / [`SacModel`]: the above, loaded from a [`Blob`].
//!
//! Sizes are const generics: `S` observation, `A` action, `D` features (= heads).
//! Evaluation is batched over candidate actions so the weights are read once per
//! batch; [`SfNet::forward_jvp`] also propagates one tangent per action component
//! (forward-mode JVP), giving `d psi / d a` analytically.

use crate::arch::{model_table, networks, Arch, ModelKind, NetOptions};
pub use crate::arch::{LOG_STD_MAX, LOG_STD_MIN, POLICY_HIDDEN, SF_HIDDEN};
use crate::blob::{Blob, BlobError};
use crate::mlp::{
    decode_le, with_active_kernel, Activation, HeadLinear, LayerNorm, Linear, Matrix, Vector,
};
use crate::shape::Shape;
use crate::task::{EnvId, FeatureSet, Mixture, TaskError};

/// Per-head Gaussians: `pi_i = N(mean[i], exp(log_std[i])^2)` per action component.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussians<const H: usize, const A: usize> {
    /// Means (tanh-squashed, in (-1, 1)).
    pub mean: [[f32; A]; H],
    /// Log standard deviations, clamped to `[LOG_STD_MIN, LOG_STD_MAX]`.
    pub log_std: [[f32; A]; H],
}

/// Multi-head Gaussian policy (the primitives).
#[derive(Clone, Copy, Debug)]
pub struct GaussianPolicy<'a, const S: usize, const A: usize, const H: usize> {
    fc1: Linear<'a, S, POLICY_HIDDEN>,
    fc2: Linear<'a, POLICY_HIDDEN, POLICY_HIDDEN>,
    /// The hidden layers' LayerNorms (`ln1`, `ln2`), when the model has them.
    ln: Option<[LayerNorm<'a, POLICY_HIDDEN>; 2]>,
    /// The hidden layers' activation.
    act: Activation,
    /// Output layer, `2 H A` outputs: the means `[H][A]`, then the log-stds `[H][A]`
    /// (one product for both, so one pass over the hidden activations).
    fc3: Matrix<'a, POLICY_HIDDEN>,
    /// The means' columns of `fc3` alone, for callers that need no log-std.
    fc3_mean: Matrix<'a, POLICY_HIDDEN>,
    fc3_bias: &'a [u8],
}

/// Tensor bytes of one network, in table order, before they are viewed as layers.
type Parts<'a, 'p> = &'p [&'a [u8]];

/// Part `i` (empty past the end: the view then fails and names the tensor).
fn part<'a>(p: Parts<'a, '_>, i: usize) -> &'a [u8] {
    p.get(i).copied().unwrap_or(&[])
}

/// A LayerNorm over the bytes of its weight and bias.
fn layer_norm<'a, const N: usize>(w: &'a [u8], b: &'a [u8]) -> Option<LayerNorm<'a, N>> {
    Vector::new(w)
        .zip(Vector::new(b))
        .map(|(w, b)| LayerNorm::new(w, b))
}

fn bad(tensor: &'static str) -> BlobError {
    // Lengths were validated against the table, so a view failing here means
    // the table and this architecture disagree: a bug, reported, not a panic.
    BlobError::Layout { tensor }
}

impl<'a, const S: usize, const A: usize, const H: usize> GaussianPolicy<'a, S, A, H> {
    /// Views the tensors `fc1.weight, fc1.bias, fc2.weight, fc2.bias,
    /// fc3.weight, fc3.bias` and, with `opts.layer_norm`, `ln1.weight,
    /// ln1.bias, ln2.weight, ln2.bias` (stored layout, see the blob docs).
    pub fn from_parts(p: Parts<'a, '_>, opts: NetOptions) -> Result<Self, BlobError> {
        let ha = H * A;
        let fc1 = Matrix::new(part(p, 0), POLICY_HIDDEN)
            .zip(Vector::new(part(p, 1)))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad("policy.fc1"))?;
        let fc2 = Matrix::new(part(p, 2), POLICY_HIDDEN)
            .zip(Vector::new(part(p, 3)))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad("policy.fc2"))?;
        let fc3 = Matrix::new(part(p, 4), 2 * ha).ok_or(bad("policy.fc3"))?;
        let fc3_mean = Matrix::window(part(p, 4), 2 * ha, 0, 0, ha).ok_or(bad("policy.fc3"))?;
        let fc3_bias = part(p, 5);
        if fc3_bias.len() != 4 * 2 * ha {
            return Err(bad("policy.fc3"));
        }
        let ln = if opts.layer_norm {
            let ln1 = layer_norm(part(p, 6), part(p, 7)).ok_or(bad("policy.ln1"))?;
            let ln2 = layer_norm(part(p, 8), part(p, 9)).ok_or(bad("policy.ln2"))?;
            Some([ln1, ln2])
        } else {
            None
        };
        Ok(Self {
            fc1,
            fc2,
            ln,
            act: opts.activation,
            fc3,
            fc3_mean,
            fc3_bias,
        })
    }

    /// Hidden layer `i`'s LayerNorm (if any) and activation, in place: the
    /// reference's SiLU inline, any other switch out of line.
    #[inline(always)]
    fn block(&self, x: &mut [f32; POLICY_HIDDEN], i: usize) {
        match (&self.ln, self.act) {
            (None, Activation::Silu) => Activation::Silu.forward(x),
            (ln, act) => hidden_rows(ln.as_ref().map(|l| &l[i]), act, core::slice::from_mut(x)),
        }
    }

    /// The last hidden layer at `obs`.
    #[inline(always)]
    fn hidden(&self, obs: &[f32; S]) -> [f32; POLICY_HIDDEN] {
        let mut h1 = self.fc1.forward(obs);
        self.block(&mut h1, 0);
        let mut h2 = self.fc2.forward(&h1);
        self.block(&mut h2, 1);
        h2
    }

    /// The means of every head at `obs`, bit for bit those of
    /// [`forward`](Self::forward), without the log-std half of the output layer
    /// (deterministic candidates need only the means).
    pub fn means(&self, obs: &[f32; S]) -> [[f32; A]; H] {
        with_active_kernel(
            #[inline(always)]
            || self.means_here(obs),
        )
    }

    #[inline(always)]
    fn means_here(&self, obs: &[f32; S]) -> [[f32; A]; H] {
        let h2 = self.hidden(obs);
        let mut mean = [[0.0f32; A]; H];
        decode_le(self.fc3_bias, mean.as_flattened_mut());
        self.fc3_mean
            .matmul_acc(core::slice::from_ref(&h2), mean.as_flattened_mut());
        for v in mean.as_flattened_mut() {
            *v = Activation::Tanh.apply(*v);
        }
        mean
    }

    /// Means and log-stds of every head at `obs`.
    pub fn forward(&self, obs: &[f32; S]) -> Gaussians<H, A> {
        with_active_kernel(
            #[inline(always)]
            || self.forward_here(obs),
        )
    }

    #[inline(always)]
    fn forward_here(&self, obs: &[f32; S]) -> Gaussians<H, A> {
        let h2 = self.hidden(obs);
        // [means, log-stds], each [H][A], filled with the bias, then += W h2.
        let mut y = [[[0.0f32; A]; H]; 2];
        decode_le(self.fc3_bias, y.as_flattened_mut().as_flattened_mut());
        self.fc3.matmul_acc(
            core::slice::from_ref(&h2),
            y.as_flattened_mut().as_flattened_mut(),
        );
        let [mean, log_std] = y;
        let mut out = Gaussians { mean, log_std };
        for v in out.mean.as_flattened_mut() {
            *v = Activation::Tanh.apply(*v);
        }
        for v in out.log_std.as_flattened_mut() {
            *v = Activation::Tanh.apply(*v).clamp(LOG_STD_MIN, LOG_STD_MAX);
        }
        out
    }
}

/// A hidden layer's LayerNorm (if any) and activation on each of `rows`, in
/// place: the layers of every switch but the reference's, which have fused
/// paths. Out of line and generic only over the width, so that a firmware
/// carries one copy per width rather than one per network and batch size.
#[inline(never)]
fn hidden_rows<const N: usize>(
    ln: Option<&LayerNorm<'_, N>>,
    act: Activation,
    rows: &mut [[f32; N]],
) {
    for row in rows.iter_mut() {
        if let Some(ln) = ln {
            ln.forward(row);
        }
        act.forward_slice(row);
    }
}

/// [`hidden_rows`] plus the JVP of each row's `T` tangents.
#[inline(never)]
fn hidden_rows_jvp<const N: usize, const T: usize>(
    ln: Option<&LayerNorm<'_, N>>,
    act: Activation,
    rows: &mut [[f32; N]],
    tangents: &mut [[[f32; N]; T]],
) {
    for (row, tr) in rows.iter_mut().zip(tangents.iter_mut()) {
        if let Some(ln) = ln {
            ln.forward_jvp(row, &mut tr[..]);
        }
        act.forward_jvp_slice(row, tr.as_flattened_mut());
    }
}

/// One successor-feature network: `psi(s, a)` for `H` heads of `F` features.
#[derive(Clone, Copy, Debug)]
pub struct SfNet<'a, const S: usize, const A: usize, const H: usize, const F: usize> {
    /// Observation columns of the input layer.
    in_obs: Matrix<'a, S>,
    /// Action columns of the input layer: the JVP seeds `d h / d a_k`.
    in_act: Matrix<'a, A>,
    in_bias: Vector<'a, SF_HIDDEN>,
    fc2: Linear<'a, SF_HIDDEN, SF_HIDDEN>,
    /// The hidden layers' LayerNorms, when the model has them.
    ln: Option<[LayerNorm<'a, SF_HIDDEN>; 2]>,
    /// The hidden layers' activation.
    act: Activation,
    out: HeadLinear<'a, SF_HIDDEN, H, F>,
}

/// Hidden activations of a batch of `R` candidates.
type Hidden<const R: usize> = [[f32; SF_HIDDEN]; R];

impl<'a, const S: usize, const A: usize, const H: usize, const F: usize> SfNet<'a, S, A, H, F> {
    /// Views the tensors of one network (reference `nn.Sequential` indices):
    /// `0.weight, 0.bias, 1.weight, 1.bias, 3.weight, 3.bias, 4.weight,
    /// 4.bias, 6.weight, 6.bias` with LayerNorm (`opts.layer_norm`), else
    /// `0.weight, 0.bias, 2.weight, 2.bias, 4.weight, 4.bias`.
    pub fn from_parts(
        p: Parts<'a, '_>,
        opts: NetOptions,
        name: &'static str,
    ) -> Result<Self, BlobError> {
        // Positions of the hidden Linear and the output Linear in the table.
        let (fc2_at, out_at) = if opts.layer_norm { (4, 8) } else { (2, 4) };
        let in_obs = Matrix::window(part(p, 0), SF_HIDDEN, 0, 0, SF_HIDDEN).ok_or(bad(name))?;
        let in_act = Matrix::window(part(p, 0), SF_HIDDEN, S, 0, SF_HIDDEN).ok_or(bad(name))?;
        let in_bias = Vector::new(part(p, 1)).ok_or(bad(name))?;
        let ln = if opts.layer_norm {
            let ln1 = layer_norm(part(p, 2), part(p, 3)).ok_or(bad(name))?;
            let ln2 = layer_norm(part(p, 6), part(p, 7)).ok_or(bad(name))?;
            Some([ln1, ln2])
        } else {
            None
        };
        let fc2 = Matrix::new(part(p, fc2_at), SF_HIDDEN)
            .zip(Vector::new(part(p, fc2_at + 1)))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad(name))?;
        let out = Matrix::new(part(p, out_at), H * F)
            .and_then(|w| HeadLinear::new(w, part(p, out_at + 1)))
            .ok_or(bad(name))?;
        Ok(Self {
            in_obs,
            in_act,
            in_bias,
            fc2,
            ln,
            act: opts.activation,
            out,
        })
    }

    /// Hidden layer `i`'s LayerNorm (if any) and activation on a batch of
    /// rows, in place. The reference's LayerNorm + ReLU is one fused pass.
    #[inline(always)]
    fn block<const R: usize>(&self, h: &mut Hidden<R>, i: usize) {
        match (&self.ln, self.act) {
            (Some(ln), Activation::Relu) => ln[i].forward_relu_rows(h),
            (ln, act) => hidden_rows(ln.as_ref().map(|l| &l[i]), act, h),
        }
    }

    /// [`block`](Self::block) plus the JVP of each row's `A` tangents.
    #[inline(always)]
    fn block_jvp(&self, h: &mut [[f32; SF_HIDDEN]], t: &mut [[[f32; SF_HIDDEN]; A]], i: usize) {
        match (&self.ln, self.act) {
            (Some(ln), Activation::Relu) => ln[i].forward_relu_jvp_rows(h, t),
            (ln, act) => hidden_rows_jvp(ln.as_ref().map(|l| &l[i]), act, h, t),
        }
    }

    /// First layer for all candidates: the observation part is shared.
    #[inline]
    fn input_layer<const R: usize>(&self, obs: &[f32; S], actions: &[[f32; A]; R]) -> Hidden<R> {
        let mut h = [[0.0; SF_HIDDEN]; R];
        self.input_layer_into(obs, actions, &mut h);
        h
    }

    /// [`input_layer`](Self::input_layer) into a buffer the caller owns (no copy out).
    #[inline(always)]
    fn input_layer_into<const R: usize>(
        &self,
        obs: &[f32; S],
        actions: &[[f32; A]; R],
        h: &mut Hidden<R>,
    ) {
        let mut base = self.in_bias.to_array();
        self.in_obs
            .matmul_acc(core::slice::from_ref(obs), &mut base);
        for row in h.iter_mut() {
            *row = base;
        }
        self.in_act.matmul_acc(actions, h.as_flattened_mut());
    }

    /// `psi[r][j][f]` for each candidate action `actions[r]` at `obs`.
    pub fn forward<const R: usize>(
        &self,
        obs: &[f32; S],
        actions: &[[f32; A]; R],
        psi: &mut [[[f32; F]; H]; R],
    ) {
        let mut h = [[0.0; SF_HIDDEN]; R];
        self.input_layer_into(obs, actions, &mut h);
        self.block(&mut h, 0);
        let mut h2 = [self.fc2.bias.to_array(); R];
        self.fc2.weight.matmul_acc(&h, h2.as_flattened_mut());
        self.block(&mut h2, 1);
        self.out.forward_batch(&h2, psi);
    }

    /// [`forward`](Self::forward) plus the Jacobian w.r.t. the action input:
    /// `dpsi[r][k][j][f] = d psi[r][j][f] / d a_k`, at `a = actions[r]`.
    /// Forward-mode: `A` tangents per candidate, pushed through every layer
    /// together with the primal rows.
    pub fn forward_jvp<const R: usize>(
        &self,
        obs: &[f32; S],
        actions: &[[f32; A]; R],
        psi: &mut [[[f32; F]; H]; R],
        dpsi: &mut [[[[f32; F]; H]; A]; R],
    ) {
        let mut h = self.input_layer(obs, actions);
        // d(first layer)/d a_k is column k of the action block, the same for every candidate.
        let mut seed = [[0.0; SF_HIDDEN]; A];
        for (k, s) in seed.iter_mut().enumerate() {
            self.in_act.column_into(k, s);
        }
        let mut t: [[[f32; SF_HIDDEN]; A]; R] = [seed; R];
        self.block_jvp(&mut h, &mut t, 0);
        let mut h2 = [[0.0; SF_HIDDEN]; R];
        let mut t2 = [[[0.0; SF_HIDDEN]; A]; R];
        self.fc2.forward_batch(&h, &mut h2);
        self.fc2.jvp_batch(t.as_flattened(), t2.as_flattened_mut());
        self.block_jvp(&mut h2, &mut t2, 1);
        self.out.forward_batch(&h2, psi);
        self.out
            .jvp_batch(t2.as_flattened(), dpsi.as_flattened_mut());
    }
}

/// Two independent SF networks; decisions use their elementwise minimum.
#[derive(Clone, Copy, Debug)]
pub struct TwinSf<'a, const S: usize, const A: usize, const H: usize, const F: usize> {
    /// The twins.
    pub nets: [SfNet<'a, S, A, H, F>; 2],
}

impl<'a, const S: usize, const A: usize, const H: usize, const F: usize> TwinSf<'a, S, A, H, F> {
    /// `min(psi_1, psi_2)` for each candidate.
    pub fn psi_min<const R: usize>(
        &self,
        obs: &[f32; S],
        actions: &[[f32; A]; R],
        psi: &mut [[[f32; F]; H]; R],
    ) {
        let mut other = [[[0.0; F]; H]; R];
        self.nets[0].forward(obs, actions, psi);
        self.nets[1].forward(obs, actions, &mut other);
        for (p, q) in psi
            .as_flattened_mut()
            .as_flattened_mut()
            .iter_mut()
            .zip(other.as_flattened().as_flattened())
        {
            *p = p.min(*q);
        }
    }

    /// `min(psi_1, psi_2)` and its Jacobian w.r.t. the action: elementwise, the
    /// derivative of whichever twin is smaller (twin 1 on a tie).
    pub fn psi_min_jvp<const R: usize>(
        &self,
        obs: &[f32; S],
        actions: &[[f32; A]; R],
        psi: &mut [[[f32; F]; H]; R],
        dpsi: &mut [[[[f32; F]; H]; A]; R],
    ) {
        let mut psi2 = [[[0.0; F]; H]; R];
        let mut dpsi2 = [[[[0.0; F]; H]; A]; R];
        self.nets[0].forward_jvp(obs, actions, psi, dpsi);
        self.nets[1].forward_jvp(obs, actions, &mut psi2, &mut dpsi2);
        for r in 0..R {
            for j in 0..H {
                for f in 0..F {
                    if psi2[r][j][f] < psi[r][j][f] {
                        psi[r][j][f] = psi2[r][j][f];
                        for k in 0..A {
                            dpsi[r][k][j][f] = dpsi2[r][k][j][f];
                        }
                    }
                }
            }
        }
    }
}

/// Static facts of a loaded model, copied out of the header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModelInfo<const D: usize> {
    /// Robot.
    pub env: EnvId,
    /// Feature set.
    pub features: FeatureSet,
    /// Training task.
    pub train: [f32; D],
    /// Evaluation task far from the goal.
    pub eval_nav: [f32; D],
    /// Evaluation task near the goal.
    pub eval_hov: [f32; D],
    /// Mixture switch distance (m).
    pub switch_distance: f32,
    /// The networks' LayerNorm and activation switches.
    pub arch: Arch,
}

impl<const D: usize> ModelInfo<D> {
    /// The blob's mixture task: `eval_nav` farther than `switch_distance` from
    /// the goal, `eval_hov` at or within it.
    ///
    /// # Errors
    /// Only for presets the loader would have refused (non-finite weights, a
    /// bad switch distance), i.e. a `ModelInfo` edited after loading.
    pub fn mixture(&self) -> Result<Mixture<[f32; D]>, TaskError> {
        Mixture::new(self.env, self.eval_nav, self.eval_hov, self.switch_distance)
    }
}

fn check_dims(
    blob: &Blob<'_>,
    kind: ModelKind,
    s: usize,
    a: usize,
    d: usize,
    heads: usize,
) -> Result<(), BlobError> {
    let h = blob.header();
    if h.kind != kind {
        return Err(BlobError::WrongKind {
            expected: kind,
            found: h.kind,
        });
    }
    for (what, expected, found) in [
        ("obs_dim", s, h.obs_dim as usize),
        ("action_dim", a, h.action_dim as usize),
        ("feature_dim", d, h.feature_dim as usize),
        ("n_heads", heads, h.n_heads as usize),
        ("train task length", d, h.tasks.train.len()),
        ("eval_nav task length", d, h.tasks.eval_nav.len()),
        ("eval_hov task length", d, h.tasks.eval_hov.len()),
    ] {
        if expected != found {
            return Err(BlobError::DimMismatch {
                what,
                expected,
                found,
            });
        }
    }
    let env_ok = Shape::of(h.env, h.features)
        .is_some_and(|sh| (sh.obs_dim(), sh.action_dim(), sh.feature_dim()) == (s, a, d));
    if !env_ok {
        return Err(BlobError::BadEnv {
            env: h.env,
            features: h.features,
        });
    }
    Ok(())
}

fn info<const D: usize>(blob: &Blob<'_>) -> ModelInfo<D> {
    let h = blob.header();
    let arr =
        |v: &[f32]| -> [f32; D] { core::array::from_fn(|i| v.get(i).copied().unwrap_or(0.0)) };
    ModelInfo {
        env: h.env,
        features: h.features,
        train: arr(&h.tasks.train),
        eval_nav: arr(&h.tasks.eval_nav),
        eval_hov: arr(&h.tasks.eval_hov),
        switch_distance: h.tasks.switch_distance,
        arch: h.arch,
    }
}

/// The blob's policy and twins, viewed for these sizes: the table is checked
/// against the architecture the header names, then cut per network.
#[allow(clippy::type_complexity)]
fn view_networks<'a, const S: usize, const A: usize, const H: usize, const F: usize>(
    blob: &Blob<'a>,
    kind: ModelKind,
    d: usize,
    twins: [&'static str; 2],
) -> Result<(GaussianPolicy<'a, S, A, H>, TwinSf<'a, S, A, H, F>), BlobError> {
    let arch = blob.header().arch;
    let parts = blob.expect_tensors(&model_table(kind, S, A, d, arch))?;
    let (policy, sf) = networks(kind, S, A, d, arch);
    let p = policy.tensors().len();
    let n = sf.suffixes().len();
    let twin =
        |k: usize| SfNet::from_parts(parts.get(p + k * n..).unwrap_or(&[]), arch.sf, twins[k]);
    Ok((
        GaussianPolicy::from_parts(&parts, arch.policy)?,
        TwinSf {
            nets: [twin(0)?, twin(1)?],
        },
    ))
}

/// A composition agent: `D` primitives and their twin successor features, `D`
/// features. Borrows the blob's bytes.
#[derive(Clone, Copy, Debug)]
pub struct CompositionModel<'a, const S: usize, const A: usize, const D: usize> {
    /// Primitives.
    pub policy: GaussianPolicy<'a, S, A, D>,
    /// Successor features.
    pub sf: TwinSf<'a, S, A, D, D>,
    /// Env, feature set, task presets.
    pub info: ModelInfo<D>,
}

impl<'a, const S: usize, const A: usize, const D: usize> CompositionModel<'a, S, A, D> {
    /// Parses, validates and views a composition blob for these sizes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        Self::from_blob(&Blob::parse(bytes)?)
    }

    /// Views an already parsed blob.
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError> {
        check_dims(blob, ModelKind::Composition, S, A, D, D)?;
        let (policy, sf) = view_networks(blob, ModelKind::Composition, D, ["sf1", "sf2"])?;
        Ok(Self {
            policy,
            sf,
            info: info(blob),
        })
    }
}

/// The SAC baseline: a single-head policy and twin Q networks.
#[derive(Clone, Copy, Debug)]
pub struct SacModel<'a, const S: usize, const A: usize, const D: usize> {
    /// Policy (one head).
    pub policy: GaussianPolicy<'a, S, A, 1>,
    /// Twin critics (`psi` with one head of one feature is `Q`).
    pub critics: TwinSf<'a, S, A, 1, 1>,
    /// Env, feature set, task presets (the task it was trained on).
    pub info: ModelInfo<D>,
}

impl<'a, const S: usize, const A: usize, const D: usize> SacModel<'a, S, A, D> {
    /// Parses, validates and views a SAC blob for these sizes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        Self::from_blob(&Blob::parse(bytes)?)
    }

    /// Views an already parsed blob.
    pub fn from_blob(blob: &Blob<'a>) -> Result<Self, BlobError> {
        check_dims(blob, ModelKind::Sac, S, A, D, 1)?;
        let (policy, critics) = view_networks(blob, ModelKind::Sac, D, ["critic1", "critic2"])?;
        Ok(Self {
            policy,
            critics,
            info: info(blob),
        })
    }

    /// Deterministic action: the policy mean.
    pub fn act(&self, obs: &[f32; S]) -> [f32; A] {
        self.policy.forward(obs).mean[0]
    }

    /// `min(Q_1, Q_2)(obs, a)`.
    pub fn q(&self, obs: &[f32; S], action: &[f32; A]) -> f32 {
        let mut q = [[[0.0; 1]; 1]; 1];
        self.critics.psi_min(obs, &[*action], &mut q);
        q[0][0][0]
    }
}

/// Pointmass2D with the regular feature set (S = 7, A = 2, d = n = 6).
pub type Pointmass2dRegular<'a> = CompositionModel<'a, 7, 2, 6>;
/// Pointmass2D with the simple feature set (S = 7, A = 2, d = n = 2).
pub type Pointmass2dSimple<'a> = CompositionModel<'a, 7, 2, 2>;
/// Pointmass2D with the augmented feature set (S = 7, A = 2, d = n = 7).
pub type Pointmass2dAugment<'a> = CompositionModel<'a, 7, 2, 7>;
/// Pointer2D with the regular feature set (S = 10, A = 2, d = n = 5).
pub type Pointer2dRegular<'a> = CompositionModel<'a, 10, 2, 5>;
/// Pointmass3D with the regular feature set (S = 10, A = 3, d = n = 8).
pub type Pointmass3dRegular<'a> = CompositionModel<'a, 10, 3, 8>;
