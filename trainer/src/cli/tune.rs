//! `sfcomp tune`: the command line of [`crate::tuning`]; it checks everything
//! it can, then runs the workers (or writes them as a Slurm array) and the report.

use crate::config::Agent;
use crate::slurm::{self, Batch};
use crate::tuning::{self, Driver, SearchSpace, Spec, TuneError, DEFAULT_SPACE, OBJECTIVE};
use clap::{Args, ValueEnum};
use sfcomp_core::task::EnvId;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// The pruner fed by every trial's evaluations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum PrunerArg {
    /// Stop a trial whose evaluation is below the median of the earlier trials' at that episode.
    Median,
    /// Optuna's Hyperband over the episodes.
    Hyperband,
    /// Train every trial to the end.
    None,
}

impl PrunerArg {
    fn name(self) -> &'static str {
        match self {
            Self::Median => "median",
            Self::Hyperband => "hyperband",
            Self::None => "none",
        }
    }
}

/// Arguments of `sfcomp tune`.
#[derive(Debug, Args)]
pub struct TuneArgs {
    /// Agent to tune.
    #[arg(long, required_unless_present = "report")]
    pub agent: Option<Agent>,
    /// Robot to tune on.
    #[arg(long, required_unless_present = "report")]
    pub env: Option<EnvId>,
    /// Trials in all, over every worker and machine (the paper: 100 per agent).
    #[arg(long, default_value_t = 100)]
    pub trials: usize,
    /// Study name; workers with the same name and storage share the study [default: <agent>-<env>].
    #[arg(long)]
    pub study: Option<String>,
    /// Optuna storage URL: postgresql://USER@HOST/DB to share a study between
    /// machines [default: sqlite:///<out>/study.db].
    #[arg(long)]
    pub storage: Option<String>,
    /// Worker processes on this machine, one trial each at a time.
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Preset every trial starts from: tiny, quick, paper, or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Search space TOML file [default: the built-in one, trainer/tune/space.toml].
    #[arg(long)]
    pub space: Option<PathBuf>,
    /// Fixed override of every trial, e.g. `--set episodes=4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Seed of every trial.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pruner fed by the trials' evaluations.
    #[arg(long, value_enum, default_value = "median")]
    pub pruner: PrunerArg,
    /// Seconds between heartbeats of a running trial; a trial silent for three
    /// of them is failed and retried by another worker.
    #[arg(long, default_value_t = 30)]
    pub heartbeat: u64,
    /// Python interpreter with Optuna [default: $SFCOMP_PYTHON, else python3].
    #[arg(long)]
    pub python: Option<PathBuf>,
    /// The study's folder: trials/, trials.csv, best.toml, figures [default: tune/<study>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write a Slurm job array of K tuning workers on the same storage
    /// (<out>/slurm/tune.sbatch) instead of running workers here.
    #[arg(long, value_name = "K")]
    pub slurm: Option<usize>,
    /// With --slurm: also submit the array with sbatch.
    #[arg(long, requires = "slurm")]
    pub submit: bool,
    /// CPUs of each Slurm array task (1 to 1024).
    #[arg(long, default_value_t = 1, requires = "slurm", value_parser = clap::value_parser!(u16).range(1..=1024))]
    pub slurm_cpus: u16,
    /// Print the table of the study in DIR again (and rewrite its report files).
    #[arg(long, value_name = "DIR", conflicts_with_all = [
        "agent", "env", "slurm", "trials", "study", "storage", "workers", "preset", "space",
        "set", "seed", "pruner", "heartbeat", "out",
    ])]
    pub report: Option<PathBuf>,
}

fn range(flag: &'static str, got: usize, low: usize, high: usize) -> Result<(), TuneError> {
    if got < low || got > high {
        return Err(TuneError::Range {
            flag,
            low: low as u64,
            high: high as u64,
            got: got as u64,
        });
    }
    Ok(())
}

/// `sfcomp tune`.
///
/// # Errors
/// [`TuneError`]: bad input before anything trains, failed workers after the report.
pub fn run(args: &TuneArgs) -> Result<(), Box<dyn std::error::Error>> {
    let python = tuning::driver::python(args.python.as_deref());
    if let Some(dir) = &args.report {
        let spec = tuning::found_in(tuning::read_spec(dir)?, dir)?;
        return Ok(report(&spec, &python)?);
    }
    let spec = prepare(args)?;
    let fresh = !spec.out.exists();
    let driver = {
        let _setup = tuning::lock_folder(&spec.out)?;
        let driver = tuning::check_folder(&spec.out, &spec.study, &spec.storage)
            .and_then(|()| tuning::write_study_files(&spec, python));
        if driver.is_err() && fresh {
            tuning::remove_refused_folder(&spec.out);
        }
        driver?
    };
    if let Some(k) = args.slurm {
        return Ok(write_slurm(args, &spec, k)?);
    }
    crate::outln!(
        "study {} ({}): {} trials of {} on {} from preset {}, {} worker{}, {} per trial; folder {}",
        spec.study,
        tuning::hide_password(&spec.storage),
        spec.trials,
        spec.agent,
        spec.env,
        spec.preset,
        args.workers,
        if args.workers == 1 { "" } else { "s" },
        crate::running::progress::count(spec.episodes as u64, "episode", "episodes"),
        spec.out.display()
    );
    let (mut problems, killed) = run_workers(&driver, args.workers);
    crate::cli::signals::exit_if_signalled();
    report(&spec, &driver.python)?;
    if !killed.is_empty() {
        // A killed worker's trial is retried by a worker still running; where
        // none was left to do it, the study is not what was asked for.
        let left = tuning::trials_left(&spec.out)?;
        if left > 0 {
            let list = |f: fn(&(usize, i32)) -> String| {
                killed.iter().map(f).collect::<Vec<_>>().join(", ")
            };
            let (who, signals) = (list(|k| k.0.to_string()), list(|k| k.1.to_string()));
            let (one, trials) = (killed.len() == 1, spec.trials);
            problems.push(format!(
                "{} {who} {} killed (signal{} {signals}) and no worker of this command was left \
                 to retry {}: {left} of the {trials} trials {} no result yet; run the same command \
                 again (or let the study's workers elsewhere finish it): a dead worker's trial is \
                 retried from its checkpoint once it has missed three heartbeats",
                if one { "worker" } else { "workers" },
                if one { "was" } else { "were" },
                if one { "" } else { "s" },
                if one { "its trial" } else { "their trials" },
                if left == 1 { "has" } else { "have" },
            ));
        }
    }
    if !problems.is_empty() {
        return Err(TuneError::Workers(problems).into());
    }
    Ok(())
}

/// Everything checked and resolved into the study's description.
fn prepare(args: &TuneArgs) -> Result<Spec, TuneError> {
    let (Some(agent), Some(env)) = (args.agent, args.env) else {
        unreachable!("clap requires --agent and --env without --report")
    };
    range("--trials", args.trials, 1, 100_000)?;
    range("--workers", args.workers, 1, 256)?;
    range("--heartbeat", args.heartbeat as usize, 1, 3600)?;
    if let Some(k) = args.slurm {
        range("--slurm", k, 1, 10_000)?;
        if args.workers != 1 {
            return Err(TuneError::WorkersWithSlurm(args.workers));
        }
    }
    let study = args
        .study
        .clone()
        .unwrap_or_else(|| format!("{}-{}", agent.name(), env.name()));
    check_study_name(&study)?;
    // The trials' agent, env and seed are the study's own flags: a `--set`
    // of them would train another search than the one recorded and reported.
    let mut sets = Vec::new();
    for s in &args.set {
        let (key, value) = crate::config::parse_override(s)?;
        if ["agent", "env", "seed"].contains(&key.as_str()) {
            return Err(TuneError::FixedBySet(key));
        }
        sets.push((key, value));
    }
    let preset = if crate::config::PRESETS
        .iter()
        .any(|(n, _)| *n == args.preset)
    {
        args.preset.clone()
    } else {
        // Checked here; absolute, so that workers elsewhere find it.
        crate::config::preset_text(&args.preset)?;
        slurm::absolute(Path::new(&args.preset))
            .display()
            .to_string()
    };
    let mut spec = Spec {
        study: study.clone(),
        storage: String::new(),
        trials: args.trials,
        agent: agent.name().into(),
        env: env.name().into(),
        preset,
        sets: canonical_sets(sets),
        preset_config: String::new(),
        space: serde_json::Value::Null,
        seed: args.seed,
        objective: OBJECTIVE.into(),
        pruner: args.pruner.name().into(),
        startup_trials: (args.trials / 3).clamp(2, 10),
        episodes: 0,
        heartbeat_s: args.heartbeat,
        grace_s: 3 * args.heartbeat,
        retries: 2,
        threads: trial_threads(args),
        out: PathBuf::new(),
        sfcomp: std::env::current_exe().map_err(|e| TuneError::Io("sfcomp".into(), e))?,
    };
    let base = tuning::base_config(&spec)?;
    spec.episodes = base.episodes;
    spec.preset_config = crate::config::preset_text(&spec.preset)?;
    let (text, origin) = match &args.space {
        Some(p) => (
            crate::input::read_text(p, crate::input::TOML_BYTES)
                .map_err(|e| TuneError::SpaceFile(p.clone(), e))?,
            p.display().to_string(),
        ),
        None => (DEFAULT_SPACE.to_string(), "built-in".to_string()),
    };
    let space = SearchSpace::parse(&text, &origin, &base)?;
    // A trial's sampled value is its last `--set`: a fixed one of a searched
    // field would be silently replaced.
    if let Some(p) = space.params.iter().find(|p| {
        spec.sets
            .iter()
            .any(|s| s.split_once('=').is_some_and(|(k, _)| k == p.name))
    }) {
        return Err(TuneError::SetSearched {
            key: p.name.clone(),
            origin,
        });
    }
    spec.space = serde_json::to_value(&space).unwrap_or_default();
    let storage = match &args.storage {
        Some(url) => {
            tuning::check_storage_url(url)?;
            Some(tuning::absolute_storage(url)?)
        }
        None => None,
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("tune").join(&study));
    spec.out = slurm::absolute(&out);
    // A line break would end the Slurm file's `#SBATCH` line and the log's;
    // the study's description (JSON) and Optuna's URL are UTF-8.
    if spec.out.to_str().is_none() {
        return Err(TuneError::OutNotUtf8(
            spec.out.to_string_lossy().into_owned(),
        ));
    }
    if spec.out.to_string_lossy().chars().any(char::is_control) {
        return Err(TuneError::OutControl(crate::input::shown(
            &spec.out.to_string_lossy(),
            200,
        )));
    }
    spec.storage = match storage {
        Some(url) => url,
        None => {
            // Such a folder's database would be another file.
            if let Some(c) = tuning::url_special(&spec.out.to_string_lossy()) {
                return Err(TuneError::OutForSqlite {
                    out: spec.out.clone(),
                    c,
                });
            }
            tuning::default_storage(&spec.out)
        }
    };
    // Before anything is written there.
    if spec.out.exists() && !spec.out.is_dir() {
        return Err(TuneError::OutIsFile(out));
    }
    if let Some(file) = spec.out.ancestors().skip(1).find(|a| a.is_file()) {
        return Err(TuneError::OutBelowFile {
            out,
            file: file.to_path_buf(),
        });
    }
    if !spec.out.exists() && spec.out.symlink_metadata().is_ok() {
        return Err(TuneError::OutDanglingLink(out));
    }
    if let Some(run) = tuning::run_folder_around(&spec.out) {
        return Err(TuneError::OutInRun { out, run });
    }
    Ok(spec)
}

/// The `--set` overrides as the study records them: one `key=value` per
/// field (the last given wins, as for the training), sorted by field, so that
/// the same values in another order, or with spaces around `=`, are the
/// same study.
fn canonical_sets(sets: Vec<(String, String)>) -> Vec<String> {
    let last: std::collections::BTreeMap<String, String> = sets.into_iter().collect();
    last.into_iter().map(|(k, v)| format!("{k}={v}")).collect()
}

/// A study name that can stand in file names, Slurm's job name and a log
/// line: 1 to 100 letters, digits and `-_.+@`, not starting with `.`.
fn check_study_name(study: &str) -> Result<(), TuneError> {
    let ok = |c: char| c.is_ascii_alphanumeric() || "-_.+@".contains(c);
    if study.is_empty() || study.len() > 100 || study.starts_with('.') || !study.chars().all(ok) {
        return Err(TuneError::StudyName(crate::input::shown(study, 100)));
    }
    Ok(())
}

/// The cores of this machine (or of a Slurm task) shared by its workers,
/// unless `--set threads=N` fixes them.
fn trial_threads(args: &TuneArgs) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let workers = if args.slurm.is_some() {
        1
    } else {
        args.workers
    };
    args.set
        .iter()
        .filter_map(|s| s.split_once('='))
        .filter(|(k, _)| k.trim() == "threads")
        .filter_map(|(_, v)| v.trim().parse().ok())
        .next_back()
        .unwrap_or((cores / workers.max(1)).max(1))
}

/// Runs `k` workers to the end; a signal reaches each of them once. Returns
/// what went wrong with any of them, and the workers killed by a signal not
/// passed on from here (number, signal).
fn run_workers(driver: &Driver, k: usize) -> (Vec<String>, Vec<(usize, i32)>) {
    let stop = crate::cli::signals::listen();
    let mut problems = Vec::new();
    let mut killed = Vec::new();
    let mut workers: Vec<(usize, Child)> = Vec::new();
    for i in 1..=k {
        match driver.spawn_worker(i) {
            Ok(c) => workers.push((i, c)),
            Err(e) => problems.push(format!("worker {i}: {e}")),
        }
    }
    let mut passed_on = false;
    while !workers.is_empty() {
        if stop.load(Ordering::SeqCst) && !passed_on {
            passed_on = true;
            for (_, c) in &workers {
                terminate(c);
            }
        }
        workers.retain_mut(|(i, c)| match c.try_wait() {
            Ok(None) => true,
            Ok(Some(status)) => {
                if let Some(p) = worker_problem(*i, status) {
                    crate::errln!("{p}");
                    match killed_by(status) {
                        Some(sig) if !passed_on => killed.push((*i, sig)),
                        Some(_) => {}
                        None => problems.push(p),
                    }
                }
                false
            }
            Err(e) => {
                problems.push(format!("worker {i}: {e}"));
                false
            }
        });
        std::thread::sleep(Duration::from_millis(100));
    }
    (problems, killed)
}

/// The signal that killed a process, if one did.
fn killed_by(status: std::process::ExitStatus) -> Option<i32> {
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        status.signal()
    }
    #[cfg(not(unix))]
    {
        let _ = status;
        None
    }
}

#[cfg(unix)]
fn terminate(c: &Child) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    if let Ok(pid) = i32::try_from(c.id()) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
}

#[cfg(not(unix))]
fn terminate(_c: &Child) {}

/// What to say about a worker that ended: nothing for success (or a stop), a
/// warning for one killed by a signal (its trial is retried), a problem for
/// one that failed.
fn worker_problem(i: usize, status: std::process::ExitStatus) -> Option<String> {
    if let Some(sig) = killed_by(status) {
        return Some(format!(
            "warning: worker {i} was killed by signal {sig}; its trial fails once its heartbeat is missed, and a worker of the study retries it"
        ));
    }
    match status.code() {
        Some(0 | 130 | 143) => None,
        Some(c) => Some(format!(
            "worker {i} failed with status {c} (its lines above say why)"
        )),
        None => Some(format!("worker {i} ended without a status")),
    }
}

fn report(spec: &Spec, python: &Path) -> Result<(), TuneError> {
    let driver = Driver::of(&spec.out, python.to_path_buf());
    // The folder's driver is the one this binary has.
    tuning::write_atomic(&driver.script, tuning::driver::DRIVER)?;
    driver.report(spec)?;
    match tuning::write_best_preset(spec)? {
        Some(p) => crate::outln!(
            "best preset: {}\nfiles: trials.csv, best.json, best.toml, history.png, importances.png in {}",
            p.display(),
            spec.out.display()
        ),
        None => crate::outln!("no complete trial yet: no best.toml"),
    }
    Ok(())
}

fn write_slurm(args: &TuneArgs, spec: &Spec, k: usize) -> Result<(), TuneError> {
    if spec.storage.starts_with("sqlite") {
        crate::outln!(
            "note: an SQLite study is for one machine; workers on several nodes need --storage postgresql://..."
        );
    }
    let mut command: Vec<String> = vec![
        spec.sfcomp.display().to_string(),
        "tune".into(),
        "--agent".into(),
        spec.agent.clone(),
        "--env".into(),
        spec.env.clone(),
        "--trials".into(),
        spec.trials.to_string(),
        "--study".into(),
        spec.study.clone(),
        "--storage".into(),
        spec.storage.clone(),
        "--workers".into(),
        "1".into(),
        "--preset".into(),
        spec.preset.clone(),
        "--seed".into(),
        spec.seed.to_string(),
        "--pruner".into(),
        spec.pruner.clone(),
        "--heartbeat".into(),
        spec.heartbeat_s.to_string(),
        "--out".into(),
        spec.out.display().to_string(),
    ];
    if let Some(s) = &args.space {
        command.extend(["--space".into(), slurm::absolute(s).display().to_string()]);
    }
    if let Some(p) = &args.python {
        command.extend(["--python".into(), slurm::absolute(p).display().to_string()]);
    }
    for s in &spec.sets {
        command.extend(["--set".into(), s.clone()]);
    }
    let batch = Batch {
        name: format!("sfcomp-tune-{}", spec.study),
        array: Some(k),
        cpus: usize::from(args.slurm_cpus),
        log: spec.out.join("slurm").join("worker-%a.log"),
        cwd: slurm::absolute(Path::new(".")),
        command,
    };
    let path = spec.out.join("slurm").join("tune.sbatch");
    batch.write(&path)?;
    crate::outln!("wrote {} (an array of {k} tuning workers)", path.display());
    if args.submit {
        let job = slurm::submit(&path, None)?;
        // Commands to paste: quoted as the shell reads them.
        crate::outln!(
            "submitted: job {job}; when it ends, `sfcomp tune --report {}`",
            slurm::quote(&spec.out.display().to_string())
        );
    } else {
        crate::outln!(
            "submit it with: sbatch {}",
            slurm::quote(&path.display().to_string())
        );
    }
    Ok(())
}
