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
//! use sfcomp_core::arch::NetOptions;
//! use sfcomp_trainer::learning::nets::{GaussianPolicy, TwinSf};
//! let policy = GaussianPolicy::new(7, 2, 6, NetOptions::POLICY_REFERENCE, 0).unwrap();
//! let sf = TwinSf::new(7, 2, 6, 6, NetOptions::SF_REFERENCE, 1).unwrap();
//! let meta = model_meta(ModelKind::Composition, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
//! let blob = export_blob(&meta, &policy, &sf).unwrap();
//! assert!(Pointmass2dRegular::from_bytes(&blob).is_ok());
//! ```

use crate::learning::nets::{GaussianPolicy, TwinSf};
use sfcomp_core::arch::Arch;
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

/// The blob of `policy` and the online twins `sf`, written by the core's
/// [`write_model`]. The header's architecture switches are the networks' own
/// (whatever `meta.arch` says), so blob and networks cannot disagree.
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
    let meta = BlobMeta {
        arch: Arch {
            policy: policy.opts,
            sf: sf.nets[0].opts,
        },
        ..meta.clone()
    };
    write_model(&meta, |name| {
        tensors
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, d, v)| (d.clone(), v.clone()))
    })
    .map_err(ExportError::Write)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learning::kernels::tensor;
    use sfcomp_core::nets::{Pointmass2dRegular, SacModel};

    /// Random values everywhere, so that every switch changes the outputs.
    fn randomise(vars: &[&candle_core::Var], seed: u64) {
        let mut rng = sfcomp_core::rng::seeded(seed);
        for v in vars {
            let vals: Vec<f32> = (0..v.elem_count())
                .map(|_| 0.3 * sfcomp_core::rng::normal(&mut rng))
                .collect();
            v.set(&tensor(vals, v.dims()).unwrap()).unwrap();
        }
    }

    fn close(what: &str, a: f32, b: f32) {
        assert!(
            (a - b).abs() <= 2e-5 * (1.0 + b.abs()),
            "{what}: core {a}, candle {b}"
        );
    }

    /// Under every switch the core flies the network the trainer trained: the
    /// exported blob's policy means, log-stds and SFs (and SAC's Q) equal the
    /// candle modules' at the same inputs.
    #[test]
    fn the_core_reads_every_architecture_switch_as_trained() {
        for arch in crate::learning::nets::tests::every_arch() {
            let policy = GaussianPolicy::new(7, 2, 6, arch.policy, 3).unwrap();
            let sf = TwinSf::new(7, 2, 6, 6, arch.sf, 4).unwrap();
            randomise(&policy.vars(), 5);
            randomise(&sf.vars(), 6);
            let meta = model_meta(
                ModelKind::Composition,
                EnvId::Pointmass2d,
                FeatureSet::Regular,
            )
            .unwrap();
            let blob = export_blob(&meta, &policy, &sf).unwrap();
            let m = Pointmass2dRegular::from_bytes(&blob).unwrap();
            assert_eq!(m.info.arch, arch);
            let obs = [0.8f32, -1.3, 0.4, 0.2, -0.6, 1.1, 0.5];
            let s = tensor(obs.to_vec(), &[1, 7]).unwrap();
            let (mean, ls) = policy.forward(&s).unwrap();
            let (mean, ls) = (
                crate::learning::kernels::to_vec(&mean).unwrap(),
                crate::learning::kernels::to_vec(&ls).unwrap(),
            );
            let g = m.policy.forward(&obs);
            for (k, (a, b)) in g.mean.as_flattened().iter().zip(&mean).enumerate() {
                close(&format!("{arch:?} mean {k}"), *a, *b);
            }
            for (k, (a, b)) in g.log_std.as_flattened().iter().zip(&ls).enumerate() {
                close(&format!("{arch:?} log-std {k}"), *a, *b);
            }
            let act = [[0.3f32, -0.7]; 1];
            let a = tensor(act[0].to_vec(), &[1, 2]).unwrap();
            let want = crate::learning::kernels::to_vec(&sf.forward_min(&s, &a).unwrap()).unwrap();
            let mut psi = [[[0.0f32; 6]; 6]; 1];
            m.sf.psi_min(&obs, &act, &mut psi);
            for (k, (a, b)) in psi
                .as_flattened()
                .as_flattened()
                .iter()
                .zip(&want)
                .enumerate()
            {
                close(&format!("{arch:?} psi {k}"), *a, *b);
            }

            let policy = GaussianPolicy::new(7, 2, 1, arch.policy, 3).unwrap();
            let q = TwinSf::new(7, 2, 1, 1, arch.sf, 4).unwrap();
            randomise(&q.vars(), 7);
            let meta = model_meta(ModelKind::Sac, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
            let blob = export_blob(&meta, &policy, &q).unwrap();
            let m = SacModel::<7, 2, 6>::from_bytes(&blob).unwrap();
            let want = crate::learning::kernels::to_vec(&q.forward_min(&s, &a).unwrap()).unwrap();
            close(&format!("{arch:?} Q"), m.q(&obs, &act[0]), want[0]);
        }
    }
}
