"""Load and latency of `fleetslam node`: N robots (default 8) whose scans come at 10 Hz,
one node process each on loopback (explicit TCP endpoints, no multicast), replayed
at real time for a bounded duration; every node logs every robot and runs the team
filter. Prints messages per second, the end-to-end latency from publishing a record
to having it fsynced in a teammate's log (p50, p99; over all nodes and per node),
each node's CPU, and its on-line loop closings (how many were kept, the longest the
cycle spent taking one, the filter's p99 update time). Stops by itself: the nodes get SIGTERM once all have mapped
everything, or after --timeout.

    python3 bench/node_load.py --robots 8 --duration 20
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fleetslam.net import free_loopback_ports


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--duration", type=float, default=20.0, help="simulated (and replayed) seconds (default 20)")
    ap.add_argument("--scan-hz", type=float, default=10.0, help="laser rate (default 10)")
    ap.add_argument("--particles", type=int, default=10)
    ap.add_argument("--loops-period", type=float, default=5.0, help="the nodes' --loops-period (default 5; 0: loops closed "
                    "only at the end)")
    ap.add_argument("--timeout", type=float, default=120.0, help="stop the nodes after this many seconds anyway")
    ap.add_argument("-o", "--output", type=Path, help="keep the nodes' folders here (default: a temporary folder)")
    args = ap.parse_args()

    root = args.output or Path(tempfile.mkdtemp(prefix="node_load_"))
    root.mkdir(parents=True, exist_ok=True)
    (root / "sim.toml").write_text(f"[sim]\nrobots = {args.robots}\nduration_s = {args.duration}\n"
                                   f"[laser]\nrate_hz = {args.scan_hz}\n")
    team = root / "team"
    subprocess.run([sys.executable, "-m", "fleetslam", "simulate", "-o", str(team), "--config", str(root / "sim.toml"), "-q"],
                   check=True)
    names = sorted(p.name[:-4] for p in team.glob("*.clf"))
    ports = free_loopback_ports(len(names))
    procs = []
    t0 = time.monotonic()
    for i, name in enumerate(names):
        # A chain of peers, each connected to the two before it (Zenoh peers route on).
        peers = [f"tcp/127.0.0.1:{p}" for p in ports[max(0, i - 2):i]]
        cmd = [sys.executable, "-m", "fleetslam", "node", "--robot", name, "--team", "load", "--data", str(root / name),
               "--source", str(team / f"{name}.clf"), "--rate", "1", "--listen", f"tcp/127.0.0.1:{ports[i]}",
               "--particles", str(args.particles), "--loops-period", str(args.loops_period), "-q"] + (["--connect", *peers] if peers else [])
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    statuses = []
    while time.monotonic() - t0 < args.timeout:
        time.sleep(0.5)
        statuses = []
        for name in names:
            try:
                statuses.append(json.loads((root / name / "node" / "status.json").read_text()))
            except (OSError, ValueError):
                statuses.append(None)
        if all(s and s["mapper"]["done"] for s in statuses):
            break
    wall = time.monotonic() - t0
    for p in procs:
        p.send_signal(signal.SIGTERM)
    for p in procs:
        p.wait(timeout=30)
    runs = [json.loads((root / n / "node" / "run.json").read_text()) for n in names]
    lat = np.concatenate([np.load(root / n / "node" / "latencies_s.npy") for n in names]) * 1e3
    published = sum(r["counts"]["published_messages"] for r in runs)
    records = sum(r["counts"]["published"] for r in runs)
    received = sum(r["counts"]["received_messages"] for r in runs)
    complete = all(all(v["complete"] for v in r["robots"].values()) for r in runs)

    print(f"{len(names)} nodes, {args.scan_hz:g} Hz scans, {args.duration:g} s replayed at real time, "
          f"{args.particles} particles; all logs complete: {complete}; wall {wall:.1f} s")
    print(f"published {published} messages ({records} records): {published / args.duration:.0f} msg/s, "
          f"{records / args.duration:.0f} records/s; delivered to teammates {received / args.duration:.0f} msg/s")
    print(f"latency publish -> fsynced in a teammate's log: p50 {np.percentile(lat, 50):.1f} ms, "
          f"p99 {np.percentile(lat, 99):.1f} ms, max {lat.max():.1f} ms ({len(lat)} records)")
    print("| node | records in its logs | CPU s | CPU % of wall | latency p50 ms | p99 ms | mapped at s "
          "| loop closings on-line | taking one, max ms | update p99 ms |")
    print("|---|---|---|---|---|---|---|---|---|---|")

    def ms(v):
        return "-" if v is None else f"{v:.1f}"

    for n, r in zip(names, runs):
        held = sum(v["records"] for v in r["robots"].values())
        done = r["mapping_done_secs"]
        m = r["mapper"]
        print(f"| {n} | {held} | {r['cpu_secs']:.1f} | {100 * r['cpu_secs'] / r['wall_secs']:.0f} | "
              f"{r['latency_ms']['p50']:.1f} | {r['latency_ms']['p99']:.1f} | {ms(done)} | "
              f"{r['counts']['loop_closings']} | {ms(m['loop_job_ms_max'])} | {ms(m['update_ms_p99'])} |")
    print(f"folders in {root}")
    return 0 if complete else 1


if __name__ == "__main__":
    sys.exit(main())
