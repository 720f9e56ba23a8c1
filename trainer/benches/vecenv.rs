//! Criterion benchmark of one vector step (physics, observation, features,
//! reward, resets) for Pointmass2D and Pointer2D at 1024 and 16384 robots.
//! `sfcomp bench env` gives the same figure as robot-steps per second.
//!
//! The timed loop runs on a thread of the rayon pool (as `sfcomp bench env` and
//! a training loop do), so that no step pays for a hand-off into the pool.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{EnvId, FeatureSet, Preset, Task};
use sfcomp_trainer::running::vecenv::AnyVecEnv;
use std::time::Instant;

fn vecenv(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new().build().unwrap();
    let mut group = c.benchmark_group("vecenv_step");
    for env_id in [EnvId::Pointmass2d, EnvId::Pointer2d] {
        for robots in [1024usize, 16384] {
            let task = Task::preset(env_id, FeatureSet::Regular, Preset::Train).unwrap();
            let mut env = AnyVecEnv::new(env_id, robots, 1, FeatureSet::Regular, task).unwrap();
            let mut rng = seeded(2);
            let actions: Vec<f32> = (0..robots * env.action_dim())
                .map(|_| uniform(&mut rng, -1.0, 1.0))
                .collect();
            group.throughput(Throughput::Elements(robots as u64));
            group.bench_function(format!("{}/{robots}", env_id.name()), |b| {
                b.iter_custom(|iters| {
                    pool.install(|| {
                        let start = Instant::now();
                        for _ in 0..iters {
                            env.step(&actions).unwrap();
                        }
                        start.elapsed()
                    })
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, vecenv);
criterion_main!(benches);
