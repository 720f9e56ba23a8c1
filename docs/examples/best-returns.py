#!/usr/bin/env python3
"""Estimates of the best achievable episode return per robot and task (docs/robots.md).

Re-implements the robots of sfcomp-core (core/src/env/: semi-implicit Euler,
two substeps of 1/120 s, actions clamped to [-1, 1] and scaled by 5), draws
start states from the same distributions (not the same robots as an
evaluation), and flies a hand-written controller that knows the goal:

- Pointmass2D: per axis, track the braking curve v = sign(e) sqrt(2 a 0.9 |e|)
  (a = 10 m/s^2, the largest acceleration per axis), i.e. a near time-optimal
  approach that stops on the goal; velocity task: track the goal velocity.
- Pointer2D: turn toward the goal (forward or backward, whichever is nearer),
  thrust along the braking curve once the heading is within about 37 degrees.

Rewards are those of core/src/task/ (docs/robots.md). Within the hover part
of the mixture both controllers stop on the goal, forgoing the speed term, so
those figures are lower bounds of the best return; the upper bounds in
docs/robots.md are analytic. Plain Python, no dependencies:

    python3 docs/examples/best-returns.py        # about 30 s
"""
import math
import random

DT = 1 / 60
H = DT / 2
STEPS = 500


def wrap(a):
    while a > math.pi:
        a -= 2 * math.pi
    while a < -math.pi:
        a += 2 * math.pi
    return a


def pointmass2d(task, rng):
    pos = [0.0, 0.0]
    vel = [rng.uniform(-1, 1) for _ in range(2)]
    gp = [rng.uniform(-10, 10) for _ in range(2)]
    gv = [rng.uniform(-3, 3) for _ in range(2)]
    total = 0.0
    for _ in range(STEPS):
        dp = [gp[i] - pos[i] for i in range(2)]
        d = math.hypot(*dp)
        if task == "train":
            u = [max(-1.0, min(1.0, (gv[i] - vel[i]) * 6)) for i in range(2)]
        else:
            u = []
            for i in range(2):
                e = dp[i]
                vdes = math.copysign(math.sqrt(2 * 10 * 0.9 * abs(e)), e)
                u.append(max(-1.0, min(1.0, (vdes - vel[i]) * 6)))
        mode = task if task != "mixture" else ("nav" if d > 3 else "hov")
        for _ in range(2):
            for i in range(2):
                vel[i] += H * 5 * u[i] / 0.5
                pos[i] += H * vel[i]
        dp = [gp[i] - pos[i] for i in range(2)]
        dv = [gv[i] - vel[i] for i in range(2)]
        succ = 1.0 if dp[0] ** 2 + dp[1] ** 2 < 1 else 0.0
        speed_diff = math.hypot(*gv) - math.hypot(*vel)
        if mode == "train":
            r = -abs(dv[0]) - abs(dv[1])
        elif mode == "nav":
            r = -abs(dp[0]) - abs(dp[1]) + 10 * succ
        elif mode == "hov":
            r = -abs(speed_diff) + 10 * succ
        else:  # single
            r = -abs(dp[0]) - abs(dp[1]) + succ
        total += r
        if dp[0] ** 2 + dp[1] ** 2 > 200:
            return total, True
    return total, False


def pointer2d(task, rng):
    pos = [0.0, 0.0]
    yaw = rng.uniform(-math.pi, math.pi)
    vel = [rng.uniform(-1, 1), rng.uniform(-1, 1)]
    wz = rng.uniform(-1, 1)
    gp = [rng.uniform(-10, 10), rng.uniform(-10, 10)]
    gvx = rng.uniform(-3, 3)
    rng.uniform(-math.pi, math.pi)  # goal yaw: no weight in these tasks
    total = 0.0
    q = 3.0
    for _ in range(STEPS):
        dx, dy = gp[0] - pos[0], gp[1] - pos[1]
        d = math.hypot(dx, dy)
        s, c = math.sin(yaw), math.cos(yaw)
        u = c * vel[0] + s * vel[1]
        e = wrap(math.atan2(dy, dx) - yaw)
        fwd = 1.0
        if abs(e) > math.pi / 2:
            e, fwd = wrap(e + math.pi), -1.0
        if d < 0.3:
            e = 0.0
        a1 = max(-1.0, min(1.0, (e * 40 - wz * 4) / (5 / 0.0928)))
        vdes = math.sqrt(2 * 10 * 0.8 * d) if math.cos(e) > 0.8 else 0.0
        a0 = max(-1.0, min(1.0, fwd * (vdes - fwd * u) * 0.6))
        mode = task if task != "mixture" else ("nav" if d > 3 else "hov")
        for _ in range(2):
            s, c = math.sin(yaw), math.cos(yaw)
            ub, vb = c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]
            fx = 10 * a0 - q * 0.0189 * ub * abs(ub)
            fy = -q * 0.0472 * vb * abs(vb)
            tz = 5 * a1 - q * 0.003354 * wz * abs(wz)
            vel[0] += H * (c * fx - s * fy)
            vel[1] += H * (s * fx + c * fy)
            wz += H * tz / 0.0928
            pos[0] += H * vel[0]
            pos[1] += H * vel[1]
            yaw = wrap(yaw + H * wz)
        dx, dy = gp[0] - pos[0], gp[1] - pos[1]
        d = math.hypot(dx, dy)
        s, c = math.sin(yaw), math.cos(yaw)
        ub, vb = c * vel[0] + s * vel[1], -s * vel[0] + c * vel[1]
        succ = 1.0 if d < 1 else 0.0
        if mode == "nav":
            r = -d + 10 * succ
        elif mode == "hov":
            r = -math.hypot(ub - gvx, vb) + 10 * succ
        else:  # single
            r = -d + succ
        total += r
        if d * d > 256 or abs(wz) > 70:
            return total, True
    return total, False


def report(name, fly, tasks, episodes, seed):
    rng = random.Random(seed)
    for task in tasks:
        runs = [fly(task, rng) for _ in range(episodes)]
        mean = sum(r for r, _ in runs) / episodes
        fails = sum(1 for _, f in runs if f)
        print(f"{name:12} {task:8} mean {mean:8.1f}  min {min(r for r, _ in runs):8.1f}  "
              f"max {max(r for r, _ in runs):8.1f}  failures {fails}/{episodes}")


if __name__ == "__main__":
    report("pointmass2d", pointmass2d, ["train", "nav", "mixture", "single"], 1000, 1)
    report("pointer2d", pointer2d, ["nav", "mixture", "single"], 500, 2)
