"""The built-in example log: a robot driving two loops in a room, as a CARMEN log.

The room is a rectangle with a pillar and a wall stub, scanned by exact ray casting;
the odometry is the true motion with a heading bias and noise, so the filter has
something to fix. `fleetslam map` uses it when no log is given, and the tests use it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Tuple

import numpy as np

# Walls as segments (x1, y1, x2, y2): a 12 m x 8 m room, a 1 m square pillar and a
# wall stub.
WALLS = [
    (0, 0, 12, 0), (12, 0, 12, 8), (12, 8, 0, 8), (0, 8, 0, 0),
    (5, 3.5, 6, 3.5), (6, 3.5, 6, 4.5), (6, 4.5, 5, 4.5), (5, 4.5, 5, 3.5),
    (9, 0, 9, 2.5),
]
BEAMS = 181
MAX_RANGE_M = 81.9


def cast(x: float, y: float, angle: float) -> float:
    dx, dy = math.cos(angle), math.sin(angle)
    best = MAX_RANGE_M
    for x1, y1, x2, y2 in WALLS:
        ex, ey = x2 - x1, y2 - y1
        den = dx * ey - dy * ex
        if abs(den) < 1e-12:
            continue
        t = ((x1 - x) * ey - (y1 - y) * ex) / den
        u = ((x1 - x) * dy - (y1 - y) * dx) / den
        if t > 0 and 0 <= u <= 1:
            best = min(best, t)
    return best


def true_path(n: int) -> List[Tuple[float, float, float]]:
    """A loop around the pillar, n poses."""
    poses = []
    for i in range(n):
        a = 2 * math.pi * i / (n / 2)  # two laps
        x, y = 5.5 + 3.5 * math.cos(a), 4.0 + 2.5 * math.sin(a)
        heading = math.atan2(2.5 * math.cos(a), -3.5 * math.sin(a))
        poses.append((x, y, heading))
    return poses


def write_room_log(path: Path, n: int = 240, seed: int = 0, heading_bias_rad: float = 0.004) -> List[Tuple[float, float, float]]:
    """Writes the log and returns the true poses, one per scan."""
    rng = np.random.default_rng(seed)
    truth = true_path(n)
    odom = [truth[0]]
    for a, b in zip(truth, truth[1:]):
        # True increment in the robot frame, then a biased, noisy copy.
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        ux, uy, ut = c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        ux *= 1.0 + rng.normal(0, 0.02)
        ut += heading_bias_rad + rng.normal(0, 0.005)
        o = odom[-1]
        co, so = math.cos(o[2]), math.sin(o[2])
        odom.append((o[0] + co * ux - so * uy, o[1] + so * ux + co * uy, o[2] + ut))
    lines = ["# fleetslam built-in example log (synthetic room, two loops)", "PARAM robot_front_laser_max 81.9 nohost 0.0"]
    for i, (p, o) in enumerate(zip(truth, odom)):
        t = 1000.0 + 0.2 * i
        ranges = []
        for k in range(BEAMS):
            r = cast(p[0], p[1], p[2] - math.pi / 2 + k * math.pi / (BEAMS - 1))
            ranges.append(r if r >= MAX_RANGE_M else r + rng.normal(0, 0.01))
        lines.append(f"ODOM {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} 0.3 0.0 0.0 {t - 0.05:.6f} nohost {t - 0.05:.6f}")
        lines.append(
            f"FLASER {BEAMS} " + " ".join(f"{r:.3f}" for r in ranges)
            + f" {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} {t:.6f} nohost {t:.6f}"
        )
    path.write_text("\n".join(lines) + "\n")
    return truth
