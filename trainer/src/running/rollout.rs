//! Acting on many robots with the core's composition code, and evaluation.
//!
//! An [`Actor`] holds a model blob (exported from the learner, see
//! [`crate::model_io::export`]) and one [`Composer`] and one random generator per robot.
//! Each call acts for every robot through the core's one entry point,
//! [`sfcomp_core::Policy::act`], in parallel over robots: the
//! trainer's rollouts have the core's composition semantics by construction,
//! not by a second implementation. Composer state (the smoothed DAC impact) is
//! reset per robot at every episode start ([`Actor::reset`]).
//!
//! Sizes are const generics in the core; [`make_actor`] picks the monomorphic
//! actor for an env / feature set at run time.

use crate::running::vecenv::{AnyVecEnv, VecEnvError};
use rayon::prelude::*;
use sfcomp_core::blob::{BlobError, OwnedBlob};
use sfcomp_core::compose::{ComposeConfig, ComposeError, Composer, Mode, Rule};
use sfcomp_core::rng::{seeded, uniform, DefaultRng};
use sfcomp_core::task::{EnvId, FeatureSet, Task};
use sfcomp_core::{with_shape, ModelKind, Policy as CorePolicy, PolicyError, Shape};
use std::fmt;

/// Robots per parallel work item of [`Actor::act`].
const CHUNK: usize = 32;

/// How an actor turns the networks into actions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Policy {
    /// A composition rule over the primitives.
    Compose(Rule),
    /// The SAC policy (its single head).
    Sac,
    /// Uniform random actions in `[-1, 1]` (warm-up, baselines).
    Random,
}

impl Policy {
    /// The composition rule (`None` for SAC and random actions).
    pub const fn rule(self) -> Option<Rule> {
        match self {
            Policy::Compose(rule) => Some(rule),
            Policy::Sac | Policy::Random => None,
        }
    }
}

/// Why no actions were produced.
#[derive(Debug)]
pub enum RolloutError {
    /// The blob does not load as this actor's model.
    Blob(BlobError),
    /// The blob's model does not fit the actor's policy (e.g. a rule for SAC).
    Policy(PolicyError),
    /// `act` before any blob was loaded.
    NotLoaded,
    /// The core refused to compose for a robot.
    Compose {
        /// Which robot.
        robot: usize,
        /// What the core said.
        error: ComposeError,
    },
    /// Arrays of the wrong length.
    Length {
        /// Which array.
        what: &'static str,
        /// Values expected.
        expected: usize,
        /// Values given.
        got: usize,
    },
    /// The robots refused a step.
    Env(VecEnvError),
    /// An env / feature set pair that does not exist.
    NoModel {
        /// The env.
        env: EnvId,
        /// The feature set.
        features: FeatureSet,
    },
}

impl fmt::Display for RolloutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RolloutError::Blob(e) => write!(f, "model blob: {e}"),
            RolloutError::Policy(e) => write!(f, "model blob: {e}"),
            RolloutError::NotLoaded => write!(f, "no model loaded into the actor yet"),
            RolloutError::Compose { robot, error } => {
                write!(f, "composing the action of robot {robot}: {error}")
            }
            RolloutError::Length {
                what,
                expected,
                got,
            } => write!(f, "`{what}` has {got} values, expected {expected}"),
            RolloutError::Env(e) => write!(f, "{e}"),
            RolloutError::NoModel { env, features } => {
                write!(f, "env {env} has no feature set {features}")
            }
        }
    }
}

impl std::error::Error for RolloutError {}

impl From<PolicyError> for RolloutError {
    fn from(e: PolicyError) -> Self {
        match e {
            PolicyError::Blob(e) => RolloutError::Blob(e),
            other => RolloutError::Policy(other),
        }
    }
}

impl From<VecEnvError> for RolloutError {
    fn from(e: VecEnvError) -> Self {
        RolloutError::Env(e)
    }
}

/// Chooses the actions of `N` robots.
pub trait Actor: Send {
    /// Replaces the networks with those of `blob`.
    ///
    /// # Errors
    /// [`RolloutError::Blob`] if it is not a model of this actor's kind and sizes.
    fn load(&mut self, blob: Vec<u8>) -> Result<(), RolloutError>;

    /// Actions `out` `[N, A]` for observations `obs` `[N, S]` under task
    /// weights `w` `[N, d]` (one row per robot: a mixture task switches per robot).
    ///
    /// # Errors
    /// [`RolloutError`] for wrong lengths, a blob that does not load, or a
    /// robot the core cannot compose for.
    fn act(
        &mut self,
        obs: &[f32],
        w: &[f32],
        mode: Mode,
        out: &mut [f32],
    ) -> Result<(), RolloutError>;

    /// Robot `robot` starts a new episode: its composer state goes back to zero.
    fn reset(&mut self, robot: usize);

    /// Number of robots.
    fn len(&self) -> usize;

    /// True for an actor of no robots.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The actor of one monomorphic model size.
struct CoreActor<const S: usize, const A: usize, const D: usize> {
    policy: Policy,
    /// The last blob loaded, validated, held cache-line aligned (the kernel's
    /// weight loads then never split); `None` before the first load.
    blob: Option<OwnedBlob>,
    composers: Vec<Composer<S, A, D>>,
    rngs: Vec<DefaultRng>,
}

/// Seed of robot `i`'s action noise in an actor seeded with `seed`.
fn noise_seed(seed: u64, i: usize) -> u64 {
    crate::learning::kernels::mix64(seed ^ crate::learning::kernels::mix64(0xAC7 ^ i as u64))
}

impl<const S: usize, const A: usize, const D: usize> CoreActor<S, A, D> {
    fn new(policy: Policy, robots: usize, seed: u64, config: ComposeConfig) -> Self {
        Self {
            policy,
            blob: None,
            composers: vec![Composer::new(config); robots],
            rngs: (0..robots).map(|i| seeded(noise_seed(seed, i))).collect(),
        }
    }

    fn check(&self, obs: &[f32], w: &[f32], out: &[f32]) -> Result<(), RolloutError> {
        let n = self.composers.len();
        for (what, got, per) in [
            ("obs", obs.len(), S),
            ("w", w.len(), D),
            ("actions", out.len(), A),
        ] {
            if got != n * per {
                return Err(RolloutError::Length {
                    what,
                    expected: n * per,
                    got,
                });
            }
        }
        Ok(())
    }
}

fn arr<const N: usize>(s: &[f32]) -> [f32; N] {
    core::array::from_fn(|i| s.get(i).copied().unwrap_or(0.0))
}

impl<const S: usize, const A: usize, const D: usize> Actor for CoreActor<S, A, D> {
    fn load(&mut self, blob: Vec<u8>) -> Result<(), RolloutError> {
        if self.policy == Policy::Random {
            return Ok(());
        }
        let rule = self.policy.rule();
        // Checked (checksum, finiteness, sizes) once per load; `act` views it again for free.
        let owned = OwnedBlob::parse(&blob).map_err(RolloutError::Blob)?;
        let view = owned.blob();
        let expected = match rule {
            Some(_) => ModelKind::Composition,
            None => ModelKind::Sac,
        };
        let found = view.header().kind;
        if found != expected {
            return Err(RolloutError::Blob(BlobError::WrongKind { expected, found }));
        }
        CorePolicy::<S, A, D>::from_blob(&view, rule)?;
        self.blob = Some(owned);
        Ok(())
    }

    fn act(
        &mut self,
        obs: &[f32],
        w: &[f32],
        mode: Mode,
        out: &mut [f32],
    ) -> Result<(), RolloutError> {
        self.check(obs, w, out)?;
        let blob = match (self.policy, &self.blob) {
            (Policy::Random, _) => None,
            (_, Some(owned)) => Some(owned.blob()),
            (_, None) => return Err(RolloutError::NotLoaded),
        };
        // One view of the model per call, shared read-only by all robots.
        let policy = blob
            .as_ref()
            .map(|b| CorePolicy::<S, A, D>::from_blob(b, self.policy.rule()))
            .transpose()?;
        let policy = policy.as_ref();
        self.composers
            .par_chunks_mut(CHUNK)
            .zip(self.rngs.par_chunks_mut(CHUNK))
            .zip(obs.par_chunks(CHUNK * S))
            .zip(w.par_chunks(CHUNK * D))
            .zip(out.par_chunks_mut(CHUNK * A))
            .enumerate()
            .try_for_each(|(c, ((((comps, rngs), obs), w), out))| {
                for (j, ((((comp, rng), o), wr), a)) in comps
                    .iter_mut()
                    .zip(rngs.iter_mut())
                    .zip(obs.chunks_exact(S))
                    .zip(w.chunks_exact(D))
                    .zip(out.chunks_exact_mut(A))
                    .enumerate()
                {
                    let act: [f32; A] = match policy {
                        Some(p) => p.act(comp, &arr(o), &arr(wr), mode, rng).map_err(|error| {
                            RolloutError::Compose {
                                robot: c * CHUNK + j,
                                error,
                            }
                        })?,
                        None => core::array::from_fn(|_| uniform(rng, -1.0, 1.0)),
                    };
                    a.copy_from_slice(&act);
                }
                Ok(())
            })
    }

    fn reset(&mut self, robot: usize) {
        if let Some(c) = self.composers.get_mut(robot) {
            c.reset();
        }
    }

    fn len(&self) -> usize {
        self.composers.len()
    }
}

/// The actor for `env` / `features`: `robots` robots, noise seeded from `seed`.
///
/// # Errors
/// [`RolloutError::NoModel`] where the env has no such feature set.
pub fn make_actor(
    policy: Policy,
    env: EnvId,
    features: FeatureSet,
    robots: usize,
    seed: u64,
    config: ComposeConfig,
) -> Result<Box<dyn Actor>, RolloutError> {
    let shape = Shape::of(env, features).ok_or(RolloutError::NoModel { env, features })?;
    Ok(with_shape!(
        shape,
        |S, A, D, Robot| Box::new(CoreActor::<S, A, D>::new(policy, robots, seed, config))
            as Box<dyn Actor>
    ))
}

/// What an evaluation measured.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalResult {
    /// Mean over robots of the sum of rewards over the evaluation's steps.
    pub mean_return: f32,
    /// Standard deviation over robots of that sum.
    pub std_return: f32,
    /// Fraction of robots that failed (strayed too far) at least once.
    pub failure_rate: f32,
    /// Robots evaluated.
    pub robots: usize,
}

/// Where and how to evaluate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalSetup {
    /// The robot.
    pub env: EnvId,
    /// Feature set of the rewards.
    pub features: FeatureSet,
    /// The task whose reward is summed (and whose weights the composite acts under).
    pub task: Task,
    /// Robots, each freshly reset.
    pub robots: usize,
    /// Seed of the robots' resets (the same every evaluation, so curves compare like with like).
    pub seed: u64,
    /// Steps (one episode: 500).
    pub steps: usize,
}

/// Runs `actor` (freshly reset) on `setup.robots` freshly reset robots for
/// `setup.steps` steps in `mode`, summing each robot's rewards. A robot that
/// fails is reset (and its composer with it) and keeps accumulating.
///
/// # Errors
/// [`RolloutError`] from the robots or the actor.
pub fn evaluate(
    actor: &mut dyn Actor,
    setup: &EvalSetup,
    mode: Mode,
) -> Result<EvalResult, RolloutError> {
    let mut env = AnyVecEnv::new(
        setup.env,
        setup.robots,
        setup.seed,
        setup.features,
        setup.task,
    )?;
    let n = env.len();
    if actor.len() != n {
        return Err(RolloutError::Length {
            what: "actor robots",
            expected: n,
            got: actor.len(),
        });
    }
    for i in 0..n {
        actor.reset(i);
    }
    let (a, d) = (env.action_dim(), env.feature_dim());
    let mut w = vec![0.0; n * d];
    let mut actions = vec![0.0; n * a];
    let mut sums = vec![0.0f64; n];
    let mut failed = vec![false; n];
    for _ in 0..setup.steps {
        env.task_weights(&mut w)?;
        actor.act(env.obs(), &w, mode, &mut actions)?;
        env.step(&actions)?;
        for (s, r) in sums.iter_mut().zip(env.rewards()) {
            *s += f64::from(*r);
        }
        for e in env.finished() {
            actor.reset(e.robot);
            if e.outcome.is_terminal() {
                failed[e.robot] = true;
            }
        }
    }
    let mean = sums.iter().sum::<f64>() / n as f64;
    let var = sums.iter().map(|s| (s - mean) * (s - mean)).sum::<f64>() / n as f64;
    Ok(EvalResult {
        mean_return: mean as f32,
        std_return: var.sqrt() as f32,
        failure_rate: failed.iter().filter(|f| **f).count() as f32 / n as f32,
        robots: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sfcomp_core::blob::writer::{random_model, BlobMeta};
    use sfcomp_core::blob::ModelKind;
    use sfcomp_core::nets::CompositionModel;

    /// The parallel, chunked actor gives each robot exactly what the core's
    /// Composer gives it on its own, step after step (DAC's impact state included).
    #[test]
    fn actor_equals_one_composer_per_robot() {
        let meta = BlobMeta::new(
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Regular,
        )
        .unwrap();
        let blob = random_model(&meta, 5).unwrap();
        let model = CompositionModel::<7, 2, 6>::from_bytes(&blob).unwrap();
        let n = 3 * CHUNK + 5;
        for rule in Rule::ALL {
            let mut actor = make_actor(
                Policy::Compose(rule),
                EnvId::Pointmass2d,
                FeatureSet::Regular,
                n,
                1,
                ComposeConfig::default(),
            )
            .unwrap();
            actor.load(blob.clone()).unwrap();
            let mut solo: Vec<Composer<7, 2, 6>> = vec![Composer::new(ComposeConfig::default()); n];
            let mut rng = seeded(2);
            for step in 0..3 {
                let obs: Vec<f32> = (0..n * 7).map(|_| uniform(&mut rng, -3.0, 3.0)).collect();
                let w: Vec<f32> = (0..n * 6)
                    .map(|i| if (i + step) % 3 == 0 { 1.0 } else { 0.5 })
                    .collect();
                let mut out = vec![0.0; n * 2];
                actor.act(&obs, &w, Mode::Exploit, &mut out).unwrap();
                for i in 0..n {
                    let want = solo[i]
                        .compose(
                            &model,
                            &arr(&obs[i * 7..]),
                            &arr(&w[i * 6..]),
                            rule,
                            Mode::Exploit,
                            &mut seeded(0),
                        )
                        .unwrap();
                    assert_eq!(
                        &out[i * 2..i * 2 + 2],
                        &want,
                        "{rule:?} robot {i} step {step}"
                    );
                }
                if step == 1 {
                    // Robot 7 starts a new episode.
                    actor.reset(7);
                    solo[7].reset();
                }
            }
        }
    }

    #[test]
    fn wrong_lengths_and_blobs_are_errors() {
        let mut actor = make_actor(
            Policy::Sac,
            EnvId::Pointmass2d,
            FeatureSet::Regular,
            4,
            1,
            ComposeConfig::default(),
        )
        .unwrap();
        let meta = BlobMeta::new(
            ModelKind::Composition,
            EnvId::Pointmass2d,
            FeatureSet::Regular,
        )
        .unwrap();
        assert!(matches!(
            actor.load(random_model(&meta, 1).unwrap()),
            Err(RolloutError::Blob(_))
        ));
        let mut out = vec![0.0; 8];
        assert!(matches!(
            actor.act(&[0.0; 27], &[0.0; 24], Mode::Exploit, &mut out),
            Err(RolloutError::Length { .. })
        ));
        assert!(make_actor(
            Policy::Sac,
            EnvId::Pointer2d,
            FeatureSet::Simple,
            4,
            1,
            ComposeConfig::default()
        )
        .is_err());
    }
}
