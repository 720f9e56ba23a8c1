//! The training commands of `sfcomp`: `train`, `eval`, `export` and `bench train`
//! (argument structs and their thin `run` functions; the work is in [`crate::running::train`]).

use crate::cli::error::CliError;
use crate::config::{self, Agent, Config, TaskName};
use crate::running::checkpoint;
use crate::running::progress::{self, count};
use crate::running::rollout::{make_actor, EvalResult, Policy};
use crate::running::train::{self, Outcome, Progress, TrainOptions};
use crate::running::vecenv::AnyVecEnv;
use clap::{Args, ValueEnum};
use sfcomp_core::compose::{ComposeConfig, Mode};
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Instant;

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
    /// Preset: tiny, quick, paper, or the path of a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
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

/// The last metrics line of a run folder whose run is complete under `cfg`
/// (its model.sfc written, its last evaluation at or past `cfg`'s last step).
fn finished_run(cfg: &Config, out: &Path) -> Option<train::Metrics> {
    if !out.join("model.sfc").is_file() {
        return None;
    }
    let last = train::read_metrics(out).ok()?.pop()?;
    (last.step >= cfg.total_steps()).then_some(last)
}

/// `sfcomp train`.
///
/// # Errors
/// Bad arguments or config, an unusable run folder, or a failure while training.
pub fn run_train(args: &TrainArgs) -> Res {
    train::prefer_sequential_matmul();
    if args.help_config {
        println!("Config fields (set with --set key=value, or in a preset TOML file):\n");
        print!("{}", config::field_docs());
        return Ok(());
    }
    let overrides = args.overrides()?;
    let (cfg, out) = if args.resume {
        let out = args.out.clone().ok_or(CliError::ResumeNeedsOut)?;
        let path = out.join("config.toml");
        if !checkpoint::exists(&out) {
            return Err(CliError::NoCheckpointToResume(out).into());
        }
        let saved = config::load(&path)?;
        let cfg = config::with_overrides(&saved, &overrides)?;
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
        (cfg, out)
    } else {
        let cfg = config::resolve(&args.preset, &overrides)?;
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| default_out(&cfg, &args.preset));
        (cfg, out)
    };
    if args.dry_run {
        print!("{}", cfg.to_toml());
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
    if args.resume {
        if let Some(m) = finished_run(&cfg, &out) {
            println!(
                "already finished: {} has trained its {} ({}); nothing to resume",
                out.display(),
                count(cfg.episodes as u64, "episode", "episodes"),
                count(m.step, "step", "steps"),
            );
            println!(
                "(train longer with --resume --episodes N, N > {})",
                cfg.episodes
            );
            println!(
                "last eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed), model {}",
                m.eval_return,
                m.eval_return_std,
                100.0 * m.eval_failure_rate,
                out.join("model.sfc").display()
            );
            println!(
                "{}",
                progress::eval_over(cfg.eval_robots, cfg.eval_seed, cfg.eval_task)
            );
            println!(
                "{}",
                progress::eval_scale(cfg.env, cfg.features, cfg.eval_task)
            );
            return Ok(());
        }
    }
    let summary = train::train(&cfg, &out, args.resume, &opts)?;
    let eval_lines = |e: Option<EvalResult>| match e {
        Some(e) => println!(
            "last eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed)\n{}\n{}",
            e.mean_return,
            e.std_return,
            100.0 * e.failure_rate,
            progress::eval_over(e.robots, cfg.eval_seed, cfg.eval_task),
            progress::eval_scale(cfg.env, cfg.features, cfg.eval_task)
        ),
        None => println!("no evaluation this session"),
    };
    match summary.outcome {
        Outcome::Finished => {
            println!(
                "finished: {} ({} robot-steps, {}) in {:.0} s\nmodel: {}",
                count(summary.state.steps, "step", "steps"),
                summary.state.robot_steps,
                count(summary.state.updates, "update", "updates"),
                summary.state.wall_secs,
                out.join("model.sfc").display()
            );
            eval_lines(summary.last_eval);
        }
        Outcome::Stopped => println!(
            "stopped at step {} (checkpoint written); continue with: sfcomp train --resume --out {}",
            summary.state.steps,
            out.display()
        ),
    }
    crate::cli::signals::exit_if_signalled();
    Ok(())
}

/// Arguments of `sfcomp eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run folder (as written by `sfcomp train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Evaluate the latest checkpoint instead of model.sfc.
    #[arg(long, conflicts_with = "best")]
    pub checkpoint: bool,
    /// Evaluate best.sfc (the networks of the run's best evaluation) instead of model.sfc.
    #[arg(long)]
    pub best: bool,
    /// Freshly reset robots [default: the run's eval_robots].
    #[arg(long)]
    pub robots: Option<usize>,
    /// Seed of the robots [default: the run's eval_seed].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Task [default: the run's eval_task].
    #[arg(long, value_enum)]
    pub task: Option<TaskName>,
    /// Also evaluate uniform random actions on the same robots (a baseline).
    #[arg(long)]
    pub random: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `sfcomp eval`.
///
/// # Errors
/// An unreadable run folder or model.
pub fn run_eval(args: &EvalArgs) -> Res {
    train::prefer_sequential_matmul();
    let cfg = config::load(&args.run.join("config.toml"))?;
    let mut o = Vec::new();
    if let Some(r) = args.robots {
        o.push(("eval_robots".to_string(), r.to_string()));
    }
    if let Some(s) = args.seed {
        o.push(("eval_seed".to_string(), s.to_string()));
    }
    if let Some(t) = args.task {
        o.push(("eval_task".to_string(), format!("\"{}\"", t.name())));
    }
    let cfg = config::with_overrides(&cfg, &o)?;
    let model = args.run.join("model.sfc");
    let best = args.run.join("best.sfc");
    let (blob, source) = if args.best {
        (
            std::fs::read(&best).map_err(|e| CliError::Read(best.clone(), e))?,
            "best.sfc",
        )
    } else if args.checkpoint || !model.is_file() {
        (train::export_run(&cfg, &args.run)?, "checkpoint")
    } else {
        (
            std::fs::read(&model).map_err(|e| CliError::Read(model.clone(), e))?,
            "model.sfc",
        )
    };
    if source != "checkpoint" {
        // A damaged file is the loader's refusal (exit 3), not a failed evaluation.
        let path = args.run.join(source);
        sfcomp_core::blob::Blob::parse(&blob).map_err(|e| CliError::BadBlob(path, e))?;
    }
    let setup = train::eval_setup(&cfg)?;
    let res = train::evaluate_blob(&cfg, &setup, blob, train::actor_policy(cfg.agent))?;
    let random = if args.random {
        Some(train::evaluate_blob(
            &cfg,
            &setup,
            Vec::new(),
            Policy::Random,
        )?)
    } else {
        None
    };
    if args.json {
        let v = serde_json::json!({
            "run": args.run.display().to_string(),
            "source": source,
            "agent": cfg.agent.name(),
            "task": cfg.eval_task.name(),
            "robots": res.robots,
            "seed": cfg.eval_seed,
            "eval": res,
            "random": random,
        });
        println!("{v}");
    } else {
        println!(
            "{} ({source}): eval return {:.1} (std {:.1} over robots; {:.0}% of robots failed)",
            cfg.agent,
            res.mean_return,
            res.std_return,
            100.0 * res.failure_rate
        );
        if let Some(r) = random {
            println!(
                "uniform random actions, same robots: eval return {:.1} (std {:.1}; {:.0}% failed)",
                r.mean_return,
                r.std_return,
                100.0 * r.failure_rate
            );
        }
        println!(
            "{}",
            progress::eval_over(res.robots, cfg.eval_seed, cfg.eval_task)
        );
        println!(
            "{}",
            progress::eval_scale(cfg.env, cfg.features, cfg.eval_task)
        );
    }
    Ok(())
}

/// Arguments of `sfcomp export`.
#[derive(Debug, Args)]
pub struct ExportArgs {
    /// Run folder (as written by `sfcomp train`).
    #[arg(long)]
    pub run: PathBuf,
    /// Blob to write.
    #[arg(short, long, default_value = "model.sfc")]
    pub output: PathBuf,
    /// Write the networks of the run's best evaluation (its best.sfc) instead of the latest checkpoint.
    #[arg(long)]
    pub best: bool,
}

/// `sfcomp export`: the latest checkpoint's networks as the core's blob.
///
/// # Errors
/// An unreadable run folder or an unwritable output.
pub fn run_export(args: &ExportArgs) -> Res {
    // No command writes to a path it also reads.
    let canon = |p: &Path| {
        p.canonicalize().ok().or_else(|| {
            let dir = match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
                _ => std::env::current_dir().ok()?,
            };
            Some(dir.join(p.file_name()?))
        })
    };
    if let Some(o) = canon(&args.output) {
        let inputs = [
            (args.run.join("config.toml"), "the run's config.toml"),
            (args.run.join("best.sfc"), "the run's best.sfc"),
        ];
        for (p, what) in inputs {
            if canon(&p).as_ref() == Some(&o) {
                return Err(CliError::OutputIsInput(args.output.clone(), what).into());
            }
        }
        if canon(&checkpoint::dir(&args.run)).is_some_and(|c| o.starts_with(c)) {
            return Err(
                CliError::OutputIsInput(args.output.clone(), "the run's checkpoint").into(),
            );
        }
    }
    let cfg = config::load(&args.run.join("config.toml"))?;
    let blob = if args.best {
        // Refuse a damaged or foreign file here rather than on the robot.
        train::best_of_run(&cfg, &args.run)?
    } else {
        train::export_run(&cfg, &args.run)?
    };
    checkpoint::write_atomic(&args.output, &blob)?;
    println!(
        "wrote {} ({} bytes, {} {} on {}/{})",
        args.output.display(),
        blob.len(),
        train::model_kind(cfg.agent).name(),
        cfg.agent,
        cfg.env,
        cfg.features
    );
    Ok(())
}

/// Arguments of `sfcomp bench train`.
#[derive(Debug, Args)]
pub struct BenchTrainArgs {
    /// Robot.
    #[arg(long, default_value = "pointmass2d")]
    pub env: EnvId,
    /// Agent.
    #[arg(long, default_value = "dac")]
    pub agent: Agent,
    /// Feature set.
    #[arg(long, default_value = "regular")]
    pub features: FeatureSet,
    /// Mini-batch sizes whose update rate is measured (comma-separated).
    #[arg(long, default_value = "4096,256", value_delimiter = ',')]
    pub batch_sizes: Vec<usize>,
    /// Robots of the action-selection and whole-loop measurements.
    #[arg(long, default_value_t = 1024)]
    pub robots: usize,
    /// Mini-batch of the whole-loop measurement.
    #[arg(long, default_value_t = 4096)]
    pub loop_batch: usize,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 5.0, value_parser = crate::cli::bench::parse_seconds, allow_negative_numbers = true)]
    pub seconds: f64,
    /// Worker threads (0: one per core).
    #[arg(long, default_value_t = 0, value_parser = crate::cli::bench::parse_threads)]
    pub threads: usize,
}

/// What `sfcomp bench train` measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainBenchReport {
    /// `(mini-batch, updates/s)`.
    pub updates_per_s: Vec<(usize, f64)>,
    /// Milliseconds to compose the actions of all robots once (explore mode), weight sync excluded.
    pub act_ms: f64,
    /// Milliseconds to export the learner's weights into a blob and load it.
    pub sync_ms: f64,
    /// Robot-steps per second of the whole loop (act, step, store, one update).
    pub loop_robot_steps_per_s: f64,
    /// Worker threads.
    pub threads: usize,
}

/// Runs `sfcomp bench train`'s measurements.
///
/// # Errors
/// Bad arguments, or a failure of the learner or robots.
pub fn bench_train(args: &BenchTrainArgs) -> Result<TrainBenchReport, Box<dyn std::error::Error>> {
    let batch = args
        .batch_sizes
        .iter()
        .copied()
        .max()
        .unwrap_or(256)
        .max(args.loop_batch);
    let o = vec![
        ("env".to_string(), args.env.name().to_string()),
        ("agent".to_string(), args.agent.name().to_string()),
        ("features".to_string(), args.features.name().to_string()),
        ("robots".to_string(), args.robots.to_string()),
        ("batch_size".to_string(), args.loop_batch.to_string()),
        (
            "buffer_size".to_string(),
            (4 * batch).max(args.robots * 8).to_string(),
        ),
        ("threads".to_string(), args.threads.to_string()),
    ];
    let cfg = config::resolve("paper", &o)?;
    if !(args.seconds > 0.0 && args.seconds <= 3600.0) {
        return Err(CliError::Seconds(args.seconds).into());
    }
    let threads = if args.threads == 0 {
        std::thread::available_parallelism().map_or(1, usize::from)
    } else {
        args.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()?;
    pool.install(|| bench_inner(&cfg, args, batch))
        .map_err(|e| e as Box<dyn std::error::Error>)
}

type SendErr = Box<dyn std::error::Error + Send + Sync>;

fn bench_inner(
    cfg: &Config,
    args: &BenchTrainArgs,
    batch: usize,
) -> Result<TrainBenchReport, SendErr> {
    use crate::learning::learner::{BatchRef, Learner};
    use crate::running::buffer::{Batch, ReplayBuffer};
    let (env_id, features) = (cfg.env, cfg.features);
    let (s, a, d) = (env_id.obs_dim(), env_id.action_dim(), cfg.feature_dim());
    let task = cfg.train_task.task(env_id, features)?;
    let mut env = AnyVecEnv::new(env_id, cfg.robots, cfg.seed, features, task)?;
    let mut buffer = ReplayBuffer::new(cfg.buffer_size, s, a, d)?;
    let mut rng = seeded(7);
    let n = cfg.robots;
    let mut actions = vec![0.0; n * a];
    // Fill the buffer with uniform-action transitions.
    while buffer.len() < (2 * batch).min(cfg.buffer_size) {
        let obs = env.obs().to_vec();
        for x in actions.iter_mut() {
            *x = uniform(&mut rng, -1.0, 1.0);
        }
        env.step(&actions)?;
        buffer.push_many(&obs, env.phi(), &actions, env.next_obs(), env.outcomes())?;
    }
    let mut learner = Learner::new(train::learner_config(cfg))?;
    let mut b = Batch::default();
    let sac = cfg.agent == Agent::Sac;
    let update = |buffer: &ReplayBuffer,
                  b: &mut Batch,
                  learner: &mut Learner,
                  bs: usize,
                  rng: &mut sfcomp_core::rng::DefaultRng|
     -> Result<(), SendErr> {
        buffer.sample(bs, rng, b)?;
        let r: Vec<f32>;
        let feat = if sac {
            r = b.phi.chunks_exact(d).map(|p| p.iter().sum()).collect();
            &r[..]
        } else {
            &b.phi[..]
        };
        learner.update(&BatchRef {
            obs: &b.obs,
            act: &b.act,
            feat,
            next_obs: &b.next_obs,
            terminal: &b.terminal,
        })?;
        Ok(())
    };
    let mut rates = Vec::new();
    for &bs in &args.batch_sizes {
        for _ in 0..2 {
            update(&buffer, &mut b, &mut learner, bs, &mut rng)?;
        }
        let t = Instant::now();
        let mut k = 0u64;
        while t.elapsed().as_secs_f64() < args.seconds {
            update(&buffer, &mut b, &mut learner, bs, &mut rng)?;
            k += 1;
        }
        rates.push((bs, k as f64 / t.elapsed().as_secs_f64()));
    }
    // Action selection of all robots, and the weight sync before it.
    let meta = train::blob_meta(cfg)?;
    let compose = ComposeConfig {
        reference_compat: cfg.reference_compat,
    };
    let mut actor = make_actor(
        train::actor_policy(cfg.agent),
        env_id,
        features,
        n,
        3,
        compose,
    )?;
    let t = Instant::now();
    let mut k = 0u32;
    while k < 3 || t.elapsed().as_secs_f64() < args.seconds.min(2.0) {
        actor.load(crate::model_io::export::export_blob(
            &meta,
            &learner.policy,
            &learner.sf,
        )?)?;
        k += 1;
    }
    let sync_ms = 1e3 * t.elapsed().as_secs_f64() / f64::from(k);
    let mut w = vec![0.0; n * d];
    env.task_weights(&mut w)?;
    let obs = env.obs().to_vec();
    actor.act(&obs, &w, Mode::Explore, &mut actions)?;
    let t = Instant::now();
    let mut k = 0u32;
    while k < 3 || t.elapsed().as_secs_f64() < args.seconds {
        actor.act(&obs, &w, Mode::Explore, &mut actions)?;
        k += 1;
    }
    let act_ms = 1e3 * t.elapsed().as_secs_f64() / f64::from(k);
    // The whole loop: sync, act, step, store, one update at the loop's mini-batch.
    let t = Instant::now();
    let mut steps = 0u64;
    while t.elapsed().as_secs_f64() < args.seconds {
        actor.load(crate::model_io::export::export_blob(
            &meta,
            &learner.policy,
            &learner.sf,
        )?)?;
        let obs = env.obs().to_vec();
        env.task_weights(&mut w)?;
        actor.act(&obs, &w, Mode::Explore, &mut actions)?;
        env.step(&actions)?;
        buffer.push_many(&obs, env.phi(), &actions, env.next_obs(), env.outcomes())?;
        for e in env.finished() {
            actor.reset(e.robot);
        }
        update(&buffer, &mut b, &mut learner, cfg.batch_size, &mut rng)?;
        steps += 1;
    }
    Ok(TrainBenchReport {
        updates_per_s: rates,
        act_ms,
        sync_ms,
        loop_robot_steps_per_s: (steps * n as u64) as f64 / t.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
    })
}

/// `sfcomp bench train`.
///
/// # Errors
/// As [`bench_train`].
pub fn run_bench_train(args: &BenchTrainArgs) -> Res {
    train::prefer_sequential_matmul();
    let r = bench_train(args)?;
    eprintln!(
        "agent {} on {} ({}), {}, {}",
        args.agent,
        args.env,
        args.features,
        count(r.threads as u64, "thread", "threads"),
        count(args.robots as u64, "robot", "robots")
    );
    for (bs, u) in &r.updates_per_s {
        println!("updates/s at mini-batch {bs}: {u:.1}");
    }
    println!(
        "action selection for {} robots: {:.2} ms per vector step",
        args.robots, r.act_ms
    );
    println!("weight sync (export + load): {:.2} ms", r.sync_ms);
    println!(
        "whole loop (sync, act, step, store, 1 update at mini-batch {}): {:.0} robot-steps/s",
        args.loop_batch, r.loop_robot_steps_per_s
    );
    Ok(())
}

/// Arguments of `sfcomp experiment`.
#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// Which experiment: transfer, features, single, primitives, kappa, or suite (all five).
    #[arg(value_enum)]
    pub name: crate::experiments::Name,
    /// Robots (comma-separated) [default: the experiment's, e.g. pointmass2d,pointer2d].
    #[arg(long, value_delimiter = ',')]
    pub env: Vec<EnvId>,
    /// Agents (comma-separated) [default: the experiment's, e.g. sfgpi,msf,dac,dacgpi,sac].
    #[arg(long, value_delimiter = ',')]
    pub agents: Vec<Agent>,
    /// Seeds per curve (seeds 1..=N).
    #[arg(long, default_value_t = 5)]
    pub seeds: usize,
    /// Preset of every run: quick, paper, tiny, or a TOML file.
    #[arg(long, default_value = "quick")]
    pub preset: String,
    /// Output folder [default: results/<name>-<preset>].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run pool shared by experiments [default: <out>/runs].
    #[arg(long)]
    pub runs: Option<PathBuf>,
    /// Runs trained at the same time (0: one per core, as `--threads 0`) [default: 0].
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Override a config field of every run, e.g. `--set episodes=4` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Train nothing: aggregate and draw from the runs that exist.
    #[arg(long)]
    pub no_train: bool,
    /// primitives / kappa: probe this run folder instead of the experiment's own run.
    #[arg(long)]
    pub from: Option<PathBuf>,
    /// Progress display.
    #[arg(long, value_enum, default_value = "auto")]
    pub progress: ProgressArg,
    /// Print the reports as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `sfcomp experiment`.
///
/// # Errors
/// A bad plan, a failed or stopped run, an unwritable output.
pub fn run_experiment(args: &ExperimentArgs) -> Res {
    use crate::experiments::{self, Plan};
    train::prefer_sequential_matmul();
    let stem = preset_stem(&args.preset);
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("results/{}-{stem}", args.name.name())));
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let jobs = args.jobs.filter(|&j| j > 0).unwrap_or(cores);
    if jobs == 0 || jobs > 256 {
        return Err(CliError::Jobs(jobs).into());
    }
    let sets = args
        .set
        .iter()
        .map(|s| config::parse_override(s))
        .collect::<Result<Vec<_>, _>>()?;
    let plan = Plan {
        name: args.name,
        envs: (!args.env.is_empty()).then(|| args.env.clone()),
        agents: (!args.agents.is_empty()).then(|| args.agents.clone()),
        seeds: args.seeds,
        preset: args.preset.clone(),
        sets,
        runs: args.runs.clone().unwrap_or_else(|| out.join("runs")),
        out,
        jobs,
        no_train: args.no_train,
        from: args.from.clone(),
        progress: match args.progress {
            ProgressArg::Auto => Progress::Auto,
            ProgressArg::Lines => Progress::Lines,
            ProgressArg::Quiet => Progress::Quiet,
        },
        stop: stop_flag(),
    };
    let t = Instant::now();
    let reports = experiments::run(&plan);
    crate::cli::signals::exit_if_signalled();
    let reports = reports?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&reports)?);
        return Ok(());
    }
    for r in &reports {
        println!("== {} -> {}", r.experiment.name(), r.out.display());
        if !r.finals.is_empty() {
            println!("  final / best: each run's last / best eval return, mean +- 2 sd over seeds");
        }
        for p in &r.scales {
            println!("  {}:\n    {}\n    {}", p.panel, p.over, p.scale);
        }
        for f in &r.finals {
            println!(
                "  {:<24} {:<8} final {:>8.1} +- {:<7.1} best {:>8.1} +- {:<7.1} ({}, {:.0} s/run)",
                f.panel,
                f.curve,
                f.final_mean,
                f.final_two_sd,
                f.best_mean,
                f.best_two_sd,
                count(f.seeds as u64, "seed", "seeds"),
                f.wall_s
            );
        }
        for p in &r.probes {
            println!("  {p}");
        }
        // experiment.json is written next to them, after the report is made.
        let names: Vec<String> = r
            .files
            .iter()
            .map(|f| f.strip_prefix(&r.out).unwrap_or(f).display().to_string())
            .chain(std::iter::once("experiment.json".to_string()))
            .collect();
        println!("  files: {}", names.join(", "));
    }
    println!(
        "experiment took {:.1} min",
        t.elapsed().as_secs_f64() / 60.0
    );
    Ok(())
}
