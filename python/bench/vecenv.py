"""Robot-steps per second of sfcomp.VectorEnv (Python in, Rust stepping, numpy out).

    python python/bench/vecenv.py [--robots 16384] [--steps 200] [--robot pointmass2d]

Prints the best and the median of five timed blocks of --steps steps each
(random actions drawn once, outside the timing), after one warm-up block.
"""

import argparse
import statistics
import time

import numpy as np

import sfcomp


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", type=int, default=16384)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--robot", default="pointmass2d")
    p.add_argument("--features", default="regular")
    args = p.parse_args()
    env = sfcomp.VectorEnv(args.robots, robot=args.robot, features=args.features, task="eval-nav")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = [rng.uniform(-1, 1, size=(args.robots, env._core.action_dim)).astype(np.float32) for _ in range(8)]
    rates = []
    for block in range(6):
        t0 = time.perf_counter()
        for t in range(args.steps):
            env.step(actions[t % 8])
        dt = time.perf_counter() - t0
        if block:
            rates.append(args.robots * args.steps / dt)
    print(
        f"sfcomp.VectorEnv {args.robot}/{args.features}, {args.robots} robots, {args.steps} steps per block: "
        f"best {max(rates) / 1e6:.1f} M robot-steps/s, median {statistics.median(rates) / 1e6:.1f} M"
    )


if __name__ == "__main__":
    main()
