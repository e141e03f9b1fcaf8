"""The benchmark suite (issue 6): speed and memory of every case in one Markdown table.

    python3 bench/suite.py                               # every case, into bench-out/
    python3 bench/suite.py --quick                       # every case shrunk: a smoke test of a few minutes
    python3 bench/suite.py --cases intel-30 frontend --json a.json
    python3 bench/suite.py --quick --cases frontend team4-1h-100 --particles 5
    python3 bench/suite.py --cases paper-team4-1h-500 --repeat 5  # the median run, and the spread
    python3 bench/compare.py before.json after.json      # two runs side by side

Cases (the names are stable, scripts and JSON files refer to them):

| case | what |
|---|---|
| intel-30, intel-100, intel-500 | `fleetslam map intel.clf.gz --particles N` (the SLAM benchmark's relation error too) |
| team4-1h-100, team4-1h-500 | `fleetslam team` on a simulated 4-robot team of 3600 s (`fleetslam simulate --robots 4 --duration 3600 --seed 1`, or `--sim-seed S`; simulated once into OUTDIR/data/) |
| paper-team4-1h-500 | the paper's own workload: a 4-robot team of 3600 s whose robots go at most 0.20 m/s (the paper's top speed; `[robot] max_speed_mps = 0.2`, simulated once), mapped with `configs/paper.toml` (0.10 m cells, end points only, as the paper) and 500 particles; `--config` does not apply to it |
| frontend | the front end alone on Intel: `fleetslam lodo intel.clf.gz` (ms per scan) |
| fr-clinic-30 | `fleetslam map fr-clinic.clf.gz` at the defaults: the building-scale log (80 min, 400 × 250 m), with its relation error |

The Intel and fr-clinic cases need ../shared/datasets beside the checkout; without it
they are reported as skipped. `--quick` maps the first 300 s of the logs and a 120 s team
instead (same case names; the JSON says `"quick": true`).

Each case runs `python -m fleetslam ...` in a fresh subprocess (of the Python that
runs this script, so the fleetslam installed there is what is measured), with its
outputs in OUTDIR/<case>/ and its console output in OUTDIR/<case>/console.txt. The
table is built from the case's run.json and the process's own resource usage
(os.wait4): wall and CPU time (user + system, all threads) of the whole process,
including reading the log and writing the outputs; peak RSS of that process alone.
The real-time factor is run.json's: data duration over the mapping phase only (the
filter's loop, without reading and writing). The grid memory is the filter's at the
end of the run: live tiles (distinct tiles over all particles), their bytes plus the
particles' tile-slot tables, the share of live tiles that more than one particle
references, and "of full copies": live tiles / tile references, i.e. what the maps
take against every particle holding its own copy of every tile it sees (issue 6's
target at 500 particles: at most 0.2). For the team cases a second table gives the update time (mean, p99, max) in bins of
backlog length (run.json's timings.update_ms_by_backlog): bounded time means p99 does
not grow with the backlog. The relation error is
`fleetslam eval relations trajectory.tum intel.relations` (mean translational error;
with --quick only the relations inside the first 300 s are matched).

With --repeat N every case runs N times in a row (the outputs in OUTDIR/<case>/ are
then the last run's). The table shows the median run, the run whose real-time
factor is the median (the lower middle one for an even N; wall time where a case
has no real-time factor), and a second table the spread: the median run's wall
time, real-time factor, mean update time and time writing the outputs (`run.json`'s
`write_secs`: everything after the filter and loop closing), each with the lowest and
highest of the N runs.
The JSON holds the median run's metrics as the case's, and every run's under
`repeats`. On a shared or virtual machine one run's timing can be well off the
others' (this project's 2-core VM: 38-46 s for the same mapping); compare medians.

A case that runs longer than --timeout seconds gets SIGINT (fleetslam then writes
its outputs for the data read so far, marked interrupted) and, 60 s later, SIGKILL;
it is reported as `timeout`, with whatever its run.json holds. A case that fails is
reported as `failed` with the end of its console output; the suite goes on.

Results go to --json FILE (default OUTDIR/suite.json): per case its status, command,
the flat `metrics` compare.py reads (see METRICS) and the raw run.json blocks.
Timings are for comparing commits on the same machine; no test asserts them.
"""

from __future__ import annotations

import argparse
import datetime
import gzip
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

REPO = Path(__file__).resolve().parents[1]
DATASETS = REPO.parent / "shared" / "datasets"

#: Version of the JSON layout written by this script.
SCHEMA = 1

TEAM_ROBOTS = 4
TEAM_SEED = 1
TEAM_SECS = 3600.0
#: The top speed of the paper's robots (section IV-B), for the paper-team case.
PAPER_MAX_SPEED_MPS = 0.2
QUICK_TEAM_SECS = 120.0
QUICK_LOG_SECS = 300.0
#: Seconds between SIGINT and SIGKILL for a case past its timeout.
KILL_GRACE_SECS = 60.0


@dataclass(frozen=True)
class Case:
    name: str
    #: The fleetslam command: "map", "team" or "lodo".
    command: str
    #: "intel" or "fr-clinic" (the CARMEN logs), "team4-1h" (the simulated team) or
    #: "paper-team4-1h" (the same team at the paper's top speed).
    data: str
    particles: Optional[int]
    what: str
    #: A config of the case's own, which the suite's --config does not replace.
    config: Optional[Path] = None


CASES: List[Case] = [
    Case("intel-30", "map", "intel", 30, "Intel, single robot, 30 particles"),
    Case("intel-100", "map", "intel", 100, "Intel, single robot, 100 particles"),
    Case("intel-500", "map", "intel", 500, "Intel, single robot, 500 particles"),
    Case("team4-1h-100", "team", "team4-1h", 100, "simulated 4-robot team, 3600 s, 100 particles"),
    Case("team4-1h-500", "team", "team4-1h", 500, "simulated 4-robot team, 3600 s, 500 particles (the paper's workload)"),
    Case("paper-team4-1h-500", "team", "paper-team4-1h", 500,
         "the paper's workload: 4 robots at up to 0.20 m/s, 3600 s, 0.10 m end-point maps, 500 particles",
         REPO / "configs" / "paper.toml"),
    Case("frontend", "lodo", "intel", None, "the front end alone (lodometry) on Intel"),
    Case("fr-clinic-30", "map", "fr-clinic", 30, "fr-clinic (Freiburg hospital, 80 min, 400 x 250 m), single robot, 30 particles"),
]
#: The cases that map a real log, with its relations.
LOG_DATA = ("intel", "fr-clinic")
CASE_NAMES = [c.name for c in CASES]

#: The flat metrics of a case: (key, label, unit, which way is better). compare.py
#: shows them in this order; a metric a case lacks is None.
METRICS: List[Tuple[str, str, str, str]] = [
    ("wall_secs", "wall time", "s", "lower"),
    ("cpu_secs", "CPU time", "s", "lower"),
    ("mapping_secs", "mapping phase", "s", "lower"),
    ("write_secs", "writing the outputs", "s", "lower"),
    ("data_secs", "data duration", "s", "same"),
    ("real_time_factor", "real-time factor", "x", "higher"),
    ("scans_read", "scans read", "", "same"),
    ("scans_used", "scans used (filter updates)", "", "same"),
    ("update_ms_mean", "update mean", "ms", "lower"),
    ("update_ms_p99", "update p99", "ms", "lower"),
    ("update_ms_max", "update max", "ms", "lower"),
    ("backlog_max", "largest backlog", "scans", "same"),
    ("peak_rss_bytes", "peak RSS", "B", "lower"),
    ("grid_live_tiles", "live tiles", "", "lower"),
    ("grid_tile_refs", "tile references", "", "same"),
    ("grid_bytes", "grid memory", "B", "lower"),
    ("grid_shared_share", "share of live tiles shared", "", "higher"),
    ("grid_full_copy_fraction", "of full copies", "", "lower"),
    ("relation_error_m", "relation error (translation)", "m", "lower"),
    ("relation_error_deg", "relation error (rotation)", "deg", "lower"),
    ("relations_matched", "relations matched", "", "same"),
    ("frontend_ms_per_scan_mean", "front end per scan, mean", "ms", "lower"),
    ("frontend_ms_per_scan_max", "front end per scan, max", "ms", "lower"),
    ("frontend_match_secs", "front end matching", "s", "lower"),
]
METRIC_KEYS = [m[0] for m in METRICS]
#: The metrics whose spread over repeated runs the second table gives.
SPREAD_KEYS = [("wall_secs", "wall (s)", 1), ("real_time_factor", "real time ×", 1), ("update_ms_mean", "update ms mean", 2),
               ("write_secs", "writing (s)", 2)]


# --- data ------------------------------------------------------------------------

def truncate_log(src: Path, dst: Path, secs: float) -> Path:
    """The lines of a CARMEN log up to `secs` after its first stamp (the third field
    from the end of a message line; Intel's stamps go back a little, so the cut is at
    the first line past the limit). Written once; returns dst."""
    if dst.exists():
        return dst
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(dst.name + ".part")
    opener = gzip.open if src.name.endswith(".gz") else open
    first = None
    with opener(src, "rt", encoding="utf-8") as fin, open(tmp, "w", encoding="utf-8") as fout:
        for line in fin:
            fields = line.split()
            if fields and not fields[0].startswith("#") and len(fields) >= 4:
                try:
                    stamp = float(fields[-3])
                except ValueError:
                    stamp = None
                if stamp is not None:
                    first = stamp if first is None else first
                    if stamp - first > secs:
                        break
            fout.write(line)
    tmp.replace(dst)
    return dst


def simulate_team(folder: Path, secs: float, max_speed_mps: Optional[float] = None, sim_seed: int = TEAM_SEED) -> Path:
    """The simulated team (`fleetslam simulate --seed sim_seed`), once: an existing folder is reused.
    `max_speed_mps` sets the robots' top speed (`[robot] max_speed_mps`)."""
    if (folder / "team.toml").exists():
        return folder
    tmp = folder.with_name(folder.name + ".part")
    shutil.rmtree(tmp, ignore_errors=True)
    cmd = [sys.executable, "-m", "fleetslam", "simulate", "-o", str(tmp), "--robots", str(TEAM_ROBOTS),
           "--duration", f"{secs:g}", "--seed", str(sim_seed), "-q"]
    if max_speed_mps is not None:
        folder.parent.mkdir(parents=True, exist_ok=True)
        sim_config = folder.with_name(folder.name + ".sim.toml")
        sim_config.write_text(f"[robot]\nmax_speed_mps = {max_speed_mps}\n", encoding="utf-8")
        cmd += ["--config", str(sim_config)]
    subprocess.run(cmd, check=True)
    shutil.rmtree(folder, ignore_errors=True)
    tmp.replace(folder)
    return folder


def case_input(case: Case, data_dir: Path, quick: bool, sim_seed: int = TEAM_SEED) -> Tuple[Optional[Path], Optional[str]]:
    """The input a case maps, or (None, why it is skipped); a team case's team is simulated with `sim_seed`."""
    if case.data in LOG_DATA:
        log = DATASETS / f"{case.data}.clf.gz"
        if not log.exists():
            return None, f"skipped: {log} is absent (the {case.data} cases need ../shared/datasets beside the checkout)"
        return (truncate_log(log, data_dir / f"{case.data}-first{QUICK_LOG_SECS:g}s.clf", QUICK_LOG_SECS) if quick else log), None
    secs = QUICK_TEAM_SECS if quick else TEAM_SECS
    if case.data == "paper-team4-1h":
        folder = data_dir / f"team{TEAM_ROBOTS}-{secs:g}s-seed{sim_seed}-{PAPER_MAX_SPEED_MPS:g}mps"
        return simulate_team(folder, secs, PAPER_MAX_SPEED_MPS, sim_seed), None
    return simulate_team(data_dir / f"team{TEAM_ROBOTS}-{secs:g}s-seed{sim_seed}", secs, sim_seed=sim_seed), None


# --- running ---------------------------------------------------------------------

@dataclass
class Measured:
    returncode: int
    wall_secs: float
    cpu_secs: float
    peak_rss_bytes: int
    timed_out: bool


def run_measured(cmd: List[str], console: Path, timeout_secs: float) -> Measured:
    """Runs cmd in its own process group, its output to `console`; its own resource
    usage (os.wait4: this child only, not the suite's other cases). Past the timeout:
    SIGINT, then SIGKILL after KILL_GRACE_SECS."""
    timed_out = threading.Event()
    with open(console, "wb") as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)

        def signal_group(sig: int) -> None:
            try:
                os.killpg(proc.pid, sig)
            except ProcessLookupError:
                pass

        def on_timeout() -> None:
            timed_out.set()
            signal_group(signal.SIGINT)

        timers = [threading.Timer(timeout_secs, on_timeout), threading.Timer(timeout_secs + KILL_GRACE_SECS, signal_group, (signal.SIGKILL,))]
        for t in timers:
            t.daemon = True
            t.start()
        try:
            _, status, usage = os.wait4(proc.pid, 0)
        except BaseException:
            signal_group(signal.SIGKILL)
            proc.wait()
            raise
        finally:
            for t in timers:
                t.cancel()
        wall = time.perf_counter() - t0
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code  # reaped by wait4; keep Popen from waiting again
    rss = usage.ru_maxrss if platform.system() == "Darwin" else usage.ru_maxrss * 1024
    return Measured(code, wall, usage.ru_utime + usage.ru_stime, rss, timed_out.is_set())


def relation_error(trajectory: Path, relations: Path) -> Optional[Dict[str, Any]]:
    """`fleetslam eval relations TRAJ RELATIONS --json`, or None if it fails."""
    cmd = [sys.executable, "-m", "fleetslam", "eval", "relations", str(trajectory), str(relations), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        return None
    result = json.loads(done.stdout)
    result.pop("unmatched_stamps", None)
    return result


def tail(path: Path, lines: int = 8) -> str:
    try:
        return "\n".join(path.read_text(encoding="utf-8", errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


def run_case(case: Case, outdir: Path, data_dir: Path, quick: bool, timeout_secs: float,
             particles: Optional[int], seed: Optional[int], config: Optional[Path] = None,
             sim_seed: int = TEAM_SEED) -> Dict[str, Any]:
    n = particles if particles is not None else case.particles
    result: Dict[str, Any] = {"name": case.name, "what": case.what, "command": case.command, "quick": quick,
                              "particles": n if case.command != "lodo" else 1, "status": "ok", "reason": None,
                              "metrics": {k: None for k in METRIC_KEYS}}
    data, why = case_input(case, data_dir, quick, sim_seed)
    if data is None:
        result.update(status="skipped", reason=why)
        return result
    run_dir = outdir / case.name
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    cmd = [sys.executable, "-m", "fleetslam", case.command, str(data), "-o", str(run_dir), "-q"]
    if case.command != "lodo":
        cmd += ["--particles", str(n)]
        if seed is not None:
            cmd += ["--seed", str(seed)]
        config = case.config or config
        if config is not None:
            cmd += ["--config", os.fspath(config)]
    result.update(input=os.fspath(data), outdir=os.fspath(run_dir), argv=cmd[1:])
    m = run_measured(cmd, run_dir / "console.txt", timeout_secs)
    run_json = run_dir / "run.json"
    run = json.loads(run_json.read_text(encoding="utf-8")) if run_json.exists() else None
    if m.timed_out:
        result.update(status="timeout", reason=f"timed out after {timeout_secs:g} s"
                      + ("" if run else " (no run.json)"))
    elif m.returncode != 0 or run is None:
        result.update(status="failed", reason=f"exit status {m.returncode}: {tail(run_dir / 'console.txt')}")
    metrics = result["metrics"]
    metrics.update(wall_secs=m.wall_secs, cpu_secs=m.cpu_secs, peak_rss_bytes=m.peak_rss_bytes)
    if run is None:
        return result
    metrics.update(metrics_of_run(run))
    metrics["peak_rss_bytes"] = m.peak_rss_bytes
    result["run"] = {k: run.get(k) for k in ("fleetslam_version", "interrupted", "counts", "timings", "grid", "lodometry",
                                             "filter", "peak_rss_bytes", "encounters")}
    if case.data in LOG_DATA and (run_dir / "trajectory.tum").exists():
        rel = relation_error(run_dir / "trajectory.tum", DATASETS / f"{case.data}.relations")
        result["relations"] = rel
        if rel is not None:
            metrics.update(relation_error_m=rel["translation_mean_m"], relation_error_deg=rel["rotation_mean_deg"],
                           relations_matched=rel["matched"])
    return result


def median_run(runs: List[Dict[str, Any]]) -> Dict[str, Any]:
    """Of repeated results of one case, the one whose real-time factor (else wall
    time) is the median; the lower middle one for an even count. Runs that did not
    end ok are never the median while one did."""
    ok = [r for r in runs if r["status"] == "ok"] or runs
    def key(r: Dict[str, Any]) -> float:
        m = r["metrics"]
        if m.get("real_time_factor") is not None:
            return m["real_time_factor"]
        return -(m.get("wall_secs") or 0.0)
    ranked = sorted(ok, key=key)
    return ranked[(len(ranked) - 1) // 2]


def run_repeated(case: Case, repeat: int, **kwargs: Any) -> Dict[str, Any]:
    """`run_case` `repeat` times (stopping at a run that is not ok): the median run's
    result, with every run's metrics under "repeats" when there is more than one."""
    runs = []
    for k in range(repeat):
        r = run_case(case, **kwargs)
        runs.append(r)
        if r["status"] != "ok":
            break
        if repeat > 1:
            print(f"{case.name}: run {k + 1} of {repeat}: {r['metrics']['wall_secs']:.1f} s", file=sys.stderr, flush=True)
    if len(runs) == 1 and repeat == 1:
        return runs[0]
    bad = next((r for r in runs if r["status"] != "ok"), None)
    result = dict(bad if bad is not None else median_run(runs))
    result["repeats"] = [r["metrics"] for r in runs]
    return result


def metrics_of_run(run: Dict[str, Any]) -> Dict[str, Any]:
    """The flat metrics in a run.json of `fleetslam map`, `lodo` or `team` (also one
    written before the team's run.json had a counts block)."""
    t = run.get("timings", {})
    counts = run.get("counts")
    if counts is None and "robots" in run:  # team run.json without counts
        counts = {"scans_read": sum(r["scans"] for r in run["robots"].values()),
                  "scans_used": run.get("filter", {}).get("updates")}
    counts = counts or {}
    out: Dict[str, Any] = {
        "mapping_secs": t.get("mapping_secs"),
        "write_secs": t.get("write_secs"),
        "data_secs": t.get("data_secs"),
        "real_time_factor": t.get("real_time_factor"),
        "scans_read": counts.get("scans_read"),
        "scans_used": counts.get("scans_used"),
        "update_ms_mean": t.get("update_ms_mean"),
        "update_ms_p99": t.get("update_ms_p99"),
        "update_ms_max": t.get("update_ms_max"),
        "backlog_max": t.get("backlog_max"),
    }
    grid = run.get("grid")
    if grid:
        refs, unique = grid["tile_refs"], grid["unique_tiles"]
        out.update(grid_live_tiles=unique, grid_tile_refs=refs, grid_bytes=grid["tile_bytes"] + grid["slot_bytes"],
                   grid_shared_share=grid["shared_tiles"] / unique if unique else None,
                   grid_full_copy_fraction=unique / refs if refs else None)
    front = run.get("lodometry")
    if front:
        out.update(frontend_ms_per_scan_mean=front.get("ms_per_scan_mean"),
                   frontend_ms_per_scan_max=front.get("ms_per_scan_max"),
                   frontend_match_secs=front.get("match_secs"))
    return out


# --- the table -------------------------------------------------------------------

def fmt(v: Optional[float], digits: int = 1) -> str:
    if v is None:
        return "-"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def mib(v: Optional[float]) -> str:
    return "-" if v is None else f"{v / 2**20:.0f}" if v >= 10 * 2**20 else f"{v / 2**20:.1f}"


TABLE_HEADER = ("| case | status | particles | wall (s) | CPU (s) | writing (s) | data (s) | real time × | scans read / used "
                "| update ms mean / p99 | peak RSS (MiB) | live tiles | grid (MiB) | tiles shared | of full copies "
                "| relation error (m) | front end ms/scan mean / max |")


def table_row(r: Dict[str, Any]) -> str:
    m = r["metrics"]
    status = r["status"]
    if status == "skipped":
        return f"| {r['name']} | skipped | " + " | ".join(["-"] * 15) + " |"
    pct = (lambda v: "-" if v is None else f"{100 * v:.0f}%")
    return (
        f"| {r['name']} | {status} | {r['particles']} | {fmt(m['wall_secs'])} | {fmt(m['cpu_secs'])} "
        f"| {fmt(m['write_secs'], 2)} | {fmt(m['data_secs'], 0)} | {fmt(m['real_time_factor'])} | {fmt(m['scans_read'])} / {fmt(m['scans_used'])} "
        f"| {fmt(m['update_ms_mean'], 2)} / {fmt(m['update_ms_p99'], 2)} | {mib(m['peak_rss_bytes'])} "
        f"| {fmt(m['grid_live_tiles'])} | {mib(m['grid_bytes'])} | {pct(m['grid_shared_share'])} "
        f"| {fmt(m['grid_full_copy_fraction'], 3)} | {fmt(m['relation_error_m'], 3)} "
        f"| {fmt(m['frontend_ms_per_scan_mean'], 2)} / {fmt(m['frontend_ms_per_scan_max'], 1)} |"
    )


def print_table(results: List[Dict[str, Any]], file=sys.stdout) -> None:
    print(TABLE_HEADER, file=file)
    print("|" + "---|" * TABLE_HEADER.count(" | ") + "---|", file=file)
    for r in results:
        print(table_row(r), file=file)
    backlog = [(r["name"], b) for r in results for b in (r.get("run") or {}).get("timings", {}).get("update_ms_by_backlog") or []]
    if backlog:
        print("\nTeam update time against the backlog (queued scans of joined robots when the update ran):\n", file=file)
        print("| case | backlog (scans) | updates | mean ms | p99 ms | max ms |", file=file)
        print("|---|---|---|---|---|---|", file=file)
        for name, b in backlog:
            print(f"| {name} | {b['backlog_from']}-{b['backlog_to']} | {b['updates']} | {b['mean_ms']:.2f} "
                  f"| {b['p99_ms']:.2f} | {b['max_ms']:.2f} |", file=file)
    repeated = [r for r in results if len(r.get("repeats") or []) > 1]
    if repeated:
        print("\nSpread over the repeated runs: the median run's value [lowest, highest of all runs]:\n", file=file)
        print("| case | runs | " + " | ".join(label for _, label, _ in SPREAD_KEYS) + " |", file=file)
        print("|---|---|" + "---|" * len(SPREAD_KEYS), file=file)
        for r in repeated:
            cells = []
            for key, _, digits in SPREAD_KEYS:
                values = [v for v in (m.get(key) for m in r["repeats"]) if v is not None]
                cells.append("-" if not values else f"{fmt(r['metrics'].get(key), digits)} "
                             f"[{fmt(min(values), digits)}, {fmt(max(values), digits)}]")
            print(f"| {r['name']} | {len(r['repeats'])} | " + " | ".join(cells) + " |", file=file)
    for r in results:
        if r["status"] != "ok":
            print(f"\n{r['name']}: {r['reason']}", file=file)


def git_commit() -> Optional[Dict[str, Any]]:
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, check=True).stdout.strip())
        return {"commit": head, "dirty": dirty}
    except (OSError, subprocess.CalledProcessError):
        return None


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo, else what `platform` says): VMs of
    one platform string run on CPUs of different speeds, and compare.py warns on it."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def installed_fleetslam() -> Dict[str, Any]:
    code = "import fleetslam, json; print(json.dumps({'version': fleetslam.__version__, 'path': fleetslam.__file__}))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return json.loads(done.stdout) if done.returncode == 0 else {"error": done.stderr.strip()[-500:]}


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", metavar="NAME", choices=CASE_NAMES, default=CASE_NAMES,
                   help=f"cases to run, in this order (default: all: {' '.join(CASE_NAMES)})")
    p.add_argument("--quick", action="store_true",
                   help=f"shrink every case: the first {QUICK_LOG_SECS:g} s of Intel, a {QUICK_TEAM_SECS:g} s team")
    p.add_argument("--particles", type=int, metavar="N", help="override every case's particle count (smoke tests)")
    p.add_argument("--seed", type=int, help="the filter's seed (default: the config's)")
    p.add_argument("--sim-seed", type=int, default=TEAM_SEED, metavar="SEED",
                   help=f"the seed the team cases' team is simulated with (fleetslam simulate --seed; default {TEAM_SEED})")
    p.add_argument("--config", type=Path, metavar="FILE",
                   help="a config file for every map and team case (as fleetslam's --config), e.g. configs/end-points.toml")
    p.add_argument("--timeout", type=float, default=7200.0, metavar="SECS", help="per case (default 7200)")
    p.add_argument("-o", "--output", type=Path, default=Path("bench-out"), metavar="OUTDIR",
                   help="run outputs go to OUTDIR/<case>/, the simulated team to OUTDIR/data/ (default bench-out)")
    p.add_argument("--json", type=Path, metavar="FILE", help="results as JSON (default OUTDIR/suite.json)")
    p.add_argument("--label", help="a name for this run in the JSON (compare.py shows it; default: the git commit)")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="run every case N times; report the median run and the spread (default 1)")
    args = p.parse_args(argv)
    if args.particles is not None and args.particles < 1:
        p.error("--particles must be at least 1")
    if args.repeat < 1:
        p.error("--repeat must be at least 1")
    by_name = {c.name: c for c in CASES}
    cases = [by_name[n] for n in dict.fromkeys(args.cases)]
    outdir: Path = args.output
    outdir.mkdir(parents=True, exist_ok=True)
    git = git_commit()
    started = datetime.datetime.now(datetime.timezone.utc)
    results = []
    for case in cases:
        print(f"{case.name}: {case.what}{' (quick)' if args.quick else ''} ...", file=sys.stderr, flush=True)
        r = run_repeated(case, args.repeat, outdir=outdir, data_dir=outdir / "data", quick=args.quick,
                         timeout_secs=args.timeout, particles=args.particles, seed=args.seed,
                         config=args.config.resolve() if args.config else None, sim_seed=args.sim_seed)
        print(f"{case.name}: {r['status']}" + (f", {r['metrics']['wall_secs']:.1f} s" if r["metrics"]["wall_secs"] else "")
              + (f" ({r['reason']})" if r["reason"] and r["status"] == "skipped" else ""), file=sys.stderr, flush=True)
        results.append(r)
    print_table(results)
    label = args.label or (git["commit"][:10] + ("+dirty" if git["dirty"] else "") if git else "unknown")
    doc = {
        "schema": SCHEMA,
        "label": label,
        "started": started.isoformat(timespec="seconds"),
        "quick": args.quick,
        "particles_override": args.particles,
        "seed": args.seed,
        "sim_seed": args.sim_seed,
        "config": os.fspath(args.config) if args.config else None,
        "timeout_secs": args.timeout,
        "repeat": args.repeat,
        "git": git,
        "fleetslam": installed_fleetslam(),
        "machine": {
            "platform": platform.platform(),
            "cpu": cpu_model(),
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
        },
        "metrics": [{"key": k, "label": lab, "unit": u, "better": b} for k, lab, u, b in METRICS],
        "cases": results,
    }
    json_path = args.json or outdir / "suite.json"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"\nresults in {json_path}", file=sys.stderr)
    return 0 if all(r["status"] in ("ok", "skipped") for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
