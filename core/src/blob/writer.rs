//! Host-side blob writer (feature `alloc`): tests, the trainer's exporter and the
//! PyTorch importer build blobs with it. Tensors are given in PyTorch layout
//! (row-major `[out, in]`) and transposed here.

use core::fmt;

use super::*;
use alloc::vec::Vec as AVec;

/// Why a blob could not be written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WriteError {
    /// A tensor's data length differs from its shape.
    DataLength {
        /// Tensor name.
        name: alloc::string::String,
        /// Values the shape needs.
        expected: usize,
        /// Values given.
        found: usize,
    },
    /// More than [`MAX_TENSORS`] tensors, a name longer than [`MAX_NAME`], or
    /// a task preset longer than [`MAX_FEATURES`].
    TooLarge(&'static str),
    /// A value is NaN or infinite.
    NonFinite(alloc::string::String),
    /// postcard failed to encode the header.
    Encode,
    /// The env/feature-set pair does not exist.
    BadEnv(crate::task::TaskError),
    /// The named tensors do not match the model's architecture.
    Tensors {
        /// Tensors the architecture needs that were not given.
        missing: AVec<alloc::string::String>,
        /// `(name, expected shape, found shape)`.
        misshaped: AVec<(alloc::string::String, [u32; 2], AVec<usize>)>,
    },
}

impl fmt::Display for WriteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            WriteError::DataLength {
                name,
                expected,
                found,
            } => write!(
                f,
                "tensor `{name}` has {found} values, its shape needs {expected}"
            ),
            WriteError::TooLarge(what) => write!(f, "blob limit exceeded: {what}"),
            WriteError::NonFinite(name) => write!(f, "tensor `{name}` has a non-finite value"),
            WriteError::Encode => write!(f, "header encoding failed"),
            WriteError::BadEnv(e) => write!(f, "{e}"),
            WriteError::Tensors { missing, misshaped } => {
                write!(f, "tensors do not match the architecture:")?;
                for m in missing {
                    write!(f, " missing `{m}`;")?;
                }
                for (n, e, g) in misshaped {
                    write!(f, " `{n}` has shape {g:?}, expected {e:?};")?;
                }
                Ok(())
            }
        }
    }
}

impl core::error::Error for WriteError {}

/// One tensor to write: PyTorch name, PyTorch shape (`[n]` or `[out, in]`),
/// row-major values.
#[derive(Clone, Debug)]
pub struct TensorData<'t> {
    /// Name, e.g. `sf1.SF.0.weight`.
    pub name: &'t str,
    /// `[n]` (vector) or `[rows, cols]` (matrix).
    pub shape: &'t [usize],
    /// Values, row-major.
    pub data: &'t [f32],
}

/// Fixed fields of a header (everything but the tensor table).
#[derive(Clone, Debug)]
pub struct BlobMeta {
    /// Composition or SAC.
    pub kind: ModelKind,
    /// Robot.
    pub env: EnvId,
    /// Feature set.
    pub features: FeatureSet,
    /// S.
    pub obs_dim: usize,
    /// A.
    pub action_dim: usize,
    /// d.
    pub feature_dim: usize,
    /// Primitives.
    pub n_heads: usize,
    /// Training task.
    pub train: AVec<f32>,
    /// Evaluation task, navigation part.
    pub eval_nav: AVec<f32>,
    /// Evaluation task, hover part.
    pub eval_hov: AVec<f32>,
    /// Mixture switch distance (m).
    pub switch_distance: f32,
    /// The networks' LayerNorm and activation switches.
    pub arch: crate::arch::Arch,
}

fn small_vec(v: &[f32]) -> Result<Vec<f32, MAX_FEATURES>, WriteError> {
    Vec::from_slice(v).map_err(|_| WriteError::TooLarge("task preset longer than MAX_FEATURES"))
}

/// Encodes a blob. 2-D tensors are transposed to the stored `[in][out]` order.
pub fn write_blob(meta: &BlobMeta, tensors: &[TensorData<'_>]) -> Result<AVec<u8>, WriteError> {
    let mut table: Vec<TensorInfo, MAX_TENSORS> = Vec::new();
    let mut payload = AVec::new();
    for t in tensors {
        // A one-column matrix is stored as a vector: the same bytes, and
        // the rule `is_matrix == (cols > 1)` that `Blob::parse` checks.
        let (shape, is_matrix) = match *t.shape {
            [n] => ([n, 1], false),
            [r, c] => ([r, c], c > 1),
            _ => return Err(WriteError::TooLarge("tensor of rank other than 1 or 2")),
        };
        let numel = shape[0]
            .checked_mul(shape[1])
            .ok_or(WriteError::TooLarge("dimension"))?;
        if t.data.len() != numel {
            return Err(WriteError::DataLength {
                name: t.name.into(),
                expected: numel,
                found: t.data.len(),
            });
        }
        if !t.data.iter().all(|v| v.is_finite()) {
            return Err(WriteError::NonFinite(t.name.into()));
        }
        let name = String::try_from(t.name)
            .map_err(|_| WriteError::TooLarge("tensor name longer than MAX_NAME"))?;
        let dims = [
            u32::try_from(shape[0]).map_err(|_| WriteError::TooLarge("dimension"))?,
            u32::try_from(shape[1]).map_err(|_| WriteError::TooLarge("dimension"))?,
        ];
        table
            .push(TensorInfo {
                name,
                shape: dims,
                is_matrix,
            })
            .map_err(|_| WriteError::TooLarge("more than MAX_TENSORS tensors"))?;
        if is_matrix {
            let (rows, cols) = (shape[0], shape[1]);
            for c in 0..cols {
                for r in 0..rows {
                    payload.extend_from_slice(&t.data[r * cols + c].to_le_bytes());
                }
            }
        } else {
            for v in t.data {
                payload.extend_from_slice(&v.to_le_bytes());
            }
        }
        payload.resize(payload.len().next_multiple_of(TENSOR_ALIGN), 0);
    }
    let dim = |x: usize| u16::try_from(x).map_err(|_| WriteError::TooLarge("dimension"));
    let header = Header {
        kind: meta.kind,
        env: meta.env,
        features: meta.features,
        obs_dim: dim(meta.obs_dim)?,
        action_dim: dim(meta.action_dim)?,
        feature_dim: dim(meta.feature_dim)?,
        n_heads: dim(meta.n_heads)?,
        tasks: TaskPresets {
            train: small_vec(&meta.train)?,
            eval_nav: small_vec(&meta.eval_nav)?,
            eval_hov: small_vec(&meta.eval_hov)?,
            switch_distance: meta.switch_distance,
        },
        tensors: table,
        arch: meta.arch,
    };
    let version = version_for(&meta.arch);
    let mut header_bytes = postcard::to_allocvec(&header).map_err(|_| WriteError::Encode)?;
    if version >= 3 {
        header_bytes
            .extend_from_slice(&postcard::to_allocvec(&meta.arch).map_err(|_| WriteError::Encode)?);
    }
    let header_end = PREAMBLE_LEN + header_bytes.len();
    let payload_start = header_end.next_multiple_of(TENSOR_ALIGN);
    let mut out = AVec::with_capacity(payload_start + payload.len());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&version.to_le_bytes());
    let header_len =
        u32::try_from(header_bytes.len()).map_err(|_| WriteError::TooLarge("header"))?;
    out.extend_from_slice(&header_len.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&header_bytes);
    out.resize(payload_start, 0);
    out.extend_from_slice(&payload);
    let crc = crc32(&out[PREAMBLE_LEN..]);
    out[10..14].copy_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Writes a composition or SAC blob (by `meta.kind`), fetching each tensor the
/// architecture needs by its reference name with `get` (PyTorch layout and
/// shape). Missing and mis-shaped tensors are all reported at once.
pub fn write_model(
    meta: &BlobMeta,
    mut get: impl FnMut(&str) -> Option<(AVec<usize>, AVec<f32>)>,
) -> Result<AVec<u8>, WriteError> {
    let table = meta.table();
    let mut missing = AVec::new();
    let mut misshaped = AVec::new();
    let mut owned = AVec::new();
    for (name, shape) in table.iter() {
        match get(name) {
            None => missing.push((*name).into()),
            Some((dims, data)) => {
                let as_table = match dims[..] {
                    [n] => Some([n, 1]),
                    [r, c] => Some([r, c]),
                    _ => None,
                };
                let ok = as_table.is_some_and(|[r, c]| {
                    [u32::try_from(r).ok(), u32::try_from(c).ok()]
                        == [Some(shape[0]), Some(shape[1])]
                });
                if ok {
                    owned.push((*name, dims, data));
                } else {
                    misshaped.push(((*name).into(), *shape, dims));
                }
            }
        }
    }
    if !missing.is_empty() || !misshaped.is_empty() {
        return Err(WriteError::Tensors { missing, misshaped });
    }
    let tensors: AVec<TensorData<'_>> = owned
        .iter()
        .map(|(name, dims, data)| TensorData {
            name,
            shape: dims,
            data,
        })
        .collect();
    write_blob(meta, &tensors)
}

impl BlobMeta {
    /// The tensor table this header's model must carry.
    fn table(&self) -> crate::arch::Table {
        crate::arch::model_table(
            self.kind,
            self.obs_dim,
            self.action_dim,
            self.feature_dim,
            self.arch,
        )
    }

    /// The header fields of a `kind` model for `env` / `features`, with the
    /// task presets of [`crate::task`] (train, eval nav, eval hov, 3 m switch).
    pub fn new(kind: ModelKind, env: EnvId, features: FeatureSet) -> Result<Self, WriteError> {
        use crate::task::{Preset, Weights, EVAL_SWITCH_DISTANCE};
        let d = crate::task::feature_dim(env, features).ok_or(WriteError::BadEnv(
            crate::task::TaskError::NoSuchFeatureSet { env, features },
        ))?;
        let preset = |p| {
            Weights::preset(env, features, p)
                .map(|w| w.as_slice().into())
                .map_err(WriteError::BadEnv)
        };
        Ok(Self {
            kind,
            env,
            features,
            obs_dim: env.obs_dim(),
            action_dim: env.action_dim(),
            feature_dim: d,
            n_heads: if kind == ModelKind::Sac { 1 } else { d },
            train: preset(Preset::Train)?,
            eval_nav: preset(Preset::EvalNav)?,
            eval_hov: preset(Preset::EvalHov)?,
            switch_distance: EVAL_SWITCH_DISTANCE,
            arch: crate::arch::Arch::REFERENCE,
        })
    }
}

/// A model with random weights, drawn like the golden fixtures: Linear weights
/// `N(0, (g / sqrt(fan_in))^2)` (`g = 3` on the SF/Q output layer, else 1),
/// biases `N(0, 0.1^2)`, LayerNorm `1 + N(0, 0.1^2)` and `N(0, 0.1^2)`.
/// For tests, benchmarks and demos: its SFs mean nothing.
pub fn random_model(meta: &BlobMeta, seed: u64) -> Result<AVec<u8>, WriteError> {
    let table = meta.table();
    let mut rng = crate::rng::seeded(seed);
    let mut tensors = AVec::new();
    for (name, [r, c]) in table.iter() {
        let (r, c) = (*r as usize, *c as usize);
        // A LayerNorm weight is the only weight of one column; the SF/Q
        // output layer is `6` with norms and `4` without.
        let is_ln = name.ends_with("weight") && c == 1;
        let is_out = name.ends_with(".6.weight") || (name.ends_with(".4.weight") && !is_ln);
        let values: AVec<f32> = (0..r * c)
            .map(|_| {
                let z = crate::rng::normal(&mut rng);
                if name.ends_with("weight") && !is_ln {
                    let g = if is_out { 3.0 } else { 1.0 };
                    z * g / crate::math::sqrt(c as f32)
                } else if name.ends_with("weight") {
                    1.0 + 0.1 * z
                } else {
                    0.1 * z
                }
            })
            .collect();
        let dims = if name.ends_with("weight") && !is_ln {
            alloc::vec![r, c]
        } else {
            alloc::vec![r]
        };
        tensors.push((*name, dims, values));
    }
    write_model(meta, |n| {
        tensors
            .iter()
            .find(|(t, _, _)| *t == n)
            .map(|(_, d, v)| (d.clone(), v.clone()))
    })
}
