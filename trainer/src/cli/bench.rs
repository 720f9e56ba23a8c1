//! `sfcomp bench env`: how many robot-steps per second the vector env delivers
//! (its arguments, the measurement and the printed figure).
//!
//! One robot-step is what training needs from the simulator for one robot and
//! one control step: the physics step (two substeps), the observation after it,
//! the features `phi(s')`, the reward `phi . w`, episode bookkeeping and, where
//! an episode ended, the reset. The actions are fixed random values in
//! `[-1, 1]` (drawn once, so that no action generation is timed); robots that
//! fly off are reset as in training.

use crate::running::vecenv::{AnyVecEnv, VecEnvError, DEFAULT_ROBOTS, MAX_ROBOTS};
use clap::Args;
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{EnvId, FeatureSet, Preset, Task};
use std::time::{Duration, Instant};
use thiserror::Error;

/// What to measure.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvBenchConfig {
    /// Which robot.
    pub env: EnvId,
    /// Number of robots stepped together.
    pub robots: usize,
    /// How long to step (seconds, after one untimed warm-up step).
    pub seconds: f64,
    /// Worker threads; `None` = rayon's default (one per core).
    pub threads: Option<usize>,
    /// Feature set whose `phi` is computed.
    pub features: FeatureSet,
    /// Seed of the robots and of the fixed actions.
    pub seed: u64,
}

/// What was measured.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvBenchReport {
    /// Vector steps taken in the timed part.
    pub steps: u64,
    /// `steps * robots`.
    pub robot_steps: u64,
    /// Time of the timed part.
    pub elapsed: Duration,
    /// Worker threads used.
    pub threads: usize,
}

impl EnvBenchReport {
    /// Robot-steps per second.
    pub fn robot_steps_per_sec(&self) -> f64 {
        self.robot_steps as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }
}

/// Why a benchmark could not run.
#[derive(Debug, Error)]
pub enum BenchError {
    /// The duration is not a positive number of seconds (at most an hour).
    #[error("--seconds must be in (0, 3600], got {0}")]
    Seconds(f64),
    /// The vector env refused the configuration.
    #[error(transparent)]
    VecEnv(#[from] VecEnvError),
    /// The thread pool could not be built.
    #[error("cannot start the worker threads: {0}")]
    Threads(#[from] rayon::ThreadPoolBuildError),
}

/// Step `cfg.robots` robots for `cfg.seconds` and count.
///
/// # Errors
/// [`BenchError`] for a bad duration, robot count, feature set or thread count.
pub fn run_env(cfg: &EnvBenchConfig) -> Result<EnvBenchReport, BenchError> {
    if !(cfg.seconds > 0.0 && cfg.seconds <= 3600.0) {
        return Err(BenchError::Seconds(cfg.seconds));
    }
    let task = Task::preset(cfg.env, cfg.features, Preset::Train)
        .map_err(|e| BenchError::VecEnv(e.into()))?;
    let mut env = AnyVecEnv::new(cfg.env, cfg.robots, cfg.seed, cfg.features, task)?;
    let mut rng = seeded(cfg.seed ^ 0xAC71_0A5E);
    let actions: Vec<f32> = (0..env.len() * env.action_dim())
        .map(|_| uniform(&mut rng, -1.0, 1.0))
        .collect();
    let duration = Duration::from_secs_f64(cfg.seconds);
    let timed = move || -> Result<EnvBenchReport, BenchError> {
        env.step(&actions)?; // warm-up: wakes the workers
        let start = Instant::now();
        let mut steps = 0u64;
        loop {
            env.step(&actions)?;
            steps += 1;
            let elapsed = start.elapsed();
            if elapsed >= duration {
                return Ok(EnvBenchReport {
                    steps,
                    robot_steps: steps * env.len() as u64,
                    elapsed,
                    threads: rayon::current_num_threads(),
                });
            }
        }
    };
    // The stepping loop runs on one of the pool's own threads, as a training
    // loop should: handing every vector step from an outside thread to the pool
    // and waiting for it costs more than stepping 1024 robots.
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.threads.unwrap_or(0))
        .build()?
        .install(timed)
}

/// Arguments of `sfcomp bench env`.
#[derive(Debug, Args)]
pub struct EnvBenchArgs {
    /// Robot to simulate.
    #[arg(long)]
    pub env: EnvId,
    /// Number of robots stepped together.
    #[arg(long, default_value_t = DEFAULT_ROBOTS, value_parser = parse_robots)]
    pub robots: usize,
    /// Seconds to measure for.
    #[arg(long, default_value_t = 3.0, value_parser = parse_seconds, allow_negative_numbers = true)]
    pub seconds: f64,
    /// Worker threads (0: one per core) [default: 0].
    #[arg(long, value_parser = parse_threads)]
    pub threads: Option<usize>,
    /// Feature set whose features are computed.
    #[arg(long, default_value = "regular")]
    pub features: FeatureSet,
    /// Seed of the robots and of the fixed random actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn parse_robots(s: &str) -> Result<usize, String> {
    let n: usize = s
        .parse()
        .map_err(|_| format!("`{s}` is not a whole number of robots"))?;
    if n == 0 || n > MAX_ROBOTS {
        return Err(format!("need between 1 and {MAX_ROBOTS} robots, got {n}"));
    }
    Ok(n)
}

/// `--seconds` of both benchmarks: more than 0 and at most 3600.
pub(crate) fn parse_seconds(s: &str) -> Result<f64, String> {
    let t: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is not a number of seconds"))?;
    if !(t > 0.0 && t <= 3600.0) {
        return Err(format!(
            "need more than 0 and at most 3600 seconds, got {s}"
        ));
    }
    Ok(t)
}

/// `--threads`: 0 (one per core, as everywhere in sfcomp) up to 1024.
pub(crate) fn parse_threads(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n <= 1024 => Ok(n),
        _ => Err(format!(
            "need between 0 (one per core) and 1024 threads, got `{s}`"
        )),
    }
}

/// `sfcomp bench env`: measures and prints `robot-steps/s: X`.
///
/// # Errors
/// As [`run_env`].
pub fn run_env_cli(args: &EnvBenchArgs) -> Result<(), Box<dyn std::error::Error>> {
    let cfg = EnvBenchConfig {
        env: args.env,
        robots: args.robots,
        seconds: args.seconds,
        threads: args.threads.filter(|&n| n > 0),
        features: args.features,
        seed: args.seed,
    };
    let report = run_env(&cfg)?;
    crate::errln!(
        "env {} features {} robots {} threads {}: {} steps in {:.3} s",
        cfg.env,
        cfg.features,
        cfg.robots,
        report.threads,
        report.steps,
        report.elapsed.as_secs_f64()
    );
    crate::outln!("robot-steps/s: {:.0}", report.robot_steps_per_sec());
    Ok(())
}
