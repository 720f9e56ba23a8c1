//! `--trace trace.csv`: one row per control tick, for plotting.
//!
//! Columns (S observation, A action, D features/heads of the model):
//!
//! | column | meaning |
//! | --- | --- |
//! | `episode`, `tick`, `time_s` | where in the flight |
//! | `segment`, `phase` | plan segment and `fixed` / `nav` / `hov` / `unknown` selected ON BOARD |
//! | `obs_0..obs_{S-1}` | true observation (plant state) |
//! | `reading_0..` | what the firmware read (after the sensor faults) |
//! | `w_0..w_{D-1}` | task weights the firmware acted under |
//! | `command_0..command_{A-1}` | firmware output |
//! | `applied_0..` | what reached the plant (after the actuator fault) |
//! | `safe` | 1 when the command was the safe action |
//! | `chosen_0..chosen_{A-1}` | head whose candidate gave each action component |
//! | `kappa_{j}_{k}` | DAC's kappa of head j for action component k |
//! | `reward` | reward of the tick's plant steps (true task) |
//! | `distance` | goal distance after the tick (m) |
//! | `compute_us` | wall-clock time of the on-board tick |
//!
//! Floats are written in Rust's shortest round-trip form (`NaN` for a NaN reading).

use std::fmt::Write as _;
use std::fs::{File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};

use crate::sim::StepRecord;

/// The temporaries of the traces being written. A trace's temporary is added
/// and removed under this lock, together with its creation and its rename, so
/// [`remove_temporaries`] (a signal's cleanup) never races them.
static TEMPORARIES: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn temporaries() -> MutexGuard<'static, Vec<PathBuf>> {
    TEMPORARIES.lock().unwrap_or_else(|e| e.into_inner())
}

/// Takes `temp` off the registry and returns the lock, for the caller to hold
/// across the rename or removal that follows.
fn unregister(temp: &Path) -> MutexGuard<'static, Vec<PathBuf>> {
    let mut temps = temporaries();
    temps.retain(|t| t != temp);
    temps
}

/// Removes the temporary file of every trace still being written, and returns
/// how many it removed with the registry's lock still held: a caller that
/// exits the process before releasing it leaves no window in which a new
/// temporary appears or one is renamed into place.
pub fn remove_temporaries() -> (usize, MutexGuard<'static, Vec<PathBuf>>) {
    let mut temps = temporaries();
    let n = temps
        .drain(..)
        .filter(|t| std::fs::remove_file(t).is_ok())
        .count();
    (n, temps)
}

/// The header row.
pub fn header<const S: usize, const A: usize, const D: usize>() -> String {
    let mut h = String::from("episode,tick,time_s,segment,phase");
    let mut cols = |prefix: &str, n: usize| {
        for i in 0..n {
            let _ = write!(h, ",{prefix}_{i}");
        }
    };
    cols("obs", S);
    cols("reading", S);
    cols("w", D);
    cols("command", A);
    cols("applied", A);
    h.push_str(",safe");
    for k in 0..A {
        let _ = write!(h, ",chosen_{k}");
    }
    for j in 0..D {
        for k in 0..A {
            let _ = write!(h, ",kappa_{j}_{k}");
        }
    }
    h.push_str(",reward,distance,compute_us");
    h
}

/// One row (without the newline), into `out` (cleared first).
pub fn row<const S: usize, const A: usize, const D: usize>(
    r: &StepRecord<S, A, D>,
    out: &mut String,
) {
    out.clear();
    let c = &r.command;
    let _ = write!(
        out,
        "{},{},{},{},{}",
        r.episode,
        r.tick,
        r.time_s,
        c.selection.segment,
        c.selection.phase.name()
    );
    let mut vals = |xs: &[f32]| {
        for x in xs {
            let _ = write!(out, ",{x}");
        }
    };
    vals(&r.truth);
    vals(&r.reading);
    vals(&c.selection.w);
    vals(&c.action);
    vals(&r.applied);
    let _ = write!(out, ",{}", u8::from(c.safe.is_some()));
    for k in c.chosen {
        let _ = write!(out, ",{k}");
    }
    for row in &c.kappa {
        for v in row {
            let _ = write!(out, ",{v}");
        }
    }
    let _ = write!(
        out,
        ",{},{},{}",
        r.reward,
        r.distance,
        r.compute_ns as f64 / 1000.0
    );
}

/// Writes the trace to any writer (buffer it: one write per row).
pub struct TraceWriter<W: Write> {
    out: W,
    line: String,
}

impl<W: Write> TraceWriter<W> {
    /// Writes the header for a model of sizes S, A, D.
    ///
    /// # Errors
    /// I/O.
    pub fn new<const S: usize, const A: usize, const D: usize>(mut out: W) -> io::Result<Self> {
        writeln!(out, "{}", header::<S, A, D>())?;
        Ok(Self {
            out,
            line: String::with_capacity(1024),
        })
    }

    /// Writes one row.
    ///
    /// # Errors
    /// I/O.
    pub fn write<const S: usize, const A: usize, const D: usize>(
        &mut self,
        r: &StepRecord<S, A, D>,
    ) -> io::Result<()> {
        row(r, &mut self.line);
        self.line.push('\n');
        self.out.write_all(self.line.as_bytes())
    }

    /// Flushes and returns the writer.
    ///
    /// # Errors
    /// I/O.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Opens an existing special file for writing. Opening a FIFO that no process
/// reads yet blocks until one does, as for any program; that wait is said on
/// stderr first rather than left silent. A reader's presence is probed with a
/// non-blocking open, kept until the real descriptor is open: were it closed
/// first, a reader such as `cat` would see its writers drop to none (EOF) and
/// leave, and the real open would then wait for ever.
fn open_special(path: &Path) -> io::Result<File> {
    // `File::create`'s flags, as a shell's `>` opens a device or a FIFO.
    let open = || File::create(path);
    #[cfg(unix)]
    {
        use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
        if std::fs::metadata(path).is_ok_and(|m| m.file_type().is_fifo()) {
            let probe = OpenOptions::new()
                .write(true)
                .custom_flags(nix::libc::O_NONBLOCK)
                .open(path);
            match probe {
                Ok(_probe) => return open(),
                Err(e) if e.raw_os_error() == Some(nix::libc::ENXIO) => eprintln!(
                    "waiting for a process to read {} (a FIFO; Ctrl-C stops)",
                    path.display()
                ),
                Err(e) => return Err(e),
            }
        }
    }
    open()
}

/// This process's stdout or stderr as a `File` (a duplicate of its
/// descriptor) if `path` names it, and whether it is stdout: the same file or
/// pipe however named (`/dev/stdout`, `/dev/stderr`, or the file one of them
/// is redirected to). Written through the shared descriptor, a trace neither
/// truncates a `>>` log nor is overwritten by what else goes there.
fn std_stream_file(path: &Path) -> Option<(File, bool)> {
    #[cfg(unix)]
    {
        use std::os::fd::AsFd;
        use std::os::unix::fs::MetadataExt;
        let a = std::fs::metadata(path).ok()?;
        let same = |fd: std::os::fd::BorrowedFd<'_>| {
            let f = File::from(fd.try_clone_to_owned().ok()?);
            let b = f.metadata().ok()?;
            ((a.dev(), a.ino()) == (b.dev(), b.ino())).then_some(f)
        };
        same(io::stdout().as_fd())
            .map(|f| (f, true))
            .or_else(|| same(io::stderr().as_fd()).map(|f| (f, false)))
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
}

/// Where the symbolic links at `path` lead (a link's relative target read
/// from its folder), up to 40 of them; `path` itself if it is no link. The
/// end may not exist yet.
fn follow_links(path: &Path) -> io::Result<PathBuf> {
    let mut p = path.to_path_buf();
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
    Err(io::Error::other("too many levels of symbolic links"))
}

/// The file a trace is written to, and how it gets to its path.
///
/// A regular file (or a path with nothing there yet) is written as a temporary
/// file in the same folder and renamed over the path by [`TraceFile::commit`],
/// so a failed run (full disk, refused flight) never leaves a half-written
/// trace nor clobbers an earlier one; dropping it uncommitted removes the
/// temporary. Anything else at the path is written through, as a plain open
/// would: a device node (`/dev/null`) or a FIFO (one without a reader: see
/// [`open_special`]); a symbolic link is followed, and the file it leads to is
/// written as above, the link kept. This process's stdout or stderr is written
/// through its descriptor. A signal that stops the
/// process removes the temporary too ([`remove_temporaries`], called by the
/// binary's signal thread).
pub struct TraceFile {
    file: Option<File>,
    path: PathBuf,
    temp: Option<PathBuf>,
    onto_stdout: bool,
}

impl TraceFile {
    /// Opens the trace output for `path`.
    ///
    /// # Errors
    /// The path is a directory (or ends in `/`), or the file cannot be created.
    pub fn create(path: &Path) -> io::Result<Self> {
        // The process's own stdout (`--trace /dev/stdout`): written through
        // its descriptor, sharing its offset, so that the trace neither
        // truncates a `>>` redirect nor is overwritten by the report (which
        // then goes to stderr, see `cli::run_cli`).
        if let Some((file, onto_stdout)) = std_stream_file(path) {
            return Ok(Self {
                file: Some(file),
                path: path.to_path_buf(),
                temp: None,
                onto_stdout,
            });
        }
        let is_dir_path = path.as_os_str().as_encoded_bytes().ends_with(b"/");
        // `metadata` follows links, also the kernel's magic ones
        // (`/dev/fd/N` onto a pipe), which `read_link` cannot resolve to a
        // path: what is no regular file is written through the path given.
        let existing = match std::fs::metadata(path) {
            Ok(m) => Some(m),
            Err(e) if e.kind() == io::ErrorKind::NotFound && !is_dir_path => None,
            Err(e) => return Err(e),
        };
        match existing {
            Some(m) if m.is_dir() || is_dir_path => {
                Err(io::Error::other("is a directory, not a file"))
            }
            Some(m) if !m.file_type().is_file() => Ok(Self {
                file: Some(open_special(path)?),
                path: path.to_path_buf(),
                temp: None,
                onto_stdout: false,
            }),
            regular => {
                // The regular file a link leads to (or is to create) is
                // replaced, not the link.
                let target = follow_links(path)?;
                if regular.is_some() {
                    // A file this process may not write (mode 0444) is not
                    // replaced behind its back, as a rename alone would.
                    OpenOptions::new().write(true).open(&target)?;
                }
                let mut temps = temporaries();
                let (file, temp) = create_temp(&target)?;
                temps.push(temp.clone());
                // The replacement keeps the permissions of the file it replaces.
                if let Some(m) = regular {
                    let _ = file.set_permissions(m.permissions());
                }
                Ok(Self {
                    file: Some(file),
                    path: target,
                    temp: Some(temp),
                    onto_stdout: false,
                })
            }
        }
    }

    /// Whether the trace is written onto this process's own stdout (then the
    /// report goes to stderr, see `cli::run_cli`).
    pub fn onto_stdout(&self) -> bool {
        self.onto_stdout
    }

    /// The file to write to (once).
    ///
    /// # Errors
    /// Called a second time.
    pub fn take(&mut self) -> io::Result<File> {
        self.file
            .take()
            .ok_or_else(|| io::Error::other("trace file already taken"))
    }

    /// Puts the written trace at its path: the temporary (closed, all written)
    /// renamed into place, or nothing to do for a file written through.
    ///
    /// # Errors
    /// The rename failed (the temporary is then removed).
    pub fn commit(mut self) -> io::Result<()> {
        drop(self.file.take());
        match self.temp.take() {
            Some(temp) => {
                let _held = unregister(&temp);
                std::fs::rename(&temp, &self.path).inspect_err(|_| {
                    let _ = std::fs::remove_file(&temp);
                })
            }
            None => Ok(()),
        }
    }
}

impl Drop for TraceFile {
    fn drop(&mut self) {
        drop(self.file.take());
        if let Some(temp) = self.temp.take() {
            let _held = unregister(&temp);
            let _ = std::fs::remove_file(&temp);
        }
    }
}

/// A new file beside `path`, named after it and this process, never an
/// existing one (`create_new`).
fn create_temp(path: &Path) -> io::Result<(File, PathBuf)> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::other("names no file"))?
        .to_string_lossy();
    // Short enough that a name of the longest length a folder takes (255
    // bytes) still has a temporary beside it.
    let mut cut = name.len().min(200);
    while !name.is_char_boundary(cut) {
        cut -= 1;
    }
    let name = &name[..cut];
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut last = None;
    for n in 0..100u32 {
        let temp = dir.join(format!(".{name}.{}-{n}.tmp", std::process::id()));
        match OpenOptions::new().write(true).create_new(true).open(&temp) {
            Ok(f) => return Ok((f, temp)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last = Some(e),
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| io::Error::other("no free temporary name")))
}
