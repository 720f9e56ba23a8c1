//! firmware-sim end to end: the simulated firmware's loop against the core
//! used directly, its bookkeeping on crafted flights, every fault kind counted
//! and survived, NaN never reaching the actuator, the loader refusing a
//! flipped bit, and the `--json` report of a real flight.
//!
//! Blobs: the golden `pm2d_regular` weights of the published reference (with
//! the core's task presets) and random models of the core's writer.
//!
//! These tests claim the firmware's arithmetic, so they run only on a core
//! built without fused multiply-add: `cargo test -p sfcomp-firmware-sim` (a
//! workspace-wide build unifies the trainer's `fma` into the core, and
//! `firmware_arithmetic_is_separate_multiply_add` then fails, naming the fix).

use std::convert::Infallible;
use std::path::{Path, PathBuf};

use sfcomp_core::blob::writer::{random_model, BlobMeta};
use sfcomp_core::blob::{Blob, BlobError, ModelKind};
use sfcomp_core::compose::{ComposeConfig, ComposeError, Composer, Mode, Rule};
use sfcomp_core::env::{Pointmass2d, Robot, StepOutcome};
use sfcomp_core::nets::{Pointmass2dRegular, SacModel};
use sfcomp_core::rng::DefaultRng;
use sfcomp_core::task::{goal_distance, success, EnvId, FeatureMap, FeatureSet, Mixture};
use sfcomp_firmware_sim::cli::run_cli;
use sfcomp_firmware_sim::faults::{flip_bit, FaultSet};
use sfcomp_firmware_sim::onboard::{
    Act, Actor, Controller, Phase, PolicyActor, SafeReason, TaskPlan, TaskSpec,
};
use sfcomp_firmware_sim::sim::{self, fly, fly_sampled, FlightLog, SimConfig, StepRecord};

type Rec = StepRecord<7, 2, 6>;

#[test]
fn firmware_arithmetic_is_separate_multiply_add() {
    assert_eq!(
        sfcomp_core::arithmetic(),
        sfcomp_core::Arithmetic::Separate,
        "the firmware parity tests ran on a core with fused multiply-add (cargo unified \
         the trainer's `fma` feature into it); run them on their own: \
         cargo test -p sfcomp-firmware-sim"
    );
}

const SEED: u64 = 5;

fn golden() -> Vec<u8> {
    sfcomp_tests::golden_blob_with_presets("pm2d_regular")
}

fn tmp(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("firmware-parity");
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn map() -> FeatureMap {
    FeatureMap::new(EnvId::Pointmass2d, FeatureSet::Regular).unwrap()
}

/// `model` composed by DAC-GPI in exploit mode, with the default config.
fn dacgpi_exploit(model: Pointmass2dRegular<'_>) -> PolicyActor<'_, 7, 2, 6> {
    PolicyActor::composition(model, Rule::DacGpi, Mode::Exploit, ComposeConfig::default())
}

fn mixture(m: &Pointmass2dRegular<'_>) -> TaskSpec<6> {
    TaskSpec::Mixture(m.info.mixture().unwrap())
}

fn cfg(episodes: u32, faults: FaultSet) -> SimConfig {
    SimConfig {
        episodes,
        seed: SEED,
        hold: 1,
        faults,
    }
}

/// Flies `actor` on `task` with sampled robots and returns the log and every tick.
fn record<Ac: Actor<7, 2, 6>>(
    actor: Ac,
    task: TaskSpec<6>,
    cfg: &SimConfig,
) -> (FlightLog, Vec<Rec>) {
    let plan = TaskPlan::new(EnvId::Pointmass2d, task).unwrap();
    let mut ctl = Controller::<7, 2, 6, Ac>::new(actor, plan, sim::onboard_rng(cfg.seed)).unwrap();
    let mut recs = Vec::new();
    let log = fly_sampled::<7, 2, 6, Pointmass2d, _, Infallible>(&mut ctl, &map(), cfg, |r| {
        recs.push(*r);
        Ok(())
    })
    .unwrap();
    (log, recs)
}

/// The mixture's weights for an observation, computed here (not by the sim):
/// hover at or within the switch distance.
fn mixture_w(m: &Pointmass2dRegular<'_>, obs: &[f32; 7]) -> [f32; 6] {
    if (obs[0] * obs[0] + obs[1] * obs[1]).sqrt() > m.info.switch_distance {
        m.info.eval_nav
    } else {
        m.info.eval_hov
    }
}

fn bits<const N: usize>(a: &[f32; N]) -> [u32; N] {
    a.map(f32::to_bits)
}

#[test]
fn loop_actions_equal_direct_core_composition_for_every_rule() {
    let bytes = golden();
    let model = Pointmass2dRegular::from_bytes(&bytes).unwrap();
    for mode in [Mode::Exploit, Mode::Explore] {
        for rule in Rule::ALL {
            let actor = PolicyActor::composition(model, rule, mode, ComposeConfig::default());
            let (log, recs) = record(actor, mixture(&model), &cfg(2, FaultSet::default()));
            assert_eq!(log.episodes.len(), 2);
            assert_eq!(log.onboard.safe_actions, 0);
            // The core, used directly on the same readings, with the documented firmware stream.
            let mut composer = Composer::<7, 2, 6>::new(ComposeConfig::default());
            let mut rng = sim::onboard_rng(SEED);
            for r in &recs {
                if r.tick == 0 {
                    composer.reset();
                }
                assert_eq!(r.reading, r.truth, "no faults: reading = truth");
                let w = mixture_w(&model, &r.reading);
                assert_eq!(r.command.selection.w, w, "{rule:?}: on-board task switch");
                let a = composer
                    .compose(&model, &r.reading, &w, rule, mode, &mut rng)
                    .unwrap();
                assert_eq!(
                    bits(&r.command.action),
                    bits(&a),
                    "{rule:?} {mode:?} episode {} tick {}",
                    r.episode,
                    r.tick
                );
                assert_eq!(r.command.chosen, composer.diagnostics().chosen);
                assert_eq!(r.command.kappa, composer.diagnostics().kappa);
                assert_eq!(r.applied, r.command.action);
            }
        }
    }
}

#[test]
fn whole_loop_equals_a_loop_written_on_the_core() {
    let bytes = golden();
    let model = Pointmass2dRegular::from_bytes(&bytes).unwrap();
    let actor = dacgpi_exploit(model);
    let (log, recs) = record(actor, mixture(&model), &cfg(3, FaultSet::default()));
    // The same flight on the core alone: plant stream seeded(seed), reward
    // phi(s') . w(s), success ||dp|| < 1 after the step, stop at timeout/failure.
    let map = map();
    let mut plant = sfcomp_core::rng::seeded(SEED);
    let mut composer = Composer::<7, 2, 6>::new(ComposeConfig::default());
    let mut rng = sim::onboard_rng(SEED);
    let mut i = 0;
    for ep in &log.episodes {
        let mut robot = Pointmass2d::sampled(&mut plant);
        composer.reset();
        let (mut ret, mut succ, mut steps) = (0.0f64, 0u32, 0u32);
        let outcome = loop {
            let obs = robot.observe();
            let w = mixture_w(&model, &obs);
            let a = composer
                .compose(&model, &obs, &w, Rule::DacGpi, Mode::Exploit, &mut rng)
                .unwrap();
            let r = &recs[i];
            i += 1;
            assert_eq!(bits(&r.truth), bits(&obs));
            assert_eq!(bits(&r.command.action), bits(&a));
            let outcome = robot.step(&a).unwrap();
            let after = robot.observe();
            ret += f64::from(map.reward(&after, &w).unwrap());
            succ += u32::from(success(EnvId::Pointmass2d, &after).unwrap() > 0.5);
            steps += 1;
            if outcome.is_done() {
                break outcome;
            }
        };
        assert_eq!(ep.ret, ret);
        assert_eq!((ep.success_steps, ep.steps, ep.ticks), (succ, steps, steps));
        assert_eq!(ep.outcome, outcome);
        assert_eq!(
            ep.final_distance,
            goal_distance(EnvId::Pointmass2d, &robot.observe()).unwrap()
        );
    }
    assert_eq!(i, recs.len());
}

#[test]
fn sac_blob_flies_its_policy_mean() {
    let meta = BlobMeta::new(ModelKind::Sac, EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
    let bytes = random_model(&meta, 3).unwrap();
    let model = SacModel::<7, 2, 6>::from_bytes(&bytes).unwrap();
    let task = TaskSpec::Fixed(model.info.eval_nav);
    let (_, recs) = record(PolicyActor::sac(model), task, &cfg(1, FaultSet::default()));
    assert!(!recs.is_empty());
    for r in &recs {
        assert_eq!(bits(&r.command.action), bits(&model.act(&r.reading)));
    }
}

/// Commands nothing: the plant coasts, so the bookkeeping can be worked out by hand.
struct Coast;

impl Actor<7, 2, 6> for Coast {
    fn reset(&mut self) {}
    fn act(
        &mut self,
        _: &[f32; 7],
        _: &[f32; 6],
        _: &mut DefaultRng,
    ) -> Result<Act<2, 6>, ComposeError> {
        Ok(Act {
            action: [0.0; 2],
            chosen: [0; 2],
            kappa: [[0.0; 2]; 6],
        })
    }
}

/// Flies `Coast` from a given state (one episode).
fn coast(start: Pointmass2d, plan: TaskPlan<6>) -> (FlightLog, Vec<Rec>) {
    let mut ctl = Controller::<7, 2, 6, Coast>::new(Coast, plan, sim::onboard_rng(0)).unwrap();
    let mut recs = Vec::new();
    let log = fly::<7, 2, 6, Pointmass2d, _, Infallible>(
        &mut ctl,
        &map(),
        &cfg(1, FaultSet::default()),
        |_, _| start,
        |r| {
            recs.push(*r);
            Ok(())
        },
    )
    .unwrap();
    (log, recs)
}

fn fixed(w: [f32; 6]) -> TaskPlan<6> {
    TaskPlan::new(EnvId::Pointmass2d, TaskSpec::Fixed(w)).unwrap()
}

const NAV: [f32; 6] = [1.0, 1.0, 0.0, 0.0, 0.0, 10.0];
const HOV: [f32; 6] = [0.0, 0.0, 0.0, 0.0, 1.0, 10.0];

#[test]
fn bookkeeping_hovering_inside_the_success_radius() {
    let still = Pointmass2d::new([0.0; 2], [0.0; 2], [0.5, 0.0], [0.0; 2]);
    let (log, recs) = coast(still, fixed([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]));
    let e = &log.episodes[0];
    assert_eq!(
        (e.steps, e.ticks, e.outcome),
        (500, 500, StepOutcome::Timeout)
    );
    assert_eq!(e.ret, 500.0);
    assert_eq!(e.success_fraction(), 1.0);
    assert_eq!(e.final_distance, 0.5);
    assert_eq!(recs.len(), 500);
}

#[test]
fn bookkeeping_far_from_the_goal_and_schedule_segments() {
    let still = Pointmass2d::new([0.0; 2], [0.0; 2], [5.0, 0.0], [0.0; 2]);
    // nav reward: -|dx| - |dy| + 10 success = -5 per step.
    let (log, _) = coast(still, fixed(NAV));
    let e = &log.episodes[0];
    assert_eq!(
        (e.ret, e.success_steps, e.final_distance),
        (-2500.0, 0, 5.0)
    );
    // A schedule: nav for 4 s (240 ticks), then w = 0.5 on -|dx| (-2.5 per step).
    let mut plan = fixed(NAV);
    plan.push(240, TaskSpec::Fixed([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]))
        .unwrap();
    let (log, recs) = coast(still, plan);
    let e = &log.episodes[0];
    assert_eq!(e.segment_steps, [240, 260]);
    assert_eq!(e.segment_returns, [-1200.0, -650.0]);
    assert_eq!(e.ret, -1850.0);
    assert!(recs
        .iter()
        .all(|r| r.command.selection.segment == usize::from(r.tick >= 240)));
}

#[test]
fn bookkeeping_mixture_switches_on_board_at_3m() {
    // Coasting through the goal at 1 m/s: nav until 3 m, hover inside, the
    // success radius from t = 3 s to t = 5 s.
    let start = Pointmass2d::new([0.0; 2], [1.0, 0.0], [4.0, 0.0], [0.0; 2]);
    let task = TaskSpec::Mixture(Mixture::new(EnvId::Pointmass2d, NAV, HOV, 3.0).unwrap());
    let (log, recs) = coast(start, TaskPlan::new(EnvId::Pointmass2d, task).unwrap());
    let m = map();
    let e = &log.episodes[0];
    let mut switched = None;
    for (i, r) in recs.iter().enumerate() {
        let d = goal_distance(EnvId::Pointmass2d, &r.truth).unwrap();
        let (phase, w) = if d > 3.0 {
            (Phase::Nav, NAV)
        } else {
            (Phase::Hov, HOV)
        };
        assert_eq!(
            (r.command.selection.phase, r.command.selection.w),
            (phase, w),
            "tick {i}"
        );
        assert_eq!(r.truth_w, w);
        if phase == Phase::Hov && switched.is_none() {
            switched = Some(i);
        }
        if let Some(next) = recs.get(i + 1) {
            assert_eq!(r.reward, m.reward(&next.truth, &w).unwrap());
        }
    }
    let k = switched.expect("the robot crosses 3 m");
    assert!((59..=61).contains(&k), "switch at tick {k}");
    // Hover phase until it passes 3 m again on the far side (t = 7 s).
    assert!(recs[k..]
        .iter()
        .take(200)
        .all(|r| r.command.selection.phase == Phase::Hov));
    let sum: f64 = recs.iter().map(|r| f64::from(r.reward)).sum();
    assert!((e.ret - sum).abs() < 1e-6 * sum.abs());
    let within = recs.iter().filter(|r| r.distance < 1.0).count() as u32;
    assert_eq!(e.success_steps, within);
    assert!((119..=121).contains(&within), "{within} steps within 1 m");
    assert_eq!(e.outcome, StepOutcome::Timeout);
}

#[test]
fn bookkeeping_failure_ends_the_episode() {
    // 14 m away, moving away at 3 m/s: past sqrt(200) m within a few steps.
    let start = Pointmass2d::new([0.0; 2], [-3.0, 0.0], [14.0, 0.0], [0.0; 2]);
    let (log, recs) = coast(start, fixed(NAV));
    let e = &log.episodes[0];
    assert_eq!(e.outcome, StepOutcome::Failure);
    assert!(e.steps < 10, "{} steps", e.steps);
    assert!(e.final_distance > 200f32.sqrt());
    assert_eq!(recs.last().unwrap().outcome, StepOutcome::Failure);
}

#[test]
fn nan_never_reaches_the_actuator_and_the_loop_recovers() {
    let bytes = golden();
    let model = Pointmass2dRegular::from_bytes(&bytes).unwrap();
    let actor = dacgpi_exploit(model);
    let faults = FaultSet {
        sensor_nan: Some(0.1),
        ..Default::default()
    };
    let (log, recs) = record(actor, mixture(&model), &cfg(3, faults));
    let nan_ticks = recs
        .iter()
        .filter(|r| r.reading.iter().any(|v| v.is_nan()))
        .count() as u64;
    assert!(nan_ticks > 10, "{nan_ticks}");
    assert_eq!(log.faults.sensor_nan, nan_ticks);
    assert_eq!(log.onboard.nonfinite_readings, nan_ticks);
    assert_eq!(log.onboard.safe_actions, nan_ticks);
    assert_eq!(log.onboard.compose_errors, 0);
    // A refused tick leaves DAC's impact state alone: the finite ticks equal a
    // composition that skips the NaN ones.
    let mut composer = Composer::<7, 2, 6>::new(ComposeConfig::default());
    let mut rng = sim::onboard_rng(SEED);
    let mut recovered = 0;
    for (i, r) in recs.iter().enumerate() {
        assert!(r.applied.iter().all(|v| v.is_finite()));
        if r.tick == 0 {
            composer.reset();
        }
        if r.reading.iter().any(|v| !v.is_finite()) {
            assert_eq!(r.command.action, [0.0; 2], "safe action");
            assert!(matches!(
                r.command.safe,
                Some(SafeReason::NonFiniteReading { .. })
            ));
            continue;
        }
        assert_eq!(r.command.safe, None);
        let w = mixture_w(&model, &r.reading);
        let a = composer
            .compose(
                &model,
                &r.reading,
                &w,
                Rule::DacGpi,
                Mode::Exploit,
                &mut rng,
            )
            .unwrap();
        assert_eq!(bits(&r.command.action), bits(&a));
        if i > 0 && recs[i - 1].command.safe.is_some() && recs[i - 1].episode == r.episode {
            recovered += 1;
        }
    }
    assert!(
        recovered > 0,
        "finite readings after NaN ones are flown again"
    );
}

#[test]
fn all_faults_at_once_the_loop_survives() {
    let bytes = golden();
    let model = Pointmass2dRegular::from_bytes(&bytes).unwrap();
    let actor = dacgpi_exploit(model);
    let faults = FaultSet::parse(&[
        "sensor-nan@0.05",
        "sensor-dropout@0.3",
        "sensor-stuck@0.5",
        "noise=0.05",
        "saturate=0.3",
    ])
    .unwrap();
    let (log, recs) = record(actor, mixture(&model), &cfg(2, faults));
    let f = log.faults;
    for (kind, n) in f.by_kind() {
        assert!(n > 0, "{kind} not counted");
    }
    assert_eq!(log.onboard.safe_actions, log.onboard.nonfinite_readings);
    for r in &recs {
        assert!(r.applied.iter().all(|v| v.is_finite() && v.abs() <= 0.3));
    }
}

/// Runs the CLI in-process; returns (status, stdout, stderr).
fn cli(args: &[&str]) -> (i32, String, String) {
    let (mut out, mut err) = (Vec::new(), Vec::new());
    let mut argv = vec!["sfcomp-firmware-sim"];
    argv.extend_from_slice(args);
    let code = run_cli(argv, &mut out, &mut err);
    (
        code,
        String::from_utf8(out).unwrap(),
        String::from_utf8(err).unwrap(),
    )
}

fn golden_file() -> PathBuf {
    let p = tmp("pm2d_regular.sfc");
    std::fs::write(&p, golden()).unwrap();
    p
}

fn json_run(args: &[&str]) -> serde_json::Value {
    let (code, out, err) = cli(args);
    assert_eq!(code, 0, "{args:?}: {err}");
    serde_json::from_str(&out).unwrap()
}

fn all_finite(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Number(n) => n.as_f64().is_some_and(f64::is_finite),
        serde_json::Value::Null => false,
        serde_json::Value::Array(a) => a.iter().all(all_finite),
        serde_json::Value::Object(o) => o
            .iter()
            .all(|(k, v)| (k == "schedule" && v.is_null()) || all_finite(v)),
        _ => true,
    }
}

#[test]
fn fly_golden_via_cli_json() {
    let model = golden_file();
    let args = [
        "run",
        "--model",
        model.to_str().unwrap(),
        "--episodes",
        "2",
        "--json",
    ];
    let v = json_run(&args);
    assert!(all_finite(&v), "{v}");
    let eps = v["episodes"].as_array().unwrap();
    assert_eq!(eps.len(), 2);
    for e in eps {
        assert!(
            e["return"].is_f64() && e["success_fraction"].is_f64() && e["final_distance"].is_f64()
        );
    }
    let t = &v["loop"]["step_us"];
    let (min, med, p99, max) = (
        t["min"].as_f64().unwrap(),
        t["median"].as_f64().unwrap(),
        t["p99"].as_f64().unwrap(),
        t["max"].as_f64().unwrap(),
    );
    assert!(0.0 < min && min <= med && med <= p99 && p99 <= max);
    assert!(v["loop"]["deadline_misses"].is_u64());
    assert_eq!(v["config"]["policy"], "dacgpi");
    assert_eq!(v["model"]["env"], "pointmass2d");
    // The same seed flies the same episodes.
    let again = json_run(&args);
    assert_eq!(v["episodes"], again["episodes"]);
}

#[test]
fn schedule_and_rate_via_cli() {
    let model = golden_file();
    let schedule = tmp("schedule.toml");
    std::fs::write(
        &schedule,
        "[[segment]]\nat = 0.0\ntask = \"nav\"\n\n[[segment]]\nat = 0.5\nw = [0, 0, 0, 0, 1, 10]\n",
    )
    .unwrap();
    let v = json_run(&[
        "run",
        "--model",
        model.to_str().unwrap(),
        "--episodes",
        "2",
        "--rate",
        "30",
        "--schedule",
        schedule.to_str().unwrap(),
        "--json",
    ]);
    let segs = v["segments"].as_array().unwrap();
    assert_eq!(segs.len(), 2);
    assert_eq!(segs[1]["start_tick"], 15);
    for e in v["episodes"].as_array().unwrap() {
        let parts: f64 = e["segments"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["return"].as_f64().unwrap())
            .sum();
        let ret = e["return"].as_f64().unwrap();
        assert!((parts - ret).abs() <= 1e-9 * ret.abs().max(1.0));
        let (steps, ticks) = (e["steps"].as_u64().unwrap(), e["ticks"].as_u64().unwrap());
        assert_eq!(ticks, steps.div_ceil(2), "30 Hz: two plant steps per tick");
    }
    assert_eq!(v["config"]["hold_steps"], 2);
}

#[test]
fn every_fault_flag_is_survived_and_counted() {
    let model = golden_file();
    let m = model.to_str().unwrap();
    let run = |fault: &str| {
        json_run(&[
            "run",
            "--model",
            m,
            "--episodes",
            "2",
            "--fault",
            fault,
            "--json",
        ])
    };
    let ticks = |v: &serde_json::Value| v["loop"]["ticks"].as_u64().unwrap();

    let v = run("sensor-nan@0.2");
    let f = &v["faults"];
    assert!(f["sensor-nan"].as_u64().unwrap() > 0);
    assert_eq!(f["nonfinite_readings"], f["sensor-nan"]);
    assert_eq!(f["safe_actions"], f["sensor-nan"]);
    assert!(all_finite(&v));

    let v = run("sensor-dropout@0.5");
    assert!(v["faults"]["sensor-dropout"].as_u64().unwrap() > 0);
    assert_eq!(v["faults"]["safe_actions"], 0);

    let v = run("sensor-stuck@0.1");
    // Frozen from tick 6 (t = 0.1 s) of each episode.
    let frozen: u64 = v["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["ticks"].as_u64().unwrap().saturating_sub(6))
        .sum();
    assert!(frozen > 0);
    assert_eq!(v["faults"]["sensor-stuck"], frozen);

    let v = run("noise=0.05");
    assert_eq!(v["faults"]["noise"].as_u64().unwrap(), ticks(&v));

    let v = run("saturate=0.05");
    assert!(v["faults"]["saturate"].as_u64().unwrap() > 0);

    let (code, out, err) = cli(&[
        "run",
        "--model",
        m,
        "--fault",
        "blob-bitflip=20000",
        "--json",
    ]);
    assert_eq!(code, 3, "{err}");
    assert!(out.is_empty());
    assert!(
        err.contains("refused by the loader") && err.contains("checksum mismatch"),
        "{err}"
    );
}

#[test]
fn flipped_bits_are_refused_by_the_loader() {
    let good = golden();
    assert!(Blob::parse(&good).is_ok());
    let n = good.len() as u64 * 8;
    let header_len = u32::from_le_bytes([good[6], good[7], good[8], good[9]]) as u64;
    let payload = (14 + header_len) * 8;
    // Magic, version, header length, CRC, header, first weight, middle, last bit.
    for bit in [
        0,
        33,
        6 * 8 + 1,
        10 * 8 + 5,
        14 * 8 + 3,
        payload,
        payload + 77,
        n / 2,
        n - 1,
    ] {
        let mut b = good.clone();
        flip_bit(&mut b, bit).unwrap();
        let e = Blob::parse(&b).expect_err(&format!("bit {bit}"));
        if bit >= payload {
            // The tensors are covered by the CRC-32 only: a flipped weight is a checksum error.
            assert!(
                matches!(e, BlobError::ChecksumMismatch { .. }),
                "bit {bit}: {e}"
            );
        }
    }
    // Every bit of the preamble, every third bit of the header (each parse that
    // decodes the header checks the CRC of all 209 KB: this keeps the test short).
    let mut b = good.clone();
    for bit in (0..14 * 8).chain((14 * 8..payload).step_by(3)) {
        flip_bit(&mut b, bit).unwrap();
        assert!(Blob::parse(&b).is_err(), "bit {bit} accepted");
        flip_bit(&mut b, bit).unwrap();
    }
    assert!(flip_bit(&mut good.clone(), n).is_err());
}

#[test]
fn embedded_asset_is_the_golden_blob() {
    let asset = Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/pm2d_regular.sfc");
    let want = golden();
    if std::env::var_os("SFCOMP_REGENERATE_ASSETS").is_some() {
        std::fs::write(&asset, &want).unwrap();
    }
    let got = std::fs::read(&asset).unwrap();
    assert!(
        got == want,
        "firmware-sim/assets/pm2d_regular.sfc is stale: regenerate it with \
         SFCOMP_REGENERATE_ASSETS=1 cargo test -p sfcomp-firmware-sim --test firmware_parity embedded_asset"
    );
    assert!(Pointmass2dRegular::from_bytes(&got).is_ok());
}
