//! `sfcomp tune`: Bayesian hyper-parameter search with Optuna, as the paper
//! tuned every agent (TPE, 100 searches each).
//!
//! ```text
//! check    the config, the search space (space), the storage URL    (here, in Rust)
//!          packages, the database, the study's identity              (driver check)
//! workers  K processes on one storage (SQLite file in the folder, or PostgreSQL
//!          shared by machines); each asks Optuna for a trial, trains it with
//!          `sfcomp train` in trials/NNNN, streams its evaluations to the pruner,
//!          tells the result; a heartbeat lets the others retry a dead worker's trial
//! report   trials.csv, best.json, history.png, importances.png   (driver report)
//!          best.toml, a preset of the best trial                  (best)
//! ```

mod best;
pub mod driver;
pub mod space;

pub use best::write_best_preset;
pub use driver::Driver;
pub use space::{Param, Sampled, SearchSpace, SpaceError, DEFAULT_SPACE};

use crate::config::{self, ConfigError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why a search could not start or finish.
#[derive(Debug, Error)]
pub enum TuneError {
    /// The search space file.
    #[error(transparent)]
    Space(Box<SpaceError>),
    /// The config every trial starts from.
    #[error(transparent)]
    Config(Box<ConfigError>),
    /// A search space file that cannot be read.
    #[error("--space {}: {}", .0.display(), .1)]
    SpaceFile(PathBuf, #[source] std::io::Error),
    /// A storage URL that is no database URL, or a database that refused.
    #[error("--storage {url}: {message}")]
    Storage {
        /// The URL, its password hidden.
        url: String,
        /// Why.
        message: String,
    },
    /// A `--study` that cannot name files and jobs.
    #[error("--study {0}: a study name is 1 to 100 letters, digits and `-_.+@`, not starting with `.` (it names the default --out folder and the Slurm job)")]
    StudyName(String),
    /// `--set` of a field the search space searches.
    #[error("--set {key}=...: `{key}` is searched by the search space ({origin}), and a trial's sampled value would replace the --set; to fix it, leave it out of the space (--space FILE)")]
    SetSearched {
        /// The field.
        key: String,
        /// The space (a file, or `built-in`).
        origin: String,
    },
    /// `--set` of a field the study's own flags give.
    #[error("--set {0}=...: the study's {0} is its --{0} flag (a --set would train another search than the one recorded)")]
    FixedBySet(String),
    /// An `--out` the default SQLite URL cannot hold.
    #[error("--out {}: the default storage, an SQLite file in that folder, cannot be named by a URL there (`{c}` is special in URLs): choose another --out, or give --storage", .out.display())]
    OutForSqlite {
        /// The folder.
        out: PathBuf,
        /// The character.
        c: char,
    },
    /// The interpreter did not start.
    #[error("Python {python}: {message}")]
    Python {
        /// The interpreter.
        python: String,
        /// Why.
        message: String,
    },
    /// A package the driver imports is missing.
    #[error("Python package `{package}` is missing from {python}; install it with: {python} -m pip install {}", driver::pip_install(.package))]
    MissingPackage {
        /// The pip name.
        package: String,
        /// The interpreter.
        python: String,
    },
    /// A study of that name that searches something else.
    #[error("study {0}")]
    Study(String),
    /// An `--out` folder that holds another study (another name or storage).
    #[error("--out {} holds study {held}, not {asked}: its trials/, trials.csv, best.json and best.toml are that study's; use another --out for this one", .out.display())]
    OtherStudy {
        /// The folder.
        out: PathBuf,
        /// The study it holds (and its storage where that differs).
        held: String,
        /// The study asked for.
        asked: String,
    },
    /// `--report` on a folder without a study.
    #[error("{} holds no study (no tune.json): give the --out folder of a `sfcomp tune` run", .0.display())]
    NoStudy(PathBuf),
    /// A study whose SQLite file is missing (a folder copied without its
    /// default one, a file moved or deleted).
    #[error("{}: the study's database is missing (copy it with the folder or put it back, or report the folder where the study ran)", .0.display())]
    NoDatabase(PathBuf),
    /// `--trials`, `--workers`, `--heartbeat` or `--slurm` out of range.
    #[error("{flag} must be between {low} and {high}, got {got}")]
    Range {
        /// The flag.
        flag: &'static str,
        /// Least value.
        low: u64,
        /// Largest value.
        high: u64,
        /// What was given.
        got: u64,
    },
    /// A file or folder that could not be written or read.
    #[error("{}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// A study folder's tune.json that is no study description (damaged, edited).
    #[error("{}: not the description of a study ({message}); restore it, or delete the folder's tune.json to start its study again from the same command (the trials in the storage stay)", .path.display())]
    BadSpecFile {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// An `--out` with a line break or another control character.
    #[error("--out {0}: a study folder's path has no control characters (they would break the Slurm file's lines and the logs)")]
    OutControl(String),
    /// `--workers` above 1 with `--slurm`.
    #[error("--workers {0} with --slurm: each task of the Slurm array runs one worker; for more workers, give a larger --slurm")]
    WorkersWithSlurm(usize),
    /// An `--out` whose path is not UTF-8.
    #[error("--out {0}: a study folder's path is UTF-8 (the study's description is JSON, and its storage a URL)")]
    OutNotUtf8(String),
    /// An `--out` that is a link to nothing.
    #[error("--out {}: is a link to a path that does not exist (make its target, or give the target itself)", .0.display())]
    OutDanglingLink(PathBuf),
    /// An `--out` below a file.
    #[error("--out {}: lies below {}, which is a file, not a folder", .out.display(), .file.display())]
    OutBelowFile {
        /// The folder asked for.
        out: PathBuf,
        /// The file on its path.
        file: PathBuf,
    },
    /// An `--out` that is a file.
    #[error("--out {}: is a file, not a folder", .0.display())]
    OutIsFile(PathBuf),
    /// An `--out` that is, or lies in, a training's run folder.
    #[error("--out {}: {} is the run folder of a training (its files and a study's would mix, and a resume or --force there would touch the study): choose another --out", .out.display(), .run.display())]
    OutInRun {
        /// The folder asked for.
        out: PathBuf,
        /// The run folder it is or lies in.
        run: PathBuf,
    },
    /// The driver failed in a way it has no message for.
    #[error("the tuning driver's {verb} stopped with {status}:\n{output}")]
    Driver {
        /// check, worker or report.
        verb: String,
        /// Its exit status.
        status: String,
        /// The last lines it printed.
        output: String,
    },
    /// Workers that failed (after the others finished and the report was written).
    #[error("{}", .0.join("; "))]
    Workers(Vec<String>),
    /// A Slurm command that failed.
    #[error(transparent)]
    Slurm(#[from] crate::slurm::SlurmError),
}

impl From<SpaceError> for TuneError {
    fn from(e: SpaceError) -> Self {
        Self::Space(Box::new(e))
    }
}

impl From<ConfigError> for TuneError {
    fn from(e: ConfigError) -> Self {
        Self::Config(Box::new(e))
    }
}

impl TuneError {
    /// Whether the error is the user's input (exit 2) rather than a failure (exit 1).
    pub fn is_input(&self) -> bool {
        matches!(
            self,
            Self::Space(_)
                | Self::Config(_)
                | Self::SpaceFile(..)
                | Self::Storage { .. }
                | Self::Python { .. }
                | Self::StudyName(_)
                | Self::FixedBySet(_)
                | Self::SetSearched { .. }
                | Self::OutForSqlite { .. }
                | Self::MissingPackage { .. }
                | Self::Study(_)
                | Self::OtherStudy { .. }
                | Self::NoStudy(_)
                | Self::NoDatabase(_)
                | Self::Range { .. }
                | Self::BadSpecFile { .. }
                | Self::OutIsFile(_)
                | Self::OutControl(_)
                | Self::OutDanglingLink(_)
                | Self::OutNotUtf8(_)
                | Self::OutBelowFile { .. }
                | Self::WorkersWithSlurm(_)
                | Self::OutInRun { .. }
        )
    }
}

/// What every worker of a study reads (`<out>/tune.json`): the study, the
/// trials' config and the search space, all checked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spec {
    /// Optuna's study name.
    pub study: String,
    /// Optuna's RDB storage URL.
    pub storage: String,
    /// Trials in all (over every worker).
    pub trials: usize,
    /// The agent searched for.
    pub agent: String,
    /// The robot.
    pub env: String,
    /// The preset every trial starts from (built-in name or absolute path).
    pub preset: String,
    /// `key=value` overrides of every trial.
    pub sets: Vec<String>,
    /// The preset's text (a built-in one's, or the file's). Part of the
    /// study's identity, so that a preset file edited between two runs of
    /// the study is refused as another search. (Empty in a tune.json written
    /// before it was recorded.)
    #[serde(default)]
    pub preset_config: String,
    /// The search space.
    pub space: serde_json::Value,
    /// The seed of every trial.
    pub seed: u64,
    /// What a trial's value is.
    pub objective: String,
    /// `median`, `hyperband` or `none`.
    pub pruner: String,
    /// Random trials before TPE models the results (and before the pruner prunes).
    pub startup_trials: usize,
    /// Training length of a trial (the pruner's largest step).
    pub episodes: usize,
    /// Seconds between a running trial's heartbeats.
    pub heartbeat_s: u64,
    /// Seconds without a heartbeat after which a trial counts as dead.
    pub grace_s: u64,
    /// Retries of a dead worker's trial.
    pub retries: usize,
    /// Worker threads of each trial's training (the cores shared by the workers).
    pub threads: usize,
    /// The study's folder (absolute).
    pub out: PathBuf,
    /// The `sfcomp` binary the trials run.
    pub sfcomp: PathBuf,
}

/// The objective every trial reports.
pub const OBJECTIVE: &str = "final eval return (the last evaluation of metrics.jsonl)";

/// `sqlite:///<out>/study.db`, the storage of a study on one machine.
pub fn default_storage(out: &Path) -> String {
    format!("sqlite:///{}", out.join("study.db").display())
}

/// Refuses what is not an RDB URL Optuna can open (`sqlite:///path`,
/// `postgresql://user@host/db`, `mysql://...`).
///
/// # Errors
/// [`TuneError::Storage`].
pub fn check_storage_url(url: &str) -> Result<(), TuneError> {
    let bad = |message: &str| TuneError::Storage {
        url: hide_password(url),
        message: message.into(),
    };
    let (scheme, rest) = url
        .split_once("://")
        .ok_or_else(|| bad("not a database URL (sqlite:///PATH or postgresql://USER@HOST/DB)"))?;
    let dialect = scheme.split('+').next().unwrap_or_default();
    match dialect {
        "sqlite" => {
            match sqlite_path(url) {
                None | Some("") => {
                    return Err(bad(
                        "an SQLite URL names its file: sqlite:///relative.db or sqlite:////absolute.db",
                    ))
                }
                Some(f) if f == ":memory:" || options(url).split('&').any(|o| o == "mode=memory") => {
                    return Err(bad(
                        "an in-memory SQLite database lives and dies with one process: the workers and \
                         the report would each see an empty study; name a file (sqlite:///study.db)",
                    ))
                }
                Some(_) => {}
            }
        }
        "postgresql" | "mysql" => {
            if rest
                .rsplit('@')
                .next()
                .is_none_or(|h| h.split('/').next().unwrap_or("").is_empty())
            {
                return Err(bad("names no host (postgresql://USER@HOST[:PORT]/DB)"));
            }
        }
        "postgres" => return Err(bad("SQLAlchemy spells it postgresql://, not postgres://")),
        _ => {
            return Err(bad(&format!(
                "unknown database `{scheme}` (Optuna's storages: sqlite, postgresql, mysql)"
            )))
        }
    }
    Ok(())
}

/// The file an SQLite URL names (`sqlite:///FILE[?OPTIONS]`, relative to the
/// current folder unless FILE starts with `/`); `None` for another database
/// and for an SQLite `file:` URI, which is passed on as written.
pub fn sqlite_file(url: &str) -> Option<&str> {
    sqlite_path(url).filter(|f| !f.starts_with("file:"))
}

/// What follows `sqlite:///` up to the options, `file:` URIs included;
/// `None` for another database or an SQLite URL without the third `/`.
fn sqlite_path(url: &str) -> Option<&str> {
    let (scheme, rest) = url.split_once("://")?;
    if scheme.split('+').next() != Some("sqlite") {
        return None;
    }
    let file = rest.strip_prefix('/')?;
    Some(file.split('?').next().unwrap_or(file))
}

/// A URL's options: what follows its `?` (empty without one).
fn options(url: &str) -> &str {
    url.split_once('?').map_or("", |(_, o)| o)
}

/// The first character of `path` that an SQLite URL cannot hold as it is:
/// SQLAlchemy reads `?` as the start of the URL's options and `%` as an
/// escape, and `#` ends a URL.
pub fn url_special(path: &str) -> Option<char> {
    path.chars().find(|c| "?%#".contains(*c))
}

/// `url` with a relative SQLite file made absolute (from the current folder),
/// as the study records it: the workers, the Slurm tasks and a later
/// `--report` start in other folders. Other URLs as they are.
///
/// # Errors
/// [`TuneError::Storage`] where the absolute path cannot stand in a URL.
pub fn absolute_storage(url: &str) -> Result<String, TuneError> {
    let Some(file) = sqlite_file(url).filter(|f| !f.starts_with('/')) else {
        return Ok(url.to_string());
    };
    let (scheme, _) = url.split_once("://").unwrap_or_default();
    let options = url
        .split_once('?')
        .map_or(String::new(), |(_, o)| format!("?{o}"));
    let path = crate::slurm::absolute(Path::new(file))
        .display()
        .to_string();
    if let Some(c) = url_special(&path) {
        return Err(TuneError::Storage {
            url: hide_password(url),
            message: format!(
                "the file is relative, and its absolute path {path} has `{c}`, which is special in URLs: give a file elsewhere"
            ),
        });
    }
    Ok(format!("{scheme}:///{path}{options}"))
}

/// `url` with its passwords replaced by `***`: the one of `user:password@`
/// and every option whose name ends in `password` (`password=`, libpq's
/// `sslpassword=`).
pub fn hide_password(url: &str) -> String {
    let url = match credentials(url) {
        Some((scheme, user, _, host)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_string(),
    };
    let Some((base, options)) = url.split_once('?') else {
        return url;
    };
    let options: Vec<String> = options
        .split('&')
        .map(|o| match o.split_once('=') {
            Some((k, v)) if k.ends_with("password") && !v.is_empty() => format!("{k}=***"),
            _ => o.to_string(),
        })
        .collect();
    format!("{base}?{}", options.join("&"))
}

/// The passwords of a storage URL (`scheme://user:password@host/...`, and
/// the options whose name ends in `password`), those that are not empty.
pub fn passwords(url: &str) -> Vec<&str> {
    let cred = credentials(url).map(|(_, _, p, _)| p);
    let from_options = options(url).split('&').filter_map(|o| {
        o.split_once('=')
            .filter(|(k, _)| k.ends_with("password"))
            .map(|(_, v)| v)
    });
    cred.into_iter()
        .chain(from_options)
        .filter(|p| !p.is_empty())
        .collect()
}

/// `scheme://user:password@host...` as its scheme, user, password and the
/// rest; `None` for a URL without `user:` credentials.
fn credentials(url: &str) -> Option<(&str, &str, &str, &str)> {
    let (scheme, rest) = url.split_once("://")?;
    let (cred, host) = rest.rsplit_once('@')?;
    let (user, password) = cred.split_once(':')?;
    Some((scheme, user, password, host))
}

/// Refuses `study` on `storage` in a folder that holds another study (its
/// tune.json): that study numbers the trials there from 0 as this one would,
/// so this one's trials would read, report and write over that one's.
///
/// # Errors
/// [`TuneError::OtherStudy`], [`TuneError::BadSpecFile`], [`TuneError::Io`].
pub fn check_folder(out: &Path, study: &str, storage: &str) -> Result<(), TuneError> {
    let path = out.join("tune.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(TuneError::Io(path, e)),
    };
    // Only the fields that say which study: a tune.json of another version
    // of sfcomp names its study too.
    let held: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| TuneError::BadSpecFile {
            path: path.clone(),
            message: e.to_string(),
        })?;
    let field = |k: &str| held[k].as_str().unwrap_or_default().to_string();
    let (held_study, held_storage) = (field("study"), field("storage"));
    // A folder moved elsewhere keeps its study.db: both default storages are the same study.
    let default = |dir: &Path| default_storage(&crate::slurm::absolute(dir));
    // The same database whatever password reaches it, and a relative SQLite
    // file (recorded so before sfcomp made it absolute) as the same file.
    let database = |url: &str| {
        hide_password(&absolute_storage(url).unwrap_or_else(|_| url.to_string()))
            .replacen(":***@", "@", 1)
    };
    let same_storage = database(&held_storage) == database(storage)
        || (held_storage == default(Path::new(&field("out"))) && storage == default(out));
    if held_study == study && same_storage {
        return Ok(());
    }
    let (held, asked) = if held_study == study {
        (
            format!("`{held_study}` on {}", hide_password(&held_storage)),
            format!("`{study}` on {}", hide_password(storage)),
        )
    } else {
        (format!("`{held_study}`"), format!("`{study}`"))
    };
    Err(TuneError::OtherStudy {
        out: out.to_path_buf(),
        held,
        asked,
    })
}

/// Reads `<out>/tune.json`.
///
/// # Errors
/// [`TuneError::NoStudy`], [`TuneError::Io`].
pub fn read_spec(out: &Path) -> Result<Spec, TuneError> {
    let path = out.join("tune.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        if matches!(
            e.kind(),
            std::io::ErrorKind::NotFound | std::io::ErrorKind::NotADirectory
        ) {
            TuneError::NoStudy(out.to_path_buf())
        } else {
            TuneError::Io(path.clone(), e)
        }
    })?;
    serde_json::from_str(&text).map_err(|e| TuneError::BadSpecFile {
        path,
        message: e.to_string(),
    })
}

/// The study of a folder copied or moved since its tune.json was written, as
/// it is where it lies now: its trial folders, its report files and, if it
/// used the default storage, its own study.db, not the original's (which a
/// report would rewrite). Nothing is written: the same folder mounted at
/// another path elsewhere (a cluster's nodes) keeps its tune.json, and the
/// next `sfcomp tune` in a copy writes that copy's.
///
/// # Errors
/// [`TuneError::NoDatabase`] for an SQLite storage whose file is missing.
pub fn found_in(mut spec: Spec, dir: &Path) -> Result<Spec, TuneError> {
    let same = |a: &Path, b: &Path| match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same(&spec.out, dir) {
        let here = crate::slurm::absolute(dir);
        if spec.storage == default_storage(&spec.out) {
            spec.storage = default_storage(&here);
        }
        spec.out = here;
    }
    // SQLite would create an empty database, and the report would say the
    // study has no trials.
    if let Some(file) = sqlite_file(&spec.storage) {
        if !Path::new(file).is_file() {
            return Err(TuneError::NoDatabase(PathBuf::from(file)));
        }
    }
    Ok(spec)
}

/// The training run folder that `out` is or lies in, if any: one that a
/// training has locked (`.sfcomp.lock`), or that holds a checkpoint or a
/// run's config.toml and metrics.jsonl.
pub fn run_folder_around(out: &Path) -> Option<PathBuf> {
    out.ancestors()
        .find(|d| {
            d.join(crate::running::train::LOCK_FILE).is_file()
                || d.join("checkpoint").is_dir()
                || (d.join("config.toml").is_file() && d.join("metrics.jsonl").is_file())
        })
        .map(Path::to_path_buf)
}

/// Holds `<out>/.tune.lock` while a command checks the folder and writes its
/// study files, so that two commands started at once on one folder go one
/// after the other: the second finds the first one's tune.json.
///
/// # Errors
/// [`TuneError::Io`].
pub fn lock_folder(out: &Path) -> Result<std::fs::File, TuneError> {
    let path = out.join(".tune.lock");
    std::fs::create_dir_all(out)
        .and_then(|()| {
            std::fs::OpenOptions::new()
                .create(true)
                .truncate(false)
                .write(true)
                .open(&path)
        })
        .and_then(|f| f.lock().map(|()| f))
        .map_err(|e| TuneError::Io(path, e))
}

/// Removes what a refused study wrote in the folder `out` it made (its
/// driver.py and empty trials/), unless a command started beside it has made
/// it a study's since (its tune.json). Called with the folder's lock held.
/// The lock file stays: a command waiting on it would otherwise hold a lock
/// on a deleted file while a third took a new one.
pub fn remove_refused_folder(out: &Path) {
    if out.join("tune.json").exists() {
        return;
    }
    let _ = std::fs::remove_file(out.join("driver.py"));
    let _ = std::fs::remove_dir(out.join("trials"));
}

/// Of `--trials`, those without their result in the report just written
/// (`trials_left` of `<out>/best.json`): running, waiting or not started.
///
/// # Errors
/// [`TuneError::Io`].
pub fn trials_left(out: &Path) -> Result<u64, TuneError> {
    let path = out.join("best.json");
    let text = std::fs::read_to_string(&path).map_err(|e| TuneError::Io(path.clone(), e))?;
    serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v["trials_left"].as_u64())
        .ok_or_else(|| {
            TuneError::Io(
                path,
                std::io::Error::other("no `trials_left` (written by another sfcomp?)"),
            )
        })
}

/// Writes `text` to `path` through a temporary file and a rename: never half a file.
///
/// # Errors
/// [`TuneError::Io`].
pub fn write_atomic(path: &Path, text: &str) -> Result<(), TuneError> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    std::fs::write(&tmp, text)
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| TuneError::Io(path.to_path_buf(), e))
}

/// The study's files in `spec.out`: driver.py, then, once the driver's check
/// passed (packages, storage, the study's identity), tune.json; returns their
/// driver, run by `python`. A refused study leaves the folder's tune.json as
/// it was.
///
/// # Errors
/// [`TuneError::Io`] and [`Driver::check`]'s.
pub fn write_study_files(spec: &Spec, python: PathBuf) -> Result<Driver, TuneError> {
    std::fs::create_dir_all(spec.out.join("trials"))
        .map_err(|e| TuneError::Io(spec.out.join("trials"), e))?;
    let json = serde_json::to_string_pretty(spec)
        .map_err(|e| TuneError::Io(spec.out.join("tune.json"), std::io::Error::other(e)))?;
    write_atomic(&spec.out.join("driver.py"), driver::DRIVER)?;
    let driver = Driver::of(&spec.out, python);
    driver.check(spec)?;
    write_atomic(&driver.spec, &format!("{json}\n"))?;
    Ok(driver)
}

/// The config of a trial before its sampled values: the preset, the agent, the
/// env, the seed and the `--set` overrides.
///
/// # Errors
/// [`ConfigError`].
pub fn base_config(spec: &Spec) -> Result<config::Config, ConfigError> {
    let mut o: Vec<(String, String)> = vec![
        ("agent".into(), spec.agent.clone()),
        ("env".into(), spec.env.clone()),
        ("seed".into(), spec.seed.to_string()),
    ];
    for s in &spec.sets {
        o.push(config::parse_override(s)?);
    }
    config::resolve(&spec.preset, &o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_folder_takes_only_the_study_it_holds() {
        let dir = std::env::temp_dir().join(format!("sfcomp-check-folder-{}", std::process::id()));
        let (old, moved) = (dir.join("old"), dir.join("moved"));
        std::fs::create_dir_all(&moved).unwrap();
        // An empty folder takes any study.
        check_folder(&moved, "a", "sqlite:///x.db").unwrap();
        let held = |storage: &str| {
            let json = serde_json::json!({"study": "a", "storage": storage, "out": old});
            std::fs::write(moved.join("tune.json"), json.to_string()).unwrap();
        };
        // Moved with its study.db: the default storages of both places are one study.
        held(&default_storage(&old));
        check_folder(&moved, "a", &default_storage(&moved)).unwrap();
        let m = check_folder(&moved, "b", &default_storage(&moved))
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("holds study `a`, not `b`") && m.contains("another --out"),
            "{m}"
        );
        assert!(
            check_folder(&moved, "a", "sqlite:////elsewhere.db").is_err(),
            "another storage"
        );
        // The same database with another password; the password in no message.
        held("postgresql://u:secret@h/db");
        check_folder(&moved, "a", "postgresql://u:other@h/db").unwrap();
        let m = check_folder(&moved, "a", "postgresql://u:secret@h/db2")
            .unwrap_err()
            .to_string();
        assert!(
            m.contains("`a` on postgresql://u:***@h/db, not `a` on") && !m.contains("secret"),
            "{m}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_copied_folder_is_its_own_study_folder() {
        let dir = std::env::temp_dir().join(format!("sfcomp-found-in-{}", std::process::id()));
        let (old, copy) = (dir.join("old"), dir.join("copy"));
        for d in [&old, &copy] {
            std::fs::create_dir_all(d).unwrap();
            std::fs::write(d.join("study.db"), "").unwrap();
        }
        let spec: Spec = serde_json::from_value(serde_json::json!({
            "study": "a", "storage": default_storage(&old), "trials": 1, "agent": "sac",
            "env": "pointmass2d", "preset": "tiny", "sets": [], "space": [], "seed": 1,
            "objective": OBJECTIVE, "pruner": "none", "startup_trials": 1, "episodes": 1,
            "heartbeat_s": 1, "grace_s": 3, "retries": 1, "threads": 1, "out": old, "sfcomp": "sfcomp",
        }))
        .unwrap();
        // In its own folder: as written.
        assert_eq!(found_in(spec.clone(), &old).unwrap(), spec);
        // A copy: its own folder and database; nothing written.
        let moved = found_in(spec.clone(), &copy).unwrap();
        assert_eq!(
            (moved.out.clone(), moved.storage.clone()),
            (copy.clone(), default_storage(&copy))
        );
        assert!(!copy.join("tune.json").exists());
        // Another storage than the folder's own stays where it is.
        let pg = Spec {
            storage: "postgresql://u@h/db".into(),
            ..spec.clone()
        };
        assert_eq!(found_in(pg, &copy).unwrap().storage, "postgresql://u@h/db");
        // A copy without its database: refused, not reported as empty.
        std::fs::remove_file(copy.join("study.db")).unwrap();
        assert!(matches!(
            found_in(spec, &copy),
            Err(TuneError::NoDatabase(p)) if p == copy.join("study.db")
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn storage_urls_are_checked_before_anything_starts() {
        for ok in [
            "sqlite:///study.db",
            "sqlite:////tmp/x/study.db",
            "postgresql://u@127.0.0.1:5432/db",
            "postgresql+psycopg2://u:pw@host/db",
        ] {
            check_storage_url(ok).unwrap();
        }
        let msg = |u: &str| check_storage_url(u).unwrap_err().to_string();
        assert!(msg("study.db").contains("not a database URL"));
        assert!(msg("postgres://u@h/db").contains("postgresql://"));
        assert!(msg("redis://h/0").contains("unknown database `redis`"));
        assert!(msg("sqlite://").contains("names its file"));
        assert!(msg("postgresql:///db").contains("names no host"));
        assert!(msg("sqlite:///:memory:").contains("in-memory"));
        assert!(msg("sqlite:///?mode=memory").contains("names its file"));
        // The password never reaches a message.
        let m = msg("postgres://me:secret@h/db");
        assert!(m.contains("me:***@h/db") && !m.contains("secret"), "{m}");
        let m = msg("postgres://me@h/db?sslmode=require&password=secret");
        assert!(m.contains("&password=***") && !m.contains("secret"), "{m}");
        let m = msg("postgres://me@h/db?sslpassword=secret&password=secret2");
        assert!(
            m.contains("?sslpassword=***&password=***") && !m.contains("secret"),
            "{m}"
        );
        assert_eq!(
            passwords("postgresql://u:a@h/db?password=b&sslpassword=c"),
            ["a", "b", "c"]
        );
        assert!(msg("sqlite:///x.db?mode=memory&cache=shared").contains("in-memory"));
        check_storage_url("sqlite:///file:study.db?uri=true").unwrap();
        assert_eq!(sqlite_file("sqlite:///file:study.db?uri=true"), None);
    }

    #[test]
    fn a_relative_sqlite_file_is_recorded_absolute() {
        let here = std::env::current_dir().unwrap();
        let abs = |u: &str| absolute_storage(u).unwrap();
        assert_eq!(
            abs("sqlite:///rel.db?timeout=5"),
            format!("sqlite:///{}?timeout=5", here.join("rel.db").display())
        );
        assert_eq!(abs("sqlite:////abs/x.db"), "sqlite:////abs/x.db");
        assert_eq!(abs("postgresql://u@h/db"), "postgresql://u@h/db");
        assert_eq!(sqlite_file("sqlite+pysqlite:///a/b.db?x=1"), Some("a/b.db"));
        assert_eq!(sqlite_file("postgresql://u@h/db"), None);
    }
}
