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
use sfcomp_core::arch::model_table;
use sfcomp_core::blob::writer::{write_model, BlobMeta, WriteError};
use sfcomp_core::blob::{Blob, ModelKind};
use sfcomp_core::task::{feature_dim, EnvId, FeatureSet};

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
            } => write!(f, "tensor `{name}` is given twice: in {first} and in {second}"),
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
                        write!(f, "\n    {n} (from {origin})")?;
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
                            "\n    {n}: shape {}, expected {expected} (from {origin})",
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

/// Whether a blob tensor is a vector (bias, LayerNorm weight) rather than a matrix.
fn is_vector(name: &str) -> bool {
    name.ends_with(".bias") || [".1.", ".4."].iter().any(|i| name.contains(i))
}

fn shape_str(s: &[usize]) -> String {
    let parts: Vec<String> = s.iter().map(|d| d.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

/// Reads every tensor of a PyTorch zip/pickle file (`torch.save`) or a
/// safetensors file, converted to `f32`. The format is recognised from the
/// first bytes. Nothing is allocated beyond [`limits`], whatever the file
/// holds; a panic (a bug: none is known) becomes [`ImportError::Internal`].
///
/// # Errors
/// Unreadable file, unknown format, a limit passed, a tensor that is not a
/// float tensor or whose shape does not fit the bytes present.
pub fn read_tensor_file(path: &Path) -> Result<Vec<RawTensor>, ImportError> {
    use std::io::Read;
    let io_err = |error| ImportError::Io {
        path: path.to_owned(),
        error,
    };
    let format_err = |message: String| ImportError::Format {
        path: path.to_owned(),
        message,
    };
    let file = std::fs::File::open(path).map_err(io_err)?;
    let too_big = || {
        format_err(format!(
            "larger than {} bytes, more than any model file: not read",
            limits::MAX_FILE_BYTES
        ))
    };
    if file
        .metadata()
        .is_ok_and(|m| m.is_file() && m.len() > limits::MAX_FILE_BYTES)
    {
        return Err(too_big());
    }
    let mut bytes = Vec::new();
    file.take(limits::MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(io_err)?;
    if bytes.len() as u64 > limits::MAX_FILE_BYTES {
        return Err(too_big());
    }
    let mut out = without_panics(|| read_tensor_bytes(&bytes))
        .map_err(|message| ImportError::Internal {
            path: path.to_owned(),
            message,
        })?
        .map_err(format_err)?;
    if out.is_empty() {
        return Err(ImportError::Empty {
            path: path.to_owned(),
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The tensors of a file's bytes, in file order (see [`read_tensor_file`]);
/// never panics, whatever the bytes.
///
/// # Errors
/// A message naming the problem (and the tensor, where there is one).
pub fn read_tensor_bytes(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    if bytes.starts_with(b"PK\x03\x04") {
        read_torch_zip(bytes).map_err(|e| format!("cannot read as a PyTorch zip file: {e}"))
    } else if bytes.first() == Some(&0x80) {
        Err(
            "looks like a legacy (pre-1.6, non-zip) torch.save file, which is not read: \
             re-save it with a current PyTorch (torch.save(torch.load(path), path))"
                .into(),
        )
    } else {
        read_safetensors(bytes)
    }
}

/// Limits of the readers: every input beyond them is refused with an error
/// before anything of its size is allocated (docs/reliability.md).
pub mod limits {
    /// Largest file read (the reference's largest network file is about 95 KB).
    pub const MAX_FILE_BYTES: u64 = 256 << 20;
    /// Largest `data.pkl` (the reference's are under 4 KB) and largest
    /// safetensors JSON header.
    pub const MAX_METADATA_BYTES: u64 = 1 << 20;
    /// Work of the pickle machine: values made plus values copied.
    pub const MAX_PICKLE_WORK: usize = 1 << 20;
    /// Deepest nesting of pickled values (a state dict needs 6).
    pub const MAX_PICKLE_DEPTH: u32 = 32;
    /// Most values of one tensor.
    pub const MAX_TENSOR_VALUES: usize = 1 << 24;
    /// Most values of all tensors of one file.
    pub const MAX_FILE_VALUES: usize = 1 << 25;
    /// Highest tensor rank.
    pub const MAX_RANK: usize = 8;
}

/// The float dtypes read, and how their bytes become `f32`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum FloatType {
    F32,
    F64,
    F16,
    Bf16,
}

impl FloatType {
    const fn size(self) -> usize {
        match self {
            FloatType::F32 => 4,
            FloatType::F64 => 8,
            FloatType::F16 | FloatType::Bf16 => 2,
        }
    }

    /// The value of element `i` of little-endian `bytes` (0.0 out of range,
    /// which the callers' bounds checks rule out).
    fn get(self, bytes: &[u8], i: usize) -> f32 {
        let s = self.size();
        let Some(b) = i.checked_mul(s).and_then(|at| bytes.get(at..at + s)) else {
            return 0.0;
        };
        match self {
            FloatType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            FloatType::F64 => {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]) as f32
            }
            FloatType::F16 => f16_to_f32(u16::from_le_bytes([b[0], b[1]])),
            FloatType::Bf16 => f32::from_bits(u32::from(u16::from_le_bytes([b[0], b[1]])) << 16),
        }
    }
}

/// IEEE half precision to `f32` (exact: every f16 is an f32).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = u32::from(h >> 15) << 31;
    let exp = u32::from((h >> 10) & 0x1f);
    let man = u32::from(h & 0x3ff);
    let bits = match exp {
        0 => {
            // Zero or subnormal: man * 2^-24, exact in f32.
            let v = man as f32 * (1.0 / 16_777_216.0);
            return if sign != 0 { -v } else { v };
        }
        0x1f => sign | 0x7f80_0000 | (man << 13),
        _ => sign | ((exp + 112) << 23) | (man << 13),
    };
    f32::from_bits(bits)
}

/// `shape`'s element count, checked against [`limits::MAX_TENSOR_VALUES`].
fn checked_numel(name: &str, shape: &[usize]) -> Result<usize, String> {
    if shape.len() > limits::MAX_RANK {
        return Err(format!(
            "tensor `{name}` has rank {} (at most {} is read)",
            shape.len(),
            limits::MAX_RANK
        ));
    }
    shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .filter(|&n| n <= limits::MAX_TENSOR_VALUES)
        .ok_or_else(|| {
            format!(
                "tensor `{name}` has shape {}: more values than the {} of a tensor that are read",
                shape_str(shape),
                limits::MAX_TENSOR_VALUES
            )
        })
}

/// Reads a safetensors file's tensors (float dtypes only).
fn read_safetensors(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    use safetensors::{Dtype, SafeTensors};
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]));
    if let Some(n) = n {
        if n > limits::MAX_METADATA_BYTES && n <= bytes.len() as u64 {
            return Err(format!(
                "safetensors header of {n} bytes (at most {} are read)",
                limits::MAX_METADATA_BYTES
            ));
        }
    }
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| format!("neither a PyTorch zip file (torch.save) nor safetensors: {e}"))?;
    let mut out = Vec::new();
    let mut total = 0usize;
    for (name, view) in st.tensors() {
        let ty = match view.dtype() {
            Dtype::F32 => FloatType::F32,
            Dtype::F64 => FloatType::F64,
            Dtype::F16 => FloatType::F16,
            Dtype::BF16 => FloatType::Bf16,
            other => return Err(non_float(&name, &format!("{other:?}"))),
        };
        let shape = view.shape().to_vec();
        let numel = checked_numel(&name, &shape)?;
        total = total.saturating_add(numel);
        if total > limits::MAX_FILE_VALUES {
            return Err(too_many_values());
        }
        let data = view.data();
        if numel.checked_mul(ty.size()) != Some(data.len()) {
            return Err(format!(
                "tensor `{name}` has {} bytes, its shape {} needs {numel} values of {} bytes",
                data.len(),
                shape_str(&shape),
                ty.size()
            ));
        }
        let data = (0..numel).map(|i| ty.get(data, i)).collect();
        out.push(RawTensor { name, shape, data });
    }
    Ok(out)
}

fn non_float(name: &str, dtype: &str) -> String {
    format!(
        "tensor `{name}` has dtype {dtype}: only float tensors (float32, float64, float16, bfloat16) are imported"
    )
}

fn too_many_values() -> String {
    format!(
        "the file's tensors hold more than {} values (the limit of a file)",
        limits::MAX_FILE_VALUES
    )
}

/// Reads a PyTorch zip file (`torch.save`, stored entries) with sfcomp's own
/// bounded pickle machine ([`pickle`]).
fn read_torch_zip(bytes: &[u8]) -> Result<Vec<RawTensor>, String> {
    use std::io::Read;
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| format!("not a readable zip archive: {e}"))?;
    let pkls: Vec<String> = zip
        .file_names()
        .filter_map(|n| n.ok().map(std::borrow::Cow::into_owned))
        .filter(|n| n == "data.pkl" || n.ends_with("/data.pkl"))
        .collect();
    let pkl_name = match &pkls[..] {
        [one] => one.clone(),
        [] => return Err("the zip holds no data.pkl: not a torch.save file".into()),
        _ => {
            return Err(format!(
                "the zip holds {} data.pkl entries; a torch.save file has one",
                pkls.len()
            ))
        }
    };
    let dir = pkl_name.strip_suffix("data.pkl").unwrap_or("").to_owned();
    let mut read_entry = |name: &str, limit: u64| -> Result<Option<Vec<u8>>, String> {
        let mut f = match zip.by_name(name) {
            Ok(f) => f,
            Err(zip::result::ZipError::FileNotFound) => return Ok(None),
            Err(e) => return Err(format!("zip entry `{name}`: {e}")),
        };
        let size = f.size();
        if size > limit || size > bytes.len() as u64 {
            return Err(format!(
                "zip entry `{name}` claims {size} bytes (at most {} are read here, and the file has {})",
                limit.min(bytes.len() as u64),
                bytes.len()
            ));
        }
        let mut buf = Vec::with_capacity(size as usize);
        (&mut f)
            .take(size)
            .read_to_end(&mut buf)
            .map_err(|e| format!("zip entry `{name}`: {e}"))?;
        // Read to the end so the zip reader checks the entry's CRC-32.
        let mut rest = [0u8; 1];
        let extra = f
            .read(&mut rest)
            .map_err(|e| format!("zip entry `{name}`: {e}"))?;
        if buf.len() as u64 != size || extra != 0 {
            return Err(format!(
                "zip entry `{name}` holds another number of bytes than its header's {size}"
            ));
        }
        Ok(Some(buf))
    };
    if let Some(order) = read_entry(&format!("{dir}byteorder"), 16)? {
        if order != b"little" {
            return Err(format!(
                "byteorder is `{}`: only little-endian files are read",
                String::from_utf8_lossy(&order)
            ));
        }
    }
    let pkl = read_entry(&pkl_name, limits::MAX_METADATA_BYTES)?
        .ok_or_else(|| format!("zip entry `{pkl_name}` vanished"))?;
    let root = pickle::Machine::run(&pkl).map_err(|e| format!("{pkl_name}: {e}"))?;
    let refs = pickle::state_dict(&root).map_err(|e| format!("{pkl_name}: {e}"))?;
    drop(root);
    let mut storages: BTreeMap<String, Vec<u8>> = BTreeMap::new();
    let mut out = Vec::with_capacity(refs.len());
    let mut total = 0usize;
    for t in refs {
        let name = &t.name;
        let numel = checked_numel(name, &t.shape)?;
        total = total.saturating_add(numel);
        if total > limits::MAX_FILE_VALUES {
            return Err(too_many_values());
        }
        let storage_bytes = t
            .storage_numel
            .checked_mul(t.ty.size())
            .filter(|&n| n as u64 <= limits::MAX_FILE_BYTES)
            .ok_or_else(|| {
                format!(
                    "tensor `{name}`: its storage of {} values is larger than any file read",
                    t.storage_numel
                )
            })?;
        if numel > 0 {
            // Last element reached: offset + sum((size_i - 1) * stride_i).
            let last = t
                .shape
                .iter()
                .zip(&t.stride)
                .try_fold(t.offset, |acc, (&d, &s)| {
                    acc.checked_add((d - 1).checked_mul(s)?)
                });
            if last.is_none_or(|l| l >= t.storage_numel) {
                return Err(format!(
                    "tensor `{name}`: shape {} with strides {} from offset {} reaches past its storage of {} values",
                    shape_str(&t.shape),
                    shape_str(&t.stride),
                    t.offset,
                    t.storage_numel
                ));
            }
        }
        let path = format!("{dir}data/{}", t.key);
        if !storages.contains_key(&t.key) {
            let data = read_entry(&path, limits::MAX_FILE_BYTES)?.ok_or_else(|| {
                format!("tensor `{name}`: its storage `{path}` is not in the zip")
            })?;
            storages.insert(t.key.clone(), data);
        }
        let data = &storages[&t.key];
        if data.len() != storage_bytes {
            return Err(format!(
                "tensor `{name}`: storage `{path}` has {} bytes, the pickle says {} values of {} bytes",
                data.len(),
                t.storage_numel,
                t.ty.size()
            ));
        }
        // Gather in row-major order through the strides (bounds checked above).
        let mut values = Vec::with_capacity(numel);
        let mut idx = vec![0usize; t.shape.len()];
        for _ in 0..numel {
            let at = idx
                .iter()
                .zip(&t.stride)
                .fold(t.offset, |acc, (&i, &s)| acc + i * s);
            values.push(t.ty.get(data, at));
            for d in (0..idx.len()).rev() {
                idx[d] += 1;
                if idx[d] < t.shape[d] {
                    break;
                }
                idx[d] = 0;
            }
        }
        out.push(RawTensor {
            name: t.name,
            shape: t.shape,
            data: values,
        });
    }
    Ok(out)
}

/// A bounded pickle machine for `torch.save` state dicts: the opcodes of
/// pickle protocols 2 to 5 that state dicts use, values shared (not copied)
/// through the memo, every container's nesting depth tracked, and the total
/// work (values made or copied) capped, so no input can take more than a few
/// tens of MB or more than a linear pass. It never recurses except in `Drop`,
/// which the depth limit bounds.
mod pickle {
    use super::{limits, FloatType};
    use std::collections::HashMap;
    use std::rc::Rc;

    /// A pickled value.
    #[derive(Clone, Debug)]
    pub(super) enum V {
        Global(String, String),
        Int(i64),
        Float,
        Str(String),
        Bytes,
        Bool,
        None,
        Tuple(Vec<Rc<Node>>),
        List(Vec<Rc<Node>>),
        Dict(Pairs),
        Reduce(Rc<Node>, Rc<Node>),
        Build(Rc<Node>, Rc<Node>),
        PersId(Rc<Node>),
    }

    /// A value and its nesting depth (1 for a scalar).
    #[derive(Clone, Debug)]
    pub(super) struct Node {
        depth: u32,
        pub(super) v: V,
    }

    impl V {
        /// What it is, in a few words (never its contents: they may be huge or deep).
        pub(super) fn kind(&self) -> String {
            match self {
                V::Global(m, n) => format!("the global {}.{}", short(m), short(n)),
                V::Int(i) => format!("the integer {i}"),
                V::Float => "a float".into(),
                V::Str(s) => format!("the string {:?}", short(s)),
                V::Bytes => "bytes".into(),
                V::Bool => "a bool".into(),
                V::None => "None".into(),
                V::Tuple(t) => format!("a tuple of {}", t.len()),
                V::List(l) => format!("a list of {}", l.len()),
                V::Dict(d) => format!("a dict of {}", d.len()),
                V::Reduce(f, _) => match &f.v {
                    V::Global(m, n) => format!("a call of {}.{}", short(m), short(n)),
                    _ => "a call".into(),
                },
                V::Build(..) => "a built object".into(),
                V::PersId(_) => "a persistent id".into(),
            }
        }
    }

    fn short(s: &str) -> String {
        if s.chars().count() > 48 {
            format!("{}...", s.chars().take(48).collect::<String>())
        } else {
            s.to_string()
        }
    }

    fn node(v: V) -> Result<Rc<Node>, String> {
        let child = |n: &Rc<Node>| n.depth;
        let depth = 1 + match &v {
            V::Tuple(t) | V::List(t) => t.iter().map(child).max().unwrap_or(0),
            V::Dict(d) => d
                .iter()
                .map(|(k, v)| child(k).max(child(v)))
                .max()
                .unwrap_or(0),
            V::Reduce(a, b) | V::Build(a, b) => child(a).max(child(b)),
            V::PersId(a) => child(a),
            _ => 0,
        };
        if depth > limits::MAX_PICKLE_DEPTH {
            return Err(format!(
                "values nested deeper than {} levels",
                limits::MAX_PICKLE_DEPTH
            ));
        }
        Ok(Rc::new(Node { depth, v }))
    }

    /// The machine's state.
    pub(super) struct Machine<'b> {
        input: &'b [u8],
        pos: usize,
        stack: Vec<Rc<Node>>,
        marks: Vec<usize>,
        memo: HashMap<u32, Rc<Node>>,
        work: usize,
    }

    impl<'b> Machine<'b> {
        /// Runs `input` to its STOP and returns the value left.
        pub(super) fn run(input: &'b [u8]) -> Result<Rc<Node>, String> {
            let mut m = Machine {
                input,
                pos: 0,
                stack: Vec::new(),
                marks: Vec::new(),
                memo: HashMap::new(),
                work: 0,
            };
            loop {
                let at = m.pos;
                match m.step() {
                    Ok(Some(v)) => return Ok(v),
                    Ok(None) => {}
                    Err(e) => return Err(format!("pickle byte {at}: {e}")),
                }
            }
        }

        fn charge(&mut self, n: usize) -> Result<(), String> {
            self.work = self.work.saturating_add(n);
            if self.work > limits::MAX_PICKLE_WORK {
                return Err(format!(
                    "the pickle makes or copies more than {} values (the limit of a state dict)",
                    limits::MAX_PICKLE_WORK
                ));
            }
            Ok(())
        }

        fn take(&mut self, n: usize) -> Result<&'b [u8], String> {
            let end = self.pos.checked_add(n).filter(|&e| e <= self.input.len());
            let Some(end) = end else {
                return Err(format!(
                    "needs {n} bytes, {} left (truncated pickle)",
                    self.input.len() - self.pos
                ));
            };
            let s = &self.input[self.pos..end];
            self.pos = end;
            Ok(s)
        }

        fn u8(&mut self) -> Result<u8, String> {
            Ok(self.take(1)?[0])
        }

        fn u32(&mut self) -> Result<u32, String> {
            let b = self.take(4)?;
            Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        }

        fn len_u64(&mut self) -> Result<usize, String> {
            let b = self.take(8)?;
            let n = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
            usize::try_from(n).map_err(|_| format!("length {n} is too large"))
        }

        fn line(&mut self) -> Result<String, String> {
            let rest = &self.input[self.pos..];
            let n = rest
                .iter()
                .take(256)
                .position(|&b| b == b'\n')
                .ok_or("a GLOBAL name without a newline in 256 bytes")?;
            let s = self.take(n + 1)?;
            String::from_utf8(s[..n].to_vec()).map_err(|_| "a GLOBAL name is not UTF-8".to_string())
        }

        fn string(&mut self, n: usize) -> Result<String, String> {
            let b = self.take(n)?;
            String::from_utf8(b.to_vec()).map_err(|_| "a string is not UTF-8".to_string())
        }

        fn push(&mut self, v: V) -> Result<(), String> {
            self.charge(1)?;
            let n = node(v)?;
            self.stack.push(n);
            Ok(())
        }

        fn pop(&mut self) -> Result<Rc<Node>, String> {
            let floor = self.marks.last().copied().unwrap_or(0);
            if self.stack.len() <= floor {
                return Err("stack underflow".into());
            }
            self.stack
                .pop()
                .ok_or_else(|| "stack underflow".to_string())
        }

        fn top(&self) -> Result<&Rc<Node>, String> {
            let floor = self.marks.last().copied().unwrap_or(0);
            if self.stack.len() <= floor {
                return Err("stack underflow".into());
            }
            self.stack
                .last()
                .ok_or_else(|| "stack underflow".to_string())
        }

        fn pop_mark(&mut self) -> Result<Vec<Rc<Node>>, String> {
            let m = self.marks.pop().ok_or("no MARK to pop to")?;
            Ok(self.stack.split_off(m.min(self.stack.len())))
        }

        /// Takes the top container out for mutation: unshared, or a shallow
        /// copy charged to the work limit.
        fn pop_owned(&mut self) -> Result<V, String> {
            let top = self.pop()?;
            match Rc::try_unwrap(top) {
                Ok(n) => Ok(n.v),
                Err(shared) => {
                    let len = match &shared.v {
                        V::List(l) | V::Tuple(l) => l.len(),
                        V::Dict(d) => d.len(),
                        _ => 0,
                    };
                    self.charge(len)?;
                    Ok(shared.v.clone())
                }
            }
        }

        fn memo_put(&mut self, key: u32) -> Result<(), String> {
            let top = self.top()?.clone();
            self.charge(1)?;
            self.memo.insert(key, top);
            Ok(())
        }

        fn memo_get(&mut self, key: u32) -> Result<(), String> {
            let v = self
                .memo
                .get(&key)
                .cloned()
                .ok_or_else(|| format!("memo entry {key} is not set"))?;
            self.charge(1)?;
            self.stack.push(v);
            Ok(())
        }

        fn step(&mut self) -> Result<Option<Rc<Node>>, String> {
            let op = self.u8()?;
            match op {
                0x80 => {
                    let p = self.u8()?;
                    if p > 5 {
                        return Err(format!("pickle protocol {p} (at most 5 is read)"));
                    }
                }
                0x95 => {
                    self.take(8)?; // FRAME: its length only
                }
                b'.' => return self.pop().map(Some),
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    self.push(V::Global(module, name))?;
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (&module.v, &name.v) {
                        (V::Str(m), V::Str(n)) => {
                            let g = V::Global(m.clone(), n.clone());
                            self.push(g)?;
                        }
                        _ => return Err("STACK_GLOBAL of non-strings".into()),
                    }
                }
                b'q' => {
                    let k = self.u8()?;
                    self.memo_put(u32::from(k))?;
                }
                b'r' => {
                    let k = self.u32()?;
                    self.memo_put(k)?;
                }
                0x94 => {
                    let k = u32::try_from(self.memo.len()).map_err(|_| "memo too large")?;
                    self.memo_put(k)?;
                }
                b'h' => {
                    let k = self.u8()?;
                    self.memo_get(u32::from(k))?;
                }
                b'j' => {
                    let k = self.u32()?;
                    self.memo_get(k)?;
                }
                b')' => self.push(V::Tuple(Vec::new()))?,
                b']' => self.push(V::List(Vec::new()))?,
                b'}' => self.push(V::Dict(Vec::new()))?,
                b'N' => self.push(V::None)?,
                0x88 | 0x89 => self.push(V::Bool)?,
                b'(' => {
                    self.charge(1)?;
                    self.marks.push(self.stack.len());
                }
                b'1' => {
                    self.pop_mark()?;
                }
                b'0' => {
                    self.pop()?;
                }
                b'2' => {
                    let t = self.top()?.clone();
                    self.charge(1)?;
                    self.stack.push(t);
                }
                b't' => {
                    let items = self.pop_mark()?;
                    self.push(V::Tuple(items))?;
                }
                b'l' => {
                    let items = self.pop_mark()?;
                    self.push(V::List(items))?;
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(V::Tuple(items))?;
                }
                b'd' => {
                    let items = self.pop_mark()?;
                    let d = pairs(items)?;
                    self.push(V::Dict(d))?;
                }
                b'a' => {
                    let value = self.pop()?;
                    match self.pop_owned()? {
                        V::List(mut l) => {
                            l.push(value);
                            self.push(V::List(l))?;
                        }
                        other => return Err(format!("APPEND to {}", other.kind())),
                    }
                }
                b'e' => {
                    let items = self.pop_mark()?;
                    match self.pop_owned()? {
                        V::List(mut l) => {
                            l.extend(items);
                            self.push(V::List(l))?;
                        }
                        other => return Err(format!("APPENDS to {}", other.kind())),
                    }
                }
                b's' | b'u' => {
                    let items = if op == b's' {
                        let v = self.pop()?;
                        let k = self.pop()?;
                        vec![k, v]
                    } else {
                        self.pop_mark()?
                    };
                    let new = pairs(items)?;
                    match self.pop_owned()? {
                        V::Dict(mut d) => {
                            d.extend(new);
                            self.push(V::Dict(d))?;
                        }
                        other => return Err(format!("SETITEM on {}", other.kind())),
                    }
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let s = self.string(n)?;
                    self.push(V::Str(s))?;
                }
                0x8c => {
                    let n = usize::from(self.u8()?);
                    let s = self.string(n)?;
                    self.push(V::Str(s))?;
                }
                0x8d => {
                    let n = self.len_u64()?;
                    let s = self.string(n)?;
                    self.push(V::Str(s))?;
                }
                b'B' => {
                    let n = self.u32()? as usize;
                    self.take(n)?;
                    self.push(V::Bytes)?;
                }
                b'C' => {
                    let n = usize::from(self.u8()?);
                    self.take(n)?;
                    self.push(V::Bytes)?;
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(V::Int(i64::from(v)))?;
                }
                b'M' => {
                    let b = self.take(2)?;
                    let v = u16::from_le_bytes([b[0], b[1]]);
                    self.push(V::Int(i64::from(v)))?;
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(V::Int(i64::from(v)))?;
                }
                0x8a => {
                    let n = usize::from(self.u8()?);
                    if n > 8 {
                        return Err(format!("LONG1 of {n} bytes (at most 8 are read)"));
                    }
                    let b = self.take(n)?;
                    let mut x = [0u8; 8];
                    x[..n].copy_from_slice(b);
                    if n > 0 && b[n - 1] & 0x80 != 0 {
                        x[n..].fill(0xff); // sign-extend
                    }
                    self.push(V::Int(i64::from_le_bytes(x)))?;
                }
                b'G' => {
                    self.take(8)?;
                    self.push(V::Float)?;
                }
                b'Q' => {
                    let id = self.pop()?;
                    self.push(V::PersId(id))?;
                }
                b'R' | 0x81 => {
                    let args = self.pop()?;
                    let f = self.pop()?;
                    let ordered_dict = matches!(&f.v, V::Global(m, n)
                        if m == "collections" && n == "OrderedDict");
                    if ordered_dict {
                        self.push(V::Dict(Vec::new()))?;
                    } else {
                        self.push(V::Reduce(f, args))?;
                    }
                }
                b'b' => {
                    let state = self.pop()?;
                    let obj = self.pop()?;
                    if matches!(obj.v, V::Dict(_)) {
                        // A dict's state is its attributes (`_metadata`), not items.
                        self.charge(1)?;
                        self.stack.push(obj);
                    } else {
                        self.push(V::Build(obj, state))?;
                    }
                }
                other => {
                    return Err(format!(
                        "opcode {other:#04x} is not one a torch.save state dict uses"
                    ))
                }
            }
            Ok(None)
        }
    }

    /// Dict items: `(key, value)` pairs.
    type Pairs = Vec<(Rc<Node>, Rc<Node>)>;

    fn pairs(mut items: Vec<Rc<Node>>) -> Result<Pairs, String> {
        if !items.len().is_multiple_of(2) {
            return Err("a dict of an odd number of keys and values".into());
        }
        let mut out = Vec::with_capacity(items.len() / 2);
        let mut it = items.drain(..);
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            out.push((k, v));
        }
        Ok(out)
    }

    /// A tensor of the state dict: where its values are.
    pub(super) struct TensorRef {
        pub(super) name: String,
        pub(super) ty: FloatType,
        pub(super) key: String,
        pub(super) storage_numel: usize,
        pub(super) offset: usize,
        pub(super) shape: Vec<usize>,
        pub(super) stride: Vec<usize>,
    }

    /// The tensors of a state dict (`torch.save(net.state_dict(), path)`).
    pub(super) fn state_dict(root: &Node) -> Result<Vec<TensorRef>, String> {
        let root = match &root.v {
            // A TorchScript module's attributes.
            V::Build(obj, state) => match &obj.v {
                V::Reduce(f, _) if matches!(&f.v, V::Global(m, n) if m == "__torch__" && n == "Module") => {
                    state.as_ref()
                }
                _ => root,
            },
            _ => root,
        };
        let V::Dict(items) = &root.v else {
            return Err(format!(
                "holds {}, not a state dict (torch.save(net.state_dict(), path))",
                root.v.kind()
            ));
        };
        let mut out = Vec::with_capacity(items.len());
        for (i, (k, v)) in items.iter().enumerate() {
            let V::Str(name) = &k.v else {
                return Err(format!(
                    "state-dict key #{i} is {}, not a string",
                    k.v.kind()
                ));
            };
            out.push(tensor(name, v).map_err(|e| format!("tensor `{name}`: {e}"))?);
        }
        Ok(out)
    }

    fn global(n: &Node) -> Option<(&str, &str)> {
        match &n.v {
            V::Global(m, c) => Some((m, c)),
            _ => None,
        }
    }

    fn tuple(n: &Node, what: &str) -> Result<Vec<Rc<Node>>, String> {
        match &n.v {
            V::Tuple(t) => Ok(t.clone()),
            other => Err(format!("{what} is {}, expected a tuple", other.kind())),
        }
    }

    fn uint(n: &Node, what: &str) -> Result<usize, String> {
        match &n.v {
            V::Int(i) => usize::try_from(*i).map_err(|_| format!("{what} is {i}, expected >= 0")),
            other => Err(format!("{what} is {}, expected an integer", other.kind())),
        }
    }

    fn ints(n: &Node, what: &str) -> Result<Vec<usize>, String> {
        let t = tuple(n, what)?;
        if t.len() > limits::MAX_RANK {
            return Err(format!(
                "{what} has {} dimensions (at most {} are read)",
                t.len(),
                limits::MAX_RANK
            ));
        }
        t.iter().map(|d| uint(d, what)).collect()
    }

    fn tensor(name: &str, v: &Node) -> Result<TensorRef, String> {
        let V::Reduce(f, args) = &v.v else {
            return Err(format!("is {}, not a tensor", v.v.kind()));
        };
        match global(f) {
            Some(("torch._utils", "_rebuild_tensor_v2")) => rebuild(name, args),
            Some(("torch._utils", "_rebuild_parameter")) => {
                let a = tuple(args, "the arguments of _rebuild_parameter")?;
                let inner = a.first().ok_or("_rebuild_parameter without arguments")?;
                match &inner.v {
                    V::Reduce(g, args)
                        if global(g) == Some(("torch._utils", "_rebuild_tensor_v2")) =>
                    {
                        rebuild(name, args)
                    }
                    other => Err(format!("a parameter of {}, not of a tensor", other.kind())),
                }
            }
            Some(("torch._tensor", "_rebuild_from_type_v2")) => {
                let a = tuple(args, "the arguments of _rebuild_from_type_v2")?;
                match (a.first(), a.get(2)) {
                    (Some(g), Some(args))
                        if global(g) == Some(("torch._utils", "_rebuild_tensor_v2")) =>
                    {
                        rebuild(name, args)
                    }
                    _ => Err("a _rebuild_from_type_v2 of something other than a tensor".into()),
                }
            }
            _ => Err(format!("is {}, not a tensor", v.v.kind())),
        }
    }

    /// `_rebuild_tensor_v2(storage, storage_offset, size, stride, ...)`, the
    /// storage being the persistent id `('storage', torch.XStorage, key, location, numel)`.
    fn rebuild(name: &str, args: &Node) -> Result<TensorRef, String> {
        let a = tuple(args, "the arguments of _rebuild_tensor_v2")?;
        if a.len() < 4 {
            return Err(format!(
                "_rebuild_tensor_v2 with {} arguments, expected at least 4",
                a.len()
            ));
        }
        let V::PersId(id) = &a[0].v else {
            return Err(format!(
                "its storage is {}, expected a persistent id",
                a[0].v.kind()
            ));
        };
        let s = tuple(id, "its storage id")?;
        if s.len() != 5 {
            return Err(format!("its storage id has {} fields, expected 5", s.len()));
        }
        let (module, class) =
            global(&s[1]).ok_or_else(|| format!("its storage type is {}", s[1].v.kind()))?;
        let ty = match (module, class) {
            ("torch", "FloatStorage") => FloatType::F32,
            ("torch", "DoubleStorage") => FloatType::F64,
            ("torch", "HalfStorage") => FloatType::F16,
            ("torch", "BFloat16Storage") => FloatType::Bf16,
            _ => {
                let dtype = match class {
                    "ByteStorage" => "uint8",
                    "CharStorage" => "int8",
                    "ShortStorage" => "int16",
                    "IntStorage" => "int32",
                    "LongStorage" => "int64",
                    "BoolStorage" => "bool",
                    "ComplexFloatStorage" => "complex64",
                    "ComplexDoubleStorage" => "complex128",
                    c if c.starts_with("Float8") => "float8",
                    c if c.starts_with("QInt") || c.starts_with("QUInt") => "quantized",
                    _ => "unknown",
                };
                return Err(format!(
                    "has dtype {dtype} (storage {}.{}): only float tensors (float32, float64, float16, bfloat16) are imported",
                    short(module),
                    short(class)
                ));
            }
        };
        let V::Str(key) = &s[2].v else {
            return Err(format!("its storage key is {}", s[2].v.kind()));
        };
        if key.is_empty()
            || key.len() > 64
            || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
        {
            return Err(format!(
                "its storage key {:?} is not a name torch.save writes",
                short(key)
            ));
        }
        Ok(TensorRef {
            name: name.to_string(),
            ty,
            key: key.clone(),
            storage_numel: uint(&s[4], "its storage size")?,
            offset: uint(&a[1], "its storage offset")?,
            shape: ints(&a[2], "its shape")?,
            stride: {
                let st = ints(&a[3], "its stride")?;
                let rank = tuple(&a[2], "its shape")?.len();
                if st.len() != rank {
                    return Err(format!(
                        "its stride has {} dimensions, its shape {rank}",
                        st.len()
                    ));
                }
                st
            },
        })
    }
}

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

/// The blob's expected tensor table for a kind and shape.
fn table(kind: ModelKind, env: EnvId, d: usize) -> sfcomp_core::arch::Table {
    model_table(kind, env.obs_dim(), env.action_dim(), d)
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
    /// Blob to write.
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
    let imported = import(&cfg)?;
    // An output that cannot be written is no bad input: a plain error (exit 1).
    std::fs::write(&args.output, &imported.blob)
        .map_err(|error| format!("{}: {error}", args.output.display()))?;
    eprintln!(
        "wrote {}: {} model, {}/{}, {} tensors, {} bytes",
        args.output.display(),
        imported.kind.name(),
        cfg.env,
        cfg.features,
        imported.tensors,
        imported.blob.len()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn named(shape: &[usize]) -> Named {
        Named {
            shape: shape.to_vec(),
            data: vec![0.0; shape.iter().product()],
            origin: "test".into(),
        }
    }

    #[test]
    fn a_panic_while_reading_becomes_an_error_with_its_message() {
        let e = without_panics(|| -> u32 { panic!("boom {}", 7) }).unwrap_err();
        assert!(e.starts_with("boom 7 at "), "{e}");
        assert!(e.contains("import.rs"), "{e}");
        assert_eq!(without_panics(|| 5), Ok(5));
        // Outside the guard, panics still unwind as before.
        assert!(std::panic::catch_unwind(|| panic!("after")).is_err());
    }

    #[test]
    fn dropout_layout_is_renamed() {
        let mut t = BTreeMap::new();
        for i in ["0", "2", "4", "6", "8"] {
            t.insert(format!("sf1.SF.{i}.weight"), named(&[1]));
            t.insert(format!("sf1.SF.{i}.bias"), named(&[1]));
        }
        t.insert("sf2.SF.0.weight".into(), named(&[1]));
        t.insert("sf2.SF.2.weight".into(), named(&[1]));
        undo_dropout_indices(&mut t);
        let keys: Vec<&str> = t.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "sf1.SF.0.bias",
                "sf1.SF.0.weight",
                "sf1.SF.1.bias",
                "sf1.SF.1.weight",
                "sf1.SF.3.bias",
                "sf1.SF.3.weight",
                "sf1.SF.4.bias",
                "sf1.SF.4.weight",
                "sf1.SF.6.bias",
                "sf1.SF.6.weight",
                // Not the full dropout layout: left alone.
                "sf2.SF.0.weight",
                "sf2.SF.2.weight",
            ]
        );
    }

    #[test]
    fn fitting_shapes_finds_the_env() {
        let mut t = BTreeMap::new();
        for (name, [r, c]) in model_table(ModelKind::Composition, 10, 2, 5) {
            let shape = if is_vector(name) {
                vec![r as usize]
            } else {
                vec![r as usize, c as usize]
            };
            t.insert(name.to_string(), named(&shape));
        }
        assert_eq!(
            fitting_shapes(ModelKind::Composition, &t),
            [(EnvId::Pointer2d, FeatureSet::Regular)]
        );
    }
}
