//! `sfcomp experiment`: the paper's experiments (Fig. 3-5) as many training runs
//! over seeds, aggregated into curves (mean and two standard deviations per
//! evaluation), CSV tables and figures.
//!
//! ```text
//! plan     the experiment file (trainer/experiments/<name>.toml: figures, panels,
//!          curves as data) -> one run per curve and seed
//! train    every run not finished yet, `--jobs` at a time (a stopped run resumes)
//! gather   per curve and evaluation: mean, sd over seeds -> curves.csv, final.csv
//! draw     <figure>.png / .svg; probes (primitives, kappa) roll the core's composer
//! ```
//!
//! One module per step: [`plan`], [`pool`] (train), [`aggregate`] (gather),
//! [`output`] and [`plot`] (draw), [`probe`].
//!
//! Runs live in a pool folder (`<out>/runs` unless `--runs`), named by what
//! they train (`dacgpi-pointmass2d-regular-train-mixture-s1`), so experiments that
//! need the same run (transfer and features both train regular-feature
//! Pointmass2D) share it, and rerunning a stopped experiment continues where it
//! stopped: finished runs are kept, interrupted ones resume from their checkpoint.

pub mod aggregate;
pub mod output;
pub mod plan;
pub mod plot;
pub mod pool;
pub mod probe;

pub use aggregate::{mean_sd, CurvePoint, FinalRow};
pub use output::{ExperimentReport, PanelScale};
pub use plan::{
    plan_experiment, CurveSpec, ExperimentSpec, FigureSpec, Measure, PanelSpec, ProbeSource,
    RunSpec,
};
pub use pool::RunRecord;

use crate::config::{Agent, ConfigError};
use crate::running::checkpoint::CheckpointError;
use crate::running::train::TrainError;
use crate::running::train::{self, Progress};
use clap::ValueEnum;
use output::{write_curves, write_file};
use pool::{resolve_job, train_all, Job, RunState};
use probe::Probe;
use serde::Serialize;
use sfcomp_core::task::EnvId;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;
use thiserror::Error;

/// Why an experiment could not run or finish.
#[derive(Debug, Error)]
pub enum ExperimentError {
    /// `--seeds` out of range.
    #[error("--seeds must be between 1 and 100, got {0}")]
    Seeds(usize),
    /// `--set` of a field that the experiment sets for each of its runs.
    #[error("--set {0}: the experiment sets each run's {0} itself (its env, agent, feature set, tasks and seed come from the experiment, --env, --agents and --seeds; its threads from --jobs); a run whose folder and report name other settings than it trained with would be wrong")]
    SetByExperiment(String),
    /// `--agents` given but empty where the experiment needs one agent.
    #[error("--agents is empty")]
    NoAgents,
    /// An env without every feature set the experiment runs.
    #[error("experiment {experiment} runs the feature sets {wanted}, but {env} has only {has}")]
    FeatureSets {
        /// The experiment.
        experiment: &'static str,
        /// Its feature sets, comma-separated.
        wanted: String,
        /// The env.
        env: EnvId,
        /// The env's feature sets among them, comma-separated.
        has: String,
    },
    /// An experiment file (`trainer/experiments/*.toml`) that does not describe an experiment.
    #[error("experiment file {experiment}.toml: {message}")]
    BadSpec {
        /// The experiment.
        experiment: &'static str,
        /// What is wrong.
        message: String,
    },
    /// `primitives` with SAC.
    #[error("experiment primitives needs a composition agent (SAC has no primitives)")]
    PrimitivesNeedComposition,
    /// `kappa` with an agent without the impact matrix.
    #[error("experiment kappa needs agent dac or dacgpi (kappa comes from the impact matrix)")]
    KappaNeedsDac,
    /// `kappa` on another env.
    #[error("experiment kappa runs on pointmass2d (simple features) only")]
    KappaEnv,
    /// The suite asked to plan itself as one part.
    #[error("the suite is planned part by part")]
    SuiteIsNoPart,
    /// A run's config does not resolve.
    #[error("run {run}: {source}")]
    RunConfig {
        /// Pool folder name.
        run: String,
        /// Why.
        source: ConfigError,
    },
    /// A run folder's `config.toml` does not load (the error names the file).
    #[error("{1}")]
    SavedConfig(PathBuf, #[source] ConfigError),
    /// A pool folder that holds a run of another config.
    #[error("{} holds a run of another config ({}); delete it or use another --out / --runs", dir.display(), diff.join("; "))]
    OtherConfig {
        /// The folder.
        dir: PathBuf,
        /// `field: here, in the folder` per differing field.
        diff: Vec<String>,
    },
    /// A folder or file that could not be created or read.
    #[error("{}: {}", .0.display(), .1)]
    Io(PathBuf, #[source] std::io::Error),
    /// An output file that could not be written (the writer's message names it).
    #[error("{}", .1)]
    Write(PathBuf, #[source] CheckpointError),
    /// The evaluation of a run's config could not be set up.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// The uniform-random baseline of a panel failed.
    #[error("random baseline of {panel}: {source}")]
    RandomBaseline {
        /// Panel id.
        panel: String,
        /// Why.
        source: TrainError,
    },
    /// A figure could not be drawn or written.
    #[error("figure {figure}: {message}")]
    Figure {
        /// Figure stem.
        figure: String,
        /// The plotting backend's message.
        message: String,
    },
    /// `--from` for an experiment without a probe.
    #[error("--from names the run folder that primitives and kappa probe; experiment {} has no probe", .0.name())]
    FromUnused(Name),
    /// A probe's run is of another env, feature set or agent.
    #[error("{} {why}", run.display())]
    ProbeRun {
        /// The run folder.
        run: PathBuf,
        /// What it is and what the probe needs.
        why: String,
    },
    /// `primitives` on an env it has no probe for.
    #[error("experiment primitives has no probe for {0}")]
    NoProbe(EnvId),
    /// A probe's model blob does not load.
    #[error("{}: {}", .0.display(), .1)]
    Blob(PathBuf, #[source] sfcomp_core::blob::BlobError),
    /// The composer refused while a probe rolled it out.
    #[error("{at}: {source}")]
    Compose {
        /// Where (trajectory label or grid point).
        at: String,
        /// Why.
        source: sfcomp_core::compose::ComposeError,
    },
    /// A probe's robot refused an action.
    #[error("{at}: {source}")]
    Robot {
        /// Trajectory label.
        at: String,
        /// Why.
        source: sfcomp_core::env::EnvError,
    },
    /// Ctrl-C: the runs in flight checkpointed.
    #[error("stopped: the runs in flight wrote checkpoints; run the same command again to continue ({finished} of {total} runs finished)")]
    Stopped {
        /// Runs finished.
        finished: usize,
        /// Runs in all.
        total: usize,
    },
    /// A path that is not valid UTF-8: experiment.json records paths as text.
    #[error("{flag} {}: not valid UTF-8 (experiment.json records the paths as text); use another path", .path.display())]
    NotUtf8 {
        /// The flag that gave it.
        flag: &'static str,
        /// The path.
        path: PathBuf,
    },
    /// An output folder that is something else.
    #[error("{flag} {}: not a folder (a file or something else is there)", .path.display())]
    NotAFolder {
        /// The flag that gave it.
        flag: &'static str,
        /// The path.
        path: PathBuf,
    },
    /// `--only-run` past the pool.
    #[error("--only-run {got}: the pool has {runs} runs (1 to {runs})")]
    OnlyRun {
        /// What was given.
        got: usize,
        /// Runs in the pool.
        runs: usize,
    },
    /// Runs that failed (after the others finished and the outputs were written).
    #[error("{} failed:{}", crate::running::progress::count(.0.len() as u64, "run", "runs"), .0.iter().map(|(r, s)| format!("\n  {r}: {s}")).collect::<String>())]
    RunsFailed(Vec<(String, String)>),
}

/// Refuses, before anything is trained or written, paths the outputs cannot
/// record (not UTF-8) and output folders that are files.
fn check_paths(plan: &Plan) -> Result<(), ExperimentError> {
    // (flag, path, whether the experiment writes into it as a folder)
    let paths = [
        ("--out", Some(&plan.out), true),
        ("--runs", Some(&plan.runs), true),
        ("--from", plan.from.as_ref(), false),
    ];
    for (flag, path, written) in paths {
        let Some(path) = path else { continue };
        if path.to_str().is_none() {
            return Err(ExperimentError::NotUtf8 {
                flag,
                path: path.clone(),
            });
        }
        if written && path.exists() && !path.is_dir() {
            return Err(ExperimentError::NotAFolder {
                flag,
                path: path.clone(),
            });
        }
    }
    Ok(())
}

/// Refuses, before anything is trained or written, a `--from` that no probe
/// of the experiment reads, or a folder that its probes cannot read.
fn check_from(plan: &Plan, parts: &[ExperimentSpec]) -> Result<(), ExperimentError> {
    let Some(from) = &plan.from else {
        return Ok(());
    };
    let probes: Vec<&Probe> = parts
        .iter()
        .flat_map(|p| &p.probes)
        .filter(|(_, source)| matches!(source, ProbeSource::Folder(_)))
        .map(|(p, _)| p)
        .collect();
    if probes.is_empty() {
        return Err(ExperimentError::FromUnused(plan.name));
    }
    probes.into_iter().try_for_each(|p| p.check(from))
}

/// `--only-run i`: trains run `i` of the pool, nothing else.
fn train_one(
    jobs: &[Job],
    i: usize,
    plan: &Plan,
) -> Result<Vec<ExperimentReport>, ExperimentError> {
    if i == 0 || i > jobs.len() {
        return Err(ExperimentError::OnlyRun {
            got: i,
            runs: jobs.len(),
        });
    }
    let records = train_all(&jobs[i - 1..i], plan);
    if records.iter().any(RunRecord::stopped) {
        return Err(ExperimentError::Stopped {
            finished: 0,
            total: 1,
        });
    }
    let failed: Vec<(String, String)> = records
        .iter()
        .filter(|r| r.failed())
        .map(|f| (f.run.clone(), f.status.clone()))
        .collect();
    if !failed.is_empty() {
        return Err(ExperimentError::RunsFailed(failed));
    }
    Ok(Vec::new())
}

/// The experiments of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Name {
    /// Train on the velocity task, evaluate on the mixture task (Pointmass2D,
    /// Pointer2D; Pointer2D also on position control).
    Transfer,
    /// Pointmass2D transfer with the regular vs the augment feature set.
    Features,
    /// Single-task performance against SAC.
    Single,
    /// End positions of sampled trajectories of primitives and composite.
    Primitives,
    /// Heat maps of the primitives' actions and of kappa (Pointmass2D-simple).
    Kappa,
    /// All of the above, sharing runs.
    Suite,
}

impl Name {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Name::Transfer => "transfer",
            Name::Features => "features",
            Name::Single => "single",
            Name::Primitives => "primitives",
            Name::Kappa => "kappa",
            Name::Suite => "suite",
        }
    }

    /// The experiments a name stands for (the suite: all five).
    pub fn parts(self) -> Vec<Name> {
        match self {
            Name::Suite => vec![
                Name::Transfer,
                Name::Features,
                Name::Single,
                Name::Primitives,
                Name::Kappa,
            ],
            n => vec![n],
        }
    }
}

/// Whether a `--set` of `key` is refused: the fields each run of an
/// experiment gets from the experiment (its identity, `RunSpec::overrides`,
/// and the pool's `threads`) would be applied after them and silently change
/// what the run's folder name and the report say it is.
pub fn set_by_experiment(key: &str) -> bool {
    crate::config::RUN_IDENTITY.contains(&key) || key == "threads"
}

/// What to run: the command line of `sfcomp experiment`, resolved.
#[derive(Clone, Debug)]
pub struct Plan {
    /// Which experiment.
    pub name: Name,
    /// Robots (`None`: the experiment's own).
    pub envs: Option<Vec<EnvId>>,
    /// Agents (`None`: the experiment's own).
    pub agents: Option<Vec<Agent>>,
    /// Seeds `1..=seeds`.
    pub seeds: usize,
    /// Preset of every run (built-in name or TOML file).
    pub preset: String,
    /// `key=value` overrides applied to every run.
    pub sets: Vec<(String, String)>,
    /// Output folder.
    pub out: PathBuf,
    /// Run pool folder.
    pub runs: PathBuf,
    /// Runs trained at the same time.
    pub jobs: usize,
    /// Draw from the runs that exist, train nothing.
    pub no_train: bool,
    /// The run the `primitives` probe reads (default: DAC-GPI seed 1 of `transfer`).
    pub from: Option<PathBuf>,
    /// Progress display.
    pub progress: Progress,
    /// Set by Ctrl-C: running runs checkpoint and stop.
    pub stop: Arc<AtomicBool>,
    /// Train only this run of the pool (1-based, in [`pool`]'s order; a Slurm
    /// array task) and write no outputs.
    pub only_run: Option<usize>,
}

impl Plan {
    /// A plan for callers of the library (tests, examples): the experiment's
    /// own robots and agents, one seed, the `quick` preset, the pool in
    /// `OUT/runs`, one run at a time, no progress display, and a stop flag of
    /// its own. (The command line's defaults differ: 5 seeds, one run per
    /// core, progress by terminal.)
    pub fn new(name: Name, out: &Path) -> Plan {
        Plan {
            name,
            envs: None,
            agents: None,
            seeds: 1,
            preset: "quick".into(),
            sets: Vec::new(),
            out: out.to_path_buf(),
            runs: out.join("runs"),
            jobs: 1,
            no_train: false,
            from: None,
            progress: Progress::Quiet,
            stop: Arc::new(AtomicBool::new(false)),
            only_run: None,
        }
    }
}

/// The experiment's parts and the runs of its pool, sorted by folder name and
/// each once (the order `--only-run` counts in).
///
/// # Errors
/// A bad plan.
pub fn pool(plan: &Plan) -> Result<(Vec<ExperimentSpec>, Vec<RunSpec>), ExperimentError> {
    if plan.seeds == 0 || plan.seeds > 100 {
        return Err(ExperimentError::Seeds(plan.seeds));
    }
    if let Some((k, _)) = plan.sets.iter().find(|(k, _)| set_by_experiment(k)) {
        return Err(ExperimentError::SetByExperiment(k.clone()));
    }
    let parts: Vec<ExperimentSpec> = plan
        .name
        .parts()
        .into_iter()
        .map(|n| {
            // The suite plans each part with its own default envs and agents.
            if plan.name == Name::Suite {
                plan_experiment(
                    n,
                    &Plan {
                        envs: None,
                        agents: None,
                        ..plan.clone()
                    },
                )
            } else {
                plan_experiment(n, plan)
            }
        })
        .collect::<Result<_, _>>()?;
    let mut specs: Vec<RunSpec> = parts.iter().flat_map(ExperimentSpec::runs).collect();
    specs.sort_by_key(RunSpec::dir_name);
    specs.dedup_by_key(|r| r.dir_name());
    Ok((parts, specs))
}

/// Runs `plan`: plans every part, trains what is missing, then writes each part's
/// outputs into `out` (the suite: `out/<part>/`).
///
/// # Errors
/// A bad plan (before anything trains), a run that failed (after the others
/// finished), or an output that could not be written. A stop (Ctrl-C) returns
/// an error saying how to continue.
pub fn run(plan: &Plan) -> Result<Vec<ExperimentReport>, ExperimentError> {
    check_paths(plan)?;
    let (parts, specs) = pool(plan)?;
    check_from(plan, &parts)?;
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = (cores / plan.jobs.max(1)).max(1);
    let jobs: Vec<Job> = specs
        .iter()
        .map(|s| resolve_job(s, plan, threads))
        .collect::<Result<_, _>>()?;
    if let Some(i) = plan.only_run {
        return train_one(&jobs, i, plan);
    }
    std::fs::create_dir_all(&plan.out).map_err(|e| ExperimentError::Io(plan.out.clone(), e))?;
    let started = Instant::now();
    let records = if plan.no_train {
        jobs.iter()
            .map(|j| RunRecord {
                run: j.spec.dir_name(),
                status: match j.state {
                    RunState::Done => "done".into(),
                    RunState::Resume(s) => format!("partial (step {s})"),
                    RunState::Fresh => "missing".into(),
                },
                wall_s: train::read_metrics(&j.dir)
                    .ok()
                    .and_then(|m| m.last().map(|m| m.wall_s))
                    .unwrap_or(0.0),
                last_eval: None,
            })
            .collect()
    } else {
        train_all(&jobs, plan)
    };
    let stopped = records.iter().any(RunRecord::stopped);
    if stopped && !plan.no_train {
        return Err(ExperimentError::Stopped {
            finished: records
                .iter()
                .filter(|r| !r.stopped() && !r.failed())
                .count(),
            total: records.len(),
        });
    }
    let failed: Vec<&RunRecord> = records.iter().filter(|r| r.failed()).collect();
    let robots = jobs.first().map(|j| j.cfg.robots);
    let mut reports = Vec::new();
    for part in &parts {
        let dir = if plan.name == Name::Suite {
            plan.out.join(part.name.name())
        } else {
            plan.out.clone()
        };
        std::fs::create_dir_all(&dir).map_err(|e| ExperimentError::Io(dir.clone(), e))?;
        let finished = |run: &str| records.iter().any(|r| r.run == run && r.finished());
        let (mut files, finals, scales) = write_curves(part, plan, &dir, robots, &finished)?;
        let mut probes = Vec::new();
        for (p, source) in &part.probes {
            let run_dir = match source {
                ProbeSource::Pool(r) => plan.runs.join(r.dir_name()),
                ProbeSource::Folder(f) => f.clone(),
            };
            if !run_dir.join("model.sfc").is_file() {
                probes.push(format!(
                    "{p:?}: skipped, {} has no model.sfc",
                    run_dir.display()
                ));
                continue;
            }
            let (f, summary) = p.draw(&run_dir, &dir)?;
            files.extend(f);
            probes.push(summary);
        }
        let names: Vec<String> = part.runs().iter().map(RunSpec::dir_name).collect();
        let part_records: Vec<RunRecord> = records
            .iter()
            .filter(|r| names.contains(&r.run))
            .cloned()
            .collect();
        let report = ExperimentReport {
            experiment: part.name,
            out: dir.clone(),
            files: files.clone(),
            finals,
            runs: part_records,
            probes,
            scales,
        };
        let json = serde_json::json!({
            "experiment": part.name.name(),
            "preset": plan.preset,
            "seeds": plan.seeds,
            "overrides": plan.sets.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>(),
            "run_pool": plan.runs.display().to_string(),
            "session_wall_s": started.elapsed().as_secs_f64(),
            "report": &report,
        });
        let path = dir.join("experiment.json");
        write_file(&path, &format!("{json:#}\n"))?;
        reports.push(report);
    }
    if !failed.is_empty() {
        return Err(ExperimentError::RunsFailed(
            failed
                .into_iter()
                .map(|f| (f.run.clone(), f.status.clone()))
                .collect(),
        ));
    }
    Ok(reports)
}
