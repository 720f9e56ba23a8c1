//! `sfcomp._core`: the Rust half of the Python package. Two classes, both thin
//! over sfcomp-core (the package's Python modules wrap them for Gymnasium):
//!
//! - [`VecEnv`]: N robots of one kind with a feature set and task weights,
//!   stepped in one call on numpy arrays (reward `phi . w`, `phi` returned).
//! - [`Model`]: a blob, acting through the core's `Policy` on rows of
//!   observations, for every rule and for SAC blobs, exactly as `sfcomp act`.
//!
//! Every input is checked here: arrays must be C-contiguous `float32` of the
//! stated shape, and NaN or infinity is refused with the core's message (a
//! `ValueError` in Python), never a panic.
#![forbid(unsafe_code)]

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use rayon::prelude::*;

use sfcomp_core::blob::OwnedBlob;
use sfcomp_core::env::{Robot, StepOutcome};
use sfcomp_core::rng::{seeded, stream, DefaultRng};
use sfcomp_core::task::{dot, FeatureMap, Preset, Weights};
use sfcomp_core::{with_shape, Agent, ComposeConfig, EnvId, FeatureSet, Mode, Policy, Rule, Shape};
use sfcomp_core::{Pointer2d, Pointmass2d, Pointmass3d};

/// A float32 array of rows, and one of values, returned to Python.
type Rows<'py> = Bound<'py, PyArray2<f32>>;
type Values<'py, T> = Bound<'py, PyArray1<T>>;
/// Gymnasium's step result: observations, rewards, terminated, truncated, features.
type Transition<'py> = (
    Rows<'py>,
    Values<'py, f32>,
    Values<'py, bool>,
    Values<'py, bool>,
    Rows<'py>,
);

fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

fn env_id(name: &str) -> PyResult<EnvId> {
    EnvId::from_name(&name.to_ascii_lowercase()).ok_or_else(|| {
        value_error(format!(
            "unknown robot `{name}` (expected pointmass2d, pointer2d or pointmass3d)"
        ))
    })
}

fn feature_set(name: &str) -> PyResult<FeatureSet> {
    FeatureSet::from_name(name).ok_or_else(|| {
        value_error(format!(
            "unknown feature set `{name}` (expected simple, regular or augment)"
        ))
    })
}

/// Rows of a C-contiguous `float32` array with `cols` columns.
fn rows<'a>(what: &str, a: &'a PyReadonlyArray2<'_, f32>, cols: usize) -> PyResult<&'a [f32]> {
    let shape = a.shape();
    if shape[1] != cols {
        return Err(value_error(format!(
            "{what} has {} columns, expected {cols}",
            shape[1]
        )));
    }
    a.as_slice()
        .map_err(|_| value_error(format!("{what} must be C-contiguous")))
}

/// N robots of one kind, the state of a vector env.
trait Fleet: Send + Sync {
    fn len(&self) -> usize;
    fn set_w(&mut self, w: Vec<f32>);
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32], phi: &mut [f32]);
    fn step(&mut self, actions: &[f32], autoreset: bool, out: &mut StepOut) -> Result<(), String>;
}

struct StepOut {
    obs: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    phi: Vec<f32>,
}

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
    fn len(&self) -> usize {
        self.slots.len()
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

    fn step(&mut self, actions: &[f32], autoreset: bool, out: &mut StepOut) -> Result<(), String> {
        // Every action checked before any robot moves: an error changes nothing.
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            let e = sfcomp_core::env::EnvError::NonFiniteAction { index: k % A };
            return Err(format!("robot {}: {e}", k / A));
        }
        let d = self.map.dim();
        let (map, w) = (&self.map, &self.w[..]);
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
            .for_each(
                |(slots, actions, obs, phi, reward, terminated, truncated)| {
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
                        reward[j] = dot(p, w).unwrap_or(f32::NAN);
                        terminated[j] = outcome == StepOutcome::Failure;
                        truncated[j] = outcome == StepOutcome::Timeout;
                        slot.pending = outcome.is_done();
                    }
                },
            );
        Ok(())
    }
}

/// `n` robots of `env` with feature set `features` and task `w` (a preset
/// name: train, eval-nav, eval-hov, single; or one weight per feature).
#[pyclass(module = "sfcomp._core")]
pub struct VecEnv {
    fleet: Box<dyn Fleet>,
    env: EnvId,
    features: FeatureSet,
    dim: usize,
    w: Vec<f32>,
    autoreset: bool,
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
        let values: Vec<f32> = task
            .extract()
            .map_err(|_| value_error("task must be a preset name or a sequence of floats"))?;
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(value_error(format!(
                "task weight {i} is {}: every weight must be finite",
                values[i]
            )));
        }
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
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        let w = match task {
            Some(t) => weights(env, set, t)?,
            None => Weights::preset(env, set, Preset::Train)
                .map_err(|e| value_error(e.to_string()))?
                .as_slice()
                .to_vec(),
        };
        let fleet: Box<dyn Fleet> = match env {
            EnvId::Pointmass2d => {
                Box::new(Robots::<Pointmass2d, 7, 2>::new(num_envs, map, w.clone()))
            }
            EnvId::Pointer2d => Box::new(Robots::<Pointer2d, 10, 2>::new(num_envs, map, w.clone())),
            EnvId::Pointmass3d => {
                Box::new(Robots::<Pointmass3d, 10, 3>::new(num_envs, map, w.clone()))
            }
        };
        Ok(Self {
            fleet,
            env,
            features: set,
            dim: map.dim(),
            w,
            autoreset,
        })
    }

    /// Number of robots.
    #[getter]
    fn num_envs(&self) -> usize {
        self.fleet.len()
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
    fn task<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        self.w.clone().into_pyarray(py)
    }

    /// A new task for the next steps: a preset name or d weights.
    fn set_task(&mut self, task: &Bound<'_, PyAny>) -> PyResult<()> {
        let w = weights(self.env, self.features, task)?;
        // The fleet keeps its own copy: it computes the rewards.
        self.fleet.set_w(w.clone());
        self.w = w;
        Ok(())
    }

    /// Every robot drawn afresh (robot i from `seed + i` when seeded, else
    /// from its own stream): observations `(n, S)` and features `(n, d)`.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
    ) -> PyResult<(Rows<'py>, Rows<'py>)> {
        let n = self.fleet.len();
        let (s, d) = (self.env.obs_dim(), self.dim);
        let mut obs = vec![0.0; n * s];
        let mut phi = vec![0.0; n * d];
        self.fleet.reset(seed, &mut obs, &mut phi);
        Ok((to_2d(py, obs, n, s)?, to_2d(py, phi, n, d)?))
    }

    /// One control step of every robot under `actions` (`(n, A)` float32):
    /// observations, rewards `phi . w`, terminated (failure), truncated
    /// (500 steps), features. With autoreset a robot done on one step is
    /// reset on the next (its action is not used; reward 0).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Transition<'py>> {
        let n = self.fleet.len();
        let (s, a, d) = (self.env.obs_dim(), self.env.action_dim(), self.dim);
        if actions.shape()[0] != n {
            return Err(value_error(format!(
                "actions has {} rows, expected one per robot ({n})",
                actions.shape()[0]
            )));
        }
        let acts = rows("actions", &actions, a)?;
        let mut out = StepOut {
            obs: vec![0.0; n * s],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            phi: vec![0.0; n * d],
        };
        let autoreset = self.autoreset;
        let fleet = &mut self.fleet;
        py.detach(|| fleet.step(acts, autoreset, &mut out))
            .map_err(value_error)?;
        Ok((
            to_2d(py, out.obs, n, s)?,
            out.reward.into_pyarray(py),
            out.terminated.into_pyarray(py),
            out.truncated.into_pyarray(py),
            to_2d(py, out.phi, n, d)?,
        ))
    }
}

fn to_2d<'py>(
    py: Python<'py>,
    v: Vec<f32>,
    n: usize,
    c: usize,
) -> PyResult<Bound<'py, PyArray2<f32>>> {
    Array2::from_shape_vec((n, c), v)
        .map(|a| a.into_pyarray(py))
        .map_err(|e| value_error(e.to_string()))
}

/// A blob, ready to act: `act(obs, w, rule, mode, seed)`.
#[pyclass(module = "sfcomp._core")]
pub struct Model {
    blob: OwnedBlob,
    shape: Shape,
}

#[pymethods]
impl Model {
    /// The blob in `bytes`, validated by the core's loader.
    #[new]
    fn new(bytes: &[u8]) -> PyResult<Self> {
        let blob = OwnedBlob::parse(bytes).map_err(|e| value_error(e.to_string()))?;
        let h = blob.blob().header().clone();
        let shape = Shape::of(h.env, h.features).ok_or_else(|| {
            value_error(format!(
                "no model shape for {} with {} features",
                h.env.name(),
                h.features.name()
            ))
        })?;
        Ok(Self { blob, shape })
    }

    /// The robot's name.
    #[getter]
    fn env(&self) -> &'static str {
        self.shape.env().name()
    }
    /// The feature set's name.
    #[getter]
    fn features(&self) -> &'static str {
        self.shape.features().name()
    }
    /// `composition` or `sac`.
    #[getter]
    fn kind(&self) -> &'static str {
        self.blob.blob().header().kind.name()
    }
    /// Observation size S.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.shape.obs_dim()
    }
    /// Action size A.
    #[getter]
    fn action_dim(&self) -> usize {
        self.shape.action_dim()
    }
    /// Feature dimension d.
    #[getter]
    fn feature_dim(&self) -> usize {
        self.shape.feature_dim()
    }

    /// Actions `(n, A)` for observations `(n, S)` and tasks `(n, d)` (one row
    /// per observation, or one row for all), each row a fresh robot, as
    /// `sfcomp act` computes them (row i explores with the core's stream
    /// `(seed, i)`). `rule`: sfgpi, msf, sfcpi, dac, dacgpi; none (or `sac`)
    /// for SAC blobs. `mode`: exploit or explore.
    #[pyo3(signature = (obs, w, rule=None, mode="exploit", seed=0, reference_compat=false))]
    // One parameter per Python keyword argument.
    #[allow(clippy::too_many_arguments)]
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        w: PyReadonlyArray2<'py, f32>,
        rule: Option<&str>,
        mode: &str,
        seed: u64,
        reference_compat: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let rule = match rule {
            None | Some("sac") => None,
            Some(r) => Some(Rule::from_name(r).ok_or_else(|| {
                value_error(format!(
                    "unknown rule `{r}` (expected sfgpi, msf, sfcpi, dac, dacgpi, or sac)"
                ))
            })?),
        };
        let mode = match mode {
            "exploit" => Mode::Exploit,
            "explore" => Mode::Explore,
            m => {
                return Err(value_error(format!(
                    "unknown mode `{m}` (expected exploit or explore)"
                )))
            }
        };
        let (s, a, d) = (
            self.shape.obs_dim(),
            self.shape.action_dim(),
            self.shape.feature_dim(),
        );
        let n = obs.shape()[0];
        let o = rows("obs", &obs, s)?;
        let wrows = w.shape()[0];
        if wrows != 1 && wrows != n {
            return Err(value_error(format!(
                "w has {wrows} rows, expected 1 or one per observation ({n})"
            )));
        }
        let wv = rows("w", &w, d)?;
        let blob = self.blob.blob();
        let config = ComposeConfig { reference_compat };
        let actions = py
            .detach(|| {
                with_shape!(self.shape, |S, A, D, Rb| {
                    let policy =
                        Policy::<S, A, D>::from_blob(&blob, rule).map_err(|e| e.to_string())?;
                    let mut out = Vec::with_capacity(n * A);
                    for i in 0..n {
                        let mut x = [0.0; S];
                        x.copy_from_slice(&o[i * S..(i + 1) * S]);
                        let r = if wrows == 1 { 0 } else { i };
                        let mut t = [0.0; D];
                        t.copy_from_slice(&wv[r * D..(r + 1) * D]);
                        let mut agent = Agent::new(policy, config);
                        let mut rng = stream(seed, i as u64);
                        let act = agent
                            .act(&x, &t, mode, &mut rng)
                            .map_err(|e| format!("row {i}: {e}"))?;
                        out.extend_from_slice(&act);
                    }
                    Ok::<_, String>(out)
                })
            })
            .map_err(value_error)?;
        to_2d(py, actions, n, a)
    }
}

/// The extension module.
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<VecEnv>()?;
    m.add_class::<Model>()?;
    m.add("__core_version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
