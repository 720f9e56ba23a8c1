"""A top view of one robot as an RGB array (Gymnasium's ``rgb_array`` mode).

The view is world-aligned and centred on the goal, which therefore stays put
while the robot flies; it spans the failure distance, so the robot is in view
until it fails. Drawn from the observation alone (numpy, no other package):

- the failure circle (grey), the goal (green), the robot (blue);
- Pointmass2D and Pointmass3D: the robot's velocity (a short blue line);
- Pointer2D: the robot's heading (white line) and the goal heading (green
  line);
- Pointmass3D: x-y from above, and a gauge at the right edge for the height
  (green: the goal's, dark blue: the robot's).
"""

import numpy as np

SIZE = 256
#: Failure distance per robot (metres): goal positions are drawn within 10 m per axis.
FAIL_DIST = {"pointmass2d": 10.0 * 2**0.5, "pointer2d": 16.0, "pointmass3d": 10.0 * 3**0.5}

_BACKGROUND = (248, 248, 245)
_CIRCLE = (200, 200, 200)
_GOAL = (40, 160, 60)
_ROBOT = (40, 90, 200)
_WHITE = (255, 255, 255)
_GAUGE = (120, 120, 120)
_HEIGHT = (20, 50, 140)

_Y, _X = np.mgrid[0:SIZE, 0:SIZE]


def _disc(img, cx, cy, r, colour):
    img[(_X - cx) ** 2 + (_Y - cy) ** 2 <= r * r] = colour


def _ring(img, cx, cy, r, colour):
    d = np.sqrt((_X - cx) ** 2 + (_Y - cy) ** 2)
    img[np.abs(d - r) <= 0.75] = colour


def _line(img, x0, y0, x1, y1, colour, width=1.5):
    # Every line starts inside the image: past twice its size from there it
    # is outside, so a longer one (a huge velocity) is drawn only that far
    # (its steps, and their time, grew with its length).
    length = float(np.hypot(x1 - x0, y1 - y0))
    if length > 2 * SIZE:
        x1, y1 = x0 + (x1 - x0) * 2 * SIZE / length, y0 + (y1 - y0) * 2 * SIZE / length
    n = int(max(abs(x1 - x0), abs(y1 - y0), 1) * 2)
    for t in np.linspace(0.0, 1.0, n + 1):
        x, y = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
        lo_x, hi_x = int(max(x - width, 0)), int(min(x + width, SIZE - 1)) + 1
        lo_y, hi_y = int(max(y - width, 0)), int(min(y + width, SIZE - 1)) + 1
        img[lo_y:hi_y, lo_x:hi_x] = colour


def frame(robot, obs):
    """(SIZE, SIZE, 3) uint8 top view of ``robot`` from its observation ``obs``."""
    if robot not in FAIL_DIST:
        raise ValueError(f"unknown robot {robot!r} (expected {', '.join(FAIL_DIST)})")
    obs = np.asarray(obs, dtype=np.float64)
    want = {"pointmass2d": 7, "pointer2d": 10, "pointmass3d": 10}[robot]
    if obs.shape != (want,):
        raise ValueError(f"obs has shape {obs.shape}, a {robot} observation is ({want},)")
    if not np.all(np.isfinite(obs)):
        raise ValueError(f"obs[{int(np.argmin(np.isfinite(obs)))}] is not finite")
    # Past this the picture's arithmetic overflows (a robot that far is off
    # the image by 10 orders of magnitude anyway).
    if np.any(np.abs(obs) > 1e12):
        i = int(np.argmax(np.abs(obs)))
        raise ValueError(f"obs[{i}] = {obs[i]:g} is too large to draw (at most 1e12 in size)")
    reach = FAIL_DIST[robot] * 1.1
    px_per_m = (SIZE / 2) / reach
    centre = SIZE / 2

    def to_px(x, y):
        # World x to the right, world y up.
        return centre + x * px_per_m, centre - y * px_per_m

    img = np.empty((SIZE, SIZE, 3), dtype=np.uint8)
    img[:] = _BACKGROUND
    _ring(img, centre, centre, FAIL_DIST[robot] * px_per_m, _CIRCLE)
    _disc(img, centre, centre, 5, _GOAL)

    if robot == "pointer2d":
        s, c = obs[1], obs[2]
        yaw = np.arctan2(s, c)
        # The goal offset is in the body frame: back to the world frame.
        bx, by = obs[3], obs[4]
        dx, dy = c * bx - s * by, s * bx + c * by
        vx = vy = None  # the observation holds the velocity relative to the goal's
        goal_yaw = yaw - obs[0]
        gx, gy = to_px(np.cos(goal_yaw) * 1.5, np.sin(goal_yaw) * 1.5)
        _line(img, centre, centre, gx, gy, _GOAL)
    else:
        dx, dy = obs[0], obs[1]
        d = 3 if robot == "pointmass3d" else 2
        vx, vy = obs[2 * d + 1], obs[2 * d + 2]

    rx, ry = to_px(-dx, -dy)
    if 0 <= rx < SIZE and 0 <= ry < SIZE:
        if vx is not None:
            ex, ey = to_px(-dx + vx * 0.5, -dy + vy * 0.5)
            _line(img, rx, ry, ex, ey, _ROBOT, width=1.0)
        _disc(img, rx, ry, 6, _ROBOT)
        if robot == "pointer2d":
            hx, hy = to_px(-dx + np.cos(yaw) * 1.2, -dy + np.sin(yaw) * 1.2)
            _line(img, rx, ry, hx, hy, _WHITE, width=1.0)

    if robot == "pointmass3d":
        # Height gauge: the robot's height relative to the goal, same scale.
        x = SIZE - 8
        _line(img, x, 4, x, SIZE - 5, _GAUGE, width=0.5)
        _line(img, x - 4, centre, x + 4, centre, _GOAL, width=1.0)
        zy = float(np.clip(centre + obs[2] * px_per_m, 4, SIZE - 5))
        _disc(img, x, zy, 4, _HEIGHT)
    return img
