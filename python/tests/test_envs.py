"""The Gymnasium environments and the vector env, checked by Gymnasium itself."""

import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import sfcomp

IDS = sorted(sfcomp.ENV_IDS)
SHAPES = [
    ("sfcomp/Pointmass2D-v0", "simple", 2),
    ("sfcomp/Pointmass2D-v0", "regular", 6),
    ("sfcomp/Pointmass2D-v0", "augment", 7),
    ("sfcomp/Pointer2D-v0", "regular", 5),
    ("sfcomp/Pointmass3D-v0", "simple", 3),
    ("sfcomp/Pointmass3D-v0", "regular", 8),
    ("sfcomp/Pointmass3D-v0", "augment", 9),
]


@pytest.mark.parametrize("env_id,features,d", SHAPES)
def test_gymnasium_check_env_passes(env_id, features, d):
    env = gym.make(env_id, features=features, task="eval-nav", render_mode="rgb_array")
    with warnings.catch_warnings():
        # Unbounded observation spaces are what these robots have (positions, velocities).
        warnings.filterwarnings("ignore", message=".*Box observation space m.* value is -?infinity.*")
        check_env(env.unwrapped)
    obs, info = env.reset(seed=3)
    assert info["phi"].shape == (d,)
    obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
    # reward = phi . w, phi after the step
    assert reward == pytest.approx(float(np.dot(info["phi"].astype(np.float64), env.unwrapped.task)), rel=1e-5)


def test_robot_and_feature_set_names_are_case_insensitive_alike():
    env = sfcomp.VectorEnv(2, robot="PointMass2D", features="Augment")
    obs, info = env.reset(seed=0)
    assert obs.shape == (2, 7) and info["phi"].shape == (2, 7)


def test_termination_and_truncation_as_the_trainer_counts_them():
    env = gym.make("sfcomp/Pointmass2D-v0").unwrapped
    env.reset(seed=0)
    zero = np.zeros(2, np.float32)
    for t in range(1, 501):
        _, _, terminated, truncated, _ = env.step(zero)
        if t < 500:
            assert not terminated and not truncated, t
    # Standing still never fails; the 500th step is a timeout, not terminal.
    assert truncated and not terminated
    # Full thrust away from the goal ends in a failure (terminal, not truncated).
    obs, _ = env.reset(seed=1)
    away = np.sign(obs[:2]).astype(np.float32)  # obs[:2] is the goal minus the position
    for _ in range(500):
        _, _, terminated, truncated, _ = env.step(-away)
        if terminated or truncated:
            break
    assert terminated and not truncated


@pytest.mark.parametrize("env_id", IDS)
def test_the_vector_env_equals_n_single_envs(env_id):
    n, seed = 5, 11
    robot = sfcomp.ENV_IDS[env_id]
    ours = sfcomp.VectorEnv(n, robot=robot, features="regular", task="eval-hov")
    reference = SyncVectorEnv(
        [lambda: gym.make(env_id, features="regular", task="eval-hov").unwrapped for _ in range(n)],
        autoreset_mode=AutoresetMode.NEXT_STEP,
    )
    assert ours.metadata["autoreset_mode"] == reference.metadata["autoreset_mode"]
    assert ours.single_observation_space == reference.single_observation_space
    assert ours.single_action_space == reference.single_action_space
    assert ours.observation_space == reference.observation_space
    assert ours.action_space == reference.action_space
    a, ia = ours.reset(seed=seed)
    b, ib = reference.reset(seed=seed)
    assert data_equivalence((a, ia), (b, ib), exact=True)
    rng = np.random.default_rng(0)
    dones = 0
    # 1100 steps: through timeouts (500), failures under strong random pushes, and autoresets.
    for t in range(1100):
        act = np.clip(rng.normal(0.3, 1.0, size=(n, ours._core.action_dim)), -1, 1).astype(np.float32)
        x = ours.step(act)
        y = reference.step(act)
        assert data_equivalence(x, y, exact=True), f"step {t}"
        dones += int(np.sum(x[2] | x[3]))
    assert dones >= n


def test_a_task_can_change_while_the_robots_fly():
    env = sfcomp.VectorEnv(3, robot="pointer2d", task="eval-nav")
    env.reset(seed=0)
    act = np.zeros((3, 2), np.float32)
    _, r_nav, *_ , info = env.step(act)
    env.set_task("eval-hov")
    _, r_hov, *_, info2 = env.step(act)
    w = env.task
    assert np.allclose(r_hov, info2["phi"].astype(np.float64) @ w.astype(np.float64), rtol=1e-5)
    assert not np.allclose(r_nav, r_hov)


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: sfcomp.VectorEnv(2, robot="quadrotor"), "unknown robot `quadrotor`"),
        (lambda: sfcomp.VectorEnv(2, robot="pointer2d", features="simple"), "pointer2d"),
        (lambda: sfcomp.VectorEnv(2, task=[1.0, 2.0]), "task has 2 weights"),
        (lambda: sfcomp.VectorEnv(2, task=[float("nan")] * 6), "finite"),
        (lambda: sfcomp.VectorEnv(2, task="hover"), "unknown task preset `hover`"),
        (lambda: sfcomp.VectorEnv(0), "num_envs must be at least 1"),
        (lambda: sfcomp.VectorEnv(-3), "num_envs must be at least 1, got -3"),
        # 2**40 aborted the interpreter allocating 61 TB; 2**64 - 1 panicked.
        (lambda: sfcomp.VectorEnv(2**40), "num_envs must be between 1 and 16777216"),
        (lambda: sfcomp._core.VecEnv("pointmass2d", 2**64 - 1), "num_envs must be between 1 and 16777216"),
        # Finite in Python, infinite as float32 (it said "is inf").
        (lambda: sfcomp.VectorEnv(2, task=[1.0, 1.0, 1e39, 0.0, 0.0, 0.0]), "task weight 2 is 1e39, beyond float32's range"),
        (lambda: sfcomp.VectorEnv(2, task=bytes(range(1, 7))), "not bytes"),
        # A bytearray was six zero weights, without a word.
        (lambda: sfcomp.VectorEnv(2, task=bytearray(6)), "not a bytearray"),
        (lambda: sfcomp.VectorEnv(2, task=memoryview(bytes(6))), "not a memoryview"),
        (lambda: sfcomp.VectorEnv(2, task=[1.0, "x", 0, 0, 0, 0]), "weight 1 is 'x'"),
        (lambda: sfcomp.VectorEnv(2, task=[10**400] * 6), r"weight 0 is 1000000000"),
    ],
)
def test_bad_construction_is_a_value_error_naming_the_problem(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_names_that_are_no_strings_are_type_errors_naming_the_argument(golden_pm2d):
    with pytest.raises(TypeError, match="robot must be a string .*, got NoneType"):
        sfcomp.VectorEnv(2, robot=None)
    with pytest.raises(TypeError, match="features must be a string .*, got int"):
        gym.make("sfcomp/Pointmass2D-v0", features=3)
    model = sfcomp.load(golden_pm2d[1])
    obs, w = np.zeros((1, 7), np.float32), np.ones(6, np.float32)
    with pytest.raises(TypeError, match="rule must be a string .*, got int"):
        model.act(obs, w, rule=5)
    with pytest.raises(TypeError, match="mode must be a string .*, got NoneType"):
        model.act(obs, w, rule="dac", mode=None)


def test_a_closed_vector_env_says_so_as_gymnasiums_do():
    env = sfcomp.VectorEnv(2)
    assert not env.closed
    env.close()
    assert env.closed


def test_a_robot_count_past_the_limit_or_bool_is_refused_by_name():
    # 2**64 was an OverflowError naming no argument.
    with pytest.raises(ValueError, match="num_envs must be between 1 and 16777216, got 18446744073709551616"):
        sfcomp.VectorEnv(2**64)
    with pytest.raises(TypeError, match="num_envs must be an integer, got bool"):
        sfcomp.VectorEnv(True)


def test_a_reset_refuses_what_it_cannot_do_and_a_step_needs_a_reset_and_an_open_env():
    v = sfcomp.VectorEnv(3)
    # reset_mask was ignored: every robot was reset.
    with pytest.raises(ValueError, match=r"reset options are not supported, got \['reset_mask'\]"):
        v.reset(options={"reset_mask": np.array([True, False, False])})
    with pytest.raises(TypeError, match="seed must be one integer"):
        v.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seed must be between 0 and 2"):
        v.reset(seed=2**64)
    # Stepped before a reset, it returned a default robot at its goal.
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        v.step(np.zeros((3, 2), np.float32))
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        sfcomp.SfcompEnv().step(np.zeros(2, np.float32))
    v.reset(seed=2**64 - 1)
    v.step(np.zeros((3, 2), np.float32))
    with pytest.raises(ValueError, match=r"got a numpy scalar \(float32\)"):
        v.step(np.float32(0))
    v.close()
    with pytest.raises(gym.error.ClosedEnvironmentError, match="step"):
        v.step(np.zeros((3, 2), np.float32))
    with pytest.raises(gym.error.ClosedEnvironmentError, match="reset"):
        v.reset(seed=1)


@pytest.mark.parametrize("n", [1.7, "3", None])
def test_a_robot_count_that_is_no_integer_is_refused_not_rounded(n):
    with pytest.raises(TypeError, match="num_envs must be an integer"):
        sfcomp.VectorEnv(n)


def test_a_reward_past_float32_is_the_f64_sum_not_nan():
    # phi . w overflows f32 at these weights; it used to come back NaN / -inf.
    w = [3e38, -3e38, 0.0, 0.0, 0.0, 0.0]
    env = sfcomp.VectorEnv(3, task=w)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.full((3, 2), 0.5, np.float32))
    assert np.all(np.isfinite(reward)), reward
    want = info["phi"].astype(np.float64) @ np.array(w, np.float32).astype(np.float64)
    assert np.allclose(reward, want, rtol=1e-6), (reward, want)


def test_the_cores_arrays_in_fortran_order_are_refused_not_read_transposed():
    # The wrappers make their arrays C-contiguous; the extension itself read a
    # Fortran-order array column by column.
    env = sfcomp._core.VecEnv("pointmass2d", 3)
    env.reset(0)
    with pytest.raises(ValueError, match="actions must be C-contiguous"):
        env.step(np.asfortranarray(np.zeros((3, 2), np.float32)))


def test_bad_actions_are_value_errors_with_the_cores_message_and_change_nothing():
    env = sfcomp.VectorEnv(2)
    obs, _ = env.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be float32, got float64"):
        env.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"actions has shape \(3, 2\), expected \(2, 2\)"):
        env.step(np.zeros((3, 2), np.float32))
    bad = np.zeros((2, 2), np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="robot 1: action component 0 is not finite"):
        env.step(bad)
    # Nothing moved: the next good step continues from the reset state.
    good = np.zeros((2, 2), np.float32)
    ref = sfcomp.VectorEnv(2)
    ref.reset(seed=0)
    assert data_equivalence(env.step(good), ref.step(good), exact=True)
    single = gym.make("sfcomp/Pointer2D-v0").unwrapped
    single.reset(seed=0)
    with pytest.raises(ValueError, match="action component 1 is not finite"):
        single.step(np.array([0.0, np.inf], np.float32))


def test_a_nan_action_of_a_robot_that_autoresets_is_ignored_as_gymnasium_does():
    env, ref = sfcomp.VectorEnv(2), sfcomp.VectorEnv(2)
    z = np.zeros((2, 2), np.float32)
    for e in (env, ref):
        e.reset(seed=0)
        # Standing still, both robots reach the time limit on one step.
        for _ in range(1000):
            if e.step(z)[3].all():
                break
        else:
            pytest.fail("the robots never reached their time limit together")
    # Both robots reset on this step: their actions are not used.
    a = z.copy()
    a[0] = np.nan
    assert data_equivalence(env.step(a), ref.step(z), exact=True)
    # On the next step they fly again: a NaN is refused.
    with pytest.raises(ValueError, match="robot 0: action component 0 is not finite"):
        env.step(a)


def test_a_forked_child_steps_a_large_vector_env():
    # The robots of more than one chunk step on a thread pool: a child made by
    # fork after the parent used it builds its own (it waited forever).
    n = 3000
    env = sfcomp.VectorEnv(n)
    env.reset(seed=0)
    env.step(np.zeros((n, 2), np.float32))
    with warnings.catch_warnings():
        # Python 3.12 warns of fork() in a process with threads: that is the case tested.
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # pragma: no cover - the child
        import signal

        signal.alarm(20)
        try:
            c = sfcomp.VectorEnv(n)
            c.reset(seed=0)
            obs = c.step(np.zeros((n, 2), np.float32))[0]
            os._exit(0 if obs.shape == (n, 7) else 3)
        except BaseException:
            os._exit(4)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    # And the parent's pool still serves it.
    env.step(np.zeros((n, 2), np.float32))


def test_make_vec_gives_the_rust_vector_env():
    v = gym.make_vec("sfcomp/Pointer2D-v0", num_envs=4, vectorization_mode="vector_entry_point", task="eval-hov")
    assert isinstance(v, sfcomp.VectorEnv) and v.num_envs == 4
    obs, info = v.reset(seed=0)
    assert obs.shape == (4, 10) and obs.dtype == np.float32 and info["phi"].shape == (4, 5)


def _data(a):
    return a.__array_interface__["data"][0]


def test_what_a_step_returned_stays_as_it_was_while_it_is_held():
    env = sfcomp.VectorEnv(64, robot="pointmass2d")
    env.reset(seed=5)
    rng = np.random.default_rng(0)
    act = lambda: rng.uniform(-1, 1, (64, 2)).astype(np.float32)  # noqa: E731
    first = env.step(act())
    frozen = [x.copy() for x in first[:4]] + [first[4]["phi"].copy()]
    view = first[0][:, :2]  # a view holds its base
    for _ in range(10):
        env.step(act())
    held = list(first[:4]) + [first[4]["phi"]]
    for a, b in zip(held, frozen):
        assert np.array_equal(a, b)
    assert np.array_equal(view, frozen[0][:, :2])


def test_a_vector_env_used_from_two_threads_at_once_refuses_the_second_by_name():
    # A step of many robots runs without the GIL; a call from another thread
    # meanwhile was pyo3's "Already mutably borrowed", naming nothing.
    import threading
    import time

    n = 200_000
    env = sfcomp.VectorEnv(n, robot="pointmass2d")
    env.reset(seed=1)
    zero = np.zeros((n, 2), np.float32)
    refused, other, stop = [], [], threading.Event()

    def calls(call):
        try:
            call()
        except RuntimeError as e:
            if "in use by another thread" in str(e):
                refused.append(str(e))
            else:
                other.append(repr(e))
        except Exception as e:  # noqa: BLE001 - anything else fails the test
            other.append(repr(e))

    def stepping():
        while not stop.is_set():
            calls(lambda: env.step(zero))

    t = threading.Thread(target=stepping)
    t.start()
    deadline = time.monotonic() + 20
    try:
        while not refused and not other and time.monotonic() < deadline:
            calls(lambda: env.step(zero))
            calls(lambda: env.task)
            assert env.num_envs == n  # fixed at construction: no lock to meet
    finally:
        stop.set()
        t.join()
    assert not other, other
    assert refused and "make one env per thread" in refused[0]
    obs, reward, terminated, truncated, info = env.step(zero)
    assert np.isfinite(obs).all() and obs.shape == (n, 7)


def test_released_outputs_are_reused_and_reshaped_ones_are_not():
    env = sfcomp.VectorEnv(64, robot="pointer2d")
    env.reset(seed=5)
    zero = np.zeros((64, 2), np.float32)
    seen = set()
    for _ in range(20):
        obs, *_ = env.step(zero)
        seen.add(_data(obs))
        del obs
    # The loop holds at most one observation array at a time: a few buffers serve it.
    assert len(seen) <= 3
    obs, *_ = env.step(zero)
    obs.shape = (64 * 10,)  # changed in place by the caller, then released
    obs.dtype = np.int32
    del obs
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(zero)
        assert obs.shape == (64, 10) and obs.dtype == np.float32
        assert reward.dtype == np.float64 and terminated.dtype == np.bool_
        del obs, reward, terminated, truncated, info
    # Recycled buffers hold this step's values, not stale ones: equal to those
    # of an env whose every output is kept (so that it never recycles one).
    a, b = sfcomp.VectorEnv(8, robot="pointmass2d"), sfcomp.VectorEnv(8, robot="pointmass2d")
    a.reset(seed=1)
    b.reset(seed=1)
    kept = []
    rng = np.random.default_rng(2)
    for _ in range(600):  # through timeouts and autoresets
        act = rng.uniform(-1, 1, (8, 2)).astype(np.float32)
        ra = a.step(act)
        kept.append(b.step(act))
        for x, y in zip(ra[:4], kept[-1][:4]):
            assert np.array_equal(x, y)
        assert np.array_equal(ra[4]["phi"], kept[-1][4]["phi"])
        del ra
    assert len({_data(k[0]) for k in kept}) == len(kept)


ROBOT_BLUE = np.array([40, 90, 200], np.uint8)
GOAL_GREEN = np.array([40, 160, 60], np.uint8)


def _blue_centre(img):
    ys, xs = np.nonzero(np.all(img == ROBOT_BLUE, axis=-1))
    return xs.mean(), ys.mean()


@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_shows_the_goal_at_the_centre_and_the_robot_where_it_is(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=4)
    img = env.render()
    assert img.shape == (256, 256, 3) and img.dtype == np.uint8
    assert np.array_equal(img[128, 128], GOAL_GREEN)
    robot = env.unwrapped._core.env
    # The robot starts at the origin: it is drawn at -(goal - pos) from the goal.
    if robot == "pointer2d":
        s, c, bx, by = obs[1], obs[2], obs[3], obs[4]
        dx, dy = c * bx - s * by, s * bx + c * by
    else:
        dx, dy = obs[0], obs[1]
    scale = 128 / (sfcomp.render.FAIL_DIST[robot] * 1.1)
    x, y = _blue_centre(img)
    assert abs(x - (128 - dx * scale)) < 3 and abs(y - (128 + dy * scale)) < 3
    # Flying moves the robot in the picture.
    for _ in range(60):
        env.step(np.ones(env.action_space.shape, np.float32))
    assert _blue_centre(env.render()) != (x, y)


@pytest.mark.filterwarnings("ignore:.*render_mode=.ansi.")
def test_render_modes_the_env_does_not_have_are_refused_by_name():
    with pytest.raises(ValueError, match="'ansi' is not supported by SfcompEnv"):
        gym.make("sfcomp/Pointmass2D-v0", render_mode="ansi")
    with pytest.raises(ValueError, match="'rgb_array' is not supported by VectorEnv"):
        sfcomp.VectorEnv(4, render_mode="rgb_array")
    plain = gym.make("sfcomp/Pointer2D-v0")
    plain.reset(seed=0)
    assert plain.render() is None


def test_frame_draws_a_huge_velocity_as_far_as_the_image_and_refuses_bad_observations():
    obs = np.array([1.0, 2.0, 0.0, 0.0, 0.0, 0.3, 0.4], np.float32)
    big, bigger = obs.copy(), obs.copy()
    big[5:7] = [3e5, 4e5]
    bigger[5:7] = [3e8, 4e8]  # its line had 2e9 steps (a 6 GB linspace)
    assert np.array_equal(sfcomp.render.frame("pointmass2d", big), sfcomp.render.frame("pointmass2d", bigger))
    with pytest.raises(ValueError, match=r"obs\[3\] is not finite"):
        sfcomp.render.frame("pointer2d", np.array([0, 0, 1, np.nan, 0, 0, 0, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match="unknown robot 'quad'"):
        sfcomp.render.frame("quad", obs)
    # A float64 1e308 was "cannot convert float NaN to integer".
    with pytest.raises(ValueError, match=r"obs\[5\] = 1e\+308 is too large to draw"):
        sfcomp.render.frame("pointmass2d", [0, 0, 0, 0, 0, 1e308, 0])
    with pytest.raises(ValueError, match=r"a pointmass3d observation is \(10,\)"):
        sfcomp.render.frame("pointmass3d", obs)
