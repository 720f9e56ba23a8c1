"""Run folders (``sfcomp train --out DIR``) from Python."""

import json
import os

try:
    import tomllib  # Python 3.11+
except ModuleNotFoundError:  # pragma: no cover - Python 3.9/3.10
    import tomli as tomllib


def read_run(path):
    """A run folder's resolved config (``config.toml``) and its metrics
    (``metrics.jsonl``, one dict per evaluation), as
    ``{"config": dict, "metrics": [dict, ...], "path": str}``.

    Raises FileNotFoundError for a folder without ``config.toml`` and
    ValueError naming the file and line of a damaged one. A last metrics line
    cut off by a crash is left out, as the trainer does on resume."""
    path = os.fspath(path)
    config_path = os.path.join(path, "config.toml")
    if not os.path.isfile(config_path):
        raise FileNotFoundError(f"{path} is not a run folder: it has no config.toml")
    with open(config_path, "rb") as f:
        try:
            config = tomllib.load(f)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"{config_path}: {e}") from None
    metrics = []
    metrics_path = os.path.join(path, "metrics.jsonl")
    if os.path.isfile(metrics_path):
        with open(metrics_path, encoding="utf-8") as f:
            lines = f.read().split("\n")
        # A complete file ends with a newline: the last piece is empty or cut off.
        complete, tail = lines[:-1], lines[-1]
        for number, line in enumerate(complete, 1):
            if not line.strip():
                continue
            try:
                metrics.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{metrics_path}:{number}: {e}") from None
        del tail
    return {"config": config, "metrics": metrics, "path": path}
