//! Many robots stepped together over the core's env code, in parallel.
//!
//! A [`VecEnv`] holds `N` robots of one kind and steps them all with one call:
//!
//! ```text
//! for every robot i (in parallel, chunks of CHUNK robots):
//!     w_i     = task weights chosen from obs_i            (the mixture switches here)
//!     outcome = robot_i.step(a_i)                          (sfcomp_core::env)
//!     s'_i    = robot_i.observe()        -> next_obs       (the terminal observation if it ended)
//!     phi_i   = phi(s'_i)                -> phi            (sfcomp_core::task)
//!     r_i     = phi_i . w_i              -> rewards
//!     if outcome is done: record the episode, reset robot_i from its own RNG
//!     obs_i   = robot_i.observe()                          (what to act on next)
//! ```
//!
//! Layout: every per-step quantity is its own flat array, row-major `[N, k]`
//! (`obs`, `next_obs`, `phi`, `rewards`, `outcomes`), ready to be copied into a
//! batch; the robots' own states stay an array of small structs, because each
//! robot's step reads and writes all of its state at once.
//!
//! Threads: the steps run on rayon's pool. Call [`VecEnv::step`] from a thread
//! of that pool (run the whole loop inside `ThreadPool::install`) when N is a
//! few thousand or less: from an outside thread every step is handed into the
//! pool and waited for, which at N = 1024 costs about as much as the stepping
//! (docs/benchmarks.md, "Trainer figures formerly in code comments").
//!
//! Determinism: robot `i` draws its resets from its own generator seeded with
//! [`robot_seed`]`(seed, i)`, so every trajectory depends on the seed and the
//! actions only, never on the number of threads or on how the work is split.
//!
//! ```
//! use sfcomp_core::env::Pointmass2d;
//! use sfcomp_core::task::{EnvId, FeatureSet, Preset, Task};
//! use sfcomp_trainer::running::vecenv::VecEnv;
//!
//! let task = Task::preset(EnvId::Pointmass2d, FeatureSet::Regular, Preset::Train).unwrap();
//! let mut env = VecEnv::<Pointmass2d, 7, 2>::new(4, 42, FeatureSet::Regular, task).unwrap();
//! env.step(&[0.5; 8]).unwrap();
//! assert_eq!(env.obs().len(), 4 * 7);
//! assert_eq!(env.phi().len(), 4 * 6);
//! assert_eq!(env.rewards().len(), 4);
//! assert!(env.step(&[0.5; 7]).is_err()); // wrong length: nothing moves
//! ```

use rayon::prelude::*;
use sfcomp_core::env::{EnvError, Pointer2d, Pointmass2d, Pointmass3d, Robot, StepOutcome};
use sfcomp_core::rng::{seeded, DefaultRng};
use sfcomp_core::task::{EnvId, FeatureMap, FeatureSet, Task, TaskError};
use thiserror::Error;

/// Number of robots when none is given.
pub const DEFAULT_ROBOTS: usize = 1024;
/// Largest number of robots one vector env accepts (about 2 GiB of state for
/// the largest robot).
pub const MAX_ROBOTS: usize = 1 << 24;
/// Robots per parallel work item. Trajectories do not depend on it.
pub const CHUNK: usize = 256;

/// The seed of robot `i`'s reset generator in a vector env seeded with `seed`.
///
/// A hash of both (SplitMix64's finaliser on each), so that neighbouring robots
/// and neighbouring seeds get unrelated streams.
pub fn robot_seed(seed: u64, i: usize) -> u64 {
    mix64(seed ^ mix64((i as u64).wrapping_add(0x5EED_0F5F_C04D)))
}

fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What a vector env refused.
#[derive(Clone, Debug, PartialEq, Error)]
pub enum VecEnvError {
    /// Zero robots, or more than [`MAX_ROBOTS`].
    #[error("need between 1 and {MAX_ROBOTS} robots, got {got}")]
    RobotCount {
        /// The number asked for.
        got: usize,
    },
    /// The env has no such feature set, or a task does not fit it.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// A task written for another feature dimension.
    #[error("the task has {got} weights but the feature map has {expected} features")]
    TaskDim {
        /// The feature map's d.
        expected: usize,
        /// The task's d.
        got: usize,
    },
    /// A mixture task that switches on another env's observations.
    #[error("a mixture task for {got} cannot drive {expected} robots")]
    TaskEnv {
        /// The robots' env.
        expected: EnvId,
        /// The mixture's env.
        got: EnvId,
    },
    /// An action buffer whose length is not `N * A`.
    #[error("need {expected} action values (robots x action size), got {got}")]
    ActionLength {
        /// `N * A`.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// An output buffer of the wrong length.
    #[error("output buffer needs {expected} values, got {got}")]
    BufferLength {
        /// The length needed.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A NaN or infinite action; no robot was stepped.
    #[error("action component {component} of robot {robot} is not finite; nothing was stepped")]
    NonFiniteAction {
        /// Which robot.
        robot: usize,
        /// Which action component.
        component: usize,
    },
}

/// One finished episode, reported by [`VecEnv::finished`] after the step that ended it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// Which robot.
    pub robot: usize,
    /// Sum of the rewards of the episode (task `w` as configured).
    pub ret: f32,
    /// Steps in the episode.
    pub len: u32,
    /// [`StepOutcome::Timeout`] or [`StepOutcome::Failure`].
    pub outcome: StepOutcome,
}

/// One robot's mutable state beside the per-step arrays.
#[derive(Clone, Debug)]
struct Slot<R> {
    robot: R,
    rng: DefaultRng,
    /// Return of the running episode.
    ret: f32,
}

/// `N` robots of type `R` (observation size `S`, action size `A`), stepped together.
#[derive(Clone, Debug)]
pub struct VecEnv<R, const S: usize, const A: usize> {
    slots: Vec<Slot<R>>,
    map: FeatureMap,
    task: Task,
    seed: u64,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    phi: Vec<f32>,
    rewards: Vec<f32>,
    outcomes: Vec<StepOutcome>,
    /// Return and length of the episode that ended at the last step (where it did).
    done_ret: Vec<f32>,
    done_len: Vec<u32>,
}

impl<R: Robot<S, A> + Send + Sync, const S: usize, const A: usize> VecEnv<R, S, A> {
    /// `robots` freshly reset robots, seeded with `seed`, rewarding `task` on
    /// the feature set `features`.
    ///
    /// # Errors
    /// [`VecEnvError::RobotCount`] for 0 or too many robots;
    /// [`VecEnvError::Task`] if `R` has no such feature set;
    /// [`VecEnvError::TaskDim`] if the task's dimension differs from it.
    pub fn new(
        robots: usize,
        seed: u64,
        features: FeatureSet,
        task: Task,
    ) -> Result<Self, VecEnvError> {
        if robots == 0 || robots > MAX_ROBOTS {
            return Err(VecEnvError::RobotCount { got: robots });
        }
        let map = FeatureMap::new(R::ENV, features)?;
        check_task(&map, &task)?;
        let d = map.dim();
        let mut env = Self {
            slots: Vec::with_capacity(robots),
            map,
            task,
            seed,
            obs: vec![0.0; robots * S],
            next_obs: vec![0.0; robots * S],
            phi: vec![0.0; robots * d],
            rewards: vec![0.0; robots],
            outcomes: vec![StepOutcome::Running; robots],
            done_ret: vec![0.0; robots],
            done_len: vec![0; robots],
        };
        env.slots.extend((0..robots).map(|i| Slot {
            robot: R::default(),
            rng: seeded(robot_seed(seed, i)),
            ret: 0.0,
        }));
        env.reset_all();
        Ok(env)
    }

    /// Start over: every robot's generator re-seeded from the construction seed,
    /// every robot reset, the per-step arrays cleared.
    pub fn reset_all(&mut self) {
        let seed = self.seed;
        self.slots
            .par_iter_mut()
            .zip(self.obs.par_chunks_exact_mut(S))
            .enumerate()
            .with_min_len(CHUNK)
            .for_each(|(i, (slot, obs))| {
                slot.rng = seeded(robot_seed(seed, i));
                slot.robot.reset(&mut slot.rng);
                slot.ret = 0.0;
                obs.copy_from_slice(&slot.robot.observe());
            });
        self.next_obs.copy_from_slice(&self.obs);
        self.phi.fill(0.0);
        self.rewards.fill(0.0);
        self.outcomes.fill(StepOutcome::Running);
        self.done_ret.fill(0.0);
        self.done_len.fill(0);
    }

    /// Step every robot once. `actions` is `[N, A]` row-major.
    ///
    /// On success the per-step arrays hold this step's results and finished
    /// robots have been reset (their terminal observation is in
    /// [`VecEnv::next_obs`], their fresh one in [`VecEnv::obs`]).
    ///
    /// # Errors
    /// [`VecEnvError::ActionLength`] or [`VecEnvError::NonFiniteAction`]; then
    /// no robot has moved.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), VecEnvError> {
        let n = self.slots.len();
        if actions.len() != n * A {
            return Err(VecEnvError::ActionLength {
                expected: n * A,
                got: actions.len(),
            });
        }
        // Check everything first, so that a bad action leaves every robot as it was.
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(VecEnvError::NonFiniteAction {
                robot: k / A,
                component: k % A,
            });
        }
        let (map, task) = (&self.map, &self.task);
        let d = map.dim();
        (
            self.slots.par_chunks_mut(CHUNK),
            actions.par_chunks(CHUNK * A),
            self.obs.par_chunks_mut(CHUNK * S),
            self.next_obs.par_chunks_mut(CHUNK * S),
            self.phi.par_chunks_mut(CHUNK * d),
            self.rewards.par_chunks_mut(CHUNK),
            self.outcomes.par_chunks_mut(CHUNK),
            self.done_ret.par_chunks_mut(CHUNK),
            self.done_len.par_chunks_mut(CHUNK),
        )
            .into_par_iter()
            .enumerate()
            .try_for_each(
                |(
                    chunk,
                    (slots, actions, obs, next_obs, phi, rewards, outcomes, done_ret, done_len),
                )| {
                    step_chunk::<R, S, A>(
                        map,
                        task,
                        ChunkMut {
                            first: chunk * CHUNK,
                            slots,
                            actions,
                            obs,
                            next_obs,
                            phi,
                            rewards,
                            outcomes,
                            done_ret,
                            done_len,
                        },
                    )
                },
            )
    }

    /// Replace the task (same feature dimension); the robots are not touched.
    ///
    /// # Errors
    /// [`VecEnvError::TaskDim`] / [`VecEnvError::Task`] if it does not fit.
    pub fn set_task(&mut self, task: Task) -> Result<(), VecEnvError> {
        check_task(&self.map, &task)?;
        self.task = task;
        Ok(())
    }

    /// Number of robots N.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Always false (a vector env has at least one robot).
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// The feature map.
    pub fn feature_map(&self) -> &FeatureMap {
        &self.map
    }

    /// The task.
    pub fn task(&self) -> &Task {
        &self.task
    }

    /// Robot `i`'s state.
    pub fn robot(&self, i: usize) -> Option<&R> {
        self.slots.get(i).map(|s| &s.robot)
    }

    /// Current observations `[N, S]`: what to act on next (fresh after a reset).
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// Observations after the last step `[N, S]`: `s'` of the transition, the
    /// terminal observation for robots whose episode ended.
    pub fn next_obs(&self) -> &[f32] {
        &self.next_obs
    }

    /// `phi(next_obs)` of the last step `[N, d]`.
    pub fn phi(&self) -> &[f32] {
        &self.phi
    }

    /// Rewards of the last step `[N]`: `phi(s') . w(s)`.
    pub fn rewards(&self) -> &[f32] {
        &self.rewards
    }

    /// How the last step ended per robot `[N]`.
    pub fn outcomes(&self) -> &[StepOutcome] {
        &self.outcomes
    }

    /// The episodes that ended at the last step, by robot index.
    pub fn finished(&self) -> Finished<'_> {
        Finished {
            outcomes: &self.outcomes,
            ret: &self.done_ret,
            len: &self.done_len,
            next: 0,
        }
    }

    /// Steps taken by each robot in its running episode.
    pub fn episode_steps(&self) -> impl Iterator<Item = u32> + '_ {
        self.slots.iter().map(|s| s.robot.steps())
    }

    /// Return so far of each robot's running episode.
    pub fn episode_returns(&self) -> impl Iterator<Item = f32> + '_ {
        self.slots.iter().map(|s| s.ret)
    }

    /// The task weights each robot acts under now (chosen from [`VecEnv::obs`]),
    /// written `[N, d]` into `out`.
    ///
    /// # Errors
    /// [`VecEnvError::BufferLength`] if `out` is not `N * d` long.
    pub fn task_weights(&self, out: &mut [f32]) -> Result<(), VecEnvError> {
        let d = self.map.dim();
        if out.len() != self.slots.len() * d {
            return Err(VecEnvError::BufferLength {
                expected: self.slots.len() * d,
                got: out.len(),
            });
        }
        for (o, obs) in out.chunks_exact_mut(d).zip(self.obs.chunks_exact(S)) {
            o.copy_from_slice(self.task.weights(obs)?.as_slice());
        }
        Ok(())
    }
}

fn check_task(map: &FeatureMap, task: &Task) -> Result<(), VecEnvError> {
    if task.dim() != map.dim() {
        return Err(VecEnvError::TaskDim {
            expected: map.dim(),
            got: task.dim(),
        });
    }
    if let Task::Mixture(m) = task {
        if m.env() != map.env() {
            return Err(VecEnvError::TaskEnv {
                expected: map.env(),
                got: m.env(),
            });
        }
    }
    Ok(())
}

/// One chunk's share of every per-robot array.
struct ChunkMut<'a, R> {
    /// Index of the chunk's first robot.
    first: usize,
    slots: &'a mut [Slot<R>],
    actions: &'a [f32],
    obs: &'a mut [f32],
    next_obs: &'a mut [f32],
    phi: &'a mut [f32],
    rewards: &'a mut [f32],
    outcomes: &'a mut [StepOutcome],
    done_ret: &'a mut [f32],
    done_len: &'a mut [u32],
}

#[inline]
fn step_chunk<R: Robot<S, A>, const S: usize, const A: usize>(
    map: &FeatureMap,
    task: &Task,
    c: ChunkMut<'_, R>,
) -> Result<(), VecEnvError> {
    let d = map.dim();
    let rows = c
        .slots
        .iter_mut()
        .zip(c.actions.chunks_exact(A))
        .zip(c.obs.chunks_exact_mut(S))
        .zip(c.next_obs.chunks_exact_mut(S))
        .zip(c.phi.chunks_exact_mut(d))
        .zip(c.rewards.iter_mut())
        .zip(c.outcomes.iter_mut())
        .zip(c.done_ret.iter_mut().zip(c.done_len.iter_mut()));
    for (
        j,
        (((((((slot, action), obs), next_obs), phi), reward), outcome), (done_ret, done_len)),
    ) in rows.enumerate()
    {
        // The weights the robot acts under come from the observation before the step.
        let w = task.weights(obs)?;
        let a: [f32; A] = core::array::from_fn(|k| action.get(k).copied().unwrap_or(0.0));
        // Cannot fail: `step` checked every action before any robot moved.
        let result = slot.robot.step(&a).map_err(|e| match e {
            EnvError::NonFiniteAction { index } => VecEnvError::NonFiniteAction {
                robot: c.first + j,
                component: index,
            },
        })?;
        let s_next = slot.robot.observe();
        next_obs.copy_from_slice(&s_next);
        map.phi(&s_next, phi)?;
        let r = w.reward(phi)?;
        *reward = r;
        *outcome = result;
        slot.ret += r;
        if result.is_done() {
            *done_ret = slot.ret;
            *done_len = slot.robot.steps();
            slot.ret = 0.0;
            slot.robot.reset(&mut slot.rng);
            obs.copy_from_slice(&slot.robot.observe());
        } else {
            obs.copy_from_slice(&s_next);
        }
    }
    Ok(())
}

/// Iterator over the episodes that ended at the last step ([`VecEnv::finished`]).
#[derive(Clone, Debug)]
pub struct Finished<'a> {
    outcomes: &'a [StepOutcome],
    ret: &'a [f32],
    len: &'a [u32],
    next: usize,
}

impl Iterator for Finished<'_> {
    type Item = EpisodeEnd;

    fn next(&mut self) -> Option<EpisodeEnd> {
        while let Some(&outcome) = self.outcomes.get(self.next) {
            let robot = self.next;
            self.next += 1;
            if outcome.is_done() {
                return Some(EpisodeEnd {
                    robot,
                    ret: self.ret.get(robot).copied().unwrap_or(0.0),
                    len: self.len.get(robot).copied().unwrap_or(0),
                    outcome,
                });
            }
        }
        None
    }
}

/// A vector env of whichever robot was chosen at run time.
#[derive(Clone, Debug)]
pub enum AnyVecEnv {
    /// Pointmass2D robots.
    Pointmass2d(VecEnv<Pointmass2d, 7, 2>),
    /// Pointer2D robots.
    Pointer2d(VecEnv<Pointer2d, 10, 2>),
    /// Pointmass3D robots.
    Pointmass3d(VecEnv<Pointmass3d, 10, 3>),
}

macro_rules! each {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            AnyVecEnv::Pointmass2d($e) => $body,
            AnyVecEnv::Pointer2d($e) => $body,
            AnyVecEnv::Pointmass3d($e) => $body,
        }
    };
}

impl AnyVecEnv {
    /// A vector env of `env` robots (see [`VecEnv::new`]).
    ///
    /// # Errors
    /// As [`VecEnv::new`].
    pub fn new(
        env: EnvId,
        robots: usize,
        seed: u64,
        features: FeatureSet,
        task: Task,
    ) -> Result<Self, VecEnvError> {
        Ok(match env {
            EnvId::Pointmass2d => {
                AnyVecEnv::Pointmass2d(VecEnv::new(robots, seed, features, task)?)
            }
            EnvId::Pointer2d => AnyVecEnv::Pointer2d(VecEnv::new(robots, seed, features, task)?),
            EnvId::Pointmass3d => {
                AnyVecEnv::Pointmass3d(VecEnv::new(robots, seed, features, task)?)
            }
        })
    }

    /// Which robot.
    pub fn env(&self) -> EnvId {
        match self {
            AnyVecEnv::Pointmass2d(_) => EnvId::Pointmass2d,
            AnyVecEnv::Pointer2d(_) => EnvId::Pointer2d,
            AnyVecEnv::Pointmass3d(_) => EnvId::Pointmass3d,
        }
    }

    /// Number of robots N.
    pub fn len(&self) -> usize {
        each!(self, e => e.len())
    }

    /// Always false.
    pub fn is_empty(&self) -> bool {
        each!(self, e => e.is_empty())
    }

    /// Observation size S.
    pub fn obs_dim(&self) -> usize {
        self.env().obs_dim()
    }

    /// Action size A.
    pub fn action_dim(&self) -> usize {
        self.env().action_dim()
    }

    /// Feature dimension d.
    pub fn feature_dim(&self) -> usize {
        each!(self, e => e.feature_map().dim())
    }

    /// See [`VecEnv::step`].
    ///
    /// # Errors
    /// As [`VecEnv::step`].
    pub fn step(&mut self, actions: &[f32]) -> Result<(), VecEnvError> {
        each!(self, e => e.step(actions))
    }

    /// See [`VecEnv::reset_all`].
    pub fn reset_all(&mut self) {
        each!(self, e => e.reset_all())
    }

    /// See [`VecEnv::set_task`].
    ///
    /// # Errors
    /// As [`VecEnv::set_task`].
    pub fn set_task(&mut self, task: Task) -> Result<(), VecEnvError> {
        each!(self, e => e.set_task(task))
    }

    /// See [`VecEnv::obs`].
    pub fn obs(&self) -> &[f32] {
        each!(self, e => e.obs())
    }

    /// See [`VecEnv::next_obs`].
    pub fn next_obs(&self) -> &[f32] {
        each!(self, e => e.next_obs())
    }

    /// See [`VecEnv::phi`].
    pub fn phi(&self) -> &[f32] {
        each!(self, e => e.phi())
    }

    /// See [`VecEnv::rewards`].
    pub fn rewards(&self) -> &[f32] {
        each!(self, e => e.rewards())
    }

    /// See [`VecEnv::outcomes`].
    pub fn outcomes(&self) -> &[StepOutcome] {
        each!(self, e => e.outcomes())
    }

    /// See [`VecEnv::finished`].
    pub fn finished(&self) -> Finished<'_> {
        each!(self, e => e.finished())
    }

    /// See [`VecEnv::task_weights`].
    ///
    /// # Errors
    /// As [`VecEnv::task_weights`].
    pub fn task_weights(&self, out: &mut [f32]) -> Result<(), VecEnvError> {
        each!(self, e => e.task_weights(out))
    }
}
