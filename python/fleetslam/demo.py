"""`fleetslam demo`: the built-in 4-robot scenario, end to end.

It simulates the team (two pairs of robots starting far apart in a generated office
floor), runs the team filter in virtual mode, maps each robot alone for comparison,
scores everything against the simulator's ground truth, and writes a short report
with the figures into one folder.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import Optional

from fleetslam.config import load_config, team_defaults
from fleetslam.evaluation.team import evaluate_team
from fleetslam.simulate import simulate_team
from fleetslam.team import load_team, run_team

#: Simulated seconds of the built-in scenario (the pairs first meet after about 100 s).
DEMO_DURATION_S = 600.0
#: The simulator's seed of the built-in scenario (the world and the robots' runs).
DEMO_WORLD_SEED = 1


def _pct(v: Optional[float]) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100.0 * v:.1f}%"


def _m(v: Optional[float]) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f} m"


def run_demo(outdir: Path, *, config_path: Optional[Path] = None, particles: Optional[int] = None,
             seed: Optional[int] = None, progress: bool = True, duration_s: float = DEMO_DURATION_S,
             live=None) -> Path:
    """Runs the demo into `outdir`; returns the report's path. `live`: a LiveView
    that the team run streams to."""
    t0 = time.perf_counter()
    outdir.mkdir(parents=True, exist_ok=True)
    team_dir = outdir / "team"
    say = (lambda m: print(m, file=sys.stderr)) if progress else (lambda m: None)
    say(f"1/3 simulating 4 robots for {duration_s:.0f} s into {team_dir}/")
    simulate_team(team_dir, duration_s=duration_s, seed=DEMO_WORLD_SEED, progress=progress)
    t_sim = time.perf_counter()

    say("2/3 mapping the team (virtual mode), then each robot alone")
    team = load_team(team_dir)
    overrides = {"filter": {"particles": particles, "seed": seed}}
    config = load_config(config_path, overrides, team_defaults(len(team.logs)))
    single = load_config(config_path, overrides)  # each robot alone: one robot's defaults
    result = run_team(team, outdir, config, progress=progress, robot_maps=single, live=live)
    t_team = time.perf_counter()

    say("3/3 scoring against the ground truth")
    ev = evaluate_team(outdir, team_dir / "truth")
    t_eval = time.perf_counter()

    s = result.summary
    lines = [
        "# fleetslam demo",
        "",
        f"Four simulated robots ({duration_s:.0f} s each) start as two pairs far apart in an office floor they do not know,",
        "and explore it on their own. Mapping starts with robot0; every other robot joins when a robot already in the",
        "map sees it, and its data from before that moment is added by a virtual robot that drives back in time",
        f"(A. Howard 2006, virtual mode). Filter: {s['config']['filter']['particles']} particles, seed {s['config']['filter']['seed']}.",
        "",
        "## Robots",
        "",
        "| robot | joined | how | at | scans in map | coverage vs truth | ATE RMSE | ATE max | RPE (1 s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    first = min(r["first_stamp"] for r in s["robots"].values())
    for name, r in s["robots"].items():
        e = ev.robots.get(name)
        how = {"origin": "seeds the map", "known": "known pose", "overlap": "its scans fit the map"}.get(
            r["via"] or "", f"seen by {r['joined_by']} ({r['via']} instance)")
        at = f"{r['joined_at'] - first:.1f} s" if r["joined"] else "-"
        lines.append(
            f"| {name} | {'yes' if r['joined'] else 'no'} | {how if r['joined'] else '-'} | {at} | "
            f"{r['scans_in_map']}/{r['scans']} | {_pct(e.coverage) if e else 'n/a'} | "
            f"{_m(e.ate_rmse_m) if e else 'n/a'} | {_m(e.ate_max_m) if e else 'n/a'} | "
            f"{_m(e.rpe_translation_rmse_m) if e else 'n/a'} |"
        )
    m = ev.map
    lines += ["", "## Map against the true floor plan", ""]
    if m is not None:
        lines += [
            f"- occupied cells: precision {_pct(m.occupied_precision)}, recall {_pct(m.occupied_recall_observed)} of the walls "
            f"the robots saw ({_pct(m.occupied_recall_all)} of all walls), within one cell ({m.resolution_m:.2f} m)",
            f"- free space: {_pct(m.free_precision)} of the cells mapped free are free; {_pct(m.free_recall)} of the true free space is mapped free",
        ]
    else:
        lines.append(f"- not scored: {ev.map_note}")
    t = s["timings"]
    enc = s["encounters"]
    lines += [
        f"- team ATE RMSE {_m(ev.team_ate_rmse_m)} after one SE(2) alignment of the whole team",
        "",
        "## Figures",
        "",
        "- `map.png`: the combined map, every robot's path in its colour; dashed parts were driven by virtual",
        "  (acausal) robots back in time.",
        "- `map_vs_truth.png`: the map's walls (colour) over the true floor plan (grey).",
        "- `robot_maps.png`: each robot mapped alone: four partial maps in four unrelated frames.",
        "- `encounters.png`: the encounter diagram (the paper's Fig. 13): who saw whom and when; filled circles joined",
        "  a robot, shaded bars are data in the map (hatched: added back in time).",
        "",
        "![map](map.png)",
        "![map vs truth](map_vs_truth.png)",
        "![each robot alone](robot_maps.png)",
        "![encounters](encounters.png)",
        "",
        "## Run",
        "",
        f"- encounters: {enc['total']} ROBOTSEEN lines; {enc['joined']} joined a robot, {enc['ignored']} were between robots "
        f"already in the map, {enc['unused']} came from data that never entered it",
        f"- simulation {t_sim - t0:.1f} s; team filter {t['mapping_secs']:.1f} s for {t['data_secs']:.0f} s of data "
        f"({t['real_time_factor']:.1f}x real time), {t['updates']} updates, {t['update_ms_mean']:.2f} ms mean / "
        f"{t['update_ms_p99']:.2f} ms p99 per update; single-robot maps and figures {t['write_secs']:.1f} s; "
        f"evaluation {t_eval - t_team:.1f} s; {time.perf_counter() - t0:.0f} s in all",
        "- the team dataset is in `team/` (with its ground truth in `team/truth/`); map it again with",
        f"  `fleetslam team {team_dir} -o OUTDIR`, score it with `fleetslam eval team OUTDIR {team_dir / 'truth'}`",
        "",
    ]
    report = outdir / "report.md"
    report.write_text("\n".join(lines), encoding="utf-8")
    return report
