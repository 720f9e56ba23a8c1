//! The closed-loop run that the Cortex-M4F image flies and the host replays.
//!
//! This file is compiled twice: into the firmware (`src/main.rs`, target
//! thumbv7em-none-eabihf) and into the host program
//! `firmware-sim/examples/m4_reference.rs` (`#[path]` include), so both sides run the
//! very same sequence of core calls and print the very same `R` lines; only the
//! target the core was compiled for differs. `scripts/qemu-m4.sh` compares them.
//!
//! At boot both flash slots are validated and one is chosen
//! ([`sfcomp_firmware_sim::slots::boot`]: the core's slot layout and A/B rule,
//! the core's loader, the shapes this firmware flies); the choice and its
//! reason are printed. Without a valid slot the firmware stays in safe mode
//! (zero command). Otherwise, for each rule (SF-GPI, MSF, DAC, DAC-GPI) a robot
//! of the chosen model's plant is drawn from a fixed seed (the same start for
//! every rule) and flown for `steps` control steps by firmware-sim's on-board
//! [`Controller`],
//! as it is: its tick checks the reading, selects the blob's mixture task
//! (`eval_nav` farther than `switch_distance` from the goal, else `eval_hov`),
//! acts through the core's policy in exploit mode and checks the command. One
//! control step, the region the instruction counter measures, is one
//! [`Controller::tick`].
//!
//! Output, one record per line:
//! - `M <label>`: a measured region follows; the k-th `M` line belongs to the
//!   k-th count of the QEMU instruction-count plugin.
//! - `R <shape> <rule> <t> task <nav|hov> obs <hex...> act <hex...>`: the
//!   observation fed to and the action returned by step `t`, as the bits of
//!   each `f32` (exact).
//! - `B <line>`: the boot decision, e.g. `B flying slot A (generation 2): newer
//!   than slot B (generation 1)` or `B safe mode: slot A refused: ...`.
//! - `S <shape> <rule> <bytes>`: peak stack use while flying that rule (firmware only).
//! - `I ...`: information for people.

use core::fmt::{self, Write};

use sfcomp_core::compose::{ComposeConfig, Mode, Rule};
use sfcomp_core::env::{EnvError, Pointer2d, Pointmass2d, Robot};
use sfcomp_core::nets::CompositionModel;
use sfcomp_core::task::{goal_distance, TaskError};
use sfcomp_core::Policy;
use sfcomp_firmware_sim::onboard::{
    Controller, PlanError, PolicyActor, SafeReason, TaskPlan, TaskSpec,
};
use sfcomp_firmware_sim::slots::{self, Flyable};

/// The rules measured, in report order.
pub const RULES: [Rule; 4] = [Rule::SfGpi, Rule::Msf, Rule::Dac, Rule::DacGpi];

/// Control steps flown per rule and shape unless told otherwise.
pub const DEFAULT_STEPS: usize = 20;

/// Seed of the plant's initial state (and of the composer's generator, unused in exploit mode).
pub const SEED: u64 = 0x5FC0_4D34;

/// Hooks around the measured regions (no-ops on the host).
pub trait Probe {
    /// Right before a measured region.
    fn begin(&mut self);
    /// Right after a measured region.
    fn end(&mut self);
    /// A new stack measurement starts here.
    fn stack_reset(&mut self);
    /// Peak stack use in bytes since the last [`Probe::stack_reset`], if measured.
    fn stack_peak(&mut self) -> Option<usize>;
}

/// The board's two flash slots (each the whole partition).
#[derive(Clone, Copy)]
pub struct Slots<'a> {
    /// Slot A.
    pub a: &'a [u8],
    /// Slot B.
    pub b: &'a [u8],
}

/// How the run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// A slot was valid and every rule was flown with it.
    Flown,
    /// Neither slot was valid: zero command, nothing flown.
    SafeMode,
}

/// Why the run stopped.
#[derive(Debug)]
pub enum Error {
    /// The blob's mixture task or the task plan was refused.
    Task(&'static str, TaskError),
    /// The controller refused the plan.
    Plan(&'static str, PlanError),
    /// The controller commanded its safe action (it never should here).
    Safe(&'static str, Rule, usize, SafeReason),
    /// The plant refused an action.
    Env(&'static str, Rule, usize, EnvError),
    /// Writing the report failed.
    Write,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Task(shape, e) => write!(f, "blob {shape}: mixture task: {e}"),
            Error::Plan(shape, e) => write!(f, "blob {shape}: task plan: {e}"),
            Error::Safe(shape, rule, t, why) => {
                write!(f, "{shape} {} step {t}: safe action ({why:?})", rule.name())
            }
            Error::Env(shape, rule, t, e) => write!(f, "{shape} {} step {t}: {e}", rule.name()),
            Error::Write => write!(f, "cannot write the report"),
        }
    }
}

impl From<fmt::Error> for Error {
    fn from(_: fmt::Error) -> Self {
        Error::Write
    }
}

/// Runs everything: a calibration region, the boot decision, then every rule
/// with the chosen model.
pub fn run<W: Write, P: Probe>(
    out: &mut W,
    probe: &mut P,
    slots: Slots<'_>,
    steps: usize,
) -> Result<Outcome, Error> {
    writeln!(out, "I steps per rule: {steps}")?;
    // An empty region: the cost of the markers themselves, subtracted by the script.
    writeln!(out, "M calib")?;
    probe.begin();
    probe.end();
    writeln!(out, "M boot")?;
    probe.begin();
    let boot = slots::boot(slots.a, slots.b);
    probe.end();
    writeln!(out, "B {}", boot.report())?;
    let Some((slot, generation, model)) = boot.flown() else {
        writeln!(out, "I safe mode: zero command, nothing flown")?;
        return Ok(Outcome::SafeMode);
    };
    writeln!(
        out,
        "I slot {} generation {generation}: {}",
        slot.name(),
        model.name()
    )?;
    match model {
        Flyable::Pointmass2d(m) => {
            shape::<Pointmass2d, W, P, 7, 2, 6>(out, probe, "pm2d", m, steps)?
        }
        Flyable::Pointer2d(m) => shape::<Pointer2d, W, P, 10, 2, 5>(out, probe, "ptr2d", m, steps)?,
    }
    writeln!(out, "I done")?;
    Ok(Outcome::Flown)
}

fn shape<Rb, W, P, const S: usize, const A: usize, const D: usize>(
    out: &mut W,
    probe: &mut P,
    name: &'static str,
    model: &CompositionModel<'_, S, A, D>,
    steps: usize,
) -> Result<(), Error>
where
    Rb: Robot<S, A>,
    W: Write,
    P: Probe,
{
    writeln!(
        out,
        "I blob {name}: {} S={S} A={A} D={D}",
        model.info.env.name()
    )?;
    for rule in RULES {
        probe.stack_reset();
        fly::<Rb, W, P, S, A, D>(out, probe, name, model, rule, steps)?;
        if let Some(bytes) = probe.stack_peak() {
            writeln!(out, "S {name} {} {bytes}", rule.name())?;
        }
    }
    Ok(())
}

fn fly<Rb, W, P, const S: usize, const A: usize, const D: usize>(
    out: &mut W,
    probe: &mut P,
    name: &'static str,
    model: &CompositionModel<'_, S, A, D>,
    rule: Rule,
    steps: usize,
) -> Result<(), Error>
where
    Rb: Robot<S, A>,
    W: Write,
    P: Probe,
{
    let mut rng = sfcomp_core::rng::seeded(SEED);
    let mut robot = Rb::sampled(&mut rng);
    let task = model.info.mixture().map_err(|e| Error::Task(name, e))?;
    let plan = TaskPlan::new(Rb::ENV, TaskSpec::Mixture(task)).map_err(|e| Error::Plan(name, e))?;
    let policy = Policy::Composition {
        model: *model,
        rule,
    };
    let actor = PolicyActor::new(policy, Mode::Exploit, ComposeConfig::default());
    // Exploit mode draws nothing from the controller's generator.
    let mut ctl = Controller::<S, A, D, _>::new(actor, plan, sfcomp_core::rng::seeded(SEED))
        .map_err(|e| Error::Plan(name, e))?;
    ctl.start_episode();
    let start = goal_distance(Rb::ENV, &robot.observe()).unwrap_or(f32::NAN);
    let mut episodes = 1u32;
    for t in 0..steps {
        let obs = robot.observe();
        writeln!(out, "M step {name} {} {t}", rule.name())?;
        probe.begin();
        let command = ctl.tick(&obs);
        probe.end();
        if let Some(why) = command.safe {
            return Err(Error::Safe(name, rule, t, why));
        }
        let action = command.action;
        let phase = command.selection.phase.name();
        write!(out, "R {name} {} {t} task {phase} obs", rule.name())?;
        for v in obs {
            write!(out, " {:08x}", v.to_bits())?;
        }
        write!(out, " act")?;
        for v in action {
            write!(out, " {:08x}", v.to_bits())?;
        }
        writeln!(out)?;
        let outcome = robot
            .step(&action)
            .map_err(|e| Error::Env(name, rule, t, e))?;
        if outcome.is_done() {
            robot.reset(&mut rng);
            ctl.start_episode();
            episodes += 1;
        }
    }
    let end = goal_distance(Rb::ENV, &robot.observe()).unwrap_or(f32::NAN);
    // Millimetres as integers: no float formatting in the image.
    writeln!(
        out,
        "I {name} {}: {steps} steps, {episodes} episode(s), goal distance {} mm -> {} mm",
        rule.name(),
        (start * 1000.0) as i32,
        (end * 1000.0) as i32
    )?;
    Ok(())
}
