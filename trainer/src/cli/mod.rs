//! The `sfcomp` command line: one subcommand per job, each a thin layer over the
//! library.

pub mod bench;
pub mod error;
pub mod signals;
pub mod train;

use crate::running::vecenv::{DEFAULT_ROBOTS, MAX_ROBOTS};
use bench::EnvBenchConfig;
use clap::{Args, Parser, Subcommand};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::process::ExitCode;

/// sfcomp: multi-task RL by successor-feature composition.
#[derive(Debug, Parser)]
#[command(name = "sfcomp", version, about)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Top-level subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Measure throughput.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Convert state dicts of the published PyTorch code (torch.save zip or
    /// safetensors) into an sfcomp blob, checking every tensor.
    ImportTorch(crate::model_io::import::ImportArgs),
    /// Evaluate a blob on observations and tasks from a JSON file.
    Act(crate::model_io::act::ActArgs),
    /// Train an agent (SAC or a composition agent) on parallel robots.
    Train(crate::cli::train::TrainArgs),
    /// Evaluate a run's model on freshly reset robots.
    Eval(crate::cli::train::EvalArgs),
    /// Write a run's latest checkpoint as the core's model blob.
    Export(crate::cli::train::ExportArgs),
    /// Reproduce an experiment of the paper: runs over seeds, curves, CSV and figures.
    Experiment(crate::cli::train::ExperimentArgs),
}

/// `sfcomp bench ...`
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Step many robots (physics, observation, features, reward, resets) and
    /// print `robot-steps/s: X`.
    Env(EnvBenchArgs),
    /// Learner updates/s, action selection time and whole-loop robot-steps/s.
    Train(crate::cli::train::BenchTrainArgs),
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
    /// Worker threads (default: one per core).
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

fn parse_seconds(s: &str) -> Result<f64, String> {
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

fn parse_threads(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=1024).contains(&n) => Ok(n),
        _ => Err(format!("need between 1 and 1024 threads, got `{s}`")),
    }
}

/// Run a parsed command line; what it prints goes to stdout, progress to stderr.
///
/// # Errors
/// Whatever the subcommand refuses, as a message for the user.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::ImportTorch(args) => crate::model_io::import::run(&args),
        Command::Act(args) => crate::model_io::act::run(&args),
        Command::Train(args) => crate::cli::train::run_train(&args),
        Command::Eval(args) => crate::cli::train::run_eval(&args),
        Command::Export(args) => crate::cli::train::run_export(&args),
        Command::Experiment(args) => crate::cli::train::run_experiment(&args),
        Command::Bench(BenchCommand::Train(args)) => crate::cli::train::run_bench_train(&args),
        Command::Bench(BenchCommand::Env(args)) => {
            let cfg = EnvBenchConfig {
                env: args.env,
                robots: args.robots,
                seconds: args.seconds,
                threads: args.threads,
                features: args.features,
                seed: args.seed,
            };
            let report = bench::run_env(&cfg)?;
            eprintln!(
                "env {} features {} robots {} threads {}: {} steps in {:.3} s",
                cfg.env,
                cfg.features,
                cfg.robots,
                report.threads,
                report.steps,
                report.elapsed.as_secs_f64()
            );
            println!("robot-steps/s: {:.0}", report.robot_steps_per_sec());
            Ok(())
        }
    }
}

/// The binary's entry point: parse, run, turn errors into a message and exit code 1
/// (130 after SIGINT, 143 after SIGTERM, see [`signals`]).
pub fn main() -> ExitCode {
    signals::install();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
