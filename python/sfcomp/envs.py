"""Gymnasium environments over sfcomp-core's robots.

Reward is ``phi(s') . w`` for the env's feature set and task weights; ``info``
carries ``phi`` (after reset too). ``terminated`` is a failure (too far from
the goal, spinning too fast), ``truncated`` the 500th step: exactly how the
trainer counts them (a timeout is not terminal).
"""

import numpy as np
import gymnasium
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from . import _core
from ._checks import float32_array, integer, seed64, string
from .render import frame


def _f32_rows(what, x, rows, cols):
    """x as a C-contiguous float32 (rows, cols) array, or ValueError."""
    x = float32_array(what, x)
    if x.shape != (rows, cols):
        raise ValueError(f"{what} has shape {x.shape}, expected {(rows, cols)}")
    return np.ascontiguousarray(x)


def _count(what, n):
    """n as an int in 1.._core.MAX_ROBOTS, or TypeError / ValueError naming ``what``."""
    if isinstance(n, bool):
        raise TypeError(f"{what} must be an integer, got bool")
    n = integer(what, n)
    if n < 1:
        raise ValueError(f"{what} must be at least 1, got {n}")
    if n > _core.MAX_ROBOTS:
        raise ValueError(f"{what} must be between 1 and {_core.MAX_ROBOTS}, got {n}")
    return n


def _reset_args(seed, options):
    """Refuses what a reset here cannot do, before Gymnasium reseeds anything."""
    if options:
        raise ValueError(
            f"reset options are not supported, got {sorted(options)}: every robot is reset "
            "(no reset_mask; a robot done on a step is reset on the next by itself)"
        )
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"seed must be one integer (robot i is drawn from seed + i), got {type(seed).__name__}")
        seed64("seed", seed)


class _Robots:
    """What the single and the vector env share: the Rust robots, their spaces,
    the task, and how an unseeded first reset is seeded."""

    def _start(self, robot, num_envs, features, task, render_mode, autoreset):
        modes = self.metadata["render_modes"]
        if render_mode is not None and render_mode not in modes:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported by {type(self).__name__} "
                f"(supported: {', '.join(map(repr, modes)) or 'none'}, or None)"
            )
        self.render_mode = render_mode
        robot = string("robot", robot, "pointmass2d, pointer2d or pointmass3d")
        features = string("features", features, "simple, regular or augment")
        self._core = _core.VecEnv(robot, _count("num_envs", num_envs), features, task, autoreset=autoreset)
        obs = spaces.Box(-np.inf, np.inf, shape=(self._core.obs_dim,), dtype=np.float32)
        act = spaces.Box(-1.0, 1.0, shape=(self._core.action_dim,), dtype=np.float32)
        return obs, act

    @property
    def task(self):
        """The task weights (float32, one per feature)."""
        return self._core.task

    def set_task(self, task):
        """A new task from the next step on (a preset name or d weights)."""
        self._core.set_task(task)

    def _reset_core(self, seed):
        """Observations and features after a reset. Robot i is drawn from
        ``seed + i``; the first unseeded reset draws ``seed`` from Gymnasium's
        generator, later ones go on with each robot's own stream."""
        self._usable("reset")
        if seed is None and not hasattr(self, "_seeded"):
            seed = int(self.np_random.integers(2**63))
        self._seeded = True
        return self._core.reset(None if seed is None else int(seed))

    def _usable(self, call):
        if getattr(self, "closed", False):
            raise gymnasium.error.ClosedEnvironmentError(f"{call}() on a closed {type(self).__name__}")
        if call == "step" and not hasattr(self, "_seeded"):
            raise gymnasium.error.ResetNeeded("call reset() before step()")

    def close(self):
        """Marks the env closed (``closed``, as Gymnasium's vector envs say
        it): a later step() or reset() is an error."""
        self.closed = True


class SfcompEnv(_Robots, gymnasium.Env):
    """One robot: ``robot`` (pointmass2d, pointer2d, pointmass3d), ``features``
    (simple, regular, augment) and ``task`` (a preset name: train, eval-nav,
    eval-hov, single; or one weight per feature)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, robot="pointmass2d", features="regular", task="train", render_mode=None):
        self.observation_space, self.action_space = self._start(robot, 1, features, task, render_mode, False)
        self._last_obs = None

    def reset(self, *, seed=None, options=None):
        _reset_args(seed, options)
        super().reset(seed=None if seed is None else int(seed))
        obs, phi = self._reset_core(seed)
        self._last_obs = obs[0]
        return obs[0], {"phi": phi[0]}

    def render(self):
        """With ``render_mode="rgb_array"``: a (256, 256, 3) uint8 top view
        centred on the goal (sfcomp.render); else None."""
        if self.render_mode != "rgb_array":
            return None
        if self._last_obs is None:
            raise gymnasium.error.ResetNeeded("call reset() before render()")
        return frame(self._core.env, self._last_obs)

    def step(self, action):
        self._usable("step")
        action = np.asarray(action)
        a = _f32_rows("action", action.reshape(1, -1) if action.ndim == 1 else action, 1, self._core.action_dim)
        obs, reward, terminated, truncated, phi = self._core.step(a)
        self._last_obs = obs[0]
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), {"phi": phi[0]}


class VectorEnv(_Robots, gymnasium.vector.VectorEnv):
    """``num_envs`` robots stepped together in Rust (no per-robot Python
    loop), with Gymnasium's next-step autoreset: a robot done on one step is
    reset on the next (its action is ignored, reward 0, flags False).

    The arrays a step returns are never written again while anything holds
    them (no copy is made: the env reuses only arrays nobody references)."""

    # No render mode: a frame per robot of thousands is not what a vector
    # env is for; make single envs with render_mode="rgb_array" to watch one.
    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs=1, robot="pointmass2d", features="regular", task="train", render_mode=None, **kwargs):
        if kwargs:
            raise ValueError(f"unknown arguments {sorted(kwargs)}")
        self.single_observation_space, self.single_action_space = self._start(
            robot, num_envs, features, task, render_mode, True
        )
        self.num_envs = self._core.num_envs
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._ones = np.ones(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        _reset_args(seed, options)
        super().reset(seed=None if seed is None else int(seed))
        obs, phi = self._reset_core(seed)
        return obs, {"phi": phi, "_phi": self._ones.copy()}

    def step(self, actions):
        self._usable("step")
        a = _f32_rows("actions", actions, self.num_envs, self._core.action_dim)
        obs, reward, terminated, truncated, phi = self._core.step(a)
        return obs, reward, terminated, truncated, {"phi": phi, "_phi": self._ones.copy()}
