"""Bounded time: the team filter's update time against the length of the backlog.

When a robot joins late, its whole history waits in an acausal queue (and, for a
robot joined through an acausal instance, its causal queue lags too). The paper's
algorithm processes old and new data at the same rate, so no update should get
slower while that backlog drains. This simulates a team (or takes a team folder),
maps it, and prints mean, p99 and max update time for bins of backlog length.

    python3 bench/team_backlog.py --duration 600 --particles 100
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fleetslam import _native
from fleetslam.config import TEAM_PARTICLES, load_config
from fleetslam.team import load_team


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--team", type=Path, help="a team folder (default: simulate one)")
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds (default 600)")
    ap.add_argument("--particles", type=int, default=TEAM_PARTICLES, help=f"default {TEAM_PARTICLES}, a team's")
    ap.add_argument("--bins", type=int, default=6)
    args = ap.parse_args()
    folder = args.team
    if folder is None:
        from fleetslam.simulate import simulate_team

        folder = Path(tempfile.mkdtemp(prefix="fleetslam-backlog-")) / "team"
        simulate_team(folder, duration_s=args.duration, seed=1, progress=False)
    team = load_team(folder)
    config = load_config(None, {"filter": {"particles": args.particles}})
    mapper = _native.TeamMapper([(n, _native.read_carmen(p)) for n, p in team.logs], team.origin, config_toml=config,
                                **team.mapper_spec())
    t0 = time.perf_counter()
    while not mapper.done:
        mapper.step(1000)
    wall = time.perf_counter() - t0
    stats = mapper.stats()
    secs = np.asarray(stats["update_secs"]) * 1e3
    backlog = np.asarray(stats["backlog"])
    print(f"team {folder} ({len(team.logs)} robots), {args.particles} particles: {len(secs)} updates in {wall:.1f} s")
    print(f"backlog (queued scans of joined robots) 0 to {backlog.max()}")
    print()
    print("| backlog (scans) | updates | mean ms | p99 ms | max ms |")
    print("|---|---|---|---|---|")
    edges = np.unique(np.linspace(0, backlog.max() + 1, args.bins + 1).astype(int))
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (backlog >= lo) & (backlog < hi)
        if m.any():
            v = secs[m]
            print(f"| {lo}-{hi - 1} | {m.sum()} | {v.mean():.2f} | {np.percentile(v, 99):.2f} | {v.max():.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
