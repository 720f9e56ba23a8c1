//! The training commands of `sfcomp`: `train`, `eval`, `export` and `bench train`
//! (argument structs and their thin `run` functions; the work is in [`crate::running::train`]).

use crate::cli::error::CliError;
use crate::config::{self, Agent, Config};
use crate::running::checkpoint;
use crate::running::progress::{self, count};
use crate::running::rollout::EvalResult;
use crate::running::train::{self, Outcome, Progress, TrainOptions};
use clap::{Args, ValueEnum};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

mod bench;
mod eval;
mod experiment;
mod export;

pub use bench::{bench_train, run_bench_train, BenchTrainArgs, TrainBenchReport};
pub use eval::{run_eval, EvalArgs};
pub use experiment::{run_experiment, ExperimentArgs};
pub use export::{run_export, ExportArgs};

type Res = Result<(), Box<dyn std::error::Error>>;

/// Progress display on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum ProgressArg {
    /// A progress bar on a terminal, plain log lines otherwise.
    Auto,
    /// Plain log lines.
    Lines,
    /// Nothing but errors and the final summary.
    Quiet,
}

/// Arguments of `sfcomp train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Robot [default: the preset's, pointmass2d].
    #[arg(long)]
    pub env: Option<EnvId>,
    /// Agent [default: the preset's, dacgpi].
    #[arg(long)]
    pub agent: Option<Agent>,
    /// Feature set [default: the preset's, regular].
    #[arg(long)]
    pub features: Option<FeatureSet>,
    /// Preset: tiny, quick, paper, or the path of a TOML file [default: quick].
    /// (With --resume it must give the run's own settings: a resumed run keeps its config.toml.)
    #[arg(long)]
    pub preset: Option<String>,
    /// Seed of networks, robots and noise [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run folder [default: runs/<agent>-<env>-<preset>-s<seed>, numbered if it exists].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Robots stepped together.
    #[arg(long)]
    pub robots: Option<usize>,
    /// Training length in episodes of 500 steps.
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Mini-batch size.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Evaluate and checkpoint every this many episodes.
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Worker threads (0: one per core) [default: the preset's, 0].
    #[arg(long, value_parser = crate::cli::bench::parse_threads)]
    pub threads: Option<usize>,
    /// Override any config field, e.g. `--set lr_sf=0.003` (repeatable; see --help-config).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Continue the run in --out from its checkpoint (only episodes, eval_every,
    /// also_eval, threads and save_buffer may differ from the checkpoint's config).
    #[arg(long)]
    pub resume: bool,
    /// Start a new run in a folder that holds files: the run artefacts there
    /// (config.toml, metrics.jsonl, checkpoint/, best.sfc, model.sfc) are removed first.
    #[arg(long, conflicts_with = "resume")]
    pub force: bool,
    /// List every config field with its documentation, and exit.
    #[arg(long)]
    pub help_config: bool,
    /// Print the resolved config and exit without training.
    #[arg(long)]
    pub dry_run: bool,
    /// Progress display.
    #[arg(long, value_enum, default_value = "auto")]
    pub progress: ProgressArg,
}

impl TrainArgs {
    /// The overrides the flags stand for, then `--set`, in order.
    fn overrides(&self) -> Result<Vec<(String, String)>, config::ConfigError> {
        let mut o: Vec<(String, String)> = Vec::new();
        let mut put = |k: &str, v: Option<String>| {
            if let Some(v) = v {
                o.push((k.into(), v));
            }
        };
        put("env", self.env.map(|e| e.name().to_string()));
        put("agent", self.agent.map(|a| a.name().to_string()));
        put("features", self.features.map(|f| f.name().to_string()));
        put("seed", self.seed.map(|s| s.to_string()));
        put("robots", self.robots.map(|s| s.to_string()));
        put("episodes", self.episodes.map(|s| s.to_string()));
        put("batch_size", self.batch_size.map(|s| s.to_string()));
        put("eval_every", self.eval_every.map(|s| s.to_string()));
        put("threads", self.threads.map(|s| s.to_string()));
        for s in &self.set {
            o.push(config::parse_override(s)?);
        }
        Ok(o)
    }
}

/// The default run folder of a config, numbered (`-2`, `-3`, ...) past existing runs.
/// A preset's short name for folder names: `quick`, or a TOML file's stem.
fn preset_stem(preset: &str) -> &str {
    Path::new(preset)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("run")
}

fn default_out(cfg: &Config, preset: &str) -> PathBuf {
    let stem = preset_stem(preset);
    let base = format!("runs/{}-{}-{}-s{}", cfg.agent, cfg.env, stem, cfg.seed);
    let mut p = PathBuf::from(&base);
    let mut k = 2;
    while p.exists() {
        p = PathBuf::from(format!("{base}-{k}"));
        k += 1;
    }
    p
}

/// The process-wide stop flag, set by SIGINT (Ctrl-C) or SIGTERM once a
/// training command listens (see [`crate::cli::signals`]); a second signal exits at once.
fn stop_flag() -> Arc<AtomicBool> {
    crate::cli::signals::listen()
}

/// A run that needs no more training.
struct Finished {
    /// The step of its checkpoint.
    steps: u64,
    /// Its last evaluation, where metrics.jsonl still records it.
    last: Option<train::Metrics>,
}

/// Whether the run in `out` is complete under `cfg`: its model.sfc written and
/// its checkpoint (at step `steps`) at or past `cfg`'s last step. The checkpoint decides, not the
/// metrics: with its last line cut off, the history would say "not finished"
/// and the resume would rewind it further, losing the final evaluation.
fn finished_run(
    cfg: &Config,
    out: &Path,
    steps: u64,
) -> Result<Option<Finished>, train::TrainError> {
    if !out.join("model.sfc").is_file() || steps < cfg.total_steps() {
        return Ok(None);
    }
    // A damaged line is an error here as in a resume.
    let last = match train::read_metrics(out) {
        Ok(mut m) => m.pop().filter(|m| m.step >= cfg.total_steps()),
        Err(train::TrainError::Read(..)) => None,
        Err(e) => return Err(e),
    };
    Ok(Some(Finished { steps, last }))
}

/// `sfcomp train`.
///
/// # Errors
/// Bad arguments or config, an unusable run folder, or a failure while training.
pub fn run_train(args: &TrainArgs) -> Res {
    train::prefer_sequential_matmul();
    if args.help_config {
        crate::outln!("Config fields (set with --set key=value, or in a preset TOML file):\n");
        crate::out!("{}", config::field_docs());
        return Ok(());
    }
    let overrides = args.overrides()?;
    // On a resume, the checkpoint's step.
    let (cfg, out, at) = if args.resume {
        let out = args.out.clone().ok_or(CliError::ResumeNeedsOut)?;
        let path = out.join("config.toml");
        if !checkpoint::exists(&out) {
            return Err(CliError::NoCheckpointToResume(out).into());
        }
        let saved = config::load(&path)?;
        let cfg = config::with_overrides(&saved, &overrides)?;
        // The same command again with --resume is fine; a preset that would
        // train another run is not ignored but refused, naming the fields.
        if let Some(p) = &args.preset {
            let fields = train::fixed_diff(&cfg, &config::resolve(p, &overrides)?);
            if !fields.is_empty() {
                return Err(CliError::PresetOnResume {
                    preset: p.clone(),
                    fields: fields.join("; "),
                }
                .into());
            }
        }
        for (field, same) in [
            ("env", cfg.env == saved.env),
            ("agent", cfg.agent == saved.agent),
            ("features", cfg.features == saved.features),
            ("buffer_size", cfg.buffer_size == saved.buffer_size),
        ] {
            if !same {
                return Err(CliError::FixedOnResume(field).into());
            }
        }
        // Fewer episodes than trained would end the run unevaluated at the
        // checkpoint's step, under a config.toml that says it stopped earlier.
        let at = checkpoint::read_manifest(&out)?.step;
        if cfg.total_steps() < at {
            return Err(CliError::EpisodesBelowCheckpoint {
                episodes: cfg.episodes,
                at,
            }
            .into());
        }
        (cfg, out, Some(at))
    } else {
        let preset = args.preset.as_deref().unwrap_or("quick");
        let cfg = config::resolve(preset, &overrides)?;
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| default_out(&cfg, preset));
        (cfg, out, None)
    };
    if args.dry_run {
        crate::out!("{}", cfg.to_toml());
        return Ok(());
    }
    let opts = TrainOptions {
        progress: match args.progress {
            ProgressArg::Auto => Progress::Auto,
            ProgressArg::Lines => Progress::Lines,
            ProgressArg::Quiet => Progress::Quiet,
        },
        stop: stop_flag(),
        stop_after: None,
        steps_done: None,
        force: args.force,
    };
    if let Some(at) = at {
        if let Some(f) = finished_run(&cfg, &out, at)? {
            // The same config check as a resume that trains: the answer (its
            // evaluation notes) must not describe other settings.
            train::check_resume(&cfg, &out)?;
            // model.sfc must be the final checkpoint's model: the write after
            // the final commit may have been cut short (an extension's, over
            // the model of the run's earlier end), or another file copied in.
            // Restored from the checkpoint, as best.sfc is, under the run's
            // lock: a process extending the run at the same time writes it too.
            let _lock = train::RunLock::acquire(&out)?;
            let model = out.join("model.sfc");
            // One past the blob limit is not the final model either. (A
            // missing one makes the run unfinished: the resume exports it.)
            let (bytes, was) = match crate::input::read_file(&model, crate::input::BLOB_BYTES) {
                Ok(bytes) => (bytes, "was not the model of the final checkpoint (a write cut short, or another file copied in)"),
                Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                    (Vec::new(), "was larger than any model")
                }
                Err(e) => return Err(CliError::Read(model.clone(), e).into()),
            };
            if let Some(fin) = train::final_model_if_other(&cfg, &out, &bytes)? {
                checkpoint::write_atomic(&model, &fin).map_err(train::TrainError::from)?;
                crate::outln!(
                    "{} {was}: written again from the checkpoint",
                    model.display()
                );
            }
            crate::outln!(
                "already finished: {} has trained its {} ({}); nothing to resume",
                out.display(),
                count(cfg.episodes as u64, "episode", "episodes"),
                count(f.steps, "step", "steps"),
            );
            crate::outln!(
                "(train longer with --resume --episodes N, N > {})",
                cfg.episodes
            );
            match f.last {
                Some(m) => {
                    crate::outln!(
                        "last eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed), model {}",
                        m.eval_return,
                        m.eval_return_std,
                        100.0 * m.eval_failure_rate,
                        out.join("model.sfc").display()
                    );
                    crate::outln!("{}", progress::eval_notes(cfg.eval_robots, &cfg));
                }
                None => crate::outln!(
                    "{} holds no record of the final evaluation (its last line is missing); model {}",
                    out.join("metrics.jsonl").display(),
                    out.join("model.sfc").display()
                ),
            }
            return Ok(());
        }
    }
    let summary = train::train(&cfg, &out, args.resume, &opts)?;
    let eval_lines = |e: Option<EvalResult>| match e {
        Some(e) => crate::outln!(
            "last eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed)\n{}",
            e.mean_return,
            e.std_return,
            100.0 * e.failure_rate,
            progress::eval_notes(e.robots, &cfg)
        ),
        None => crate::outln!("no evaluation this session"),
    };
    match summary.outcome {
        Outcome::Finished => {
            crate::outln!(
                "finished: {} ({} robot-steps, {}) in {:.0} s\nmodel: {}",
                count(summary.state.steps, "step", "steps"),
                summary.state.robot_steps,
                count(summary.state.updates, "update", "updates"),
                summary.state.wall_secs,
                out.join("model.sfc").display()
            );
            eval_lines(summary.last_eval);
        }
        Outcome::Stopped => crate::outln!(
            "stopped at step {} (checkpoint written); continue with: sfcomp train --resume --out {}",
            summary.state.steps,
            // A shell word, so that the line can be pasted as it is.
            crate::slurm::quote(&out.to_string_lossy())
        ),
    }
    crate::cli::signals::exit_if_signalled();
    Ok(())
}
