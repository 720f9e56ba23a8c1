//! `sfcomp experiment`: the paper's experiments (Fig. 3-5) as many training runs
//! over seeds, aggregated into curves (mean and two standard deviations per
//! evaluation), CSV tables and figures.
//!
//! ```text
//! plan     the experiment's figures -> panels -> curves -> one run per seed
//! train    every run not finished yet, `--jobs` at a time (a stopped run resumes)
//! gather   per curve and evaluation: mean, sd over seeds -> curves.csv, final.csv
//! draw     <figure>.png / .svg; probes (primitives, kappa) roll the core's composer
//! ```
//!
//! Runs live in a pool folder (`<out>/runs` unless `--runs`), named by what
//! they train (`dacgpi-pointmass2d-regular-train-mixture-s1`), so experiments that
//! need the same run (transfer and features both train regular-feature
//! Pointmass2D) share it, and rerunning a stopped experiment continues where it
//! stopped: finished runs are kept, interrupted ones resume from their checkpoint.

pub mod plot;
pub mod probe;

use crate::config::{self, Agent, Config, TaskName};
use crate::running::train::{self, Metrics, Outcome, Progress, TrainOptions};
use clap::ValueEnum;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use plot::{Curve, CurveFigure, CurvePanel};
use serde::Serialize;
use sfcomp_core::env::EPISODE_STEPS;
use sfcomp_core::task::{EnvId, FeatureSet};
use std::fmt::Write as _;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Why an experiment could not run or finish.
#[derive(Debug)]
pub struct ExperimentError(pub String);

impl std::fmt::Display for ExperimentError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ExperimentError {}

fn err(m: impl Into<String>) -> ExperimentError {
    ExperimentError(m.into())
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
}

/// One training run of an experiment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunSpec {
    /// Agent.
    pub agent: Agent,
    /// Robot.
    pub env: EnvId,
    /// Feature set.
    pub features: FeatureSet,
    /// Task trained on.
    pub train: TaskName,
    /// Task evaluated on.
    pub eval: TaskName,
    /// Further tasks evaluated.
    pub also: Vec<TaskName>,
    /// Seed.
    pub seed: u64,
}

impl RunSpec {
    /// Folder name in the run pool.
    pub fn dir_name(&self) -> String {
        let mut s = format!(
            "{}-{}-{}-{}-{}",
            self.agent.name(),
            self.env.name(),
            self.features.name(),
            self.train.name(),
            self.eval.name()
        );
        for t in &self.also {
            s.push('+');
            s.push_str(t.name());
        }
        let _ = write!(s, "-s{}", self.seed);
        s
    }

    fn overrides(&self) -> Vec<(String, String)> {
        let q = |s: &str| format!("\"{s}\"");
        vec![
            ("env".into(), self.env.name().into()),
            ("agent".into(), self.agent.name().into()),
            ("features".into(), self.features.name().into()),
            ("train_task".into(), q(self.train.name())),
            ("eval_task".into(), q(self.eval.name())),
            (
                "also_eval".into(),
                format!(
                    "[{}]",
                    self.also
                        .iter()
                        .map(|t| q(t.name()))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ),
            ("seed".into(), self.seed.to_string()),
        ]
    }
}

/// Which number of the metrics a curve follows.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Measure {
    /// `eval_return`: the run's evaluation task.
    Eval,
    /// `eval_also[task]`.
    Also(TaskName),
}

/// One curve: a label and the runs (one per seed) it averages.
#[derive(Clone, Debug)]
pub struct CurveSpec {
    /// Legend label.
    pub label: String,
    /// The runs.
    pub runs: Vec<RunSpec>,
    /// What is plotted.
    pub measure: Measure,
}

/// One chart.
#[derive(Clone, Debug)]
pub struct PanelSpec {
    /// Short id (CSV column `panel`).
    pub id: String,
    /// Caption.
    pub title: String,
    /// Its curves.
    pub curves: Vec<CurveSpec>,
}

/// One figure of curve panels.
#[derive(Clone, Debug)]
pub struct FigureSpec {
    /// File stem (`transfer` -> transfer.png, transfer.svg).
    pub stem: String,
    /// Title.
    pub title: String,
    /// Panels.
    pub panels: Vec<PanelSpec>,
}

/// An experiment planned: its figures and the probes it draws.
#[derive(Clone, Debug)]
pub struct ExperimentSpec {
    /// Which.
    pub name: Name,
    /// Learning-curve figures.
    pub figures: Vec<FigureSpec>,
    /// Probe runs (the primitives / kappa probe reads them), with the probe.
    pub probes: Vec<(probe::Probe, ProbeSource)>,
}

/// The run a probe reads.
#[derive(Clone, Debug)]
pub enum ProbeSource {
    /// A run of the pool (trained if missing).
    Pool(RunSpec),
    /// A run folder given by the user.
    Folder(PathBuf),
}

impl ExperimentSpec {
    /// Every run it needs, without repeats.
    pub fn runs(&self) -> Vec<RunSpec> {
        let mut v: Vec<RunSpec> = self
            .figures
            .iter()
            .flat_map(|f| &f.panels)
            .flat_map(|p| &p.curves)
            .flat_map(|c| c.runs.iter().cloned())
            .chain(self.probes.iter().filter_map(|(_, s)| match s {
                ProbeSource::Pool(r) => Some(r.clone()),
                ProbeSource::Folder(_) => None,
            }))
            .collect();
        v.sort_by_key(RunSpec::dir_name);
        v.dedup_by_key(|r| r.dir_name());
        v
    }
}

const COMPOSITION: [Agent; 4] = [Agent::Sfgpi, Agent::Msf, Agent::Dac, Agent::Dacgpi];
const WITH_SAC: [Agent; 5] = [
    Agent::Sfgpi,
    Agent::Msf,
    Agent::Dac,
    Agent::Dacgpi,
    Agent::Sac,
];

fn pretty(env: EnvId) -> &'static str {
    match env {
        EnvId::Pointmass2d => "Pointmass2D",
        EnvId::Pointer2d => "Pointer2D",
        EnvId::Pointmass3d => "Pointmass3D",
    }
}

/// A curve over seeds `1..=n` of the run `base` (whose own seed is ignored).
fn curve(label: &str, base: &RunSpec, n: usize, measure: Measure) -> CurveSpec {
    CurveSpec {
        label: label.into(),
        runs: (1..=n as u64)
            .map(|seed| RunSpec {
                seed,
                ..base.clone()
            })
            .collect(),
        measure,
    }
}

/// The figures, curves and runs of one experiment (not the suite).
///
/// # Errors
/// An env or agent the experiment does not support.
pub fn plan_experiment(name: Name, plan: &Plan) -> Result<ExperimentSpec, ExperimentError> {
    let envs = |default: &[EnvId]| plan.envs.clone().unwrap_or_else(|| default.to_vec());
    let agents = |default: &[Agent]| plan.agents.clone().unwrap_or_else(|| default.to_vec());
    let n = plan.seeds;
    let run = |agent, env, features, train, eval, also: Vec<TaskName>| RunSpec {
        agent,
        env,
        features,
        train,
        eval,
        also,
        seed: 1,
    };
    let mut figures = Vec::new();
    let mut probes = Vec::new();
    match name {
        Name::Transfer => {
            let mut panels = Vec::new();
            for env in envs(&[EnvId::Pointmass2d, EnvId::Pointer2d]) {
                // Pointer2D is also scored on position control, w = (1, 0, 0, 0, 10).
                let also = if env == EnvId::Pointer2d {
                    vec![TaskName::EvalNav]
                } else {
                    Vec::new()
                };
                let curves = |measure: Measure| -> Vec<CurveSpec> {
                    agents(&WITH_SAC)
                        .into_iter()
                        .map(|a| {
                            let base = run(
                                a,
                                env,
                                FeatureSet::Regular,
                                TaskName::Train,
                                TaskName::Mixture,
                                also.clone(),
                            );
                            curve(a.name(), &base, n, measure.clone())
                        })
                        .collect()
                };
                panels.push(PanelSpec {
                    id: format!("{}-mixture", env.name()),
                    title: format!("{}: velocity task -> mixture task", pretty(env)),
                    curves: curves(Measure::Eval),
                });
                if env == EnvId::Pointer2d {
                    panels.push(PanelSpec {
                        id: format!("{}-position", env.name()),
                        title: format!("{}: velocity task -> position w=(1,0,0,0,10)", pretty(env)),
                        curves: curves(Measure::Also(TaskName::EvalNav)),
                    });
                }
            }
            figures.push(FigureSpec {
                stem: "transfer".into(),
                title: "Transfer: trained on the velocity task, evaluated on unseen tasks".into(),
                panels,
            });
        }
        Name::Features => {
            for env in envs(&[EnvId::Pointmass2d]) {
                let sets: Vec<FeatureSet> = [FeatureSet::Regular, FeatureSet::Augment]
                    .into_iter()
                    .filter(|f| sfcomp_core::task::feature_dim(env, *f).is_some())
                    .collect();
                if sets.len() < 2 {
                    return Err(err(format!(
                        "experiment features compares the regular and augment feature sets, \
                         but {env} has only {}",
                        sets.iter().map(|f| f.name()).collect::<Vec<_>>().join(", ")
                    )));
                }
                let panels = agents(&COMPOSITION)
                    .into_iter()
                    .map(|a| PanelSpec {
                        id: format!("{}-{}", env.name(), a.name()),
                        title: format!("{}: {a}, velocity -> mixture", pretty(env)),
                        curves: sets
                            .iter()
                            .map(|f| {
                                let base =
                                    run(a, env, *f, TaskName::Train, TaskName::Mixture, Vec::new());
                                curve(f.name(), &base, n, Measure::Eval)
                            })
                            .collect(),
                    })
                    .collect();
                figures.push(FigureSpec {
                    stem: format!("features-{}", env.name()),
                    title: format!(
                        "Feature sets on {}: regular vs augment (transfer to the mixture task)",
                        pretty(env)
                    ),
                    panels,
                });
            }
        }
        Name::Single => {
            let panels = envs(&[EnvId::Pointmass2d, EnvId::Pointer2d])
                .into_iter()
                .map(|env| PanelSpec {
                    id: format!("{}-single", env.name()),
                    title: format!(
                        "{}: single task w = {}",
                        pretty(env),
                        if env == EnvId::Pointer2d {
                            "(1,0,0,0,1)"
                        } else {
                            "p 1, success 1"
                        }
                    ),
                    curves: agents(&WITH_SAC)
                        .into_iter()
                        .map(|a| {
                            let base = run(
                                a,
                                env,
                                FeatureSet::Regular,
                                TaskName::Single,
                                TaskName::Single,
                                Vec::new(),
                            );
                            curve(a.name(), &base, n, Measure::Eval)
                        })
                        .collect(),
                })
                .collect();
            figures.push(FigureSpec {
                stem: "single".into(),
                title: "Single task: composition agents against SAC".into(),
                panels,
            });
        }
        Name::Primitives => {
            let agent = agents(&[Agent::Dacgpi]);
            let agent = *agent.first().ok_or_else(|| err("--agents is empty"))?;
            if agent == Agent::Sac {
                return Err(err(
                    "experiment primitives needs a composition agent (SAC has no primitives)",
                ));
            }
            for env in envs(&[EnvId::Pointmass2d, EnvId::Pointer2d]) {
                let source = match &plan.from {
                    Some(f) => ProbeSource::Folder(f.clone()),
                    None => ProbeSource::Pool(run(
                        agent,
                        env,
                        FeatureSet::Regular,
                        TaskName::Train,
                        TaskName::Mixture,
                        if env == EnvId::Pointer2d {
                            vec![TaskName::EvalNav]
                        } else {
                            Vec::new()
                        },
                    )),
                };
                probes.push((probe::Probe::Primitives(env), source));
            }
        }
        Name::Kappa => {
            let agent = agents(&[Agent::Dac]);
            let agent = *agent.first().ok_or_else(|| err("--agents is empty"))?;
            if !matches!(agent, Agent::Dac | Agent::Dacgpi) {
                return Err(err(
                    "experiment kappa needs agent dac or dacgpi (kappa comes from the impact matrix)",
                ));
            }
            if plan
                .envs
                .as_ref()
                .is_some_and(|e| e != &[EnvId::Pointmass2d])
            {
                return Err(err(
                    "experiment kappa runs on pointmass2d (simple features) only",
                ));
            }
            let source = match &plan.from {
                Some(f) => ProbeSource::Folder(f.clone()),
                // The simple set has only the position group: the velocity task would be w = 0,
                // so the run trains and evaluates on navigation (w = (1, 1)).
                None => ProbeSource::Pool(run(
                    agent,
                    EnvId::Pointmass2d,
                    FeatureSet::Simple,
                    TaskName::EvalNav,
                    TaskName::EvalNav,
                    Vec::new(),
                )),
            };
            probes.push((probe::Probe::Kappa, source));
        }
        Name::Suite => return Err(err("the suite is planned part by part")),
    }
    Ok(ExperimentSpec {
        name,
        figures,
        probes,
    })
}

/// How a pool run stands before training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RunState {
    Fresh,
    Resume(u64),
    Done,
}

/// A run with its resolved config and folder.
#[derive(Clone, Debug)]
struct Job {
    spec: RunSpec,
    cfg: Config,
    dir: PathBuf,
    state: RunState,
}

fn config_diff(a: &Config, b: &Config) -> Vec<String> {
    let (Ok(ta), Ok(tb)) = (toml::Table::try_from(a), toml::Table::try_from(b)) else {
        return vec!["config".into()];
    };
    let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
    keys.sort();
    keys.dedup();
    keys.into_iter()
        .filter(|k| ta.get(*k) != tb.get(*k))
        .map(|k| {
            format!(
                "{k}: {} here, {} in the folder",
                tb.get(k).map_or("-".into(), ToString::to_string),
                ta.get(k).map_or("-".into(), ToString::to_string)
            )
        })
        .collect()
}

fn last_step(dir: &Path) -> u64 {
    train::read_metrics(dir)
        .ok()
        .and_then(|m| m.last().map(|m| m.step))
        .unwrap_or(0)
}

fn resolve_job(spec: &RunSpec, plan: &Plan, threads: usize) -> Result<Job, ExperimentError> {
    let mut o = spec.overrides();
    o.extend(plan.sets.iter().cloned());
    o.push(("threads".into(), threads.to_string()));
    let cfg = config::resolve(&plan.preset, &o)
        .map_err(|e| err(format!("run {}: {e}", spec.dir_name())))?;
    let dir = plan.runs.join(spec.dir_name());
    let saved_path = dir.join("config.toml");
    let state = if saved_path.is_file() {
        let mut saved =
            config::load(&saved_path).map_err(|e| err(format!("{}: {e}", saved_path.display())))?;
        saved.threads = cfg.threads;
        if saved != cfg {
            return Err(err(format!(
                "{} holds a run of another config ({}); delete it or use another --out / --runs",
                dir.display(),
                config_diff(&saved, &cfg).join("; ")
            )));
        }
        if dir.join("model.sfc").is_file() {
            RunState::Done
        } else if crate::running::checkpoint::exists(&dir) {
            RunState::Resume(last_step(&dir))
        } else {
            RunState::Fresh
        }
    } else {
        RunState::Fresh
    };
    Ok(Job {
        spec: spec.clone(),
        cfg,
        dir,
        state,
    })
}

/// Relative cost of a run (for ordering: longest first keeps the jobs busy to the end).
fn cost(job: &Job) -> f64 {
    let per_update = match job.cfg.agent {
        Agent::Sac => 0.3,
        Agent::Dac | Agent::Dacgpi => 1.4,
        _ => 1.0,
    };
    let n = job.cfg.batch_size as f64 * per_update + job.cfg.robots as f64 * 2.0;
    n * job.cfg.total_steps() as f64
}

/// One run's result.
#[derive(Clone, Debug, Serialize)]
pub struct RunRecord {
    /// Pool folder name.
    pub run: String,
    /// `done` (before this session), `trained`, `resumed`, `stopped` or `failed: ...`.
    pub status: String,
    /// Seconds of training (all sessions).
    pub wall_s: f64,
    /// Last evaluation return.
    pub last_eval: Option<f32>,
}

impl RunRecord {
    /// Stopped on request, or never started because of the stop.
    fn stopped(&self) -> bool {
        self.status.starts_with("stopped") || self.status.starts_with("not started")
    }

    /// Ended with an error.
    fn failed(&self) -> bool {
        self.status.starts_with("failed")
    }
}

struct Display {
    bar: Option<ProgressBar>,
    lines: bool,
}

impl Display {
    fn new(p: Progress, total: u64) -> Self {
        let terminal = std::io::stderr().is_terminal();
        let bar = (p == Progress::Auto && terminal).then(|| {
            let style = ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {percent:>3}% | {msg} | eta {eta}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr_with_hz(2))
                .with_style(style)
        });
        Self {
            bar,
            lines: p == Progress::Lines || (p == Progress::Auto && !terminal),
        }
    }
    fn line(&self, s: &str) {
        if let Some(b) = &self.bar {
            b.println(s);
        } else if self.lines {
            eprintln!("{s}");
        }
    }
}

/// Trains every job not done, `jobs` at a time; returns one record per job.
fn train_all(jobs: &[Job], plan: &Plan) -> Vec<RunRecord> {
    let total: u64 = jobs.iter().map(|j| j.cfg.total_steps()).sum();
    let already: u64 = jobs
        .iter()
        .map(|j| match j.state {
            RunState::Done => j.cfg.total_steps(),
            RunState::Resume(s) => s,
            RunState::Fresh => 0,
        })
        .sum();
    let counter = Arc::new(AtomicU64::new(already));
    let mut todo: Vec<usize> = (0..jobs.len())
        .filter(|&i| jobs[i].state != RunState::Done)
        .collect();
    todo.sort_by(|&a, &b| cost(&jobs[b]).total_cmp(&cost(&jobs[a])));
    let records: Mutex<Vec<Option<RunRecord>>> = Mutex::new(vec![None; jobs.len()]);
    for (i, j) in jobs.iter().enumerate() {
        if j.state == RunState::Done {
            let m = train::read_metrics(&j.dir).unwrap_or_default();
            records
                .lock()
                .map(|mut r| {
                    r[i] = Some(RunRecord {
                        run: j.spec.dir_name(),
                        status: "done".into(),
                        wall_s: m.last().map_or(0.0, |m| m.wall_s),
                        last_eval: m.last().map(|m| m.eval_return),
                    });
                })
                .ok();
        }
    }
    let display = Display::new(plan.progress, total);
    display.line(&format!(
        "{} runs: {} already done, {} to train, {} at a time; run pool {}",
        jobs.len(),
        jobs.len() - todo.len(),
        todo.len(),
        plan.jobs,
        plan.runs.display()
    ));
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let running: Mutex<Vec<String>> = Mutex::new(Vec::new());
    let last: Mutex<String> = Mutex::new("-".into());
    let started = Instant::now();
    std::thread::scope(|sc| {
        let handles: Vec<_> = (0..plan.jobs.max(1))
            .map(|_| {
                sc.spawn(|| loop {
                    if plan.stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&i) = todo.get(k) else { break };
                    let job = &jobs[i];
                    let name = job.spec.dir_name();
                    if let Ok(mut r) = running.lock() {
                        r.push(name.clone());
                    }
                    let opts = TrainOptions {
                        progress: Progress::Quiet,
                        stop: plan.stop.clone(),
                        stop_after: None,
                        steps_done: Some(counter.clone()),
                    };
                    let resume = matches!(job.state, RunState::Resume(_));
                    let res = train::train(&job.cfg, &job.dir, resume, &opts);
                    if res.as_ref().is_ok_and(|s| s.outcome == Outcome::Finished) {
                        // A finished run is never resumed: its replay buffer (70 MB at
                        // `quick`) is only disk space now.
                        let _ = std::fs::remove_file(job.dir.join("checkpoint/buffer.safetensors"));
                    }
                    let rec = match res {
                        Ok(s) => RunRecord {
                            run: name.clone(),
                            status: match (s.outcome, resume) {
                                (Outcome::Stopped, _) => "stopped".into(),
                                (Outcome::Finished, true) => "resumed".into(),
                                (Outcome::Finished, false) => "trained".into(),
                            },
                            wall_s: s.state.wall_secs,
                            last_eval: s.last_eval.map(|e| e.mean_return),
                        },
                        Err(e) => RunRecord {
                            run: name.clone(),
                            status: format!("failed: {e}"),
                            wall_s: 0.0,
                            last_eval: None,
                        },
                    };
                    let msg = format!(
                        "{} {name}: eval {} after {:.0} s",
                        rec.status,
                        rec.last_eval.map_or("-".into(), |e| format!("{e:.1}")),
                        rec.wall_s
                    );
                    display.line(&msg);
                    if let Ok(mut l) = last.lock() {
                        *l = msg;
                    }
                    if let Ok(mut r) = running.lock() {
                        r.retain(|x| x != &name);
                    }
                    if let Ok(mut r) = records.lock() {
                        r[i] = Some(rec);
                    }
                    finished.fetch_add(1, Ordering::SeqCst);
                })
            })
            .collect();
        let mut last_line = Instant::now();
        while !handles.iter().all(|h| h.is_finished()) {
            std::thread::sleep(Duration::from_millis(250));
            let done = counter.load(Ordering::Relaxed);
            let status = format!(
                "runs {}/{} | running {}",
                finished.load(Ordering::Relaxed) + jobs.len() - todo.len(),
                jobs.len(),
                running.lock().map(|r| r.join(", ")).unwrap_or_default()
            );
            if let Some(b) = &display.bar {
                b.set_position(done);
                b.set_message(status);
            } else if display.lines && last_line.elapsed() > Duration::from_secs(60) {
                let secs = started.elapsed().as_secs_f64();
                let rate = (done - already) as f64 / secs.max(1e-9);
                let eta = if rate > 0.0 {
                    format!("{:.0} min", (total - done) as f64 / rate / 60.0)
                } else {
                    "-".into()
                };
                eprintln!(
                    "[{:.0} min] {:.1}% of all steps | {status} | eta {eta}",
                    secs / 60.0,
                    100.0 * done as f64 / total.max(1) as f64
                );
                last_line = Instant::now();
            }
        }
        if let Some(b) = &display.bar {
            b.finish_and_clear();
        }
    });
    let records = records.into_inner().unwrap_or_default();
    jobs.iter()
        .zip(records)
        .map(|(j, r)| {
            r.unwrap_or_else(|| RunRecord {
                run: j.spec.dir_name(),
                status: "not started (stopped)".into(),
                wall_s: 0.0,
                last_eval: None,
            })
        })
        .collect()
}

/// Sample mean and standard deviation (n - 1; 0 for one value).
pub fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let m = x.iter().sum::<f64>() / n as f64;
    if n == 1 {
        return (m, 0.0);
    }
    let v = x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1) as f64;
    (m, v.sqrt())
}

/// One evaluation of a curve, aggregated over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct CurvePoint {
    /// Training episodes done.
    pub episode: f64,
    /// Robot-steps done.
    pub robot_steps: u64,
    /// Seeds that reached this evaluation.
    pub seeds: usize,
    /// Mean return.
    pub mean: f64,
    /// Standard deviation over seeds.
    pub sd: f64,
    /// Mean training seconds at this evaluation.
    pub wall_s: f64,
}

fn measure_of(m: &Metrics, measure: &Measure) -> Option<f64> {
    match measure {
        Measure::Eval => Some(f64::from(m.eval_return)),
        Measure::Also(t) => m.eval_also.get(t.name()).map(|v| f64::from(*v)),
    }
}

/// Aggregates a curve's runs: evaluation `k` of every seed that has it.
fn aggregate(curve: &CurveSpec, runs: &Path) -> (Vec<CurvePoint>, Vec<Vec<Metrics>>) {
    let metrics: Vec<Vec<Metrics>> = curve
        .runs
        .iter()
        .filter_map(|r| train::read_metrics(&runs.join(r.dir_name())).ok())
        .filter(|m| !m.is_empty())
        .collect();
    let len = metrics.iter().map(Vec::len).max().unwrap_or(0);
    let points = (0..len)
        .filter_map(|k| {
            let at: Vec<&Metrics> = metrics.iter().filter_map(|m| m.get(k)).collect();
            let vals: Vec<f64> = at
                .iter()
                .filter_map(|m| measure_of(m, &curve.measure))
                .collect();
            if vals.is_empty() {
                return None;
            }
            let (mean, sd) = mean_sd(&vals);
            let first = at.first()?;
            Some(CurvePoint {
                episode: first.episode,
                robot_steps: first.robot_steps,
                seeds: vals.len(),
                mean,
                sd,
                wall_s: at.iter().map(|m| m.wall_s).sum::<f64>() / at.len() as f64,
            })
        })
        .collect();
    (points, metrics)
}

/// Final and best returns of a curve over its seeds.
#[derive(Clone, Debug, Serialize)]
pub struct FinalRow {
    /// Figure stem.
    pub figure: String,
    /// Panel id.
    pub panel: String,
    /// Curve label.
    pub curve: String,
    /// Seeds with a finished run.
    pub seeds: usize,
    /// Mean over seeds of the first evaluation (untrained networks).
    pub first_mean: f64,
    /// Mean over seeds of the last evaluation.
    pub final_mean: f64,
    /// Two standard deviations of the last evaluation over seeds.
    pub final_two_sd: f64,
    /// Mean over seeds of each seed's best evaluation.
    pub best_mean: f64,
    /// Two standard deviations of the best evaluations.
    pub best_two_sd: f64,
    /// Mean training seconds of a run.
    pub wall_s: f64,
}

/// What an experiment wrote.
#[derive(Clone, Debug, Serialize)]
pub struct ExperimentReport {
    /// Which.
    pub experiment: Name,
    /// Its folder.
    pub out: PathBuf,
    /// Files written.
    pub files: Vec<PathBuf>,
    /// Final returns per curve.
    pub finals: Vec<FinalRow>,
    /// The runs and how they went.
    pub runs: Vec<RunRecord>,
    /// Probe summaries.
    pub probes: Vec<String>,
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn write_file(path: &Path, text: &str) -> Result<(), ExperimentError> {
    crate::running::checkpoint::write_atomic(path, text.as_bytes())
        .map_err(|e| err(format!("{}: {e}", path.display())))
}

/// The x axis of every curve: training episodes.
fn x_label(cfg_robots: Option<usize>) -> String {
    match cfg_robots {
        Some(n) => format!("training episodes ({EPISODE_STEPS} steps of {n} robots)"),
        None => format!("training episodes ({EPISODE_STEPS} steps)"),
    }
}

/// The return of uniform random actions on a panel's evaluation (the same
/// robots as its runs' evaluations), from the config of its first trained run.
fn random_return(p: &PanelSpec, runs: &Path) -> Result<Option<f32>, ExperimentError> {
    // Any trained run of the panel: they share the evaluation robots and task.
    let Some((c, dir)) = p
        .curves
        .iter()
        .flat_map(|c| c.runs.iter().map(move |r| (c, runs.join(r.dir_name()))))
        .find(|(_, d)| d.join("config.toml").is_file())
    else {
        return Ok(None);
    };
    let path = dir.join("config.toml");
    let mut cfg = config::load(&path).map_err(|e| err(format!("{}: {e}", path.display())))?;
    if let Measure::Also(t) = c.measure {
        cfg.eval_task = t;
    }
    let setup = train::eval_setup(&cfg).map_err(|e| err(e.to_string()))?;
    let r = train::evaluate_blob(
        &cfg,
        &setup,
        Vec::new(),
        crate::running::rollout::Policy::Random,
    )
    .map_err(|e| err(format!("random baseline of {}: {e}", p.id)))?;
    Ok(Some(r.mean_return))
}

/// Aggregates and draws the curve figures of `exp` into `dir`.
fn write_curves(
    exp: &ExperimentSpec,
    plan: &Plan,
    dir: &Path,
    robots: Option<usize>,
) -> Result<(Vec<PathBuf>, Vec<FinalRow>), ExperimentError> {
    let mut files = Vec::new();
    let mut finals = Vec::new();
    let mut csv = String::from(
        "experiment,figure,panel,curve,measure,episode,robot_steps,seeds,mean,sd,two_sd,lower,upper,wall_s\n",
    );
    for fig in &exp.figures {
        let mut panels = Vec::new();
        for p in &fig.panels {
            let mut curves = Vec::new();
            for c in &p.curves {
                let (points, metrics) = aggregate(c, &plan.runs);
                let measure = match &c.measure {
                    Measure::Eval => "eval_return".to_string(),
                    Measure::Also(t) => format!("eval_also.{}", t.name()),
                };
                for q in &points {
                    let _ = writeln!(
                        csv,
                        "{},{},{},{},{},{},{},{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.1}",
                        exp.name.name(),
                        fig.stem,
                        p.id,
                        csv_field(&c.label),
                        measure,
                        q.episode,
                        q.robot_steps,
                        q.seeds,
                        q.mean,
                        q.sd,
                        2.0 * q.sd,
                        q.mean - 2.0 * q.sd,
                        q.mean + 2.0 * q.sd,
                        q.wall_s
                    );
                }
                let per_seed = |pick: &dyn Fn(&[Metrics]) -> Option<f64>| -> Vec<f64> {
                    metrics.iter().filter_map(|m| pick(m)).collect()
                };
                let last = per_seed(&|m| m.last().and_then(|x| measure_of(x, &c.measure)));
                let first = per_seed(&|m| m.first().and_then(|x| measure_of(x, &c.measure)));
                let best = per_seed(&|m| {
                    m.iter()
                        .filter_map(|x| measure_of(x, &c.measure))
                        .max_by(f64::total_cmp)
                });
                let wall = per_seed(&|m| m.last().map(|x| x.wall_s));
                let (fm, fsd) = mean_sd(&last);
                let (bm, bsd) = mean_sd(&best);
                if !last.is_empty() {
                    finals.push(FinalRow {
                        figure: fig.stem.clone(),
                        panel: p.id.clone(),
                        curve: c.label.clone(),
                        seeds: last.len(),
                        first_mean: mean_sd(&first).0,
                        final_mean: fm,
                        final_two_sd: 2.0 * fsd,
                        best_mean: bm,
                        best_two_sd: 2.0 * bsd,
                        wall_s: mean_sd(&wall).0,
                    });
                }
                if !points.is_empty() {
                    curves.push(Curve {
                        label: c.label.clone(),
                        seeds: points.iter().map(|q| q.seeds).max().unwrap_or(0),
                        x: points.iter().map(|q| q.episode).collect(),
                        mean: points.iter().map(|q| q.mean).collect(),
                        lower: points.iter().map(|q| q.mean - 2.0 * q.sd).collect(),
                        upper: points.iter().map(|q| q.mean + 2.0 * q.sd).collect(),
                    });
                }
            }
            let random = random_return(p, &plan.runs)?;
            if let Some(r) = random {
                let _ = writeln!(
                    csv,
                    "{},{},{},random,{},0,0,1,{r:.3},0,0,{r:.3},{r:.3},0",
                    exp.name.name(),
                    fig.stem,
                    p.id,
                    match p.curves.first().map(|c| &c.measure) {
                        Some(Measure::Also(t)) => format!("eval_also.{}", t.name()),
                        _ => "eval_return".to_string(),
                    }
                );
                finals.push(FinalRow {
                    figure: fig.stem.clone(),
                    panel: p.id.clone(),
                    curve: "random".into(),
                    seeds: 1,
                    first_mean: f64::from(r),
                    final_mean: f64::from(r),
                    final_two_sd: 0.0,
                    best_mean: f64::from(r),
                    best_two_sd: 0.0,
                    wall_s: 0.0,
                });
            }
            panels.push(CurvePanel {
                title: p.title.clone(),
                x_label: x_label(robots),
                y_label: "eval return (mean over robots, one episode)".into(),
                curves,
                reference: random.map(|r| ("uniform random actions".to_string(), f64::from(r))),
            });
        }
        let figure = CurveFigure {
            title: format!("{} (mean and +-2 sd over seeds)", fig.title),
            columns: if panels.len() == 4 { 2 } else { 3 },
            panels,
        };
        let paths = plot::save(&figure, &dir.join(&fig.stem))
            .map_err(|e| err(format!("figure {}: {e}", fig.stem)))?;
        files.extend(paths);
    }
    if !exp.figures.is_empty() {
        let path = dir.join("curves.csv");
        write_file(&path, &csv)?;
        files.push(path);
        let mut t = String::from(
            "experiment,figure,panel,curve,seeds,first_mean,final_mean,final_two_sd,best_mean,best_two_sd,wall_s\n",
        );
        for r in &finals {
            let _ = writeln!(
                t,
                "{},{},{},{},{},{:.1},{:.1},{:.1},{:.1},{:.1},{:.1}",
                exp.name.name(),
                r.figure,
                r.panel,
                csv_field(&r.curve),
                r.seeds,
                r.first_mean,
                r.final_mean,
                r.final_two_sd,
                r.best_mean,
                r.best_two_sd,
                r.wall_s
            );
        }
        let path = dir.join("final.csv");
        write_file(&path, &t)?;
        files.push(path);
    }
    Ok((files, finals))
}

/// Runs `plan`: plans every part, trains what is missing, then writes each part's
/// outputs into `out` (the suite: `out/<part>/`).
///
/// # Errors
/// A bad plan (before anything trains), a run that failed (after the others
/// finished), or an output that could not be written. A stop (Ctrl-C) returns
/// an error saying how to continue.
pub fn run(plan: &Plan) -> Result<Vec<ExperimentReport>, ExperimentError> {
    if plan.seeds == 0 || plan.seeds > 100 {
        return Err(err(format!(
            "--seeds must be between 1 and 100, got {}",
            plan.seeds
        )));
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
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = (cores / plan.jobs.max(1)).max(1);
    let jobs: Vec<Job> = specs
        .iter()
        .map(|s| resolve_job(s, plan, threads))
        .collect::<Result<_, _>>()?;
    std::fs::create_dir_all(&plan.out).map_err(|e| err(format!("{}: {e}", plan.out.display())))?;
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
        return Err(err(format!(
            "stopped: the runs in flight wrote checkpoints; run the same command again to continue ({} of {} runs finished)",
            records.iter().filter(|r| !r.stopped() && !r.failed()).count(),
            records.len()
        )));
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
        std::fs::create_dir_all(&dir).map_err(|e| err(format!("{}: {e}", dir.display())))?;
        let (mut files, finals) = write_curves(part, plan, &dir, robots)?;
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
        let mut m = format!("{} run(s) failed:", failed.len());
        for f in failed {
            let _ = write!(m, "\n  {}: {}", f.run, f.status);
        }
        return Err(err(m));
    }
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_sd() {
        let (m, s) = mean_sd(&[1.0, 2.0, 3.0, 4.0]);
        assert!((m - 2.5).abs() < 1e-12);
        assert!((s - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(mean_sd(&[7.0]), (7.0, 0.0));
        assert!(mean_sd(&[]).0.is_nan());
    }

    #[test]
    fn run_names_say_what_was_trained() {
        let r = RunSpec {
            agent: Agent::Dacgpi,
            env: EnvId::Pointer2d,
            features: FeatureSet::Regular,
            train: TaskName::Train,
            eval: TaskName::Mixture,
            also: vec![TaskName::EvalNav],
            seed: 3,
        };
        assert_eq!(
            r.dir_name(),
            "dacgpi-pointer2d-regular-train-mixture+eval-nav-s3"
        );
    }

    #[test]
    fn the_suite_shares_runs_between_experiments() {
        let plan = Plan {
            name: Name::Suite,
            envs: None,
            agents: None,
            seeds: 5,
            preset: "quick".into(),
            sets: Vec::new(),
            out: PathBuf::from("unused"),
            runs: PathBuf::from("unused"),
            jobs: 1,
            no_train: true,
            from: None,
            progress: Progress::Quiet,
            stop: Arc::new(AtomicBool::new(false)),
        };
        let mut all: Vec<String> = Vec::new();
        let mut per_part = 0;
        for n in Name::Suite.parts() {
            let runs = plan_experiment(n, &plan).unwrap().runs();
            per_part += runs.len();
            all.extend(runs.iter().map(RunSpec::dir_name));
        }
        all.sort();
        all.dedup();
        // transfer 2 x 5 x 5, features 4 x 2 x 5, single 2 x 5 x 5, primitives 2, kappa 1;
        // features' regular runs and the primitives' runs are transfer runs.
        assert_eq!(per_part, 50 + 40 + 50 + 2 + 1);
        assert_eq!(all.len(), 50 + 20 + 50 + 1);
    }
}
