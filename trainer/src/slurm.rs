//! Slurm batch scripts: a job array (one task per experiment run, or per
//! tuning worker) and the job that depends on it, written for `sbatch` and,
//! with `--submit`, submitted.

use std::path::{Path, PathBuf};
use std::process::Command;
use thiserror::Error;

/// Why a script could not be written or submitted.
#[derive(Debug, Error)]
pub enum SlurmError {
    /// A script or folder that could not be written.
    #[error("{}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// `sbatch` did not start.
    #[error("sbatch: {0} (is Slurm installed? the scripts are written; submit them where it is)")]
    NoSbatch(String),
    /// `sbatch` refused the script.
    #[error("sbatch {}: {message}", script.display())]
    Refused {
        /// The script.
        script: PathBuf,
        /// What sbatch printed.
        message: String,
    },
}

/// One batch script.
#[derive(Clone, Debug)]
pub struct Batch {
    /// `--job-name`.
    pub name: String,
    /// Array tasks `1..=n` (`None`: a single job).
    pub array: Option<usize>,
    /// `--cpus-per-task`.
    pub cpus: usize,
    /// Where the job's output goes (`%a` is the array task).
    pub log: PathBuf,
    /// The folder the command runs in.
    pub cwd: PathBuf,
    /// The command (`$SLURM_ARRAY_TASK_ID` may appear as an argument of its own).
    pub command: Vec<String>,
}

/// Whether `s` reads as itself to the shell and to sbatch: not empty, and only
/// characters neither gives a meaning.
fn plain(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=:,+@%".contains(c))
}

/// The shell word for `s`: as it is where it is safe, else in single quotes;
/// `$SLURM_ARRAY_TASK_ID` stays a variable.
pub fn quote(s: &str) -> String {
    if s == "$SLURM_ARRAY_TASK_ID" {
        return "\"$SLURM_ARRAY_TASK_ID\"".into();
    }
    if plain(s) {
        s.into()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// A value in an `#SBATCH` line: as it is where it is safe, else in double
/// quotes. sbatch splits those lines itself, not the shell: quotes group,
/// a backslash escapes the next character (inside quotes too), and an
/// unquoted `#` starts a comment.
pub fn sbatch_quote(s: &str) -> String {
    if plain(s) {
        s.into()
    } else {
        format!("\"{}\"", s.replace('\\', r"\\").replace('"', r#"\""#))
    }
}

impl Batch {
    /// The script's text.
    pub fn script(&self) -> String {
        let mut s = String::from("#!/bin/bash\n");
        s += &format!("#SBATCH --job-name={}\n", sbatch_quote(&self.name));
        if let Some(n) = self.array {
            s += &format!("#SBATCH --array=1-{n}\n");
        }
        s += &format!("#SBATCH --cpus-per-task={}\n", self.cpus);
        // sbatch expands `%` in the file name (`%a`, the array task) and
        // everywhere else in the path: a `%` of the folder is written `%%`.
        let log = match (self.log.parent(), self.log.file_name()) {
            (Some(dir), Some(file)) => format!(
                "{}/{}",
                dir.display().to_string().replace('%', "%%"),
                file.to_string_lossy()
            ),
            _ => self.log.display().to_string(),
        };
        s += &format!("#SBATCH --output={}\n", sbatch_quote(&log));
        s += "# Written by sfcomp; the folders must be shared by the nodes that run it.\n";
        s += "set -euo pipefail\n";
        s += &format!("cd {}\n", quote(&self.cwd.display().to_string()));
        let words: Vec<String> = self.command.iter().map(|w| quote(w)).collect();
        s += &format!("exec {}\n", words.join(" "));
        s
    }

    /// Writes the script to `path` (executable), through a temporary file.
    ///
    /// # Errors
    /// [`SlurmError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), SlurmError> {
        let io = |e| SlurmError::Io(path.to_path_buf(), e);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        if let Some(dir) = self.log.parent() {
            std::fs::create_dir_all(dir).map_err(|e| SlurmError::Io(dir.to_path_buf(), e))?;
        }
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.script()).map_err(io)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&tmp, std::fs::Permissions::from_mode(0o755)).map_err(io)?;
        }
        std::fs::rename(&tmp, path).map_err(io)
    }
}

/// `sbatch --parsable [--dependency=afterok:JOB] SCRIPT`; returns the job id.
///
/// # Errors
/// [`SlurmError::NoSbatch`], [`SlurmError::Refused`].
pub fn submit(script: &Path, after: Option<&str>) -> Result<String, SlurmError> {
    let mut c = Command::new(std::env::var_os("SFCOMP_SBATCH").unwrap_or_else(|| "sbatch".into()));
    c.arg("--parsable");
    if let Some(job) = after {
        c.arg(format!("--dependency=afterok:{job}"));
    }
    let out = c
        .arg(script)
        .output()
        .map_err(|e| SlurmError::NoSbatch(e.to_string()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let id = stdout
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    if !out.status.success() || id.is_empty() {
        return Err(SlurmError::Refused {
            script: script.to_path_buf(),
            message: format!(
                "{}{}",
                stdout.trim(),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        });
    }
    Ok(id)
}

/// The path as an absolute one (the scripts run elsewhere).
pub fn absolute(p: &Path) -> PathBuf {
    std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_quote_what_the_shell_would_split() {
        assert_eq!(quote("runs/a-b_1.toml"), "runs/a-b_1.toml");
        assert_eq!(quote("a b"), "'a b'");
        assert_eq!(quote("it's"), r"'it'\''s'");
        assert_eq!(quote(""), "''");
        assert_eq!(quote("$HOME"), "'$HOME'");
        let b = Batch {
            name: "sfcomp-x".into(),
            array: Some(3),
            cpus: 2,
            log: "/o/slurm/run-%a.log".into(),
            cwd: "/work dir".into(),
            command: vec![
                "/bin/sfcomp".into(),
                "--only-run".into(),
                "$SLURM_ARRAY_TASK_ID".into(),
            ],
        };
        let s = b.script();
        assert!(s.contains("#SBATCH --array=1-3\n"), "{s}");
        assert!(s.contains("#SBATCH --cpus-per-task=2\n"));
        assert!(s.contains("cd '/work dir'\n"));
        assert!(s.contains("#SBATCH --output=/o/slurm/run-%a.log\n"), "{s}");
        assert!(
            s.ends_with("exec /bin/sfcomp --only-run \"$SLURM_ARRAY_TASK_ID\"\n"),
            "{s}"
        );
    }

    #[test]
    fn sbatch_lines_quote_spaces_quotes_and_percent_signs() {
        assert_eq!(sbatch_quote("sfcomp-tune-a_b.1"), "sfcomp-tune-a_b.1");
        assert_eq!(sbatch_quote("a b"), "\"a b\"");
        assert_eq!(sbatch_quote(r#"say "hi" \ #1"#), r#""say \"hi\" \\ #1""#);
        let b = Batch {
            name: "sfcomp-tune-my study".into(),
            array: Some(2),
            cpus: 1,
            log: "/o 100%/slurm/worker-%a.log".into(),
            cwd: "/".into(),
            command: vec!["true".into()],
        };
        let s = b.script();
        assert!(
            s.contains("#SBATCH --job-name=\"sfcomp-tune-my study\"\n"),
            "{s}"
        );
        assert!(
            s.contains("#SBATCH --output=\"/o 100%%/slurm/worker-%a.log\"\n"),
            "{s}"
        );
    }
}
