//! Checkpoints: everything needed to continue a run, in safetensors files.
//!
//! `checkpoint/state.safetensors` holds, as f32 tensors: the online networks
//! under their blob names (`policy.*`, `sf1.SF.*` / `critic1.Q.*`, ...), the
//! target twins (`target.` + name), `log_alpha`, and the Adam moments of every
//! parameter (`adam.<sf|policy|alpha>.<m|v>.` + name); its metadata holds the
//! counters ([`TrainState`], JSON under `state`) and the Adam step counts.
//! `checkpoint/buffer.safetensors` (optional) holds the replay buffer's arrays.
//! Files are written to a temporary name and renamed, so a checkpoint on disk
//! is always complete (an interrupted save leaves the previous one).

use crate::learning::adam::Adam;
use crate::learning::learner::Learner;
use crate::learning::nets::values;
use crate::running::buffer::ReplayBuffer;
use candle_core::Var;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sfcomp_core::blob::ModelKind;
use std::collections::HashMap;
use thiserror::Error;

/// `(name, PyTorch shape, row-major values)`.
pub type Named = (String, Vec<usize>, Vec<f32>);
use std::path::{Path, PathBuf};

/// Identifies the file layout.
pub const FORMAT: &str = "sfcomp-checkpoint-1";

/// The run's counters at the time of a checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Vector steps taken.
    pub steps: u64,
    /// Robot-steps taken (`steps * robots`).
    pub robot_steps: u64,
    /// Learner updates done.
    pub updates: u64,
    /// Evaluations done.
    pub evals: u64,
    /// Seconds of training so far (over all sessions of the run).
    pub wall_secs: f64,
    /// Times the run was resumed.
    pub resumes: u64,
    /// Best evaluation return so far.
    pub best_eval: Option<f32>,
}

/// Why a checkpoint could not be written or read.
#[derive(Debug, Error)]
pub enum CheckpointError {
    /// File system.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// safetensors encoding or decoding.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Safetensors(PathBuf, #[source] safetensors::SafeTensorError),
    /// A safetensors file that is not one of this trainer's checkpoints.
    #[error("checkpoint {}: not an {FORMAT} file", .0.display())]
    NotACheckpoint(PathBuf),
    /// The training state in the metadata could not be encoded or decoded.
    #[error("checkpoint {}: state: {}", .0.display(), .1)]
    State(PathBuf, #[source] serde_json::Error),
    /// The optimisers' step counts are missing from the metadata.
    #[error("checkpoint {}: adam_steps missing", .0.display())]
    AdamStepsMissing(PathBuf),
    /// A tensor of the networks is not in the file.
    #[error("checkpoint does not fit this run: tensor `{0}` is missing")]
    TensorMissing(String),
    /// A tensor with another size than the networks'.
    #[error("checkpoint does not fit this run: tensor `{name}` has {got} values, the networks need {need}")]
    TensorSize {
        /// The tensor.
        name: String,
        /// Values in the file.
        got: usize,
        /// Values the networks have.
        need: usize,
    },
    /// An array of the replay buffer is not in the file.
    #[error("checkpoint does not fit this run: buffer array `{0}` is missing")]
    BufferArrayMissing(String),
    /// The saved buffer does not fit this run's buffer.
    #[error("checkpoint does not fit this run: {0}")]
    Buffer(#[from] crate::running::buffer::BufferError),
    /// candle.
    #[error("checkpoint: {0}")]
    Candle(#[from] candle_core::Error),
}

/// Writes `bytes` to `path` atomically (temporary file, then rename).
///
/// # Errors
/// [`CheckpointError::Io`].
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    let io = |e| CheckpointError::Io(path.to_path_buf(), e);
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

fn to_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn from_bytes(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// The directory of a run's checkpoint.
pub fn dir(run: &Path) -> PathBuf {
    run.join("checkpoint")
}

/// True if the run folder holds a checkpoint.
pub fn exists(run: &Path) -> bool {
    dir(run).join("state.safetensors").is_file()
}

fn sf_names(kind: ModelKind, learner: &Learner) -> Vec<String> {
    let prefixes = match kind {
        ModelKind::Composition => ["sf1.SF.", "sf2.SF."],
        ModelKind::Sac => ["critic1.Q.", "critic2.Q."],
    };
    learner
        .sf
        .nets
        .iter()
        .zip(prefixes)
        .flat_map(|(n, p)| n.named(p).into_iter().map(|(s, _)| s))
        .collect()
}

fn policy_names(learner: &Learner) -> Vec<String> {
    learner.policy.named().into_iter().map(|(s, _)| s).collect()
}

/// Every tensor of the checkpoint: `(name, shape, values)`.
fn tensors(kind: ModelKind, l: &Learner) -> Result<Vec<Named>, CheckpointError> {
    let mut out = Vec::new();
    let pn = policy_names(l);
    let sn = sf_names(kind, l);
    let push_vars = |out: &mut Vec<_>,
                     names: &[String],
                     vars: &[&Var],
                     prefix: &str|
     -> Result<(), CheckpointError> {
        for (n, v) in names.iter().zip(vars) {
            out.push((format!("{prefix}{n}"), v.dims().to_vec(), values(v)?));
        }
        Ok(())
    };
    push_vars(&mut out, &pn, &l.policy.vars(), "")?;
    push_vars(&mut out, &sn, &l.sf.vars(), "")?;
    push_vars(&mut out, &sn, &l.sf_target.vars(), "target.")?;
    out.push((
        "log_alpha".into(),
        vec![l.log_alpha.len()],
        l.log_alpha.clone(),
    ));
    let moments = |out: &mut Vec<_>, group: &str, names: &[String], opt: &Adam| {
        for (i, n) in names.iter().enumerate() {
            let (m, v) = (opt.m[i].clone(), opt.v[i].clone());
            out.push((format!("adam.{group}.m.{n}"), vec![m.len()], m));
            out.push((format!("adam.{group}.v.{n}"), vec![v.len()], v));
        }
    };
    moments(&mut out, "sf", &sn, &l.opt_sf);
    moments(&mut out, "policy", &pn, &l.opt_policy);
    moments(&mut out, "alpha", &["log_alpha".to_string()], &l.opt_alpha);
    Ok(out)
}

fn serialize(
    tensors: &[(String, Vec<usize>, Vec<u8>)],
    meta: HashMap<String, String>,
    path: &Path,
) -> Result<Vec<u8>, CheckpointError> {
    let views = tensors
        .iter()
        .map(|(n, s, b)| {
            TensorView::new(Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| CheckpointError::Safetensors(path.to_path_buf(), e))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::tensor::serialize(views, Some(meta))
        .map_err(|e| CheckpointError::Safetensors(path.to_path_buf(), e))
}

/// Saves the learner (networks, targets, temperatures, optimisers), the counters
/// and, if given, the replay buffer into `run/checkpoint/`.
///
/// # Errors
/// [`CheckpointError`].
pub fn save(
    run: &Path,
    kind: ModelKind,
    learner: &Learner,
    state: &TrainState,
    buffer: Option<&ReplayBuffer>,
) -> Result<(), CheckpointError> {
    let d = dir(run);
    let path = d.join("state.safetensors");
    let ts: Vec<(String, Vec<usize>, Vec<u8>)> = tensors(kind, learner)?
        .into_iter()
        .map(|(n, s, v)| (n, s, to_bytes(&v)))
        .collect();
    let mut meta = HashMap::new();
    meta.insert("format".into(), FORMAT.into());
    meta.insert(
        "state".into(),
        serde_json::to_string(state).map_err(|e| CheckpointError::State(path.clone(), e))?,
    );
    meta.insert(
        "adam_steps".into(),
        format!(
            "{},{},{}",
            learner.opt_sf.t, learner.opt_policy.t, learner.opt_alpha.t
        ),
    );
    meta.insert("learner_updates".into(), learner.updates.to_string());
    let bytes = serialize(&ts, meta.clone(), &path)?;
    if let Some(b) = buffer {
        let bpath = d.join("buffer.safetensors");
        let arrays = b.arrays();
        let ts: Vec<(String, Vec<usize>, Vec<u8>)> = arrays
            .iter()
            .map(|(n, v, w)| ((*n).to_string(), vec![v.len() / w.max(&1), *w], to_bytes(v)))
            .collect();
        let mut bm = HashMap::new();
        bm.insert("format".into(), FORMAT.into());
        bm.insert("position".into(), b.position().to_string());
        bm.insert("steps".into(), state.steps.to_string());
        write_atomic(&bpath, &serialize(&ts, bm, &bpath)?)?;
    }
    write_atomic(&path, &bytes)
}

fn read(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    std::fs::read(path).map_err(|e| CheckpointError::Io(path.to_path_buf(), e))
}

fn metadata(path: &Path, bytes: &[u8]) -> Result<HashMap<String, String>, CheckpointError> {
    let (_, m) = SafeTensors::read_metadata(bytes)
        .map_err(|e| CheckpointError::Safetensors(path.to_path_buf(), e))?;
    let meta = m.metadata().clone().unwrap_or_default();
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(CheckpointError::NotACheckpoint(path.to_path_buf()));
    }
    Ok(meta)
}

fn tensor(st: &SafeTensors<'_>, name: &str, numel: usize) -> Result<Vec<f32>, CheckpointError> {
    let t = st
        .tensor(name)
        .map_err(|_| CheckpointError::TensorMissing(name.to_string()))?;
    let v = from_bytes(t.data());
    if t.dtype() != Dtype::F32 || v.len() != numel {
        return Err(CheckpointError::TensorSize {
            name: name.to_string(),
            got: v.len(),
            need: numel,
        });
    }
    Ok(v)
}

/// Restores what [`save`] wrote into `learner` (same architecture) and, if
/// given, `buffer`; returns the counters.
///
/// # Errors
/// [`CheckpointError`], e.g. for a checkpoint of another env or agent.
pub fn load(
    run: &Path,
    kind: ModelKind,
    learner: &mut Learner,
    buffer: Option<&mut ReplayBuffer>,
) -> Result<TrainState, CheckpointError> {
    let d = dir(run);
    let path = d.join("state.safetensors");
    let bytes = read(&path)?;
    let meta = metadata(&path, &bytes)?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| CheckpointError::Safetensors(path.clone(), e))?;
    let state: TrainState =
        serde_json::from_str(meta.get("state").map(String::as_str).unwrap_or(""))
            .map_err(|e| CheckpointError::State(path.clone(), e))?;
    let pn = policy_names(learner);
    let sn = sf_names(kind, learner);
    let set = |names: &[String], vars: &[&Var], prefix: &str| -> Result<(), CheckpointError> {
        for (n, v) in names.iter().zip(vars) {
            let vals = tensor(&st, &format!("{prefix}{n}"), v.elem_count())?;
            v.set(&crate::learning::kernels::tensor(vals, v.dims())?)?;
        }
        Ok(())
    };
    set(&pn, &learner.policy.vars(), "")?;
    set(&sn, &learner.sf.vars(), "")?;
    set(&sn, &learner.sf_target.vars(), "target.")?;
    learner.log_alpha = tensor(&st, "log_alpha", learner.log_alpha.len())?;
    let moments = |group: &str, names: &[String], opt: &mut Adam| -> Result<(), CheckpointError> {
        for (i, n) in names.iter().enumerate() {
            let k = opt.m[i].len();
            opt.m[i] = tensor(&st, &format!("adam.{group}.m.{n}"), k)?;
            opt.v[i] = tensor(&st, &format!("adam.{group}.v.{n}"), k)?;
        }
        Ok(())
    };
    moments("sf", &sn, &mut learner.opt_sf)?;
    moments("policy", &pn, &mut learner.opt_policy)?;
    moments("alpha", &["log_alpha".to_string()], &mut learner.opt_alpha)?;
    let steps: Vec<u64> = meta
        .get("adam_steps")
        .map(|s| s.split(',').filter_map(|x| x.parse().ok()).collect())
        .unwrap_or_default();
    if let [a, b, c] = steps[..] {
        (learner.opt_sf.t, learner.opt_policy.t, learner.opt_alpha.t) = (a, b, c);
    } else {
        return Err(CheckpointError::AdamStepsMissing(path));
    }
    learner.updates = meta
        .get("learner_updates")
        .and_then(|s| s.parse().ok())
        .unwrap_or(state.updates);
    if let Some(b) = buffer {
        let bpath = d.join("buffer.safetensors");
        if bpath.is_file() {
            let bytes = read(&bpath)?;
            let bm = metadata(&bpath, &bytes)?;
            let bst = SafeTensors::deserialize(&bytes)
                .map_err(|e| CheckpointError::Safetensors(bpath.clone(), e))?;
            let get = |n: &str| -> Result<Vec<f32>, CheckpointError> {
                let t = bst
                    .tensor(n)
                    .map_err(|_| CheckpointError::BufferArrayMissing(n.to_string()))?;
                Ok(from_bytes(t.data()))
            };
            let pos = bm.get("position").and_then(|s| s.parse().ok()).unwrap_or(0);
            b.restore(
                &get("obs")?,
                &get("phi")?,
                &get("act")?,
                &get("next_obs")?,
                &get("terminal")?,
                pos,
            )?;
        }
    }
    Ok(state)
}
