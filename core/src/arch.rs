//! The networks' architecture, described once: layers, widths, tensor names
//! and shapes. The core's inference ([`crate::nets`]), the blob reader and
//! writer, and the trainer's candle modules, learner and kernels all read this
//! description, so a change here is a change everywhere.
//!
//! By default it is the reference architecture, so that weights interchange
//! with the published PyTorch code ([`Arch::REFERENCE`]):
//!
//! - primitives (policy): `Linear(S, 64) -> SiLU -> Linear(64, 64) -> SiLU ->
//!   Linear(64, 2 H A) -> tanh`, the output split into means `[H][A]` and
//!   log-stds `[H][A]` (log-stds clamped to `[-5, 2]`);
//! - successor features (and SAC's Q): `Linear(S + A, 128) -> LayerNorm -> ReLU
//!   -> Linear(128, 128) -> LayerNorm -> ReLU -> Linear(128, H F)`, as the
//!   reference's `nn.Sequential` (whose indices name the tensors).
//!
//! The reference's ablation switches are here too, per network ([`NetOptions`]):
//! a LayerNorm in each hidden layer or none, and the hidden activation
//! ([`Activation`]). The tensor names follow the reference's modules for each
//! choice (`policy.ln1.*`; `0, 2, 4` for an SF `nn.Sequential` without norms).
//!
//! Shapes are PyTorch's `[out, in]` for weights and `[n, 1]` for vectors.
//!
//! ```
//! use sfcomp_core::arch::{Arch, Activation, ModelKind, NetOptions, PolicyArch, model_table};
//! let p = PolicyArch { obs: 7, action: 2, heads: 6, opts: NetOptions::POLICY_REFERENCE };
//! assert_eq!(p.output(), 24);
//! let t = model_table(ModelKind::Composition, 7, 2, 6, Arch::REFERENCE);
//! assert_eq!(t[0], ("policy.fc1.weight", [64, 7]));
//! assert_eq!(t[25], ("sf2.SF.6.bias", [36, 1]));
//! // Without LayerNorm the SF nets are the reference's `Linear, ReLU, Linear, ...`.
//! let plain = Arch { sf: NetOptions { layer_norm: false, activation: Activation::Selu }, ..Arch::REFERENCE };
//! let t = model_table(ModelKind::Composition, 7, 2, 6, plain);
//! assert_eq!(t.len(), 18);
//! assert_eq!(t[8], ("sf1.SF.2.weight", [128, 128]));
//! ```

use heapless::Vec;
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
///
/// The blob stores it by its position in this list (postcard's variant index),
/// so variants are only ever appended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Activation {
    /// `x * sigmoid(x)`.
    Silu,
    /// `max(x, 0)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
    /// `lambda (x if x > 0 else alpha (e^x - 1))`, PyTorch's `nn.SELU`
    /// ([`SELU_LAMBDA`], [`SELU_ALPHA`]).
    Selu,
}

/// SELU's scale (PyTorch's constant).
pub const SELU_LAMBDA: f32 = 1.050_701;
/// SELU's negative-side `alpha` (PyTorch's constant).
pub const SELU_ALPHA: f32 = 1.673_263_2;

impl Activation {
    /// Every activation, in blob order.
    pub const ALL: [Activation; 4] = [
        Activation::Silu,
        Activation::Relu,
        Activation::Tanh,
        Activation::Selu,
    ];

    /// The activation of a lower-case name (`None` for any other).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|a| a.name() == name)
    }

    /// Lower-case name (`silu`, `relu`, `tanh`, `selu`), as in configs.
    pub const fn name(self) -> &'static str {
        match self {
            Activation::Silu => "silu",
            Activation::Relu => "relu",
            Activation::Tanh => "tanh",
            Activation::Selu => "selu",
        }
    }
}

/// The switches of one network's hidden layers: each hidden layer is
/// `Linear -> [LayerNorm] -> activation`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetOptions {
    /// A LayerNorm between each hidden Linear and its activation.
    pub layer_norm: bool,
    /// The hidden layers' activation.
    pub activation: Activation,
}

impl NetOptions {
    /// The reference's primitives: no LayerNorm, SiLU.
    pub const POLICY_REFERENCE: NetOptions = NetOptions {
        layer_norm: false,
        activation: Activation::Silu,
    };
    /// The reference's SF and Q networks: LayerNorm, ReLU.
    pub const SF_REFERENCE: NetOptions = NetOptions {
        layer_norm: true,
        activation: Activation::Relu,
    };

    /// Every choice for one network: with LayerNorm, then without, each with
    /// every activation.
    pub const ALL: [NetOptions; 8] = {
        let mut out = [Self::SF_REFERENCE; 8];
        let mut i = 0;
        while i < 8 {
            out[i] = NetOptions {
                layer_norm: i < 4,
                activation: Activation::ALL[i % 4],
            };
            i += 1;
        }
        out
    };
}

/// The architecture switches of a model: one [`NetOptions`] for the policy
/// and one for the twin SF (or Q) networks. A blob without them (format
/// versions 1 and 2) has [`Arch::REFERENCE`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Arch {
    /// The primitives (or SAC's policy).
    pub policy: NetOptions,
    /// The successor features (or SAC's critics).
    pub sf: NetOptions,
}

impl Arch {
    /// The published code's networks.
    pub const REFERENCE: Arch = Arch {
        policy: NetOptions::POLICY_REFERENCE,
        sf: NetOptions::SF_REFERENCE,
    };
}

impl core::fmt::Display for NetOptions {
    /// `LayerNorm + relu`, or the activation alone.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.layer_norm {
            write!(f, "LayerNorm + {}", self.activation.name())
        } else {
            f.write_str(self.activation.name())
        }
    }
}

impl core::fmt::Display for Arch {
    /// `policy silu, SF LayerNorm + relu`.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "policy {}, SF {}", self.policy, self.sf)
    }
}

impl Default for Arch {
    fn default() -> Self {
        Self::REFERENCE
    }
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

/// Tensor names of the policy after the `policy.` prefix, in blob order
/// (the reference's `state_dict` order: the Linear layers, then the LayerNorms
/// when there are any).
pub const POLICY_SUFFIXES: [&str; 10] = [
    "fc1.weight",
    "fc1.bias",
    "fc2.weight",
    "fc2.bias",
    "fc3.weight",
    "fc3.bias",
    "ln1.weight",
    "ln1.bias",
    "ln2.weight",
    "ln2.bias",
];

/// Tensor names of an SF / Q network with LayerNorm, after its prefix (the
/// reference's `nn.Sequential` indices: 0 Linear, 1 LayerNorm, 3 Linear, 4
/// LayerNorm, 6 Linear).
pub const SEQUENTIAL_SUFFIXES: [&str; 10] = [
    "0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "3.bias", "4.weight", "4.bias",
    "6.weight", "6.bias",
];

/// Tensor names of an SF / Q network without LayerNorm (`nn.Sequential`
/// indices 0 Linear, 2 Linear, 4 Linear).
pub const PLAIN_SUFFIXES: [&str; 6] = [
    "0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias",
];

macro_rules! prefixed {
    ($p:literal: $($s:literal),*) => { [$(concat!($p, $s)),*] };
}

/// Full names of the policy tensors, in blob order ([`POLICY_SUFFIXES`]; the
/// last four only with LayerNorm).
pub const POLICY_TENSORS: [&str; 10] = prefixed!("policy.": "fc1.weight", "fc1.bias",
    "fc2.weight", "fc2.bias", "fc3.weight", "fc3.bias", "ln1.weight", "ln1.bias",
    "ln2.weight", "ln2.bias");

macro_rules! sequential {
    ($p:literal) => {
        prefixed!($p: "0.weight", "0.bias", "1.weight", "1.bias", "3.weight", "3.bias",
            "4.weight", "4.bias", "6.weight", "6.bias")
    };
}

macro_rules! plain {
    ($p:literal) => {
        prefixed!($p: "0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias")
    };
}

/// Full names of the composition model's twin SF tensors with LayerNorm, in blob order.
pub const SF_TENSORS: [[&str; 10]; 2] = [sequential!("sf1.SF."), sequential!("sf2.SF.")];

/// Full names of the SAC critics' tensors with LayerNorm, in blob order.
pub const CRITIC_TENSORS: [[&str; 10]; 2] = [sequential!("critic1.Q."), sequential!("critic2.Q.")];

/// The twin SF tensors without LayerNorm.
pub const SF_PLAIN_TENSORS: [[&str; 6]; 2] = [plain!("sf1.SF."), plain!("sf2.SF.")];

/// The SAC critics' tensors without LayerNorm.
pub const CRITIC_PLAIN_TENSORS: [[&str; 6]; 2] = [plain!("critic1.Q."), plain!("critic2.Q.")];

/// Most layers of one network.
pub const MAX_LAYERS: usize = 8;

/// A network's layers, input to output.
pub type Layers = Vec<Layer, MAX_LAYERS>;

/// `Linear(inputs, outputs)`, then, for a hidden layer, the options' LayerNorm
/// and activation.
fn push_layer(l: &mut Layers, inputs: usize, outputs: usize, hidden: Option<NetOptions>) {
    // Capacity: at most 3 Linear, 2 LayerNorm and 3 activations.
    let _ = l.push(Layer::Linear { inputs, outputs });
    if let Some(o) = hidden {
        if o.layer_norm {
            let _ = l.push(Layer::LayerNorm { width: outputs });
        }
        let _ = l.push(Layer::Act(o.activation));
    }
}

/// The primitives' network for `obs` inputs, `action` components and `heads` heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PolicyArch {
    /// Observation size S.
    pub obs: usize,
    /// Action size A.
    pub action: usize,
    /// Heads H (primitives; 1 for SAC).
    pub heads: usize,
    /// LayerNorm and activation of the hidden layers.
    pub opts: NetOptions,
}

impl PolicyArch {
    /// Width of the output layer: means then log-stds, `2 H A`.
    pub const fn output(&self) -> usize {
        2 * self.heads * self.action
    }

    /// The layers, input to output: two hidden layers of [`POLICY_HIDDEN`],
    /// then `Linear(64, 2 H A) -> tanh`.
    pub fn layers(&self) -> Layers {
        let h = POLICY_HIDDEN;
        let mut l = Layers::new();
        push_layer(&mut l, self.obs, h, Some(self.opts));
        push_layer(&mut l, h, h, Some(self.opts));
        push_layer(&mut l, h, self.output(), None);
        let _ = l.push(Layer::Act(Activation::Tanh));
        l
    }

    /// Tensor names after `policy.`, in blob order.
    pub fn suffixes(&self) -> &'static [&'static str] {
        &POLICY_SUFFIXES[..self.tensor_count()]
    }

    /// Full tensor names, in blob order.
    pub fn tensors(&self) -> &'static [&'static str] {
        &POLICY_TENSORS[..self.tensor_count()]
    }

    fn tensor_count(&self) -> usize {
        if self.opts.layer_norm {
            10
        } else {
            6
        }
    }

    /// PyTorch shapes of [`suffixes`](Self::suffixes), in order.
    pub fn shapes(&self) -> Vec<[u32; 2], 10> {
        let (s, h, o) = (self.obs as u32, POLICY_HIDDEN as u32, self.output() as u32);
        let all = [
            [h, s],
            [h, 1],
            [h, h],
            [h, 1],
            [o, h],
            [o, 1],
            [h, 1],
            [h, 1],
            [h, 1],
            [h, 1],
        ];
        all[..self.tensor_count()].iter().copied().collect()
    }
}

/// One successor-feature (or Q) network: `inputs = S + A`, `outputs = H F`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SfArch {
    /// Input width `S + A` (observation, then action).
    pub inputs: usize,
    /// Output width `H F` (heads times features; 1 for a Q network).
    pub outputs: usize,
    /// LayerNorm and activation of the hidden layers.
    pub opts: NetOptions,
}

impl SfArch {
    /// The layers, input to output (the reference's `nn.Sequential` without
    /// its dropout slots, which are identities at inference): two hidden
    /// layers of [`SF_HIDDEN`], then a Linear with no activation (SFs are
    /// unbounded).
    pub fn layers(&self) -> Layers {
        let h = SF_HIDDEN;
        let mut l = Layers::new();
        push_layer(&mut l, self.inputs, h, Some(self.opts));
        push_layer(&mut l, h, h, Some(self.opts));
        push_layer(&mut l, h, self.outputs, None);
        l
    }

    /// Tensor names after the network's prefix, in blob order.
    pub fn suffixes(&self) -> &'static [&'static str] {
        if self.opts.layer_norm {
            &SEQUENTIAL_SUFFIXES
        } else {
            &PLAIN_SUFFIXES
        }
    }

    /// PyTorch shapes of [`suffixes`](Self::suffixes), in order.
    pub fn shapes(&self) -> Vec<[u32; 2], 10> {
        let (i, h, o) = (self.inputs as u32, SF_HIDDEN as u32, self.outputs as u32);
        if self.opts.layer_norm {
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
            .into_iter()
            .collect()
        } else {
            [[h, i], [h, 1], [h, h], [h, 1], [o, h], [o, 1]]
                .into_iter()
                .collect()
        }
    }
}

/// Most tensors of a model: the policy's 10, then 10 per twin.
pub const MAX_MODEL_TENSORS: usize = 30;

/// The tensor table of a model: names and PyTorch shapes, in blob order.
pub type Table = Vec<(&'static str, [u32; 2]), MAX_MODEL_TENSORS>;

/// The networks of a `kind` model of these sizes and switches: the policy and the twins.
pub const fn networks(
    kind: ModelKind,
    s: usize,
    a: usize,
    d: usize,
    arch: Arch,
) -> (PolicyArch, SfArch) {
    let (heads, outputs) = match kind {
        ModelKind::Composition => (d, d * d),
        ModelKind::Sac => (1, 1),
    };
    (
        PolicyArch {
            obs: s,
            action: a,
            heads,
            opts: arch.policy,
        },
        SfArch {
            inputs: s + a,
            outputs,
            opts: arch.sf,
        },
    )
}

/// The full tensor names of twin `t` of a `kind` model's SF (or Q) networks.
pub fn twin_tensors(kind: ModelKind, sf: &SfArch, t: usize) -> &'static [&'static str] {
    let t = t.min(1);
    match (kind, sf.opts.layer_norm) {
        (ModelKind::Composition, true) => &SF_TENSORS[t],
        (ModelKind::Composition, false) => &SF_PLAIN_TENSORS[t],
        (ModelKind::Sac, true) => &CRITIC_TENSORS[t],
        (ModelKind::Sac, false) => &CRITIC_PLAIN_TENSORS[t],
    }
}

/// The expected tensor table of a `kind` model with observation size `s`,
/// action size `a`, `d` features and the switches `arch`: the policy's
/// tensors, then twin 1's, then twin 2's.
pub fn model_table(kind: ModelKind, s: usize, a: usize, d: usize, arch: Arch) -> Table {
    let (policy, sf) = networks(kind, s, a, d, arch);
    let mut t = Table::new();
    // Capacity: at most 10 + 2 x 10 entries.
    for entry in policy.tensors().iter().copied().zip(policy.shapes()) {
        let _ = t.push(entry);
    }
    for k in 0..2 {
        for entry in twin_tensors(kind, &sf, k).iter().copied().zip(sf.shapes()) {
            let _ = t.push(entry);
        }
    }
    t
}
