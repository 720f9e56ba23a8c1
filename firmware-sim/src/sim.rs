//! The plant loop (host side): the core's robot model as the plant, the
//! on-board [`Controller`] as the firmware, faults in between, a timer around
//! every tick, and the bookkeeping of each episode.
//!
//! One control tick, at `rate_hz` = 60 / `hold` (simulated time):
//!
//! ```text
//! truth = robot.observe()                   plant state, exact
//! reading = sensor path (faults)(truth)     what the firmware sees
//! command = controller.tick(reading)        timed with std::time::Instant
//! applied = actuator path (saturate)(command)
//! repeat hold times: robot.step(applied)    plant steps of 1/60 s (zero-order hold)
//! ```
//!
//! Bookkeeping uses the truth, never the reading: the reward of a plant step
//! into `s'` is `phi(s') . w`, with `w` the plan's weights for the tick's TRUE
//! observation (so a mixture task scores by the true goal distance even when a
//! faulty sensor fooled the firmware); success is `||dp|| < 1 m` after the step.
//! An episode ends after 500 plant steps (timeout) or when the robot breaks its
//! termination rule (failure: too far from the goal, spinning too fast).
//!
//! Random streams (all from `--seed`): the plant's resets draw from
//! [`plant_rng`], the firmware's composition from [`onboard_rng`], the faults
//! from [`fault_rng`]; enabling a fault therefore never changes the episodes
//! the robot is given.

use std::time::Instant;

use sfcomp_core::env::{Robot, StepOutcome, DT, EPISODE_STEPS};
use sfcomp_core::rng::{seeded, DefaultRng};
use sfcomp_core::task::{goal_distance, success, FeatureMap};

use crate::faults::{actuate, FaultCounts, FaultSet, SensorPath};
use crate::onboard::{
    safe_action, Actor, Command, Controller, OnboardCounters, PlanError, SafeReason, TaskPlan,
    TaskSpec,
};

/// Plant rate (Hz): the robot models step 1/60 s.
pub const PLANT_HZ: u32 = 60;

/// The plant's reset stream: `seeded(seed)`.
pub fn plant_rng(seed: u64) -> DefaultRng {
    seeded(seed)
}

/// The firmware's stream (exploration samples): `seeded(seed ^ 0x0B0A_4D00_0000_0001)`.
pub fn onboard_rng(seed: u64) -> DefaultRng {
    seeded(seed ^ 0x0B0A_4D00_0000_0001)
}

/// The fault injection stream: `seeded(seed ^ 0xFA17_0000_0000_0002)`.
pub fn fault_rng(seed: u64) -> DefaultRng {
    seeded(seed ^ 0xFA17_0000_0000_0002)
}

/// Plant steps per control tick for a control rate, if the rate divides 60 Hz.
pub fn hold_for_rate(rate_hz: u32) -> Option<u32> {
    ((1..=PLANT_HZ).contains(&rate_hz) && PLANT_HZ.is_multiple_of(rate_hz))
        .then(|| PLANT_HZ / rate_hz)
}

/// Settings of a flight.
#[derive(Clone, Debug)]
pub struct SimConfig {
    /// Episodes to fly.
    pub episodes: u32,
    /// Seed of the plant, firmware and fault streams.
    pub seed: u64,
    /// Plant steps per control tick (60 / rate).
    pub hold: u32,
    /// Faults to inject.
    pub faults: FaultSet,
}

/// What happened in one tick, for traces and tests.
#[derive(Clone, Copy, Debug)]
pub struct StepRecord<const S: usize, const A: usize, const D: usize> {
    /// Episode index.
    pub episode: u32,
    /// Tick index within the episode.
    pub tick: u32,
    /// Simulated time at the tick (s since episode start).
    pub time_s: f64,
    /// The true observation at the tick.
    pub truth: [f32; S],
    /// The reading the firmware got.
    pub reading: [f32; S],
    /// The firmware's output.
    pub command: Command<A, D>,
    /// What reached the plant (after the actuator path).
    pub applied: [f32; A],
    /// Plan segment by the true observation (bookkeeping).
    pub truth_segment: usize,
    /// Task weights by the true observation (bookkeeping).
    pub truth_w: [f32; D],
    /// Reward of the plant steps of this tick under `truth_w`.
    pub reward: f32,
    /// Goal distance after the tick's plant steps (m).
    pub distance: f32,
    /// Plant steps taken in this tick (`hold`, fewer if the episode ended).
    pub plant_steps: u32,
    /// How the last plant step ended.
    pub outcome: StepOutcome,
    /// Wall-clock time of `controller.tick` (ns).
    pub compute_ns: u64,
}

/// Bookkeeping of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeStats {
    /// Episode index.
    pub index: u32,
    /// Sum of the rewards of every plant step.
    pub ret: f64,
    /// Plant steps that ended within 1 m of the goal.
    pub success_steps: u32,
    /// Plant steps flown.
    pub steps: u32,
    /// Control ticks flown.
    pub ticks: u32,
    /// Goal distance at the end (m).
    pub final_distance: f32,
    /// Timeout or failure.
    pub outcome: StepOutcome,
    /// Return per plan segment (0 for a segment the episode did not reach).
    pub segment_returns: Vec<f64>,
    /// Plant steps per plan segment.
    pub segment_steps: Vec<u32>,
    /// Safe actions commanded in this episode.
    pub safe_actions: u64,
}

impl EpisodeStats {
    /// Fraction of the plant steps flown that ended within 1 m of the goal.
    pub fn success_fraction(&self) -> f64 {
        if self.steps == 0 {
            0.0
        } else {
            f64::from(self.success_steps) / f64::from(self.steps)
        }
    }
}

/// Everything a flight measured.
#[derive(Clone, Debug)]
pub struct FlightLog {
    /// Per episode.
    pub episodes: Vec<EpisodeStats>,
    /// Compute time of every tick (ns), in order.
    pub tick_ns: Vec<u64>,
    /// Injected faults.
    pub faults: FaultCounts,
    /// On-board counters.
    pub onboard: OnboardCounters,
}

/// Flies `cfg.episodes` episodes. `start` gives each episode's robot (by default
/// `Rb::sampled(rng)` from the plant stream, see [`fly_sampled`]); `observe` sees
/// every tick (trace writer, tests) and may stop the flight with an error.
///
/// # Errors
/// Only what `observe` returns.
pub fn fly<const S: usize, const A: usize, const D: usize, Rb, Ac, E>(
    controller: &mut Controller<S, A, D, Ac>,
    features: &FeatureMap,
    cfg: &SimConfig,
    mut start: impl FnMut(u32, &mut DefaultRng) -> Rb,
    mut observe: impl FnMut(&StepRecord<S, A, D>) -> Result<(), E>,
) -> Result<FlightLog, E>
where
    Rb: Robot<S, A>,
    Ac: Actor<S, A, D>,
{
    let env = features.env();
    let hold = cfg.hold.max(1);
    let ticks_per_episode = EPISODE_STEPS.div_ceil(hold);
    let mut plant = plant_rng(cfg.seed);
    let mut frng = fault_rng(cfg.seed);
    let mut counts = FaultCounts::default();
    let mut sensor = SensorPath::<S>::default();
    let mut tick_ns = Vec::with_capacity(cfg.episodes as usize * ticks_per_episode as usize);
    let mut episodes = Vec::with_capacity(cfg.episodes as usize);
    let n_segments = controller.plan().len();
    for episode in 0..cfg.episodes {
        let mut robot = start(episode, &mut plant);
        controller.start_episode();
        sensor.start_episode();
        let safe_before = controller.counters().safe_actions;
        let mut obs = robot.observe();
        let mut stats = EpisodeStats {
            index: episode,
            ret: 0.0,
            success_steps: 0,
            steps: 0,
            ticks: 0,
            final_distance: goal_distance(env, &obs).unwrap_or(f32::NAN),
            outcome: StepOutcome::Running,
            segment_returns: vec![0.0; n_segments],
            segment_steps: vec![0; n_segments],
            safe_actions: 0,
        };
        let mut tick = 0u32;
        loop {
            let time_s = f64::from(stats.steps) * f64::from(DT);
            let truth = obs;
            let reading = sensor.read(&cfg.faults, &truth, time_s, &mut frng, &mut counts);
            let t0 = Instant::now();
            let command = controller.tick(&reading);
            let compute_ns = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
            tick_ns.push(compute_ns);
            let applied = actuate(&cfg.faults, &command.action, &mut counts);
            let truth_sel = controller.plan().select(tick, &truth);
            let mut reward = 0.0f32;
            let mut plant_steps = 0;
            let mut outcome = StepOutcome::Running;
            for _ in 0..hold {
                // `applied` is finite by construction (the controller's contract);
                // should the plant still refuse it, it gets the safe action.
                outcome = match robot.step(&applied) {
                    Ok(o) => o,
                    Err(_) => robot.step(&safe_action()).unwrap_or(StepOutcome::Failure),
                };
                obs = robot.observe();
                let r = features.reward(&obs, &truth_sel.w).unwrap_or(f32::NAN);
                reward += r;
                stats.ret += f64::from(r);
                let s = success(env, &obs).unwrap_or(0.0);
                stats.success_steps += u32::from(s > 0.5);
                stats.steps += 1;
                plant_steps += 1;
                if let Some(seg) = stats.segment_returns.get_mut(truth_sel.segment) {
                    *seg += f64::from(r);
                }
                if let Some(seg) = stats.segment_steps.get_mut(truth_sel.segment) {
                    *seg += 1;
                }
                if outcome.is_done() {
                    break;
                }
            }
            let distance = goal_distance(env, &obs).unwrap_or(f32::NAN);
            stats.ticks += 1;
            observe(&StepRecord {
                episode,
                tick,
                time_s,
                truth,
                reading,
                command,
                applied,
                truth_segment: truth_sel.segment,
                truth_w: truth_sel.w,
                reward,
                distance,
                plant_steps,
                outcome,
                compute_ns,
            })?;
            tick += 1;
            if outcome.is_done() {
                stats.outcome = outcome;
                stats.final_distance = distance;
                break;
            }
        }
        stats.safe_actions = controller.counters().safe_actions - safe_before;
        episodes.push(stats);
    }
    Ok(FlightLog {
        episodes,
        tick_ns,
        faults: counts,
        onboard: *controller.counters(),
    })
}

/// [`fly`] with every episode's robot drawn by `Rb::sampled` from the plant stream.
///
/// # Errors
/// Only what `observe` returns.
pub fn fly_sampled<const S: usize, const A: usize, const D: usize, Rb, Ac, E>(
    controller: &mut Controller<S, A, D, Ac>,
    features: &FeatureMap,
    cfg: &SimConfig,
    observe: impl FnMut(&StepRecord<S, A, D>) -> Result<(), E>,
) -> Result<FlightLog, E>
where
    Rb: Robot<S, A>,
    Ac: Actor<S, A, D>,
{
    fly(
        controller,
        features,
        cfg,
        |_, rng| Rb::sampled(rng),
        observe,
    )
}

/// Why [`probe_weights`] found a weight vector that cannot be flown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ProbeError {
    /// The one-segment plan of the weights was refused.
    Plan(PlanError),
    /// The on-board tick commanded the safe action.
    Safe(SafeReason),
    /// The reward of the first plant step is not finite.
    Reward(f32),
}

impl std::fmt::Display for ProbeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProbeError::Plan(e) => write!(f, "{e}"),
            ProbeError::Safe(SafeReason::Compose(e)) => write!(f, "{e}"),
            ProbeError::Safe(SafeReason::NonFiniteCommand) => {
                write!(f, "the composed action is not finite (scale w down)")
            }
            ProbeError::Safe(SafeReason::NonFiniteReading { index }) => {
                write!(f, "reading component {index} is not finite")
            }
            ProbeError::Reward(r) => write!(
                f,
                "the reward phi(s') . w of the first plant step is {r} (task weights too large: scale w down)"
            ),
        }
    }
}

impl std::error::Error for ProbeError {}

/// One on-board tick of weights `w` on `robot` (the first episode's, fresh from
/// its reset): the very controller the loop runs, with a one-segment plan, the
/// true observation as its reading and the firmware stream of `seed`. With
/// `score`, also the reward of the plant step that follows.
///
/// A task that fails here fails on the flight's first tick, and a composition
/// that overflows (`Psi . w` beyond f32) does so on every tick, so the loop
/// would fly nothing but safe actions; refusing up front says so instead.
///
/// # Errors
/// What made the tick or the reward unusable.
pub fn probe_weights<const S: usize, const A: usize, const D: usize, Rb, Ac>(
    actor: Ac,
    robot: &Rb,
    features: &FeatureMap,
    w: &[f32; D],
    seed: u64,
    score: bool,
) -> Result<(), ProbeError>
where
    Rb: Robot<S, A>,
    Ac: Actor<S, A, D>,
{
    let plan = TaskPlan::new(features.env(), TaskSpec::Fixed(*w)).map_err(ProbeError::Plan)?;
    let mut controller =
        Controller::<S, A, D, Ac>::new(actor, plan, onboard_rng(seed)).map_err(ProbeError::Plan)?;
    controller.start_episode();
    let obs = robot.observe();
    let command = controller.tick(&obs);
    if let Some(reason) = command.safe {
        return Err(ProbeError::Safe(reason));
    }
    if score {
        let mut next = robot.clone();
        if next.step(&command.action).is_err() {
            let _ = next.step(&safe_action());
        }
        let r = features.reward(&next.observe(), w).unwrap_or(f32::NAN);
        if !r.is_finite() {
            return Err(ProbeError::Reward(r));
        }
    }
    Ok(())
}

/// Min / median / p99 / max / mean of tick compute times, in microseconds.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TimingStats {
    /// Fastest tick.
    pub min: f64,
    /// Median (lower median for an even count).
    pub median: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Slowest tick.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

impl TimingStats {
    /// Statistics of `ns` (zeros for no samples).
    pub fn of_ns(ns: &[u64]) -> Self {
        if ns.is_empty() {
            return Self {
                min: 0.0,
                median: 0.0,
                p99: 0.0,
                max: 0.0,
                mean: 0.0,
            };
        }
        let mut v = ns.to_vec();
        v.sort_unstable();
        let us = |x: u64| x as f64 / 1000.0;
        let n = v.len();
        let rank = |q: f64| ((q * n as f64).ceil() as usize).clamp(1, n) - 1;
        let sum: f64 = v.iter().map(|&x| x as f64).sum();
        Self {
            min: us(v[0]),
            median: us(v[(n - 1) / 2]),
            p99: us(v[rank(0.99)]),
            max: us(v[n - 1]),
            mean: sum / n as f64 / 1000.0,
        }
    }
}

/// Ticks whose compute time exceeded `budget_us`.
pub fn deadline_misses(ns: &[u64], budget_us: f64) -> u64 {
    ns.iter()
        .filter(|&&x| x as f64 / 1000.0 > budget_us)
        .count() as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates() {
        assert_eq!(hold_for_rate(60), Some(1));
        assert_eq!(hold_for_rate(30), Some(2));
        assert_eq!(hold_for_rate(1), Some(60));
        assert_eq!(hold_for_rate(0), None);
        assert_eq!(hold_for_rate(50), None);
        assert_eq!(hold_for_rate(120), None);
    }

    #[test]
    fn timing_stats() {
        let ns: Vec<u64> = (1..=100).map(|i| i * 1000).collect();
        let t = TimingStats::of_ns(&ns);
        assert_eq!((t.min, t.median, t.p99, t.max), (1.0, 50.0, 99.0, 100.0));
        assert!((t.mean - 50.5).abs() < 1e-9);
        assert_eq!(deadline_misses(&ns, 90.0), 10);
        assert_eq!(TimingStats::of_ns(&[]).max, 0.0);
    }
}
