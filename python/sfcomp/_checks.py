"""The caller's arguments and files, checked the one way every module of the
package checks them: an integer that is no float or string in disguise, and
a file read up to a limit instead of until memory runs out."""

import operator


def integer(what, x):
    """x as an int (an int or numpy integer: 1.7 or "3" are refused, not
    rounded or parsed), or TypeError naming ``what``."""
    try:
        return operator.index(x)
    except TypeError:
        raise TypeError(f"{what} must be an integer, got {type(x).__name__}") from None


def string(what, x, choices):
    """x if it is a string, else TypeError naming ``what`` and its ``choices``
    (the core's own check says only that it is no string)."""
    if not isinstance(x, str):
        raise TypeError(f"{what} must be a string ({choices}), got {type(x).__name__}")
    return x


def seed64(what, x):
    """x as an int in 0..2**64 (the core's seeds), or TypeError / ValueError
    naming ``what``."""
    x = integer(what, x)
    if not 0 <= x < 2**64:
        raise ValueError(f"{what} must be between 0 and 2**64 - 1, got {x}")
    return x


def read_limited(path, limit, size, what):
    """The bytes of the file at ``path``, unless it holds more than ``limit``
    (spelled ``size`` in the message): then ValueError naming the file and
    ``what`` the limit is for (a path to /dev/zero, a wrong file)."""
    with open(path, "rb") as f:
        data = f.read(limit + 1)
    if len(data) > limit:
        raise ValueError(f"{path}: more than {size}, the limit for {what} (is it the right file?)")
    return data


def float32_array(what, x):
    """x if it is a numpy array of float32, else ValueError naming ``what``
    (a numpy scalar named as one: it is no array)."""
    import numpy as np

    if isinstance(x, np.generic):
        raise ValueError(f"{what} must be a numpy array of float32, got a numpy scalar ({x.dtype}); "
                         "make it an array, e.g. np.array([...], dtype=np.float32)")
    if not isinstance(x, np.ndarray):
        raise ValueError(f"{what} must be a numpy array of float32, got {type(x).__name__}")
    if x.dtype != np.float32:
        raise ValueError(f"{what} must be float32, got {x.dtype}")
    return x
