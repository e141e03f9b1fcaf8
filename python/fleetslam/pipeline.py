"""The single-robot mapping job behind `fleetslam map`, as a list of named steps."""

from __future__ import annotations

import json
import os
import platform
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from fleetslam import __version__, _native
from fleetslam.config import parse_toml
from fleetslam.io import write_map, write_tum
from fleetslam.io.bags import read_input
from fleetslam.viz import MapPath, plot_drift, plot_map

#: Scans handed to the engine per call: small enough for a smooth progress bar and a
#: prompt Ctrl-C, large enough that the call overhead does not show.
CHUNK_SCANS = 100


def log_odds_to_probability(log_odds: np.ndarray) -> np.ndarray:
    """Occupancy probabilities; cells never observed (log-odds exactly 0) are NaN."""
    prob = 1.0 / (1.0 + np.exp(-log_odds.astype(np.float64)))
    prob[log_odds == 0.0] = np.nan
    return prob


@dataclass
class MapResult:
    outdir: Path
    summary: Dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False


class _NullProgress:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return _NullProgress()
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs, pipes).
    return tqdm(total=total, unit="scan", desc=desc, dynamic_ncols=True, file=sys.stderr, disable=None)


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


#: Overrides that turn the mapper into "lodometry alone": one particle that follows
#: the front end's poses exactly and adds every decimated scan to its map.
LODOMETRY_ONLY = {
    "input": {"motion": "lodometry"},
    "filter": {"particles": 1},
    "refine": {"enabled": False},
    "loops": {"enabled": False},
    "motion": {
        "translation_noise_per_m": 0.0,
        "translation_noise_per_rad": 0.0,
        "rotation_noise_per_rad": 0.0,
        "rotation_noise_per_m": 0.0,
        "min_translation_noise_m": 0.0,
        "min_rotation_noise_rad": 0.0,
    },
}


def run_map(
    log_path: Path,
    outdir: Path,
    config_toml: str,
    progress: bool = True,
    command: str = "map",
    drift_figure: bool = False,
    scan_topic: Optional[str] = None,
    odom_topic: Optional[str] = None,
    bag_out: Optional[Path] = None,
    live=None,
) -> MapResult:
    """Maps one log (CARMEN, or a ROS bag: `scan_topic` / `odom_topic` pick its topics)
    and writes the map, the trajectory, a picture and run.json; with `drift_figure`,
    also drift.png (odometry and lodometry against the result); `live` (a
    fleetslam.viz.live.LiveView) gets the map, particles and path every chunk."""
    t_start = time.perf_counter()
    cpu_start = time.process_time()

    # Read the log and set up the filter.
    log = read_input(log_path, scan_topic, odom_topic)
    t_read = time.perf_counter()
    mapper = _native.Mapper(log, config_toml)
    config = parse_toml(mapper.config_toml)

    # Write the config before the long part, so it is there whatever happens next.
    outdir.mkdir(parents=True, exist_ok=True)
    (outdir / "config.toml").write_text(mapper.config_toml, encoding="utf-8")

    # Run the filter over the scans, in chunks so progress shows and Ctrl-C works.
    interrupted = False
    bar = _progress(len(mapper), progress, Path(log_path).name)
    try:
        while not mapper.done:
            bar.update(mapper.step(CHUNK_SCANS))
            if live is not None:
                from fleetslam.viz.live import log_single

                log_single(live, mapper, Path(log_path).stem, force_map=mapper.done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    # Close the path's loops (`[loops]`), on what was read even after Ctrl-C.
    loops = None
    try:
        loops = mapper.close_loops()
        if live is not None and loops is not None:
            from fleetslam.viz.live import log_single

            log_single(live, mapper, Path(log_path).stem, force_map=True)
    except KeyboardInterrupt:
        interrupted = True
    t_mapped = time.perf_counter()

    # Write what the filter holds: trajectory, map, picture.
    stamps, poses = mapper.trajectory()
    write_tum(outdir / "trajectory.tum", stamps, poses)
    log_odds, resolution_m, origin_xy = mapper.map_log_odds()
    prob = log_odds_to_probability(log_odds)
    write_map(outdir / "map", prob, resolution_m, origin_xy)
    plot_map(
        outdir / "map.png",
        prob,
        resolution_m,
        origin_xy,
        paths=[MapPath("path", poses[:, :2])] if len(poses) else [],
        title=f"{Path(log_path).name}: "
        + ("lodometry alone" if command == "lodo" else f"{config['filter']['particles']} particles"),
    )
    outputs = ["config.toml", "trajectory.tum", "map.pgm", "map.yaml", "map.png", "run.json"]
    if bag_out is not None:
        from fleetslam.io.bags import write_results_mcap

        write_results_mcap(bag_out, prob, resolution_m, origin_xy, {"/path": (stamps, poses)})
        outputs.append(os.fspath(bag_out))
    if drift_figure and len(poses) > 1:
        laser_id = config["input"]["laser_id"]
        estimates = {"odometry": log.scan_odometry(laser_id, config["input"]["scan_odometry"])[: len(poses)]}
        if config["input"]["motion"] == "lodometry":
            estimates["lodometry"] = mapper.motion_poses()
        plot_drift(outdir / "drift.png", stamps, poses, estimates, title=f"{Path(log_path).name}: drift against the SLAM result")
        outputs.append("drift.png")
    t_written = time.perf_counter()

    stats = mapper.stats()
    update_secs = np.asarray(stats.pop("update_secs"))
    data_secs = float(stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    front_end = stats.get("lodometry")
    summary = {
        "fleetslam_version": __version__,
        "command": command,
        "input": os.fspath(log_path),
        "interrupted": interrupted,
        "config": config,
        "counts": {
            "log_lines": log.line_count,
            "scans_in_log": log.scan_count,
            "odometry_records": log.odometry_count,
            "skipped_messages": dict(log.skipped),
            "scans_read": stats["scans_read"],
            "scans_used": stats["scans_used"],
            "resamples": stats["resamples"],
            "refined_updates": stats["refined_updates"],
        },
        "timings": run_timings(t_start, t_read, t_mapped, t_written, cpu_start, data_secs, update_secs),
        "grid": stats["grid"],
        "lodometry": front_end,
        "loops": loops,
        "peak_rss_bytes": peak_rss_bytes(),
        "outputs": outputs,
    }
    (outdir / "run.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return MapResult(outdir=outdir, summary=summary, interrupted=interrupted)
