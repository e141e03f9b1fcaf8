"""The SLAM benchmark metric of Kümmerle et al., "On measuring the accuracy of
SLAM algorithms", Autonomous Robots 27(4), 2009.

A relation ``t1 t2 x y z roll pitch yaw`` is the pose of the scan taken at
``t2`` in the frame of the scan taken at ``t1``. For each one,
``delta = pose(t1)^-1 (+) pose(t2)`` from the estimated trajectory and
``eps = delta*^-1 (+) delta`` against the relation ``delta*``; the scores are
the mean and standard deviation of ``|translation(eps)|`` in metres and
``|rotation(eps)|`` in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from ..geometry import relative_poses
from ..io import FormatError, PathLike, number_rows
from ..io.tum import read_tum

RELATION_FIELDS = ("t1", "t2", "x", "y", "z", "roll", "pitch", "yaw")
#: Default bins of :meth:`RelationResult.by_span` (seconds between a relation's scans):
#: under 5 s the scans overlap; from 100 s on the robot has come back (a loop).
SPAN_EDGES_SECS = (5.0, 100.0)
MAX_UNMATCHED_EXAMPLES = 10


@dataclass(eq=False)
class RelationResult:
    """Scores of a trajectory against a relation file.

    Means and standard deviations are over the matched relations only; the
    standard deviations are population ones (numpy's default, ``ddof=0``), as
    in the benchmark's tables. With no relation matched they are NaN.
    """

    translation_mean_m: float
    translation_std_m: float
    rotation_mean_deg: float
    rotation_std_deg: float
    matched: int
    total: int
    unmatched_stamps: List[float] = field(default_factory=list)
    """Up to ten relation stamps (sorted) with no trajectory pose near them."""
    translation_errors_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``|translation(eps)|`` per matched relation, in file order."""
    rotation_errors_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``|rotation(eps)|`` per matched relation, in file order."""
    spans_secs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """``t2 - t1`` per matched relation, in file order."""

    def by_span(self, edges_secs: Tuple[float, ...] = SPAN_EDGES_SECS) -> List[Dict[str, object]]:
        """The translational error split by how far apart in time a relation's two
        scans are (``|t2 - t1|``): below the first edge the scans overlap (local
        accuracy); past the last the robot came back (loop closing). One row per
        bin: ``from_secs``, ``to_secs`` (None: no bound), ``relations``,
        ``translation_mean_m`` (None when empty) and ``share_of_mean_m``, the bin's
        part of the overall mean (the rows' shares sum to it)."""
        bounds = [0.0, *edges_secs, math.inf]
        spans = np.abs(self.spans_secs)
        errors = self.translation_errors_m
        rows = []
        for low, high in zip(bounds[:-1], bounds[1:]):
            inside = (spans >= low) & (spans < high)
            n = int(np.count_nonzero(inside))
            rows.append({
                "from_secs": float(low),
                "to_secs": None if math.isinf(high) else float(high),
                "relations": n,
                "translation_mean_m": float(np.mean(errors[inside])) if n else None,
                "share_of_mean_m": float(np.sum(errors[inside]) / len(errors)) if len(errors) else None,
            })
        return rows

    def span_table(self, edges_secs: Tuple[float, ...] = SPAN_EDGES_SECS) -> str:
        """:meth:`by_span` as lines of text."""
        lines = []
        for row in self.by_span(edges_secs):
            to = "" if row["to_secs"] is None else f"{row['to_secs']:g}"
            label = f"t2 - t1 {row['from_secs']:g}-{to} s" if to else f"t2 - t1 >= {row['from_secs']:g} s"
            if row["relations"]:
                lines.append(f"  {label}: {row['relations']} relations, translational {row['translation_mean_m']:.3f} m, "
                             f"{row['share_of_mean_m']:.3f} m of the mean")
            else:
                lines.append(f"  {label}: no relations")
        return "\n".join(lines)

    def to_dict(self) -> Dict[str, object]:
        """The scalar fields, JSON-ready (NaN becomes None)."""

        def clean(value: float) -> Optional[float]:
            return None if not math.isfinite(value) else float(value)

        return {
            "translation_mean_m": clean(self.translation_mean_m),
            "translation_std_m": clean(self.translation_std_m),
            "rotation_mean_deg": clean(self.rotation_mean_deg),
            "rotation_std_deg": clean(self.rotation_std_deg),
            "matched": int(self.matched),
            "total": int(self.total),
            "unmatched_stamps": [float(t) for t in self.unmatched_stamps],
        }

    def summary(self) -> str:
        """One line, e.g. ``translational 0.044 ± 0.039 m, rotational 1.91 ± 1.67°,
        2984/2984 relations matched``."""
        text = (
            f"translational {self.translation_mean_m:.3f} ± {self.translation_std_m:.3f} m, "
            f"rotational {self.rotation_mean_deg:.2f} ± {self.rotation_std_deg:.2f}°, "
            f"{self.matched}/{self.total} relations matched"
        )
        if self.unmatched_stamps:
            examples = ", ".join(f"{t:.6f}" for t in self.unmatched_stamps[:3])
            text += f" (no pose at e.g. {examples})"
        return text


def load_relations(path: PathLike) -> np.ndarray:
    """Read a relation file into an ``(M, 5)`` array of ``t1, t2, x, y, yaw``.

    Lines are ``t1 t2 x y z roll pitch yaw``; ``#`` comments and blank lines
    are skipped; z, roll and pitch are dropped. Raises :class:`FormatError`
    naming the file, line and field of a bad line.
    """
    rows = [(v[0], v[1], v[2], v[3], v[7]) for _, v in number_rows(path, RELATION_FIELDS)]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 5)


def match_stamps(
    stamps_secs: np.ndarray, queries_secs: np.ndarray, tolerance_secs: float
) -> Tuple[np.ndarray, np.ndarray]:
    """Index of the nearest of the *sorted* ``stamps_secs`` for each query, and
    whether it lies within ``tolerance_secs``."""
    stamps_secs = np.asarray(stamps_secs, dtype=np.float64)
    queries_secs = np.asarray(queries_secs, dtype=np.float64)
    if len(stamps_secs) == 0:
        return np.zeros(queries_secs.shape, dtype=np.intp), np.zeros(queries_secs.shape, dtype=bool)
    right = np.searchsorted(stamps_secs, queries_secs)
    right = np.clip(right, 0, len(stamps_secs) - 1)
    left = np.clip(right - 1, 0, len(stamps_secs) - 1)
    # Differences of two float64 Unix stamps are exact to ~1e-7 s, far below
    # any sensible tolerance, so 5- and 6-decimal stamps meet reliably.
    left_gap = np.abs(queries_secs - stamps_secs[left])
    right_gap = np.abs(stamps_secs[right] - queries_secs)
    nearest = np.where(left_gap <= right_gap, left, right)
    gap = np.minimum(left_gap, right_gap)
    return nearest, gap <= tolerance_secs


def evaluate_relations(
    stamps_secs: np.ndarray,
    poses: np.ndarray,
    relations: np.ndarray,
    tolerance_secs: float = 1e-3,
) -> RelationResult:
    """Score a trajectory ``(stamps_secs (N,), poses (N, 3))`` against
    ``relations`` ``(M, 5)`` of ``t1, t2, x, y, yaw`` (see :func:`load_relations`).

    Each relation stamp takes the trajectory pose with the nearest stamp,
    found by binary search, if it is within ``tolerance_secs``; relations
    with either end unmatched are left out of the scores and counted.
    Standard deviations are population ones (``ddof=0``).
    """
    stamps_secs = np.asarray(stamps_secs, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    relations = np.asarray(relations, dtype=np.float64)
    if stamps_secs.ndim != 1:
        raise ValueError(f"stamps_secs must have shape (N,), got {stamps_secs.shape}")
    if poses.shape != (len(stamps_secs), 3):
        raise ValueError(f"poses must have shape ({len(stamps_secs)}, 3), got {poses.shape}")
    relations = relations.reshape(-1, 5) if relations.size == 0 else relations
    if relations.ndim != 2 or relations.shape[1] != 5:
        raise ValueError(f"relations must have shape (M, 5) of t1, t2, x, y, yaw, got {relations.shape}")
    if not tolerance_secs >= 0:
        raise ValueError(f"tolerance_secs must be >= 0, got {tolerance_secs}")

    order = np.argsort(stamps_secs, kind="stable")
    stamps_sorted = stamps_secs[order]
    poses_sorted = poses[order]
    index1, ok1 = match_stamps(stamps_sorted, relations[:, 0], tolerance_secs)
    index2, ok2 = match_stamps(stamps_sorted, relations[:, 1], tolerance_secs)
    matched = ok1 & ok2

    unmatched = np.unique(np.concatenate([relations[~ok1, 0], relations[~ok2, 1]]))
    examples = [float(t) for t in unmatched[:MAX_UNMATCHED_EXAMPLES]]

    estimated = relative_poses(poses_sorted[index1[matched]], poses_sorted[index2[matched]])
    error = relative_poses(relations[matched][:, 2:5], estimated)
    translation_errors_m = np.hypot(error[:, 0], error[:, 1])
    rotation_errors_deg = np.degrees(np.abs(error[:, 2]))

    def stats(values: np.ndarray) -> Tuple[float, float]:
        if len(values) == 0:
            return math.nan, math.nan
        return float(np.mean(values)), float(np.std(values))

    t_mean, t_std = stats(translation_errors_m)
    r_mean, r_std = stats(rotation_errors_deg)
    return RelationResult(
        translation_mean_m=t_mean,
        translation_std_m=t_std,
        rotation_mean_deg=r_mean,
        rotation_std_deg=r_std,
        matched=int(np.count_nonzero(matched)),
        total=int(len(relations)),
        unmatched_stamps=examples,
        translation_errors_m=translation_errors_m,
        rotation_errors_deg=rotation_errors_deg,
        spans_secs=relations[matched][:, 1] - relations[matched][:, 0],
    )


def evaluate_relations_files(
    traj_path: PathLike, relations_path: PathLike, *, tolerance_secs: float = 1e-3
) -> RelationResult:
    """:func:`evaluate_relations` on a TUM trajectory file and a relation file."""
    stamps_secs, poses = read_tum(traj_path)
    relations = load_relations(relations_path)
    return evaluate_relations(stamps_secs, poses, relations, tolerance_secs)


__all__ = [
    "RelationResult",
    "load_relations",
    "evaluate_relations",
    "evaluate_relations_files",
    "match_stamps",
]
