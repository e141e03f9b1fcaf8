"""Teams cut from the SLAM benchmark's real logs, joined and scored by the log's own relations.

The log is cut, in its file order, into N pieces of about equal duration, and each
piece is one robot (`robot0` ... `robotN-1`) with its own odometry frame (each starts
at 0, 0, 0) and its own clock. Its lines stay as the log has them, stamps that go
backwards included: only shifted by the robot's clock offset.

The encounters are the log's ground-truth relations, not fleetslam's own output: a
relation between a scan of piece i and a scan of piece j, less than `--meet` metres
apart, is a ROBOTSEEN line in robot i's file (right after that scan), and robot j's
clock is set so that its scan is taken at the same moment. The first such relation
that ties a robot to the robots already tied (keeping the robots' clocks nearest to
all pieces playing at once) sets its clock; every other relation that then happens at
one moment (within 0.05 s) is an encounter too.

The answer key is the rest of the relations. `fleetslam team` maps the folder at each
seed; its trajectories, clocks undone and laid end to end in the log's order, are one
trajectory of the whole log, scored over all relations and over those whose two scans
are in different robots' pieces (how well the robots were put together), against
`fleetslam map` on the whole log at the same seed.

    python3 bench/real_team.py --log ../shared/datasets/intel.clf.gz --pieces 3 --seeds 1-6 -o /tmp/intel-team
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np

from fleetslam.evaluation import evaluate_relations
from fleetslam.geometry import compose, inverse, wrap_angle
from fleetslam.evaluation.relations import load_relations
from fleetslam.io import read_tum

#: An encounter and the observed robot's scan are this close in time (s) when both
#: come from one relation whose clocks were set by another.
SAME_MOMENT_S = 0.05


def open_text(path: Path):
    return gzip.open(path, "rt") if path.suffix == ".gz" else open(path, encoding="utf-8")


def in_frame(frame, pose):
    """frame * pose, its heading wrapped."""
    moved = compose(frame, pose)
    moved[2] = wrap_angle(moved[2])
    return moved


def parse_seeds(text: str) -> List[int]:
    if "-" in text:
        lo, hi = text.split("-")
        return list(range(int(lo), int(hi) + 1))
    return [int(s) for s in text.split(",")]


def build_team(log: Path, relations_path: Path, pieces: int, meet_m: float, out: Path, robotseen: bool = True) -> Dict:
    """Writes the team folder `out/team` and the answer keys; returns what was built.
    Without `robotseen`, the robots' files have no ROBOTSEEN line (the relations still
    set the clocks, and stay out of the answer key): the robots can join only where
    their maps overlap."""
    lines = [ln.split() for ln in open_text(log) if ln.startswith(("FLASER", "ODOM"))]
    scans = [k for k, f in enumerate(lines) if f[0] == "FLASER"]
    stamps = [float(lines[k][-3]) for k in scans]
    t0, t1 = stamps[0], stamps[-1]
    length = (t1 - t0) / pieces
    # Cut in file order at the first scan stamped at or after each boundary.
    cuts = [0]
    for k in range(1, pieces):
        first = next(s for s, t in zip(scans, stamps) if t >= t0 + k * length)
        cuts.append(first)
    cuts.append(len(lines))
    piece_of_line = np.zeros(len(lines), dtype=int)
    for k in range(pieces):
        piece_of_line[cuts[k]:cuts[k + 1]] = k
    # A relation names a scan by its stamp: the first scan with that stamp.
    scan_at: Dict[float, int] = {}
    for s, t in zip(scans, stamps):
        scan_at.setdefault(round(t, 6), s)

    relations = load_relations(relations_path)
    ends = []  # (relation index, line of t1, line of t2, piece 1, piece 2)
    for r, (ta, tb, x, y, _) in enumerate(relations):
        la, lb = scan_at.get(round(ta, 6)), scan_at.get(round(tb, 6))
        if la is None or lb is None:
            continue
        ends.append((r, la, lb, int(piece_of_line[la]), int(piece_of_line[lb])))

    # Clocks: robot 0 keeps its own; each other robot's is set by the relation that
    # ties it to a robot already tied (its observer), the one keeping it nearest to
    # all pieces playing at once.
    shift = {0: 0.0}
    observer_of: Dict[int, Tuple[int, int, int, int]] = {}  # relation -> (observer piece, line, observed piece, line)
    near = [(r, la, lb, pa, pb) for r, la, lb, pa, pb in ends if pa != pb and math.hypot(relations[r][2], relations[r][3]) < meet_m]
    while len(shift) < pieces:
        best = None
        for r, la, lb, pa, pb in near:
            for i, li, j, lj in ((pa, la, pb, lb), (pb, lb, pa, la)):
                if i in shift and j not in shift:
                    s = float(lines[li][-3]) + shift[i] - float(lines[lj][-3])
                    cost = abs(s + j * length)
                    if best is None or cost < best[0]:
                        best = (cost, s, r, (i, li, j, lj))
        if best is None:
            raise SystemExit(f"{log}: no relation under {meet_m} m ties piece(s) {sorted(set(range(pieces)) - set(shift))} to the others")
        _, s, r, who = best
        shift[who[2]] = s
        observer_of[r] = who
    # Those, and every other relation between two robots that is one moment with
    # these clocks, are ROBOTSEEN lines in the observer's file, after its scan.
    seen: Dict[int, List[Tuple[int, str, Tuple[float, float, float]]]] = {k: [] for k in range(pieces)}
    used = set()
    for r, la, lb, pa, pb in near:
        same = abs(float(lines[la][-3]) + shift[pa] - float(lines[lb][-3]) - shift[pb]) <= SAME_MOMENT_S
        if r not in observer_of and not same:
            continue
        i, li, j, lj = observer_of.get(r, (pa, la, pb, lb))
        pose = tuple(relations[r][2:5])
        if i != pa:  # the relation runs from the observed robot's scan
            pose = inverse(pose)
        seen[i].append((li, f"robot{j}", pose))
        used.add(r)

    team = out / "team"
    team.mkdir(parents=True, exist_ok=True)
    for old in team.glob("*.clf"):
        old.unlink()
    for k in range(pieces):
        frame = None
        rows = []
        after = {}
        for la, name, (x, y, yaw) in seen[k]:
            after.setdefault(la, []).append((name, x, y, yaw))
        for li in range(cuts[k], cuts[k + 1]):
            f = lines[li]
            n = int(f[1]) if f[0] == "FLASER" else 0
            odom_at = slice(1, 4) if f[0] == "ODOM" else slice(2 + n + 3, 2 + n + 6)
            pose = tuple(float(v) for v in f[odom_at])
            if frame is None:
                frame = inverse(pose)  # this robot's odometry starts at 0, 0, 0
            g = list(f)
            t = float(f[-3]) + shift[k]
            g[-3] = g[-1] = f"{t:.6f}"
            g[odom_at] = [f"{v:.6f}" for v in in_frame(frame, pose)]
            if f[0] == "FLASER":
                laser = tuple(float(v) for v in f[2 + n: 2 + n + 3])
                g[2 + n: 2 + n + 3] = [f"{v:.6f}" for v in in_frame(frame, laser)]
            rows.append(" ".join(g))
            for name, x, y, yaw in (after.get(li, []) if robotseen else []):
                rows.append(f"ROBOTSEEN {name} {x:.6f} {y:.6f} {yaw:.6f} {t:.6f} realteam {t:.6f}")
        (team / f"robot{k}.clf").write_text("\n".join(rows) + "\n", encoding="utf-8")
    # No `teammates_in_scans = true`: the pieces are one robot at other times, so
    # none shows in another's scans.
    (team / "team.toml").write_text('origin = "robot0"\n', encoding="utf-8")

    # The answer keys: the relations that were not encounters, and of those the
    # ones across two robots' pieces.
    key = np.array([r for r in range(len(relations)) if r not in used], dtype=int)
    cross = np.array([r for r, la, lb, pa, pb in ends if pa != pb and r not in used], dtype=int)
    return {
        "team": team,
        "shifts": {f"robot{k}": shift[k] for k in range(pieces)},
        "pieces_s": [float(lines[cuts[k + 1] - 1][-3]) - float(lines[cuts[k]][-3]) for k in range(pieces)],
        "encounters": len(used),
        "key": relations[np.sort(key)],
        "cross": relations[np.sort(cross)] if len(cross) else np.zeros((0, 5)),
    }


def add_foreign(team: Path, log: Path, pieces: int, meet_m: float, out: Path, start_s: float) -> List[str]:
    """Robots `other0` ... from another log (another building), cut the same way and
    without ROBOTSEEN lines, their clocks moved to start at `start_s`, added to the
    team folder: none of them may join. Returns their names."""
    stem = log.name.split(".")[0]
    built = build_team(log, log.with_name(stem + ".relations"), pieces, meet_m, out / "foreign", robotseen=False)
    files = [built["team"] / f"robot{k}.clf" for k in range(pieces)]
    first = min(float(ln.split()[-3]) for f in files for ln in f.read_text(encoding="utf-8").splitlines()[:1])
    names = []
    for k, f in enumerate(files):
        rows = []
        for ln in f.read_text(encoding="utf-8").splitlines():
            g = ln.split()
            t = float(g[-3]) - first + start_s
            g[-3] = g[-1] = f"{t:.6f}"
            rows.append(" ".join(g))
        (team / f"other{k}.clf").write_text("\n".join(rows) + "\n", encoding="utf-8")
        names.append(f"other{k}")
    return names


def combined_trajectory(run_dir: Path, shifts: Dict[str, float]) -> Tuple[np.ndarray, np.ndarray]:
    """The robots' trajectories, clocks undone, end to end in robot order (the log's order)."""
    ts, ps = [], []
    for name, shift in shifts.items():
        path = run_dir / "trajectories" / f"{name}.tum"
        if path.exists():
            t, p = read_tum(path)
            ts.append(t - shift)
            ps.append(p)
    if not ts:
        return np.zeros(0), np.zeros((0, 3))
    return np.concatenate(ts), np.concatenate(ps)


def fleetslam(*args: str) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fleetslam", *args, "-q"], check=True)
    return time.perf_counter() - t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--log", type=Path, required=True)
    ap.add_argument("--relations", type=Path, help="default: the log's .relations beside it")
    ap.add_argument("--pieces", type=int, default=3)
    ap.add_argument("--meet", type=float, default=2.5, help="largest distance (m) of a relation taken as an encounter")
    ap.add_argument("--seeds", default="1-6", help="e.g. 1-6 or 1,3")
    ap.add_argument("--config", type=Path, help="config for both `fleetslam team` and `fleetslam map`")
    ap.add_argument("--no-single", action="store_true", help="skip the single-robot runs")
    ap.add_argument("--no-robotseen", action="store_true", help="leave every ROBOTSEEN line out: the robots join only "
                    "where their maps overlap")
    ap.add_argument("--foreign", type=Path, metavar="LOG", help="also add robots cut from this log of another building "
                    "(as many as --foreign-pieces, no ROBOTSEEN lines): a join of any of them is a false join")
    ap.add_argument("--foreign-pieces", type=int, default=2)
    ap.add_argument("-o", "--output", type=Path, required=True)
    args = ap.parse_args()
    out = args.output
    stem = args.log.name.split(".")[0]
    relations = args.relations or args.log.with_name(stem + ".relations")
    built = build_team(args.log, relations, args.pieces, args.meet, out, robotseen=not args.no_robotseen)
    print(f"{stem} as {args.pieces} robots ({', '.join(f'{s:.0f}' for s in built['pieces_s'])} s), "
          f"{built['encounters']} encounters{' (left out: no ROBOTSEEN lines)' if args.no_robotseen else ''}; answer key {len(built['key'])} relations, {len(built['cross'])} across robots")
    foreign: List[str] = []
    if args.foreign:
        start = min(float(ln.split()[-3]) for ln in (built["team"] / "robot0.clf").read_text(encoding="utf-8").splitlines()[:1])
        foreign = add_foreign(built["team"], args.foreign, args.foreign_pieces, args.meet, out, start)
        print(f"with {len(foreign)} robots from {args.foreign.name} (another building): {', '.join(foreign)}")
    config = ["--config", str(args.config)] if args.config else []
    rows = []
    for seed in parse_seeds(args.seeds):
        run_dir = out / f"seed{seed}"
        wall = fleetslam("team", str(built["team"]), "-o", str(run_dir), "--seed", str(seed), *config)
        run = json.loads((run_dir / "run.json").read_text())
        t, p = combined_trajectory(run_dir, built["shifts"])
        every = evaluate_relations(t, p, built["key"][:, :5])
        cross = evaluate_relations(t, p, built["cross"][:, :5])
        row = {"seed": seed, "all_m": every.translation_mean_m, "cross_m": cross.translation_mean_m,
               "covered": every.matched / max(every.total, 1),
               "joined": sum(r["joined"] for n, r in run["robots"].items() if n not in foreign),
               "false_joins": sum(run["robots"][n]["joined"] for n in foreign),
               "overlap_secs": sum(r["overlap"]["secs"] for r in run["robots"].values()),
               "mapping_secs": run["timings"]["mapping_secs"],
               "wall_s": wall, "loops": run.get("loops")}
        if not args.no_single:
            single_dir = out / f"single-seed{seed}"
            fleetslam("map", str(args.log), "-o", str(single_dir), "--seed", str(seed), *config)
            st, sp = read_tum(single_dir / "trajectory.tum")
            row["single_m"] = evaluate_relations(st, sp, built["key"][:, :5]).translation_mean_m
            row["single_cross_m"] = evaluate_relations(st, sp, built["cross"][:, :5]).translation_mean_m
        rows.append(row)
        loops = row["loops"] or {}
        print(f"seed {seed}: all {row['all_m']:.3f} m, cross-robot {row['cross_m']:.3f} m, covered {100 * row['covered']:.0f}%, "
              f"{row['joined']}/{args.pieces} joined" + (f", {row['false_joins']}/{len(foreign)} false joins" if foreign else "")
              + f", {wall:.1f} s (overlap search {row['overlap_secs']:.1f} s of {row['mapping_secs']:.1f} s mapping)"
              + (f"; single {row['single_m']:.3f} m (cross {row['single_cross_m']:.3f}), ratio {row['all_m'] / row['single_m']:.2f} / "
                 f"{row['cross_m'] / row['single_m']:.2f}" if "single_m" in row else "")
              + (f"; edges: loops {loops.get('loop_edges')}, across {loops.get('cross_robot_edges')}, "
                 f"encounters {loops.get('encounter_edges')} ({loops.get('rejected_encounters')} rejected)" if loops else ""),
              flush=True)
    (out / "results.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    for k in ("all_m", "cross_m"):
        v = [r[k] for r in rows]
        print(f"{k}: mean {np.mean(v):.3f}, range [{min(v):.3f}, {max(v):.3f}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
