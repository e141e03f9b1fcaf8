"""A team from pieces of one real log, checked against the log's relations.

The log is cut into N pieces of equal duration that are played at once, as robots
`robot0` ... `robotN-1`: piece k's stamps are shifted back by k times the piece
length, and its odometry is moved into a frame of its own (each starts at 0, 0, 0).
Where two robots come within `--meet` metres at the same (shifted) time, the
earlier one in robot order gets a ROBOTSEEN line: the relative pose from a reference
trajectory of the whole log (a `fleetslam map` run of it, made here unless given).

`fleetslam team` then maps the folder; the robots' trajectories, shifted back and
joined, are one trajectory of the whole log, which the benchmark's relations score.
Relations that span two pieces measure how well the robots were put together.

    python3 bench/real_team.py --log ../shared/datasets/intel.clf.gz --pieces 3 -o /tmp/intel-team
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from fleetslam.evaluation import evaluate_relations_files
from fleetslam.io import read_tum, write_tum


def open_text(path: Path):
    return gzip.open(path, "rt") if path.suffix == ".gz" else open(path, encoding="utf-8")


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], math.atan2(math.sin(a[2] + b[2]), math.cos(a[2] + b[2])))


def inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, required=True)
    ap.add_argument("--relations", type=Path, help="default: the log's .relations beside it")
    ap.add_argument("--pieces", type=int, default=3)
    ap.add_argument("--meet", type=float, default=2.5, help="distance (m) at which robots see each other")
    ap.add_argument("--reference", type=Path, help="TUM trajectory of the whole log (default: map it here)")
    ap.add_argument("--mode", default="virtual")
    ap.add_argument("--particles", type=int, default=30)
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args()
    out = args.output
    out.mkdir(parents=True, exist_ok=True)
    stem = args.log.name.split(".")[0]
    relations = args.relations or args.log.with_name(stem + ".relations")

    if args.reference is None:
        ref_dir = out / "reference"
        subprocess.run([sys.executable, "-m", "fleetslam", "map", str(args.log), "-o", str(ref_dir), "-q"], check=True)
        args.reference = ref_dir / "trajectory.tum"
    ref_t, ref_p = read_tum(args.reference)

    lines = [ln.split() for ln in open_text(args.log) if ln.startswith(("FLASER", "ODOM"))]
    stamps = [float(f[-3]) for f in lines]
    t0, t1 = min(stamps), max(stamps)
    length = (t1 - t0) / args.pieces
    team = out / "team"
    team.mkdir(exist_ok=True)
    for old in team.glob("*.clf"):
        old.unlink()

    def ref_at(t):
        k = int(np.clip(np.searchsorted(ref_t, t), 0, len(ref_t) - 1))
        return tuple(ref_p[k])

    # Encounters: for every pair, the first shifted time both are within --meet.
    grid = np.arange(0.0, length, 0.5)
    seen = {k: [] for k in range(args.pieces)}
    for i in range(args.pieces):
        for j in range(i + 1, args.pieces):
            for tau in grid:
                a, b = ref_at(t0 + i * length + tau), ref_at(t0 + j * length + tau)
                if math.hypot(a[0] - b[0], a[1] - b[1]) < args.meet:
                    rel = compose(inverse(a), b)
                    seen[i].append((t0 + tau, f"robot{j}", rel))
                    break

    shifts = {}
    for k in range(args.pieces):
        lo, hi = t0 + k * length, t0 + (k + 1) * length
        shift = -k * length
        shifts[f"robot{k}"] = shift
        frame = None
        rows = []
        for f in lines:
            t = float(f[-3])
            if not (lo <= t < hi or (k == args.pieces - 1 and t == hi)):
                continue
            if f[0] == "ODOM":
                pose = tuple(float(v) for v in f[1:4])
            else:
                n = int(f[1])
                pose = tuple(float(v) for v in f[2 + n + 3: 2 + n + 6])
            if frame is None:
                frame = inverse(pose)  # this robot's odometry starts at 0, 0, 0
            p = compose(frame, pose)
            g = list(f)
            g[-3] = g[-1] = f"{t + shift:.6f}"
            if f[0] == "ODOM":
                g[1:4] = [f"{v:.6f}" for v in p]
            else:
                n = int(f[1])
                g[2 + n: 2 + n + 3] = [f"{v:.6f}" for v in compose(frame, tuple(float(v) for v in f[2 + n: 2 + n + 3]))]
                g[2 + n + 3: 2 + n + 6] = [f"{v:.6f}" for v in p]
            rows.append((t + shift, " ".join(g)))
        for t, name, rel in seen[k]:
            rows.append((t, f"ROBOTSEEN {name} {rel[0]:.6f} {rel[1]:.6f} {rel[2]:.6f} {t:.6f} split {t:.6f}"))
        rows.sort(key=lambda r: r[0])
        (team / f"robot{k}.clf").write_text("\n".join(r[1] for r in rows) + "\n", encoding="utf-8")
    (team / "team.toml").write_text('origin = "robot0"\n', encoding="utf-8")

    run_dir = out / "run"
    subprocess.run([sys.executable, "-m", "fleetslam", "team", str(team), "-o", str(run_dir), "--mode", args.mode,
                    "--particles", str(args.particles)], check=True)
    run = json.loads((run_dir / "run.json").read_text())
    all_t, all_p = [], []
    for name, shift in shifts.items():
        path = run_dir / "trajectories" / f"{name}.tum"
        if path.exists():
            t, p = read_tum(path)
            all_t.append(t - shift)
            all_p.append(p)
    t = np.concatenate(all_t)
    p = np.concatenate(all_p)
    order = np.argsort(t, kind="stable")
    write_tum(out / "combined.tum", t[order], p[order])
    result = evaluate_relations_files(out / "combined.tum", relations)
    print(f"pieces {args.pieces}, {length:.0f} s each, mode {args.mode}: "
          + ", ".join(f"{n} {'joined via ' + str(r['via']) if r['joined'] else 'NOT joined'}" for n, r in run["robots"].items()))
    print(f"team took {run['timings']['mapping_secs']:.1f} s for {run['timings']['data_secs']:.0f} s of data")
    print(result.summary())
    return 0


if __name__ == "__main__":
    sys.exit(main())
