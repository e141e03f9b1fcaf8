"""The team filter's three modes on one simulated team, scored against the truth.

Simulates a team (or takes a team folder with truth/), runs `fleetslam team` in
known, join and virtual mode, and prints a Markdown table: per mode and robot the
coverage (share of its scans in the map), ATE RMSE, and the map's precision/recall.

    python3 bench/team_modes.py --duration 600 --seeds 1 2 3 -o /tmp/modes
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from fleetslam.config import TEAM_PARTICLES
from fleetslam.evaluation.team import evaluate_team


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--team", type=Path, help="a team folder with truth/ (default: simulate one)")
    ap.add_argument("--duration", type=float, default=300.0)
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--sim-seed", type=int, default=1)
    ap.add_argument("--particles", type=int, default=TEAM_PARTICLES, help=f"default {TEAM_PARTICLES}, a team's")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1], help="filter seeds (a table per seed, then a summary)")
    ap.add_argument("--modes", nargs="+", default=["known", "join", "virtual"])
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args()
    team = args.team
    if team is None:
        team = args.output / "team"
        subprocess.run([sys.executable, "-m", "fleetslam", "simulate", "-o", str(team), "--duration", str(args.duration),
                        "--robots", str(args.robots), "--seed", str(args.sim_seed), "-q"], check=True)
    summary = {}
    for seed in args.seeds:
        summary[seed] = run_seed(args, team, seed)
    if len(args.seeds) > 1:
        print("| mode | " + " | ".join(f"team ATE, seed {s}" for s in args.seeds) + " | mean |")
        print("|---|" + "---|" * (len(args.seeds) + 1))
        for mode in args.modes:
            v = [summary[s][mode] for s in args.seeds]
            print(f"| {mode} | " + " | ".join(f"{x:.3f} m" for x in v) + f" | {sum(v) / len(v):.3f} m |")
    return 0


def run_seed(args, team: Path, seed: int) -> dict:
    rows = []
    team_ate = {}
    for mode in args.modes:
        out = args.output / f"{mode}-seed{seed}"
        subprocess.run([sys.executable, "-m", "fleetslam", "team", str(team), "-o", str(out), "--mode", mode,
                        "--particles", str(args.particles), "--seed", str(seed), "-q"], check=True)
        run = json.loads((out / "run.json").read_text())
        ev = evaluate_team(out, team / "truth")
        m = ev.map
        for name, r in ev.robots.items():
            rows.append((mode, name, r.joined, r.coverage, r.ate_rmse_m, r.ate_max_m))
        rows.append((mode, "map", None, None, m.occupied_precision if m else None, m.occupied_recall_observed if m else None,
                     run["timings"]["mapping_secs"], ev.team_ate_rmse_m))
        team_ate[mode] = ev.team_ate_rmse_m
    print(f"team {team}, {args.particles} particles, seed {seed}")
    print()
    print("| mode | robot | joined | coverage | ATE RMSE | ATE max |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        if row[1] == "map":
            mode, _, _, _, prec, rec, secs, ate_team = row
            print(f"| {mode} | **team** | | | {ate_team:.3f} m | map precision {100 * prec:.1f}%, recall {100 * rec:.1f}%, {secs:.1f} s |")
        else:
            mode, name, joined, cov, ate, ate_max = row
            ate_s = f"{ate:.3f} m" if joined else "-"
            max_s = f"{ate_max:.3f} m" if joined else "-"
            print(f"| {mode} | {name} | {'yes' if joined else 'no'} | {100 * cov:.1f}% | {ate_s} | {max_s} |")
    print()
    return team_ate


if __name__ == "__main__":
    sys.exit(main())
