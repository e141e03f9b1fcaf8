"""A team run (``fleetslam team DIR -o OUTDIR``) against the simulator's ground truth.

The team's map frame is the origin robot's, unknown to the truth, so one SE(2)
transform ``truth_from_estimate`` (rotation and translation, no scale) is fitted
by least squares to all matched positions of all robots together (Umeyama /
Kabsch in 2D) and applied to every robot and to the map. Then, per robot:

- ATE: position error after the alignment (RMSE, mean, max) and heading RMSE;
- RPE: error of the pose change from each matched pose to the first one at least
  ``delta_secs`` later (needs no alignment);
- coverage: the share of the robot's truth scans that have an estimated pose.

And for the map, on the truth grid (the estimate resampled into it, nearest
cell; map_server's trinary reading, occupied ``p >= 0.65``, free ``p <= 0.196``):

- occupied precision: estimated occupied cells within one cell of a true one;
- occupied recall over the observed walls: true occupied cells within one cell of an
  estimated occupied cell, among the true occupied cells next to a known estimated cell;
- occupied recall over all true occupied cells (the same, counting unexplored walls);
- free precision: estimated free cells that are free in truth;
- free recall: true free cells the estimate calls free.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..geometry import apply_se2, relative_poses, wrap_angle
from ..io import FormatError, PathLike
from ..io.mapfiles import read_map
from ..io.tum import read_tum

from .relations import match_stamps

OCCUPIED_PROB = 0.65  # map_server's trinary reading: at or above, occupied
FREE_PROB = 0.196  # at or below, free
EVAL_JSON = "eval.json"
FIGURE_PNG = "map_vs_truth.png"


def _clean(value: Optional[float]) -> Optional[float]:
    """JSON-ready float: NaN and None become None."""
    return None if value is None or not math.isfinite(value) else float(value)


@dataclass
class RobotEvaluation:
    """One robot's scores. Errors are NaN where nothing matched (or, for RPE,
    where no pair of matched poses lay ``delta_secs`` apart)."""

    name: str
    joined: bool
    """Whether ``OUTDIR/trajectories/<name>.tum`` exists."""
    truth_scans: int
    estimated_poses: int
    matched: int
    """Truth scans with an estimated pose within the stamp tolerance."""
    ate_rmse_m: float = math.nan
    ate_mean_m: float = math.nan
    ate_max_m: float = math.nan
    heading_rmse_rad: float = math.nan
    rpe_pairs: int = 0
    rpe_translation_mean_m: float = math.nan
    rpe_translation_rmse_m: float = math.nan
    rpe_rotation_mean_rad: float = math.nan
    rpe_rotation_rmse_rad: float = math.nan

    @property
    def coverage(self) -> float:
        """Share of the truth scans with an estimated pose (0 for no truth scans)."""
        return self.matched / self.truth_scans if self.truth_scans else 0.0

    def to_dict(self) -> Dict[str, object]:
        return {
            "joined": self.joined,
            "truth_scans": self.truth_scans,
            "estimated_poses": self.estimated_poses,
            "matched": self.matched,
            "coverage": self.coverage,
            "ate_rmse_m": _clean(self.ate_rmse_m),
            "ate_mean_m": _clean(self.ate_mean_m),
            "ate_max_m": _clean(self.ate_max_m),
            "heading_rmse_rad": _clean(self.heading_rmse_rad),
            "rpe_pairs": self.rpe_pairs,
            "rpe_translation_mean_m": _clean(self.rpe_translation_mean_m),
            "rpe_translation_rmse_m": _clean(self.rpe_translation_rmse_m),
            "rpe_rotation_mean_rad": _clean(self.rpe_rotation_mean_rad),
            "rpe_rotation_rmse_rad": _clean(self.rpe_rotation_rmse_rad),
        }


@dataclass
class MapEvaluation:
    """The estimated map against the true one, on the true grid (see the module
    docstring for each share). A share with an empty denominator is NaN."""

    occupied_precision: float
    occupied_recall_observed: float
    occupied_recall_all: float
    free_precision: float
    free_recall: float
    estimated_occupied_cells: int
    estimated_free_cells: int
    true_occupied_cells: int
    true_occupied_observed_cells: int
    true_free_cells: int
    resolution_m: float
    """The true grid's cell size, on which everything is counted."""

    def to_dict(self) -> Dict[str, object]:
        return {
            "occupied_precision": _clean(self.occupied_precision),
            "occupied_recall_observed": _clean(self.occupied_recall_observed),
            "occupied_recall_all": _clean(self.occupied_recall_all),
            "free_precision": _clean(self.free_precision),
            "free_recall": _clean(self.free_recall),
            "estimated_occupied_cells": self.estimated_occupied_cells,
            "estimated_free_cells": self.estimated_free_cells,
            "true_occupied_cells": self.true_occupied_cells,
            "true_occupied_observed_cells": self.true_occupied_observed_cells,
            "true_free_cells": self.true_free_cells,
            "resolution_m": self.resolution_m,
        }


@dataclass
class TeamEvaluation:
    """A team run's scores: the alignment, each robot's, the map's."""

    robots: Dict[str, RobotEvaluation]
    truth_from_estimate: Optional[Tuple[float, float, float]]
    """``(x_m, y_m, theta_rad)`` of the fitted alignment; None with fewer than
    two matched positions in all (then no ATE and no map scores)."""
    aligned_positions: int
    tolerance_secs: float
    delta_secs: float
    map: Optional[MapEvaluation] = None
    map_note: Optional[str] = None
    """Why there are no map scores, where there are none."""
    trajectories_without_truth: List[str] = field(default_factory=list)
    """Estimated robots with no truth trajectory (left out of everything)."""
    team_ate_rmse_m: float = math.nan
    """ATE RMSE over all matched positions of all robots."""

    def to_dict(self) -> Dict[str, object]:
        """Everything, JSON-ready (NaN becomes None)."""
        alignment = None
        if self.truth_from_estimate is not None:
            x, y, theta = self.truth_from_estimate
            alignment = {"x_m": x, "y_m": y, "theta_rad": theta, "positions": self.aligned_positions}
        truth_scans = sum(r.truth_scans for r in self.robots.values())
        matched = sum(r.matched for r in self.robots.values())
        return {
            "tolerance_secs": self.tolerance_secs,
            "delta_secs": self.delta_secs,
            "alignment": alignment,
            "team": {
                "robots": len(self.robots),
                "joined": sum(r.joined for r in self.robots.values()),
                "coverage": matched / truth_scans if truth_scans else 0.0,
                "ate_rmse_m": _clean(self.team_ate_rmse_m),
            },
            "robots": {name: r.to_dict() for name, r in self.robots.items()},
            "map": None if self.map is None else self.map.to_dict(),
            "map_note": self.map_note,
            "trajectories_without_truth": list(self.trajectories_without_truth),
        }

    def summary(self) -> str:
        """A per-robot table and the map's numbers, for the terminal."""
        lines = [
            f"{'robot':<12} {'joined':>6} {'coverage':>9} {'ATE rmse':>9} {'max':>7} {'heading':>8} "
            f"{'RPE trans':>10} {'RPE rot':>8}"
        ]

        def number(value: float, unit: str, digits: int = 3) -> str:
            return "-" if not math.isfinite(value) else f"{value:.{digits}f}{unit}"

        for name, r in self.robots.items():
            lines.append(
                f"{name:<12} {'yes' if r.joined else 'no':>6} {100.0 * r.coverage:>8.1f}% "
                f"{number(r.ate_rmse_m, ' m'):>9} {number(r.ate_max_m, ' m', 2):>7} "
                f"{number(math.degrees(r.heading_rmse_rad), '°', 2):>8} "
                f"{number(r.rpe_translation_rmse_m, ' m'):>10} {number(math.degrees(r.rpe_rotation_rmse_rad), '°', 2):>8}"
            )
        team = self.to_dict()["team"]
        lines.append(
            f"team: {team['joined']}/{team['robots']} robots joined, coverage {100.0 * team['coverage']:.1f}%, "
            f"ATE rmse {number(self.team_ate_rmse_m, ' m')} (RPE over {self.delta_secs:g} s, RMSE)"
        )
        if self.truth_from_estimate is not None:
            x, y, theta = self.truth_from_estimate
            lines.append(
                f"alignment truth_from_estimate: x {x:.3f} m, y {y:.3f} m, theta {math.degrees(theta):.2f}° "
                f"({self.aligned_positions} positions)"
            )
        if self.map is not None:
            m = self.map

            def share(value: float) -> str:
                return "-" if not math.isfinite(value) else f"{100.0 * value:.1f}%"

            lines.append(
                f"map: occupied precision {share(m.occupied_precision)}, recall {share(m.occupied_recall_observed)} "
                f"of observed walls ({share(m.occupied_recall_all)} of all); free precision "
                f"{share(m.free_precision)}, free recall {share(m.free_recall)} (cells of {m.resolution_m:g} m)"
            )
        else:
            lines.append(f"map: not scored ({self.map_note})")
        if self.trajectories_without_truth:
            lines.append(f"no truth for: {', '.join(self.trajectories_without_truth)}")
        return "\n".join(lines)


# --------------------------------------------------------------------------
# SE(2) alignment


def fit_se2(source_xy: np.ndarray, target_xy: np.ndarray) -> Tuple[float, float, float]:
    """Least-squares ``(x, y, theta)`` with ``target ≈ R(theta) source + (x, y)``
    (Umeyama / Kabsch in 2D, no scale); needs at least two points."""
    source_xy = np.asarray(source_xy, dtype=np.float64)
    target_xy = np.asarray(target_xy, dtype=np.float64)
    if source_xy.shape != target_xy.shape or source_xy.ndim != 2 or source_xy.shape[1] != 2:
        raise ValueError(f"need two (K, 2) arrays of one shape, got {source_xy.shape} and {target_xy.shape}")
    if len(source_xy) < 2:
        raise ValueError(f"need at least 2 point pairs, got {len(source_xy)}")
    source_mean, target_mean = source_xy.mean(axis=0), target_xy.mean(axis=0)
    a, b = source_xy - source_mean, target_xy - target_mean
    # Maximise sum b·R a = cos(theta) sum(a·b) + sin(theta) sum(a × b).
    theta = math.atan2(float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])), float(np.sum(a * b)))
    c, s = math.cos(theta), math.sin(theta)
    x = target_mean[0] - (c * source_mean[0] - s * source_mean[1])
    y = target_mean[1] - (s * source_mean[0] + c * source_mean[1])
    return float(x), float(y), theta


# --------------------------------------------------------------------------
# Grids


def resample_grid(
    prob: np.ndarray,
    resolution_m: float,
    origin_xy: Tuple[float, float],
    onto_shape: Tuple[int, int],
    onto_resolution_m: float,
    onto_origin_xy: Tuple[float, float],
    onto_from_grid: Tuple[float, float, float],
) -> np.ndarray:
    """``prob`` (a grid in its own frame) on another grid: each target cell takes
    the source cell under its centre mapped back by ``onto_from_grid`` (nearest
    neighbour); NaN outside the source."""
    height, width = onto_shape
    centres_x = onto_origin_xy[0] + (np.arange(width) + 0.5) * onto_resolution_m
    centres_y = onto_origin_xy[1] + (np.arange(height) + 0.5) * onto_resolution_m
    x, y, theta = onto_from_grid
    c, s = math.cos(theta), math.sin(theta)
    dx = centres_x[None, :] - x
    dy = centres_y[:, None] - y
    source_x = c * dx + s * dy  # grid_from_onto = inverse of onto_from_grid
    source_y = -s * dx + c * dy
    ix = np.floor((source_x - origin_xy[0]) / resolution_m).astype(np.int64)
    iy = np.floor((source_y - origin_xy[1]) / resolution_m).astype(np.int64)
    inside = (ix >= 0) & (ix < prob.shape[1]) & (iy >= 0) & (iy < prob.shape[0])
    out = np.full(onto_shape, np.nan)
    out[inside] = prob[iy[inside], ix[inside]]
    return out


def dilate(mask: np.ndarray) -> np.ndarray:
    """Cells within one cell (8-neighbourhood) of a set cell: a 3x3 max filter by shifting."""
    padded = np.pad(mask, 1)
    out = np.zeros_like(mask)
    height, width = mask.shape
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            out |= padded[dy : dy + height, dx : dx + width]
    return out


def _share(numerator: int, denominator: int) -> float:
    return numerator / denominator if denominator else math.nan


def compare_maps(estimate_on_truth: np.ndarray, truth: np.ndarray, resolution_m: float) -> MapEvaluation:
    """Score an estimated grid already resampled onto the true grid."""
    with np.errstate(invalid="ignore"):
        est_occupied = estimate_on_truth >= OCCUPIED_PROB
        est_free = estimate_on_truth <= FREE_PROB
        true_occupied = truth >= OCCUPIED_PROB
        true_free = truth <= FREE_PROB
    est_known = ~np.isnan(estimate_on_truth)
    near_true_occupied = dilate(true_occupied)
    near_est_occupied = dilate(est_occupied)
    observed_walls = true_occupied & dilate(est_known)
    return MapEvaluation(
        occupied_precision=_share(int(np.count_nonzero(est_occupied & near_true_occupied)), int(est_occupied.sum())),
        occupied_recall_observed=_share(
            int(np.count_nonzero(observed_walls & near_est_occupied)), int(observed_walls.sum())
        ),
        occupied_recall_all=_share(int(np.count_nonzero(true_occupied & near_est_occupied)), int(true_occupied.sum())),
        free_precision=_share(int(np.count_nonzero(est_free & true_free)), int(est_free.sum())),
        free_recall=_share(int(np.count_nonzero(true_free & est_free)), int(true_free.sum())),
        estimated_occupied_cells=int(est_occupied.sum()),
        estimated_free_cells=int(est_free.sum()),
        true_occupied_cells=int(true_occupied.sum()),
        true_occupied_observed_cells=int(observed_walls.sum()),
        true_free_cells=int(true_free.sum()),
        resolution_m=float(resolution_m),
    )


# --------------------------------------------------------------------------
# The evaluation


def resolve_truth_dir(truthdir: PathLike) -> Path:
    """TRUTHDIR itself, or its ``truth/`` subfolder (a team dataset folder)."""
    truthdir = Path(truthdir)
    if not truthdir.is_dir():
        raise FileNotFoundError(2, "no such folder", str(truthdir))
    if not any(truthdir.glob("*.tum")) and (truthdir / "truth").is_dir():
        truthdir = truthdir / "truth"
    if not any(truthdir.glob("*.tum")):
        raise FormatError(truthdir, "no <robot>.tum truth trajectories in this folder (nor in its truth/)")
    return truthdir


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else math.nan


def _rpe(truth: np.ndarray, estimate: np.ndarray, stamps: np.ndarray, delta_secs: float) -> Tuple[np.ndarray, np.ndarray]:
    """Translational and rotational errors of the pose change from each matched
    pose (sorted ``stamps``) to the first one at least ``delta_secs`` later; a
    pair more than 1.5 ``delta_secs`` apart (a gap) is left out."""
    # 1 us of slack: stamps with six decimals, delta_secs a whole number of steps.
    later = np.searchsorted(stamps, stamps + delta_secs - 1e-6)
    ok = later < len(stamps)
    later = np.minimum(later, len(stamps) - 1)
    ok &= stamps[later] - stamps <= 1.5 * delta_secs
    first, second = np.flatnonzero(ok), later[ok]
    error = relative_poses(
        relative_poses(truth[first], truth[second]), relative_poses(estimate[first], estimate[second])
    )
    return np.hypot(error[:, 0], error[:, 1]), np.abs(error[:, 2])


def evaluate_team(
    outdir: PathLike,
    truthdir: PathLike,
    *,
    tolerance_secs: float = 1e-3,
    delta_secs: float = 1.0,
    write_outputs: bool = True,
) -> TeamEvaluation:
    """Score ``OUTDIR`` (of ``fleetslam team``) against ``TRUTHDIR`` (``<robot>.tum``
    and ``map.yaml``, or a team dataset folder with a ``truth/`` subfolder).

    With ``write_outputs``, writes ``OUTDIR/eval.json`` and, when the map was
    scored, ``OUTDIR/map_vs_truth.png``. Raises :class:`FormatError` for a
    malformed file (naming file, line and field) or an OUTDIR without
    ``trajectories/``, ``FileNotFoundError`` for a missing folder.
    """
    if not tolerance_secs >= 0:
        raise ValueError(f"tolerance_secs must be >= 0, got {tolerance_secs}")
    if not delta_secs > 0:
        raise ValueError(f"delta_secs must be > 0, got {delta_secs}")
    outdir = Path(outdir)
    if not outdir.is_dir():
        raise FileNotFoundError(2, "no such folder", str(outdir))
    trajectories_dir = outdir / "trajectories"
    if not trajectories_dir.is_dir():
        raise FormatError(trajectories_dir, "missing: not an output folder of `fleetslam team`")
    truthdir = resolve_truth_dir(truthdir)

    truth_paths = {p.stem: p for p in sorted(truthdir.glob("*.tum"))}
    estimate_paths = {p.stem: p for p in sorted(trajectories_dir.glob("*.tum"))}

    # 1. Match each truth scan to an estimated pose.
    matches = {}  # name -> (truth poses, estimated poses, stamps), matched rows only
    estimates = {}  # name -> every estimated pose, for the figure
    robots: Dict[str, RobotEvaluation] = {}
    for name, truth_path in truth_paths.items():
        truth_stamps, truth_poses = read_tum(truth_path)
        robot = RobotEvaluation(name, joined=name in estimate_paths, truth_scans=len(truth_stamps),
                                estimated_poses=0, matched=0)
        robots[name] = robot
        if not robot.joined:
            continue
        est_stamps, est_poses = read_tum(estimate_paths[name])
        estimates[name] = est_poses
        robot.estimated_poses = len(est_stamps)
        order = np.argsort(est_stamps, kind="stable")
        index, ok = match_stamps(est_stamps[order], truth_stamps, tolerance_secs)
        robot.matched = int(np.count_nonzero(ok))
        truth_order = np.argsort(truth_stamps[ok], kind="stable")
        matches[name] = (
            truth_poses[ok][truth_order],
            est_poses[order][index[ok]][truth_order],
            truth_stamps[ok][truth_order],
        )

    # 2. One alignment for the whole team: all matched positions together.
    truth_xy = np.concatenate([m[0][:, :2] for m in matches.values()] + [np.zeros((0, 2))])
    est_xy = np.concatenate([m[1][:, :2] for m in matches.values()] + [np.zeros((0, 2))])
    truth_from_estimate = fit_se2(est_xy, truth_xy) if len(truth_xy) >= 2 else None

    # 3. Per robot: ATE after the alignment, RPE (alignment-free).
    all_errors = []
    for name, (truth, estimate, stamps) in matches.items():
        robot = robots[name]
        if truth_from_estimate is not None and len(truth):
            aligned = apply_se2(truth_from_estimate, estimate)
            errors = np.hypot(aligned[:, 0] - truth[:, 0], aligned[:, 1] - truth[:, 1])
            all_errors.append(errors)
            robot.ate_rmse_m = _rms(errors)
            robot.ate_mean_m = float(np.mean(errors))
            robot.ate_max_m = float(np.max(errors))
            robot.heading_rmse_rad = _rms(wrap_angle(aligned[:, 2] - truth[:, 2]))
        translation, rotation = _rpe(truth, estimate, stamps, delta_secs)
        robot.rpe_pairs = len(translation)
        if len(translation):
            robot.rpe_translation_mean_m = float(np.mean(translation))
            robot.rpe_translation_rmse_m = _rms(translation)
            robot.rpe_rotation_mean_rad = float(np.mean(rotation))
            robot.rpe_rotation_rmse_rad = _rms(rotation)

    result = TeamEvaluation(
        robots=robots,
        truth_from_estimate=truth_from_estimate,
        aligned_positions=len(truth_xy),
        tolerance_secs=float(tolerance_secs),
        delta_secs=float(delta_secs),
        trajectories_without_truth=sorted(set(estimate_paths) - set(truth_paths)),
        team_ate_rmse_m=_rms(np.concatenate(all_errors)) if all_errors else math.nan,
    )

    # 4. The map, on the truth grid, through the same alignment.
    estimate_map_path, truth_map_path = outdir / "map.yaml", truthdir / "map.yaml"
    estimate_occupied = None
    if truth_from_estimate is None:
        result.map_note = "fewer than 2 matched positions: no alignment"
    elif not estimate_map_path.is_file():
        result.map_note = f"{estimate_map_path} is missing"
    elif not truth_map_path.is_file():
        result.map_note = f"{truth_map_path} is missing"
    else:
        est_prob, est_resolution_m, est_origin = read_map(estimate_map_path)
        truth_prob, truth_resolution_m, truth_origin = read_map(truth_map_path)
        on_truth = resample_grid(est_prob, est_resolution_m, est_origin, truth_prob.shape,
                                 truth_resolution_m, truth_origin, truth_from_estimate)
        result.map = compare_maps(on_truth, truth_prob, truth_resolution_m)
        with np.errstate(invalid="ignore"):
            estimate_occupied = on_truth >= OCCUPIED_PROB

    if write_outputs:
        (outdir / EVAL_JSON).write_text(json.dumps(result.to_dict(), indent=2) + "\n", encoding="utf-8")
        if estimate_occupied is not None:
            from ..viz.team import plot_map_vs_truth, robot_colors

            paths = {name: apply_se2(truth_from_estimate, poses)[:, :2] for name, poses in estimates.items()}
            plot_map_vs_truth(
                outdir / FIGURE_PNG, truth_prob, truth_resolution_m, truth_origin, estimate_occupied, paths,
                title="estimated map (colour) over the true map (grey)", colors=robot_colors(list(robots)),
            )
    return result


__all__ = [
    "TeamEvaluation",
    "RobotEvaluation",
    "MapEvaluation",
    "evaluate_team",
    "fit_se2",
    "apply_se2",
    "resample_grid",
    "compare_maps",
    "dilate",
]
