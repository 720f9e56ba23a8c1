//! Export: the learner's candle networks -> the core's model blob.
//!
//! Every tensor goes through [`write_model`] under its core name, in PyTorch
//! layout (`[out, in]` weights, `[n]` vectors), so the blob is exactly what the
//! core's loader expects: `policy.*`, then `sf1.SF.*` / `sf2.SF.*` (composition
//! agents) or `critic1.Q.*` / `critic2.Q.*` (SAC). Only the online networks are
//! exported (the targets are a training device).
//!
//! ```
//! use sfcomp_core::blob::ModelKind;
//! use sfcomp_core::nets::Pointmass2dRegular;
//! use sfcomp_core::task::{EnvId, FeatureSet};
//! use sfcomp_trainer::model_io::export::{export_blob, model_meta};
//! use sfcomp_trainer::learning::nets::{GaussianPolicy, TwinSf};
//! let policy = GaussianPolicy::new(7, 2, 6, 0).unwrap();
//! let sf = TwinSf::new(7, 2, 6, 6, 1).unwrap();
//! let meta = model_meta(ModelKind::Composition, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
//! let blob = export_blob(&meta, &policy, &sf).unwrap();
//! assert!(Pointmass2dRegular::from_bytes(&blob).is_ok());
//! ```

use crate::learning::nets::{GaussianPolicy, TwinSf};
use sfcomp_core::blob::writer::{write_model, BlobMeta, WriteError};
use sfcomp_core::blob::ModelKind;
use sfcomp_core::task::{EnvId, FeatureSet};
use thiserror::Error;

/// `(name, PyTorch shape, row-major values)`.
pub type Named = (String, Vec<usize>, Vec<f32>);

/// Why a model could not be exported.
#[derive(Debug, Error)]
pub enum ExportError {
    /// Reading a tensor failed.
    #[error("export: {0}")]
    Candle(#[from] candle_core::Error),
    /// The core's writer refused the tensors.
    #[error("export: {0}")]
    Write(#[from] WriteError),
}

/// The header fields of a model for `env` / `features` with the core's task
/// presets (train, eval nav, eval hov, 3 m switch).
///
/// # Errors
/// [`ExportError::Write`] where the env has no such feature set.
pub fn model_meta(
    kind: ModelKind,
    env: EnvId,
    features: FeatureSet,
) -> Result<BlobMeta, ExportError> {
    BlobMeta::new(kind, env, features).map_err(ExportError::Write)
}

/// `(core name, PyTorch shape, values)` of every exported tensor.
///
/// # Errors
/// candle's.
pub fn named_tensors(
    kind: ModelKind,
    policy: &GaussianPolicy,
    sf: &TwinSf,
) -> Result<Vec<Named>, ExportError> {
    let prefixes = match kind {
        ModelKind::Composition => ["sf1.SF.", "sf2.SF."],
        ModelKind::Sac => ["critic1.Q.", "critic2.Q."],
    };
    let mut named = policy.named();
    for (net, p) in sf.nets.iter().zip(prefixes) {
        named.extend(net.named(p));
    }
    named
        .into_iter()
        .map(|(n, v)| Ok((n, v.dims().to_vec(), crate::learning::nets::values(v)?)))
        .collect()
}

/// The blob of `policy` and the online twins `sf`, written by the core's [`write_model`].
///
/// # Errors
/// [`ExportError`] if a tensor cannot be read or the writer refuses the set
/// (wrong shapes for `meta`, a non-finite weight).
pub fn export_blob(
    meta: &BlobMeta,
    policy: &GaussianPolicy,
    sf: &TwinSf,
) -> Result<Vec<u8>, ExportError> {
    let tensors = named_tensors(meta.kind, policy, sf)?;
    write_model(meta, |name| {
        tensors
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, d, v)| (d.clone(), v.clone()))
    })
    .map_err(ExportError::Write)
}
