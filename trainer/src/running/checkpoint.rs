//! Checkpoints: everything needed to continue a run, as one verified unit.
//!
//! Layout of `run/checkpoint/`: one folder per checkpoint, `g<generation>/`,
//! holding `state.safetensors`, `buffer.safetensors` (optional) and `best.sfc`
//! (optional: the networks of the best evaluation so far), and `manifest.json`,
//! which names the current folder and records, for every file, its size and
//! CRC-64 (`CRC_64_XZ`), plus the step, the counters ([`TrainState`]), the
//! agent, the full resolved config (TOML) and its CRC-64; its last line is the
//! CRC-64 of the rest (`#crc64 <hex>`).
//!
//! `state.safetensors` holds, as f32 tensors: the online networks under their
//! blob names (`policy.*`, `sf1.SF.*` / `critic1.Q.*`, ...), the target twins
//! (`target.` + name), `log_alpha`, and the Adam moments of every parameter
//! (`adam.<sf|policy|alpha>.<m|v>.` + name); its metadata holds the counters
//! and the Adam step counts. `buffer.safetensors` holds the replay buffer's arrays.
//!
//! Commit protocol (SQLite's): every file of the new folder is written and
//! fsynced, the folder is fsynced, then the manifest is written to a temporary
//! name, fsynced, renamed over `manifest.json`, and `checkpoint/` is fsynced.
//! Only then are older folders removed. A crash at any point leaves the previous
//! manifest and the folder it names intact; a reader verifies every checksum
//! before using any byte ([`verify`]) and names the file that does not match.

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
pub const FORMAT: &str = "sfcomp-checkpoint-2";

/// The manifest's file name in `run/checkpoint/`.
pub const MANIFEST: &str = "manifest.json";

const CRC64: crc::Crc<u64> = crc::Crc::<u64>::new(&crc::CRC_64_XZ);

/// CRC-64/XZ of `bytes`, as 16 hex digits.
pub fn crc64(bytes: &[u8]) -> String {
    format!("{:016x}", CRC64.checksum(bytes))
}

/// One file of a checkpoint, as the manifest records it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileSum {
    /// Its name inside the checkpoint folder.
    pub name: String,
    /// Its size.
    pub bytes: u64,
    /// Its CRC-64/XZ (16 hex digits).
    pub crc64: String,
}

/// `run/checkpoint/manifest.json`: the commit record of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: String,
    /// Counts checkpoints of the run; the folder is `g<generation>` (12 digits).
    pub generation: u64,
    /// The checkpoint's folder inside `run/checkpoint/`.
    pub dir: String,
    /// Vector steps of the checkpoint (`state.steps`).
    pub step: u64,
    /// The counters.
    pub state: TrainState,
    /// The agent (name), e.g. `dacgpi`.
    pub agent: String,
    /// The full resolved config of the run, as TOML.
    pub config: String,
    /// CRC-64/XZ of `config`.
    pub config_crc64: String,
    /// Every file of the folder with its size and checksum.
    pub files: Vec<FileSum>,
}

impl Manifest {
    /// The run's config as the checkpoint recorded it.
    ///
    /// # Errors
    /// [`CheckpointError::Config`] if it does not parse.
    pub fn config(&self, path: &Path) -> Result<crate::config::Config, CheckpointError> {
        let table: toml::Table = toml::from_str(&self.config).map_err(|e| {
            CheckpointError::Config(
                path.to_path_buf(),
                crate::config::ConfigError::BadToml {
                    origin: path.display().to_string(),
                    message: e.to_string(),
                },
            )
        })?;
        crate::config::from_table(table).map_err(|e| CheckpointError::Config(path.to_path_buf(), e))
    }

    /// The entry of file `name`.
    pub fn file(&self, name: &str) -> Option<&FileSum> {
        self.files.iter().find(|f| f.name == name)
    }
}

/// A checkpoint whose manifest and files were read and all checksums matched.
#[derive(Clone, Debug)]
pub struct Verified {
    /// The manifest.
    pub manifest: Manifest,
    /// The checkpoint folder.
    pub dir: PathBuf,
    /// Every file's bytes, by name.
    pub files: HashMap<String, Vec<u8>>,
}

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
    /// File system, writing a checkpoint.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// A file given to [`write_atomic`] could not be written; the path is the
    /// one the caller named, not the temporary beside it.
    #[error("cannot write {}: {}", .0.display(), .1)]
    Write(PathBuf, #[source] std::io::Error),
    /// A file of the checkpoint (its manifest or a file it lists) could not be read.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Read(PathBuf, #[source] std::io::Error),
    /// A file larger than a checkpoint's can be (a link to /dev/zero, a
    /// wrong file).
    #[error("checkpoint {}: more than {} bytes, the most this file can hold (is it the right file?)", .0.display(), .1)]
    TooLarge(PathBuf, u64),
    /// safetensors encoding.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Safetensors(PathBuf, #[source] safetensors::SafeTensorError),
    /// safetensors decoding: a file that passed its checksum but does not decode.
    #[error("checkpoint {}: {}", .0.display(), .1)]
    Decode(PathBuf, #[source] safetensors::SafeTensorError),
    /// A safetensors file that is not one of this trainer's checkpoints.
    #[error("checkpoint {}: not an {FORMAT} file", .0.display())]
    NotACheckpoint(PathBuf),
    /// The training state could not be encoded into the metadata.
    #[error("checkpoint {}: state: {}", .0.display(), .1)]
    State(PathBuf, #[source] serde_json::Error),
    /// The training state in the metadata could not be decoded.
    #[error("checkpoint {}: state: {}", .0.display(), .1)]
    StateDecode(PathBuf, #[source] serde_json::Error),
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
    /// The manifest does not parse or is not of this format.
    #[error("checkpoint manifest {}: {}", .0.display(), .1)]
    Manifest(PathBuf, String),
    /// A file whose size or checksum differs from the manifest's.
    #[error("checkpoint file {} is damaged: {what}; refusing to use the checkpoint", .path.display())]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What differs.
        what: String,
    },
    /// A checkpoint of the format before manifests and checksums.
    #[error("{} is a checkpoint of an older format (sfcomp-checkpoint-1, no checksums) that cannot be verified; train the run again", .0.display())]
    Legacy(PathBuf),
    /// The config recorded in the manifest does not parse.
    #[error("checkpoint manifest {}: config: {}", .0.display(), .1)]
    Config(PathBuf, #[source] crate::config::ConfigError),
}

/// Writes `bytes` to `path` so that no reader ever sees part of them: a
/// temporary file beside the file, fsynced, renamed over it, then the folder
/// fsynced; the temporary is removed again on any failure. A symlink is
/// followed and its target replaced (renaming over the link would leave the
/// file the user named untouched). A device node or FIFO is written through:
/// renaming over it would replace, say, `/dev/null` with a regular file.
///
/// # Errors
/// [`CheckpointError::Write`], naming `path`: a directory (or a path ending
/// in `/`), or the write, rename or fsync failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let fail = |e| CheckpointError::Write(path.to_path_buf(), e);
    let is_dir = || std::io::Error::new(std::io::ErrorKind::IsADirectory, "it is a directory");
    if path.as_os_str().as_encoded_bytes().ends_with(b"/") || path.file_name().is_none() {
        return Err(fail(std::io::Error::new(
            std::io::ErrorKind::IsADirectory,
            "it names a directory; give a file name",
        )));
    }
    // `metadata` follows links, also the kernel's magic ones (`/dev/stdout`
    // onto a pipe), which `read_link` cannot resolve to a path.
    match std::fs::metadata(path) {
        Ok(m) if m.is_dir() => return Err(fail(is_dir())),
        Ok(m) if !m.is_file() => return write_through(path, bytes).map_err(fail),
        _ => {}
    }
    let target = resolve_links(path).map_err(fail)?;
    let (Some(name), dir) = (target.file_name(), target.parent()) else {
        return Err(fail(is_dir()));
    };
    let dir = dir
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    // The folders this write creates, innermost first: a failed write removes
    // them again (those still empty), as it removes its temporary.
    let created: Vec<&Path> = dir
        .ancestors()
        .filter(|a| !a.as_os_str().is_empty())
        .take_while(|a| {
            matches!(std::fs::symlink_metadata(a), Err(e) if e.kind() == std::io::ErrorKind::NotFound)
        })
        .collect();
    let undo = |e: std::io::Error| {
        for d in &created {
            let _ = std::fs::remove_dir(d);
        }
        fail(e)
    };
    // The file replaced keeps its permissions (a private 0600 file stays
    // private).
    let replaced = std::fs::metadata(&target).ok().map(|m| m.permissions());
    std::fs::create_dir_all(dir).map_err(|e| undo(not_a_folder(dir).unwrap_or(e)))?;
    let (file, tmp) = create_temp(dir, name).map_err(undo)?;
    if let Some(p) = replaced {
        let _ = file.set_permissions(p);
    }
    let written = fill_synced(file, bytes).and_then(|()| std::fs::rename(&tmp, &target));
    if let Err(e) = written {
        // Also when the write itself failed: a full disk leaves part of the file.
        let _ = std::fs::remove_file(&tmp);
        return Err(undo(e));
    }
    sync_dir_io(dir).map_err(fail)
}

/// [`write_atomic`] of a file the user named (`export -o`, `import-torch
/// -o`): one this process may not write (mode 0444) is refused, as a shell's
/// `>` would be, instead of being replaced by the rename. The run's own files
/// go through [`write_atomic`] alone: a run folder made read-only by its
/// owner, or a umask of 0222, must not stop a training. `-` is standard
/// output, written as it is (a pipe, a terminal, or a file it appends to).
///
/// # Errors
/// As [`write_atomic`]; [`CheckpointError::Write`] for a file that cannot be
/// opened for writing.
pub fn write_output(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    if crate::model_io::output::is_dash(path) {
        use std::io::Write;
        let mut o = std::io::stdout().lock();
        return o
            .write_all(bytes)
            .and_then(|()| o.flush())
            .map_err(|e| CheckpointError::Write(PathBuf::from("standard output"), e));
    }
    if std::fs::metadata(path).is_ok_and(|m| m.is_file()) {
        std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| CheckpointError::Write(path.to_path_buf(), e))?;
    }
    write_atomic(path, bytes)
}

/// Where a folder of `dir` is a file, the error that says which: the OS's
/// own ("File exists", "Not a directory") names neither that file nor the cause.
fn not_a_folder(dir: &Path) -> Option<std::io::Error> {
    let file = dir
        .ancestors()
        .find(|a| std::fs::metadata(a).is_ok_and(|m| !m.is_dir()))?;
    Some(std::io::Error::new(
        std::io::ErrorKind::NotADirectory,
        format!("{} is a file, not a folder", file.display()),
    ))
}

/// `path` with every symlink of its last component followed (a dangling one
/// too: its target is the file to create).
fn resolve_links(path: &Path) -> std::io::Result<PathBuf> {
    let mut p = path.to_path_buf();
    // Linux's own limit (MAXSYMLINKS) for a cycle of links.
    for _ in 0..40 {
        match std::fs::symlink_metadata(&p) {
            Ok(m) if m.file_type().is_symlink() => {
                let to = std::fs::read_link(&p)?;
                p = match p.parent() {
                    Some(d) if to.is_relative() => d.join(to),
                    _ => to,
                };
            }
            _ => return Ok(p),
        }
    }
    Err(std::io::Error::other("too many levels of symbolic links"))
}

/// Writes into an existing special file (a device, a FIFO) as any program
/// would, so that `/dev/full` reports its error and `/dev/null` stays a node
/// (a FIFO without a reader: see [`open_special`]).
fn write_through(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = open_special(path)?;
    f.write_all(bytes)?;
    f.flush()
}

/// Opens an existing special file for writing. Opening a FIFO that no process
/// reads yet blocks until one does, as for any program; that wait is said on
/// stderr first rather than left silent. A reader's presence is probed with a
/// non-blocking open, kept until the real descriptor is open: were it closed
/// first, a reader such as `cat` would see its writers drop to none (EOF) and
/// leave, and the real open would then wait for ever.
fn open_special(path: &Path) -> std::io::Result<std::fs::File> {
    let open = || std::fs::OpenOptions::new().write(true).open(path);
    #[cfg(unix)]
    {
        use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
        if std::fs::metadata(path).is_ok_and(|m| m.file_type().is_fifo()) {
            let probe = std::fs::OpenOptions::new()
                .write(true)
                .custom_flags(nix::libc::O_NONBLOCK)
                .open(path);
            match probe {
                Ok(_probe) => return open(),
                Err(e) if e.raw_os_error() == Some(nix::libc::ENXIO) => crate::errln!(
                    "waiting for a process to read {} (a FIFO; Ctrl-C stops)",
                    path.display()
                ),
                Err(e) => return Err(e),
            }
        }
    }
    open()
}

/// Writes `bytes` to `path` (created or truncated) and fsyncs it.
fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    write_file_synced(path, bytes).map_err(|e| CheckpointError::Io(path.to_path_buf(), e))
}

fn write_file_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    fill_synced(std::fs::File::create(path)?, bytes)
}

fn fill_synced(mut f: std::fs::File, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    f.write_all(bytes)?;
    f.sync_all()
}

/// A new file in `dir` named after `name` and this process
/// (`.<name>.<pid>-<n>.tmp`), created exclusively: never an existing file (a
/// user's `x.sfc.tmp`, or the very input being exported), and never through a
/// symlink planted at that name, which `create_new` refuses to follow.
fn create_temp(dir: &Path, name: &std::ffi::OsStr) -> std::io::Result<(std::fs::File, PathBuf)> {
    let mut last = None;
    for n in 0..100u32 {
        let mut tmp = std::ffi::OsString::from(".");
        tmp.push(name);
        tmp.push(format!(".{}-{n}.tmp", std::process::id()));
        let tmp = dir.join(tmp);
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
        {
            Ok(f) => return Ok((f, tmp)),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| std::io::Error::other("no free temporary name")))
}

/// Fsyncs a folder (its entries: new names and renames). Only where the
/// platform allows opening a folder (Unix); elsewhere a no-op.
pub fn sync_dir(dir: &Path) -> Result<(), CheckpointError> {
    sync_dir_io(dir).map_err(|e| CheckpointError::Io(dir.to_path_buf(), e))
}

fn sync_dir_io(dir: &Path) -> std::io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    if cfg!(unix) {
        std::fs::File::open(dir)?.sync_all()?;
    }
    Ok(())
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

/// True if the run folder holds a checkpoint (a manifest, or a checkpoint of
/// the older format, which [`verify`] refuses by name).
pub fn exists(run: &Path) -> bool {
    dir(run).join(MANIFEST).is_file() || dir(run).join("state.safetensors").is_file()
}

/// Reads and checks the manifest only (no file is read).
///
/// # Errors
/// [`CheckpointError`]: missing, unreadable or damaged manifest, or one of the older format.
pub fn read_manifest(run: &Path) -> Result<Manifest, CheckpointError> {
    let d = dir(run);
    let path = d.join(MANIFEST);
    if !path.is_file() && d.join("state.safetensors").is_file() {
        return Err(CheckpointError::Legacy(d));
    }
    let text = read(&path, MANIFEST_BYTES)?;
    let bad = |what: String| Err(CheckpointError::Manifest(path.clone(), what));
    // The manifest's own checksum is its last line: `#crc64 <16 hex digits>`.
    let text = String::from_utf8_lossy(&text);
    let Some((json, sum)) = text.trim_end().rsplit_once("\n#crc64 ") else {
        return bad("no checksum line".into());
    };
    if sum.contains('\n') {
        return bad("data after its checksum line".into());
    }
    if sum.len() != 16 || !sum.bytes().all(|b| b.is_ascii_hexdigit()) {
        return bad(format!(
            "its checksum line `#crc64 {}` does not end in 16 hex digits",
            crate::input::shown(sum, 40)
        ));
    }
    if crc64(json.as_bytes()) != sum {
        return Err(CheckpointError::Damaged {
            path,
            what: format!(
                "crc64 {}, its checksum line says {sum}",
                crc64(json.as_bytes())
            ),
        });
    }
    let m: Manifest = serde_json::from_str(json)
        .map_err(|e| CheckpointError::Manifest(path.clone(), e.to_string()))?;
    if m.format != FORMAT {
        return bad(format!("format `{}`, expected `{FORMAT}`", m.format));
    }
    if crc64(m.config.as_bytes()) != m.config_crc64 {
        return bad("the config's checksum does not match".into());
    }
    if m.dir != gen_name(m.generation) || m.step != m.state.steps {
        return bad("folder or step inconsistent".into());
    }
    if !m.files.iter().any(|f| f.name == "state.safetensors")
        || m.files
            .iter()
            .any(|f| !KNOWN_FILES.contains(&f.name.as_str()))
    {
        return bad("file list".into());
    }
    Ok(m)
}

const KNOWN_FILES: [&str; 3] = ["state.safetensors", "buffer.safetensors", "best.sfc"];

fn gen_name(generation: u64) -> String {
    format!("g{generation:012}")
}

/// Reads the manifest and every file it lists, and checks each file's size and
/// checksum; nothing of a checkpoint is used before this passed.
///
/// # Errors
/// [`CheckpointError::Damaged`] naming the file, or as [`read_manifest`].
pub fn verify(run: &Path) -> Result<Verified, CheckpointError> {
    let manifest = read_manifest(run)?;
    let d = dir(run).join(&manifest.dir);
    let mut files = HashMap::new();
    for f in &manifest.files {
        let path = d.join(&f.name);
        // No more than the manifest says is read: a file grown past it (or
        // a link to /dev/zero) is refused, not read to the end of memory.
        let bytes = match read(&path, f.bytes) {
            Err(CheckpointError::TooLarge(..)) => {
                return Err(CheckpointError::Damaged {
                    path,
                    what: format!("more than the {} bytes the manifest says", f.bytes),
                })
            }
            r => r?,
        };
        let what = if bytes.len() as u64 != f.bytes {
            Some(format!(
                "{} bytes, the manifest says {}",
                bytes.len(),
                f.bytes
            ))
        } else {
            let c = crc64(&bytes);
            (c != f.crc64).then(|| format!("crc64 {c}, the manifest says {}", f.crc64))
        };
        if let Some(what) = what {
            return Err(CheckpointError::Damaged { path, what });
        }
        files.insert(f.name.clone(), bytes);
    }
    Ok(Verified {
        manifest,
        dir: d,
        files,
    })
}

/// Drops the replay buffer from the run's checkpoint (a finished run's buffer is
/// only disk space): a new manifest without it is committed, then the file removed.
///
/// # Errors
/// [`CheckpointError`].
pub fn discard_buffer(run: &Path) -> Result<(), CheckpointError> {
    let mut m = read_manifest(run)?;
    if m.file("buffer.safetensors").is_none() {
        return Ok(());
    }
    m.files.retain(|f| f.name != "buffer.safetensors");
    commit_manifest(run, &m)?;
    let p = dir(run).join(&m.dir).join("buffer.safetensors");
    std::fs::remove_file(&p).map_err(|e| CheckpointError::Io(p, e))
}

fn commit_manifest(run: &Path, m: &Manifest) -> Result<(), CheckpointError> {
    let path = dir(run).join(MANIFEST);
    let json = serde_json::to_string_pretty(m)
        .map_err(|e| CheckpointError::Manifest(path.clone(), e.to_string()))?;
    let text = format!("{json}\n#crc64 {}\n", crc64(json.as_bytes()));
    write_atomic(&path, text.as_bytes())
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

/// Saves the learner (networks, targets, temperatures, optimisers), the counters,
/// if given the replay buffer and the best networks' blob, as a new checkpoint
/// of `run` (see the module's commit protocol); returns its manifest.
///
/// # Errors
/// [`CheckpointError`]; the previous checkpoint is then still the current one.
#[allow(clippy::too_many_arguments)]
pub fn save(
    run: &Path,
    cfg: &crate::config::Config,
    kind: ModelKind,
    learner: &Learner,
    state: &TrainState,
    buffer: Option<&ReplayBuffer>,
    best: Option<&[u8]>,
) -> Result<Manifest, CheckpointError> {
    let d = dir(run);
    std::fs::create_dir_all(&d).map_err(|e| CheckpointError::Io(d.clone(), e))?;
    let generation = read_manifest(run).map_or(0, |m| m.generation) + 1;
    let name = gen_name(generation);
    let g = d.join(&name);
    if g.exists() {
        // Left by a save that crashed before its manifest: never current.
        std::fs::remove_dir_all(&g).map_err(|e| CheckpointError::Io(g.clone(), e))?;
    }
    std::fs::create_dir_all(&g).map_err(|e| CheckpointError::Io(g.clone(), e))?;
    let path = g.join("state.safetensors");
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
    let mut files = Vec::new();
    let mut put = |file: &str, bytes: &[u8]| -> Result<(), CheckpointError> {
        write_synced(&g.join(file), bytes)?;
        files.push(FileSum {
            name: file.into(),
            bytes: bytes.len() as u64,
            crc64: crc64(bytes),
        });
        Ok(())
    };
    put("state.safetensors", &serialize(&ts, meta, &path)?)?;
    if let Some(b) = buffer {
        let bpath = g.join("buffer.safetensors");
        let arrays = b.arrays();
        let ts: Vec<(String, Vec<usize>, Vec<u8>)> = arrays
            .iter()
            .map(|(n, v, w)| ((*n).to_string(), vec![v.len() / w.max(&1), *w], to_bytes(v)))
            .collect();
        let mut bm = HashMap::new();
        bm.insert("format".into(), FORMAT.into());
        bm.insert("position".into(), b.position().to_string());
        bm.insert("steps".into(), state.steps.to_string());
        put("buffer.safetensors", &serialize(&ts, bm, &bpath)?)?;
    }
    if let Some(blob) = best {
        put("best.sfc", blob)?;
    }
    sync_dir(&g)?;
    let config = cfg.to_toml();
    let m = Manifest {
        format: FORMAT.into(),
        generation,
        dir: name.clone(),
        step: state.steps,
        state: state.clone(),
        agent: cfg.agent.name().to_string(),
        config_crc64: crc64(config.as_bytes()),
        config,
        files,
    };
    commit_manifest(run, &m)?;
    // Committed: older folders (and leftovers of crashed saves) are garbage now.
    if let Ok(entries) = std::fs::read_dir(&d) {
        for e in entries.flatten() {
            let n = e.file_name();
            let n = n.to_string_lossy();
            if n.starts_with('g') && n != name.as_str() && e.path().is_dir() {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    Ok(m)
}

/// The file at `path`, unless it holds more than `limit` bytes
/// ([`CheckpointError::TooLarge`]).
fn read(path: &Path, limit: u64) -> Result<Vec<u8>, CheckpointError> {
    crate::input::read_file(path, limit).map_err(|e| {
        // InvalidData: past the limit (`input::read_limited`).
        if e.kind() == std::io::ErrorKind::InvalidData {
            CheckpointError::TooLarge(path.to_path_buf(), limit)
        } else {
            CheckpointError::Read(path.to_path_buf(), e)
        }
    })
}

/// The largest manifest read: its JSON holds the run's config (at most the
/// 1 MiB a config file may have, escaped) and a short file list.
const MANIFEST_BYTES: u64 = 4 << 20;

fn metadata(path: &Path, bytes: &[u8]) -> Result<HashMap<String, String>, CheckpointError> {
    let (_, m) = SafeTensors::read_metadata(bytes)
        .map_err(|e| CheckpointError::Decode(path.to_path_buf(), e))?;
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

/// Restores a verified checkpoint into `learner` (same architecture) and, if
/// given, `buffer`; returns the counters.
///
/// # Errors
/// [`CheckpointError`], e.g. for a checkpoint of another env or agent.
pub fn load(
    v: &Verified,
    kind: ModelKind,
    learner: &mut Learner,
    buffer: Option<&mut ReplayBuffer>,
) -> Result<TrainState, CheckpointError> {
    let path = v.dir.join("state.safetensors");
    let bytes = v
        .files
        .get("state.safetensors")
        .ok_or_else(|| CheckpointError::NotACheckpoint(path.clone()))?;
    let meta = metadata(&path, bytes)?;
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Decode(path.clone(), e))?;
    let state: TrainState =
        serde_json::from_str(meta.get("state").map(String::as_str).unwrap_or(""))
            .map_err(|e| CheckpointError::StateDecode(path.clone(), e))?;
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
    if let (Some(b), Some(bytes)) = (buffer, v.files.get("buffer.safetensors")) {
        let bpath = v.dir.join("buffer.safetensors");
        let bm = metadata(&bpath, bytes)?;
        let bst = SafeTensors::deserialize(bytes)
            .map_err(|e| CheckpointError::Decode(bpath.clone(), e))?;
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
        let priority = bst.tensor("priority").ok().map(|t| from_bytes(t.data()));
        b.restore_priorities(priority.as_deref())?;
    }
    Ok(state)
}
