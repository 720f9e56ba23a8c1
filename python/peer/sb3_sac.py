"""sfcomp's SAC against Stable-Baselines3's, on sfcomp/Pointmass2D-v0 with the single task.

    pip install ./python stable-baselines3 matplotlib
    cargo build --release -p sfcomp-trainer
    python python/peer/sb3_sac.py --out results/peer      # about 7 minutes here

Run by hand, not in CI (it trains nine agents). For each seed it trains

- sfcomp's SAC: `sfcomp train --agent sac --preset quick` on the single task
  (128 robots, 10 episodes of 500 steps = 640,000 robot-steps, one update of
  mini-batch 256 per vector step after 1024 robot-steps of warm-up), and
- Stable-Baselines3's SAC on 128 copies of the Gymnasium environment, with the
  same budget: 640,000 robot-steps, one gradient step of mini-batch 256 per
  vector step after 1024 robot-steps, a buffer of 10^6, gamma 0.99, tau 0.005,
  automatic entropy tuning with target -A, and the same layer widths (policy
  64-64, Q networks 128-128); twice: with SB3's one learning rate (3e-4,
  what SB3 users run) and with sfcomp's three (Q networks, policy,
  temperature: the `quick` preset's tuned values).

Both learn from one CPU thread, one run at a time, so their wall times
compare. Every 2 episodes (128,000 robot-steps) each is evaluated as the
trainer evaluates: 128 freshly reset robots, one 500-step episode each,
deterministic actions, the return summed over the episode. sfcomp's curve is
its own metrics.jsonl; SB3's is evaluated here on sfcomp.VectorEnv. Both final
policies are also evaluated here on the same robots, so that the two protocols
can be checked against each other on sfcomp's model.

Writes OUT/curves.csv, OUT/final.csv and OUT/sb3-sac.png (and .svg), and
prints the table that docs/results.md shows.
"""

import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import sfcomp

ROBOTS = 128
EPISODES = 10
STEPS = 500
EVAL_EVERY = 2  # episodes
BATCH = 256
WARMUP = 1024
EVAL_SEED = 1_000_000
ENV_ID = "sfcomp/Pointmass2D-v0"
TASK = "single"


def need(module, pip):
    try:
        return __import__(module)
    except ImportError:
        sys.exit(f"error: this script needs {module}: pip install {pip}")


def evaluate(act, seed=EVAL_SEED):
    """Mean and sd over ROBOTS robots of the return of one STEPS-step episode
    (deterministic actions; a robot that fails is reset and goes on, as in
    the trainer's evaluation)."""
    env = sfcomp.VectorEnv(ROBOTS, robot="pointmass2d", task=TASK)
    obs, _ = env.reset(seed=seed)
    total = np.zeros(ROBOTS)
    for _ in range(STEPS):
        obs, reward, _, _, _ = env.step(np.ascontiguousarray(act(obs), dtype=np.float32))
        total += reward
    return float(total.mean()), float(total.std())


def train_sfcomp(bin_path, seed, out):
    run = out / f"sfcomp-s{seed}"
    cmd = [
        str(bin_path), "train", "--agent", "sac", "--env", "pointmass2d", "--preset", "quick",
        "--seed", str(seed), "--threads", "1", "--out", str(run), "--force",
        "--set", f'train_task="{TASK}"', "--set", f'eval_task="{TASK}"',
    ]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    metrics = sfcomp.read_run(run)["metrics"]
    curve = [(m["robot_steps"], m["eval_return"]) for m in metrics]
    model = sfcomp.load(run / "model.sfc")
    final_here = evaluate(lambda o: model.act(o))
    return curve, wall, final_here


#: sfcomp's `quick` SAC learning rates (trainer/presets/quick.toml; lr_alpha is the default).
QUICK_LR = {"critic": 0.00818, "actor": 0.003568, "ent_coef": 0.0003}


def train_sb3(seed, out, rates):
    """SB3's SAC; ``rates`` None: SB3's one learning rate (3e-4) for all,
    else the Q networks, the policy and the temperature each at its own."""
    torch = need("torch", "torch")
    sb3 = need("stable_baselines3", "stable-baselines3")
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    class SacRates(sb3.SAC):
        """SB3's SAC with one Adam learning rate per optimiser (SB3 has one for all)."""

        def _update_learning_rate(self, optimizers):
            if rates is None:
                return super()._update_learning_rate(optimizers)
            owners = {id(self.actor.optimizer): "actor", id(self.critic.optimizer): "critic"}
            for opt in optimizers:
                for group in opt.param_groups:
                    group["lr"] = rates[owners.get(id(opt), "ent_coef")]

    torch.set_num_threads(1)
    curve = []

    def eval_now(model):
        ret, _ = evaluate(lambda o: model.predict(o, deterministic=True)[0])
        curve.append((model.num_timesteps, ret))

    class EveryTwoEpisodes(BaseCallback):
        def _on_training_start(self):
            eval_now(self.model)

        def _on_step(self):
            if self.n_calls % (EVAL_EVERY * STEPS) == 0:
                eval_now(self.model)
            return True

    env = make_vec_env(ENV_ID, n_envs=ROBOTS, seed=seed, env_kwargs={"task": TASK})
    model = SacRates(
        "MlpPolicy",
        env,
        buffer_size=1_000_000,
        learning_starts=WARMUP,
        batch_size=BATCH,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": {"pi": [64, 64], "qf": [128, 128]}},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=ROBOTS * EPISODES * STEPS, callback=EveryTwoEpisodes())
    wall = time.perf_counter() - t0
    final_here = evaluate(lambda o: model.predict(o, deterministic=True)[0])
    model.save(out / f"sb3{'-rates' if rates else ''}-s{seed}")
    return curve, wall, final_here


#: Curve colour and name of each implementation.
IMPLS = {
    "sfcomp": ("#1f77b4", "sfcomp SAC"),
    "sb3": ("#d62728", "SB3 SAC, its learning rate (3e-4)"),
    "sb3-rates": ("#ff7f0e", "SB3 SAC, sfcomp's learning rates"),
}


def mean_sd(xs):
    return statistics.mean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def plot(rows, random_return, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8.4, 4.0), layout="constrained")
    for impl in IMPLS:
        pts = sorted({r["robot_steps"] for r in rows if r["impl"] == impl})
        mean, lo, hi = [], [], []
        for p in pts:
            m, sd = mean_sd([r["eval_return"] for r in rows if r["impl"] == impl and r["robot_steps"] == p])
            mean.append(m)
            lo.append(m - 2 * sd)
            hi.append(m + 2 * sd)
        x = np.array(pts) / 1e6
        colour, label = IMPLS[impl]
        ax.plot(x, mean, color=colour, label=label, marker="o", markersize=3)
        ax.fill_between(x, lo, hi, color=colour, alpha=0.2, linewidth=0)
    ax.axhline(random_return, color="grey", linestyle="--", linewidth=1, label="uniform random actions")
    ax.set_xlabel("robot-steps (millions)")
    ax.set_ylabel("evaluation return (single task)")
    ax.set_title("Pointmass2D, single task: mean and 2 sd over seeds")
    # Beside the axes, not over the data.
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), frameon=False, fontsize=9)
    ax.grid(alpha=0.3)
    for ext in ("png", "svg"):
        fig.savefig(out / f"sb3-sac.{ext}", dpi=120)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("results/peer"))
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--sfcomp", type=Path, default=Path(os.environ.get("SFCOMP_BIN", "target/release/sfcomp")))
    p.add_argument("--redraw", action="store_true", help="only redraw the figure and the table from OUT's CSV files")
    args = p.parse_args()
    if args.redraw:
        return redraw(args.out)
    need("torch", "torch")
    need("stable_baselines3", "stable-baselines3")
    need("matplotlib", "matplotlib")
    if not args.sfcomp.is_file():
        sys.exit(f"error: no sfcomp binary at {args.sfcomp} (cargo build --release -p sfcomp-trainer, or --sfcomp PATH)")
    args.out.mkdir(parents=True, exist_ok=True)

    rng = np.random.default_rng(0)
    random_return, _ = evaluate(lambda o: rng.uniform(-1, 1, (len(o), 2)))

    rows, finals = [], []
    for seed in args.seeds:
        curve, wall, here = train_sfcomp(args.sfcomp, seed, args.out)
        rows += [{"impl": "sfcomp", "seed": seed, "robot_steps": s, "eval_return": r} for s, r in curve]
        finals.append({"impl": "sfcomp", "seed": seed, "final_own": curve[-1][1], "final_here": here[0], "wall_s": wall})
        print(f"sfcomp seed {seed}: final {curve[-1][1]:.0f} (here {here[0]:.0f}), {wall:.1f} s", flush=True)
        for impl, rates in (("sb3", None), ("sb3-rates", QUICK_LR)):
            curve, wall, here = train_sb3(seed, args.out, rates)
            rows += [{"impl": impl, "seed": seed, "robot_steps": s, "eval_return": r} for s, r in curve]
            finals.append({"impl": impl, "seed": seed, "final_own": curve[-1][1], "final_here": here[0], "wall_s": wall})
            print(f"{impl} seed {seed}: final {curve[-1][1]:.0f} (here {here[0]:.0f}), {wall:.1f} s", flush=True)

    with open(args.out / "curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["impl", "seed", "robot_steps", "eval_return"])
        w.writeheader()
        w.writerows(rows)
    with open(args.out / "final.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["impl", "seed", "final_own", "final_here", "wall_s"])
        w.writeheader()
        w.writerows(finals)
    with open(args.out / "summary.json", "w") as f:
        json.dump({"random_return": random_return, "seeds": args.seeds}, f)
    plot(rows, random_return, args.out)
    table(finals, random_return)


def redraw(out):
    try:
        with open(out / "curves.csv") as f:
            rows = [{**r, "robot_steps": int(r["robot_steps"]), "eval_return": float(r["eval_return"])} for r in csv.DictReader(f)]
        with open(out / "final.csv") as f:
            finals = [{**r, **{k: float(r[k]) for k in ("final_own", "final_here", "wall_s")}} for r in csv.DictReader(f)]
        with open(out / "summary.json") as f:
            random_return = json.load(f)["random_return"]
    except (OSError, KeyError, ValueError) as e:
        sys.exit(f"error: cannot redraw from {out}: {e}")
    plot(rows, random_return, out)
    table(finals, random_return)


def table(finals, random_return):
    print(f"\nrandom actions: {random_return:.0f}")
    print("| implementation | seeds | final return (mean +- 2 sd) | final, evaluated here | wall s per run (mean) |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for impl, (_, name) in IMPLS.items():
        fs = [f for f in finals if f["impl"] == impl]
        m, sd = mean_sd([f["final_own"] for f in fs])
        mh, sdh = mean_sd([f["final_here"] for f in fs])
        print(f"| {name} | {len(fs)} | {m:.0f} +- {2 * sd:.0f} | {mh:.0f} +- {2 * sdh:.0f} | {statistics.mean(f['wall_s'] for f in fs):.1f} |")


if __name__ == "__main__":
    main()
