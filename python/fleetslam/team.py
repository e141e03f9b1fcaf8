"""The team job behind `fleetslam team`: a team dataset folder in, the combined map,
every robot's trajectory, the encounters and the figures out.

A team dataset is a folder with one CARMEN log per robot (``<robot>.clf`` or
``<robot>.clf.gz``; the robot's name is the file stem) and an optional
``team.toml``::

    origin = "robot0"          # the robot that seeds the map (default: the first name)
    robot_radius_m = 0.2       # robots are discs of this radius
    teammates_in_scans = true  # they show in each other's scans (default false: unknown)
    [detector]                 # noise of the ROBOTSEEN measurements (std dev)
    sigma_xy_m = 0.03
    sigma_theta_rad = 0.02
    [initial_poses]            # optional: each robot's pose at its first scan (known mode)
    robot0 = [0.0, 0.0, 0.0]
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from fleetslam import __version__, _native
from fleetslam.config import parse_toml, tomllib
from fleetslam.io import FormatError, write_map
from fleetslam.io.teamfolder import team_logs
from fleetslam.pipeline import MapResult, progress_bar
from fleetslam.results import (log_odds_to_probability, overlap_rows, peak_rss_bytes, run_timings, write_config,
                               write_encounters, write_mapper_map, write_run_json, write_team_trajectories)

#: Events (scans and detections of all robots) handed to the engine per call.
CHUNK_EVENTS = 200

#: Warnings printed in the summary; run.json has them all.
MAX_PRINTED_WARNINGS = 5

TEAM_KEYS = {"origin", "robot_radius_m", "teammates_in_scans", "detector", "initial_poses"}
DETECTOR_KEYS = {"range_m", "sigma_xy_m", "sigma_theta_rad"}


@dataclass
class TeamDataset:
    folder: Path
    #: (robot name, log path), sorted by name.
    logs: List[Tuple[str, Path]]
    origin: str
    robot_radius_m: float = 0.2
    #: Whether the robots show in each other's scans (team.toml's `teammates_in_scans`).
    teammates_in_scans: bool = False
    sigma_xy_m: float = 0.03
    sigma_theta_rad: float = 0.02
    initial_poses: Dict[str, Tuple[float, float, float]] = field(default_factory=dict)
    team_toml: Optional[Path] = None
    #: name -> CarmenLog already read (a team bag); then `logs` paths are the bag's.
    preloaded: Optional[Dict[str, Any]] = None

    def spec(self) -> Dict[str, Any]:
        return {
            "origin": self.origin,
            "robot_radius_m": self.robot_radius_m,
            "teammates_in_scans": self.teammates_in_scans,
            "detector": {"sigma_xy_m": self.sigma_xy_m, "sigma_theta_rad": self.sigma_theta_rad},
            "initial_poses": {k: list(v) for k, v in self.initial_poses.items()},
        }

    def mapper_spec(self) -> Dict[str, Any]:
        """The spec as `_native.TeamMapper`'s keyword arguments (and `incremental`'s)."""
        return {
            "robot_radius_m": self.robot_radius_m,
            "detector_sigma_xy_m": self.sigma_xy_m,
            "detector_sigma_theta_rad": self.sigma_theta_rad,
            "initial_poses": self.initial_poses,
            "teammates_in_scans": self.teammates_in_scans,
        }


def load_team(folder: Path, *, origin: Optional[str] = None) -> TeamDataset:
    """Finds the logs of a team folder and reads its team.toml; raises FormatError
    naming the file (and field) on bad input."""
    folder = Path(folder)
    logs = team_logs(folder)
    names = [n for n, _ in logs]
    team = TeamDataset(folder=folder, logs=logs, origin=names[0])
    path = folder / "team.toml"
    if path.exists():
        team.team_toml = path
        read_team_toml(path, team, names)
    if origin is not None:
        team.origin = origin
    if team.origin not in names:
        where = "--origin" if origin is not None else f"{path}: field origin"
        raise FormatError(folder, f"{where}: robot {team.origin!r} has no log here (robots: {', '.join(names)})")
    return team


def load_team_bag(bag: Path, *, origin: Optional[str] = None, topics=None) -> TeamDataset:
    """A team bag (see fleetslam.io.bags.read_team_bag; `topics`: its TeamTopics, if
    not the usual names) as a TeamDataset with its logs read; no team.toml: the
    defaults, and the first robot name as origin."""
    from fleetslam.io.bags import read_team_bag

    logs = read_team_bag(bag, topics=topics)
    names = sorted(logs)
    team = TeamDataset(folder=Path(bag), logs=[(n, Path(bag)) for n in names], origin=origin or names[0], preloaded=logs)
    if team.origin not in names:
        raise FormatError(bag, f"--origin: robot {team.origin!r} is not in the bag (robots: {', '.join(names)})")
    return team


def read_team_toml(path: Path, team: TeamDataset, names: List[str]) -> None:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise FormatError(path, f"not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise FormatError(path, "not UTF-8 text") from None
    unknown = sorted(set(data) - TEAM_KEYS)
    if unknown:
        raise FormatError(path, f"unknown key (known: {', '.join(sorted(TEAM_KEYS))})", field=unknown[0])

    def number(table: Dict[str, Any], key: str, name: str, positive: bool = False) -> Optional[float]:
        if key not in table:
            return None
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (positive and v == 0):
            raise FormatError(path, f"must be a {'positive' if positive else 'non-negative'} number, got {v!r}", field=name)
        return float(v)

    if "origin" in data:
        if not isinstance(data["origin"], str):
            raise FormatError(path, f"must be a robot name, got {data['origin']!r}", field="origin")
        team.origin = data["origin"]
    radius = number(data, "robot_radius_m", "robot_radius_m")
    if radius is not None:
        team.robot_radius_m = radius
    if "teammates_in_scans" in data:
        if not isinstance(data["teammates_in_scans"], bool):
            raise FormatError(path, f"must be true or false, got {data['teammates_in_scans']!r}", field="teammates_in_scans")
        team.teammates_in_scans = data["teammates_in_scans"]
    detector = data.get("detector", {})
    if not isinstance(detector, dict):
        raise FormatError(path, "must be a table", field="detector")
    unknown = sorted(set(detector) - DETECTOR_KEYS)
    if unknown:
        raise FormatError(path, f"unknown key (known: {', '.join(sorted(DETECTOR_KEYS))})", field=f"detector.{unknown[0]}")
    for key in ("sigma_xy_m", "sigma_theta_rad"):
        v = number(detector, key, f"detector.{key}")
        if v is not None:
            setattr(team, key, v)
    poses = data.get("initial_poses", {})
    if not isinstance(poses, dict):
        raise FormatError(path, "must be a table of robot = [x, y, theta]", field="initial_poses")
    for name, pose in poses.items():
        ok = isinstance(pose, list) and len(pose) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in pose
        )
        if not ok:
            raise FormatError(path, f"must be [x, y, theta] (3 numbers), got {pose!r}", field=f"initial_poses.{name}")
        if name not in names:
            raise FormatError(path, f"robot {name!r} has no log in the folder", field=f"initial_poses.{name}")
        team.initial_poses[name] = (float(pose[0]), float(pose[1]), float(pose[2]))


def _spans(stamps: np.ndarray, idx_causal_start: Optional[float]) -> List[Tuple[float, float, str]]:
    if len(stamps) == 0:
        return []
    if idx_causal_start is None:
        return [(float(stamps[0]), float(stamps[-1]), "causal")]
    spans = []
    if stamps[0] < idx_causal_start:
        spans.append((float(stamps[0]), float(idx_causal_start), "acausal"))
    spans.append((float(max(idx_causal_start, stamps[0])), float(stamps[-1]), "causal"))
    return spans


def run_team(
    team: TeamDataset,
    outdir: Path,
    config_toml: str,
    *,
    progress: bool = True,
    robot_maps: Optional[str] = None,
    bag_out: Optional[Path] = None,
    live=None,
) -> MapResult:
    """Runs the team filter over a team dataset and writes its outputs to `outdir`;
    with `robot_maps` (a complete config, TOML: one robot's, `load_config` without
    the team's defaults) also maps each robot alone into `outdir/robot_maps/`;
    `live` (a fleetslam.viz.live.LiveView) gets the map, particles, paths and
    encounters every chunk."""
    from fleetslam.viz.team import plot_encounter_diagram, plot_robot_maps, plot_team_map, robot_colors

    t_start = time.perf_counter()
    cpu_start = time.process_time()
    logs = [(name, team.preloaded[name] if team.preloaded is not None else _native.read_carmen(path)) for name, path in team.logs]
    t_read = time.perf_counter()
    rss = {"read": peak_rss_bytes()}
    mapper = _native.TeamMapper(logs, team.origin, config_toml=config_toml, **team.mapper_spec())
    config = parse_toml(mapper.config_toml)
    outdir.mkdir(parents=True, exist_ok=True)
    write_config(outdir, mapper.config_toml)

    interrupted = False
    bar = progress_bar(mapper.event_count, progress, f"team {team.folder.name}")
    try:
        while not mapper.done:
            bar.update(mapper.step(CHUNK_EVENTS))
            if live is not None:
                from fleetslam.viz.live import log_team

                log_team(live, mapper, robot_colors(mapper.robot_names), force_map=mapper.done)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    rss["filter"] = peak_rss_bytes()
    # Close the whole team's loops in one pose graph (`[loops]`), on what was read
    # even after Ctrl-C.
    loops = None
    try:
        loops = mapper.close_loops()
        if live is not None and loops is not None:
            from fleetslam.viz.live import log_team

            log_team(live, mapper, robot_colors(mapper.robot_names), force_map=True)
    except KeyboardInterrupt:
        interrupted = True
    t_mapped = time.perf_counter()
    rss["loop_closing"] = peak_rss_bytes()
    # The outputs need only the best particle: the others' grids go before drawing.
    stats = mapper.stats()
    mapper.keep_best_particle()

    names = mapper.robot_names
    colors = robot_colors(names)
    reports = mapper.reports()
    encounters = mapper.encounters()

    # Trajectories and paths of the robots that joined.
    trajectories = write_team_trajectories(outdir, mapper, reports)
    paths: Dict[str, List[Tuple[str, np.ndarray]]] = {}
    spans: Dict[str, list] = {}
    for r, report in enumerate(reports):
        name = report["name"]
        if not report["joined"]:
            continue
        stamps, _ = trajectories[name]
        causal, acausal = mapper.instance_paths(r)
        paths[name] = [(kind, p[:, :2]) for kind, p in (("causal", causal), ("acausal", acausal)) if len(p) > 1]
        split = report["joined_at"] if report["via"] not in ("origin", "known") and config["team"]["mode"] == "virtual" else None
        spans[name] = _spans(stamps, split)

    grid, resolution_m, origin_xy = write_mapper_map(outdir, mapper)
    rss["drawing"] = peak_rss_bytes()
    joined = [r["name"] for r in reports if r["joined"]]
    plot_team_map(
        outdir / "map.png",
        grid,
        resolution_m,
        origin_xy,
        paths,
        title=f"{team.folder.name}: {len(joined)} of {len(names)} robots, {config['team']['mode']} mode, "
        f"{config['filter']['particles']} particles",
        colors=colors,
    )
    encounters = encounters + overlap_rows(reports)
    write_encounters(outdir / "encounters.csv", encounters)
    plot_encounter_diagram(
        outdir / "encounters.png",
        [{"name": r["name"], "first_stamp": r["first_stamp"], "last_stamp": r["last_stamp"], "in_map": spans.get(r["name"], [])}
         for r in reports],
        [e for e in encounters if e["observed"] in names and e["observer"] in names and e["observed"] != e["observer"]],
        title=f"{team.folder.name}: encounters",
        colors=colors,
    )
    outputs = ["config.toml", "map.pgm", "map.yaml", "map.png", "trajectories/", "encounters.csv", "encounters.png"]
    if bag_out is not None:
        write_team_mcap(bag_out, mapper, reports, grid.dense(), resolution_m, origin_xy)
        outputs.append(os.fspath(bag_out))

    if robot_maps is not None and not interrupted:
        own = []
        maps_dir = outdir / "robot_maps"
        maps_dir.mkdir(parents=True, exist_ok=True)
        write_config(maps_dir, robot_maps)
        for name, log in logs:
            single = _native.Mapper(log, robot_maps)
            while not single.done:
                single.step(500)
            lo, res, org = single.map_log_odds()
            p = log_odds_to_probability(lo)
            write_map(maps_dir / name, p, res, org)
            _, poses = single.trajectory()
            own.append((name, p, res, org, poses[:, :2]))
        plot_robot_maps(outdir / "robot_maps.png", own, title="each robot's own single-robot map", colors=colors)
        outputs += ["robot_maps/", "robot_maps.png"]
    t_written = time.perf_counter()
    rss["writing"] = peak_rss_bytes()

    update_secs = np.asarray(stats.pop("update_secs"))
    backlog = np.asarray(stats.pop("backlog"))
    first = min(r["first_stamp"] for r in reports)
    last = max(r["last_stamp"] for r in reports)
    data_secs = last - first
    robots = {}
    for r in reports:
        robots[r["name"]] = {
            "log": os.fspath(dict(team.logs)[r["name"]]),
            "joined": r["joined"],
            "joined_at": r["joined_at"],
            "joined_by": r["joined_by"],
            "via": r["via"],
            "joined_how": join_how(r),
            "overlap": {"tries": r["overlap_tries"], "matches": r["overlap_matches"], "secs": r["overlap_secs"],
                        "headings_searched": r["overlap_headings"], "seen_through": r["overlap_seen_through"],
                        "match": r["overlap_match"],
                        "check_of_encounter_join": r["overlap_check"]},
            "scans": r["scans"],
            "scans_in_map": r["scans_in_map"],
            "filter_updates": r["updates"],
            "updates_by_odometry": r["updates_by_odometry"],
            "first_stamp": r["first_stamp"],
            "last_stamp": r["last_stamp"],
            "in_map_span": [spans[r["name"]][0][0], spans[r["name"]][-1][1]] if spans.get(r["name"]) else None,
        }
    detections = [e for e in encounters if e.get("via", "encounter") == "encounter"]
    counts = {o: sum(1 for e in detections if e["outcome"] == o) for o in ("joined", "ignored", "weighed", "unused")}
    summary = {
        "fleetslam_version": __version__,
        "command": "team",
        "input": os.fspath(team.folder),
        "mode": config["team"]["mode"],
        "origin": team.origin,
        "interrupted": interrupted,
        "team": team.spec(),
        "config": config,
        "robots": robots,
        "encounters": {"total": len(encounters), **counts},
        "counts": {
            "scans_read": sum(r["scans"] for r in reports),
            "scans_in_map": sum(r["scans_in_map"] for r in reports),
            "scans_used": stats["updates"],
            "resamples": stats["resamples"],
            "refined_updates": stats["refined_updates"],
        },
        "warnings": mapper.warnings,
        "timings": {
            **run_timings(t_start, t_read, t_mapped, t_written, cpu_start, data_secs, update_secs),
            "backlog_max": int(backlog.max()) if len(backlog) else 0,
            "update_ms_by_backlog": update_ms_by_backlog(update_secs, backlog),
        },
        "filter": {k: stats[k] for k in ("updates", "resamples", "refined_updates", "effective_sample_size", "particles")},
        "grid": stats["grid"],
        "lodometry": stats.get("lodometry"),
        "loops": loops,
        "peak_rss_bytes": peak_rss_bytes(),
        "peak_rss_bytes_by_phase": rss,
        "outputs": outputs + ["run.json"],
    }
    write_run_json(outdir / "run.json", summary)
    return MapResult(outdir=outdir, summary=summary, interrupted=interrupted)


def update_ms_by_backlog(update_secs: np.ndarray, backlog: np.ndarray, bins: int = 6) -> List[Dict[str, Any]]:
    """Update time against the backlog (queued scans of joined robots) at each update,
    in `bins` equal bins of backlog length: the paper's bounded time means p99 stays
    flat as the backlog grows (issue 6; bench/suite.py prints it)."""
    if len(update_secs) == 0 or len(update_secs) != len(backlog):
        return []
    ms = update_secs * 1e3
    edges = np.unique(np.linspace(0, int(backlog.max()) + 1, bins + 1).astype(int))
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        v = ms[(backlog >= lo) & (backlog < hi)]
        if len(v):
            out.append({"backlog_from": int(lo), "backlog_to": int(hi - 1), "updates": int(len(v)),
                        "mean_ms": float(v.mean()), "p99_ms": float(np.percentile(v, 99)), "max_ms": float(v.max())})
    return out


def write_team_mcap(out: Path, mapper, reports, prob, resolution_m, origin_xy) -> None:
    """--bag-out of `fleetslam team` and `fleetslam node`: the map, each joined robot's path on /<robot>/path, and on /tf_static
    map -> <robot>/odom = pose_in_map(last scan) * odom_pose(last scan)^-1."""
    from fleetslam.io.bags import write_results_mcap

    paths, transforms = {}, {}
    for r, report in enumerate(reports):
        if not report["joined"]:
            continue
        name = report["name"]
        stamps, poses = mapper.trajectory(r)
        if not len(stamps):
            continue
        paths[f"/{name}/path"] = (stamps, poses)
        transforms[f"{name}/odom"] = mapper.map_from_odom(r)
    write_results_mcap(out, prob, resolution_m, origin_xy, paths, transforms=transforms)


def join_how(report: dict) -> str | None:
    """How a robot joined: "origin", "known", "encounter" or "overlap" (None: it did not)."""
    via = report["via"]
    return "encounter" if via in ("causal", "acausal") else via


def print_summary(result: MapResult, file=sys.stderr) -> None:
    s = result.summary
    t = s["timings"]
    rtf = t["real_time_factor"]
    print(
        f"{'interrupted: ' if result.interrupted else ''}team of {len(s['robots'])} in {t['mapping_secs']:.1f} s "
        f"({t['data_secs']:.0f} s of data" + (f", {rtf:.1f}x real time" if rtf else "") + f"), {s['mode']} mode",
        file=file,
    )
    for name, r in s["robots"].items():
        if r["joined"]:
            how = {"origin": "origin", "known": "known pose",
                   "overlap": f"its scans fit the map at {r['joined_at']:.1f} s, score {(r['overlap']['match'] or {}).get('score', 0):.2f}",
                   }.get(r["via"], f"seen by {r['joined_by']} ({r['via']}) at {r['joined_at']:.1f} s")
            share = 100.0 * r["scans_in_map"] / r["scans"] if r["scans"] else 0.0
            print(f"  {name}: joined ({how}); {r['scans_in_map']}/{r['scans']} scans in the map ({share:.0f}%)", file=file)
        else:
            print(f"  {name}: never joined (no usable encounter with a robot in the map, and its scans fit the map nowhere "
                  f"in {r['overlap']['tries']} tries); its data is not in the map", file=file)
    for w in s["warnings"][:MAX_PRINTED_WARNINGS]:
        print(f"  warning: {w}", file=file)
    if len(s["warnings"]) > MAX_PRINTED_WARNINGS:
        print(f"  ... and {len(s['warnings']) - MAX_PRINTED_WARNINGS} more warnings (all in run.json)", file=file)
    print(f"outputs in {result.outdir}/: {' '.join(s['outputs'])}", file=file)
