//! The networks' architecture, described once: layers, widths, tensor names
//! and shapes. The core's inference ([`crate::nets`]), the blob reader and
//! writer, and the trainer's candle modules, learner and kernels all read this
//! description, so a change here is a change everywhere.
//!
//! It is the reference architecture, so that weights interchange with the
//! published PyTorch code:
//!
//! - primitives (policy): `Linear(S, 64) -> SiLU -> Linear(64, 64) -> SiLU ->
//!   Linear(64, 2 H A) -> tanh`, the output split into means `[H][A]` and
//!   log-stds `[H][A]` (log-stds clamped to `[-5, 2]`);
//! - successor features (and SAC's Q): `Linear(S + A, 128) -> LayerNorm -> ReLU
//!   -> Linear(128, 128) -> LayerNorm -> ReLU -> Linear(128, H F)`, as the
//!   reference's `nn.Sequential` (whose indices name the tensors).
//!
//! Shapes are PyTorch's `[out, in]` for weights and `[n, 1]` for vectors.
//!
//! ```
//! use sfcomp_core::arch::{ModelKind, PolicyArch, model_table};
//! let p = PolicyArch { obs: 7, action: 2, heads: 6 };
//! assert_eq!(p.output(), 24);
//! let t = model_table(ModelKind::Composition, 7, 2, 6);
//! assert_eq!(t[0], ("policy.fc1.weight", [64, 7]));
//! assert_eq!(t[25], ("sf2.SF.6.bias", [36, 1]));
//! ```

use serde::{Deserialize, Serialize};

/// Hidden width of the policy.
pub const POLICY_HIDDEN: usize = 64;
/// Hidden width of the SF and Q networks.
pub const SF_HIDDEN: usize = 128;
/// Log-std clamp of the policy (reference: `clamp(-5, 2)`).
pub const LOG_STD_MIN: f32 = -5.0;
/// Upper log-std clamp.
pub const LOG_STD_MAX: f32 = 2.0;
/// Epsilon of the reference's LayerNorm.
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// What a model (and so a blob) holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ModelKind {
    /// Multi-head primitives and twin multi-head successor features.
    Composition,
    /// The SAC baseline: one policy head and twin Q networks.
    Sac,
}

impl ModelKind {
    /// Lower-case name (`composition`, `sac`).
    pub const fn name(self) -> &'static str {
        match self {
            ModelKind::Composition => "composition",
            ModelKind::Sac => "sac",
        }
    }
}

/// An elementwise activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// `x * sigmoid(x)`.
    Silu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
}

/// One layer of a network, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// `y = x W^T + b`, `W` of shape `[outputs, inputs]`.
    Linear {
        /// Input width.
        inputs: usize,
        /// Output width.
        outputs: usize,
    },
    /// LayerNorm over `width` values, with a weight and a bias (eps
    /// [`LAYER_NORM_EPS`]).
    LayerNorm {
        /// Normalised width.
        width: usize,
    },
    /// An activation.
    Act(Activation),
}

/// Tensor names of the policy after the `policy.` prefix, in blob order.
pub const POLICY_SUFFIXES: [&str; 6] = [
    "fc1.weight",
    "fc1.bias",
    "fc2.weight",
    "fc2.bias",
    "fc3.weight",
    "fc3.bias",
];

/// Tensor names of an SF / Q network after its prefix (the reference's
/// `nn.Sequential` indices: 0 Linear, 1 LayerNorm, 3 Linear, 4 LayerNorm, 6 Linear).
pub const SEQUENTIAL_SUFFIXES: [&str; 10] = [
    "0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "3.bias", "4.weight", "4.bias",
    "6.weight", "6.bias",
];

macro_rules! prefixed {
    ($p:literal: $($s:literal),*) => { [$(concat!($p, $s)),*] };
}

/// Full names of the policy tensors, in blob order.
pub const POLICY_TENSORS: [&str; 6] = prefixed!("policy.": "fc1.weight", "fc1.bias",
    "fc2.weight", "fc2.bias", "fc3.weight", "fc3.bias");

macro_rules! sequential {
    ($p:literal) => {
        prefixed!($p: "0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "3.bias",
            "4.weight", "4.bias", "6.weight", "6.bias")
    };
}

/// Full names of the composition model's twin SF tensors, in blob order.
pub const SF_TENSORS: [[&str; 10]; 2] = [sequential!("sf1.SF."), sequential!("sf2.SF.")];

/// Full names of the SAC critics' tensors, in blob order.
pub const CRITIC_TENSORS: [[&str; 10]; 2] = [sequential!("critic1.Q."), sequential!("critic2.Q.")];

/// The primitives' network for `obs` inputs, `action` components and `heads` heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PolicyArch {
    /// Observation size S.
    pub obs: usize,
    /// Action size A.
    pub action: usize,
    /// Heads H (primitives; 1 for SAC).
    pub heads: usize,
}

impl PolicyArch {
    /// Width of the output layer: means then log-stds, `2 H A`.
    pub const fn output(&self) -> usize {
        2 * self.heads * self.action
    }

    /// The layers, input to output.
    pub const fn layers(&self) -> [Layer; 6] {
        let h = POLICY_HIDDEN;
        [
            Layer::Linear {
                inputs: self.obs,
                outputs: h,
            },
            Layer::Act(Activation::Silu),
            Layer::Linear {
                inputs: h,
                outputs: h,
            },
            Layer::Act(Activation::Silu),
            Layer::Linear {
                inputs: h,
                outputs: self.output(),
            },
            Layer::Act(Activation::Tanh),
        ]
    }

    /// PyTorch shapes of [`POLICY_SUFFIXES`], in order.
    pub const fn shapes(&self) -> [[u32; 2]; 6] {
        let (s, h, o) = (self.obs as u32, POLICY_HIDDEN as u32, self.output() as u32);
        [[h, s], [h, 1], [h, h], [h, 1], [o, h], [o, 1]]
    }
}

/// One successor-feature (or Q) network: `inputs = S + A`, `outputs = H F`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SfArch {
    /// Input width `S + A` (observation, then action).
    pub inputs: usize,
    /// Output width `H F` (heads times features; 1 for a Q network).
    pub outputs: usize,
}

impl SfArch {
    /// The layers, input to output (the reference's `nn.Sequential` without
    /// its dropout slots, which are identities at inference).
    pub const fn layers(&self) -> [Layer; 7] {
        let h = SF_HIDDEN;
        [
            Layer::Linear {
                inputs: self.inputs,
                outputs: h,
            },
            Layer::LayerNorm { width: h },
            Layer::Act(Activation::Relu),
            Layer::Linear {
                inputs: h,
                outputs: h,
            },
            Layer::LayerNorm { width: h },
            Layer::Act(Activation::Relu),
            // No activation on the output: SFs are unbounded.
            Layer::Linear {
                inputs: h,
                outputs: self.outputs,
            },
        ]
    }

    /// PyTorch shapes of [`SEQUENTIAL_SUFFIXES`], in order.
    pub const fn shapes(&self) -> [[u32; 2]; 10] {
        let (i, h, o) = (self.inputs as u32, SF_HIDDEN as u32, self.outputs as u32);
        [
            [h, i],
            [h, 1],
            [h, 1],
            [h, 1],
            [h, h],
            [h, 1],
            [h, 1],
            [h, 1],
            [o, h],
            [o, 1],
        ]
    }
}

/// Tensors of a model: the policy's 6, then 10 per twin.
pub const MODEL_TENSORS: usize = 26;

/// The tensor table of a model: names and PyTorch shapes, in blob order.
pub type Table = [(&'static str, [u32; 2]); MODEL_TENSORS];

/// The networks of a `kind` model of these sizes: the policy and the twins.
pub const fn networks(kind: ModelKind, s: usize, a: usize, d: usize) -> (PolicyArch, SfArch) {
    let (heads, outputs) = match kind {
        ModelKind::Composition => (d, d * d),
        ModelKind::Sac => (1, 1),
    };
    (
        PolicyArch {
            obs: s,
            action: a,
            heads,
        },
        SfArch {
            inputs: s + a,
            outputs,
        },
    )
}

/// The expected tensor table of a `kind` model with observation size `s`,
/// action size `a` and `d` features.
pub fn model_table(kind: ModelKind, s: usize, a: usize, d: usize) -> Table {
    let (policy, sf) = networks(kind, s, a, d);
    let twins = match kind {
        ModelKind::Composition => &SF_TENSORS,
        ModelKind::Sac => &CRITIC_TENSORS,
    };
    let mut t = [("", [0u32; 2]); MODEL_TENSORS];
    for (slot, entry) in t
        .iter_mut()
        .zip(POLICY_TENSORS.into_iter().zip(policy.shapes()))
    {
        *slot = entry;
    }
    for (k, names) in twins.iter().enumerate() {
        let at = POLICY_TENSORS.len() + SEQUENTIAL_SUFFIXES.len() * k;
        for (slot, entry) in t[at..]
            .iter_mut()
            .zip(names.iter().copied().zip(sf.shapes()))
        {
            *slot = entry;
        }
    }
    t
}
