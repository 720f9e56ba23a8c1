//! Physics, observation, feature and task checks of the robot models.

use core::f32::consts::{FRAC_PI_2, PI};
use sfcomp_core::env::{
    EnvError, Pointer2d, Pointmass2d, Pointmass3d, Robot, StepOutcome, DT, EPISODE_STEPS, SUBSTEPS,
    SUBSTEP_DT,
};
use sfcomp_core::rng::seeded;
use sfcomp_core::task::{
    dot, feature_dim, goal_distance, success, EnvId, FeatureMap, FeatureSet, Mixture, Phase,
    Preset, Task, TaskError, Weights, MAX_FEATURES,
};

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn assert_close_slice(got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            close(*g, *w, tol),
            "index {i}: got {g}, want {w} (all: {got:?})"
        );
    }
}

/// Semi-implicit Euler under a constant acceleration `acc`, after `n` substeps
/// of `h`: v_n = v0 + n h acc, x_n = x0 + n h v0 + h^2 acc n (n + 1) / 2.
fn analytic(x0: f64, v0: f64, acc: f64, n: u32) -> (f64, f64) {
    let (h, n) = (SUBSTEP_DT as f64, n as f64);
    (
        x0 + n * h * v0 + h * h * acc * n * (n + 1.0) / 2.0,
        v0 + n * h * acc,
    )
}

#[test]
fn constant_force_gives_the_semi_implicit_euler_trajectory_2d() {
    let x0 = [1.0f32, -2.0];
    let v0 = [0.5f32, 0.25];
    let action = [0.3f32, -0.8];
    let mut robot = Pointmass2d::new(x0, v0, [0.0, 0.0], [0.0, 0.0]);
    for step in 1..=120u32 {
        robot.step(&action).unwrap();
        for axis in 0..2 {
            let acc = 5.0 * action[axis] as f64 / 0.5;
            let (x, v) = analytic(x0[axis] as f64, v0[axis] as f64, acc, step * SUBSTEPS);
            assert!(
                close(robot.pos[axis], x as f32, 1e-5),
                "step {step} axis {axis}: x {} vs {x}",
                robot.pos[axis]
            );
            assert!(
                close(robot.vel[axis], v as f32, 1e-5),
                "step {step} axis {axis}: v {} vs {v}",
                robot.vel[axis]
            );
        }
    }
    assert_eq!(robot.steps, 120);
}

#[test]
fn constant_force_gives_the_semi_implicit_euler_trajectory_3d() {
    let x0 = [0.0f32, 1.0, -1.0];
    let v0 = [-1.0f32, 0.0, 0.75];
    let action = [1.0f32, -0.5, 0.1];
    let mut robot = Pointmass3d::new(x0, v0, [0.0; 3], [0.0; 3]);
    for step in 1..=60u32 {
        robot.step(&action).unwrap();
        for axis in 0..3 {
            let acc = 10.0 * action[axis] as f64;
            let (x, v) = analytic(x0[axis] as f64, v0[axis] as f64, acc, step * SUBSTEPS);
            assert!(close(robot.pos[axis], x as f32, 1e-5));
            assert!(close(robot.vel[axis], v as f32, 1e-5));
        }
    }
}

#[test]
fn actions_are_clamped() {
    let start = Pointmass2d::new([0.0; 2], [0.0; 2], [5.0; 2], [0.0; 2]);
    let (mut a, mut b) = (start, start);
    a.step(&[7.0, -3.0]).unwrap();
    b.step(&[1.0, -1.0]).unwrap();
    assert_eq!(a, b);
    let start = Pointer2d::new([0.0; 2], [0.0; 2], 0.3, 0.0, [1.0, 1.0], 0.0, 0.0);
    let (mut a, mut b) = (start, start);
    a.step(&[-20.0, 1.5]).unwrap();
    b.step(&[-1.0, 1.0]).unwrap();
    assert_eq!(a, b);
}

#[test]
fn zero_action_keeps_constant_velocity() {
    let v = [1.25f32, -0.5];
    let mut robot = Pointmass2d::new([0.0; 2], v, [3.0, 3.0], [1.0, 1.0]);
    for step in 1..=100u32 {
        robot.step(&[0.0, 0.0]).unwrap();
        assert_eq!(robot.vel, v);
        for (p, vel) in robot.pos.iter().zip(v) {
            let x = vel as f64 * DT as f64 * step as f64;
            assert!(close(*p, x as f32, 1e-5));
        }
    }
    let v3 = [0.5f32, -0.25, 1.0];
    let mut robot = Pointmass3d::new([0.0; 3], v3, [3.0; 3], [0.0; 3]);
    for _ in 0..50 {
        robot.step(&[0.0; 3]).unwrap();
        assert_eq!(robot.vel, v3);
    }
}

#[test]
fn pointer_drag_decelerates_monotonically() {
    // Moving along its body x axis, not turning: the motion stays on that axis
    // and the speed follows du/dt = -k u^2, u(t) = u0 / (1 + k u0 t).
    let yaw = 0.7f32;
    let u0 = 6.0f32;
    let mut robot = Pointer2d::new(
        [0.0; 2],
        [u0 * yaw.cos(), u0 * yaw.sin()],
        yaw,
        0.0,
        [10.0, 10.0],
        0.0,
        0.0,
    );
    let k = 3.0 * 0.0189 / 1.0;
    let mut last = u0;
    for step in 1..=300u32 {
        robot.step(&[0.0, 0.0]).unwrap();
        let [u, v] = robot.body_velocity();
        assert!(u > 0.0 && u < last, "step {step}: {u} !< {last}");
        assert!(v.abs() < 1e-4, "no sideways motion: {v}");
        assert!(close(robot.yaw, yaw, 1e-6));
        let t = step as f32 * DT;
        assert!(close(u, u0 / (1.0 + k * u0 * t), 2e-3), "step {step}: {u}");
        last = u;
    }
    // Sideways and spinning: both decay monotonically too.
    let mut robot = Pointer2d::new([0.0; 2], [0.0, -4.0], 0.0, -20.0, [1.0, 1.0], 0.0, 0.0);
    let (mut last_speed, mut last_wz) = (4.0f32, 20.0f32);
    for _ in 0..200 {
        robot.step(&[0.0, 0.0]).unwrap();
        let [u, v] = robot.body_velocity();
        let speed = (u * u + v * v).sqrt();
        assert!(speed < last_speed);
        assert!(robot.wz < 0.0 && robot.wz.abs() < last_wz);
        last_speed = speed;
        last_wz = robot.wz.abs();
        assert!((-PI..=PI).contains(&robot.yaw));
    }
}

#[test]
fn pointer_thrust_and_torque() {
    // Facing +y, thrust pushes along +y with 2 * 5 N on 1 kg.
    let mut robot = Pointer2d::new([0.0; 2], [0.0; 2], FRAC_PI_2, 0.0, [5.0, 5.0], 0.0, 0.0);
    robot.step(&[1.0, 0.0]).unwrap();
    let h = SUBSTEP_DT;
    // First substep: v = 10 h; second: drag on v = 10 h is tiny but present.
    let v1 = 10.0 * h;
    let v2 = v1 + h * (10.0 - 3.0 * 0.0189 * v1 * v1);
    assert!(robot.vel[0].abs() < 1e-6);
    assert!(close(robot.vel[1], v2, 1e-6));
    assert!(close(robot.pos[1], h * v1 + h * v2, 1e-6));
    // Torque 5 N m on 0.0928 kg m^2.
    let mut robot = Pointer2d::new([0.0; 2], [0.0; 2], 0.0, 0.0, [5.0, 5.0], 0.0, 0.0);
    robot.step(&[0.0, -1.0]).unwrap();
    let w1 = -5.0 / 0.0928 * h;
    let w2 = w1 + h * (-5.0 + 3.0 * 0.003354 * w1 * w1) / 0.0928;
    assert!(close(robot.wz, w2, 1e-5));
    assert!(close(robot.yaw, h * w1 + h * w2, 1e-5));
    assert!(robot.pos == [0.0, 0.0] && robot.vel == [0.0, 0.0]);
}

#[test]
fn pointmass_observation_and_features_by_hand() {
    let robot = Pointmass2d::new([1.0, 2.0], [3.0, -4.0], [4.0, 6.0], [0.0, 1.0]);
    let obs = robot.observe();
    // dp, dv, ‖goal_vel‖ - ‖vel‖ = 1 - 5, vel
    assert_eq!(obs, [3.0, 4.0, -3.0, 5.0, -4.0, 3.0, -4.0]);
    let phi = |set| {
        let map = FeatureMap::new(EnvId::Pointmass2d, set).unwrap();
        let mut out = vec![0.0; map.dim()];
        map.phi(&obs, &mut out).unwrap();
        out
    };
    assert_eq!(phi(FeatureSet::Simple), [-3.0, -4.0]);
    assert_eq!(
        phi(FeatureSet::Regular),
        [-3.0, -4.0, -3.0, -5.0, -4.0, 0.0]
    );
    assert_eq!(
        phi(FeatureSet::Augment),
        [-3.0, -4.0, -5.0, -3.0, -5.0, -4.0, 0.0]
    );

    // Exactly 1 m from the goal is not a success (‖dp‖ < 1 is).
    let robot = Pointmass2d::new([1.0, 1.0], [0.0, 0.0], [1.6, 0.2], [0.0, 0.0]);
    let obs = robot.observe();
    assert_close_slice(&obs, &[0.6, -0.8, 0.0, 0.0, 0.0, 0.0, 0.0], 1e-6);
    let map = FeatureMap::new(EnvId::Pointmass2d, FeatureSet::Augment).unwrap();
    let phi: [f32; 7] = map.phi_array(&obs).unwrap();
    assert_close_slice(&phi, &[-0.6, -0.8, -1.0, 0.0, 0.0, 0.0, 0.0], 1e-6);
    assert_eq!(success(EnvId::Pointmass2d, &obs), Ok(0.0));
    // Closer: success.
    let robot = Pointmass2d::new([1.0, 1.0], [0.0, 0.0], [1.3, 0.6], [0.0, 0.0]);
    let obs = robot.observe();
    let phi: [f32; 7] = map.phi_array(&obs).unwrap();
    assert_close_slice(&phi, &[-0.3, -0.4, -0.5, 0.0, 0.0, 0.0, 1.0], 1e-6);
    assert_eq!(success(EnvId::Pointmass2d, &obs), Ok(1.0));

    let robot = Pointmass3d::new(
        [1.0, 0.0, -1.0],
        [1.0, 2.0, 2.0],
        [2.0, 2.0, 1.0],
        [0.0, 0.0, 2.0],
    );
    let obs = robot.observe();
    assert_eq!(obs, [1.0, 2.0, 2.0, -1.0, -2.0, 0.0, -1.0, 1.0, 2.0, 2.0]);
    let map = FeatureMap::new(EnvId::Pointmass3d, FeatureSet::Augment).unwrap();
    let phi: [f32; 9] = map.phi_array(&obs).unwrap();
    assert_eq!(phi, [-1.0, -2.0, -2.0, -3.0, -1.0, -2.0, -0.0, -1.0, 0.0]);
    let map = FeatureMap::new(EnvId::Pointmass3d, FeatureSet::Regular).unwrap();
    let phi: [f32; 8] = map.phi_array(&obs).unwrap();
    assert_eq!(phi, [-1.0, -2.0, -2.0, -1.0, -2.0, -0.0, -1.0, 0.0]);
    let map = FeatureMap::new(EnvId::Pointmass3d, FeatureSet::Simple).unwrap();
    assert_eq!(map.phi_array::<3>(&obs).unwrap(), [-1.0, -2.0, -2.0]);
    assert_eq!(goal_distance(EnvId::Pointmass3d, &obs), Ok(3.0));
}

#[test]
fn pointer_observation_and_features_by_hand() {
    // Facing +y (body x = world y, body y = world -x); the heading error
    // pi/2 - (-pi/2 - 0.5) = pi + 0.5 wraps to -pi + 0.5.
    let robot = Pointer2d::new(
        [1.0, 1.0],
        [2.0, 3.0],
        FRAC_PI_2,
        1.5,
        [4.0, 5.0],
        1.0,
        -FRAC_PI_2 - 0.5,
    );
    let obs = robot.observe();
    // dp world (3, 4) -> body (4, -3); vel world (2, 3) -> body (3, -2), minus (1, 0).
    let want = [-PI + 0.5, 1.0, 0.0, 4.0, -3.0, 2.0, -2.0, 1.0, 2.0, 0.0];
    for (i, (g, w)) in obs.iter().zip(&want).enumerate() {
        assert!((g - w).abs() < 1e-5, "obs {i}: {g} vs {w}");
    }
    let map = FeatureMap::new(EnvId::Pointer2d, FeatureSet::Regular).unwrap();
    let phi: [f32; 5] = map.phi_array(&obs).unwrap();
    let want = [-5.0, -(8.0f32).sqrt(), -(PI - 0.5), -1.0, 0.0];
    for (g, w) in phi.iter().zip(&want) {
        assert!((g - w).abs() < 1e-5, "{phi:?} vs {want:?}");
    }
    assert!((goal_distance(EnvId::Pointer2d, &obs).unwrap() - 5.0).abs() < 1e-5);

    // Wrap-around the other way: yaw -3, goal +3: -6 -> 2 pi - 6.
    let robot = Pointer2d::new([0.0; 2], [0.0; 2], -3.0, 0.5, [0.5, 0.0], 0.0, 3.0);
    let obs = robot.observe();
    assert!((obs[0] - (2.0 * PI - 6.0)).abs() < 1e-5, "{}", obs[0]);
    assert!((obs[1] - (-3.0f32).sin()).abs() < 1e-6);
    assert!((obs[2] - (-3.0f32).cos()).abs() < 1e-6);
    assert_eq!(obs[7], 0.0);
    let phi: [f32; 5] = map.phi_array(&obs).unwrap();
    assert!((phi[0] + 0.5).abs() < 1e-6);
    assert!((phi[2] + (2.0 * PI - 6.0)).abs() < 1e-5);
    assert_eq!(phi[4], 1.0);
    // Exactly opposite headings sit on the boundary: |obs0| = pi.
    let robot = Pointer2d::new([0.0; 2], [0.0; 2], PI, 0.0, [0.5, 0.0], 0.0, 0.0);
    assert!((robot.observe()[0].abs() - PI).abs() < 1e-6);
}

#[test]
fn pointer_yaw_stays_wrapped_while_turning() {
    let mut robot = Pointer2d::new([0.0; 2], [0.0; 2], 3.1, 15.0, [2.0, 0.0], 0.0, -3.1);
    let mut crossed = false;
    for _ in 0..120 {
        let before = robot.yaw;
        robot.step(&[0.0, 1.0]).unwrap();
        assert!((-PI..=PI).contains(&robot.yaw));
        crossed |= before > 0.0 && robot.yaw < 0.0;
        let o = robot.observe();
        assert!((-PI..=PI).contains(&o[0]));
        assert!((o[1] * o[1] + o[2] * o[2] - 1.0).abs() < 1e-5);
    }
    assert!(crossed, "the test should cross +pi -> -pi");
}

#[test]
fn pointmass_fails_exactly_beyond_the_bound() {
    // ‖dp‖^2 = 200 is still fine; anything beyond fails (2-D).
    let mut robot = Pointmass2d::new([0.0; 2], [0.0; 2], [10.0, 10.0], [0.0; 2]);
    assert!(!robot.failed());
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Running));
    let mut robot = Pointmass2d::new([0.0; 2], [0.0; 2], [10.0, 10.001], [0.0; 2]);
    assert!(robot.failed());
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Failure));
    // Crossing the bound during a step: moving away at 1 m/s from 14.13 m.
    let mut robot = Pointmass2d::new([0.0; 2], [-1.0, 0.0], [14.13, 0.0], [0.0; 2]);
    let mut steps = 0;
    while robot.step(&[0.0, 0.0]) == Ok(StepOutcome::Running) {
        steps += 1;
        assert!(steps < 100);
    }
    let dp = robot.goal_offset();
    assert!(dp[0] * dp[0] > 200.0);
    assert!((dp[0] - DT) * (dp[0] - DT) <= 200.0, "failed one step late");
    // 3-D: the bound is 300.
    let robot = Pointmass3d::new([0.0; 3], [0.0; 3], [10.0; 3], [0.0; 3]);
    assert!(!robot.failed());
    let robot = Pointmass3d::new([0.0; 3], [0.0; 3], [10.0, 10.0, 10.001], [0.0; 3]);
    assert!(robot.failed());
    // NaN state counts as failed.
    let robot = Pointmass2d::new([f32::NAN, 0.0], [0.0; 2], [0.0; 2], [0.0; 2]);
    assert!(robot.failed());
}

#[test]
fn pointer_fails_exactly_beyond_the_bounds() {
    let at =
        |goal_x: f32, wz: f32| Pointer2d::new([0.0; 2], [0.0; 2], 0.0, wz, [goal_x, 0.0], 0.0, 0.0);
    assert!(!at(16.0, 0.0).failed());
    assert!(at(16.001, 0.0).failed());
    assert!(!at(1.0, 70.0).failed());
    assert!(!at(1.0, -70.0).failed());
    assert!(at(1.0, 70.01).failed());
    assert!(at(1.0, -70.01).failed());
    assert_eq!(at(16.001, 0.0).step(&[0.0, 0.0]), Ok(StepOutcome::Failure));
    // Drag slows 100 rad/s by ~17 rad/s in a step: still beyond 70.
    let mut robot = at(1.0, 100.0);
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Failure));
    assert!(robot.wz > 70.0);
    // 75 rad/s drops below 70 within the step: not a failure.
    let mut robot = at(1.0, 75.0);
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Running));
    assert!(robot.wz < 70.0);
}

#[test]
fn episodes_time_out_after_500_steps() {
    let mut robot = Pointmass2d::new([0.0; 2], [0.0; 2], [1.0, 1.0], [0.0; 2]);
    for step in 1..EPISODE_STEPS {
        assert_eq!(
            robot.step(&[0.0, 0.0]),
            Ok(StepOutcome::Running),
            "step {step}"
        );
    }
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Timeout));
    assert_eq!(robot.steps(), 500);
    // The robot does not reset itself; stepping on keeps reporting the timeout.
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Timeout));

    // Failure wins over a timeout on the same step.
    let mut robot = Pointer2d::new([0.0; 2], [0.0; 2], 0.0, 0.0, [20.0, 0.0], 0.0, 0.0);
    robot.steps = EPISODE_STEPS - 1;
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Failure));
    let mut robot = Pointer2d::new([0.0; 2], [0.0; 2], 0.0, 0.0, [2.0, 0.0], 0.0, 0.0);
    robot.steps = EPISODE_STEPS - 1;
    assert_eq!(robot.step(&[0.0, 0.0]), Ok(StepOutcome::Timeout));
}

#[test]
fn non_finite_actions_are_rejected_and_change_nothing() {
    let mut rng = seeded(3);
    let mut pm = Pointmass2d::sampled(&mut rng);
    pm.step(&[0.1, 0.2]).unwrap();
    let before = pm;
    assert_eq!(
        pm.step(&[0.0, f32::NAN]),
        Err(EnvError::NonFiniteAction { index: 1 })
    );
    assert_eq!(
        pm.step(&[f32::NEG_INFINITY, 0.0]),
        Err(EnvError::NonFiniteAction { index: 0 })
    );
    assert_eq!(pm, before);

    let mut pm3 = Pointmass3d::sampled(&mut rng);
    let before = pm3;
    assert_eq!(
        pm3.step(&[0.0, 0.0, f32::INFINITY]),
        Err(EnvError::NonFiniteAction { index: 2 })
    );
    assert_eq!(pm3, before);

    let mut ptr = Pointer2d::sampled(&mut rng);
    ptr.step(&[0.5, 0.5]).unwrap();
    let before = ptr;
    assert_eq!(
        ptr.step(&[f32::NAN, f32::NAN]),
        Err(EnvError::NonFiniteAction { index: 0 })
    );
    assert_eq!(ptr, before);
    assert_eq!(ptr.steps(), 1);
}

#[test]
fn resets_draw_from_the_spec_ranges() {
    let mut rng = seeded(11);
    let mut pm = Pointmass2d::default();
    let mut ptr = Pointer2d::default();
    let mut pm3 = Pointmass3d::default();
    for _ in 0..2000 {
        pm.steps = 17;
        pm.pos = [4.0, 4.0];
        pm.reset(&mut rng);
        assert_eq!((pm.pos, pm.steps), ([0.0; 2], 0));
        assert!(pm.vel.iter().all(|v| (-1.0..1.0).contains(v)));
        assert!(pm.goal_pos.iter().all(|v| (-10.0..10.0).contains(v)));
        assert!(pm.goal_vel.iter().all(|v| (-3.0..3.0).contains(v)));
        assert!(!pm.failed());

        pm3.reset(&mut rng);
        assert_eq!(pm3.pos, [0.0; 3]);
        assert!(pm3.vel.iter().all(|v| (-1.0..1.0).contains(v)));
        assert!(pm3.goal_pos.iter().all(|v| (-10.0..10.0).contains(v)));
        assert!(pm3.goal_vel.iter().all(|v| (-3.0..3.0).contains(v)));
        assert!(!pm3.failed());

        ptr.reset(&mut rng);
        assert_eq!((ptr.pos, ptr.steps), ([0.0; 2], 0));
        assert!((-PI..PI).contains(&ptr.yaw) && (-PI..PI).contains(&ptr.goal_yaw));
        assert!(ptr.vel.iter().all(|v| (-1.0..1.0).contains(v)) && (-1.0..1.0).contains(&ptr.wz));
        assert!(ptr.goal_pos.iter().all(|v| (-10.0..10.0).contains(v)));
        assert!((-3.0..3.0).contains(&ptr.goal_vx));
        assert!(!ptr.failed());
    }
    // The same seed gives the same episode.
    let (mut a, mut b) = (seeded(5), seeded(5));
    assert_eq!(Pointer2d::sampled(&mut a), Pointer2d::sampled(&mut b));
    assert_eq!(Pointmass2d::sampled(&mut a), Pointmass2d::sampled(&mut b));
}

#[test]
fn feature_dims_and_errors() {
    for env in EnvId::ALL {
        for set in FeatureSet::ALL {
            match FeatureMap::new(env, set) {
                Ok(map) => {
                    assert_eq!(Some(map.dim()), feature_dim(env, set));
                    assert!(map.dim() <= MAX_FEATURES);
                    let obs = vec![0.5; env.obs_dim()];
                    let mut out = vec![0.0; map.dim()];
                    map.phi(&obs, &mut out).unwrap();
                    assert!(out.iter().all(|x| x.is_finite()));
                    assert_eq!(
                        map.phi(&obs[1..], &mut out),
                        Err(TaskError::ObservationLength {
                            env,
                            expected: env.obs_dim(),
                            got: env.obs_dim() - 1
                        })
                    );
                    assert_eq!(
                        map.phi(&obs, &mut out[1..]),
                        Err(TaskError::FeatureLength {
                            expected: map.dim(),
                            got: map.dim() - 1
                        })
                    );
                    for preset in Preset::ALL {
                        assert_eq!(Weights::preset(env, set, preset).unwrap().len(), map.dim());
                    }
                }
                Err(e) => {
                    assert_eq!(feature_dim(env, set), None);
                    assert_eq!(e, TaskError::NoSuchFeatureSet { env, features: set });
                    assert!(Weights::preset(env, set, Preset::Train).is_err());
                }
            }
        }
    }
    let e = FeatureMap::new(EnvId::Pointer2d, FeatureSet::Simple).unwrap_err();
    assert_eq!(
        e.to_string(),
        "env pointer2d has no feature set simple (it has: regular)"
    );
    assert_eq!(EnvId::from_name("pointer2d"), Some(EnvId::Pointer2d));
    assert_eq!(FeatureSet::from_name("augment"), Some(FeatureSet::Augment));
    assert_eq!(Preset::from_name("eval-hov"), Some(Preset::EvalHov));
    assert_eq!(EnvId::from_name("cartpole"), None);
}

#[test]
fn presets_expand_per_group() {
    let w = |env, set, p| Weights::preset(env, set, p).unwrap().as_slice().to_vec();
    use EnvId::*;
    use FeatureSet::*;
    use Preset::*;
    #[rustfmt::skip]
    let cases: [(EnvId, FeatureSet, Preset, &[f32]); 15] = [
        (Pointmass2d, Regular, Train,   &[0.0, 0.0, 1.0, 1.0, 0.0, 0.0]),
        (Pointmass2d, Regular, EvalNav, &[1.0, 1.0, 0.0, 0.0, 0.0, 10.0]),
        (Pointmass2d, Regular, EvalHov, &[0.0, 0.0, 0.0, 0.0, 1.0, 10.0]),
        (Pointmass2d, Regular, Single,  &[1.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        (Pointmass2d, Simple,  Train,   &[0.0, 0.0]),
        (Pointmass2d, Simple,  EvalNav, &[1.0, 1.0]),
        (Pointmass2d, Augment, Train,   &[0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]),
        (Pointmass2d, Augment, EvalNav, &[1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 10.0]),
        (Pointmass2d, Augment, EvalHov, &[0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 10.0]),
        (Pointer2d,   Regular, Train,   &[0.0, 1.0, 0.5, 0.0, 0.0]),
        (Pointer2d,   Regular, EvalNav, &[1.0, 0.0, 0.0, 0.0, 10.0]),
        (Pointer2d,   Regular, EvalHov, &[0.0, 1.0, 0.0, 0.0, 10.0]),
        (Pointer2d,   Regular, Single,  &[1.0, 0.0, 0.0, 0.0, 1.0]),
        (Pointmass3d, Regular, Train,   &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 0.0]),
        (Pointmass3d, Augment, EvalHov, &[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 10.0]),
    ];
    for (env, set, preset, want) in cases {
        assert_eq!(w(env, set, preset), want, "{env} {set} {preset:?}");
    }
    let g = Weights::from_groups(Pointmass3d, Augment, [1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
    assert_eq!(g.as_slice(), &[1.0, 1.0, 1.0, 2.0, 3.0, 3.0, 3.0, 4.0, 5.0]);
    assert_eq!(g.to_array::<9>().unwrap()[3], 2.0);
    assert!(g.to_array::<8>().is_err());
    assert!(Weights::from_slice(&[0.0; 10]).is_err());
}

#[test]
fn rewards_are_phi_dot_w() {
    let robot = Pointmass2d::new([1.0, 2.0], [3.0, -4.0], [4.0, 6.0], [0.0, 1.0]);
    let obs = robot.observe();
    let map = FeatureMap::new(EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
    // phi = [-3, -4, -3, -5, -4, 0]
    let w = Weights::preset(EnvId::Pointmass2d, FeatureSet::Regular, Preset::Train).unwrap();
    assert_eq!(map.reward(&obs, w.as_slice()), Ok(-8.0));
    let nav = Weights::preset(EnvId::Pointmass2d, FeatureSet::Regular, Preset::EvalNav).unwrap();
    assert_eq!(map.reward(&obs, nav.as_slice()), Ok(-7.0));
    let phi: [f32; 6] = map.phi_array(&obs).unwrap();
    assert_eq!(nav.reward(&phi), Ok(-7.0));
    assert_eq!(dot(&phi, nav.as_slice()), Ok(-7.0));
    assert!(map.reward(&obs, &[1.0; 5]).is_err());
    assert!(nav.reward(&phi[..5]).is_err());
}

#[test]
fn mixture_switches_at_three_metres_and_hovers_at_exactly_three() {
    let m = Mixture::eval(EnvId::Pointmass2d, FeatureSet::Regular).unwrap();
    let task = Task::Mixture(m);
    let obs_at =
        |dx: f32, dy: f32| Pointmass2d::new([0.0; 2], [0.0; 2], [dx, dy], [0.0; 2]).observe();
    // At exactly the switch distance the robot hovers (d <= 3), as in the reference.
    assert_eq!(task.weights(&obs_at(3.0, 0.0)).unwrap(), m.hov());
    assert_eq!(task.weights(&obs_at(0.0, -3.0)).unwrap(), m.hov());
    assert_eq!(task.weights(&obs_at(3.0001, 0.0)).unwrap(), m.nav());
    assert_eq!(task.weights(&obs_at(2.9999, 0.0)).unwrap(), m.hov());
    assert_eq!(task.weights(&obs_at(1.8, 2.4)).unwrap(), m.hov()); // exactly 3
    assert_eq!(task.weights(&obs_at(1.8, 2.4001)).unwrap(), m.nav());
    assert_eq!(m.phase(3.0), Some(Phase::Hov));
    assert_eq!(m.phase(f32::NAN), None);
    assert_eq!(m.switch_distance(), 3.0);
    assert_eq!(task.dim(), 6);
    assert!(task.weights(&[0.0; 6]).is_err());

    // The pointer switches on obs 3-4 (body-frame goal offset, same norm).
    let m = Mixture::eval(EnvId::Pointer2d, FeatureSet::Regular).unwrap();
    let at = |gx: f32, gy: f32| {
        Pointer2d::new(
            [1.0, 1.0],
            [2.0, 0.0],
            2.0,
            1.0,
            [1.0 + gx, 1.0 + gy],
            3.0,
            0.0,
        )
        .observe()
    };
    assert_eq!(m.select(&at(0.0, 3.01)).unwrap(), (Phase::Nav, m.nav()));
    assert_eq!(m.select(&at(2.0, 2.0)).unwrap(), (Phase::Hov, m.hov()));
    assert_eq!(
        m.select(&at(f32::NAN, 0.0)),
        Err(TaskError::NonFiniteObservation)
    );
    assert_eq!(m.nav().as_slice(), &[1.0, 0.0, 0.0, 0.0, 10.0]);
    assert_eq!(m.hov().as_slice(), &[0.0, 1.0, 0.0, 0.0, 10.0]);

    // Fixed tasks ignore the observation.
    let task = Task::preset(EnvId::Pointer2d, FeatureSet::Regular, Preset::Train).unwrap();
    assert_eq!(
        task.weights(&at(0.0, 0.1)).unwrap().as_slice(),
        &[0.0, 1.0, 0.5, 0.0, 0.0]
    );
    let short = Weights::from_slice(&[1.0; 4]).unwrap();
    assert!(Mixture::new(EnvId::Pointer2d, *m.nav(), short, 3.0).is_err());
    for bad in [-1.0, f32::NAN, f32::INFINITY] {
        assert_eq!(
            Mixture::new(EnvId::Pointer2d, *m.nav(), *m.hov(), bad),
            Err(TaskError::BadSwitchDistance)
        );
    }
    let nan = Weights::from_slice(&[1.0, f32::NAN, 0.0, 0.0, 0.0]).unwrap();
    assert_eq!(
        Mixture::new(EnvId::Pointer2d, *m.nav(), nan, 3.0),
        Err(TaskError::NonFiniteWeight { index: 1 })
    );
    // A mixture of plain arrays switches the same way (the on-board form).
    let arr = Mixture::new(EnvId::Pointer2d, [1.0f32; 5], [2.0; 5], 2.5).unwrap();
    assert_eq!(arr.phase(2.5), Some(Phase::Hov));
    assert_eq!(arr.phase(2.5001), Some(Phase::Nav));
}

#[test]
fn observation_reflects_the_state_after_the_step() {
    let mut robot = Pointmass2d::new([0.0; 2], [0.0; 2], [2.0, 0.0], [0.0; 2]);
    robot.step(&[1.0, 0.0]).unwrap();
    let obs = robot.observe();
    assert!(close(obs[0], 2.0 - robot.pos[0], 1e-6));
    assert!(obs[0] < 2.0 && obs[5] > 0.0);
}
