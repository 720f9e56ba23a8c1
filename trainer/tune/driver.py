"""The Optuna side of `sfcomp tune`: workers that ask Optuna for trials, train
each one with `sfcomp train`, stream its evaluations back (for the pruner) and
tell Optuna the result; and the report (trials.csv, best.json, figures).

`sfcomp tune` writes this file into its output folder and runs it; nobody needs
to call it by hand. Each verb but guard reads the study's description, as
`sfcomp tune` wrote it after checking the arguments and the search space: from
DIR/tune.json, or for check and report, given `-`, from stdin (`sfcomp tune`
gives them the spec so: the check runs before tune.json is written, and a
copied folder is reported where it lies):

    python driver.py check  DIR/tune.json          packages, storage, study
    python driver.py worker DIR/tune.json INDEX    one worker
    python driver.py report DIR/tune.json          trials.csv, best.json, figures
    python driver.py guard CMD...                  (a worker's) one trial's training

Exit statuses that `sfcomp tune` turns into messages: 0 done, 1 failure,
3 missing package (first stdout line `missing <package>`), 4 storage refused
(first line `storage <message>`), 5 study of another search (`study <message>`),
6 no study description on stdin (`stdin <message>`), 130 interrupted.
"""

import csv
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import time

MISSING, STORAGE, STUDY, NO_SPEC = 3, 4, 5, 6
#: States of a trial that has its result.
FINISHED = ("COMPLETE", "PRUNED", "FAIL")


def die(code, kind, message):
    print(f"{kind} {message}", flush=True)
    sys.exit(code)


def need(package, module=None):
    try:
        return __import__(module or package)
    except ImportError:
        die(MISSING, "missing", package)


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the worker: the trial in flight checkpoints and stops."""


SIGNALLED = []
# Non-empty while a signal must wait for hear_signals() (see ask_with_heartbeat).
HELD = []


def on_signal(signum, _frame):
    # The first signal stops the worker; later ones (the terminal's SIGINT and
    # sfcomp tune's SIGTERM both come) change nothing.
    if SIGNALLED:
        return
    SIGNALLED.append(signum)
    if not HELD:
        raise Interrupted(signal.Signals(signum).name)


def hide_password(url):
    """The URL with its passwords as ***: of user:password@ and of a password= option."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        if ":" in cred:
            url = f"{scheme}://{cred.split(':', 1)[0]}:***@{host}"
    if "?" in url:
        base, options = url.split("?", 1)
        masked = []
        for o in options.split("&"):
            k, eq, v = o.partition("=")
            # password=, and libpq's sslpassword=
            masked.append(f"{k}=***" if eq and v and k.endswith("password") else o)
        url = base + "?" + "&".join(masked)
    return url


def quiet(optuna):
    """Optuna's notes on experimental and renamed APIs are not the user's business."""
    import warnings

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"optuna")
    warnings.filterwarnings("ignore", category=FutureWarning, module=r"__main__")
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")


def retry_callback(max_retry):
    import optuna

    # Renamed in Optuna 4.9; the old name stays for older installations.
    cls = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None) or optuna.storages.RetryFailedTrialCallback
    return cls(max_retry=max_retry)


def storage_of(spec, heartbeat=True):
    import optuna

    kwargs = {}
    if heartbeat:
        import inspect

        stale = "heartbeat_stale_trial_callback"
        if stale not in inspect.signature(optuna.storages.RDBStorage.__init__).parameters:
            stale = "failed_trial_callback"
        kwargs = {
            "heartbeat_interval": spec["heartbeat_s"],
            "grace_period": spec["grace_s"],
            stale: retry_callback(spec["retries"]),
        }
    # A fresh connection per use: a worker of a long study outlives idle
    # connections that servers close.
    engine = {"pool_pre_ping": True}
    if spec["storage"].startswith("sqlite"):
        # Several workers write one SQLite file: wait for the lock instead of failing.
        engine["connect_args"] = {"timeout": 60}
    return optuna.storages.RDBStorage(spec["storage"], engine_kwargs=engine, **kwargs)


def identity(spec):
    """What a study is a search of; a study of the same name must match it
    (``preset_config``: the preset's content, resolved)."""
    keys = ("agent", "env", "preset", "preset_config", "sets", "space", "seed", "objective")
    return {k: spec.get(k, "") for k in keys}


def canonical_sets(sets, searched=()):
    """--set overrides as sfcomp records them: the last value per field, sorted
    by field (a study recorded before sfcomp sorted them compares alike).
    Fields of ``searched`` are left out: sfcomp now refuses a --set of them,
    and one an older sfcomp recorded was replaced by the sampled value."""
    last = {}
    for s in sets or []:
        k, _, v = s.partition("=")
        last[k.strip()] = v.strip()
    return [f"{k}={last[k]}" for k in sorted(last) if k not in searched]


def differences(mine, theirs):
    """The fields of identity where two studies differ. A study recorded
    before preset_config was has none to compare."""
    def same(k):
        if k == "sets":
            searched = {p.get("name") for p in mine.get("space") or [] if isinstance(p, dict)}
            return canonical_sets(mine[k], searched) == canonical_sets(theirs.get(k), searched)
        return mine[k] == theirs.get(k)
    return [k for k in mine if not same(k) and (k in theirs or k != "preset_config")]


def recorded(theirs, diff):
    """The study's recorded values of the short fields that differ."""
    shown = [f"{k} {json.dumps(theirs.get(k))}" for k in diff if k in ("agent", "env", "preset", "sets", "seed")]
    return f"; it was recorded with {', '.join(shown)}" if shown else ""


def load_study(spec, heartbeat=True):
    import optuna

    # Not before a third of the training: early evaluations say little.
    warmup = max(1, spec["episodes"] // 3)
    pruner = {
        "median": lambda: optuna.pruners.MedianPruner(n_startup_trials=spec["startup_trials"], n_warmup_steps=warmup),
        "hyperband": lambda: optuna.pruners.HyperbandPruner(min_resource=1, max_resource=spec["episodes"]),
        "none": optuna.pruners.NopPruner,
    }[spec["pruner"]]()
    # constant_liar: workers running at the same time do not all sample the
    # point the finished trials favour.
    sampler = optuna.samplers.TPESampler(n_startup_trials=spec["startup_trials"], constant_liar=True)
    for attempt in range(5):
        try:
            # Workers that start together on a new database all create its
            # tables; the losers of that race try again.
            storage = storage_of(spec, heartbeat)
            return optuna.create_study(
                study_name=spec["study"],
                storage=storage,
                direction="maximize",
                sampler=sampler,
                pruner=pruner,
                load_if_exists=True,
            )
        except Exception as e:  # noqa: BLE001 - two workers creating the study at once
            if attempt == 4 or not race(e):
                raise
            time.sleep(0.5 + attempt)
    raise AssertionError


def race(e):
    """Whether `e` is what a worker meets when another creates the same tables or study."""
    import optuna

    text = f"{type(e).__name__} {e}"
    return isinstance(e, optuna.exceptions.DuplicatedStudyError) or any(
        k in text for k in ("UniqueViolation", "IntegrityError", "already exists", "database is locked"))


def check(spec):
    need("optuna")
    need("matplotlib")
    import optuna
    import sqlalchemy

    # The database's driver (SQLAlchemy's default for the URL's dialect).
    try:
        sqlalchemy.engine.make_url(spec["storage"]).get_dialect().import_dbapi()
    except ImportError as e:
        pip = {"psycopg": "psycopg[binary]", "psycopg2": "psycopg2-binary", "pymysql": "pymysql", "MySQLdb": "mysqlclient"}
        die(MISSING, "missing", pip.get(e.name, e.name or str(e)))
    except Exception as e:  # noqa: BLE001 - a URL SQLAlchemy cannot read
        die(STORAGE, "storage", f"{hide_password(spec['storage'])}: {e}")

    quiet(optuna)
    try:
        study = load_study(spec, heartbeat=False)
    except Exception as e:  # noqa: BLE001 - any refusal of the database
        message = str(e).splitlines()[0] if str(e) else type(e).__name__
        die(STORAGE, "storage", f"{hide_password(spec['storage'])}: {message}")
    mine = identity(spec)
    theirs = study.user_attrs.get("sfcomp")
    diff = [] if theirs is None else differences(mine, theirs)
    if theirs is None:
        study.set_user_attr("sfcomp", mine)
    elif diff:
        die(STUDY, "study", f"{spec['study']} is a search with another {', '.join(diff)} "
            f"(agent {theirs.get('agent')}, env {theirs.get('env')}, preset {theirs.get('preset')}){recorded(theirs, diff)}; "
            "use another --study (with another --out), or the same arguments as the study's first run")
    # Interrupted trials are retried by the workers, as they take trials.
    print("ok", flush=True)


def ancestors_of(t):
    """The trials that `t` retries, oldest first."""
    attrs = t.system_attrs if hasattr(t, "system_attrs") else t.study._storage.get_trial_system_attrs(t._trial_id)
    return list(attrs.get("retry_history") or [])


def parent_of(t):
    history = ancestors_of(t)
    return history[-1] if history else None


def retry_interrupted(study, spec):
    """Trials stopped by Ctrl-C or SIGTERM run again (and resume their run folder)."""
    import optuna

    trials = study.get_trials(deepcopy=False)
    retried = {parent_of(t) for t in trials}
    for t in trials:
        if t.state.name == "FAIL" and t.user_attrs.get("interrupted") and t.number not in retried:
            retry_callback(None)(study, t)


def counted(trials):
    """Trials that count toward --trials: all but those a retry replaces."""
    retried = {parent_of(t) for t in trials}
    return [t for t in trials if t.number not in retried]


def run_dir(spec, number):
    return os.path.join(spec["out"], "trials", f"{number:04d}")


def dying_with_parent(signum):
    """A preexec_fn: the child gets `signum` when this process dies, even by kill -9."""
    parent = os.getpid()
    libc = ctypes.CDLL(None, use_errno=True)

    def preexec():
        libc.prctl(1, signum)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:
            # The parent died before the prctl: no signal would come.
            os._exit(1)

    return preexec


def stop_with_tune():
    """A worker that `sfcomp tune` started (SFCOMP_TUNE_STDIN=pipe) has a pipe
    from it on stdin, which closes when that process dies, even by kill -9,
    and through a --python wrapper that does not exec: the worker then stops
    as on SIGTERM (its trial checkpoints, is marked interrupted, and the same
    command retries it) instead of training on unwatched."""
    if os.environ.pop("SFCOMP_TUNE_STDIN", None) != "pipe":
        return
    import threading

    def watch():
        try:
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, daemon=True).start()


def guard(cmd):
    """`driver.py guard CMD...`: runs a trial's training between its worker and
    it, so that a worker killed by -9 stops the training with exactly one
    SIGTERM (one checkpoint, not the abort a second signal asks for).

    Linux sends a parent-death signal each time the child is re-parented, and
    the child of a dying process of many threads (the worker: its heartbeat,
    numpy's pool) is handed from thread to thread as they exit, one signal
    each. This process has one thread: the worker's death kills it (SIGKILL),
    and the training, re-parented once, gets one SIGTERM. SIGINT and SIGTERM
    from the worker (a stop, a pruned trial) are passed on; the training's
    exit status is this process's."""
    child, pending = [], []

    def forward(signum, _frame):
        if child:
            child[0].send_signal(signum)
        else:
            pending.append(signum)  # the training is not started yet

    signal.signal(signal.SIGINT, forward)
    signal.signal(signal.SIGTERM, forward)
    try:
        child.append(subprocess.Popen(cmd, preexec_fn=dying_with_parent(signal.SIGTERM)))
    except OSError as e:
        print(f"error: {cmd[0]}: {e}", flush=True)
        sys.exit(1)
    for signum in pending:
        child[0].send_signal(signum)
    code = child[0].wait()
    if code < 0:
        # Killed by a signal: so is this process, for the worker to see
        # (SIGKILL has no handler to reset).
        if -code != signal.SIGKILL:
            signal.signal(-code, signal.SIG_DFL)
        os.kill(os.getpid(), -code)
    sys.exit(code if code >= 0 else 128 - code)


def sample(trial, space):
    params = {}
    for p in space:
        if p["kind"] == "categorical":
            params[p["name"]] = trial.suggest_categorical(p["name"], p["choices"])
        elif p["kind"] == "int":
            params[p["name"]] = trial.suggest_int(p["name"], p["low"], p["high"], log=p["log"], step=p.get("step") or 1)
        else:
            params[p["name"]] = trial.suggest_float(p["name"], p["low"], p["high"], log=p["log"], step=p.get("step"))
    return params


def toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def evals(path, seen):
    """New evaluations in metrics.jsonl: (episode, eval_return) after the first `seen` lines."""
    rows = []
    try:
        with open(path) as f:
            lines = f.read().split("\n")
    except FileNotFoundError:
        return rows, seen
    complete = lines[:-1]  # the last piece may be a line still being written
    for number, line in enumerate(complete[seen:], seen + 1):
        try:
            row = json.loads(line)
            if row.get("eval_return") is not None:
                rows.append((float(row["episode"]), float(row["eval_return"])))
        except (ValueError, TypeError, KeyError, AttributeError) as e:
            raise DamagedMetrics(f"{path} line {number} is damaged ({type(e).__name__}: {e})") from None
    return rows, len(complete)


class DamagedMetrics(Exception):
    """A line of a training's metrics.jsonl that is no evaluation record."""


def take_over(index, trial, spec, source, out):
    """Moves the run folder of trial `source` to `out`, for the retry `trial`
    to resume its checkpoint; returns whether it did. Not while a training
    holds the folder (the lock `sfcomp train` keeps on its run folder): that
    of a worker that died may still be writing its checkpoint, that of a
    stopped worker trains on, and moving the folder under it would leave two
    trainings writing one run. It waits for the folder up to the study's grace
    period, at least 30 s (a checkpoint is written within seconds of a stop),
    then leaves it to that training."""
    folder = run_dir(spec, source)
    patience = max(30, spec["grace_s"])
    path = os.path.join(folder, ".sfcomp.lock")
    deadline, said = time.monotonic() + patience, False
    while True:
        try:
            fd = os.open(path, os.O_RDONLY)
        except FileNotFoundError:
            fd = None  # no training has held the folder
        try:
            if fd is None or try_lock(fd):
                if not os.path.isdir(os.path.join(folder, "checkpoint")):
                    return False
                # Moved while locked: no training can take the folder in between.
                os.makedirs(os.path.dirname(out), exist_ok=True)
                os.rename(folder, out)
                return True
            if time.monotonic() > deadline:
                say(index, f"trial {trial.number}: the training of trial {source} still holds {folder} "
                    f"after {patience} s; this retry starts afresh in its own folder")
                return False
            if not said:
                with open(path, errors="replace") as f:
                    pid = f.read().strip() or "?"
                say(index, f"trial {trial.number} waits up to {patience} s for the training of trial {source} "
                    f"(pid {pid}) to stop: its worker is gone or stopped and it still holds {folder}")
                said = True
        finally:
            if fd is not None:
                os.close(fd)  # and with it the lock
        time.sleep(0.5)


def try_lock(f):
    """Takes the exclusive flock on ``f`` (a descriptor or file) if no one
    holds it; returns whether it did. It lasts until ``f`` is closed."""
    import fcntl

    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def say(index, message):
    print(f"[worker {index}] {message}", flush=True)


def objective(spec, index):
    import optuna

    def run(trial):
        params = sample(trial, spec["space"])
        out = run_dir(spec, trial.number)
        trial.set_user_attr("run", os.path.relpath(out, spec["out"]))
        # A retry starts with its parent's attributes: not those of its outcome.
        trial.set_user_attr("interrupted", False)
        trial.set_user_attr("error", "")
        parent = parent_of(trial)
        cmd = [spec["sfcomp"], "train", "--agent", spec["agent"], "--env", spec["env"],
               "--preset", spec["preset"], "--seed", str(spec["seed"]), "--out", out, "--progress", "lines",
               "--threads", str(spec["threads"])]
        for s in spec["sets"]:
            cmd += ["--set", s]
        for k, v in params.items():
            cmd += ["--set", f"{k}={toml_value(v)}"]
        if os.path.exists(out):
            # Not this trial's: its metrics.jsonl would be reported as this trial's.
            raise RuntimeError(f"{out} exists already (a run of another study?)")
        # A retry continues the run folder of the trial it retries where its
        # checkpoint left it; of an earlier one, if a retry was itself stopped
        # before its training made a folder.
        source = next((n for n in reversed(ancestors_of(trial)) if os.path.isdir(run_dir(spec, n))), None)
        if source is not None and take_over(index, trial, spec, source, out):
            cmd.append("--resume")
        shown = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in params.items())
        say(index, f"trial {trial.number} started{' (retry of ' + str(parent) + ')' if parent is not None else ''}: {shown}")
        os.makedirs(os.path.dirname(out), exist_ok=True)
        log_path = out + ".log"
        with open(log_path, "ab") as log:
            # Its own session: a Ctrl-C on the terminal reaches the worker, which
            # passes one SIGINT on (a second would skip the checkpoint).
            # The guard between: see guard(). It dies with this worker, even by kill -9.
            child = subprocess.Popen([sys.executable, os.path.abspath(__file__), "guard", *cmd], stdin=subprocess.DEVNULL,
                                     stdout=log, stderr=subprocess.STDOUT, preexec_fn=dying_with_parent(signal.SIGKILL),
                                     start_new_session=True)
            seen, last, step = 0, None, 0
            sent = []

            def stop(signum):
                # One signal: a second stops the training without its checkpoint.
                if not sent and child.poll() is None:
                    child.send_signal(signum)
                    sent.append(signum)
                child.wait()

            look = time.monotonic() + spec["heartbeat_s"]
            try:
                while True:
                    done = child.poll() is not None
                    rows, seen = evals(os.path.join(out, "metrics.jsonl"), seen)
                    for episode, value in rows:
                        last = value
                        if episode <= 0:
                            continue  # the untrained policy: nothing to prune on
                        step = int(round(episode))
                        trial.report(value, step)
                        say(index, f"trial {trial.number} episode {step}: eval return {value:.1f}")
                        # A training that has finished is a complete trial, its
                        # last evaluation its result: never pruned at it.
                        if not done and step < spec["episodes"] and trial.should_prune():
                            stop(signal.SIGTERM)
                            say(index, f"trial {trial.number} pruned at episode {step}")
                            raise optuna.TrialPruned(f"pruned at episode {step}: eval return {value:.1f}")
                    if done:
                        break
                    if time.monotonic() >= look:
                        # Woken from a stop (SIGSTOP, a suspended machine) past
                        # the grace period: the study gave the trial up and its
                        # retry may be waiting for this training's folder.
                        look = time.monotonic() + spec["heartbeat_s"]
                        if given_up(trial.study, trial):
                            raise optuna.exceptions.UpdateFinishedTrialError(f"trial {trial.number} was given up")
                    time.sleep(0.25)
            except Interrupted:
                # tell() marks the trial interrupted.
                stop(signal.SIGINT)
                raise
            except BaseException:
                # Pruned, given up by the study (its retry trains instead) or an
                # error here: the training checkpoints and stops, never left
                # running unwatched.
                stop(signal.SIGTERM)
                raise
        if child.returncode != 0:
            with open(log_path, errors="replace") as f:
                tail = [l for l in f.read().splitlines() if l.strip()]
            errors = [l for l in tail if l.startswith("error:")]
            if child.returncode < 0:
                # By a signal not from this worker: what the training printed
                # last is no reason.
                name = signal.Signals(-child.returncode).name
                message = f"the training was killed by signal {-child.returncode} ({name})"
            else:
                message = (errors or tail or ["no output"])[-1]
            trial.set_user_attr("error", message)
            say(index, f"trial {trial.number} failed (exit {child.returncode}): {message}")
            raise TrainingFailed(message)
        if last is None or not math.isfinite(last):
            raise TrainingFailed(f"{out}/metrics.jsonl holds no evaluation")
        say(index, f"trial {trial.number} complete: eval return {last:.1f}")
        return last

    return run


class TrainingFailed(Exception):
    """`sfcomp train` exited with an error: the trial fails, the study goes on."""


def worker(spec, index):
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    stop_with_tune()
    study, trial, announced = None, None, set()
    try:
        import optuna

        quiet(optuna)
        study = load_study(spec)
        run = objective(spec, index)
        states = (optuna.trial.TrialState.WAITING, optuna.trial.TrialState.RUNNING,
                  optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL)
        while True:
            # Trials whose worker stopped beating fail, and their retries wait.
            optuna.storages.fail_stale_trials(study)
            with budget_lock(spec, index):
                # Also those interrupted by a command that ended after this
                # one's check (a worker of a killed `sfcomp tune` checkpointing).
                retry_interrupted(study, spec)
                trials = counted(study.get_trials(deepcopy=False, states=states))
                waiting = any(t.state.name == "WAITING" for t in trials)
                if not waiting and len(trials) >= spec["trials"]:
                    trial = None
                else:
                    trial = ask_with_heartbeat(study)
                    # A signal that came meanwhile is raised here, with the
                    # trial to mark held.
                    hear_signals()
            if trial is None:
                running = [t.number for t in trials if t.state.name == "RUNNING"]
                if running:
                    # Another worker's trial is in flight; if that worker dies,
                    # its trial is retried here.
                    if not announced.issuperset(running):
                        say(index, f"waiting for trial {', '.join(map(str, running))} of another worker "
                            f"(retried here if its worker misses heartbeats for {spec['grace_s']} s)")
                        announced.update(running)
                    time.sleep(min(spec["heartbeat_s"], 5))
                    continue
                break
            tell(study, trial, run, index)
            trial = None
    except Interrupted as e:
        if trial is None:
            say(index, f"stopped by {e}")
        else:
            # Stopped between asking for the trial and running it: it is
            # retried like any other interrupted trial.
            fail_as_interrupted(study, trial)
            say(index, f"stopped by {e}: the trial in flight wrote its checkpoint; "
                "the same `sfcomp tune` command continues it")
        sys.exit(130)
    say(index, "no trials left")


def ask_with_heartbeat(study):
    """A new trial, with its first heartbeat recorded before a signal can
    stop this worker: a trial that never beat is never found stale, and the
    other workers would wait for it forever. A signal meanwhile is held (in
    Python, not by a signal mask, which the threads of numpy's pool would not
    share): the caller takes the trial, then calls hear_signals()."""
    HELD.append(True)
    try:
        trial = study.ask()
        study._storage.record_heartbeat(trial._trial_id)
    except BaseException:
        hear_signals()
        raise
    return trial


def hear_signals():
    """Raises the signal held since ask_with_heartbeat, if one came."""
    HELD.clear()
    if SIGNALLED:
        raise Interrupted(signal.Signals(SIGNALLED[0]).name)


def given_up(study, trial):
    """Whether the study failed the trial while this worker ran it: the worker
    missed its heartbeats past the grace period (stopped by SIGSTOP, a suspended
    machine), and another worker retries it."""
    return study._storage.get_trial(trial._trial_id).state.name != "RUNNING"


def fail_as_interrupted(study, trial):
    """Fails a trial stopped by SIGINT or SIGTERM, marked so that the next run retries it."""
    from optuna.trial import TrialState

    if not given_up(study, trial):
        trial.set_user_attr("interrupted", True)
        study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)


def tell(study, trial, run, index):
    import optuna
    from optuna.trial import TrialState

    beat = Heartbeat(study, trial)
    error = None
    try:
        outcome = {"values": run(trial)}
    except optuna.TrialPruned:
        outcome = {"state": TrialState.PRUNED}
    except Interrupted:
        beat.stop()
        # Also where the signal came before the objective could say so.
        fail_as_interrupted(study, trial)
        raise
    except Exception as e:  # noqa: BLE001 - a failed trial never stops the study
        outcome = {"state": TrialState.FAIL}
        if not isinstance(e, (TrainingFailed, optuna.exceptions.UpdateFinishedTrialError)):
            error = f"{type(e).__name__}: {e}"  # TrainingFailed: run() has said it
    beat.stop()
    if given_up(study, trial):
        say(index, f"trial {trial.number} was given up by the study: this worker missed its heartbeats for "
            "more than the grace period (was it stopped?); a retry of it counts instead, if retries are left")
        return
    if error:
        trial.set_user_attr("error", error)
        say(index, f"trial {trial.number} failed: {error}")
    study.tell(trial, **outcome, skip_if_finished=True)


class Heartbeat:
    """Beats for a trial in flight, as study.optimize does: a worker that dies
    (kill -9, a lost machine) stops beating, and after the grace period the
    other workers fail its trial and retry it."""

    def __init__(self, study, trial):
        import threading

        self.storage = study._storage
        self.trial_id = trial._trial_id
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.loop, daemon=True)
        self.thread.start()

    def loop(self):
        interval = self.storage.get_heartbeat_interval()
        while True:
            try:
                self.storage.record_heartbeat(self.trial_id)
            except Exception as e:  # noqa: BLE001 - a missed beat is retried at the next
                print(f"heartbeat: {e}", file=sys.stderr)
            if self.done.wait(interval):
                return

    def stop(self):
        self.done.set()
        self.thread.join()


class budget_lock:
    """Counting the trials and asking for one happen under one lock, so that
    workers together start exactly --trials trials: a file lock beside an SQLite
    database, an advisory lock on PostgreSQL. It is held for a few queries; a
    worker that waits for it longer than the grace period says so (its holder
    may be stopped, SIGSTOP or a suspended machine, and the study with it)."""

    def __init__(self, spec, index):
        self.spec = spec
        self.index = index
        self.file = None
        self.conn = None
        self.key = {"s": "sfcomp-" + spec["study"]}

    def __enter__(self):
        url = self.spec["storage"]
        if url.startswith("postgresql"):
            import sqlalchemy

            self.engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
            self.conn = self.engine.connect()
            query = sqlalchemy.text("SELECT pg_try_advisory_lock(hashtext(:s))")
            self.wait(lambda: self.conn.execute(query, self.key).scalar(),
                      f"the PostgreSQL advisory lock sfcomp-{self.spec['study']}")
        else:
            path = os.path.join(self.spec["out"], ".budget.lock")
            self.file = open(path, "w")
            self.wait(lambda: try_lock(self.file), path)
        return self

    def wait(self, take, what):
        deadline, said = time.monotonic() + self.spec["grace_s"], False
        while not take():
            if not said and time.monotonic() > deadline:
                message = (f"waiting for the study's budget lock ({what}): another worker has held it for more than "
                           f"{self.spec['grace_s']} s; is it stopped (SIGSTOP, a suspended machine)? "
                           "This worker goes on once it is released")
                say(self.index, message)
                said = True
            time.sleep(0.05)

    def __exit__(self, *exc):
        if self.conn is not None:
            import sqlalchemy

            self.conn.execute(sqlalchemy.text("SELECT pg_advisory_unlock(hashtext(:s))"), self.key)
            self.conn.close()
            self.engine.dispose()
        if self.file is not None:
            self.file.close()
        return False


def write_atomic(path, text):
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def report(spec):
    import optuna

    quiet(optuna)
    study = load_study(spec, heartbeat=False)
    trials = study.get_trials(deepcopy=False)
    names = [p["name"] for p in spec["space"]]
    out = spec["out"]
    retries = {parent_of(t): t.number for t in trials if parent_of(t) is not None}
    rows = []
    for t in trials:
        error = t.user_attrs.get("error", "")
        if t.state.name == "FAIL" and not error:
            error = "interrupted (SIGINT or SIGTERM)" if t.user_attrs.get("interrupted") else "no heartbeat: its worker died or was stopped"
        if t.number in retries:
            error += f"; retried as trial {retries[t.number]}"
        duration = (t.datetime_complete - t.datetime_start).total_seconds() if t.datetime_complete and t.datetime_start else None
        steps = sorted(t.intermediate_values)
        rows.append({
            "number": t.number,
            "state": t.state.name.lower(),
            "value": t.value,
            "last_episode": steps[-1] if steps else None,
            "duration_s": duration,
            "retry_of": parent_of(t),
            **{n: t.params.get(n) for n in names},
            "run": t.user_attrs.get("run", ""),
            "error": error,
        })
    tmp = os.path.join(out, f"trials.csv.tmp{os.getpid()}")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["number", "state", "value", "last_episode", "duration_s", "retry_of", *names, "run", "error"])
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    os.replace(tmp, os.path.join(out, "trials.csv"))
    complete = [t for t in trials if t.state.name == "COMPLETE"]
    best = max(complete, key=lambda t: t.value) if complete else None
    importances = {}
    if len(complete) >= 2 and len({json.dumps(t.params, sort_keys=True) for t in complete}) >= 2:
        try:
            importances = optuna.importance.get_param_importances(study)
        except (RuntimeError, ValueError) as e:
            print(f"parameter importances: not computed ({e})", file=sys.stderr)
    summary = {
        "study": spec["study"],
        "storage": hide_password(spec["storage"]),
        "trials": len(trials),
        "states": {s: sum(t.state.name == s for t in trials) for s in ("COMPLETE", "PRUNED", "FAIL", "RUNNING", "WAITING")},
        "best": None if best is None else {"number": best.number, "value": best.value, "params": best.params, "run": best.user_attrs.get("run", "")},
        "importances": importances,
        # Of --trials, those without their result yet (running, waiting or not
        # started): `sfcomp tune` fails where a dead worker left some.
        "trials_left": max(0, spec["trials"] - sum(t.state.name in FINISHED for t in counted(trials))),
    }
    write_atomic(os.path.join(out, "best.json"), json.dumps(summary, indent=2) + "\n")
    figures(spec, trials, importances)
    print_table(rows, names, summary)


def figures(spec, trials, importances):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    out = spec["out"]
    title = f"{spec['study']}: {spec['agent']} on {spec['env']}"
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    done = [t for t in trials if t.state.name == "COMPLETE"]
    pruned = [t for t in trials if t.state.name == "PRUNED" and t.intermediate_values]
    ax.scatter([t.number for t in done], [t.value for t in done], s=18, color="#1f77b4", label="complete (final eval return)", zorder=3)
    if pruned:
        ax.scatter([t.number for t in pruned], [t.intermediate_values[max(t.intermediate_values)] for t in pruned],
                   s=18, marker="x", color="#999999", label="pruned (last eval return)", zorder=2)
    best, xs, ys = -math.inf, [], []
    for t in sorted(done, key=lambda t: t.number):
        best = max(best, t.value)
        xs.append(t.number)
        ys.append(best)
    if xs:
        ax.step(xs, ys, where="post", color="#d62728", label="best so far")
    ax.set_xlabel("trial")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_ylabel("eval return")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    save(fig, os.path.join(out, "history.png"))
    plt.close(fig)
    # At least three bars' height: tight_layout cannot fit the title and the
    # axis label into less (a one-parameter space warned so).
    fig, ax = plt.subplots(figsize=(6.4, 0.5 + 0.4 * max(3, len(importances))), dpi=120)
    if importances:
        names = list(importances)[::-1]
        ax.barh(names, [importances[n] for n in names], color="#1f77b4")
        ax.set_xlabel("importance (fANOVA, share of the variance of the final eval return)")
    else:
        ax.text(0.5, 0.5, "not enough complete trials for importances", ha="center", va="center", transform=ax.transAxes)
        ax.set_yticks([])
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    save(fig, os.path.join(out, "importances.png"))
    plt.close(fig)


def save(fig, path):
    tmp = f"{path}.tmp{os.getpid()}.png"
    fig.savefig(tmp)
    os.replace(tmp, path)


def print_table(rows, names, summary):
    def fmt(v):
        if v is None or v == "":
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    head = ["trial", "state", "value", "episode", "s", *names]
    table = [[fmt(r["number"]), r["state"], fmt(r["value"]), fmt(r["last_episode"]), fmt(r["duration_s"] and round(r["duration_s"])),
              *[fmt(r[n]) for n in names]] for r in rows]
    widths = [max(len(h), *(len(row[i]) for row in table)) if table else len(h) for i, h in enumerate(head)]
    print("  ".join(h.rjust(w) for h, w in zip(head, widths)))
    for row in table:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths)))
    s = summary["states"]
    print(f"study {summary['study']}: {summary['trials']} trials, {s['COMPLETE']} complete, {s['PRUNED']} pruned, "
          f"{s['FAIL']} failed, {s['RUNNING']} running, {s['WAITING']} waiting ({summary['storage']})")
    for r in rows:
        if r["error"]:
            print(f"  trial {r['number']} failed: {r['error']}")
    b = summary["best"]
    if b:
        print(f"best: trial {b['number']}, eval return {b['value']:.1f} ({b['run']})")
    if summary["importances"]:
        print("importances: " + ", ".join(f"{k} {v:.2f}" for k, v in summary["importances"].items()))


def main():
    # `sfcomp` blocks SIGINT and SIGTERM in its threads (it awaits them on one
    # of its own) and its children inherit the mask: unblock them here, so
    # that a worker and its trainings hear them.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    if sys.argv[1:2] == ["guard"] and len(sys.argv) > 2:
        guard(sys.argv[2:])
    if len(sys.argv) < 3 or sys.argv[1] not in ("check", "worker", "report"):
        sys.exit(__doc__)
    if sys.argv[2] == "-":
        if sys.argv[1] == "worker":
            # A worker's stdin is the pipe that tells it `sfcomp tune` died.
            sys.exit("driver.py: a worker reads DIR/tune.json, not `-`")
        try:
            spec = json.load(sys.stdin)
        except ValueError as e:
            die(NO_SPEC, "stdin", f"no study description on stdin ({e})")
    else:
        with open(sys.argv[2]) as f:
            spec = json.load(f)
    if sys.argv[1] == "check":
        check(spec)
    elif sys.argv[1] == "worker":
        worker(spec, int(sys.argv[3]) if len(sys.argv) > 3 else 1)
    else:
        report(spec)


if __name__ == "__main__":
    main()
