//! The `sfcomp` command line: one subcommand per job, each a thin layer over the
//! library.

/// `println!` for the commands' answers on stdout. A stdout that cannot be
/// written (its reader gone, as in `sfcomp eval ... | head -1`, or a full
/// disk) ends the process with the error and exit code 1, the exit table's
/// "output that cannot be written", where `println!` would panic.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` that cannot panic: a note, warning or progress line that
/// cannot be written (stderr closed, its `2>&1 | head` reader gone, a full
/// device) is dropped, and the work it reports goes on to its checkpoint.
/// (`eprintln!` panics there, exiting 101 and losing a training's last state.)
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::cli::write_stderr(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprint!` as [`errln!`].
#[macro_export]
macro_rules! err {
    ($($arg:tt)*) => {
        $crate::cli::write_stderr(format_args!($($arg)*))
    };
}

/// `print!` for the commands' answers on stdout, as [`outln!`].
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(format_args!($($arg)*))
    };
}

pub mod bench;
pub mod error;
pub mod signals;
pub mod train;
pub mod tune;
pub mod view;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// What `sfcomp --help` ends with: examples, the other binary, the exit statuses.
const AFTER_HELP: &str = concat!(
    "\
Examples (from the repository's root):
  sfcomp train --env pointmass2d --agent dacgpi --preset tiny --seed 1 --out runs/tiny
  sfcomp eval --run runs/tiny --random
  sfcomp act --model runs/tiny.sfc --rule dac --input docs/examples/act-input.json
    (after `sfcomp export --run runs/tiny -o runs/tiny.sfc`)
  sfcomp view --model runs/tiny.sfc
    (after `bash scripts/build-viewer.sh`; then open the printed address)

The blob flies in the firmware simulator, the second binary: sfcomp-firmware-sim --help.
Every subcommand has --help. Documentation: README.md and docs/ (docs/training.md,
docs/robots.md for what a return means, docs/import-act.md).

",
    // error::EXIT_TABLE, the same file.
    include_str!("../../../docs/exit-status.txt")
);

/// sfcomp: multi-task RL by successor-feature composition.
#[derive(Debug, Parser)]
#[command(name = "sfcomp", version, about, after_help = AFTER_HELP)]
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
    Train(train::TrainArgs),
    /// Evaluate a run's model on freshly reset robots.
    Eval(train::EvalArgs),
    /// Write a run's latest checkpoint as the core's model blob.
    Export(train::ExportArgs),
    /// Reproduce an experiment of the paper: runs over seeds, curves, CSV and figures.
    Experiment(train::ExperimentArgs),
    /// Tune an agent's hyper-parameters with Optuna (TPE, a pruner; SQLite,
    /// PostgreSQL or a Slurm array of workers).
    Tune(tune::TuneArgs),
    /// Serve the live viewer: robots flying a blob in the browser, task-weight sliders.
    View(view::ViewArgs),
}

/// `sfcomp bench ...`
#[derive(Debug, Subcommand)]
pub enum BenchCommand {
    /// Step many robots (physics, observation, features, reward, resets) and
    /// print `robot-steps/s: X`.
    Env(bench::EnvBenchArgs),
    /// Learner updates/s, action selection time and whole-loop robot-steps/s.
    Train(train::BenchTrainArgs),
}

/// Run a parsed command line; what it prints goes to stdout, progress to stderr.
///
/// # Errors
/// Whatever the subcommand refuses, as a message for the user.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::ImportTorch(args) => crate::model_io::import::run(&args),
        Command::Act(args) => crate::model_io::act::run(&args),
        Command::Train(args) => train::run_train(&args),
        Command::Eval(args) => train::run_eval(&args),
        Command::Export(args) => train::run_export(&args),
        Command::Experiment(args) => train::run_experiment(&args),
        Command::View(args) => view::run(&args),
        Command::Tune(args) => tune::run(&args),
        Command::Bench(BenchCommand::Train(args)) => train::run_bench_train(&args),
        Command::Bench(BenchCommand::Env(args)) => bench::run_env_cli(&args),
    }
}

/// The binary's entry point: parse, run, turn errors into a message and the
/// exit status of [`error::EXIT_TABLE`] ([`error::exit_code`]; 130 after
/// SIGINT, 143 after SIGTERM, see [`signals`]).
pub fn main() -> ExitCode {
    signals::install();
    let cli = Cli::parse();
    // A bad kernel choice is refused before any work, not silently ignored.
    if let Err(e) = sfcomp_core::Kernel::from_env() {
        let value = std::env::var(sfcomp_core::Kernel::ENV).unwrap_or_default();
        crate::errln!("error: {}={value}: {e}", sfcomp_core::Kernel::ENV);
        return ExitCode::from(error::EXIT_USAGE);
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            crate::errln!("error: {e}");
            ExitCode::from(error::exit_code(e.as_ref()))
        }
    }
}

/// Writes to stdout for [`outln!`] and [`out!`]: on an error, says so on stderr
/// and exits with code 1 (the commands print their answers at their end, so
/// nothing is left half-done; a training's progress goes through its display).
pub fn write_stdout(args: std::fmt::Arguments<'_>) {
    write_stdout_with(|o| std::io::Write::write_fmt(o, args));
}

/// Writes to stderr for [`errln!`] and [`err!`], ignoring a failed write.
pub fn write_stderr(args: std::fmt::Arguments<'_>) {
    use std::io::Write;
    let _ = std::io::stderr().lock().write_fmt(args);
}

/// Writes a long answer to stdout through a buffer as `write` makes it (an
/// answer of a gigabyte is not first built as one string), failing as
/// [`write_stdout`] does.
pub fn write_stdout_with(
    write: impl FnOnce(&mut std::io::BufWriter<std::io::StdoutLock<'static>>) -> std::io::Result<()>,
) {
    use std::io::Write;
    let mut o = std::io::BufWriter::with_capacity(1 << 16, std::io::stdout().lock());
    if let Err(e) = write(&mut o).and_then(|()| o.flush()) {
        crate::errln!("error: cannot write to stdout: {e}");
        std::process::exit(i32::from(error::EXIT_FAILURE));
    }
}
