"""`sfcomp.load(...).act(...)` against `sfcomp act` (bit for bit), and its errors."""

import json
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest

import sfcomp

RULES = ["sfgpi", "msf", "sfcpi", "dac", "dacgpi"]


def sfcomp_act(binary, model, rule, obs, w, mode="exploit", seed=0, tmp_path=None):
    inp = tmp_path / f"in-{rule}-{mode}.json"
    inp.write_text(json.dumps({"obs": obs.tolist(), "w": w.tolist()}))
    out = subprocess.run(
        [binary, "act", "--model", str(model), "--rule", rule, "--mode", mode, "--seed", str(seed), "--input", str(inp), "--json"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    return np.array(json.loads(out.stdout)["actions"], dtype=np.float32)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("mode", ["exploit", "explore"])
def test_actions_equal_sfcomp_act_bit_for_bit_on_the_golden_inputs(sfcomp_bin, golden_pm2d, rule, mode, tmp_path):
    golden, blob = golden_pm2d
    obs = np.array([c["obs"] for c in golden["cases"]], dtype=np.float32)
    w = np.array([c["w"] for c in golden["cases"]], dtype=np.float32)
    model = sfcomp.load(blob)
    assert (model.env, model.features, model.kind) == ("pointmass2d", "regular", "composition")
    ours = model.act(obs, w, rule=rule, mode=mode, seed=7)
    theirs = sfcomp_act(sfcomp_bin, blob, rule, obs, w, mode=mode, seed=7, tmp_path=tmp_path)
    assert ours.shape == (len(obs), 2)
    # JSON carries shortest round-trip decimals: equal floats are equal bits.
    assert np.array_equal(ours.view(np.uint32), theirs.view(np.uint32)), (ours, theirs)


def test_one_row_and_one_task_for_all(golden_pm2d):
    golden, blob = golden_pm2d
    model = sfcomp.load(blob)
    obs = np.array([c["obs"] for c in golden["cases"][:4]], dtype=np.float32)
    w = np.array(golden["cases"][0]["w"], dtype=np.float32)
    batch = model.act(obs, w, rule="dac")
    rows = np.stack([model.act(o, w, rule="dac") for o in obs])
    assert np.array_equal(batch, rows)
    assert model.act(obs[0], w, rule="dac").shape == (2,)


def test_bad_input_is_a_value_error_with_the_cores_message(golden_pm2d, tmp_path):
    _, blob = golden_pm2d
    model = sfcomp.load(blob)
    obs = np.zeros((2, 7), np.float32)
    w = np.ones(6, np.float32)
    with pytest.raises(ValueError, match="obs must be float32, got float64"):
        model.act(np.zeros((2, 7)), w, rule="sfgpi")
    with pytest.raises(ValueError, match=r"obs has shape \(2, 5\), expected \(n, 7\)"):
        model.act(np.zeros((2, 5), np.float32), w, rule="sfgpi")
    with pytest.raises(ValueError, match=r"w has 2 rows, expected 1 or one per observation \(3\)"):
        model.act(np.zeros((3, 7), np.float32), np.ones((2, 6), np.float32), rule="sfgpi")
    bad = obs.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="row 1: .*observation.*3"):
        model.act(bad, w, rule="dacgpi")
    with pytest.raises(ValueError, match="row 0: .*task"):
        model.act(obs, np.full(6, np.inf, np.float32), rule="msf")
    with pytest.raises(ValueError, match="unknown rule `gpi`"):
        model.act(obs, w, rule="gpi")
    with pytest.raises(ValueError, match="composition model needs a composition rule"):
        model.act(obs, w)
    damaged = bytearray(blob.read_bytes())
    damaged[-9] ^= 0x08
    path = tmp_path / "damaged.sfc"
    path.write_bytes(bytes(damaged))
    with pytest.raises(ValueError, match="blob checksum mismatch"):
        sfcomp.load(path)
    with pytest.raises(ValueError, match="not an sfcomp blob"):
        sfcomp.Model(b"hello world, not a blob at all")


def test_a_run_folder_reads_as_dicts_and_its_model_acts(sfcomp_bin, tmp_path):
    run = tmp_path / "run"
    out = subprocess.run(
        [sfcomp_bin, "train", "--preset", "tiny", "--agent", "sac", "--seed", "1", "--out", str(run)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    r = sfcomp.read_run(run)
    assert r["config"]["agent"] == "sac"
    assert r["metrics"] and "episode" in json.dumps(r["metrics"][0])
    model = sfcomp.load(run / "model.sfc")
    assert model.kind == "sac"
    a = model.act(np.zeros((3, model.obs_dim), np.float32))
    assert a.shape == (3, model.action_dim) and np.all(np.abs(a) <= 1)
    with pytest.raises(ValueError, match="SAC model"):
        model.act(np.zeros((1, model.obs_dim), np.float32), np.zeros(model.feature_dim, np.float32), rule="dac")
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        sfcomp.read_run(tmp_path)


def _run_folder(tmp_path, metrics: bytes):
    run = tmp_path / "r"
    run.mkdir(exist_ok=True)
    (run / "config.toml").write_text('agent = "sac"\n')
    (run / "metrics.jsonl").write_bytes(metrics)
    return run


def test_read_run_reads_metrics_as_the_trainer_does(tmp_path):
    a, b = b'{"step": 1}', b'{"step": 2}'
    # A complete last record without its newline is kept (it was dropped);
    # a cut-off last line is left out; one that parses but is no record is not.
    assert [m["step"] for m in sfcomp.read_run(_run_folder(tmp_path, a + b"\n" + b))["metrics"]] == [1, 2]
    assert [m["step"] for m in sfcomp.read_run(_run_folder(tmp_path, a + b"\n" + b[:5]))["metrics"]] == [1]
    with pytest.raises(ValueError, match=r"metrics.jsonl:2: not a metrics record"):
        sfcomp.read_run(_run_folder(tmp_path, a + b"\n[1, 2]\n"))
    with pytest.raises(ValueError, match=r"metrics.jsonl: not UTF-8"):
        sfcomp.read_run(_run_folder(tmp_path, a + b"\n\xff\xfe\n"))
    # A torn last line is left out whatever it parses as (a bare number, a
    # number past Python's digit limit, nesting past its recursion limit);
    # inside the file, such a line is an error naming file and line.
    for torn in (b"12", b"1" * 5000, b"[" * 100000):
        assert [m["step"] for m in sfcomp.read_run(_run_folder(tmp_path, a + b"\n" + torn))["metrics"]] == [1]
        with pytest.raises(ValueError, match=r"metrics.jsonl:2: "):
            sfcomp.read_run(_run_folder(tmp_path, a + b"\n" + torn + b"\n" + b + b"\n"))
    # A path as bytes, as os.fspath gives it.
    run = _run_folder(tmp_path, a + b"\n")
    assert sfcomp.read_run(os.fsencode(run))["metrics"] == [{"step": 1}]
    # A metrics.jsonl that is there but unreadable is an error, not "no metrics".
    run = _run_folder(tmp_path, a)
    (run / "metrics.jsonl").unlink()
    (run / "metrics.jsonl").mkdir()
    with pytest.raises(IsADirectoryError):
        sfcomp.read_run(run)
    (run / "metrics.jsonl").rmdir()
    (run / "metrics.jsonl").symlink_to(run / "metrics.jsonl")
    with pytest.raises(OSError, match="metrics.jsonl"):
        sfcomp.read_run(run)
    (run / "metrics.jsonl").unlink()
    (run / "metrics.jsonl").symlink_to("/dev/zero")
    with pytest.raises(ValueError, match="more than 1 GiB"):
        sfcomp.read_run(run)


def test_a_blob_whose_networks_cannot_be_made_is_refused_at_load(golden_pm2d):
    # One byte of the first tensor's name changed and the checksum made
    # again: the header parses, but the networks cannot be bound.
    _, blob = golden_pm2d
    d = bytearray(blob.read_bytes())
    name = d.index(b"policy.fc1.weight")
    d[name] = ord("P")
    struct.pack_into("<I", d, 10, zlib.crc32(bytes(d[14:])))
    with pytest.raises(ValueError, match="policy.fc1.weight"):
        sfcomp.Model(bytes(d))


def test_load_and_act_refuse_what_is_no_blob_or_no_seed(golden_pm2d):
    # /dev/zero was read until memory ran out.
    with pytest.raises(ValueError, match="more than 256 MiB, the limit for a model blob"):
        sfcomp.load("/dev/zero")
    with pytest.raises(TypeError, match=r"sfcomp.load\(path\)"):
        sfcomp.Model("model.sfc")
    _, blob = golden_pm2d
    model = sfcomp.load(blob)
    obs, w = np.zeros((1, 7), np.float32), np.ones(6, np.float32)
    for seed in (1.9, "5"):
        with pytest.raises(TypeError, match="seed must be an integer"):
            model.act(obs, w, rule="dac", mode="explore", seed=seed)
    with pytest.raises(ValueError, match="seed must be between 0 and 2"):
        model.act(obs, w, rule="dac", mode="explore", seed=-1)
    # The extension refuses a Fortran-order array (it read it transposed).
    with pytest.raises(ValueError, match="obs must be C-contiguous"):
        model._core.act(np.asfortranarray(np.zeros((3, 7), np.float32)), np.ones((1, 6), np.float32), "dac", "exploit", 0, False)


def test_a_model_takes_bytes_like_data_only_and_names_a_wrong_w(golden_pm2d):
    # bytes(5) was five zero bytes ("magic is [00, 00, 00, 00]"), bytes(10**10) 10 GB.
    for wrong in (5, 10**10, 1.5, None):
        with pytest.raises(TypeError, match="Model takes a blob's bytes"):
            sfcomp.Model(wrong)
    _, blob = golden_pm2d
    assert sfcomp.Model(bytearray(blob.read_bytes())).kind == sfcomp.Model(memoryview(blob.read_bytes())).kind
    model = sfcomp.load(blob)
    obs = np.zeros((1, 7), np.float32)
    with pytest.raises(ValueError, match=r"w has shape \(5,\), expected \(6,\) or \(n, 6\)"):
        model.act(obs, np.ones(5, np.float32), rule="dac")
    with pytest.raises(ValueError, match=r"got a numpy scalar \(float32\)"):
        model.act(obs, np.float32(1), rule="dac")


def test_ctrl_c_stops_a_long_act_within_a_chunk(golden_pm2d):
    import os
    import signal
    import threading
    import time

    _, blob = golden_pm2d
    model = sfcomp.load(blob)
    w = np.ones(6, np.float32)
    chunk = np.zeros((4096, 7), np.float32)
    t0 = time.perf_counter()
    model.act(chunk, w, rule="sfgpi")
    one = time.perf_counter() - t0
    # 500 chunks; a SIGINT after the first few stops it, not after the last.
    rows = np.zeros((4096 * 500, 7), np.float32)
    # Python's own handler, whatever was inherited (a shell's background job
    # starts with SIGINT ignored, and Python then installs none).
    inherited = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(2 * one + 0.05, lambda: os.kill(os.getpid(), signal.SIGINT))
    try:
        timer.start()
        t0 = time.perf_counter()
        with pytest.raises(KeyboardInterrupt):
            model.act(rows, w, rule="sfgpi")
        took = time.perf_counter() - t0
    finally:
        timer.join()
        signal.signal(signal.SIGINT, inherited)
    assert took < 100 * one + 1.0, f"interrupted after {took:.2f} s; one chunk takes {one:.4f} s"
