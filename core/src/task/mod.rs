//! Tasks: feature maps `phi`, task weights `w`, and the mixture task.
//!
//! A task is a weight vector `w`; its reward for the transition into `s'` is
//!
//! ```text
//! r_w(s') = phi(s') . w
//! ```
//!
//! with `phi` computed from the observation AFTER the step (`spec/method.md`
//! section 1). Features come in groups, and task weights are written per group
//! and expanded per axis ([`Weights::from_groups`]); groups that a feature set
//! lacks are dropped.
//!
//! Pointmass (D = 2 or 3 axes; observation layout in [`crate::env`]), groups
//! [`POINTMASS_GROUPS`] = (p, |p|, v, |v|, success):
//!
//! | group | features | simple | regular | augment |
//! | --- | --- | --- | --- | --- |
//! | p | `-|dp_i|` (D) | yes | yes | yes |
//! | \|p\| | `-‖dp‖` | | | yes |
//! | v | `-|dv_i|` (D) | | yes | yes |
//! | \|v\| | `-|obs[2D]|` = `-|‖goal_vel‖ - ‖vel‖|` | | yes | yes |
//! | success | `1` if `‖dp‖ < 1` else `0` | | yes | yes |
//! | d (2-D / 3-D) | | 2 / 3 | 6 / 8 | 7 / 9 |
//!
//! Pointer, groups [`POINTER_GROUPS`] = (p, v, ang, angvel, success), only the
//! `regular` set (d = 5): `-‖obs[3..5]‖`, `-‖obs[5..7]‖`, `-|obs[0]|`,
//! `-|obs[7]|`, success (`‖obs[3..5]‖ < 1`).
//!
//! The goal offset `dp` that the success feature and the mixture switch look at
//! is obs 0-1 for Pointmass2D, obs 0-2 for Pointmass3D (the same point in 3-D)
//! and obs 3-4 for the pointer ([`goal_distance`]).
//!
//! ```
//! use sfcomp_core::task::{EnvId, FeatureMap, FeatureSet, Preset, Weights};
//!
//! let map = FeatureMap::new(EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
//! let obs = [0.3, -0.4, 1.0, -2.0, 0.5, 0.0, 0.0];
//! let mut phi = [0.0; 6];
//! map.phi(&obs, &mut phi).unwrap();
//! assert_eq!(phi, [-0.3, -0.4, -1.0, -2.0, -0.5, 1.0]);
//! let w = Weights::preset(EnvId::Pointmass2d, FeatureSet::Regular, Preset::EvalNav).unwrap();
//! assert_eq!(w.as_slice(), &[1.0, 1.0, 0.0, 0.0, 0.0, 10.0]);
//! assert!((map.reward(&obs, w.as_slice()).unwrap() - 9.3).abs() < 1e-6);
//! ```
//!
//! The identifiers below are part of the blob format (their postcard encoding is
//! the variant index): append variants, never reorder them.

use crate::math::sqrt;
use serde::{Deserialize, Serialize};

mod error;
mod mixture;
mod names;

pub use error::TaskError;
pub use mixture::{Mixture, Phase};
pub use names::UnknownName;

/// Largest feature dimension of any env/feature set (Pointmass3D augment: 9).
pub const MAX_FEATURES: usize = 9;

/// Which robot a model was trained for.
///
/// Parses from and prints as its [`name`](Self::name), in `FromStr`, `Display`,
/// serde's self-describing formats and (feature `clap`) on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EnvId {
    /// Point mass in the plane (S = 7, A = 2).
    Pointmass2d,
    /// Pointer: thrust along its body axis and a yaw torque (S = 10, A = 2).
    Pointer2d,
    /// Point mass in space (S = 10, A = 3).
    Pointmass3d,
}

/// Which feature map `phi` a model was trained with.
///
/// Parses and prints as its [`name`](Self::name), like [`EnvId`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FeatureSet {
    /// Pointmass: -|dx|, -|dy| (d = 2).
    Simple,
    /// Pointmass d = 6, Pointer d = 5.
    Regular,
    /// Pointmass: regular plus -||dp|| (d = 7).
    Augment,
}

impl EnvId {
    /// Observation size S.
    pub const fn obs_dim(self) -> usize {
        match self {
            EnvId::Pointmass2d => 7,
            EnvId::Pointer2d | EnvId::Pointmass3d => 10,
        }
    }
    /// Action size A.
    pub const fn action_dim(self) -> usize {
        match self {
            EnvId::Pointmass2d | EnvId::Pointer2d => 2,
            EnvId::Pointmass3d => 3,
        }
    }
    /// Lower-case name used on the command line (`pointmass2d`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            EnvId::Pointmass2d => "pointmass2d",
            EnvId::Pointer2d => "pointer2d",
            EnvId::Pointmass3d => "pointmass3d",
        }
    }
}

impl FeatureSet {
    /// Lower-case name used on the command line (`simple`, `regular`, `augment`).
    pub const fn name(self) -> &'static str {
        match self {
            FeatureSet::Simple => "simple",
            FeatureSet::Regular => "regular",
            FeatureSet::Augment => "augment",
        }
    }
}

/// Feature dimension d of a feature set on an env, or `None` where the pair does
/// not exist (the Pointer has only `regular`).
pub const fn feature_dim(env: EnvId, features: FeatureSet) -> Option<usize> {
    match (env, features) {
        (EnvId::Pointmass2d, FeatureSet::Simple) => Some(2),
        (EnvId::Pointmass2d, FeatureSet::Regular) => Some(6),
        (EnvId::Pointmass2d, FeatureSet::Augment) => Some(7),
        (EnvId::Pointer2d, FeatureSet::Regular) => Some(5),
        (EnvId::Pointmass3d, FeatureSet::Simple) => Some(3),
        (EnvId::Pointmass3d, FeatureSet::Regular) => Some(8),
        (EnvId::Pointmass3d, FeatureSet::Augment) => Some(9),
        _ => None,
    }
}

impl EnvId {
    /// Every env, in variant order.
    pub const ALL: [EnvId; 3] = [EnvId::Pointmass2d, EnvId::Pointer2d, EnvId::Pointmass3d];

    /// The env called `name` ([`EnvId::name`]), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// Names of the feature groups that task weights are written in.
    pub const fn groups(self) -> &'static [&'static str; GROUPS] {
        match self {
            EnvId::Pointmass2d | EnvId::Pointmass3d => &POINTMASS_GROUPS,
            EnvId::Pointer2d => &POINTER_GROUPS,
        }
    }
}

impl FeatureSet {
    /// Every feature set, in variant order.
    pub const ALL: [FeatureSet; 3] = [FeatureSet::Simple, FeatureSet::Regular, FeatureSet::Augment];

    /// The feature set called `name` ([`FeatureSet::name`]), if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// Number of feature groups per env.
pub const GROUPS: usize = 5;
/// Pointmass feature groups, in feature order: position error per axis, its
/// norm, velocity error per axis, speed difference, success.
pub const POINTMASS_GROUPS: [&str; GROUPS] = ["p", "|p|", "v", "|v|", "success"];
/// Pointer feature groups, in feature order: distance, velocity-error norm,
/// heading error, yaw-rate error, success.
pub const POINTER_GROUPS: [&str; GROUPS] = ["p", "v", "ang", "angvel", "success"];

/// Radius of the success feature (m): success when `‖dp‖ < SUCCESS_RADIUS`.
pub const SUCCESS_RADIUS: f32 = 1.0;
/// The switch distance (m) of the transfer experiments' mixture task, which
/// the exporter writes into every blob's task presets. The switching itself
/// reads the distance of its [`Mixture`], i.e. of the blob it flies.
pub const EVAL_SWITCH_DISTANCE: f32 = 3.0;

/// Which groups a feature set has and how many features each contributes, or
/// `None` where the env has no such feature set.
const fn group_layout(env: EnvId, features: FeatureSet) -> Option<[usize; GROUPS]> {
    match (env, features) {
        (EnvId::Pointmass2d, FeatureSet::Simple) => Some([2, 0, 0, 0, 0]),
        (EnvId::Pointmass2d, FeatureSet::Regular) => Some([2, 0, 2, 1, 1]),
        (EnvId::Pointmass2d, FeatureSet::Augment) => Some([2, 1, 2, 1, 1]),
        (EnvId::Pointmass3d, FeatureSet::Simple) => Some([3, 0, 0, 0, 0]),
        (EnvId::Pointmass3d, FeatureSet::Regular) => Some([3, 0, 3, 1, 1]),
        (EnvId::Pointmass3d, FeatureSet::Augment) => Some([3, 1, 3, 1, 1]),
        (EnvId::Pointer2d, FeatureSet::Regular) => Some([1, 1, 1, 1, 1]),
        _ => None,
    }
}

/// The observation indices of the goal offset `dp` for an env.
const fn goal_offset_range(env: EnvId) -> core::ops::Range<usize> {
    match env {
        EnvId::Pointmass2d => 0..2,
        EnvId::Pointmass3d => 0..3,
        EnvId::Pointer2d => 3..5,
    }
}

fn check_obs(env: EnvId, obs: &[f32]) -> Result<(), TaskError> {
    if obs.len() == env.obs_dim() {
        Ok(())
    } else {
        Err(TaskError::ObservationLength {
            env,
            expected: env.obs_dim(),
            got: obs.len(),
        })
    }
}

#[inline]
fn norm(xs: &[f32]) -> f32 {
    sqrt(xs.iter().map(|x| x * x).sum())
}

#[inline]
fn success_of(dp: &[f32]) -> f32 {
    // ‖dp‖ < 1 without the square root (the same test for a radius of 1).
    if dp.iter().map(|x| x * x).sum::<f32>() < SUCCESS_RADIUS * SUCCESS_RADIUS {
        1.0
    } else {
        0.0
    }
}

/// `‖dp‖`, the distance to the goal in an observation of `env` (see the module docs).
///
/// # Errors
/// [`TaskError::ObservationLength`] if `obs` is not of the env's size.
pub fn goal_distance(env: EnvId, obs: &[f32]) -> Result<f32, TaskError> {
    check_obs(env, obs)?;
    Ok(obs.get(goal_offset_range(env)).map_or(f32::NAN, norm))
}

/// The success feature of an observation: 1 when `‖dp‖ < 1` m, else 0.
///
/// # Errors
/// [`TaskError::ObservationLength`] if `obs` is not of the env's size.
pub fn success(env: EnvId, obs: &[f32]) -> Result<f32, TaskError> {
    check_obs(env, obs)?;
    Ok(obs.get(goal_offset_range(env)).map_or(0.0, success_of))
}

/// `phi . w`.
///
/// # Errors
/// [`TaskError::WeightLength`] if the lengths differ.
#[inline]
pub fn dot(phi: &[f32], w: &[f32]) -> Result<f32, TaskError> {
    if phi.len() != w.len() {
        return Err(TaskError::WeightLength {
            expected: phi.len(),
            got: w.len(),
        });
    }
    Ok(phi.iter().zip(w).map(|(a, b)| a * b).sum())
}

/// One env's feature map `phi` for one feature set, checked to exist.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FeatureMap {
    env: EnvId,
    set: FeatureSet,
    layout: [usize; GROUPS],
    dim: usize,
}

impl FeatureMap {
    /// The feature map of `set` on `env`.
    ///
    /// # Errors
    /// [`TaskError::NoSuchFeatureSet`] where the pair does not exist.
    pub const fn new(env: EnvId, set: FeatureSet) -> Result<Self, TaskError> {
        match group_layout(env, set) {
            Some(layout) => {
                let mut dim = 0;
                let mut g = 0;
                while g < GROUPS {
                    dim += layout[g];
                    g += 1;
                }
                Ok(Self {
                    env,
                    set,
                    layout,
                    dim,
                })
            }
            None => Err(TaskError::NoSuchFeatureSet { env, features: set }),
        }
    }

    /// The env.
    pub const fn env(&self) -> EnvId {
        self.env
    }

    /// The feature set.
    pub const fn set(&self) -> FeatureSet {
        self.set
    }

    /// Feature dimension d.
    pub const fn dim(&self) -> usize {
        self.dim
    }

    /// How many features each group contributes (0 for a group the set lacks).
    pub const fn layout(&self) -> [usize; GROUPS] {
        self.layout
    }

    /// `phi(obs)` into `out` (length d). `obs` is the observation after the step.
    ///
    /// # Errors
    /// [`TaskError::ObservationLength`] / [`TaskError::FeatureLength`] on wrong lengths.
    #[inline]
    pub fn phi(&self, obs: &[f32], out: &mut [f32]) -> Result<(), TaskError> {
        check_obs(self.env, obs)?;
        if out.len() != self.dim {
            return Err(TaskError::FeatureLength {
                expected: self.dim,
                got: out.len(),
            });
        }
        // Groups in order; each writes its features where the set has it.
        let has = self.layout.map(|n| n > 0);
        let mut slots = out.iter_mut();
        let mut put = |group: usize, x: f32| {
            if has[group] {
                if let Some(slot) = slots.next() {
                    *slot = x;
                }
            }
        };
        match self.env {
            EnvId::Pointmass2d | EnvId::Pointmass3d => {
                // obs = [dp (D), dv (D), ‖goal_vel‖ - ‖vel‖, vel (D)]
                let d = goal_offset_range(self.env).len();
                let (dp, rest) = obs.split_at(d);
                let (dv, rest) = rest.split_at(d);
                dp.iter().for_each(|x| put(0, -x.abs()));
                if has[1] {
                    put(1, -norm(dp));
                }
                dv.iter().for_each(|x| put(2, -x.abs()));
                put(3, -rest.first().map_or(0.0, |x| x.abs()));
                put(4, success_of(dp));
            }
            EnvId::Pointer2d => {
                let dp = obs.get(goal_offset_range(self.env)).unwrap_or(&[]);
                let at = |i: usize| obs.get(i).map_or(0.0, |x| x.abs());
                put(0, -norm(dp));
                put(1, -norm(obs.get(5..7).unwrap_or(&[])));
                put(2, -at(0));
                put(3, -at(7));
                put(4, success_of(dp));
            }
        }
        Ok(())
    }

    /// `phi(obs)` as an array of the feature dimension `D`.
    ///
    /// # Errors
    /// As [`FeatureMap::phi`]; [`TaskError::FeatureLength`] if `D != d`.
    pub fn phi_array<const D: usize>(&self, obs: &[f32]) -> Result<[f32; D], TaskError> {
        let mut out = [0.0; D];
        self.phi(obs, &mut out)?;
        Ok(out)
    }

    /// The reward `phi(obs) . w` of the step into `obs`.
    ///
    /// # Errors
    /// As [`FeatureMap::phi`]; [`TaskError::WeightLength`] if `w` is not of length d.
    pub fn reward(&self, obs: &[f32], w: &[f32]) -> Result<f32, TaskError> {
        let mut phi = [0.0; MAX_FEATURES];
        let phi = phi.get_mut(..self.dim).unwrap_or(&mut []);
        self.phi(obs, phi)?;
        dot(phi, w)
    }
}

/// A task weight vector `w` of up to [`MAX_FEATURES`] entries.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    values: [f32; MAX_FEATURES],
    len: usize,
}

impl AsRef<[f32]> for Weights {
    fn as_ref(&self) -> &[f32] {
        self.as_slice()
    }
}

impl Weights {
    /// Weights from explicit values.
    ///
    /// # Errors
    /// [`TaskError::TooManyFeatures`] for more than [`MAX_FEATURES`] values.
    pub fn from_slice(w: &[f32]) -> Result<Self, TaskError> {
        let mut values = [0.0; MAX_FEATURES];
        values
            .get_mut(..w.len())
            .ok_or(TaskError::TooManyFeatures { got: w.len() })?
            .copy_from_slice(w);
        Ok(Self {
            values,
            len: w.len(),
        })
    }

    /// Expand per-group weights (in the order of [`EnvId::groups`]) to the
    /// features of `set` on `env`: a per-axis group repeats its weight on every
    /// axis, groups the set lacks are dropped.
    ///
    /// ```
    /// use sfcomp_core::task::{EnvId, FeatureSet, Weights};
    /// // p, |p|, v, |v|, success
    /// let w = Weights::from_groups(EnvId::Pointmass2d, FeatureSet::Augment, [1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    /// assert_eq!(w.as_slice(), &[1.0, 1.0, 2.0, 3.0, 3.0, 4.0, 5.0]);
    /// ```
    ///
    /// # Errors
    /// [`TaskError::NoSuchFeatureSet`] where the pair does not exist.
    pub fn from_groups(
        env: EnvId,
        set: FeatureSet,
        groups: [f32; GROUPS],
    ) -> Result<Self, TaskError> {
        let map = FeatureMap::new(env, set)?;
        let mut values = [0.0; MAX_FEATURES];
        let mut dst = values.iter_mut();
        for (&size, &w) in map.layout().iter().zip(&groups) {
            for _ in 0..size {
                if let Some(v) = dst.next() {
                    *v = w;
                }
            }
        }
        Ok(Self {
            values,
            len: map.dim(),
        })
    }

    /// The weights of a preset task (see [`Preset`]).
    ///
    /// # Errors
    /// [`TaskError::NoSuchFeatureSet`] where the pair does not exist.
    pub fn preset(env: EnvId, set: FeatureSet, preset: Preset) -> Result<Self, TaskError> {
        Self::from_groups(env, set, preset.groups(env))
    }

    /// The values.
    #[inline]
    pub fn as_slice(&self) -> &[f32] {
        self.values.get(..self.len).unwrap_or(&[])
    }

    /// Number of values (the feature dimension d).
    #[inline]
    pub const fn len(&self) -> usize {
        self.len
    }

    /// True for an empty weight vector.
    #[inline]
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The values as an array of length `D`.
    ///
    /// # Errors
    /// [`TaskError::WeightLength`] if `D != d`.
    pub fn to_array<const D: usize>(&self) -> Result<[f32; D], TaskError> {
        let mut out = [0.0; D];
        if D != self.len {
            return Err(TaskError::WeightLength {
                expected: D,
                got: self.len,
            });
        }
        out.copy_from_slice(self.as_slice());
        Ok(out)
    }

    /// `phi . w`.
    ///
    /// # Errors
    /// [`TaskError::FeatureLength`] if `phi` is not of length d.
    #[inline]
    pub fn reward(&self, phi: &[f32]) -> Result<f32, TaskError> {
        dot(self.as_slice(), phi).map_err(|_| TaskError::FeatureLength {
            expected: self.len,
            got: phi.len(),
        })
    }
}

/// The task weight presets of the experiments (`spec/method.md` section 2),
/// per group ([`EnvId::groups`]):
///
/// | preset | Pointmass (p, \|p\|, v, \|v\|, success) | Pointer (p, v, ang, angvel, success) |
/// | --- | --- | --- |
/// | `Train` (velocity task) | 0, 0, 1, 0, 0 | 0, 1, 0.5, 0, 0 |
/// | `EvalNav` | 1, 0, 0, 0, 10 | 1, 0, 0, 0, 10 |
/// | `EvalHov` | 0, 0, 0, 1, 10 | 0, 1, 0, 0, 10 |
/// | `Single` (train and eval) | 1, 0, 0, 0, 1 | 1, 0, 0, 0, 1 |
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Preset {
    /// Training task of the transfer experiments.
    Train,
    /// Evaluation task far from the goal (navigate).
    EvalNav,
    /// Evaluation task near the goal (hover).
    EvalHov,
    /// The single-task experiments' task, for training and evaluation.
    Single,
}

impl Preset {
    /// Every preset.
    pub const ALL: [Preset; 4] = [
        Preset::Train,
        Preset::EvalNav,
        Preset::EvalHov,
        Preset::Single,
    ];

    /// Lower-case name (`train`, `eval-nav`, `eval-hov`, `single`).
    pub const fn name(self) -> &'static str {
        match self {
            Preset::Train => "train",
            Preset::EvalNav => "eval-nav",
            Preset::EvalHov => "eval-hov",
            Preset::Single => "single",
        }
    }

    /// The preset called `name`, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }

    /// The per-group weights on `env`.
    pub const fn groups(self, env: EnvId) -> [f32; GROUPS] {
        match (env, self) {
            (EnvId::Pointmass2d | EnvId::Pointmass3d, Preset::Train) => [0.0, 0.0, 1.0, 0.0, 0.0],
            (EnvId::Pointmass2d | EnvId::Pointmass3d, Preset::EvalHov) => {
                [0.0, 0.0, 0.0, 1.0, 10.0]
            }
            (EnvId::Pointer2d, Preset::Train) => [0.0, 1.0, 0.5, 0.0, 0.0],
            (EnvId::Pointer2d, Preset::EvalHov) => [0.0, 1.0, 0.0, 0.0, 10.0],
            (_, Preset::EvalNav) => [1.0, 0.0, 0.0, 0.0, 10.0],
            (_, Preset::Single) => [1.0, 0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// A task: fixed weights or the per-robot mixture.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Task {
    /// The same `w` everywhere.
    Fixed(Weights),
    /// `w_nav` / `w_hov` by distance to the goal.
    Mixture(Mixture),
}

impl Task {
    /// A fixed task from a preset.
    ///
    /// # Errors
    /// [`TaskError::NoSuchFeatureSet`] where the pair does not exist.
    pub fn preset(env: EnvId, set: FeatureSet, preset: Preset) -> Result<Self, TaskError> {
        Weights::preset(env, set, preset).map(Task::Fixed)
    }

    /// Feature dimension d the task is written for.
    pub const fn dim(&self) -> usize {
        match self {
            Task::Fixed(w) => w.len(),
            Task::Mixture(m) => m.nav().len(),
        }
    }

    /// The weights for a robot whose current observation is `obs` (of `env`).
    ///
    /// # Errors
    /// [`TaskError::ObservationLength`] if `obs` is not of the mixture env's size.
    #[inline]
    pub fn weights(&self, obs: &[f32]) -> Result<&Weights, TaskError> {
        match self {
            Task::Fixed(w) => Ok(w),
            Task::Mixture(m) => m.select(obs).map(|(_, w)| w),
        }
    }
}
