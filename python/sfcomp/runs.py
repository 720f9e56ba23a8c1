"""Run folders (``sfcomp train --out DIR``) from Python."""

import json
import os

from ._checks import read_limited

try:
    import tomllib  # Python 3.11+
except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10
    import tomli as tomllib


# The largest metrics.jsonl read: a million evaluations' lines.
_METRICS_BYTES = 1 << 30


def _text(path, data):
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not UTF-8 text ({e})") from None


def read_run(path):
    """A run folder's resolved config (``config.toml``) and its metrics
    (``metrics.jsonl``, one dict per evaluation), as
    ``{"config": dict, "metrics": [dict, ...], "path": str}``.

    Raises FileNotFoundError for a folder without ``config.toml``, OSError
    for a file that is there but cannot be read, and ValueError naming the
    file and line of a damaged one. A last metrics line cut off by a crash
    (no newline, and not a record) is left out, as the trainer does on resume."""
    path = os.fsdecode(path)
    config_path = os.path.join(path, "config.toml")
    if not os.path.lexists(config_path):
        raise FileNotFoundError(f"{path} is not a run folder: it has no config.toml")
    text = _text(config_path, read_limited(config_path, 1 << 20, "1 MiB", "a config"))
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{config_path}: {e}") from None
    metrics = []
    metrics_path = os.path.join(path, "metrics.jsonl")
    if os.path.lexists(metrics_path):
        data = read_limited(metrics_path, _METRICS_BYTES, "1 GiB", "a metrics file")
        text = _text(metrics_path, data)
        torn = text != "" and not text.endswith("\n")
        lines = text.split("\n")
        if not torn:
            lines.pop()  # the empty piece after the last newline
        for number, line in enumerate(lines, 1):
            if not line.strip():
                continue
            # Any refusal of the parser (a number past Python's digit limit,
            # nesting past its recursion limit) names the file and line.
            try:
                record = json.loads(line)
                problem = None if isinstance(record, dict) else "not a metrics record (a JSON object)"
            except (ValueError, RecursionError) as e:
                problem = str(e) or type(e).__name__
            if problem is not None:
                if torn and number == len(lines):
                    break  # the write a crash cut short: whatever it parses as
                raise ValueError(f"{metrics_path}:{number}: {problem}") from None
            metrics.append(record)
    return {"config": config, "metrics": metrics, "path": path}
