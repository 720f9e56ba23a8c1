//! Vector env: agreement with the core, automatic resets, bookkeeping,
//! determinism across thread counts, errors.

use sfcomp_core::env::{Pointer2d, Pointmass2d, Pointmass3d, Robot, StepOutcome, EPISODE_STEPS};
use sfcomp_core::rng::{seeded, uniform};
use sfcomp_core::task::{EnvId, FeatureMap, FeatureSet, Mixture, Preset, Task, TaskError, Weights};
use sfcomp_trainer::running::vecenv::{
    robot_seed, AnyVecEnv, EpisodeEnd, VecEnv, VecEnvError, CHUNK,
};

fn train_task(env: EnvId, set: FeatureSet) -> Task {
    Task::preset(env, set, Preset::Train).unwrap()
}

/// Snapshot of everything a step produces.
#[derive(Debug, PartialEq)]
struct Trace {
    obs: Vec<Vec<u32>>,
    next_obs: Vec<Vec<u32>>,
    phi: Vec<Vec<u32>>,
    rewards: Vec<Vec<u32>>,
    outcomes: Vec<Vec<StepOutcome>>,
    finished: Vec<EpisodeEnd>,
}

fn bits(xs: &[f32]) -> Vec<u32> {
    xs.iter().map(|x| x.to_bits()).collect()
}

fn run_random(env: &mut AnyVecEnv, steps: usize, action_seed: u64) -> Trace {
    let mut rng = seeded(action_seed);
    let mut t = Trace {
        obs: vec![],
        next_obs: vec![],
        phi: vec![],
        rewards: vec![],
        outcomes: vec![],
        finished: vec![],
    };
    let mut actions = vec![0.0; env.len() * env.action_dim()];
    for _ in 0..steps {
        actions
            .iter_mut()
            .for_each(|a| *a = uniform(&mut rng, -1.5, 1.5));
        env.step(&actions).unwrap();
        t.obs.push(bits(env.obs()));
        t.next_obs.push(bits(env.next_obs()));
        t.phi.push(bits(env.phi()));
        t.rewards.push(bits(env.rewards()));
        t.outcomes.push(env.outcomes().to_vec());
        t.finished.extend(env.finished());
    }
    t
}

fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
        .install(f)
}

#[test]
fn trajectories_do_not_depend_on_the_thread_count() {
    for (env_id, set, robots) in [
        (EnvId::Pointmass2d, FeatureSet::Augment, 3 * CHUNK + 17),
        (EnvId::Pointer2d, FeatureSet::Regular, 1000),
        (EnvId::Pointmass3d, FeatureSet::Regular, 5),
        (EnvId::Pointmass2d, FeatureSet::Regular, 1),
    ] {
        let task = Task::Mixture(Mixture::eval(env_id, set).unwrap());
        let make = || AnyVecEnv::new(env_id, robots, 99, set, task).unwrap();
        let one = in_pool(1, || run_random(&mut make(), 520, 5));
        let two = in_pool(2, || run_random(&mut make(), 520, 5));
        let three = in_pool(3, || run_random(&mut make(), 520, 5));
        assert!(
            !one.finished.is_empty(),
            "{env_id}: the run should cross episode ends"
        );
        assert_eq!(one, two, "{env_id}: 1 vs 2 threads");
        assert_eq!(one, three, "{env_id}: 1 vs 3 threads");
        // Another seed gives other trajectories.
        let other = run_random(
            &mut AnyVecEnv::new(env_id, robots, 100, set, task).unwrap(),
            5,
            5,
        );
        assert_ne!(one.obs[..5], other.obs[..], "{env_id}: seeds must matter");
    }
}

#[test]
fn vecenv_steps_the_core_robots() {
    // Robot i of the vector env is the core robot drawn from robot_seed(seed, i),
    // stepped by the same code, reset from the same generator.
    let (robots, seed) = (300, 7);
    let task = train_task(EnvId::Pointer2d, FeatureSet::Regular);
    let mut venv =
        VecEnv::<Pointer2d, 10, 2>::new(robots, seed, FeatureSet::Regular, task).unwrap();
    let map = FeatureMap::new(EnvId::Pointer2d, FeatureSet::Regular).unwrap();
    let w = Weights::preset(EnvId::Pointer2d, FeatureSet::Regular, Preset::Train).unwrap();
    let mut rngs: Vec<_> = (0..robots).map(|i| seeded(robot_seed(seed, i))).collect();
    let mut solo: Vec<Pointer2d> = rngs.iter_mut().map(Pointer2d::sampled).collect();
    let mut act_rng = seeded(1);
    for _ in 0..30 {
        let actions: Vec<f32> = (0..robots * 2)
            .map(|_| uniform(&mut act_rng, -1.0, 1.0))
            .collect();
        venv.step(&actions).unwrap();
        for i in 0..robots {
            let outcome = solo[i].step(&[actions[2 * i], actions[2 * i + 1]]).unwrap();
            let s_next = solo[i].observe();
            assert_eq!(&venv.next_obs()[i * 10..i * 10 + 10], &s_next);
            let phi: [f32; 5] = map.phi_array(&s_next).unwrap();
            assert_eq!(&venv.phi()[i * 5..i * 5 + 5], &phi);
            assert_eq!(venv.rewards()[i], w.reward(&phi).unwrap());
            assert_eq!(venv.outcomes()[i], outcome);
            if outcome.is_done() {
                solo[i].reset(&mut rngs[i]);
            }
            assert_eq!(venv.robot(i), Some(&solo[i]));
            assert_eq!(&venv.obs()[i * 10..i * 10 + 10], &solo[i].observe());
        }
    }
}

#[test]
fn failures_reset_and_report_the_terminal_observation() {
    let task = train_task(EnvId::Pointmass2d, FeatureSet::Regular);
    let robots = 64;
    let mut env = VecEnv::<Pointmass2d, 7, 2>::new(robots, 3, FeatureSet::Regular, task).unwrap();
    let mut returns = vec![0.0f32; robots];
    let mut failed = vec![false; robots];
    let mut started = vec![0u32; robots];
    for step in 1..=400u32 {
        // Full thrust away from the goal.
        let actions: Vec<f32> = env
            .obs()
            .chunks(7)
            .flat_map(|o| [-o[0].signum(), -o[1].signum()])
            .collect();
        env.step(&actions).unwrap();
        for (r, x) in returns.iter_mut().zip(env.rewards()) {
            *r += x;
        }
        for end in env.finished() {
            let i = end.robot;
            assert_eq!(end.outcome, StepOutcome::Failure);
            failed[i] = true;
            let terminal = &env.next_obs()[i * 7..i * 7 + 7];
            assert!(terminal[0] * terminal[0] + terminal[1] * terminal[1] > 200.0);
            // The fresh episode starts at the origin with |vel| < 1 per axis.
            let fresh = &env.obs()[i * 7..i * 7 + 7];
            assert!(fresh[5].abs() < 1.0 && fresh[6].abs() < 1.0);
            assert!(fresh[0] * fresh[0] + fresh[1] * fresh[1] <= 200.0);
            assert_eq!(env.robot(i).unwrap().steps, 0);
            assert_eq!(end.len, step - started[i]);
            started[i] = step;
            assert!((end.ret - returns[i]).abs() <= 1e-3 * returns[i].abs().max(1.0));
            returns[i] = 0.0;
        }
        if failed.iter().all(|&f| f) {
            break;
        }
    }
    assert!(
        failed.iter().all(|&f| f),
        "every robot pushed away from its goal fails"
    );
}

#[test]
fn timeouts_after_500_steps_with_bookkeeping() {
    let task = Task::Mixture(Mixture::eval(EnvId::Pointmass2d, FeatureSet::Regular).unwrap());
    let robots = 50;
    let mut env = VecEnv::<Pointmass2d, 7, 2>::new(robots, 11, FeatureSet::Regular, task).unwrap();
    let map = *env.feature_map();
    let mut returns = vec![0.0f64; robots];
    for step in 1..=EPISODE_STEPS {
        // A PD controller towards the goal: nobody fails.
        let actions: Vec<f32> = env
            .obs()
            .chunks(7)
            .flat_map(|o| [0.6 * o[0] - 1.5 * o[5], 0.6 * o[1] - 1.5 * o[6]])
            .collect();
        let mut w = vec![0.0; robots * 6];
        env.task_weights(&mut w).unwrap();
        let before = env.obs().to_vec();
        env.step(&actions).unwrap();
        for i in 0..robots {
            // The reward uses the weights chosen from the observation before the step.
            let wi = Task::Mixture(Mixture::eval(EnvId::Pointmass2d, FeatureSet::Regular).unwrap());
            let wi = wi.weights(&before[i * 7..i * 7 + 7]).unwrap();
            assert_eq!(wi.as_slice(), &w[i * 6..i * 6 + 6]);
            let r = map
                .reward(&env.next_obs()[i * 7..i * 7 + 7], wi.as_slice())
                .unwrap();
            assert_eq!(env.rewards()[i], r);
            returns[i] += r as f64;
        }
        if step < EPISODE_STEPS {
            assert!(
                env.outcomes().iter().all(|o| *o == StepOutcome::Running),
                "step {step}"
            );
            assert_eq!(env.finished().count(), 0);
            assert!(env.episode_steps().all(|s| s == step));
        }
    }
    let ends: Vec<_> = env.finished().collect();
    assert_eq!(ends.len(), robots);
    for end in ends {
        assert_eq!(end.outcome, StepOutcome::Timeout);
        assert_eq!(end.len, EPISODE_STEPS);
        let want = returns[end.robot];
        assert!(
            (end.ret as f64 - want).abs() <= 1e-3 * want.abs().max(1.0),
            "{} vs {want}",
            end.ret
        );
    }
    assert!(env.episode_steps().all(|s| s == 0));
    assert!(env.episode_returns().all(|r| r == 0.0));
}

#[test]
fn bad_actions_change_nothing() {
    let task = train_task(EnvId::Pointmass3d, FeatureSet::Simple);
    let mut env = VecEnv::<Pointmass3d, 10, 3>::new(10, 1, FeatureSet::Simple, task).unwrap();
    env.step(&[0.1; 30]).unwrap();
    let obs = env.obs().to_vec();
    let rewards = env.rewards().to_vec();
    let states: Vec<_> = (0..10).map(|i| *env.robot(i).unwrap()).collect();
    let mut actions = vec![0.5; 30];
    actions[3 * 7 + 2] = f32::NAN;
    assert_eq!(
        env.step(&actions),
        Err(VecEnvError::NonFiniteAction {
            robot: 7,
            component: 2
        })
    );
    assert_eq!(
        env.step(&[0.5; 29]),
        Err(VecEnvError::ActionLength {
            expected: 30,
            got: 29
        })
    );
    assert_eq!(env.obs(), &obs[..]);
    assert_eq!(env.rewards(), &rewards[..]);
    for (i, s) in states.iter().enumerate() {
        assert_eq!(env.robot(i), Some(s));
    }
    let msg = VecEnvError::NonFiniteAction {
        robot: 7,
        component: 2,
    }
    .to_string();
    assert!(
        msg.contains("robot 7") && msg.contains("nothing was stepped"),
        "{msg}"
    );
}

#[test]
fn construction_errors() {
    let task = train_task(EnvId::Pointmass2d, FeatureSet::Regular);
    assert_eq!(
        VecEnv::<Pointmass2d, 7, 2>::new(0, 1, FeatureSet::Regular, task).unwrap_err(),
        VecEnvError::RobotCount { got: 0 }
    );
    assert_eq!(
        AnyVecEnv::new(EnvId::Pointer2d, 4, 1, FeatureSet::Simple, task).unwrap_err(),
        VecEnvError::Task(TaskError::NoSuchFeatureSet {
            env: EnvId::Pointer2d,
            features: FeatureSet::Simple
        })
    );
    assert_eq!(
        AnyVecEnv::new(EnvId::Pointmass2d, 4, 1, FeatureSet::Augment, task).unwrap_err(),
        VecEnvError::TaskDim {
            expected: 7,
            got: 6
        }
    );
    // A mixture of the right dimension but another env's observations.
    let w5 = Weights::from_slice(&[1.0; 5]).unwrap();
    let mix_ptr5 = Task::Mixture(Mixture::new(EnvId::Pointer2d, w5, w5, 3.0).unwrap());
    let mut env = AnyVecEnv::new(EnvId::Pointer2d, 2, 1, FeatureSet::Regular, mix_ptr5).unwrap();
    let wrong_env = Task::Mixture(Mixture::new(EnvId::Pointmass2d, w5, w5, 3.0).unwrap());
    assert_eq!(
        env.set_task(wrong_env),
        Err(VecEnvError::TaskEnv {
            expected: EnvId::Pointer2d,
            got: EnvId::Pointmass2d
        })
    );
    assert_eq!(
        (
            env.obs_dim(),
            env.action_dim(),
            env.feature_dim(),
            env.len()
        ),
        (10, 2, 5, 2)
    );
    let mut out = vec![0.0; 9];
    assert_eq!(
        env.task_weights(&mut out),
        Err(VecEnvError::BufferLength {
            expected: 10,
            got: 9
        })
    );
}

#[test]
fn reset_all_starts_over() {
    let task = train_task(EnvId::Pointer2d, FeatureSet::Regular);
    let mut env = AnyVecEnv::new(EnvId::Pointer2d, 40, 5, FeatureSet::Regular, task).unwrap();
    let first = env.obs().to_vec();
    let a = run_random(&mut env, 10, 3);
    env.reset_all();
    assert_eq!(env.obs(), &first[..]);
    let b = run_random(&mut env, 10, 3);
    assert_eq!(a, b);
}
