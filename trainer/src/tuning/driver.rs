//! The Python side of a search: `trainer/tune/driver.py` (compiled into the
//! binary, written into the study's folder) run by the user's Python, which
//! must have Optuna. Its exit statuses and first output line carry what
//! [`TuneError`] says.

use super::TuneError;
use std::ffi::OsStr;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The driver's source.
pub const DRIVER: &str = include_str!("../../tune/driver.py");

/// What the driver needs from pip, for the message that names the command.
pub const PIP_PACKAGES: &str = "optuna matplotlib 'psycopg[binary]'";

/// What to pip-install for a missing `package`: the tuner's packages where
/// it is one of them, else the package (a database driver of another URL).
pub fn pip_install(package: &str) -> String {
    let ours = PIP_PACKAGES.split_whitespace().any(|p| {
        p.trim_matches('\'').split('[').next() == Some(package.split('[').next().unwrap_or(package))
    });
    if ours {
        PIP_PACKAGES.to_string()
    } else {
        crate::slurm::quote(package)
    }
}

/// The driver of one study folder.
#[derive(Clone, Debug)]
pub struct Driver {
    /// The Python interpreter.
    pub python: PathBuf,
    /// `<out>/driver.py`.
    pub script: PathBuf,
    /// `<out>/tune.json`.
    pub spec: PathBuf,
}

impl Driver {
    /// The driver of the study folder `out`, run by `python`.
    pub fn of(out: &Path, python: PathBuf) -> Self {
        Self {
            python,
            script: out.join("driver.py"),
            spec: out.join("tune.json"),
        }
    }

    /// `python driver.py VERB SPEC`: `spec` is tune.json's path, or `-` for its
    /// text on stdin.
    fn command(&self, verb: &str, spec: &OsStr) -> Command {
        let mut c = Command::new(&self.python);
        c.arg(&self.script).arg(verb).arg(spec);
        // Lines as they come, not in blocks: the workers' progress.
        c.env("PYTHONUNBUFFERED", "1");
        c
    }

    /// Runs `python driver.py VERB -` with `spec` on stdin; its status and
    /// output, with the storage URL's password masked: a `--python` that is
    /// no Python (`cat`, a wrapper that echoes) prints the spec it was given.
    fn run_on(&self, verb: &str, spec: &super::Spec) -> Result<Answer, TuneError> {
        let json = serde_json::to_string(spec)
            .map_err(|e| TuneError::Io(self.spec.clone(), std::io::Error::other(e)))?;
        let mut child = self
            .command(verb, OsStr::new("-"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| self.start_error(&e))?;
        // Written beside the reading of its output, so that neither side can
        // wait on a full pipe; a driver that exits early says why on its
        // output (the failed write is then of no interest).
        let writer = child.stdin.take().map(|mut stdin| {
            std::thread::spawn(move || {
                let _ = stdin.write_all(json.as_bytes());
            })
        });
        let out = child.wait_with_output().map_err(|e| self.start_error(&e));
        if let Some(w) = writer {
            let _ = w.join();
        }
        let out = out?;
        let masked = |b: &[u8]| mask_password(&String::from_utf8_lossy(b), &spec.storage);
        Ok(Answer {
            code: out.status.code(),
            stdout: masked(&out.stdout),
            stderr: masked(&out.stderr),
        })
    }

    fn start_error(&self, e: &std::io::Error) -> TuneError {
        TuneError::Python {
            python: self.python.display().to_string(),
            message: if e.kind() == std::io::ErrorKind::NotFound {
                "not found (give another with --python or SFCOMP_PYTHON)".into()
            } else {
                e.to_string()
            },
        }
    }

    /// Packages, storage and study: everything that can refuse before training.
    /// The spec goes on stdin, so that a refused study leaves the folder's
    /// tune.json as it was.
    ///
    /// # Errors
    /// [`TuneError::MissingPackage`], [`TuneError::Storage`], [`TuneError::Study`],
    /// [`TuneError::Python`], [`TuneError::Driver`].
    pub fn check(&self, spec: &super::Spec) -> Result<(), TuneError> {
        let out = self.run_on("check", spec)?;
        let first = out.stdout.lines().next().unwrap_or_default();
        let rest = |prefix: &str| first.strip_prefix(prefix).unwrap_or(first).to_string();
        let not_python = |what: String| {
            TuneError::Python {
            python: self.python.display().to_string(),
            message: format!("{what} instead of the tuning driver's answer: is it a Python interpreter with the tuner's packages?"),
        }
        };
        match out.code {
            Some(0) if first == "ok" => Ok(()),
            // (shown() escapes the quotes and controls already.)
            Some(0) => Err(not_python(format!(
                "exited 0 and printed \"{}\"",
                crate::input::shown(first, 80)
            ))),
            Some(c) if out.stdout.is_empty() && out.stderr.is_empty() => {
                Err(not_python(format!("exited {c} and printed nothing")))
            }
            Some(3) => Err(TuneError::MissingPackage {
                package: rest("missing "),
                python: self.python.display().to_string(),
            }),
            Some(4) => Err(TuneError::Storage {
                url: super::hide_password(&spec.storage),
                message: rest("storage ")
                    .split_once(": ")
                    .map_or_else(|| rest("storage "), |(_, m)| m.to_string()),
            }),
            Some(5) => Err(TuneError::Study(rest("study "))),
            Some(6) => Err(TuneError::Python {
                python: self.python.display().to_string(),
                message: format!(
                    "the driver it ran read {}: does this --python pass its stdin on?",
                    rest("stdin ")
                ),
            }),
            // The driver's own failure names driver.py (a traceback, or the
            // SyntaxError of a Python too old for it), and a signal is no
            // answer of the program; anything else is a program that never
            // ran the driver (`cat`, a shim that finds no interpreter).
            Some(c) if !out.stderr.contains("driver.py") => {
                let first = |t: &str| t.lines().find(|l| !l.trim().is_empty()).map(str::to_string);
                let line = first(&out.stderr)
                    .or_else(|| first(&out.stdout))
                    .unwrap_or_default();
                Err(not_python(format!(
                    "exited {c} and printed \"{}\"",
                    crate::input::shown(&line, 120)
                )))
            }
            code => Err(failed(
                "check",
                code,
                &format!("{}{}", out.stdout, out.stderr),
            )),
        }
    }

    /// Starts worker `index` (1-based); its lines go to this process's stdout.
    ///
    /// # Errors
    /// [`TuneError::Python`].
    pub fn spawn_worker(&self, index: usize) -> Result<Child, TuneError> {
        let mut c = self.command("worker", self.spec.as_os_str());
        // A pipe that closes when this process dies, even by kill -9: the
        // worker then stops (and checkpoints). The returned Child holds its
        // write end open.
        c.arg(index.to_string())
            .stdin(Stdio::piped())
            .env("SFCOMP_TUNE_STDIN", "pipe");
        c.spawn().map_err(|e| self.start_error(&e))
    }

    /// trials.csv, best.json and the figures, and the table on stdout.
    ///
    /// # Errors
    /// [`TuneError::Python`], [`TuneError::Driver`].
    pub fn report(&self, spec: &super::Spec) -> Result<(), TuneError> {
        // The spec on stdin, not the folder's tune.json: the study of a copied
        // folder is reported where it lies now (see tuning::found_in).
        let out = self.run_on("report", spec)?;
        crate::out!("{}", out.stdout);
        if out.code == Some(0) {
            crate::err!("{}", out.stderr);
            Ok(())
        } else {
            Err(failed("report", out.code, &out.stderr))
        }
    }
}

/// What a driver run by [`Driver::run_on`] answered.
struct Answer {
    /// Its exit status; `None` if a signal ended it.
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

/// A driver's failure with the last 12 lines of its output, each cut at 200
/// characters (the spec a wrapper echoed is one long line).
fn failed(verb: &str, code: Option<i32>, output: &str) -> TuneError {
    let tail: Vec<&str> = output.lines().filter(|l| !l.trim().is_empty()).collect();
    TuneError::Driver {
        verb: verb.into(),
        status: code.map_or_else(|| "a signal".into(), |c| format!("status {c}")),
        output: crate::input::clip_lines(&tail[tail.len().saturating_sub(12)..].join("\n"), 200),
    }
}

/// `text` with the password of the storage URL `url` replaced by `***`, as
/// written and as JSON escapes it.
fn mask_password(text: &str, url: &str) -> String {
    let mut text = text.to_string();
    for password in super::passwords(url) {
        let json = serde_json::to_string(password).unwrap_or_default();
        text = text
            .replace(password, "***")
            .replace(json.trim_matches('"'), "***");
    }
    text
}

/// The interpreter: `--python`, else `SFCOMP_PYTHON` (an empty one counts as
/// unset, as for the shell's variables), else `python3`.
pub fn python(flag: Option<&Path>) -> PathBuf {
    flag.map(Path::to_path_buf)
        .or_else(|| {
            std::env::var_os("SFCOMP_PYTHON")
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        })
        .unwrap_or_else(|| PathBuf::from("python3"))
}

#[cfg(test)]
mod tests {
    use super::mask_password;

    /// What a `--python` that echoes its stdin prints (the spec, one JSON
    /// line) reaches no message with the storage password in it.
    #[test]
    fn the_storage_password_is_masked_in_a_drivers_output() {
        let url = r#"postgresql://me:s3cr"t\x@db:5432/tune"#;
        let spec = serde_json::json!({ "study": "s", "storage": url }).to_string();
        let text = format!("cat: check: No such file\n{spec}\n{url}\n");
        let masked = mask_password(&text, url);
        assert!(!masked.contains("s3cr"), "{masked}");
        assert!(
            masked.contains("postgresql://me:***@db:5432/tune"),
            "{masked}"
        );
        assert_eq!(masked.matches("***").count(), 2, "{masked}");
        // A password given as an option of the URL.
        let url = "postgresql://me@db/tune?password=topsecret";
        let masked = mask_password(&format!("error: {url}"), url);
        assert_eq!(masked, "error: postgresql://me@db/tune?password=***");
        // No password, nothing to mask.
        let plain = "sqlite:///x.db and postgresql://me@db/tune";
        assert_eq!(mask_password(plain, "postgresql://me@db/tune"), plain);
        assert_eq!(mask_password(plain, "sqlite:///x.db"), plain);
    }
}
