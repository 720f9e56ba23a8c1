//! `sfcomp bench train`: learner updates/s, action selection time and
//! whole-loop robot-steps/s.

use super::Res;
use crate::cli::error::CliError;
use crate::config::{self, Agent, Config};
use crate::learning::kernels;
use crate::running::progress::count;
use crate::running::rollout::make_actor;
use crate::running::train;
use crate::running::vecenv::AnyVecEnv;
use clap::Args;
use sfcomp_core::compose::{ComposeConfig, Mode};
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{EnvId, FeatureSet};
use std::time::Instant;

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
    /// Override a config field of the measured learner, KEY=VALUE (repeatable;
    /// e.g. `--set sf_layer_norm=false --set sf_activation=selu`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// What `sfcomp bench train` measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TrainBenchReport {
    /// `(mini-batch, updates/s)`.
    pub updates_per_s: Vec<(usize, f64)>,
    /// `(mini-batch, multiply-adds per update)`: the learner's products,
    /// counted where they are made.
    pub multiply_adds_per_update: Vec<(usize, f64)>,
    /// The CPU's peak in multiply-adds per second over all worker threads at
    /// once (an FMA loop on every thread, best of the rounds before and after
    /// the update measurements).
    pub fma_peak: f64,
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
    if let Some(&bs) = args
        .batch_sizes
        .iter()
        .find(|&&b| b == 0 || b > config::MAX_BATCH_SIZE)
    {
        return Err(CliError::BatchSize(bs).into());
    }
    let batch = args
        .batch_sizes
        .iter()
        .copied()
        .max()
        .unwrap_or(256)
        .max(args.loop_batch);
    let mut o = vec![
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
    if args.loop_batch == 0 || args.loop_batch > config::MAX_BATCH_SIZE {
        return Err(CliError::LoopBatch(args.loop_batch).into());
    }
    // The report names the flags' values: a field they set is refused here,
    // where it would be measured under the flags' names.
    let flags = [
        ("env", "--env"),
        ("agent", "--agent"),
        ("features", "--features"),
        ("robots", "--robots"),
        ("batch_size", "--loop-batch (the learner's: --batch-sizes)"),
        ("threads", "--threads"),
    ];
    for kv in &args.set {
        let (k, v) = config::parse_override(kv)?;
        if let Some(&(key, flag)) = flags.iter().find(|(f, _)| *f == k) {
            return Err(CliError::SetOfFlag {
                key: key.into(),
                flag,
            }
            .into());
        }
        o.push((k, v));
    }
    let cfg = config::resolve("paper", &o)?;
    // The learner is measured at the largest of the sizes, not the loop's.
    let mut sized = cfg.clone();
    sized.batch_size = batch;
    train::check_memory(&sized, train::mem_available())?;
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
            weights: None,
        })?;
        Ok(())
    };
    let mut rates = Vec::new();
    let mut work = Vec::new();
    let mut fma_peak = pool_fma_peak();
    for &bs in &args.batch_sizes {
        for _ in 0..2 {
            update(&buffer, &mut b, &mut learner, bs, &mut rng)?;
        }
        let macs = kernels::multiply_adds();
        let t = Instant::now();
        let mut k = 0u64;
        while k == 0 || t.elapsed().as_secs_f64() < args.seconds {
            update(&buffer, &mut b, &mut learner, bs, &mut rng)?;
            k += 1;
        }
        rates.push((bs, k as f64 / t.elapsed().as_secs_f64()));
        work.push((bs, (kernels::multiply_adds() - macs) as f64 / k as f64));
    }
    fma_peak = fma_peak.max(pool_fma_peak());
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
    while steps == 0 || t.elapsed().as_secs_f64() < args.seconds {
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
        multiply_adds_per_update: work,
        fma_peak,
        act_ms,
        sync_ms,
        loop_robot_steps_per_s: (steps * n as u64) as f64 / t.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
    })
}

/// Multiply-adds per second of the FMA loop run on every thread of the
/// current pool at once (best of 5 rounds of about 0.1 s): the yardstick of the
/// learner's share of the hardware, measured in the same run.
fn pool_fma_peak() -> f64 {
    const ROUNDS: u64 = 20_000_000;
    (0..5)
        .map(|_| {
            let t = Instant::now();
            let macs: u64 = rayon::broadcast(|_| {
                let (v, macs) = sfcomp_core::mlp::fma_loop(
                    std::hint::black_box(ROUNDS),
                    std::hint::black_box(0.5),
                );
                std::hint::black_box(v);
                macs
            })
            .iter()
            .sum();
            macs as f64 / t.elapsed().as_secs_f64()
        })
        .fold(0.0, f64::max)
}

/// `sfcomp bench train`.
///
/// # Errors
/// As [`bench_train`].
pub fn run_bench_train(args: &BenchTrainArgs) -> Res {
    train::prefer_sequential_matmul();
    let r = bench_train(args)?;
    let kernel = sfcomp_core::Kernel::active();
    crate::errln!(
        "agent {} on {} ({}), {}, {}, core kernel {kernel} ({:?} multiply-add)",
        args.agent,
        args.env,
        args.features,
        count(r.threads as u64, "thread", "threads"),
        count(args.robots as u64, "robot", "robots"),
        kernel.arithmetic(),
    );
    crate::outln!(
        "FMA peak, {}: {:.1} GMAC/s",
        count(r.threads as u64, "thread", "threads"),
        r.fma_peak / 1e9
    );
    for ((bs, u), (_, macs)) in r.updates_per_s.iter().zip(&r.multiply_adds_per_update) {
        crate::outln!("updates/s at mini-batch {bs}: {u:.1}");
        let rate = u * macs;
        crate::outln!(
            "multiply-adds per update at mini-batch {bs}: {:.1} M ({:.1} GMAC/s, {:.0} % of the FMA peak)",
            macs / 1e6,
            rate / 1e9,
            100.0 * rate / r.fma_peak
        );
    }
    crate::outln!(
        "action selection for {} robots: {:.2} ms per vector step",
        args.robots,
        r.act_ms
    );
    crate::outln!("weight sync (export + load): {:.2} ms", r.sync_ms);
    crate::outln!(
        "whole loop (sync, act, step, store, 1 update at mini-batch {}): {:.0} robot-steps/s",
        args.loop_batch,
        r.loop_robot_steps_per_s
    );
    Ok(())
}
