//! The `sfcomp-firmware-sim` command.
//!
//! ```text
//! sfcomp-firmware-sim run --model model.sfc [--rule dacgpi] [--mode exploit]
//!     [--task mixture|nav|hov|train|single|w=v1,...,vD] [--schedule file.toml]
//!     [--episodes 10] [--seed 0] [--rate 60] [--budget-us US]
//!     [--fault KIND]... [--json] [--trace trace.csv] [--reference-compat]
//! sfcomp-firmware-sim info --model model.sfc [--json]
//! ```
//!
//! Exit status ([`EXIT_TABLE`], the same as `sfcomp`'s): 0 success; 1 an
//! output file could not be written; 2 bad arguments or input files (unknown
//! flag, bad `--task`, schedule or fault spec, NaN, missing or unreadable
//! file); 3 the blob was refused by the loader (its typed `BlobError` is
//! printed), `blob-bitflip=N` included.

use std::convert::Infallible;
use std::ffi::OsString;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use sfcomp_core::blob::{AlignedBytes, Blob, BlobError, ModelKind};
use sfcomp_core::compose::{ComposeConfig, Mode, Rule};
use sfcomp_core::env::Robot;
use sfcomp_core::nets::ModelInfo;
use sfcomp_core::task::FeatureMap;
use sfcomp_core::{with_shape, Policy, PolicyError, Shape};

use crate::faults::{flip_bit, Fault, FaultSet};
use crate::onboard::{Actor, Controller, Phase, PolicyActor, TaskPlan, TaskSpec};
use crate::report::{ModelSummary, Report, RunConfig};
use crate::schedule::{build_plan, Schedule, SegmentInfo};
use crate::sim::{
    fly_sampled, hold_for_rate, onboard_rng, plant_rng, probe_weights, FlightLog, ProbeError,
    SimConfig, PLANT_HZ,
};
use crate::tasks::{check_rule, weights_text};
use crate::trace::{TraceFile, TraceWriter};

/// The exit-status table, the same for `sfcomp` and `sfcomp-firmware-sim`:
/// `docs/exit-status.txt`, the one text both binaries include (and the README's
/// table states; `tests/tests/docs.rs` checks all three).
pub const EXIT_TABLE: &str = include_str!("../../docs/exit-status.txt").trim_ascii_end();

/// What `--help` ends with: examples, the other binary, the exit statuses.
const AFTER_HELP: &str = concat!(
    "\
Examples (from the repository's root):
  sfcomp-firmware-sim run --model firmware-sim/assets/pm2d_regular.sfc --task mixture --episodes 2
  sfcomp-firmware-sim info --model firmware-sim/assets/pm2d_regular.sfc
  sfcomp-firmware-sim run --model firmware-sim/assets/pm2d_regular.sfc --fault sensor-nan@0.05

Blobs come from the trainer, the other binary: sfcomp --help (train, export, import-torch).
Every subcommand has --help. Documentation: README.md, docs/firmware-sim.md, and
docs/robots.md for what a return means.

",
    // EXIT_TABLE, the same file.
    include_str!("../../docs/exit-status.txt")
);

/// Command line.
#[derive(Debug, Parser)]
#[command(
    name = "sfcomp-firmware-sim",
    version,
    about = "Fly an sfcomp blob in a fixed-rate control loop: on-board composition, task switching, timing and fault injection",
    after_help = AFTER_HELP
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Fly a blob for some episodes and report returns, success, timing and faults.
    Run(RunArgs),
    /// Validate a blob and print its header.
    Info(InfoArgs),
}

fn parse_rule(s: &str) -> Result<Rule, String> {
    Rule::from_name(s).ok_or_else(|| {
        let names: Vec<&str> = Rule::ALL.iter().map(|r| r.name()).collect();
        format!("unknown rule `{s}` (expected one of: {})", names.join(", "))
    })
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    match s {
        "exploit" => Ok(Mode::Exploit),
        "explore" => Ok(Mode::Explore),
        _ => Err(format!("unknown mode `{s}` (expected exploit or explore)")),
    }
}

fn parse_budget(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number of microseconds"))?;
    // A budget past a second is past the slowest control period (1 Hz):
    // no tick could miss it, and its figure would print as a 20-digit number.
    // One below the report's resolution would print as 0.0.
    if v.is_finite() && (MIN_BUDGET_US..=MAX_BUDGET_US).contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "the budget must be at least {MIN_BUDGET_US} us (the report's resolution) and at most \
             {MAX_BUDGET_US:.0} us (the 1 Hz period), got {v:?}"
        ))
    }
}

/// The smallest `--budget-us`: the 0.1 us the report prints budgets to.
const MIN_BUDGET_US: f64 = 0.1;

/// The largest `--budget-us`: the period of the slowest rate, 1 Hz.
const MAX_BUDGET_US: f64 = 1e6;

/// `run` arguments.
#[derive(Clone, Debug, Args)]
pub struct RunArgs {
    /// The blob to fly.
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// Composition rule: sfgpi, msf, sfcpi, dac, dacgpi (ignored for a SAC blob).
    #[arg(long, default_value = "dacgpi", value_parser = parse_rule)]
    pub rule: Rule,
    /// exploit (deterministic, as deployed) or explore (sampled); a SAC blob
    /// flies exploit (the report says what was flown).
    #[arg(long, default_value = "exploit", value_parser = parse_mode)]
    pub mode: Mode,
    /// The published implementation's gating (softmax(g / n), 1/sigma
    /// weighting); a SAC blob has no gating to change.
    #[arg(long)]
    pub reference_compat: bool,
    /// Task: mixture (nav/hov switched on board at the blob's switch distance,
    /// 3 m), nav, hov, train, single, or w=v1,...,vD.
    #[arg(long, default_value = "mixture")]
    pub task: String,
    /// TOML schedule of task changes within each episode (see docs/firmware-sim.md).
    #[arg(long, value_name = "FILE")]
    pub schedule: Option<PathBuf>,
    /// Episodes to fly (1 to 10000).
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=10_000))]
    pub episodes: u32,
    /// Seed of the plant, firmware and fault random streams.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Control rate in Hz; must divide the plant's 60 Hz (commands are held in between).
    #[arg(long, default_value_t = 60)]
    pub rate: u32,
    /// Compute budget per tick in microseconds (default: the control period).
    #[arg(long, value_parser = parse_budget)]
    pub budget_us: Option<f64>,
    /// Inject a fault (repeatable): sensor-nan[@P], sensor-dropout[@P],
    /// sensor-stuck@T, noise=STD, saturate=LIMIT, blob-bitflip=N.
    #[arg(long = "fault", value_name = "KIND", value_parser = Fault::parse)]
    pub faults: Vec<Fault>,
    /// Print the whole report as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write per-tick state, action, chosen heads and kappa to a CSV file.
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
}

/// `info` arguments.
#[derive(Clone, Debug, Args)]
pub struct InfoArgs {
    /// The blob.
    #[arg(long, value_name = "FILE")]
    pub model: PathBuf,
    /// Print as JSON.
    #[arg(long)]
    pub json: bool,
}

/// A failed command, with its exit status.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum CliError {
    /// Bad arguments or input (exit 2).
    Usage(String),
    /// The loader refused the blob (exit 3).
    Refused(String),
    /// An output could not be written (exit 1).
    Io(String),
}

impl CliError {
    /// The exit status.
    pub const fn exit_code(&self) -> i32 {
        match self {
            CliError::Io(_) => 1,
            CliError::Usage(_) => 2,
            CliError::Refused(_) => 3,
        }
    }

    /// The message.
    pub fn message(&self) -> &str {
        match self {
            CliError::Usage(m) | CliError::Refused(m) | CliError::Io(m) => m,
        }
    }
}

/// Runs the command line `args` (program name first), writing the report to
/// `out` and errors to `err`; returns the exit status. Never panics on input.
pub fn run_cli<I, T>(args: I, out: &mut dyn Write, err: &mut dyn Write) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            let text = e.render().to_string();
            let _ = if e.use_stderr() {
                write!(err, "{text}")
            } else {
                write!(out, "{text}")
            };
            return e.exit_code();
        }
    };
    // A trace onto stdout itself: the report goes to stderr, after the trace.
    let (result, onto_stdout) = match &cli.command {
        Command::Run(a) => match run(a) {
            Ok(f) => {
                let text = if a.json {
                    f.report.to_json() + "\n"
                } else {
                    f.report.to_text()
                };
                (Ok(text), f.trace_onto_stdout)
            }
            Err(e) => (Err(e), false),
        },
        Command::Info(a) => (info(a), false),
    };
    let out: &mut dyn Write = if onto_stdout { err } else { out };
    match result {
        Ok(text) => match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
            Ok(()) => 0,
            Err(e) => {
                let _ = writeln!(err, "error: cannot write the report: {e}");
                1
            }
        },
        Err(e) => {
            let _ = writeln!(err, "error: {}", e.message());
            e.exit_code()
        }
    }
}

/// True if `out` names the same file as `input` (both canonicalised; `out` may
/// not exist yet, then its folder is canonicalised and its name appended).
fn same_file(out: &std::path::Path, input: &std::path::Path) -> bool {
    let canon = |p: &std::path::Path| {
        p.canonicalize().ok().or_else(|| {
            let name = p.file_name()?;
            let dir = match p.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.canonicalize().ok()?,
                _ => std::env::current_dir().ok()?,
            };
            Some(dir.join(name))
        })
    };
    matches!((canon(out), canon(input)), (Some(a), Some(b)) if a == b)
}

/// The largest blob read, 256 MiB (a board's flash holds a few MiB): a path to
/// `/dev/zero` or a wrong, huge file is refused instead of filling memory.
const BLOB_BYTES: u64 = 256 << 20;

/// Reads the blob file and applies `blob-bitflip`. Held cache-line aligned, as
/// a firmware's flash image is (`TENSOR_ALIGN`).
fn read_blob(path: &std::path::Path, bitflip: Option<u64>) -> Result<AlignedBytes, CliError> {
    let mut bytes = crate::input::read_limited(path, BLOB_BYTES, "a blob")
        .map_err(|e| CliError::Usage(format!("cannot read model {}: {e}", path.display())))?;
    if let Some(bit) = bitflip {
        flip_bit(&mut bytes, bit).map_err(CliError::Usage)?;
    }
    Ok(AlignedBytes::from(bytes))
}

fn refused(path: &std::path::Path, bitflip: Option<u64>, e: &BlobError) -> CliError {
    let why = bitflip
        .map(|b| format!(" (after blob-bitflip={b}: byte {}, bit {})", b / 8, b % 8))
        .unwrap_or_default();
    CliError::Refused(format!(
        "{}: refused by the loader{why}: {e}",
        path.display()
    ))
}

fn summary(path: &std::path::Path, bytes: &[u8], blob: &Blob<'_>) -> ModelSummary {
    let h = blob.header();
    let crc = bytes
        .get(10..14)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .unwrap_or(0);
    ModelSummary {
        path: path.display().to_string(),
        bytes: bytes.len(),
        crc32: format!("{crc:#010x}"),
        kind: h.kind.name().into(),
        env: h.env.name().into(),
        features: h.features.name().into(),
        obs_dim: h.obs_dim.into(),
        action_dim: h.action_dim.into(),
        feature_dim: h.feature_dim.into(),
        n_heads: h.n_heads.into(),
    }
}

/// The shape of a parsed blob: the one dispatch key to the typed model.
fn shape_of(blob: &Blob<'_>) -> Result<Shape, BlobError> {
    let h = blob.header();
    Shape::of(h.env, h.features).ok_or(BlobError::BadEnv {
        env: h.env,
        features: h.features,
    })
}

/// The rule a blob flies with: `rule` for a composition model, none for SAC
/// (it has one policy; `--rule` does not apply).
fn rule_for(blob: &Blob<'_>, rule: Rule) -> Option<Rule> {
    match blob.header().kind {
        ModelKind::Composition => Some(rule),
        ModelKind::Sac => None,
    }
}

/// What `run` flew: the report, and where the trace went.
#[derive(Debug)]
pub struct Flight {
    /// The report.
    pub report: Report,
    /// Whether `--trace` named this process's own stdout (`/dev/stdout`, or
    /// the file stdout is redirected to): the trace was written through
    /// stdout's descriptor, so the report belongs on stderr.
    pub trace_onto_stdout: bool,
}

/// `run`: load, fly, report.
///
/// # Errors
/// See the exit statuses in the module docs.
pub fn run(args: &RunArgs) -> Result<Flight, CliError> {
    let mut faults = FaultSet::default();
    for f in &args.faults {
        if faults.has(f.kind()) {
            return Err(CliError::Usage(format!(
                "--fault {} given twice (each kind at most once)",
                f.kind().name()
            )));
        }
        faults.add(*f);
    }
    let hold = hold_for_rate(args.rate).ok_or_else(|| {
        CliError::Usage(format!(
            "--rate {} Hz: the control rate must divide the plant's {PLANT_HZ} Hz (60, 30, 20, 15, 12, 10, 6, 5, 4, 3, 2 or 1)",
            args.rate
        ))
    })?;
    if let Some(trace) = &args.trace {
        let inputs = std::iter::once(("--model", &args.model))
            .chain(args.schedule.iter().map(|s| ("--schedule", s)));
        for (flag, input) in inputs {
            if same_file(trace, input) {
                return Err(CliError::Usage(format!(
                    "--trace {} is the file given as {flag}: refusing to overwrite an input",
                    trace.display()
                )));
            }
        }
    }
    let schedule = match &args.schedule {
        Some(p) => Some(Schedule::load(p).map_err(CliError::Usage)?),
        None => None,
    };
    let bytes = read_blob(&args.model, faults.blob_bitflip)?;
    let blob = Blob::parse(&bytes).map_err(|e| refused(&args.model, faults.blob_bitflip, &e))?;
    let ctx = RunCtx {
        args,
        faults,
        hold,
        schedule,
        model: summary(&args.model, &bytes, &blob),
    };
    let flown = shape_of(&blob).and_then(|shape| {
        with_shape!(shape, |S, A, D, Robot| fly_shape::<S, A, D, Robot>(
            &blob, &ctx
        ))
    });
    match flown {
        Ok(r) => r,
        Err(e) => Err(refused(&args.model, ctx.faults.blob_bitflip, &e)),
    }
}

struct RunCtx<'a> {
    args: &'a RunArgs,
    faults: FaultSet,
    hold: u32,
    schedule: Option<Schedule>,
    model: ModelSummary,
}

/// Loads the model for one shape (loader errors outside, flight errors inside).
#[allow(clippy::type_complexity)]
fn fly_shape<const S: usize, const A: usize, const D: usize, Rb: Robot<S, A>>(
    blob: &Blob<'_>,
    ctx: &RunCtx<'_>,
) -> Result<Result<Flight, CliError>, BlobError> {
    let a = ctx.args;
    let rule = rule_for(blob, a.rule);
    let policy = match Policy::<S, A, D>::from_blob(blob, rule) {
        Ok(p) => p,
        Err(PolicyError::Blob(e)) => return Err(e),
        Err(e) => return Ok(Err(CliError::Usage(e.to_string()))),
    };
    let config = ComposeConfig {
        reference_compat: a.reference_compat,
    };
    let mode = flown_mode(rule, a.mode);
    let info = *policy.info();
    let actor = PolicyActor::new(policy, mode, config);
    Ok(fly_actor::<S, A, D, Rb, _>(actor, &info, ctx, rule))
}

/// The mode a blob flies in: the one asked for, but SAC flies its
/// deterministic policy (the mean), as a deployment would.
fn flown_mode(rule: Option<Rule>, asked: Mode) -> Mode {
    if rule.is_some() {
        asked
    } else {
        Mode::Exploit
    }
}

fn fly_actor<
    const S: usize,
    const A: usize,
    const D: usize,
    Rb: Robot<S, A>,
    Ac: Actor<S, A, D> + Clone,
>(
    actor: Ac,
    info: &ModelInfo<D>,
    ctx: &RunCtx<'_>,
    rule: Option<Rule>,
) -> Result<Flight, CliError> {
    let a = ctx.args;
    let (plan, segments) =
        build_plan::<D>(&a.task, ctx.schedule.as_ref(), info, a.rate).map_err(CliError::Usage)?;
    if let Some(rule) = rule {
        for i in 0..plan.len() {
            if let Some((_, task)) = plan.segment(i) {
                check_rule(rule, a.reference_compat, task, i).map_err(CliError::Usage)?;
            }
        }
    }
    let map = FeatureMap::new(info.env, info.features)
        .map_err(|e| CliError::Refused(format!("{}: {e}", a.model.display())))?;
    if map.dim() != D {
        return Err(CliError::Refused(format!(
            "{}: feature map of {}/{} has {} features, the model {D}",
            a.model.display(),
            info.env,
            info.features,
            map.dim()
        )));
    }
    check_flyable::<S, A, D, Rb, Ac>(&actor, &plan, &segments, &map, a.seed)?;
    let mut controller = Controller::<S, A, D, Ac>::new(actor, plan, onboard_rng(a.seed))
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let cfg = SimConfig {
        episodes: a.episodes,
        seed: a.seed,
        hold: ctx.hold,
        faults: ctx.faults.clone(),
    };
    // An error return drops `trace` uncommitted, which removes its temporary:
    // no half-written trace is left behind, whatever stopped the run.
    let (log, trace) = match &a.trace {
        Some(path) => {
            let io = |e: std::io::Error| CliError::Io(format!("trace {}: {e}", path.display()));
            let mut trace = TraceFile::create(path).map_err(io)?;
            let file: File = trace.take().map_err(io)?;
            let mut tw = TraceWriter::new::<S, A, D>(BufWriter::new(file)).map_err(io)?;
            let log =
                fly_sampled::<S, A, D, Rb, _, _>(&mut controller, &map, &cfg, |r| tw.write(r))
                    .map_err(io)?;
            drop(tw.finish().map_err(io)?);
            (log, Some((trace, io)))
        }
        None => {
            let done =
                fly_sampled::<S, A, D, Rb, _, Infallible>(&mut controller, &map, &cfg, |_| Ok(()));
            match done {
                Ok(log) => (log, None),
                Err(never) => match never {},
            }
        }
    };
    check_returns(&log, &segments)?;
    check_composed(&log, &ctx.faults)?;
    let trace_onto_stdout = trace.as_ref().is_some_and(|(t, _)| t.onto_stdout());
    if let Some((trace, io)) = trace {
        trace.commit().map_err(io)?;
    }
    // What was flown, not what was asked: SAC has one mode and no
    // reference-compatible composition.
    let config = RunConfig {
        policy: rule.map_or("sac", |r| r.name()).into(),
        mode: match flown_mode(rule, a.mode) {
            Mode::Exploit => "exploit",
            Mode::Explore => "explore",
        }
        .into(),
        reference_compat: a.reference_compat && rule.is_some(),
        task: a.task.trim().into(),
        schedule: a.schedule.as_ref().map(|p| p.display().to_string()),
        episodes: a.episodes,
        seed: a.seed,
        rate_hz: a.rate,
        plant_hz: PLANT_HZ,
        hold_steps: ctx.hold,
        budget_us: a.budget_us.unwrap_or(1e6 / f64::from(a.rate)),
        faults: ctx.faults.faults().iter().map(Fault::spec).collect(),
    };
    Ok(Flight {
        report: Report::build(ctx.model.clone(), config, &segments, &log),
        trace_onto_stdout,
    })
}

/// Refuses, before flying, a task the loop could only fly as safe actions: every
/// weight vector of every plan segment (both of a mixture's) gets one on-board
/// tick on the first episode's robot at its reset, through the controller the
/// loop runs, and the vector that tick acts under also has the reward of its
/// first plant step checked. For that vector this is the flight's own first
/// tick (fault-free), so it refuses nothing that tick would have flown; for the
/// others, `Psi . w` overflowing f32 takes weights near 1e38 / |Psi|, which
/// overflow on every tick, so a task failing every tick cannot get through.
fn check_flyable<const S: usize, const A: usize, const D: usize, Rb, Ac>(
    actor: &Ac,
    plan: &TaskPlan<D>,
    segments: &[SegmentInfo],
    map: &FeatureMap,
    seed: u64,
) -> Result<(), CliError>
where
    Rb: Robot<S, A>,
    Ac: Actor<S, A, D> + Clone,
{
    let robot = Rb::sampled(&mut plant_rng(seed));
    let first = plan.select(0, &robot.observe());
    let first_k = usize::from(first.phase == Phase::Hov);
    for (i, seg) in segments.iter().enumerate().take(plan.len()) {
        let Some((_, task)) = plan.segment(i) else {
            continue;
        };
        let mixture = matches!(task, TaskSpec::Mixture(_));
        for (k, w) in task.weight_vectors().into_iter().enumerate() {
            let Some(w) = w else { continue };
            let score = i == first.segment && k == first_k && first.phase != Phase::Unknown;
            if let Err(e) =
                probe_weights::<S, A, D, Rb, Ac>(actor.clone(), &robot, map, w, seed, score)
            {
                return Err(unflyable(seg, mixture, k, w, &e));
            }
        }
    }
    Ok(())
}

fn unflyable<const D: usize>(
    seg: &SegmentInfo,
    mixture: bool,
    k: usize,
    w: &[f32; D],
    e: &ProbeError,
) -> CliError {
    use sfcomp_core::{ComposeError, Stage};
    // The policy's and the SFs' networks do not read w: no task flies them.
    if let ProbeError::Safe(crate::onboard::SafeReason::Compose(ComposeError::NonFinite {
        stage: Stage::Policy | Stage::Psi,
    })) = e
    {
        return CliError::Usage(format!(
            "{} cannot be flown: on the first tick, on the first episode's robot at reset: {e}; \
             no task can fly this blob: train or export it again",
            seg.origin
        ));
    }
    let preset = match (seg.label.as_str(), mixture, k) {
        (_, true, 0) | ("nav", false, _) => Some("eval_nav"),
        (_, true, _) | ("hov", false, _) => Some("eval_hov"),
        ("train", false, _) => Some("train"),
        _ => None,
    };
    let what = match (mixture, k) {
        (true, 0) => "its nav weights",
        (true, _) => "its hover weights",
        _ => "its weights",
    };
    let list = weights_text(w);
    let advice = match preset {
        Some(p) => format!(
            "; the blob's {p} preset is unusable: fly another task (--task w=..., or a schedule), or export the blob again"
        ),
        None => String::new(),
    };
    CliError::Usage(format!(
        "{} cannot be flown: {what} w={list} fail on the first tick, on the first episode's robot at reset: {e}{advice}",
        seg.origin
    ))
}

/// The last guard of the report: a return that overflowed (a reward
/// `phi(s') . w` beyond f32 somewhere in the flight) is refused, naming the
/// episode and the segment, instead of being printed as `inf` or `null`.
fn check_returns(log: &FlightLog, segments: &[SegmentInfo]) -> Result<(), CliError> {
    for e in &log.episodes {
        let bad_segment = e.segment_returns.iter().position(|r| !r.is_finite());
        if e.ret.is_finite() && bad_segment.is_none() {
            continue;
        }
        let seg = bad_segment.and_then(|i| segments.get(i));
        let under = seg.map_or_else(String::new, |s| {
            format!(" under {} ({})", s.origin, s.description)
        });
        return Err(CliError::Usage(format!(
            "episode {}: the return{under} is not finite: the reward phi(s') . w overflowed (task weights too large: scale w down)",
            e.index
        )));
    }
    Ok(())
}

/// With no fault injected, a tick the actor refuses can only come from the
/// task: weights that overflow the composition at states the first tick's check
/// did not see. The safe action it flies instead is the fault handling, not a
/// flight of the task, so such a run is refused rather than reported.
fn check_composed(log: &FlightLog, faults: &FaultSet) -> Result<(), CliError> {
    let c = log.onboard;
    if !faults.faults().is_empty() || c.compose_errors == 0 {
        return Ok(());
    }
    Err(CliError::Usage(format!(
        "the composition failed on {} of {} control ticks with no fault injected (q not finite at some states: the task weights are too large): scale w down",
        c.compose_errors, c.ticks
    )))
}

fn check_shape<const S: usize, const A: usize, const D: usize>(
    blob: &Blob<'_>,
) -> Result<(), BlobError> {
    match Policy::<S, A, D>::from_blob(blob, rule_for(blob, Rule::SfGpi)) {
        Ok(_) => Ok(()),
        Err(PolicyError::Blob(e)) => Err(e),
        // Unreachable: the rule was chosen to fit the model's kind.
        Err(_) => Ok(()),
    }
}

/// `info`: validate and describe a blob.
///
/// # Errors
/// Unreadable file (exit 2) or refused blob (exit 3).
pub fn info(args: &InfoArgs) -> Result<String, CliError> {
    let bytes = read_blob(&args.model, None)?;
    let blob = Blob::parse(&bytes).map_err(|e| refused(&args.model, None, &e))?;
    shape_of(&blob)
        .and_then(|shape| with_shape!(shape, |S, A, D, Robot| check_shape::<S, A, D>(&blob)))
        .map_err(|e| refused(&args.model, None, &e))?;
    let m = summary(&args.model, &bytes, &blob);
    let t = &blob.header().tasks;
    if args.json {
        let v = serde_json::json!({
            "model": m,
            "tensors": blob.header().tensors.len(),
            "networks": blob.header().arch,
            "tasks": {
                "train": t.train.as_slice(),
                "eval_nav": t.eval_nav.as_slice(),
                "eval_hov": t.eval_hov.as_slice(),
                "switch_distance": t.switch_distance,
            },
        });
        return Ok(serde_json::to_string_pretty(&v).unwrap_or_default() + "\n");
    }
    Ok(format!(
        "{}: {}, {} tensors, {} bytes, crc32 {}\n  train    w = {:?}\n  eval nav w = {:?}\n  eval hov w = {:?}\n  mixture switch at {} m\n  networks: {}\n",
        m.path,
        m.shape_text(),
        blob.header().tensors.len(),
        m.bytes,
        m.crc32,
        t.train.as_slice(),
        t.eval_nav.as_slice(),
        t.eval_hov.as_slice(),
        t.switch_distance,
        blob.header().arch
    ))
}
