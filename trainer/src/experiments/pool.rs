//! The run pool: each run's config resolved and checked against its folder, then
//! every run not finished trained, `--jobs` at a time (a stopped run resumes).

use super::plan::RunSpec;
use super::{ExperimentError, Plan};
use crate::config::{self, Agent, Config};
use crate::running::train::{self, Outcome, Progress, TrainOptions};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use serde::Serialize;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How a pool run stands before training.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum RunState {
    Fresh,
    Resume(u64),
    Done,
}

/// A run with its resolved config and folder.
#[derive(Clone, Debug)]
pub(super) struct Job {
    pub(super) spec: RunSpec,
    pub(super) cfg: Config,
    pub(super) dir: PathBuf,
    pub(super) state: RunState,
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

pub(super) fn resolve_job(
    spec: &RunSpec,
    plan: &Plan,
    threads: usize,
) -> Result<Job, ExperimentError> {
    let mut o = spec.overrides();
    o.extend(plan.sets.iter().cloned());
    o.push(("threads".into(), threads.to_string()));
    let cfg = config::resolve(&plan.preset, &o).map_err(|source| ExperimentError::RunConfig {
        run: spec.dir_name(),
        source,
    })?;
    let dir = plan.runs.join(spec.dir_name());
    let saved_path = dir.join("config.toml");
    let state = if saved_path.is_file() {
        let mut saved = config::load(&saved_path)
            .map_err(|e| ExperimentError::SavedConfig(saved_path.clone(), e))?;
        saved.threads = cfg.threads;
        // Folders written before `target_action` was optional name the agent's
        // default explicitly; it is the same run.
        let effective = |c: &Config| Config {
            target_action: Some(c.target_action()),
            ..c.clone()
        };
        let (saved, now) = (effective(&saved), effective(&cfg));
        if saved != now {
            return Err(ExperimentError::OtherConfig {
                dir,
                diff: config_diff(&saved, &now),
            });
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
    pub(super) fn stopped(&self) -> bool {
        self.status.starts_with("stopped") || self.status.starts_with("not started")
    }

    /// Trained to its end (now or before).
    pub fn finished(&self) -> bool {
        matches!(self.status.as_str(), "done" | "trained" | "resumed")
    }

    /// Ended with an error.
    pub(super) fn failed(&self) -> bool {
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
            // No indicatif `{eta}`: it extrapolates from the first, fastest
            // steps (warm-up); the message carries the pool's own estimate.
            let style = ProgressStyle::with_template(
                "{elapsed_precise} [{bar:24}] {percent:>3}% of all steps | {msg}",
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
            crate::errln!("{s}");
        }
    }
}

/// The time left of a pool that did `done` steps in `secs` seconds and has
/// `left` to go, once that means something (30 s and 1 % of the steps in; every
/// run's warm-up is much faster than its training, so earlier figures mislead).
fn pool_eta(done: u64, left: u64, secs: f64) -> Option<String> {
    (secs >= 30.0 && done > 0 && done * 100 >= done + left)
        .then(|| crate::running::progress::duration(left as f64 * secs / done as f64))
}

/// Trains every job not done, `jobs` at a time; returns one record per job.
pub(super) fn train_all(jobs: &[Job], plan: &Plan) -> Vec<RunRecord> {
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
        "{}: {} already done, {} to train, {} at a time; run pool {}",
        crate::running::progress::count(jobs.len() as u64, "run", "runs"),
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
                        // A fresh job's folder holds at most the files of an earlier
                        // try of the same config (checked in `resolve_job`).
                        force: true,
                    };
                    let resume = matches!(job.state, RunState::Resume(_));
                    let res = train::train(&job.cfg, &job.dir, resume, &opts);
                    if res.as_ref().is_ok_and(|s| s.outcome == Outcome::Finished) {
                        // A finished run is never resumed: its replay buffer (70 MB at
                        // `quick`) is only disk space now.
                        let _ = crate::running::checkpoint::discard_buffer(&job.dir);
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
                            last_eval: s.last_eval.map(|e| e.mean_return).or_else(|| {
                                train::read_metrics(&job.dir)
                                    .ok()
                                    .and_then(|m| m.last().map(|m| m.eval_return))
                            }),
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
            let in_flight = running.lock().map_or(0, |r| r.len());
            let secs = started.elapsed().as_secs_f64();
            let status = format!(
                "runs {}/{} done, {} running{}",
                finished.load(Ordering::Relaxed) + jobs.len() - todo.len(),
                jobs.len(),
                in_flight,
                pool_eta(done - already, total - done, secs)
                    .map(|e| format!(" | eta {e}"))
                    .unwrap_or_default()
            );
            if let Some(b) = &display.bar {
                b.set_position(done);
                b.set_message(status);
            } else if display.lines && last_line.elapsed() > Duration::from_secs(60) {
                crate::errln!(
                    "[{:.0} min] {:.1}% of all steps | {status}",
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TaskName;
    use crate::experiments::Name;
    use sfcomp_core::task::{EnvId, FeatureSet};

    fn sac_single() -> RunSpec {
        RunSpec {
            agent: Agent::Sac,
            env: EnvId::Pointmass2d,
            features: FeatureSet::Regular,
            train: TaskName::Single,
            eval: TaskName::Single,
            also: Vec::new(),
            seed: 1,
        }
    }

    #[test]
    fn folders_naming_the_default_bootstrap_action_are_the_same_run() {
        let root = std::env::temp_dir().join(format!("sfcomp-pool-{}", std::process::id()));
        let plan = Plan {
            preset: "tiny".into(),
            runs: root.clone(),
            no_train: true,
            ..Plan::new(Name::Single, &root)
        };
        let spec = sac_single();
        let job = resolve_job(&spec, &plan, 1).unwrap();
        assert_eq!(job.cfg.target_action, None);
        // As written before `target_action` was optional: the agent's value, explicitly.
        let old = Config {
            target_action: Some(job.cfg.target_action()),
            ..job.cfg.clone()
        };
        std::fs::create_dir_all(&job.dir).unwrap();
        std::fs::write(job.dir.join("config.toml"), old.to_toml()).unwrap();
        assert_eq!(resolve_job(&spec, &plan, 1).unwrap().state, RunState::Fresh);
        // Another value is another run.
        let other = Config {
            target_action: Some(crate::learning::learner::TargetAction::Mean),
            ..job.cfg.clone()
        };
        std::fs::write(job.dir.join("config.toml"), other.to_toml()).unwrap();
        let e = resolve_job(&spec, &plan, 1).unwrap_err().to_string();
        assert!(
            e.contains("another config") && e.contains("target_action"),
            "{e}"
        );
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_set_of_a_field_the_experiment_sets_is_refused() {
        let spec = sac_single();
        // Refused: exactly what each run gets from its experiment.
        let mut given: Vec<String> = spec.overrides().into_iter().map(|(k, _)| k).collect();
        given.push("threads".into());
        for line in Config::default().to_toml().lines() {
            let Some((k, _)) = line.split_once(" = ") else {
                continue;
            };
            assert_eq!(
                crate::experiments::set_by_experiment(k),
                given.iter().any(|g| g == k),
                "{k}"
            );
        }
        let root = std::env::temp_dir().join(format!("sfcomp-pool-set-{}", std::process::id()));
        for key in given.iter().map(String::as_str) {
            let plan = Plan {
                preset: "tiny".into(),
                sets: vec![("episodes".into(), "2".into()), (key.into(), "7".into())],
                no_train: true,
                ..Plan::new(Name::Single, &root)
            };
            let e = crate::experiments::pool(&plan).unwrap_err();
            assert!(
                matches!(&e, crate::experiments::ExperimentError::SetByExperiment(k) if k == key),
                "{key}: {e}"
            );
        }
        let fine = Plan {
            preset: "tiny".into(),
            sets: vec![("episodes".into(), "2".into())],
            no_train: true,
            ..Plan::new(Name::Single, &root)
        };
        assert!(crate::experiments::pool(&fine).is_ok());
        std::fs::remove_dir_all(&root).ok();
    }
}
