//! `sfcomp import-torch`: models of the published PyTorch code -> an sfcomp blob.
//!
//! The reference saves each network with `torch.save(net.state_dict(), path)`:
//! files `policy`, `sf1`, `sf2` for a composition agent, `policy`, `critic1`,
//! `critic2` for SAC, each a zip/pickle state dict whose keys carry no network
//! prefix (`fc1.weight` in `policy`, `SF.0.weight` in `sf1`, `Q.0.weight` in
//! `critic1`). Safetensors files with the same names, with or without the
//! prefix, are read too, and so is one safetensors (or zip) file holding all
//! networks with their prefixes (`--weights`, like the golden fixtures'
//! `weights.safetensors`). The file format is recognised from the content.
//!
//! Every parameter is checked against the architecture the core runs
//! ([`sfcomp_core::arch::model_table`]):
//! the error lists all missing, unexpected and mis-shaped tensors at once, and
//! says which env / feature set the tensors would fit if another one does.
//! The blob itself is written by the core's [`write_model`].
//!
//! Name mapping (file key -> blob tensor): a per-network file's key `k` becomes
//! `<net>.k` (`policy.fc1.weight`, `sf1.SF.0.weight`, `critic1.Q.0.weight`);
//! keys already starting with `<net>.` are kept. Networks trained with dropout
//! (`droprate > 0`) have a `Dropout` module after each hidden Linear, which
//! shifts the `nn.Sequential` indices to `0, 2, 4, 6, 8` (Linear, LayerNorm,
//! Linear, LayerNorm, Linear); such a network is renamed to the dropout-free
//! indices `0, 1, 3, 4, 6` (dropout has no parameters and is off at inference).
//!
//! ```no_run
//! use sfcomp_trainer::model_io::import::{import, ImportConfig, Role};
//! use sfcomp_core::task::{EnvId, FeatureSet};
//! let cfg = ImportConfig {
//!     env: EnvId::Pointmass2d,
//!     features: FeatureSet::Regular,
//!     kind: None,
//!     sources: vec![
//!         (Some(Role::Policy), "model/policy".into()),
//!         (Some(Role::Sf1), "model/sf1".into()),
//!         (Some(Role::Sf2), "model/sf2".into()),
//!     ],
//! };
//! let imported = import(&cfg).unwrap();
//! std::fs::write("model.sfc", &imported.blob).unwrap();
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use sfcomp_core::arch::{model_table, Arch};
use sfcomp_core::blob::writer::{write_model, BlobMeta, WriteError};
use sfcomp_core::blob::{Blob, ModelKind};
use sfcomp_core::task::{feature_dim, EnvId, FeatureSet};

mod pickle;
mod read;

pub use read::{f16_to_f32, limits, read_tensor_bytes, read_tensor_file};
use read::{is_vector, shape_str};

/// One network of a model, as the reference saves it (one file each).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, ValueEnum)]
pub enum Role {
    /// The (multi-head) Gaussian policy, `policy.save(path)`.
    Policy,
    /// First SF twin, `sf.SF1.save(path)`.
    Sf1,
    /// Second SF twin, `sf.SF2.save(path)`.
    Sf2,
    /// First SAC critic, `critic.Q1.save(path)`.
    Critic1,
    /// Second SAC critic, `critic.Q2.save(path)`.
    Critic2,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 5] = [
        Role::Policy,
        Role::Sf1,
        Role::Sf2,
        Role::Critic1,
        Role::Critic2,
    ];

    /// The prefix of its tensors in the blob (`policy`, `sf1`, ..., `critic2`).
    pub const fn prefix(self) -> &'static str {
        match self {
            Role::Policy => "policy",
            Role::Sf1 => "sf1",
            Role::Sf2 => "sf2",
            Role::Critic1 => "critic1",
            Role::Critic2 => "critic2",
        }
    }

    /// Its command-line flag.
    pub const fn flag(self) -> &'static str {
        match self {
            Role::Policy => "--policy",
            Role::Sf1 => "--sf1",
            Role::Sf2 => "--sf2",
            Role::Critic1 => "--critic1",
            Role::Critic2 => "--critic2",
        }
    }

    /// The name of the `nn.Sequential` inside an SF / Q network, if it is one.
    const fn sequential(self) -> Option<&'static str> {
        match self {
            Role::Policy => None,
            Role::Sf1 | Role::Sf2 => Some("SF"),
            Role::Critic1 | Role::Critic2 => Some("Q"),
        }
    }
}

/// What to import.
#[derive(Clone, Debug)]
pub struct ImportConfig {
    /// Robot the model drives.
    pub env: EnvId,
    /// Feature set it was trained with (SAC: the task presets' feature set).
    pub features: FeatureSet,
    /// Composition or SAC; `None`: SAC if critic tensors are given and no SF ones.
    pub kind: Option<ModelKind>,
    /// Files: `(Some(role), path)` holds one network (keys with or without the
    /// role's prefix); `(None, path)` holds several, every key with its prefix.
    pub sources: Vec<(Option<Role>, PathBuf)>,
}

/// A tensor read from a file, as `f32`.
#[derive(Clone, Debug, PartialEq)]
pub struct RawTensor {
    /// Key in the file.
    pub name: String,
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// A mis-shaped tensor: `(blob name, expected [rows, cols], found shape, origin)`.
pub type Misshaped = (String, [u32; 2], Vec<usize>, String);

/// Why nothing was imported.
#[derive(Debug)]
pub enum ImportError {
    /// A file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        error: std::io::Error,
    },
    /// A file is no state dict this importer reads.
    Format {
        /// The file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A file holds no tensors.
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// No file was given.
    NoSources,
    /// Two files give the same tensor.
    Duplicate {
        /// Blob name of the tensor.
        name: String,
        /// Where it was first found.
        first: String,
        /// Where it was found again.
        second: String,
    },
    /// Both SF and critic networks given: neither a composition nor a SAC model.
    MixedKinds,
    /// The env has no such feature set.
    NoSuchFeatureSet {
        /// Env asked for.
        env: EnvId,
        /// Feature set asked for.
        features: FeatureSet,
    },
    /// The tensors do not match the architecture.
    Tensors {
        /// Model kind checked against.
        kind: ModelKind,
        /// Env checked against.
        env: EnvId,
        /// Feature set checked against.
        features: FeatureSet,
        /// Needed, not given (blob names, table order).
        missing: Vec<String>,
        /// Given, not used by the architecture: `(blob name, origin)`.
        unexpected: Vec<(String, String)>,
        /// Given with the wrong shape.
        misshaped: Vec<Misshaped>,
        /// Env / feature sets whose architecture the given tensors fit exactly.
        fits: Vec<(EnvId, FeatureSet)>,
        /// Per-network sources (`--sf1 PATH`) holding several networks' prefixed tensors.
        several: Vec<String>,
    },
    /// The core's writer refused the tensors (e.g. a NaN weight).
    Write(WriteError),
    /// The reader panicked (a bug in sfcomp; caught, reported, exit 1).
    Internal {
        /// The file being read.
        path: PathBuf,
        /// The panic's message and place.
        message: String,
    },
}

/// A tensor name from the user's file, as the messages show it: escaped, and
/// cut after 80 characters (every name of the architectures is shorter).
fn name_shown(name: &str) -> String {
    crate::input::shown(name, 80)
}

impl fmt::Display for ImportError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImportError::Io { path, error } => write!(f, "{}: {error}", path.display()),
            ImportError::Format { path, message } => write!(f, "{}: {message}", path.display()),
            ImportError::Empty { path } => write!(
                f,
                "{}: no tensors found (expected a state dict saved with torch.save(net.state_dict(), path), or safetensors)",
                path.display()
            ),
            ImportError::NoSources => write!(
                f,
                "no weights given: pass --policy/--sf1/--sf2 (composition), --policy/--critic1/--critic2 (SAC), or --weights"
            ),
            ImportError::Duplicate {
                name,
                first,
                second,
            } => write!(
                f,
                "tensor `{}` is given twice: in {first} and in {second}",
                name_shown(name)
            ),
            ImportError::MixedKinds => write!(
                f,
                "both SF networks (sf1/sf2) and SAC critics (critic1/critic2) given: a model is either a composition agent or SAC (--kind chooses)"
            ),
            ImportError::NoSuchFeatureSet { env, features } => write!(
                f,
                "env {env} has no feature set {features}{}",
                if *env == EnvId::Pointer2d {
                    " (pointer2d has only `regular`)"
                } else {
                    ""
                }
            ),
            ImportError::Tensors {
                kind,
                env,
                features,
                missing,
                unexpected,
                misshaped,
                fits,
                several,
            } => {
                write!(
                    f,
                    "the tensors do not match the {} architecture of {env}/{features} ({} missing, {} unexpected, {} mis-shaped)",
                    kind.name(),
                    missing.len(),
                    unexpected.len(),
                    misshaped.len()
                )?;
                if !missing.is_empty() {
                    write!(f, "\n  missing:")?;
                    for m in missing {
                        write!(f, "\n    {m}")?;
                    }
                }
                if !unexpected.is_empty() {
                    write!(f, "\n  unexpected:")?;
                    for (n, origin) in unexpected {
                        write!(f, "\n    {} (from {origin})", name_shown(n))?;
                    }
                }
                if !misshaped.is_empty() {
                    write!(f, "\n  mis-shaped:")?;
                    for (n, expected, found, origin) in misshaped {
                        let expected = if is_vector(n) {
                            shape_str(&[expected[0] as usize])
                        } else {
                            shape_str(&[expected[0] as usize, expected[1] as usize])
                        };
                        write!(
                            f,
                            "\n    {}: shape {}, expected {expected} (from {origin})",
                            name_shown(n),
                            shape_str(found)
                        )?;
                    }
                }
                let others: Vec<String> = fits
                    .iter()
                    .filter(|(e, s)| (*e, *s) != (*env, *features))
                    .map(|(e, s)| match kind {
                        ModelKind::Sac => format!("--env {e}"),
                        ModelKind::Composition => format!("--env {e} --features {s}"),
                    })
                    .collect();
                if !others.is_empty() {
                    write!(
                        f,
                        "\n  the tensors fit {}: is this a model of another robot or feature set?",
                        others.join(", or ")
                    )?;
                }
                for s in several {
                    write!(
                        f,
                        "\n  {s} holds tensors of several networks (prefixed `policy.`, `sf1.`, ...): pass such a file as --weights"
                    )?;
                }
                Ok(())
            }
            ImportError::Write(e) => write!(f, "{e}"),
            ImportError::Internal { path, message } => write!(
                f,
                "{}: internal error while reading it: {message} (a bug in sfcomp: please report it with the file)",
                path.display()
            ),
        }
    }
}

impl std::error::Error for ImportError {}

/// Runs `f`, turning a panic into an error carrying the panic's message,
/// printed by nobody (the hook stays silent for this thread while `f` runs;
/// other threads' panics are reported as before).
fn without_panics<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    use std::cell::{Cell, RefCell};
    thread_local! {
        static QUIET: Cell<bool> = const { Cell::new(false) };
        static LAST: RefCell<Option<String>> = const { RefCell::new(None) };
    }
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET.with(Cell::get) {
                let msg = info
                    .payload()
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| info.payload().downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                let at = info
                    .location()
                    .map(|l| format!(" at {}:{}", l.file(), l.line()))
                    .unwrap_or_default();
                LAST.with(|p| *p.borrow_mut() = Some(format!("{msg}{at}")));
            } else {
                previous(info);
            }
        }));
    });
    let was = QUIET.with(|q| q.replace(true));
    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    r.map_err(|_| {
        LAST.with(|p| p.borrow_mut().take())
            .unwrap_or_else(|| "a panic".into())
    })
}

/// A tensor under its blob name, with where it came from.
#[derive(Clone, Debug)]
struct Named {
    shape: Vec<usize>,
    data: Vec<f32>,
    origin: String,
}

/// Renames the dropout layout of an SF / Q network's `nn.Sequential`
/// (Linear 0, LayerNorm 2, Linear 4, LayerNorm 6, Linear 8) to the dropout-free
/// one (0, 1, 3, 4, 6), when exactly the former is present.
fn undo_dropout_indices(tensors: &mut BTreeMap<String, Named>) {
    for role in Role::ALL {
        let Some(seq) = role.sequential() else {
            continue;
        };
        let head = format!("{}.{seq}.", role.prefix());
        let indices: BTreeSet<&str> = tensors
            .keys()
            .filter_map(|k| k.strip_prefix(head.as_str()))
            .filter_map(|rest| rest.split_once('.').map(|(i, _)| i))
            .collect();
        let dropout: BTreeSet<&str> = ["0", "2", "4", "6", "8"].into_iter().collect();
        if indices != dropout {
            continue;
        }
        let renamed: Vec<(String, String)> = tensors
            .keys()
            .filter_map(|k| {
                let rest = k.strip_prefix(head.as_str())?;
                let (i, param) = rest.split_once('.')?;
                let j = match i {
                    "2" => "1",
                    "4" => "3",
                    "6" => "4",
                    "8" => "6",
                    _ => return None,
                };
                Some((k.clone(), format!("{head}{j}.{param}")))
            })
            .collect();
        let moved: Vec<(String, Named)> = renamed
            .into_iter()
            .filter_map(|(old, new)| tensors.remove(&old).map(|t| (new, t)))
            .collect();
        tensors.extend(moved);
    }
}

/// The blob's expected tensor table for a kind and shape: the published
/// configuration's networks (its state_dict says nothing of the activation,
/// so other switches cannot be told apart).
fn table(kind: ModelKind, env: EnvId, d: usize) -> sfcomp_core::arch::Table {
    model_table(kind, env.obs_dim(), env.action_dim(), d, Arch::REFERENCE)
}

fn shape_fits(found: &[usize], expected: [u32; 2]) -> bool {
    match *found {
        [n] => expected == [n as u32, 1],
        [r, c] => expected == [r as u32, c as u32],
        _ => false,
    }
}

/// Env / feature-set pairs whose architecture uses exactly the given tensors.
fn fitting_shapes(kind: ModelKind, tensors: &BTreeMap<String, Named>) -> Vec<(EnvId, FeatureSet)> {
    let mut fits = Vec::new();
    for env in EnvId::ALL {
        for features in FeatureSet::ALL {
            let Some(d) = feature_dim(env, features) else {
                continue;
            };
            let t = table(kind, env, d);
            let all = t.len() == tensors.len()
                && t.iter().all(|(name, shape)| {
                    tensors
                        .get(*name)
                        .is_some_and(|x| shape_fits(&x.shape, *shape))
                });
            if all {
                fits.push((env, features));
                if kind == ModelKind::Sac {
                    // The critics do not depend on the feature set.
                    break;
                }
            }
        }
    }
    fits
}

/// What [`import`] produced.
#[derive(Clone, Debug)]
pub struct Imported {
    /// The blob's bytes.
    pub blob: Vec<u8>,
    /// Composition or SAC.
    pub kind: ModelKind,
    /// Tensors written.
    pub tensors: usize,
}

/// Reads the files, checks every tensor against the architecture of
/// `cfg.env` / `cfg.features`, and writes the blob (in memory).
///
/// # Errors
/// See [`ImportError`]; the tensor check lists every problem at once.
pub fn import(cfg: &ImportConfig) -> Result<Imported, ImportError> {
    if cfg.sources.is_empty() {
        return Err(ImportError::NoSources);
    }
    let mut tensors: BTreeMap<String, Named> = BTreeMap::new();
    // Per-network files that hold other networks' prefixed tensors.
    let mut several: Vec<String> = Vec::new();
    for (role, path) in &cfg.sources {
        let origin = match role {
            Some(r) => format!("{} {}", r.flag(), path.display()),
            None => format!("--weights {}", path.display()),
        };
        for t in read_tensor_file(path)? {
            if let Some(r) = role {
                let foreign = Role::ALL
                    .iter()
                    .any(|o| o != r && t.name.starts_with(&format!("{}.", o.prefix())));
                if foreign && !several.contains(&origin) {
                    several.push(origin.clone());
                }
            }
            let name = match role {
                Some(r) if !t.name.starts_with(&format!("{}.", r.prefix())) => {
                    format!("{}.{}", r.prefix(), t.name)
                }
                _ => t.name,
            };
            if let Some(prev) = tensors.get(&name) {
                return Err(ImportError::Duplicate {
                    name,
                    first: prev.origin.clone(),
                    second: origin,
                });
            }
            tensors.insert(
                name,
                Named {
                    shape: t.shape,
                    data: t.data,
                    origin: origin.clone(),
                },
            );
        }
    }
    undo_dropout_indices(&mut tensors);

    let has = |p: &str| tensors.keys().any(|k| k.starts_with(p));
    let sf = has("sf1.") || has("sf2.");
    let critic = has("critic1.") || has("critic2.");
    let kind = match cfg.kind {
        Some(k) => k,
        None if sf && critic => return Err(ImportError::MixedKinds),
        None if critic => ModelKind::Sac,
        None => ModelKind::Composition,
    };
    let meta = BlobMeta::new(kind, cfg.env, cfg.features).map_err(|e| match e {
        WriteError::BadEnv(_) => ImportError::NoSuchFeatureSet {
            env: cfg.env,
            features: cfg.features,
        },
        other => ImportError::Write(other),
    })?;
    let expected = table(kind, cfg.env, meta.feature_dim);
    let unexpected: Vec<(String, String)> = tensors
        .iter()
        .filter(|(name, _)| !expected.iter().any(|(n, _)| n == name))
        .map(|(name, t)| (name.clone(), t.origin.clone()))
        .collect();
    let written = write_model(&meta, |name| {
        tensors.get(name).map(|t| (t.shape.clone(), t.data.clone()))
    });
    let (missing, misshaped) = match &written {
        Err(WriteError::Tensors { missing, misshaped }) => (missing.clone(), misshaped.clone()),
        _ => (Vec::new(), Vec::new()),
    };
    if !unexpected.is_empty() || !missing.is_empty() || !misshaped.is_empty() {
        let misshaped = misshaped
            .into_iter()
            .map(|(name, exp, found)| {
                let origin = tensors
                    .get(&name)
                    .map(|t| t.origin.clone())
                    .unwrap_or_default();
                (name, exp, found, origin)
            })
            .collect();
        return Err(ImportError::Tensors {
            kind,
            env: cfg.env,
            features: cfg.features,
            missing,
            unexpected,
            misshaped,
            fits: fitting_shapes(kind, &tensors),
            several,
        });
    }
    let blob = written.map_err(ImportError::Write)?;
    // Self-check: the core loads what was written.
    Blob::parse(&blob).map_err(|e| ImportError::Format {
        path: PathBuf::from("<written blob>"),
        message: format!("internal error: the written blob does not parse: {e}"),
    })?;
    Ok(Imported {
        blob,
        kind,
        tensors: expected.len(),
    })
}

/// Model kind on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum KindArg {
    /// Multi-head primitives and twin SFs (files policy, sf1, sf2).
    Composition,
    /// SAC baseline (files policy, critic1, critic2).
    Sac,
}

/// Arguments of `sfcomp import-torch`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// State dict of the policy (`policy.save(path)`).
    #[arg(long, value_name = "PATH")]
    pub policy: Option<PathBuf>,
    /// State dict of the first SF twin (`sf.SF1.save(path)`).
    #[arg(long, value_name = "PATH")]
    pub sf1: Option<PathBuf>,
    /// State dict of the second SF twin (`sf.SF2.save(path)`).
    #[arg(long, value_name = "PATH")]
    pub sf2: Option<PathBuf>,
    /// SAC: state dict of the first critic (`critic.Q1.save(path)`).
    #[arg(long, value_name = "PATH")]
    pub critic1: Option<PathBuf>,
    /// SAC: state dict of the second critic (`critic.Q2.save(path)`).
    #[arg(long, value_name = "PATH")]
    pub critic2: Option<PathBuf>,
    /// One file holding several networks, every key with its prefix
    /// (`policy.fc1.weight`, `sf1.SF.0.weight`, ...), e.g. safetensors.
    #[arg(long, value_name = "PATH")]
    pub weights: Vec<PathBuf>,
    /// Robot the model was trained for.
    #[arg(long)]
    pub env: EnvId,
    /// Feature set it was trained with (SAC: that of its task presets).
    #[arg(long)]
    pub features: FeatureSet,
    /// Model kind (default: SAC if critics are given, else composition).
    #[arg(long)]
    pub kind: Option<KindArg>,
    /// Blob to write (`-`: standard output).
    #[arg(short = 'o', long, value_name = "PATH")]
    pub output: PathBuf,
}

impl ImportArgs {
    /// The [`ImportConfig`] these arguments ask for.
    pub fn config(&self) -> ImportConfig {
        let mut sources: Vec<(Option<Role>, PathBuf)> = [
            (Role::Policy, &self.policy),
            (Role::Sf1, &self.sf1),
            (Role::Sf2, &self.sf2),
            (Role::Critic1, &self.critic1),
            (Role::Critic2, &self.critic2),
        ]
        .into_iter()
        .filter_map(|(r, p)| p.clone().map(|p| (Some(r), p)))
        .collect();
        sources.extend(self.weights.iter().map(|p| (None, p.clone())));
        ImportConfig {
            env: self.env,
            features: self.features,
            kind: self.kind.map(|k| match k {
                KindArg::Composition => ModelKind::Composition,
                KindArg::Sac => ModelKind::Sac,
            }),
            sources,
        }
    }
}

/// Runs `sfcomp import-torch`: imports and writes the blob; a summary goes to stderr.
///
/// # Errors
/// Whatever [`import`] refuses, or the output cannot be written.
pub fn run(args: &ImportArgs) -> Result<(), Box<dyn std::error::Error>> {
    let cfg = args.config();
    let inputs: Vec<(PathBuf, String)> = cfg
        .sources
        .iter()
        .map(|(role, p)| {
            let flag = role.map_or("--weights", Role::flag);
            (p.clone(), format!("{flag} {}", p.display()))
        })
        .collect();
    let output = &args.output;
    crate::model_io::output::refuse_binary_on_terminal(output, Some("a blob"))?;
    crate::model_io::output::refuse_overwrite(output, &inputs, &[])?;
    let imported = import(&cfg)?;
    // Atomic, as a full disk must leave neither a truncated blob nor a
    // destroyed older file; a failure is no bad input (exit 1).
    crate::running::checkpoint::write_output(output, &imported.blob)?;
    crate::errln!(
        "wrote {}: {} model, {}/{}, {} tensors, {} bytes",
        crate::model_io::output::shown(output),
        imported.kind.name(),
        cfg.env,
        cfg.features,
        imported.tensors,
        imported.blob.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests;
