"""What `fleetslam map`, `fleetslam team` and `fleetslam node` write alike, written
once: the config used, the map, the trajectories, the encounters, run.json, and the
measures run.json shares (timings, peak RSS)."""

from __future__ import annotations

import csv
import json
import math
import platform
import resource
import time
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from fleetslam.io import GridBands, write_map, write_tum

#: encounters.csv's columns.
ENCOUNTER_FIELDS = ["stamp", "observer", "observed", "x", "y", "theta", "instance", "outcome", "via", "score"]


def log_odds_to_probability(log_odds: np.ndarray, in_place: bool = False) -> np.ndarray:
    """Occupancy probabilities (float32, as the grid's log-odds are); cells never
    observed (log-odds exactly 0) are NaN. `in_place`: written over `log_odds` (a
    float32 array), which a building's map needs (hundreds of MB a copy)."""
    unknown = log_odds == 0.0
    prob = log_odds if in_place and log_odds.dtype == np.float32 else np.empty(log_odds.shape, dtype=np.float32)
    np.negative(log_odds, out=prob)
    with np.errstate(over="ignore"):  # exp of a large log-odds: inf, probability 0
        np.exp(prob, out=prob)
    prob += 1.0
    np.reciprocal(prob, out=prob)
    prob[unknown] = np.nan
    return prob


def write_config(outdir: Path, config_toml: str) -> None:
    """OUTDIR/config.toml: the complete config a run uses (written before it starts)."""
    (outdir / "config.toml").write_text(config_toml, encoding="utf-8")


def write_mapper_map(outdir: Path, mapper) -> Tuple[GridBands, float, Tuple[float, float]]:
    """OUTDIR/map.pgm and map.yaml of a mapper's map (`Mapper` or `TeamMapper`);
    returns (probabilities as `GridBands`, resolution, origin) for the pictures and
    bags. The map is read from the mapper's tiles a band of rows at a time: a
    building's floor as one float array would be hundreds of MB."""
    grid = mapper.map_grid()
    height, width = grid.shape
    bands = GridBands(grid.shape, lambda start, stop: log_odds_to_probability(grid.log_odds_rows(start, stop), in_place=True),
                      (0, width, 0, height) if height and width else None)  # cropped to its known cells
    write_map(outdir / "map", bands, grid.resolution_m, grid.origin_xy)
    return bands, grid.resolution_m, grid.origin_xy


def write_team_trajectories(outdir: Path, mapper, reports: Sequence[Dict[str, Any]]) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
    """OUTDIR/trajectories/<robot>.tum for every joined robot (any other .tum there is
    removed); returns name -> (stamps, poses) of the joined robots."""
    traj_dir = outdir / "trajectories"
    traj_dir.mkdir(parents=True, exist_ok=True)
    for old in traj_dir.glob("*.tum"):
        old.unlink()
    out = {}
    for r, report in enumerate(reports):
        if not report["joined"]:
            continue
        stamps, poses = mapper.trajectory(r)
        if len(stamps):
            write_tum(traj_dir / f"{report['name']}.tum", stamps, poses)
        out[report["name"]] = (stamps, poses)
    return out


def write_encounters(path: Path, encounters: List[Dict[str, Any]]) -> None:
    """encounters.csv: every detection, what became of it, and which instance met it;
    and every join by map overlap (`via` overlap: the observer is the robot whose scan
    lay nearest the match, x, y, theta the joined robot in that scan's frame, and
    `score` the match's)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(ENCOUNTER_FIELDS)
        for e in encounters:
            score = e.get("score")
            w.writerow([f"{e['stamp']:.6f}", e["observer"], e["observed"], f"{e['x']:.4f}", f"{e['y']:.4f}",
                        f"{e['theta']:.4f}", e["instance"], e["outcome"], e.get("via", "encounter"),
                        "" if score is None else f"{score:.4f}"])


def overlap_rows(reports: List[dict]) -> List[dict]:
    """encounters.csv's rows of the joins by map overlap, as encounters from the robot
    whose scan lay nearest the match."""
    rows = []
    for r in reports:
        m = r["overlap_match"]
        if r["via"] != "overlap" or m is None:
            continue
        x, y, theta = m["in_near"] or (math.nan, math.nan, math.nan)
        rows.append({"stamp": r["joined_at"], "observer": m["near"] or "", "observed": r["name"], "x": x, "y": y,
                     "theta": theta, "instance": "", "outcome": "joined", "via": "overlap", "score": m["score"]})
    return rows


def write_run_json(path: Path, summary: Dict[str, Any]) -> None:
    path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")


def run_timings(t_start: float, t_read: float, t_mapped: float, t_written: float, cpu_start: float,
                data_secs: float, update_secs: np.ndarray) -> Dict[str, Any]:
    """run.json's timings of a run: its phases (perf_counter marks), CPU time, the data's
    duration and real-time factor, and the filter's time per update (ms)."""
    mapping_secs = t_mapped - t_read
    n = len(update_secs)
    return {
        "read_secs": t_read - t_start,
        "mapping_secs": mapping_secs,
        "write_secs": t_written - t_mapped,
        "total_secs": t_written - t_start,
        "cpu_secs": time.process_time() - cpu_start,
        "data_secs": data_secs,
        "real_time_factor": data_secs / mapping_secs if mapping_secs > 0 else None,
        "updates": n,
        "update_ms_mean": float(update_secs.mean() * 1e3) if n else None,
        "update_ms_p99": float(np.percentile(update_secs, 99) * 1e3) if n else None,
        "update_ms_max": float(update_secs.max() * 1e3) if n else None,
    }


def peak_rss_bytes() -> int:
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss if platform.system() == "Darwin" else rss * 1024
