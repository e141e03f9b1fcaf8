"""The single-robot mapping job behind `fleetslam map`, as a list of named steps."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional

import numpy as np

from fleetslam import __version__, _native
from fleetslam.config import parse_toml
from fleetslam.io import write_tum
from fleetslam.io.bags import read_input
from fleetslam.results import peak_rss_bytes, run_timings, write_config, write_mapper_map, write_run_json
from fleetslam.viz import MapPath, plot_drift, plot_map

#: Scans handed to the engine per call: small enough for a smooth progress bar and a
#: prompt Ctrl-C, large enough that the call overhead does not show.
CHUNK_SCANS = 100


@dataclass
class MapResult:
    outdir: Path
    summary: Dict[str, Any] = field(default_factory=dict)
    interrupted: bool = False


class _NullProgress:
    def update(self, n: float) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: float, enabled: bool, desc: str, unit: str = "scan"):
    """A progress bar on stderr (tqdm), or one that shows nothing."""
    if not enabled:
        return _NullProgress()
    from tqdm import tqdm

    # disable=None: no bar when stderr is not a terminal (CI logs, pipes).
    return tqdm(total=total, unit=unit, desc=desc, dynamic_ncols=True, file=sys.stderr, disable=None)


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
    *,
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
    log = read_input(log_path, scan_topic=scan_topic, odom_topic=odom_topic)
    t_read = time.perf_counter()
    rss = {"read": peak_rss_bytes()}
    mapper = _native.Mapper(log, config_toml)
    config = parse_toml(mapper.config_toml)

    # Write the config before the long part, so it is there whatever happens next.
    outdir.mkdir(parents=True, exist_ok=True)
    write_config(outdir, mapper.config_toml)

    # Run the filter over the scans, in chunks so progress shows and Ctrl-C works.
    interrupted = False
    bar = progress_bar(len(mapper), progress, Path(log_path).name)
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
    rss["filter"] = peak_rss_bytes()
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
    rss["loop_closing"] = peak_rss_bytes()
    # The outputs need only the best particle: the others' grids go before drawing.
    stats = mapper.stats()
    mapper.keep_best_particle()

    # Write what the filter holds: trajectory, map, picture.
    stamps, poses = mapper.trajectory()
    write_tum(outdir / "trajectory.tum", stamps, poses)
    grid, resolution_m, origin_xy = write_mapper_map(outdir, mapper)
    rss["drawing"] = peak_rss_bytes()
    plot_map(
        outdir / "map.png",
        grid,
        resolution_m,
        origin_xy,
        paths=[MapPath("path", poses[:, :2])] if len(poses) else [],
        title=f"{Path(log_path).name}: "
        + ("lodometry alone" if command == "lodo" else f"{config['filter']['particles']} particles"),
    )
    outputs = ["config.toml", "trajectory.tum", "map.pgm", "map.yaml", "map.png", "run.json"]
    if bag_out is not None:
        from fleetslam.io.bags import write_results_mcap

        write_results_mcap(bag_out, grid.dense(), resolution_m, origin_xy, {"/path": (stamps, poses)})
        outputs.append(os.fspath(bag_out))
    if drift_figure and len(poses) > 1:
        laser_id = config["input"]["laser_id"]
        estimates = {"odometry": log.scan_odometry(laser_id, config["input"]["scan_odometry"])[: len(poses)]}
        if config["input"]["motion"] == "lodometry":
            estimates["lodometry"] = mapper.motion_poses()
        plot_drift(outdir / "drift.png", stamps, poses, estimates, title=f"{Path(log_path).name}: drift against the SLAM result")
        outputs.append("drift.png")
    t_written = time.perf_counter()
    rss["writing"] = peak_rss_bytes()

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
        "peak_rss_bytes_by_phase": rss,
        "outputs": outputs,
    }
    write_run_json(outdir / "run.json", summary)
    return MapResult(outdir=outdir, summary=summary, interrupted=interrupted)
