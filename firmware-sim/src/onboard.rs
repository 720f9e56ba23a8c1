//! The robot side of the loop: what would run on the robot's microcontroller.
//!
//! **Rule of this module: `core` and `sfcomp-core` only.** No std type, no heap,
//! nothing allocated inside the loop, no `unsafe`, no panic on data. It is
//! compiled `#![no_std]` when the crate is built without its `host` feature
//! (`cargo build -p sfcomp-firmware-sim --no-default-features --lib`), and
//! `tests/onboard_rules.rs` scans this file for std/alloc names. Everything that
//! needs std (timing, fault injection, reports, files) lives in the host modules
//! and talks to this one through plain arrays.
//!
//! One control tick ([`Controller::tick`]):
//!
//! ```text
//! reading (S floats from the sensors)
//!   -> finite?            no: safe action (zero thrust/torque), counted
//!   -> task plan          segment by tick; mixture: nav/hov by the reading's goal distance
//!   -> actor              composition of the primitives (sfcomp-core) or the SAC policy
//!   -> finite command?    no (or a composition error): safe action, counted
//!   -> command (A floats for the actuators)
//! ```
//!
//! The safe action ([`safe_action`]) is all zeros: no force on the point mass,
//! no thrust and no torque on the pointer. The actor's state (DAC's smoothed
//! impact matrix) is left untouched by a refused tick, so the loop recovers as
//! soon as the readings are finite again.
#![forbid(unsafe_code)]

use core::fmt;

use sfcomp_core::compose::{ComposeConfig, ComposeError, Mode, Rule};
use sfcomp_core::nets::{CompositionModel, SacModel};
use sfcomp_core::rng::DefaultRng;
use sfcomp_core::task::{self, goal_distance, EnvId, Mixture};
use sfcomp_core::{Agent, Policy};

/// Most task segments one plan holds (fixed capacity: no heap on board).
pub const MAX_SEGMENTS: usize = 16;

/// The command applied when no trustworthy action exists: zero on every
/// actuator (zero force for the point mass, zero thrust and torque for the pointer).
#[inline]
pub const fn safe_action<const A: usize>() -> [f32; A] {
    [0.0; A]
}

/// A task: fixed weights, or the core's mixture that switches on the goal
/// distance (hovering at or within the switch distance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TaskSpec<const D: usize> {
    /// The same `w` at every tick.
    Fixed([f32; D]),
    /// `nav` farther than the switch distance from the goal, else `hov`
    /// (checked when it was made: finite weights and distance).
    Mixture(Mixture<[f32; D]>),
}

/// Which weights a tick acts under.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// A fixed task.
    Fixed,
    /// Mixture, far from the goal.
    Nav,
    /// Mixture, near the goal.
    Hov,
    /// Mixture with a non-finite reading: no distance, no weights (safe action).
    Unknown,
}

impl Phase {
    /// Lower-case name for traces and reports.
    pub const fn name(self) -> &'static str {
        match self {
            Phase::Fixed => "fixed",
            Phase::Nav => "nav",
            Phase::Hov => "hov",
            Phase::Unknown => "unknown",
        }
    }
}

/// The weights selected for one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Selection<const D: usize> {
    /// Index of the plan segment in force.
    pub segment: usize,
    /// Fixed, nav or hov.
    pub phase: Phase,
    /// The task weights `w` (zeros for [`Phase::Unknown`]).
    pub w: [f32; D],
}

/// Why a task plan was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlanError {
    /// A weight is NaN or infinite.
    NonFiniteWeight {
        /// Segment index.
        segment: usize,
        /// Weight index.
        index: usize,
    },
    /// Segment start ticks must increase strictly.
    NotIncreasing {
        /// Segment index.
        segment: usize,
    },
    /// More than [`MAX_SEGMENTS`] segments.
    Full,
    /// The plan's env observes another number of values than the controller reads.
    ObsDim {
        /// Observation size of the plan's env.
        env: usize,
        /// Observation size of the controller.
        controller: usize,
    },
}

impl fmt::Display for PlanError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PlanError::NonFiniteWeight { segment, index } => {
                write!(f, "task segment {segment}: w[{index}] is not finite")
            }
            PlanError::NotIncreasing { segment } => write!(
                f,
                "task segment {segment} does not start after the previous one"
            ),
            PlanError::Full => write!(f, "a task plan holds at most {MAX_SEGMENTS} segments"),
            PlanError::ObsDim { env, controller } => write!(
                f,
                "the plan's env observes {env} values, the controller reads {controller}"
            ),
        }
    }
}

impl core::error::Error for PlanError {}

impl<const D: usize> TaskSpec<D> {
    fn check(&self, segment: usize) -> Result<(), PlanError> {
        match self {
            TaskSpec::Fixed(w) => match w.iter().position(|v| !v.is_finite()) {
                Some(index) => Err(PlanError::NonFiniteWeight { segment, index }),
                None => Ok(()),
            },
            // The core's constructor already refused bad weights and distances.
            TaskSpec::Mixture(_) => Ok(()),
        }
    }

    /// The weights at goal distance `distance` (m); NaN gives [`Phase::Unknown`].
    #[inline]
    pub fn at_distance(&self, distance: f32) -> (Phase, [f32; D]) {
        match self {
            TaskSpec::Fixed(w) => (Phase::Fixed, *w),
            TaskSpec::Mixture(m) => match m.phase(distance) {
                Some(task::Phase::Nav) => (Phase::Nav, *m.nav()),
                Some(task::Phase::Hov) => (Phase::Hov, *m.hov()),
                None => (Phase::Unknown, [0.0; D]),
            },
        }
    }

    /// Every weight vector the task can select (one for fixed, two for a mixture).
    pub fn weight_vectors(&self) -> [Option<&[f32; D]>; 2] {
        match self {
            TaskSpec::Fixed(w) => [Some(w), None],
            TaskSpec::Mixture(m) => [Some(m.nav()), Some(m.hov())],
        }
    }
}

/// The task schedule of an episode: segment `i` is in force from tick
/// `start(i)` until the next segment starts. Segment 0 starts at tick 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskPlan<const D: usize> {
    env: EnvId,
    starts: [u32; MAX_SEGMENTS],
    tasks: [TaskSpec<D>; MAX_SEGMENTS],
    len: usize,
}

impl<const D: usize> TaskPlan<D> {
    /// A plan of one task from tick 0 for a robot of `env`.
    ///
    /// # Errors
    /// Non-finite weights or a bad switch distance.
    pub fn new(env: EnvId, first: TaskSpec<D>) -> Result<Self, PlanError> {
        first.check(0)?;
        Ok(Self {
            env,
            starts: [0; MAX_SEGMENTS],
            tasks: [first; MAX_SEGMENTS],
            len: 1,
        })
    }

    /// Appends a segment starting at `start_tick` (after the last one's start).
    ///
    /// # Errors
    /// [`PlanError::Full`], [`PlanError::NotIncreasing`], or a bad task.
    pub fn push(&mut self, start_tick: u32, task: TaskSpec<D>) -> Result<(), PlanError> {
        let segment = self.len;
        if segment >= MAX_SEGMENTS {
            return Err(PlanError::Full);
        }
        task.check(segment)?;
        if self
            .starts
            .get(segment - 1)
            .is_some_and(|s| start_tick <= *s)
        {
            return Err(PlanError::NotIncreasing { segment });
        }
        self.starts[segment] = start_tick;
        self.tasks[segment] = task;
        self.len += 1;
        Ok(())
    }

    /// Replaces segment 0's task (a schedule whose first entry starts at tick 0).
    ///
    /// # Errors
    /// A bad task.
    pub fn set_first(&mut self, task: TaskSpec<D>) -> Result<(), PlanError> {
        task.check(0)?;
        self.tasks[0] = task;
        Ok(())
    }

    /// The env whose observations the mixture reads.
    pub const fn env(&self) -> EnvId {
        self.env
    }

    /// Number of segments (at least 1).
    pub const fn len(&self) -> usize {
        self.len
    }

    /// Never true: a plan has at least one segment.
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Start tick and task of segment `i`.
    pub fn segment(&self, i: usize) -> Option<(u32, &TaskSpec<D>)> {
        if i < self.len {
            Some((self.starts[i], &self.tasks[i]))
        } else {
            None
        }
    }

    /// Index of the segment in force at `tick`.
    #[inline]
    pub fn segment_at(&self, tick: u32) -> usize {
        let mut seg = 0;
        for i in 1..self.len {
            if self.starts[i] <= tick {
                seg = i;
            }
        }
        seg
    }

    /// The weights for tick `tick` (since episode start) with observation `obs`.
    #[inline]
    pub fn select<const S: usize>(&self, tick: u32, obs: &[f32; S]) -> Selection<D> {
        let segment = self.segment_at(tick);
        let task = &self.tasks[segment];
        let distance = match task {
            TaskSpec::Fixed(_) => 0.0,
            TaskSpec::Mixture(m) => goal_distance(m.env(), obs).unwrap_or(f32::NAN),
        };
        let (phase, w) = task.at_distance(distance);
        Selection { segment, phase, w }
    }
}

/// What an actor produced for one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Act<const A: usize, const D: usize> {
    /// The action, in `[-1, 1]` per component.
    pub action: [f32; A],
    /// Head whose candidate gave each action component (SF-GPI, DAC-GPI; 0 otherwise).
    pub chosen: [u8; A],
    /// DAC's `kappa[head][action]` (zeros for the other rules and SAC).
    pub kappa: [[f32; A]; D],
}

/// A policy on board: maps a finite reading and the task weights to an action.
pub trait Actor<const S: usize, const A: usize, const D: usize> {
    /// Episode start (DAC's smoothed impact matrix back to zero).
    fn reset(&mut self);
    /// One action. On an error the actor's state must be left unchanged.
    ///
    /// # Errors
    /// Whatever the composition refuses (non-finite input or output, MSF's task rules).
    fn act(
        &mut self,
        obs: &[f32; S],
        w: &[f32; D],
        rng: &mut DefaultRng,
    ) -> Result<Act<A, D>, ComposeError>;
}

/// The actor of a model: the core's [`Agent`] (a composition model with its
/// rule, or SAC) acting in one mode. Everything it computes is the core's.
#[derive(Clone, Copy, Debug)]
pub struct PolicyActor<'m, const S: usize, const A: usize, const D: usize> {
    /// The policy and this robot's composition state.
    pub agent: Agent<'m, S, A, D>,
    /// Exploit (deterministic, deployment) or explore.
    pub mode: Mode,
}

impl<'m, const S: usize, const A: usize, const D: usize> PolicyActor<'m, S, A, D> {
    /// An actor at episode start.
    pub const fn new(policy: Policy<'m, S, A, D>, mode: Mode, config: ComposeConfig) -> Self {
        Self {
            agent: Agent::new(policy, config),
            mode,
        }
    }

    /// `D` primitives composed by `rule`.
    pub const fn composition(
        model: CompositionModel<'m, S, A, D>,
        rule: Rule,
        mode: Mode,
        config: ComposeConfig,
    ) -> Self {
        Self::new(Policy::Composition { model, rule }, mode, config)
    }

    /// The SAC baseline's deterministic policy (its mean); `w` is not used.
    pub const fn sac(model: SacModel<'m, S, A, D>) -> Self {
        Self::new(
            Policy::Sac(model),
            Mode::Exploit,
            ComposeConfig {
                reference_compat: false,
            },
        )
    }
}

impl<const S: usize, const A: usize, const D: usize> Actor<S, A, D> for PolicyActor<'_, S, A, D> {
    fn reset(&mut self) {
        self.agent.reset();
    }

    #[inline]
    fn act(
        &mut self,
        obs: &[f32; S],
        w: &[f32; D],
        rng: &mut DefaultRng,
    ) -> Result<Act<A, D>, ComposeError> {
        let action = self.agent.act(obs, w, self.mode, rng)?;
        let diag = self.agent.diagnostics();
        Ok(Act {
            action,
            chosen: diag.chosen,
            kappa: diag.kappa,
        })
    }
}

/// Why a tick commanded the safe action.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SafeReason {
    /// Reading component `index` was NaN or infinite.
    NonFiniteReading {
        /// First bad component.
        index: usize,
    },
    /// The actor refused (composition error).
    Compose(ComposeError),
    /// The actor returned a non-finite command (never reaches the actuator).
    NonFiniteCommand,
}

/// The output of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Command<const A: usize, const D: usize> {
    /// What goes to the actuators: always finite.
    pub action: [f32; A],
    /// `Some` when this is the safe action, with the reason.
    pub safe: Option<SafeReason>,
    /// The task weights selected.
    pub selection: Selection<D>,
    /// Chosen head per action component (0 on a safe action).
    pub chosen: [u8; A],
    /// DAC's kappa (zeros on a safe action).
    pub kappa: [[f32; A]; D],
}

/// On-board event counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OnboardCounters {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks whose reading held a NaN or infinity.
    pub nonfinite_readings: u64,
    /// Ticks the actor refused (composition error) or answered non-finite.
    pub compose_errors: u64,
    /// Ticks that commanded the safe action (the sum of the two above).
    pub safe_actions: u64,
}

/// The on-board controller: task plan, actor, random stream, counters.
#[derive(Clone, Debug)]
pub struct Controller<const S: usize, const A: usize, const D: usize, Ac> {
    actor: Ac,
    plan: TaskPlan<D>,
    rng: DefaultRng,
    tick: u32,
    counters: OnboardCounters,
}

impl<const S: usize, const A: usize, const D: usize, Ac: Actor<S, A, D>> Controller<S, A, D, Ac> {
    /// A controller; call [`Controller::start_episode`] before the first tick.
    ///
    /// # Errors
    /// [`PlanError::ObsDim`] if the plan's env does not observe `S` values.
    pub fn new(actor: Ac, plan: TaskPlan<D>, rng: DefaultRng) -> Result<Self, PlanError> {
        if plan.env().obs_dim() != S {
            return Err(PlanError::ObsDim {
                env: plan.env().obs_dim(),
                controller: S,
            });
        }
        Ok(Self {
            actor,
            plan,
            rng,
            tick: 0,
            counters: OnboardCounters::default(),
        })
    }

    /// Episode start: tick counter and actor state back to zero.
    pub fn start_episode(&mut self) {
        self.tick = 0;
        self.actor.reset();
    }

    /// Ticks since the episode started.
    pub const fn ticks_in_episode(&self) -> u32 {
        self.tick
    }

    /// The task plan.
    pub const fn plan(&self) -> &TaskPlan<D> {
        &self.plan
    }

    /// The actor.
    pub const fn actor(&self) -> &Ac {
        &self.actor
    }

    /// Counters since construction.
    pub const fn counters(&self) -> &OnboardCounters {
        &self.counters
    }

    /// One control tick: reading in, command out (always finite).
    #[inline]
    pub fn tick(&mut self, reading: &[f32; S]) -> Command<A, D> {
        let tick = self.tick;
        self.tick = self.tick.saturating_add(1);
        self.counters.ticks += 1;
        let selection = self.plan.select(tick, reading);
        if let Some(index) = reading.iter().position(|v| !v.is_finite()) {
            self.counters.nonfinite_readings += 1;
            return self.safe(selection, SafeReason::NonFiniteReading { index });
        }
        match self.actor.act(reading, &selection.w, &mut self.rng) {
            Ok(act) if act.action.iter().all(|v| v.is_finite()) => Command {
                action: act.action,
                safe: None,
                selection,
                chosen: act.chosen,
                kappa: act.kappa,
            },
            Ok(_) => {
                self.counters.compose_errors += 1;
                self.safe(selection, SafeReason::NonFiniteCommand)
            }
            Err(e) => {
                self.counters.compose_errors += 1;
                self.safe(selection, SafeReason::Compose(e))
            }
        }
    }

    #[inline]
    fn safe(&mut self, selection: Selection<D>, reason: SafeReason) -> Command<A, D> {
        self.counters.safe_actions += 1;
        Command {
            action: safe_action(),
            safe: Some(reason),
            selection,
            chosen: [0; A],
            kappa: [[0.0; A]; D],
        }
    }
}
