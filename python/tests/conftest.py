"""Shared by the Python tests: the repository, the `sfcomp` binary (built
with cargo when it is not there yet) and the golden inputs."""

import json
import os
import pathlib
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def sfcomp_bin():
    """The `sfcomp` binary: $SFCOMP_BIN, or this checkout's debug build (built if missing)."""
    if os.environ.get("SFCOMP_BIN"):
        return os.environ["SFCOMP_BIN"]
    path = ROOT / "target" / "debug" / "sfcomp"
    if not path.exists():
        subprocess.run(["cargo", "build", "-q", "-p", "sfcomp-trainer", "--bin", "sfcomp"], cwd=ROOT, check=True)
    return str(path)


@pytest.fixture(scope="session")
def golden_pm2d():
    """The published implementation's golden Pointmass2D inputs and its blob."""
    g = json.loads((ROOT / "tests/data/golden/pm2d_regular/golden.json").read_text())
    return g, ROOT / "firmware-sim/assets/pm2d_regular.sfc"
