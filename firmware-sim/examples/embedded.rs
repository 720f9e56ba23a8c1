//! The firmware deployment path: the blob is part of the program image
//! (`include_bytes!`, i.e. flash on a microcontroller), validated in place at
//! boot (magic, version, CRC-32, tensor table, finite weights) and read in
//! place by the networks: no file system, no heap, no copy.
//!
//! ```text
//! cargo run --release -p sfcomp-firmware-sim --example embedded [EPISODES]
//! SFCOMP_FIRMWARE_BLOB=/path/to/pm2d_regular.sfc cargo run --release -p sfcomp-firmware-sim --example embedded
//! ```
//!
//! Without `SFCOMP_FIRMWARE_BLOB` the committed `assets/pm2d_regular.sfc` (the
//! golden Pointmass2D/regular weights) is embedded, see `build.rs`. Like a real
//! firmware image this program is built for ONE robot and model shape
//! (Pointmass2D, regular features: S = 7, A = 2, d = 6); another blob is
//! refused at boot with the loader's error.
//!
//! Everything from `boot` to the end of `fly` uses only `core`, `sfcomp-core` and
//! the on-board module; `main` prints the result with std.

use sfcomp_core::compose::{ComposeConfig, Mode, Rule};
use sfcomp_core::env::{Pointmass2d, Robot};
use sfcomp_core::rng::seeded;
use sfcomp_core::task::{goal_distance, success, FeatureMap, TaskError};
use sfcomp_core::{Policy, PolicyError};
use sfcomp_firmware_sim::onboard::{Controller, PlanError, PolicyActor, TaskPlan, TaskSpec};

/// `include_bytes!` alone places the bytes at any address; this wrapper puts
/// them on a 64-byte boundary, so the blob's tensors (64-byte aligned within
/// it, docs/blob-format.md) start on cache lines on cores that have them.
#[repr(C, align(64))]
struct Aligned<T: ?Sized>(T);

/// The model, in the image.
static BLOB: &Aligned<[u8]> = &Aligned(*include_bytes!(env!("SFCOMP_EMBEDDED_BLOB")));

type Firmware = Controller<7, 2, 6, PolicyActor<'static, 7, 2, 6>>;

enum BootError {
    Model(PolicyError),
    Task(TaskError),
    Plan(PlanError),
}

/// Boot: validate the embedded blob, set up the mixture task and DAC-GPI.
fn boot() -> Result<Firmware, BootError> {
    let policy = Policy::from_bytes(&BLOB.0, Some(Rule::DacGpi)).map_err(BootError::Model)?;
    let info = policy.info();
    let task = TaskSpec::Mixture(info.mixture().map_err(BootError::Task)?);
    let plan = TaskPlan::new(info.env, task).map_err(BootError::Plan)?;
    let actor = PolicyActor::new(policy, Mode::Exploit, ComposeConfig::default());
    Controller::new(actor, plan, seeded(1)).map_err(BootError::Plan)
}

/// One episode: the firmware's main loop against the plant model.
struct Flight {
    ret: f32,
    within_1m: u32,
    steps: u32,
    final_distance: f32,
}

fn fly(fw: &mut Firmware, plant: &mut Pointmass2d) -> Flight {
    let features = fw.plan().env();
    let map = match FeatureMap::new(features, fw.actor().agent.policy.info().features) {
        Ok(m) => m,
        Err(_) => {
            return Flight {
                ret: f32::NAN,
                within_1m: 0,
                steps: 0,
                final_distance: f32::NAN,
            }
        }
    };
    fw.start_episode();
    let mut f = Flight {
        ret: 0.0,
        within_1m: 0,
        steps: 0,
        final_distance: 0.0,
    };
    loop {
        let reading: [f32; 7] = plant.observe(); // sense
        let command = fw.tick(&reading); // observe -> compose
        let outcome = plant.step(&command.action); // actuate (always finite)
        let after = plant.observe();
        f.ret += map.reward(&after, &command.selection.w).unwrap_or(0.0);
        f.within_1m += success(features, &after).unwrap_or(0.0) as u32;
        f.steps += 1;
        f.final_distance = goal_distance(features, &after).unwrap_or(f32::NAN);
        if !matches!(outcome, Ok(o) if !o.is_done()) {
            return f;
        }
    }
}

fn main() {
    let episodes: u32 = match std::env::args().nth(1).map(|a| a.parse()) {
        None => 3,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("usage: embedded [EPISODES > 0]");
            std::process::exit(2);
        }
    };
    let mut fw = match boot() {
        Ok(fw) => fw,
        Err(BootError::Model(e)) => {
            eprintln!("embedded blob refused at boot: {e}");
            std::process::exit(3);
        }
        Err(BootError::Task(e)) => {
            eprintln!("embedded blob's mixture task refused at boot: {e}");
            std::process::exit(3);
        }
        Err(BootError::Plan(e)) => {
            eprintln!("embedded task plan refused at boot: {e}");
            std::process::exit(3);
        }
    };
    println!(
        "embedded blob: {} bytes, {}/{} DAC-GPI on the mixture task",
        BLOB.0.len(),
        fw.actor().agent.policy.info().env,
        fw.actor().agent.policy.info().features
    );
    let mut rng = seeded(0);
    for ep in 0..episodes {
        let mut plant = Pointmass2d::sampled(&mut rng);
        let f = fly(&mut fw, &mut plant);
        println!(
            "episode {ep}: return {:.2}, success {:.3}, final distance {:.2} m, {} steps",
            f.ret,
            f.within_1m as f32 / f.steps.max(1) as f32,
            f.final_distance,
            f.steps
        );
    }
    let c = fw.counters();
    println!(
        "{} ticks, {} safe action(s), {} composition error(s)",
        c.ticks, c.safe_actions, c.compose_errors
    );
}
