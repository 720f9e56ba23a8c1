"""Models: a blob acting through the core's ``Policy``."""

import os

import numpy as np

from . import _core
from ._checks import float32_array, read_limited, seed64, string


class Model:
    """A blob (``sfcomp export``): ``act(obs, w, rule=..., mode=...)``."""

    def __init__(self, data: bytes):
        if isinstance(data, (str, os.PathLike)):
            raise TypeError("Model takes a blob's bytes; sfcomp.load(path) reads one from a file")
        try:
            # Bytes-like only: bytes(5) would be five zero bytes, bytes(10**10) 10 GB.
            data = memoryview(data).tobytes()
        except TypeError:
            raise TypeError(f"Model takes a blob's bytes (bytes, bytearray, memoryview), got {type(data).__name__}; "
                            "sfcomp.load(path) reads one from a file") from None
        self._core = _core.Model(data)

    env = property(lambda self: self._core.env, doc="The robot.")
    features = property(lambda self: self._core.features, doc="The feature set.")
    kind = property(lambda self: self._core.kind, doc="composition or sac.")
    obs_dim = property(lambda self: self._core.obs_dim)
    action_dim = property(lambda self: self._core.action_dim)
    feature_dim = property(lambda self: self._core.feature_dim)

    def act(self, obs, w=None, rule=None, mode="exploit", seed=0, reference_compat=False):
        """Actions ``(n, A)`` for observations ``(n, S)`` (or one ``(S,)``) and
        tasks ``(n, d)``, ``(1, d)`` or ``(d,)`` (float32). Each row is a fresh
        robot, as in ``sfcomp act``; row i explores from the core's stream
        ``(seed, i)``. ``rule``: sfgpi, msf, sfcpi, dac, dacgpi (composition
        models); None for SAC, whose ``w`` may be left out."""
        flat = isinstance(obs, np.ndarray) and obs.ndim == 1
        obs = _rows("obs", obs, self.obs_dim)
        if w is None:
            if self.kind != "sac":
                raise ValueError("a composition model needs task weights w")
            w = np.zeros((1, self.feature_dim), dtype=np.float32)
        w = _rows("w", w, self.feature_dim)
        seed = seed64("seed", seed)
        if rule is not None:
            rule = string("rule", rule, "sfgpi, msf, sfcpi, dac, dacgpi, or None for SAC")
        mode = string("mode", mode, "exploit or explore")
        out = self._core.act(obs, w, rule, mode, seed, bool(reference_compat))
        return out[0] if flat else out

    def __repr__(self):
        return f"<sfcomp.Model {self.kind} {self.env}/{self.features}>"


def _rows(what, x, cols):
    x = float32_array(what, x)
    if x.ndim == 1 and x.shape[0] != cols:
        raise ValueError(f"{what} has shape {x.shape}, expected ({cols},) or (n, {cols})")
    if x.ndim == 1:
        x = x.reshape(1, -1)
    if x.ndim != 2 or x.shape[1] != cols:
        raise ValueError(f"{what} has shape {x.shape}, expected (n, {cols})")
    return np.ascontiguousarray(x)


# The largest blob read, as the command line's: the format's networks take
# hundreds of KiB.
_BLOB_BYTES = 256 << 20


def load(path) -> Model:
    """The blob at ``path``, validated by the core's loader (ValueError with
    its message if refused). A file past 256 MiB (a path to /dev/zero, a wrong
    file) is refused without being read whole."""
    return Model(read_limited(os.fspath(path), _BLOB_BYTES, "256 MiB", "a model blob"))
