//! The networks of the method (reference architecture, so weights interchange).
//!
//! - [`GaussianPolicy`]: `obs -> Linear(S, 64) -> SiLU -> Linear(64, 64) -> SiLU ->
//!   Linear(64, 2 H A) -> tanh`, split into means `[H][A]` and log-stds `[H][A]`
//!   (clamped to `[-5, 2]`). Head `i` is primitive `pi_i`.
//! - [`SfNet`]: `concat(obs, a) -> Linear(S + A, 128) -> LayerNorm -> ReLU ->
//!   Linear(128, 128) -> LayerNorm -> ReLU -> Linear(128, H F)`, viewed `[H][F]`:
//!   `psi^{pi_j}(s, a)` for every head `j`. With `H = F = 1` it is SAC's Q net.
//! - [`TwinSf`]: two independent [`SfNet`]s; the SF used for decisions is their
//!   elementwise minimum (`psi = min(psi_1, psi_2)`).
//! - [`CompositionModel`] / [`SacModel`]: the above, loaded from a [`Blob`].
//!
//! Sizes are const generics: `S` observation, `A` action, `D` features (= heads).
//! Evaluation is batched over candidate actions so the weights are read once per
//! batch; [`SfNet::forward_jvp`] also propagates one tangent per action component
//! (forward-mode JVP), giving `d psi / d a` analytically.

use crate::arch::{model_table, ModelKind, POLICY_TENSORS, SEQUENTIAL_SUFFIXES};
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
    /// Output layer, `2 H A` outputs: the means `[H][A]`, then the log-stds `[H][A]`
    /// (one product for both, so one pass over the hidden activations).
    fc3: Matrix<'a, POLICY_HIDDEN>,
    /// The means' columns of `fc3` alone, for callers that need no log-std.
    fc3_mean: Matrix<'a, POLICY_HIDDEN>,
    fc3_bias: &'a [u8],
}

/// Tensor bytes of one network, in table order, before they are viewed as layers.
type Parts<'a, const N: usize> = [&'a [u8]; N];

fn bad(tensor: &'static str) -> BlobError {
    // Lengths were validated against the table, so a view failing here means
    // the table and this architecture disagree: a bug, reported, not a panic.
    BlobError::Layout { tensor }
}

impl<'a, const S: usize, const A: usize, const H: usize> GaussianPolicy<'a, S, A, H> {
    /// Views the six tensors `fc1.weight, fc1.bias, fc2.weight, fc2.bias, fc3.weight,
    /// fc3.bias` (stored layout, see the blob docs).
    pub fn from_parts(p: Parts<'a, 6>) -> Result<Self, BlobError> {
        let ha = H * A;
        let fc1 = Matrix::new(p[0], POLICY_HIDDEN)
            .zip(Vector::new(p[1]))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad("policy.fc1"))?;
        let fc2 = Matrix::new(p[2], POLICY_HIDDEN)
            .zip(Vector::new(p[3]))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad("policy.fc2"))?;
        let fc3 = Matrix::new(p[4], 2 * ha).ok_or(bad("policy.fc3"))?;
        let fc3_mean = Matrix::window(p[4], 2 * ha, 0, 0, ha).ok_or(bad("policy.fc3"))?;
        let fc3_bias = p[5];
        if fc3_bias.len() != 4 * 2 * ha {
            return Err(bad("policy.fc3"));
        }
        Ok(Self {
            fc1,
            fc2,
            fc3,
            fc3_mean,
            fc3_bias,
        })
    }

    /// The last hidden layer at `obs`.
    #[inline(always)]
    fn hidden(&self, obs: &[f32; S]) -> [f32; POLICY_HIDDEN] {
        let mut h1 = self.fc1.forward(obs);
        Activation::Silu.forward(&mut h1);
        let mut h2 = self.fc2.forward(&h1);
        Activation::Silu.forward(&mut h2);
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

/// One successor-feature network: `psi(s, a)` for `H` heads of `F` features.
#[derive(Clone, Copy, Debug)]
pub struct SfNet<'a, const S: usize, const A: usize, const H: usize, const F: usize> {
    /// Observation columns of the input layer.
    in_obs: Matrix<'a, S>,
    /// Action columns of the input layer: the JVP seeds `d h / d a_k`.
    in_act: Matrix<'a, A>,
    in_bias: Vector<'a, SF_HIDDEN>,
    ln1: LayerNorm<'a, SF_HIDDEN>,
    fc2: Linear<'a, SF_HIDDEN, SF_HIDDEN>,
    ln2: LayerNorm<'a, SF_HIDDEN>,
    out: HeadLinear<'a, SF_HIDDEN, H, F>,
}

/// Hidden activations of a batch of `R` candidates.
type Hidden<const R: usize> = [[f32; SF_HIDDEN]; R];

impl<'a, const S: usize, const A: usize, const H: usize, const F: usize> SfNet<'a, S, A, H, F> {
    /// Views the ten tensors `0.weight, 0.bias, 1.weight, 1.bias, 3.weight, 3.bias,
    /// 4.weight, 4.bias, 6.weight, 6.bias` (reference `nn.Sequential` indices).
    pub fn from_parts(p: Parts<'a, 10>, name: &'static str) -> Result<Self, BlobError> {
        let in_obs = Matrix::window(p[0], SF_HIDDEN, 0, 0, SF_HIDDEN).ok_or(bad(name))?;
        let in_act = Matrix::window(p[0], SF_HIDDEN, S, 0, SF_HIDDEN).ok_or(bad(name))?;
        let in_bias = Vector::new(p[1]).ok_or(bad(name))?;
        let ln = |w, b| {
            Vector::new(w)
                .zip(Vector::new(b))
                .map(|(w, b)| LayerNorm::new(w, b))
        };
        let ln1 = ln(p[2], p[3]).ok_or(bad(name))?;
        let fc2 = Matrix::new(p[4], SF_HIDDEN)
            .zip(Vector::new(p[5]))
            .and_then(|(w, b)| Linear::new(w, b))
            .ok_or(bad(name))?;
        let ln2 = ln(p[6], p[7]).ok_or(bad(name))?;
        let out = Matrix::new(p[8], H * F)
            .and_then(|w| HeadLinear::new(w, p[9]))
            .ok_or(bad(name))?;
        Ok(Self {
            in_obs,
            in_act,
            in_bias,
            ln1,
            fc2,
            ln2,
            out,
        })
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
        self.ln1.forward_relu_rows(&mut h);
        let mut h2 = [self.fc2.bias.to_array(); R];
        self.fc2.weight.matmul_acc(&h, h2.as_flattened_mut());
        self.ln2.forward_relu_rows(&mut h2);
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
        self.ln1.forward_relu_jvp_rows(&mut h, &mut t);
        let mut h2 = [[0.0; SF_HIDDEN]; R];
        let mut t2 = [[[0.0; SF_HIDDEN]; A]; R];
        self.fc2.forward_batch(&h, &mut h2);
        self.fc2.jvp_batch(t.as_flattened(), t2.as_flattened_mut());
        self.ln2.forward_relu_jvp_rows(&mut h2, &mut t2);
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
    }
}

/// Where each twin's tensors start in a model's table (after the policy's).
const TWIN: [usize; 2] = [
    POLICY_TENSORS.len(),
    POLICY_TENSORS.len() + SEQUENTIAL_SUFFIXES.len(),
];

fn split<'a, const N: usize>(parts: &[&'a [u8]], at: usize) -> Parts<'a, N> {
    core::array::from_fn(|i| parts.get(at + i).copied().unwrap_or(&[]))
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
        let parts = blob.expect_tensors(&model_table(ModelKind::Composition, S, A, D))?;
        Ok(Self {
            policy: GaussianPolicy::from_parts(split(&parts, 0))?,
            sf: TwinSf {
                nets: [
                    SfNet::from_parts(split(&parts, TWIN[0]), "sf1")?,
                    SfNet::from_parts(split(&parts, TWIN[1]), "sf2")?,
                ],
            },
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
        let parts = blob.expect_tensors(&model_table(ModelKind::Sac, S, A, D))?;
        Ok(Self {
            policy: GaussianPolicy::from_parts(split(&parts, 0))?,
            critics: TwinSf {
                nets: [
                    SfNet::from_parts(split(&parts, TWIN[0]), "critic1")?,
                    SfNet::from_parts(split(&parts, TWIN[1]), "critic2")?,
                ],
            },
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
