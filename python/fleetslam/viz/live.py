"""Live view: streams a run to the Rerun viewer (`--rerun`) or to a .rrd file
(`--rerun-save`) while the filter runs.

Entities (all in metres, on the ``data_time`` timeline: the log clock):

- ``map``: the best particle's occupancy as an image (white free, black occupied,
  grey unknown; downsampled to at most MAX_MAP_PIXELS a side), placed in metres by a
  transform (origin, cell size); re-logged every MAP_PERIOD_S of data.
- ``robots/<name>/causal`` and ``robots/<name>/acausal``: the best particle's path of
  each robot instance (LineStrips2D); the acausal one is driven back in time.
- ``robots/<name>/causal/particles`` (and ``.../acausal/particles``): every
  particle's pose of that instance (Points2D).
- ``encounters``: one TextLog line per detection as it is read, and
  ``encounters/points``: the observed robot's position, where the observer is in the map.

The 2D view draws y downwards, so the map appears mirrored top to bottom against
map.png; every entity shares that frame, so they line up.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

INSTALL_HINT = '--rerun needs the viz extra: pip install "fleetslam[viz]"'

#: Largest side of the logged map image (cells); larger maps are strided down.
MAX_MAP_PIXELS = 512
#: Data seconds between two logged maps.
MAP_PERIOD_S = 5.0
#: Most points of a logged path (longer paths are strided down).
MAX_PATH_POINTS = 2000

TIMELINE = "data_time"


class RerunMissing(RuntimeError):
    """rerun-sdk is not installed; the message says what to install."""


def import_rerun():
    try:
        import rerun as rr  # noqa: F401
    except ImportError:
        raise RerunMissing(INSTALL_HINT) from None
    return rr


def _rgb(color) -> Tuple[int, int, int]:
    from matplotlib.colors import to_rgb

    return tuple(int(round(255 * c)) for c in to_rgb(color))


def _stride(a: np.ndarray, most: int) -> np.ndarray:
    if len(a) <= most:
        return a
    step = int(math.ceil(len(a) / most))
    return np.concatenate([a[::step], a[-1:]])


class LiveView:
    """A Rerun recording of one run: `spawn` starts (or connects to) a viewer,
    `save_path` records to a .rrd file; both may be given."""

    def __init__(self, app_id: str, spawn: bool = False, save_path: Optional[Path] = None):
        rr = import_rerun()
        self.rr = rr
        self.rec = rr.RecordingStream(app_id)
        if save_path is not None:
            Path(save_path).parent.mkdir(parents=True, exist_ok=True)
        if spawn and save_path is not None:
            rr.spawn(connect=False)
            self.rec.set_sinks(rr.FileSink(str(save_path)), rr.GrpcSink())
        elif save_path is not None:
            self.rec.save(str(save_path))
        elif spawn:
            self.rec.spawn()
        self._absolute: Optional[bool] = None
        self._last_map_stamp = -math.inf
        self._encounters_done: set = set()
        self.rec.log("encounters", rr.TextLog("live view started"), static=True)

    # -- time ------------------------------------------------------------------
    def set_time(self, stamp: float) -> None:
        """The data time of what is logged next: the log clock, as an absolute time
        when it looks like one (after 1980), else as seconds from zero."""
        if self._absolute is None:
            self._absolute = stamp > 3.2e8
        if self._absolute:
            self.rec.set_time(TIMELINE, timestamp=stamp)
        else:
            self.rec.set_time(TIMELINE, duration=stamp)

    # -- entities --------------------------------------------------------------
    def map_due(self, stamp: float, force: bool = False) -> bool:
        return force or stamp - self._last_map_stamp >= MAP_PERIOD_S

    def log_map(self, stamp: float, log_odds: np.ndarray, resolution_m: float, origin_xy: Tuple[float, float]) -> None:
        self._last_map_stamp = stamp
        if log_odds.size == 0:
            return
        step = max(1, int(math.ceil(max(log_odds.shape) / MAX_MAP_PIXELS)))
        lo = log_odds[::step, ::step].astype(np.float64)
        prob = 1.0 / (1.0 + np.exp(-lo))
        img = np.where(lo == 0.0, 128, np.round(255.0 * (1.0 - prob))).astype(np.uint8)
        rr = self.rr
        # Pixel (col, row) covers [origin + (col, row) * cell, + cell]; rows grow with y.
        self.rec.log("map", rr.Transform3D(translation=[origin_xy[0], origin_xy[1], 0.0],
                                           scale=[resolution_m * step, resolution_m * step, 1.0]))
        self.rec.log("map", rr.Image(img, color_model="L", draw_order=-10.0))

    def log_instance(self, name: str, kind: str, path_xy: np.ndarray, particles: np.ndarray, color) -> None:
        rr = self.rr
        rgb = _rgb(color)
        base = f"robots/{name}/{kind}"
        if len(path_xy) > 1:
            self.rec.log(base, rr.LineStrips2D([_stride(np.asarray(path_xy)[:, :2], MAX_PATH_POINTS)], colors=[rgb],
                                               radii=rr.Radius.ui_points(1.5 if kind == "causal" else 1.0)))
        if len(particles):
            self.rec.log(f"{base}/particles", rr.Points2D(np.asarray(particles)[:, :2], colors=[rgb],
                                                          radii=rr.Radius.ui_points(2.0)))

    def log_encounters(self, encounters: Sequence[dict], observer_pose=None, final: bool = False) -> None:
        """Logs the encounters that the filter has reached since the last call (an
        instance of the observer got to them, or they were set aside with a note), and
        with `final` all the rest; `observer_pose(name, stamp)` gives the observer's
        map pose (x, y, theta) or None."""
        rr = self.rr
        for k, e in enumerate(encounters):
            if k in self._encounters_done or not (final or e.get("instance") or e.get("note")):
                continue
            self._encounters_done.add(k)
            self.set_time(e["stamp"])
            text = f"{e['observer']} sees {e['observed']}: {e['outcome']}" + (f" ({e['instance']})" if e.get("instance") else "")
            level = "INFO" if e["outcome"] == "joined" else "DEBUG"
            self.rec.log("encounters", rr.TextLog(text, level=level))
            pose = observer_pose(e["observer"], e["stamp"]) if observer_pose is not None else None
            if pose is not None:
                x, y, th = pose
                c, s = math.cos(th), math.sin(th)
                at = [x + c * e["x"] - s * e["y"], y + s * e["x"] + c * e["y"]]
                self.rec.log("encounters/points", rr.Points2D([at], labels=[f"{e['observed']} ({e['outcome']})"],
                                                              radii=rr.Radius.ui_points(5.0)))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


def _nearest_pose(stamps: np.ndarray, poses: np.ndarray, stamp: float):
    if not len(stamps):
        return None
    k = int(np.clip(np.searchsorted(stamps, stamp), 0, len(stamps) - 1))
    if k > 0 and abs(stamps[k - 1] - stamp) < abs(stamps[k] - stamp):
        k -= 1
    return tuple(float(v) for v in poses[k])


def log_single(view: LiveView, mapper, name: str = "robot", force_map: bool = False) -> None:
    """One chunk of a single-robot run (`fleetslam map`)."""
    stamps, poses = mapper.trajectory()
    if not len(stamps):
        return
    now = float(stamps[-1])
    view.set_time(now)
    if view.map_due(now, force_map):
        view.log_map(now, *mapper.map_log_odds())
    view.log_instance(name, "causal", poses, mapper.particle_poses(), "#1f77b4")


def log_team(view: LiveView, mapper, colors: Dict[str, str], force_map: bool = False) -> None:
    """One chunk of a team run (`fleetslam team`, `fleetslam demo`)."""
    names = mapper.robot_names
    trajectories = {n: mapper.trajectory(r) for r, n in enumerate(names)}
    ends = [float(s[-1]) for s, _ in trajectories.values() if len(s)]
    encounters = mapper.encounters()
    if encounters:
        ends.append(max(float(e["stamp"]) for e in encounters[-10:]))
    if not ends:
        return
    now = max(ends)
    view.log_encounters(encounters, lambda n, t: _nearest_pose(*trajectories[n], t) if n in trajectories else None,
                        final=mapper.done)
    view.set_time(now)
    if view.map_due(now, force_map):
        view.log_map(now, *mapper.map_log_odds())
    for r, n in enumerate(names):
        causal, acausal = mapper.instance_paths(r)
        pc, pa = mapper.particle_poses(r)
        for kind, path, particles in (("causal", causal, pc), ("acausal", acausal, pa)):
            if len(path) or len(particles):
                view.log_instance(n, kind, path, particles, colors.get(n, "#777777"))
