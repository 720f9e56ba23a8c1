//! The mixture task and its one switching rule.

use super::{goal_distance, EnvId, FeatureSet, Preset, TaskError, Weights, EVAL_SWITCH_DISTANCE};

/// Which half of a [`Mixture`] is in force.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Far from the goal: `w_nav`.
    Nav,
    /// At or within the switch distance: `w_hov`.
    Hov,
}

impl Phase {
    /// Lower-case name (`nav`, `hov`).
    pub const fn name(self) -> &'static str {
        match self {
            Phase::Nav => "nav",
            Phase::Hov => "hov",
        }
    }
}

/// The mixture task: `w_nav` while the goal is farther than the switch
/// distance, `w_hov` at or within it (`d <= switch distance` hovers, as in the
/// reference), chosen per robot at every step from its current observation.
/// THE switching rule: the trainer's evaluation, `sfcomp act`, firmware-sim
/// and the Cortex-M4F image all go through [`Mixture::phase`].
///
/// `W` holds one weight vector: [`Weights`] on hosts, `[f32; D]` on board.
/// The weights an agent acts under at step t come from `s_t`, and the reward of
/// that step is `phi(s_{t+1}) . w(s_t)` (as in the reference's loop).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mixture<W = Weights> {
    env: EnvId,
    nav: W,
    hov: W,
    switch_distance: f32,
}

impl<W: AsRef<[f32]>> Mixture<W> {
    /// A mixture of two weight vectors of the same length on `env`, switching
    /// at `switch_distance` metres.
    ///
    /// # Errors
    /// [`TaskError::WeightLength`] if the lengths differ,
    /// [`TaskError::NonFiniteWeight`] for a NaN or infinite weight,
    /// [`TaskError::BadSwitchDistance`] unless the distance is finite and `>= 0`.
    pub fn new(env: EnvId, nav: W, hov: W, switch_distance: f32) -> Result<Self, TaskError> {
        let (n, h) = (nav.as_ref(), hov.as_ref());
        if n.len() != h.len() {
            return Err(TaskError::WeightLength {
                expected: n.len(),
                got: h.len(),
            });
        }
        if let Some(index) = n.iter().chain(h).position(|v| !v.is_finite()) {
            return Err(TaskError::NonFiniteWeight {
                index: index % n.len().max(1),
            });
        }
        if !(switch_distance.is_finite() && switch_distance >= 0.0) {
            return Err(TaskError::BadSwitchDistance);
        }
        Ok(Self {
            env,
            nav,
            hov,
            switch_distance,
        })
    }
}

impl<W> Mixture<W> {
    /// The env whose observations [`Mixture::select`] reads.
    pub const fn env(&self) -> EnvId {
        self.env
    }

    /// The far-from-goal weights.
    pub const fn nav(&self) -> &W {
        &self.nav
    }

    /// The near-goal weights.
    pub const fn hov(&self) -> &W {
        &self.hov
    }

    /// The switch distance (m).
    pub const fn switch_distance(&self) -> f32 {
        self.switch_distance
    }

    /// The phase at distance `goal_distance` from the goal; `None` for NaN.
    #[inline]
    pub fn phase(&self, goal_distance: f32) -> Option<Phase> {
        if goal_distance > self.switch_distance {
            Some(Phase::Nav)
        } else if goal_distance <= self.switch_distance {
            Some(Phase::Hov)
        } else {
            None
        }
    }

    /// The weights of `phase`.
    #[inline]
    pub const fn weights_of(&self, phase: Phase) -> &W {
        match phase {
            Phase::Nav => &self.nav,
            Phase::Hov => &self.hov,
        }
    }

    /// The phase and weights for a robot whose current observation is `obs`.
    ///
    /// # Errors
    /// [`TaskError::ObservationLength`] if `obs` is not of the env's size,
    /// [`TaskError::NonFiniteObservation`] if its goal distance is NaN.
    #[inline]
    pub fn select(&self, obs: &[f32]) -> Result<(Phase, &W), TaskError> {
        let phase = self
            .phase(goal_distance(self.env, obs)?)
            .ok_or(TaskError::NonFiniteObservation)?;
        Ok((phase, self.weights_of(phase)))
    }
}

impl Mixture {
    /// The evaluation mixture of the transfer experiments: `EvalNav` / `EvalHov`,
    /// switching at [`EVAL_SWITCH_DISTANCE`].
    ///
    /// # Errors
    /// [`TaskError::NoSuchFeatureSet`] where the pair does not exist.
    pub fn eval(env: EnvId, set: FeatureSet) -> Result<Self, TaskError> {
        Self::new(
            env,
            Weights::preset(env, set, Preset::EvalNav)?,
            Weights::preset(env, set, Preset::EvalHov)?,
            EVAL_SWITCH_DISTANCE,
        )
    }
}
