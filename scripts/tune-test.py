"""The steps of scripts/tune-test.sh (run it, not this file): `sfcomp tune` on
SQLite, PostgreSQL and Slurm, and `sfcomp experiment --slurm`, each engine
started and stopped here. Every check prints `ok: ...`; the first failure
stops with `FAIL: ...`."""

import csv
import json
import os
import re
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib

import optuna

OUT = os.path.abspath(sys.argv[1])
SFCOMP = os.environ["SFCOMP"]
PY = os.path.join(OUT, "venv", "bin", "python")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Trials of seconds: a few robots, three evaluations (the pruner's steps).
TINY = ["--preset", "tiny", "--set", "episodes=3", "--set", "robots=4", "--set", "eval_robots=4",
        "--set", "warmup=64", "--set", "buffer_size=4000"]
SPACE = os.path.join(OUT, "space.toml")
ROOT_USER = os.geteuid() == 0
CLEANUP = []


def fail(message):
    print(f"FAIL: {message}", flush=True)
    raise SystemExit(1)


def ok(message):
    print(f"ok: {message}", flush=True)


def check(cond, message):
    if not cond:
        fail(message)


def sfcomp(*args, timeout=600, env=None):
    return subprocess.run([SFCOMP, *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fresh(path):
    shutil.rmtree(path, ignore_errors=True)
    os.makedirs(path)
    return path


def tune_args(out, study, *extra, storage=None, trials=6, workers=1):
    a = ["tune", "--agent", "dacgpi", "--env", "pointmass2d", "--trials", str(trials), "--study", study,
         "--workers", str(workers), "--space", SPACE, "--out", out, "--python", PY, "--heartbeat", "1", *TINY]
    if storage:
        a += ["--storage", storage]
    return a + list(extra)


def load(storage, study):
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    return optuna.load_study(study_name=study, storage=storage)


def parent(t):
    h = t.system_attrs.get("retry_history") or []
    return h[-1] if h else None


def check_study(storage, study, out, trials, killed=0):
    """Every trial complete, pruned or failed; none lost, none run twice; each
    complete trial's value is its run's last evaluation."""
    ts = load(storage, study).get_trials()
    states = [t.state.name for t in ts]
    # A training that finished is complete: never pruned at its last evaluation (episode 3 of TINY).
    late = [t.number for t in ts if t.state.name == "PRUNED" and max(t.intermediate_values, default=0) >= 3]
    check(not late, f"{study}: trials {late} pruned at their last evaluation")
    check(all(s in ("COMPLETE", "PRUNED", "FAIL") for s in states), f"{study}: unfinished trials: {states}")
    retried = {parent(t) for t in ts} - {None}
    counted = [t for t in ts if t.number not in retried]
    check(len(counted) == trials, f"{study}: {len(counted)} trials count, wanted {trials} ({states})")
    check(len(retried) == killed, f"{study}: {len(retried)} retried trials, wanted {killed}")
    runs = [t.user_attrs.get("run") for t in counted]
    check(len(set(runs)) == len(runs) and all(runs), f"{study}: run folders {runs}")
    for t in counted:
        if t.state.name == "COMPLETE":
            rows = [json.loads(l) for l in open(os.path.join(out, t.user_attrs["run"], "metrics.jsonl"))]
            last = [r["eval_return"] for r in rows if r.get("eval_return") is not None][-1]
            check(abs(last - t.value) < 1e-3, f"{study}: trial {t.number} value {t.value} vs its run's {last}")
            check(os.path.isfile(os.path.join(out, t.user_attrs["run"], "model.sfc")), f"trial {t.number} has no model.sfc")
    with open(os.path.join(out, "trials.csv")) as f:
        rows = list(csv.DictReader(f))
    check(len(rows) == len(ts), f"{study}: trials.csv has {len(rows)} rows for {len(ts)} trials")
    for name in ("history.png", "importances.png"):
        with open(os.path.join(out, name), "rb") as f:
            check(f.read(8) == b"\x89PNG\r\n\x1a\n", f"{name} is no PNG")
    return ts


def refusals():
    out = fresh(os.path.join(OUT, "refusals"))
    # --python wrappers: one that prints its stdin (the spec, with the
    # storage URL) and exits 0, one that does not pass its stdin on.
    echo, no_stdin = os.path.join(out, "echo-stdin"), os.path.join(out, "no-stdin-python")
    with open(echo, "w") as f:
        f.write("#!/bin/sh\nexec cat -\n")
    with open(no_stdin, "w") as f:
        f.write(f"#!/bin/sh\nexec {sys.executable} \"$@\" < /dev/null\n")
    for path in (echo, no_stdin):
        os.chmod(path, 0o755)
    secret = ["--storage", "postgresql://nobody:secret@127.0.0.1:1/none"]
    cases = [
        (["--python", os.path.join(OUT, "bare", "bin", "python")],
         ["Python package `optuna` is missing", "-m pip install optuna matplotlib 'psycopg[binary]'"]),
        (["--python", "/nonexistent/python3"], ["Python /nonexistent/python3: not found"]),
        (["--storage", "study.db"], ["--storage study.db: not a database URL"]),
        (["--storage", "postgresql://nobody:secret@127.0.0.1:1/none"], ["--storage postgresql://nobody:***@127.0.0.1:1/none:"]),
        ([], ["--trials must be between 1 and 100000, got 0"]),
        # Not an interpreter, though it exits 0: it did not answer the check.
        (["--python", "/bin/true"], ["Python /bin/true: exited 0 and printed", "is it a Python interpreter"]),
        # Not an interpreter, and it prints the spec it is given on stdin: the
        # storage password stays masked (checked for every case below).
        (["--python", echo, *secret], ["exited 0 and printed", "is it a Python interpreter"]),
        (["--python", no_stdin], ["the driver it ran read no study description on stdin",
                                  "does this --python pass its stdin on?"]),
        (["--study", "../escape"], ["--study ../escape: a study name is 1 to 100 letters"]),
        (["--set", "agent=sac"], ["--set agent=...: the study's agent is its --agent flag"]),
        # A password as an option of the URL is masked as well.
        (["--storage", "postgresql://nobody@127.0.0.1:1/none?password=secret"],
         ["--storage postgresql://nobody@127.0.0.1:1/none?password=***:"]),
        # Another database's driver: its own pip command, not the tuner's packages.
        (["--storage", "mysql://nobody:secret@127.0.0.1:1/none"],
         ["Python package `mysqlclient` is missing", "-m pip install mysqlclient"]),
    ]
    for extra, wants in cases:
        a = tune_args(out, "refused", trials=0 if not extra else 6)
        # The later flag wins in clap: the case's value replaces the default.
        for flag in ("--python", "--study"):
            if flag in extra:
                i = a.index(flag)
                del a[i:i + 2]
        r = sfcomp(*a, *extra, timeout=120)
        text = r.stderr + r.stdout
        check(r.returncode == 2, f"tune {' '.join(extra)}: exit {r.returncode}, wanted 2:\n{text}")
        for w in wants:
            check(w in text, f"tune {' '.join(extra)}: no `{w}` in:\n{text}")
        check("secret" not in text, "a password reached a message")
        check(not os.listdir(os.path.join(out, "trials")) if os.path.isdir(os.path.join(out, "trials")) else True,
              f"tune {' '.join(extra)} trained before refusing")
        ok(f"refused before training: {' '.join(extra) or '--trials 0'} -> {[l for l in text.splitlines() if l.startswith('error')][0][:110]}")
    # cat prints driver.py, then the spec it reads on stdin, and fails: no
    # interpreter (bad input), with its status and first line.
    a = tune_args(out, "refused", trials=6)
    del a[a.index("--python"):a.index("--python") + 2]
    r = sfcomp(*a, "--python", "/bin/cat", *secret, timeout=120)
    text = r.stderr + r.stdout
    check(r.returncode == 2 and "Python /bin/cat: exited 1 and printed" in text and "is it a Python interpreter" in text
          and "secret" not in text, f"--python /bin/cat: exit {r.returncode}\n{text}")
    ok("a --python that prints what it is given and fails (cat): refused as no interpreter, exit 2, no password")
    # `?` starts a URL's options: the default SQLite file would be another one.
    odd = os.path.join(OUT, "q?x")
    r = sfcomp(*tune_args(odd, "refused"), timeout=120)
    check(r.returncode == 2 and "cannot be named by a URL there (`?`" in r.stderr and not os.path.exists(odd),
          f"--out with `?`: exit {r.returncode}\n{r.stderr}")
    ok("an --out the default SQLite URL cannot hold is refused before anything is written")
    bad = os.path.join(out, "bad-space.toml")
    with open(bad, "w") as f:
        f.write("[lr_sff]\nlow = 1e-4\nhigh = 1e-2\n")
    a = tune_args(out, "refused")
    a[a.index("--space") + 1] = bad
    r = sfcomp(*a)
    check(r.returncode == 2 and "unknown field `lr_sff`" in r.stderr and "lr_sf" in r.stderr, f"bad space: {r.stderr}")
    ok("a search space with an unknown field names it and the nearest field")


def edited_preset():
    """A preset file edited between two runs of a study is another search:
    its trials would be ranked against others trained otherwise."""
    out = fresh(os.path.join(OUT, "edited"))
    preset = os.path.join(out, "mine.toml")
    with open(preset, "w") as f:
        f.write("robots = 8\nepisodes = 1\neval_robots = 4\nbatch_size = 32\nwarmup = 64\n")
    a = tune_args(out, "ed", trials=1)
    a[a.index("--preset") + 1] = preset
    r = sfcomp(*a)
    check(r.returncode == 0, f"a study from a preset file: exit {r.returncode}\n{r.stdout}{r.stderr}")
    with open(preset, "a") as f:
        f.write("tau = 0.01\n")
    a[a.index("--trials") + 1] = "2"
    files = folder_files(out)
    r = sfcomp(*a)
    check(r.returncode == 2 and "study ed is a search with another preset_config" in r.stderr,
          f"an edited preset: exit {r.returncode}\n{r.stdout}{r.stderr}")
    check(folder_files(out) == files, "the refused study changed its files")
    ok(f"a preset file edited between two runs of its study is refused: {r.stderr.strip()[:100]}")


def sqlite_study():
    out = fresh(os.path.join(OUT, "sqlite"))
    t0 = time.time()
    r = sfcomp(*tune_args(out, "sq", workers=2))
    check(r.returncode == 0, f"sqlite study: exit {r.returncode}\n{r.stdout}\n{r.stderr}")
    storage = f"sqlite:///{out}/study.db"
    ts = check_study(storage, "sq", out, 6)
    workers = {l.split("]")[0] for l in r.stdout.splitlines() if l.startswith("[worker")}
    check(workers == {"[worker 1", "[worker 2"}, f"not both workers ran trials: {workers}")
    ok(f"SQLite, 2 workers: 6 trials ({', '.join(t.state.name.lower() for t in ts)}) in {time.time() - t0:.0f} s")
    # The report again, from the storage.
    r2 = sfcomp("tune", "--report", out, "--python", PY)
    check(r2.returncode == 0 and "study sq: 6 trials" in r2.stdout, f"--report:\n{r2.stdout}{r2.stderr}")
    ok("`sfcomp tune --report DIR` prints the table again")
    # A copy of the folder is reported from itself: its own database and
    # files, the original's left as they were.
    copy = os.path.join(OUT, "sqlite-copy")
    shutil.rmtree(copy, ignore_errors=True)
    shutil.copytree(out, copy)
    os.remove(os.path.join(copy, "trials.csv"))
    files = folder_files(out)
    spec_text = open(os.path.join(copy, "tune.json")).read()
    rc = sfcomp("tune", "--report", copy, "--python", PY)
    check(rc.returncode == 0 and "study sq: 6 trials" in rc.stdout and os.path.isfile(os.path.join(copy, "trials.csv"))
          and f"in {copy}\n" in rc.stdout, f"--report of a copied folder: exit {rc.returncode}\n{rc.stdout}{rc.stderr}")
    # Its tune.json as it was: the same folder may be mounted elsewhere under its old path.
    check(open(os.path.join(copy, "tune.json")).read() == spec_text, "the report rewrote the copy's tune.json")
    check(folder_files(out) == files, "the report of the copy rewrote the original's files")
    # Copied without its database: refused, not reported as a study of no trials.
    os.remove(os.path.join(copy, "study.db"))
    copied = folder_files(copy)
    rc = sfcomp("tune", "--report", copy, "--python", PY)
    check(rc.returncode == 2 and f"{copy}/study.db: the study's database is missing" in rc.stderr
          and folder_files(copy) == copied and not os.path.exists(os.path.join(copy, "study.db")),
          f"--report without study.db: exit {rc.returncode}\n{rc.stdout}{rc.stderr}")
    shutil.rmtree(copy)
    ok("`--report` of a copied study folder reads and writes the copy, the original untouched; "
       "without its study.db it is refused")
    # The same command again: the study is complete, nothing more trains;
    # also with its --set overrides in another order.
    r3 = sfcomp(*tune_args(out, "sq", workers=2))
    check(r3.returncode == 0 and "started" not in r3.stdout and len(load(storage, "sq").trials) == 6, "a rerun trained again")
    a = tune_args(out, "sq", workers=2)
    i = a.index("--preset")
    sets = [a[j:j + 2] for j in range(i + 2, i + len(TINY), 2)]
    a[i + 2:i + len(TINY)] = [w for pair in reversed(sets) for w in pair]
    r3 = sfcomp(*a)
    check(r3.returncode == 0 and "started" not in r3.stdout and len(load(storage, "sq").trials) == 6,
          f"the rerun with its --set in another order: exit {r3.returncode}\n{r3.stdout}{r3.stderr}")
    ok("rerunning the command trains nothing more, also with its --set overrides in another order")
    # Another search under the same name is refused, and leaves the folder's
    # files as they were.
    files = folder_files(out)
    r4 = sfcomp(*tune_args(out, "sq", "--seed", "2"))
    check(r4.returncode == 2 and "study sq is a search with another seed" in r4.stderr
          and "it was recorded with seed 1" in r4.stderr, f"other search: {r4.stderr}")
    check(folder_files(out) == files, "the refused search changed the study's files")
    ok("the same study name with other arguments is refused, the folder untouched")
    # Another study in the same folder is refused before anything is written:
    # its trials would be numbered from 0 in the same trials/.
    for trials in (1, 2):
        r6 = sfcomp(*tune_args(out, "other", trials=trials))
        check(r6.returncode == 2 and f"--out {out} holds study `sq`, not `other`" in r6.stderr
              and "another --out" in r6.stderr, f"another study in the folder: exit {r6.returncode}\n{r6.stdout}{r6.stderr}")
        check(folder_files(out) == files, "another study changed the first study's files")
    check(len(load(storage, "sq").trials) == 6, "another study added trials to the first")
    ok(f"another --study in the same --out is refused, the first study's files untouched: {r6.stderr.strip()[:100]}")
    # The best preset trains.
    best = json.load(open(os.path.join(out, "best.json")))["best"]
    run = os.path.join(OUT, "best-run")
    shutil.rmtree(run, ignore_errors=True)
    r5 = sfcomp("train", "--preset", os.path.join(out, "best.toml"), "--agent", "dacgpi", "--env", "pointmass2d",
                "--set", "episodes=1", "--out", run, "--progress", "quiet")
    check(r5.returncode == 0, f"best.toml does not train: {r5.stderr}")
    cfg = open(os.path.join(run, "config.toml")).read()
    # Compared as TOML values: the same float, to the last bit, however each
    # side spells it (Python writes 1e-05 where Rust writes 0.00001).
    run_cfg = tomllib.loads(cfg)
    check(run_cfg.get("lr_sf") == best["params"]["lr_sf"],
          f"best.toml's lr_sf {best['params']['lr_sf']!r} not in the run (lr_sf = {run_cfg.get('lr_sf')!r}):\n{cfg}")
    act = best["params"]["sf_activation"]
    check(run_cfg.get("sf_activation") == act, f"best.toml's sf_activation {act} not in the run:\n{cfg}")
    # The run's model carries the tuned networks.
    info = sfcomp("act", "--model", os.path.join(run, "model.sfc"), "--rule", "dacgpi",
                  "--input", os.path.join(ROOT, "docs", "examples", "act-input.json"), "--json")
    nets = json.loads(info.stdout)["networks"] if info.returncode == 0 else None
    check(nets is not None and nets["sf"]["activation"] == act
          and nets["policy"]["layer_norm"] == best["params"]["policy_layer_norm"],
          f"the best run's model has networks {nets}, not the tuned ones: {info.stderr}")
    ok(f"best.toml (trial {best['number']}) trains with `sfcomp train --preset FILE`, its model with the tuned networks ({nets})")


def relative_sqlite():
    """A relative SQLite file is the current folder's, recorded absolute: a
    --report from elsewhere reads the same study, and creates no database."""
    out = fresh(os.path.join(OUT, "relative"))
    here, there = os.path.join(out, "here"), os.path.join(out, "there")
    os.makedirs(here)
    os.makedirs(there)
    a = [os.path.abspath(SFCOMP) if os.sep in SFCOMP else SFCOMP,
         *tune_args(os.path.join(out, "study"), "rel", "--pruner", "none", storage="sqlite:///rel.db", trials=1)]
    r = subprocess.run(a, capture_output=True, text=True, timeout=600, cwd=here)
    check(r.returncode == 0, f"a relative SQLite storage: exit {r.returncode}\n{r.stdout}{r.stderr}")
    recorded = json.load(open(os.path.join(out, "study", "tune.json")))["storage"]
    check(recorded == f"sqlite:///{here}/rel.db", f"tune.json records {recorded}")
    r = subprocess.run([a[0], "tune", "--report", os.path.join(out, "study"), "--python", PY],
                       capture_output=True, text=True, timeout=600, cwd=there)
    check(r.returncode == 0 and "study rel: 1 trials, 1 complete" in r.stdout and not os.listdir(there),
          f"--report from another folder: exit {r.returncode}\n{r.stdout}{r.stderr}")
    ok(f"a relative SQLite file is recorded absolute ({recorded}) and reported from another folder")


def folder_files(out):
    """Every file of a study folder (but the SQLite database, which Optuna
    touches on reading) with its bytes."""
    files = {}
    for d, _, names in os.walk(out):
        for n in names:
            path = os.path.join(d, n)
            if n != "study.db" and not n.startswith(".budget"):
                with open(path, "rb") as f:
                    files[os.path.relpath(path, out)] = f.read()
    return files


def trainings(out):
    return subprocess.run(["pgrep", "-f", f"{out}/trials"], capture_output=True, text=True).stdout.split()


def first_evaluated(out, study, trials, python=PY):
    """`sfcomp tune` of `study` with trials long enough to be stopped in,
    once its first evaluation is in: its arguments, process and output."""
    args = tune_args(out, study, "--pruner", "none", "--set", "episodes=6", trials=trials)
    args[args.index("--python") + 1] = python
    log = open(os.path.join(out, "first.out"), "w+")
    p = subprocess.Popen([SFCOMP, *args], stdout=log, stderr=subprocess.STDOUT)
    wait_for_line(log, " episode 1: ")
    return args, p, log


def killed_worker():
    """kill -9 of the only worker: its training gets one SIGTERM and writes its
    checkpoint; `sfcomp tune` exits 1 saying that trials are left; the same
    command again retries the trial from that checkpoint."""
    out = fresh(os.path.join(OUT, "killed"))
    args, p, log = first_evaluated(out, "killed", trials=2)
    worker = subprocess.run(["pgrep", "-P", str(p.pid), "-f", "driver.py worker"], capture_output=True, text=True)
    os.kill(int(worker.stdout.split()[0]), signal.SIGKILL)
    code = p.wait(timeout=300)
    log.seek(0)
    text = log.read()
    check(code == 1 and "worker 1 was killed (signal 9)" in text and "2 of the 2 trials have no result yet" in text
          and "run the same command again" in text, f"one worker killed: exit {code}\n{text}")
    deadline = time.time() + 120
    while trainings(out) and time.time() < deadline:
        time.sleep(0.2)
    check(not trainings(out), "the dead worker's training is still running")
    trial = open(os.path.join(out, "trials", "0000.log")).read()
    check(trial.count("SIGTERM: finishing this step") == 1 and "second signal" not in trial
          and "(checkpoint written)" in trial, f"the dead worker's training did not stop once, checkpointed:\n{trial[-600:]}")
    check(os.path.isdir(os.path.join(out, "trials", "0000", "checkpoint")), "the dead worker's trial wrote no checkpoint")
    r = sfcomp(*args)
    # Trial 1 if the rerun finds trial 0 silent for the grace period, else the
    # rerun takes a new trial first and retries trial 0 after it.
    number = re.search(r"trial (\d+) started \(retry of 0\)", r.stdout)
    check(r.returncode == 0 and number, f"rerun: exit {r.returncode}\n{r.stdout}{r.stderr}")
    check_study(f"sqlite:///{out}/study.db", "killed", out, 2, killed=1)
    retry = open(os.path.join(out, "trials", f"{int(number[1]):04}.log")).read()
    check("resuming" in retry, f"the retry did not resume the checkpoint:\n{retry[-800:]}")
    ok("the only worker killed by -9: its training stopped with one SIGTERM and a checkpoint, exit 1 (trials left); "
       "the same command retried the trial from the checkpoint")


def killed_tune():
    """kill -9 of `sfcomp tune` itself, its --python a wrapper script that
    does not exec: the worker stops as on SIGTERM (the trial checkpoints and
    is marked interrupted) instead of training on unwatched. The training is
    held stopped meanwhile, so that the same command started again finds the
    trial still running, and retries it from its checkpoint once it is marked
    interrupted."""
    out = fresh(os.path.join(OUT, "killed-tune"))
    wrapper = os.path.join(out, "python.sh")
    with open(wrapper, "w") as f:
        f.write(f'#!/bin/sh\n"{PY}" "$@"\n')
    os.chmod(wrapper, 0o755)
    args, p, log = first_evaluated(out, "orphan", trials=1, python=wrapper)
    workers = lambda: subprocess.run(["pgrep", "-f", f"{out}/driver.py worker"], capture_output=True, text=True).stdout.split()
    check(workers(), "no worker to orphan")
    held = [int(pid) for pid in trainings(out)]
    for pid in held:
        os.kill(pid, signal.SIGSTOP)
    p.kill()
    p.wait()
    second = open(os.path.join(out, "second.out"), "w+")
    p2 = subprocess.Popen([SFCOMP, *args], stdout=second, stderr=subprocess.STDOUT)
    wait_for_line(second, "waiting for trial 0 of another worker")
    for pid in held:
        os.kill(pid, signal.SIGCONT)
    code = p2.wait(timeout=300)
    log.seek(0)
    second.seek(0)
    a, b = log.read(), second.read()
    check(code == 0 and "stopped by SIGTERM" in a and "trial 1 started (retry of 0)" in b and "Traceback" not in a + b,
          f"after kill -9 of sfcomp tune: exit {code}\n{a}\n----\n{b}")
    check(not workers() and not trainings(out), "the worker of a killed `sfcomp tune` runs on")
    ts = check_study(f"sqlite:///{out}/study.db", "orphan", out, 1, killed=1)
    check(ts[0].state.name == "FAIL" and ts[0].user_attrs.get("interrupted"), f"trial 0: {ts[0]}")
    stopped = open(os.path.join(out, "trials", "0000.log")).read()
    retry = open(os.path.join(out, "trials", "0001.log")).read()
    check("(checkpoint written)" in stopped and "resuming" in retry,
          f"no checkpoint resumed:\n{stopped[-600:]}\n----\n{retry[-600:]}")
    ok("kill -9 of `sfcomp tune` (through a --python wrapper): its worker stopped, the trial checkpointed and marked "
       "interrupted; the same command, started before that, retried it")


def killed_training():
    """A training killed by -9 (by the kernel for memory, say) fails its trial
    with that reason, not with its last progress line."""
    out = fresh(os.path.join(OUT, "killed-training"))
    args = tune_args(out, "oom", "--pruner", "none", "--set", "episodes=6", trials=1)
    p = subprocess.Popen([SFCOMP, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 300
    while not trainings(out) and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(2)
    # The training itself, not the guard between it and its worker.
    train = subprocess.run(["pgrep", "-f", f"^[^ ]*sfcomp train .*--out {out}/trials/0000"], capture_output=True,
                           text=True)
    check(train.stdout.split(), "no training to kill")
    os.kill(int(train.stdout.split()[0]), signal.SIGKILL)
    text, _ = p.communicate(timeout=300)
    ts = load(f"sqlite:///{out}/study.db", "oom").get_trials()
    why = "the training was killed by signal 9 (SIGKILL)"
    check(p.returncode == 0 and [t.state.name for t in ts] == ["FAIL"] and ts[0].user_attrs.get("error") == why
          and f"trial 0 failed: {why}" in text and "Traceback" not in text,
          f"a training killed by -9: exit {p.returncode}, {[(t.state.name, t.user_attrs) for t in ts]}\n{text}")
    ok(f"a training killed by -9 fails its trial: {why}")


def stopped_worker(then):
    """A worker and its training stopped (SIGSTOP, as on a suspended machine)
    while a second command on the study retries its trial: the retry waits,
    without touching the stopped training's run folder, until that training
    stops or its patience of 30 s is over. `then`:
    - "resumed": the worker is continued, stops its given-up trial with a
      checkpoint, and the retry resumes it;
    - "afresh": it stays stopped; the retry trains afresh in its own folder,
      the stopped one's left to it;
    - "retry stopped": the waiting retry's command gets SIGTERM, then the
      worker is continued: it retries the interrupted retry from the first
      trial's checkpoint (the retry had no folder)."""
    name = then.replace(" ", "-")
    out = fresh(os.path.join(OUT, f"stopped-{name}"))
    args, p1, first = first_evaluated(out, name, trials=1)
    worker = subprocess.run(["pgrep", "-f", f"{out}/driver.py worker"], capture_output=True, text=True).stdout.split()
    stopped = [int(pid) for pid in worker + trainings(out)]
    check(len(stopped) == 3, f"a worker, its guard and its training: {stopped}")
    for pid in stopped:
        os.kill(pid, signal.SIGSTOP)
    second = open(os.path.join(out, "second.out"), "w+")
    p2 = subprocess.Popen([SFCOMP, *args], stdout=second, stderr=subprocess.STDOUT)
    wait_for_line(second, "trial 1 waits up to 30 s for the training of trial 0")
    check(os.path.isdir(os.path.join(out, "trials", "0000")) and not os.path.exists(os.path.join(out, "trials", "0001")),
          f"the retry moved the stopped training's folder: {os.listdir(os.path.join(out, 'trials'))}")
    if then == "afresh":
        wait_for_line(second, "this retry starts afresh in its own folder")
    if then == "retry stopped":
        p2.send_signal(signal.SIGTERM)
        p2.wait(timeout=120)
    for pid in stopped:
        os.kill(pid, signal.SIGCONT)
    codes = (p1.wait(timeout=300), p2.wait(timeout=300))
    first.seek(0)
    second.seek(0)
    a, b = first.read(), second.read()
    retried_by = (143, "trial 2 started (retry of 1)", a) if then == "retry stopped" else (0, "trial 1 started (retry of 0)", b)
    check(codes == (0, retried_by[0]) and "trial 0 was given up by the study" in a and retried_by[1] in retried_by[2]
          and "Traceback" not in a + b, f"a stopped worker's trial retried: exits {codes}\n{a}\n----\n{b}")
    check_study(f"sqlite:///{out}/study.db", name, out, 1, killed=2 if then == "retry stopped" else 1)
    stopped_log = open(os.path.join(out, "trials", "0000.log")).read()
    check("(checkpoint written)" in stopped_log, f"the given-up training wrote no checkpoint:\n{stopped_log[-600:]}")
    if then == "afresh":
        retry = open(os.path.join(out, "trials", "0001.log")).read()
        check("resuming" not in retry and os.path.isdir(os.path.join(out, "trials", "0000", "checkpoint")),
              f"the retry did not train afresh beside the stopped folder:\n{retry[-800:]}")
        ok("a stopped worker and training, left stopped: after 30 s the retry trained afresh in its own folder, "
           "the stopped one's left to it")
        return
    last = "0002" if then == "retry stopped" else "0001"
    retry = open(os.path.join(out, "trials", f"{last}.log")).read()
    check("resuming" in retry and not os.path.exists(os.path.join(out, "trials", "0000")),
          f"the retry did not continue the stopped trial's folder:\n{retry[-800:]}")
    if then == "resumed":
        ok("a stopped worker and training, continued: the retry waited for the given-up training's checkpoint "
           "and resumed it")
    else:
        ok("a retry stopped while it waited for a stopped training: the next retry resumed the first trial's "
           "checkpoint")


def wait_for_line(log, text, seconds=300):
    deadline = time.time() + seconds
    while time.time() < deadline:
        log.seek(0)
        if text in log.read():
            return
        time.sleep(0.2)
    log.seek(0)
    fail(f"no `{text}` in {seconds} s:\n{log.read()}")


def damaged_metrics():
    """A damaged line in a trial's metrics.jsonl fails the trial naming the
    line, and its training is stopped with a checkpoint, not left running
    unwatched beside the next trial."""
    out = fresh(os.path.join(OUT, "damaged"))
    args, p, log = first_evaluated(out, "damaged", trials=1)
    with open(os.path.join(out, "trials", "0000", "metrics.jsonl"), "a") as f:
        f.write("{not json\n")
    code = p.wait(timeout=300)
    log.seek(0)
    text = log.read()
    ts = load(f"sqlite:///{out}/study.db", "damaged").get_trials()
    error = ts[0].user_attrs.get("error", "")
    check(code == 0 and ts[0].state.name == "FAIL" and "metrics.jsonl line" in error and "is damaged" in error
          and not trainings(out) and "Traceback" not in text, f"a damaged metrics line: exit {code}, {error!r}\n{text}")
    trial = open(os.path.join(out, "trials", "0000.log")).read()
    check("(checkpoint written)" in trial, f"the training was not stopped with a checkpoint:\n{trial[-600:]}")
    ok(f"a damaged metrics.jsonl line fails its trial ({error[error.index('line'):][:40]}...), the training stopped")


def held_budget_lock():
    """The study's budget lock held by someone stopped (here: this test): the
    worker says what it waits for after the grace period, and goes on once
    the lock is released."""
    import fcntl

    out = fresh(os.path.join(OUT, "budget"))
    lock = open(os.path.join(out, ".budget.lock"), "w")
    fcntl.flock(lock, fcntl.LOCK_EX)
    log = open(os.path.join(out, "first.out"), "w+")
    p = subprocess.Popen([SFCOMP, *tune_args(out, "budget", trials=1)], stdout=log, stderr=subprocess.STDOUT)
    wait_for_line(log, "[worker 1] waiting for the study's budget lock")
    check(p.poll() is None and not os.path.exists(os.path.join(out, "trials", "0000")), "a trial started under a held lock")
    lock.close()
    code = p.wait(timeout=300)
    log.seek(0)
    text = log.read()
    check(code == 0 and "trial 0 complete" in text, f"after the lock was released: exit {code}\n{text}")
    ok("a budget lock held past the grace period: the worker said what it waited for, and went on once released")


def racing_studies():
    """Two commands with different --study started at once on one new --out:
    one runs, the other is refused as another study in that folder (both
    would number their trials from 0 in one trials/)."""
    out = os.path.join(OUT, "racing")
    shutil.rmtree(out, ignore_errors=True)
    ps = [subprocess.Popen([SFCOMP, *tune_args(out, name, trials=1)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True) for name in ("first", "second")]
    results = [(*p.communicate(timeout=300), p.returncode) for p in ps]
    results = [(code, o, e) for o, e, code in results]
    codes = sorted(code for code, _, _ in results)
    refused = [e for code, _, e in results if code == 2]
    check(codes == [0, 2] and refused and f"--out {out} holds study `" in refused[0],
          f"two studies at once on one folder: {results}")
    ok(f"two studies started at once on one --out: one ran, the other was refused ({refused[0].strip()[:90]})")


def stale_run_folder():
    """A trial whose run folder exists already (left by another study) fails,
    without reporting that folder's evaluations as its own."""
    out = fresh(os.path.join(OUT, "stale"))
    os.makedirs(os.path.join(out, "trials", "0000"))
    with open(os.path.join(out, "trials", "0000", "metrics.jsonl"), "w") as f:
        f.write(json.dumps({"episode": 1, "eval_return": 123.0}) + "\n")
    r = sfcomp(*tune_args(out, "stale", trials=1))
    ts = load(f"sqlite:///{out}/study.db", "stale").get_trials()
    check(r.returncode == 0 and [t.state.name for t in ts] == ["FAIL"] and not ts[0].intermediate_values
          and "exists already" in ts[0].user_attrs.get("error", ""), f"a stale run folder: {ts}\n{r.stdout}{r.stderr}")
    ok("a trial whose run folder exists already fails, reporting nothing of it")


def slurm_files():
    """tune --slurm into a folder with a space: the #SBATCH line and the printed
    command quoted (no Slurm needed: nothing is submitted)."""
    out = fresh(os.path.join(OUT, "slurm files", "my study"))
    r = sfcomp(*tune_args(out, "spaced", "--slurm", "2"))
    check(r.returncode == 0, f"tune --slurm: exit {r.returncode}\n{r.stdout}{r.stderr}")
    script = os.path.join(out, "slurm", "tune.sbatch")
    text = open(script).read()
    check(f'#SBATCH --output="{out}/slurm/worker-%a.log"\n' in text, f"the #SBATCH --output line:\n{text}")
    prefix = "submit it with: sbatch "
    line = ([l for l in r.stdout.splitlines() if l.startswith(prefix)] or [prefix])[0]
    # Pasted into a shell, the command names the script.
    words = subprocess.run(["bash", "-c", "printf '%s\\n' " + line[len(prefix):]], capture_output=True, text=True)
    check(words.stdout.splitlines() == [script], f"the printed command `{line}` gives {words.stdout.splitlines()}")
    ok(f"tune --slurm into a folder with a space: quoted #SBATCH --output and `{line}`")


def interrupted_study():
    """SIGTERM to `sfcomp tune`: exit 143, the trial checkpointed; the same
    command again retries it from its run folder."""
    out = fresh(os.path.join(OUT, "interrupted"))
    args = [SFCOMP, *tune_args(out, "stopped", trials=2)]
    log = open(os.path.join(out, "first.out"), "w+")
    p = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT)
    wait_for_line(log, " episode 1: ")
    p.send_signal(signal.SIGTERM)
    code = p.wait(timeout=300)
    log.seek(0)
    text = log.read()
    check(code == 143 and "stopped by SIGTERM" in text, f"SIGTERM: exit {code}\n{text}")
    storage = f"sqlite:///{out}/study.db"
    first = load(storage, "stopped").get_trials()
    check([t.state.name for t in first] == ["FAIL"] and first[0].user_attrs.get("interrupted"), f"after SIGTERM: {first}")
    check(os.path.isdir(os.path.join(out, "trials", "0000", "checkpoint")), "the stopped trial wrote no checkpoint")
    r = sfcomp(*tune_args(out, "stopped", trials=2))
    check(r.returncode == 0 and "trial 1 started (retry of 0)" in r.stdout, f"rerun: {r.stdout}{r.stderr}")
    ts = check_study(storage, "stopped", out, 2, killed=1)
    retry = [t for t in ts if parent(t) == 0][0]
    retry_log = open(os.path.join(out, "trials", f"{retry.number:04d}.log")).read()
    check("resum" in retry_log.lower(), f"the retry did not resume the checkpoint:\n{retry_log[-800:]}")
    check("interrupted" in r.stdout, f"the table does not say why trial 0 failed:\n{r.stdout}")
    ok(f"SIGTERM: exit 143, trial 0 checkpointed; the same command retried it as trial {retry.number} from its checkpoint")


def failing_study():
    out = fresh(os.path.join(OUT, "failing"))
    space = os.path.join(out, "space.toml")
    with open(space, "w") as f:
        # Accepted by the config, refused by the training (memory).
        f.write("[buffer_size]\nchoices = [2000000000]\n")
    a = tune_args(out, "fails", trials=2)
    a[a.index("--space") + 1] = space
    # The space searches buffer_size: a --set of it is refused.
    i = a.index("buffer_size=4000")
    del a[i - 1:i + 1]
    r = sfcomp(*a)
    check(r.returncode == 0, f"failing study: exit {r.returncode}\n{r.stdout}{r.stderr}")
    ts = check_study(f"sqlite:///{out}/study.db", "fails", out, 2)
    check([t.state.name for t in ts] == ["FAIL", "FAIL"], f"states {[t.state.name for t in ts]}")
    check(all("memory" in t.user_attrs["error"] for t in ts), f"messages: {[t.user_attrs.get('error') for t in ts]}")
    check("trial 0 failed: error: the run would need about" in r.stdout, f"no message in the table:\n{r.stdout}")
    ok("a trial whose training fails is failed with its message, and the study goes on")


def postgres():
    data = fresh(os.path.join(OUT, "pg"))
    port = free_port()
    as_pg = []
    if ROOT_USER:
        # PostgreSQL refuses to run as root.
        shutil.chown(data, "postgres")
        as_pg = ["runuser", "-u", "postgres", "--"]
    bindir = sorted(d for d in os.listdir("/usr/lib/postgresql"))[-1]
    pgbin = f"/usr/lib/postgresql/{bindir}/bin"
    subprocess.run([*as_pg, f"{pgbin}/initdb", "-D", f"{data}/db", "-A", "trust", "-U", "postgres"],
                   check=True, capture_output=True)
    subprocess.run([*as_pg, f"{pgbin}/pg_ctl", "-D", f"{data}/db", "-l", f"{data}/log", "-w", "start",
                    "-o", f"-p {port} -k {data} -c listen_addresses=127.0.0.1"], check=True, capture_output=True)
    CLEANUP.append(lambda: subprocess.run([*as_pg, f"{pgbin}/pg_ctl", "-D", f"{data}/db", "-m", "immediate", "stop"],
                                          capture_output=True))
    subprocess.run(["psql", "-q", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "-c", "CREATE DATABASE optuna"],
                   check=True, capture_output=True)
    storage = f"postgresql://postgres@127.0.0.1:{port}/optuna"
    ok(f"PostgreSQL {bindir} cluster on 127.0.0.1:{port}")
    out = fresh(os.path.join(OUT, "postgres"))
    # Two machines' worth of workers: two commands on one storage.
    logs = [open(os.path.join(out, f"worker-{i}.out"), "w+") for i in (1, 2)]
    procs = [subprocess.Popen([SFCOMP, *tune_args(out, "pg", storage=storage)], stdout=logs[i], stderr=subprocess.STDOUT)
             for i in (0, 1)]
    victim = None
    deadline = time.time() + 300
    while victim is None and time.time() < deadline:
        logs[0].seek(0)
        text = logs[0].read()
        if " episode 1: " in text:
            kids = subprocess.run(["pgrep", "-P", str(procs[0].pid), "-f", "driver.py worker"], capture_output=True, text=True)
            victim = int(kids.stdout.split()[0])
        time.sleep(0.2)
    check(victim is not None, "worker 1 never reached its first evaluation")
    running = [t.number for t in load(storage, "pg").get_trials() if t.state.name == "RUNNING"]
    os.kill(victim, signal.SIGKILL)
    codes = [p.wait(timeout=900) for p in procs]
    for l in logs:
        l.seek(0)
    texts = [l.read() for l in logs]
    # The killed worker's command has no worker left to retry its trial: it
    # says so and fails; the other command retries it and finishes the study.
    check(codes == [1, 0], f"postgres workers exited {codes}:\n{texts[0]}\n{texts[1]}")
    check("killed by signal 9" in texts[0] and "no worker of this command was left to retry its trial" in texts[0],
          f"no word of the killed worker:\n{texts[0]}")
    ts = check_study(storage, "pg", out, 6, killed=1)
    dead = [t for t in ts if t.number in {parent(u) for u in ts}]
    check(len(dead) == 1 and dead[0].number in running and dead[0].state.name == "FAIL",
          f"the killed worker's trial: {[(t.number, t.state.name) for t in dead]} (running then: {running})")
    retry = [t for t in ts if parent(t) == dead[0].number][0]
    check(retry.state.name in ("COMPLETE", "PRUNED"), f"its retry {retry.number} is {retry.state.name}")
    left = subprocess.run(["pgrep", "-f", f"{out}/trials"], capture_output=True, text=True).stdout.split()
    check(not left, f"training processes left behind: {left}")
    ok(f"PostgreSQL, 2 workers, one killed by -9 in trial {dead[0].number}: it failed, trial {retry.number} "
       f"retried it ({retry.state.name.lower()}), 6 trials count")
    return storage


def slurm(storage):
    base = fresh(os.path.join(OUT, "slurm"))
    for d in ("state", "spool", "log", "run"):
        os.makedirs(os.path.join(base, d))
    munge = pwd.getpwnam("munge")
    # munged wants its key private and its socket's folder open to everyone.
    for d, mode in (("munge", 0o700), ("munge-run", 0o755)):
        os.makedirs(os.path.join(base, d))
        os.chown(os.path.join(base, d), munge.pw_uid, munge.pw_gid)
        os.chmod(os.path.join(base, d), mode)
    key = os.path.join(base, "munge", "munge.key")
    with open(key, "wb") as f:
        f.write(os.urandom(1024))
    os.chmod(key, 0o400)
    os.chown(key, munge.pw_uid, munge.pw_gid)
    sock = os.path.join(base, "munge-run", "munge.socket")
    subprocess.run(["runuser", "-u", "munge", "--", "/usr/sbin/munged", f"--key-file={key}", f"--socket={sock}",
                    f"--pid-file={base}/munge-run/munged.pid", f"--log-file={base}/munge/munged.log",
                    f"--seed-file={base}/munge/munged.seed"], check=True)
    CLEANUP.append(lambda: kill_pidfile(f"{base}/munge-run/munged.pid"))
    host = socket.gethostname().split(".")[0]
    cpus = os.cpu_count() or 1
    conf = os.path.join(base, "slurm.conf")
    with open(conf, "w") as f:
        f.write(f"""ClusterName=sfcomp-test
SlurmctldHost={host}(127.0.0.1)
SlurmctldPort={free_port()}
SlurmdPort={free_port()}
AuthType=auth/munge
AuthInfo=socket={sock}
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation={base}/state
SlurmdSpoolDir={base}/spool
SlurmctldPidFile={base}/run/slurmctld.pid
SlurmdPidFile={base}/run/slurmd.pid
SlurmctldLogFile={base}/log/slurmctld.log
SlurmdLogFile={base}/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
MpiDefault=none
NodeName={host} NodeAddr=127.0.0.1 CPUs={cpus} RealMemory=2000 State=UNKNOWN
PartitionName=test Nodes={host} Default=YES MaxTime=INFINITE State=UP
""")
    os.environ["SLURM_CONF"] = conf
    subprocess.run(["/usr/sbin/slurmctld"], check=True)
    CLEANUP.append(lambda: kill_pidfile(f"{base}/run/slurmctld.pid"))
    subprocess.run(["/usr/sbin/slurmd"], check=True)
    CLEANUP.append(lambda: kill_pidfile(f"{base}/run/slurmd.pid"))
    deadline = time.time() + 60
    while time.time() < deadline:
        state = subprocess.run(["sinfo", "-h", "-o", "%t"], capture_output=True, text=True).stdout.strip()
        if state == "idle":
            break
        time.sleep(0.5)
    check(state == "idle", f"the Slurm node is `{state}`, not idle (logs in {base}/log)")
    version = subprocess.run(["sinfo", "--version"], capture_output=True, text=True).stdout.strip()
    ok(f"{version}: single node {host} with {cpus} CPUs on 127.0.0.1")
    CLEANUP.insert(0, lambda: subprocess.run(["scancel", "--user", pwd.getpwuid(os.geteuid()).pw_name], capture_output=True))

    # An experiment's runs as a job array, its aggregation after them.
    exp = ["experiment", "transfer", "--env", "pointmass2d", "--agents", "dacgpi,sac", "--seeds", "2",
           "--preset", "tiny", "--set", "episodes=1", "--set", "robots=4", "--set", "eval_robots=4"]
    out = os.path.join(base, "experiment")
    r = sfcomp(*exp, "--out", out, "--slurm", "--submit")
    check(r.returncode == 0 and "submitted: runs job" in r.stdout, f"--slurm --submit: {r.stdout}{r.stderr}")
    jobs = r.stdout.split("runs job ")[1].split(",")[0], r.stdout.split("aggregation job ")[1].split(" ")[0]
    wait_jobs(jobs, 600)
    check(os.path.isfile(os.path.join(out, "final.csv")), f"no final.csv; {open(os.path.join(out, 'slurm', 'aggregate.log')).read() if os.path.exists(os.path.join(out, 'slurm', 'aggregate.log')) else 'no aggregate.log'}")
    local = os.path.join(base, "local")
    r = sfcomp(*exp, "--out", local, "--progress", "quiet")
    check(r.returncode == 0, f"local experiment: {r.stderr}")

    def table(d):
        with open(os.path.join(d, "final.csv")) as f:
            return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]

    check(table(out) == table(local), f"Slurm final.csv {table(out)} != local {table(local)}")
    tasks = len(open(os.path.join(out, "slurm", "runs.txt")).read().splitlines())
    ok(f"experiment --slurm --submit: an array of {tasks} runs and the aggregation (afterok) give the local final.csv")

    # Tuning workers as an array on the PostgreSQL study.
    tout = fresh(os.path.join(base, "tune"))
    r = sfcomp(*tune_args(tout, "slurm-workers", "--slurm", "2", "--submit", storage=storage, trials=4))
    check(r.returncode == 0 and "submitted: job" in r.stdout, f"tune --slurm: {r.stdout}{r.stderr}")
    job = r.stdout.split("submitted: job ")[1].split(";")[0]
    wait_jobs([job], 600)
    logs = sorted(os.listdir(os.path.join(tout, "slurm")))
    check("worker-1.log" in logs and "worker-2.log" in logs, f"worker logs: {logs}")
    check_study(storage, "slurm-workers", tout, 4)
    ok("tune --slurm 2 --submit: two array tasks on one PostgreSQL study, 4 trials")


def wait_jobs(jobs, timeout):
    deadline = time.time() + timeout
    while time.time() < deadline:
        q = subprocess.run(["squeue", "-h", "-j", ",".join(jobs), "-o", "%i %t %r"], capture_output=True, text=True)
        if not q.stdout.strip():
            return
        if "DependencyNeverSatisfied" in q.stdout:
            fail(f"a Slurm job failed: {q.stdout}")
        time.sleep(1)
    fail(f"Slurm jobs {jobs} still queued after {timeout} s")


def kill_pidfile(path):
    try:
        os.kill(int(open(path).read().split()[0]), signal.SIGTERM)
    except (OSError, ValueError):
        pass


def main():
    with open(SPACE, "w") as f:
        f.write("[lr_sf]\nlow = 1e-3\nhigh = 1e-2\nlog = true\n\n[entropy_tuning]\nchoices = [true, false]\n\n"
                "[batch_size]\nchoices = [16, 32]\n\n[sf_activation]\nchoices = [\"relu\", \"selu\"]\n\n"
                "[policy_layer_norm]\nchoices = [false, true]\n")
    t0 = time.time()
    try:
        refusals()
        edited_preset()
        sqlite_study()
        relative_sqlite()
        killed_worker()
        killed_tune()
        killed_training()
        stopped_worker("resumed")
        stopped_worker("afresh")
        stopped_worker("retry stopped")
        damaged_metrics()
        held_budget_lock()
        racing_studies()
        stale_run_folder()
        slurm_files()
        interrupted_study()
        failing_study()
        storage = postgres()
        if not ROOT_USER:
            fail("the Slurm test starts slurmctld, slurmd and munged: run it as root (CI does)")
        slurm(storage)
    finally:
        for c in CLEANUP[::-1]:
            c()
    print(f"tune: all checks passed in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
