"""Maps the benchmark logs and prints a Markdown table of accuracy and speed.

    python3 bench/real_logs.py [--logs intel aces ...] [--particles N] [--seeds 1 2 3] [--config FILE] [-o OUTDIR] [--json FILE]

Each log is mapped with `fleetslam map` (the default config unless --config); the
table gives the relation errors beside raw odometry's, wall and CPU time, the
real-time factor, the front end's time per scan, the filter's time per update and
loop closing's edges and time.
Needs ../shared/datasets.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

from fleetslam import _native
from fleetslam.cli import main as fleetslam_main
from fleetslam.evaluation import evaluate_relations, evaluate_relations_files, load_relations

DATASETS = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
LOGS = ["intel", "aces", "fr079", "mit-csail", "fr-clinic"]


def run(name: str, outdir: Path, extra: list) -> dict:
    log_path = DATASETS / f"{name}.clf.gz"
    relations = DATASETS / f"{name}.relations"
    out = outdir
    code = fleetslam_main(["map", str(log_path), "-o", str(out), "-q", *extra])
    if code != 0:
        raise SystemExit(f"fleetslam map {log_path} failed with exit code {code}")
    slam = evaluate_relations_files(out / "trajectory.tum", relations)
    log = _native.read_carmen(log_path)
    odom = evaluate_relations(log.scan_stamps(1), log.scan_odometry(1), load_relations(relations))
    run_json = json.loads((out / "run.json").read_text())
    return {"log": name, "slam": slam.to_dict(), "odometry": odom.to_dict(), "run": run_json}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--logs", nargs="+", default=LOGS, choices=LOGS)
    p.add_argument("--particles", type=int)
    p.add_argument("--seeds", type=int, nargs="+", default=[None], metavar="SEED", help="one run per seed (results vary between seeds: compare over several)")
    p.add_argument("--config", type=Path)
    p.add_argument("-o", "--output", type=Path, default=Path("bench-out"))
    p.add_argument("--json", type=Path, help="also write the results as JSON")
    args = p.parse_args()
    if not DATASETS.is_dir():
        print(f"the datasets folder {DATASETS} is absent", file=sys.stderr)
        return 2
    extra = []
    if args.particles:
        extra += ["--particles", str(args.particles)]
    if args.config:
        extra += ["--config", str(args.config)]
    rows = []
    print("| log | seed | particles | translational error (m) | rotational error (°) | raw odometry (m) | relations | scans used | wall (s) | CPU (s) | real time × | front end ms/scan mean / max | filter update ms mean / p99 | loop edges (wide) / matches + wide, s | peak RSS (MiB) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, seed in itertools.product(args.logs, args.seeds):
        seed_args = ["--seed", str(seed)] if seed is not None else []
        r = run(name, args.output / (name if seed is None else f"{name}-seed{seed}"), extra + seed_args)
        rows.append(r)
        s, o, t, c = r["slam"], r["odometry"], r["run"]["timings"], r["run"]["counts"]
        fe = r["run"].get("lodometry")
        front = f"{fe['ms_per_scan_mean']:.2f} / {fe['ms_per_scan_max']:.1f}" if fe else "-"
        lc = r["run"].get("loops")
        loops = f"{lc['loop_edges']} ({lc['wide_edges']} wide) / {lc['matches_tried']} + {lc['wide_matches_tried']}, {lc['secs']:.2f}" if lc else "-"
        print(
            f"| {name} | {r['run']['config']['filter']['seed']} | {r['run']['config']['filter']['particles']} "
            f"| {s['translation_mean_m']:.3f} ± {s['translation_std_m']:.3f} | {s['rotation_mean_deg']:.2f} ± {s['rotation_std_deg']:.2f} "
            f"| {o['translation_mean_m']:.2f} | {s['matched']}/{s['total']} | {c['scans_used']}/{c['scans_read']} "
            f"| {t['total_secs']:.1f} | {t['cpu_secs']:.1f} | {t['real_time_factor']:.1f} | {front} "
            f"| {t['update_ms_mean']:.2f} / {t['update_ms_p99']:.2f} | {loops} | {r['run']['peak_rss_bytes'] / 2**20:.0f} |",
            flush=True,
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
