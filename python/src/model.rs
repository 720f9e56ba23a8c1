//! `Model`: a blob acting through the core's `Policy`, row by row.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

use sfcomp_core::blob::OwnedBlob;
use sfcomp_core::rng::stream;
use sfcomp_core::{with_shape, Agent, ComposeConfig, Mode, ModelKind, Policy, Rule, Shape};

use crate::{rows, value_error};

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
        // The networks bound once here: a blob whose header parses but whose
        // tensors do not make its networks (a renamed or missing tensor) is
        // refused at load, not at every `act`. The rule does not change which
        // networks a composition model binds.
        let rule = (h.kind == ModelKind::Composition).then_some(Rule::SfGpi);
        let bound = with_shape!(shape, |S, A, D, Rb| Policy::<S, A, D>::from_blob(
            &blob.blob(),
            rule
        )
        .map(|_| ()));
        bound.map_err(|e| value_error(e.to_string()))?;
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
        // Copies: the GIL is released while they are read, and another
        // thread could write the caller's arrays meanwhile.
        let o = rows("obs", &obs, s)?.to_vec();
        let wrows = w.shape()[0];
        if wrows != 1 && wrows != n {
            return Err(value_error(format!(
                "w has {wrows} rows, expected 1 or one per observation ({n})"
            )));
        }
        let wv = rows("w", &w, d)?.to_vec();
        let blob = self.blob.blob();
        let config = ComposeConfig { reference_compat };
        // In chunks, with Python's signals checked between them: a Ctrl-C
        // stops a call of millions of rows within a chunk, not at its end.
        const CHUNK: usize = 4096;
        let mut actions = Vec::with_capacity(n * a);
        let mut start = 0;
        loop {
            let end = (start + CHUNK).min(n);
            let out = &mut actions;
            py.detach(|| {
                with_shape!(self.shape, |S, A, D, Rb| {
                    let policy =
                        Policy::<S, A, D>::from_blob(&blob, rule).map_err(|e| e.to_string())?;
                    for i in start..end {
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
                    Ok::<_, String>(())
                })
            })
            .map_err(value_error)?;
            py.check_signals()?;
            start = end;
            if start >= n {
                break;
            }
        }
        to_2d(py, actions, n, a)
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
