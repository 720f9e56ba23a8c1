//! `VecEnv`: N robots of one kind stepped in one call on numpy arrays.

use numpy::ndarray::{Dimension, Ix1, Ix2};
use numpy::{
    Element, IntoPyArray, PyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2,
    PyReadwriteArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use rayon::prelude::*;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError, TryLockError};

use sfcomp_core::env::{Robot, StepOutcome};
use sfcomp_core::rng::{seeded, stream, DefaultRng};
use sfcomp_core::task::{dot, FeatureMap, Preset, Weights};
use sfcomp_core::{EnvId, FeatureSet};
use sfcomp_core::{Pointer2d, Pointmass2d, Pointmass3d};

use crate::recycle::Recycled;
use crate::{env_id, feature_set, rows, value_error};

/// A float32 array of rows, and one of values, returned to Python.
type Rows<'py> = Bound<'py, PyArray2<f32>>;
type Values<'py, T> = Bound<'py, PyArray1<T>>;
/// Gymnasium's step result: observations, rewards, terminated, truncated, features.
type Transition<'py> = (
    Rows<'py>,
    Values<'py, f64>,
    Values<'py, bool>,
    Values<'py, bool>,
    Rows<'py>,
);

/// N robots of one kind, the state of a vector env.
trait Fleet: Send + Sync {
    fn w(&self) -> &[f32];
    fn set_w(&mut self, w: Vec<f32>);
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32], phi: &mut [f32]);
    fn step(&mut self, actions: &[f32], autoreset: bool, out: StepOut<'_>) -> Result<(), String>;
}

/// Where one step writes, row by row: every value of every robot is written.
struct StepOut<'a> {
    obs: &'a mut [f32],
    reward: &'a mut [f64],
    terminated: &'a mut [bool],
    truncated: &'a mut [bool],
    phi: &'a mut [f32],
}

/// A chunk of robots and their rows: slots, actions, observations, features,
/// rewards, terminated, truncated.
type Chunk<'a, Rb> = (
    &'a mut [Slot<Rb>],
    &'a [f32],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f64],
    &'a mut [bool],
    &'a mut [bool],
);

/// One robot of a fleet and what it carries between steps.
#[derive(Clone)]
struct Slot<Rb> {
    robot: Rb,
    rng: DefaultRng,
    /// Done on the last step: reset on this one (Gymnasium's next-step autoreset).
    pending: bool,
}

struct Robots<Rb, const S: usize, const A: usize> {
    slots: Vec<Slot<Rb>>,
    map: FeatureMap,
    w: Vec<f32>,
}

/// Robots per parallel work item: large enough to amortise rayon's overhead.
const CHUNK: usize = 1024;

/// The thread pool of this process. Not rayon's global pool: a process made
/// by `fork` (multiprocessing's default on Linux) inherits that pool's state
/// but not its threads, and its first parallel step waited for them forever.
/// A pool is built per process id, so a forked child builds its own.
fn pool() -> Result<Arc<rayon::ThreadPool>, String> {
    static POOL: Mutex<Option<(u32, Arc<rayon::ThreadPool>)>> = Mutex::new(None);
    let pid = std::process::id();
    let ours = |held: &Option<(u32, Arc<rayon::ThreadPool>)>| {
        held.as_ref()
            .filter(|(owner, _)| *owner == pid)
            .map(|(_, p)| Arc::clone(p))
    };
    if let Some(p) = ours(&POOL.lock().unwrap_or_else(PoisonError::into_inner)) {
        return Ok(p);
    }
    // Built with the lock released: a fork from another thread meanwhile
    // finds it free (a child that inherits a held lock waits on it forever).
    let p = Arc::new(
        rayon::ThreadPoolBuilder::new()
            .thread_name(|i| format!("sfcomp-vecenv-{i}"))
            .build()
            .map_err(|e| format!("cannot start the vector env's threads: {e}"))?,
    );
    let mut held = POOL.lock().unwrap_or_else(PoisonError::into_inner);
    // Another thread of this process built one first: that one serves.
    if let Some(first) = ours(&held) {
        return Ok(first);
    }
    // The parent's pool is left as it is: its threads are not in this process,
    // and dropping it would signal them.
    if let Some(old) = held.replace((pid, Arc::clone(&p))) {
        std::mem::forget(old);
    }
    Ok(p)
}

impl<Rb: Robot<S, A> + Send + Sync, const S: usize, const A: usize> Robots<Rb, S, A> {
    fn new(n: usize, map: FeatureMap, w: Vec<f32>) -> Self {
        let slots = (0..n as u64)
            .map(|i| Slot {
                robot: Rb::default(),
                rng: stream(0, i),
                pending: false,
            })
            .collect();
        Self { slots, map, w }
    }
}

/// Observation and features of one robot into its rows.
fn observe<Rb: Robot<S, A>, const S: usize, const A: usize>(
    map: &FeatureMap,
    robot: &Rb,
    obs: &mut [f32],
    phi: &mut [f32],
) {
    let o = robot.observe();
    obs.copy_from_slice(&o);
    // The observation has the robot's own length: phi cannot fail.
    let _ = map.phi(&o, phi);
}

impl<Rb: Robot<S, A> + Send + Sync, const S: usize, const A: usize> Fleet for Robots<Rb, S, A> {
    fn w(&self) -> &[f32] {
        &self.w
    }

    fn set_w(&mut self, w: Vec<f32>) {
        self.w = w;
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32], phi: &mut [f32]) {
        let d = self.map.dim();
        let map = &self.map;
        for (i, ((slot, obs), phi)) in self
            .slots
            .iter_mut()
            .zip(obs.chunks_exact_mut(S))
            .zip(phi.chunks_exact_mut(d))
            .enumerate()
        {
            // Robot i of a seeded reset draws from `seed + i`, as Gymnasium's
            // vector envs seed their sub-environments.
            if let Some(s) = seed {
                slot.rng = seeded(s.wrapping_add(i as u64));
            }
            slot.robot.reset(&mut slot.rng);
            slot.pending = false;
            observe::<Rb, S, A>(map, &slot.robot, obs, phi);
        }
    }

    fn step(&mut self, actions: &[f32], autoreset: bool, out: StepOut<'_>) -> Result<(), String> {
        // Every action checked before any robot moves: an error changes
        // nothing. A robot that autoresets in this step ignores its action,
        // as Gymnasium's vector envs do, so its action is not checked.
        let bad = self
            .slots
            .iter()
            .zip(actions.chunks_exact(A))
            .enumerate()
            .filter(|(_, (slot, _))| !(autoreset && slot.pending))
            .find_map(|(i, (_, a))| a.iter().position(|x| !x.is_finite()).map(|k| (i, k)));
        if let Some((i, k)) = bad {
            let e = sfcomp_core::env::EnvError::NonFiniteAction { index: k };
            return Err(format!("robot {i}: {e}"));
        }
        let d = self.map.dim();
        let (map, w) = (&self.map, &self.w[..]);
        let step_chunk =
            |(slots, actions, obs, phi, reward, terminated, truncated): Chunk<'_, Rb>| {
                for (j, slot) in slots.iter_mut().enumerate() {
                    let (o, p) = (&mut obs[j * S..(j + 1) * S], &mut phi[j * d..(j + 1) * d]);
                    if autoreset && slot.pending {
                        slot.robot.reset(&mut slot.rng);
                        slot.pending = false;
                        observe::<Rb, S, A>(map, &slot.robot, o, p);
                        (reward[j], terminated[j], truncated[j]) = (0.0, false, false);
                        continue;
                    }
                    let mut a = [0.0; A];
                    a.copy_from_slice(&actions[j * A..(j + 1) * A]);
                    // Checked finite above: the step cannot fail.
                    let outcome = slot.robot.step(&a).unwrap_or(StepOutcome::Running);
                    observe::<Rb, S, A>(map, &slot.robot, o, p);
                    reward[j] = reward_of(p, w);
                    terminated[j] = outcome == StepOutcome::Failure;
                    truncated[j] = outcome == StepOutcome::Timeout;
                    slot.pending = outcome.is_done();
                }
            };
        // One chunk steps on the calling thread: no pool to start or wait on.
        if self.slots.len() <= CHUNK {
            step_chunk((
                &mut self.slots,
                actions,
                out.obs,
                out.phi,
                out.reward,
                out.terminated,
                out.truncated,
            ));
            return Ok(());
        }
        pool()?.install(|| {
            (
                self.slots.par_chunks_mut(CHUNK),
                actions.par_chunks(CHUNK * A),
                out.obs.par_chunks_mut(CHUNK * S),
                out.phi.par_chunks_mut(CHUNK * d),
                out.reward.par_chunks_mut(CHUNK),
                out.terminated.par_chunks_mut(CHUNK),
                out.truncated.par_chunks_mut(CHUNK),
            )
                .into_par_iter()
                .for_each(step_chunk);
        });
        Ok(())
    }
}

/// `phi . w`: the f32 sum the trainer computes, or, where that overflows
/// (weights near f32's largest), the same sum in f64.
fn reward_of(phi: &[f32], w: &[f32]) -> f64 {
    match dot(phi, w) {
        Ok(r) if r.is_finite() => f64::from(r),
        _ => phi
            .iter()
            .zip(w)
            .map(|(&p, &w)| f64::from(p) * f64::from(w))
            .sum(),
    }
}

/// The most robots a vector env holds (the trainer's limit); the package
/// checks `num_envs` against it as `_core.MAX_ROBOTS`.
pub(crate) const MAX_ROBOTS: usize = 1 << 24;

/// `n` robots of `env` with feature set `features` and task `w` (a preset
/// name: train, eval-nav, eval-hov, single; or one weight per feature).
#[pyclass(module = "sfcomp._core", frozen)]
pub struct VecEnv {
    env: EnvId,
    features: FeatureSet,
    dim: usize,
    num_envs: usize,
    autoreset: bool,
    /// What a call changes. A step runs without the GIL, so another thread
    /// can call in meanwhile: it is refused by name (see [`VecEnv::state`])
    /// rather than meeting pyo3's borrow error, and the getters above need
    /// no lock at all.
    state: Mutex<State>,
}

/// The robots and the arrays they write.
struct State {
    fleet: Box<dyn Fleet>,
    out: Outputs,
}

/// The arrays a step or reset returns, recycled between calls.
struct Outputs {
    obs: Recycled<f32, Ix2>,
    phi: Recycled<f32, Ix2>,
    reward: Recycled<f64, Ix1>,
    terminated: Recycled<bool, Ix1>,
    truncated: Recycled<bool, Ix1>,
}

fn weights(env: EnvId, set: FeatureSet, task: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
    let w = if let Ok(name) = task.extract::<String>() {
        let preset = Preset::from_name(&name).ok_or_else(|| {
            value_error(format!(
                "unknown task preset `{name}` (expected train, eval-nav, eval-hov or single, or one weight per feature)"
            ))
        })?;
        Weights::preset(env, set, preset).map_err(|e| value_error(e.to_string()))?
    } else {
        // Bytes are a sequence of small integers to pyo3: a bytearray(6)
        // would be six zero weights.
        for (is, kind) in [
            (task.is_instance_of::<pyo3::types::PyBytes>(), "bytes"),
            (
                task.is_instance_of::<pyo3::types::PyByteArray>(),
                "a bytearray",
            ),
            (
                task.is_instance_of::<pyo3::types::PyMemoryView>(),
                "a memoryview",
            ),
        ] {
            if is {
                return Err(value_error(format!(
                    "task must be a preset name or a sequence of floats, not {kind}"
                )));
            }
        }
        // As given (Python floats are f64): 1e39 is finite there, not in f32.
        let given: Vec<f64> = task.extract().map_err(|_| {
            // The first weight that is no float, where the task is a sequence.
            let bad = task.try_iter().ok().and_then(|items| {
                items
                    .enumerate()
                    .find(|(_, v)| v.as_ref().map_or(true, |v| v.extract::<f64>().is_err()))
                    .map(|(i, v)| {
                        let shown = v
                            .and_then(|v| v.repr())
                            .map_or("?".into(), |r| r.to_string());
                        format!(": weight {i} is {}", crate::clip(&shown, 60))
                    })
            });
            value_error(format!(
                "task must be a preset name or a sequence of floats{}",
                bad.unwrap_or_default()
            ))
        })?;
        if let Some(i) = given.iter().position(|v| !v.is_finite()) {
            return Err(value_error(format!(
                "task weight {i} is {}: every weight must be finite",
                given[i]
            )));
        }
        if let Some(i) = given.iter().position(|v| v.abs() > f64::from(f32::MAX)) {
            return Err(value_error(format!(
                "task weight {i} is {:e}, beyond float32's range (at most {:e} in magnitude)",
                given[i],
                f32::MAX
            )));
        }
        let values: Vec<f32> = given.iter().map(|&v| v as f32).collect();
        Weights::from_slice(&values).map_err(|e| value_error(e.to_string()))?
    };
    let d = FeatureMap::new(env, set)
        .map_err(|e| value_error(e.to_string()))?
        .dim();
    if w.as_slice().len() != d {
        return Err(value_error(format!(
            "task has {} weights, the {} features of {} have {d}",
            w.as_slice().len(),
            set.name(),
            env.name()
        )));
    }
    Ok(w.as_slice().to_vec())
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (env, num_envs, features="regular", task=None, autoreset=true))]
    fn new(
        env: &str,
        num_envs: usize,
        features: &str,
        task: Option<&Bound<'_, PyAny>>,
        autoreset: bool,
    ) -> PyResult<Self> {
        let env = env_id(env)?;
        let set = feature_set(features)?;
        let map = FeatureMap::new(env, set).map_err(|e| value_error(e.to_string()))?;
        if num_envs == 0 || num_envs > MAX_ROBOTS {
            return Err(value_error(format!(
                "num_envs must be between 1 and {MAX_ROBOTS}, got {num_envs}"
            )));
        }
        let w = match task {
            Some(t) => weights(env, set, t)?,
            None => Weights::preset(env, set, Preset::Train)
                .map_err(|e| value_error(e.to_string()))?
                .as_slice()
                .to_vec(),
        };
        let fleet: Box<dyn Fleet> = match env {
            EnvId::Pointmass2d => Box::new(Robots::<Pointmass2d, 7, 2>::new(num_envs, map, w)),
            EnvId::Pointer2d => Box::new(Robots::<Pointer2d, 10, 2>::new(num_envs, map, w)),
            EnvId::Pointmass3d => Box::new(Robots::<Pointmass3d, 10, 3>::new(num_envs, map, w)),
        };
        Ok(Self {
            env,
            features: set,
            dim: map.dim(),
            num_envs,
            autoreset,
            state: Mutex::new(State {
                fleet,
                out: Outputs {
                    obs: Recycled::new(),
                    phi: Recycled::new(),
                    reward: Recycled::new(),
                    terminated: Recycled::new(),
                    truncated: Recycled::new(),
                },
            }),
        })
    }

    /// Number of robots.
    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    /// Observation size S.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.env.obs_dim()
    }
    /// Action size A.
    #[getter]
    fn action_dim(&self) -> usize {
        self.env.action_dim()
    }
    /// Feature dimension d.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.dim
    }
    /// The robot's name.
    #[getter]
    fn env(&self) -> &'static str {
        self.env.name()
    }
    /// The feature set's name.
    #[getter]
    fn features(&self) -> &'static str {
        self.features.name()
    }
    /// The task weights (float32, length d).
    #[getter]
    fn task<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        Ok(self.state()?.fleet.w().to_vec().into_pyarray(py))
    }

    /// A new task for the next steps: a preset name or d weights.
    fn set_task(&self, task: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = weights(self.env, self.features, task)?;
        // The fleet holds the task: it computes the rewards.
        self.state()?.fleet.set_w(w);
        Ok(())
    }

    /// Every robot drawn afresh (robot i from `seed + i` when seeded, else
    /// from its own stream): observations `(n, S)` and features `(n, d)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&self, py: Python<'py>, seed: Option<u64>) -> PyResult<(Rows<'py>, Rows<'py>)> {
        let state = &mut *self.state()?;
        let (n, s, d) = (self.num_envs, self.env.obs_dim(), self.dim);
        let obs = state.out.obs.take(py, Ix2(n, s));
        let phi = state.out.phi.take(py, Ix2(n, d));
        {
            let (mut o, mut p) = (writable(&obs)?, writable(&phi)?);
            state
                .fleet
                .reset(seed, slice_mut(&mut o)?, slice_mut(&mut p)?);
        }
        Ok((obs, phi))
    }

    /// One control step of every robot under `actions` (`(n, A)` float32):
    /// observations, rewards `phi . w`, terminated (failure), truncated
    /// (500 steps), features. With autoreset a robot done on one step is
    /// reset on the next (its action is not used; reward 0).
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Transition<'py>> {
        let n = self.num_envs;
        let (s, a, d) = (self.env.obs_dim(), self.env.action_dim(), self.dim);
        if actions.shape()[0] != n {
            return Err(value_error(format!(
                "actions has {} rows, expected one per robot ({n})",
                actions.shape()[0]
            )));
        }
        // A copy: the step runs without the GIL, while Python code could
        // write into the caller's array between the check and the use.
        let acts = rows("actions", &actions, a)?.to_vec();
        let state = &mut *self.state()?;
        let out = &mut state.out;
        let obs = out.obs.take(py, Ix2(n, s));
        let phi = out.phi.take(py, Ix2(n, d));
        let reward = out.reward.take(py, Ix1(n));
        let terminated = out.terminated.take(py, Ix1(n));
        let truncated = out.truncated.take(py, Ix1(n));
        {
            let (mut o, mut p) = (writable(&obs)?, writable(&phi)?);
            let (mut r, mut te, mut tr) = (
                writable(&reward)?,
                writable(&terminated)?,
                writable(&truncated)?,
            );
            let rows = StepOut {
                obs: slice_mut(&mut o)?,
                reward: slice_mut(&mut r)?,
                terminated: slice_mut(&mut te)?,
                truncated: slice_mut(&mut tr)?,
                phi: slice_mut(&mut p)?,
            };
            let autoreset = self.autoreset;
            let fleet = &mut state.fleet;
            py.detach(|| fleet.step(&acts, autoreset, rows))
                .map_err(value_error)?;
        }
        Ok((obs, reward, terminated, truncated, phi))
    }
}

impl VecEnv {
    /// The robots and their arrays, for one call; refused while another
    /// thread's call has them (a step of many robots runs without the GIL).
    fn state(&self) -> PyResult<MutexGuard<'_, State>> {
        self.state.try_lock().map_err(|e| match e {
            TryLockError::WouldBlock => PyRuntimeError::new_err(
                "this vector env is in use by another thread (a step or reset runs there): \
                 an env serves one thread at a time; make one env per thread",
            ),
            // Only a panic inside a call poisons it, and pyo3 raised that.
            TryLockError::Poisoned(_) => PyRuntimeError::new_err(
                "this vector env is broken by an earlier internal error; make a new one",
            ),
        })
    }
}

/// A recycled array, borrowed for writing.
fn writable<'py, T: Element, D: Dimension>(
    a: &Bound<'py, PyArray<T, D>>,
) -> PyResult<PyReadwriteArray<'py, T, D>> {
    a.try_readwrite()
        .map_err(|e| value_error(format!("output array in use: {e}")))
}

fn slice_mut<'a, T: Element, D: Dimension>(
    a: &'a mut PyReadwriteArray<'_, T, D>,
) -> PyResult<&'a mut [T]> {
    a.as_slice_mut()
        .map_err(|e| value_error(format!("output array not contiguous: {e}")))
}
