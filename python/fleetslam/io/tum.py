"""TUM trajectory files: one ``t x y z qx qy qz qw`` line per pose.

2D poses ``(x, y, theta)`` are written with ``z = 0`` and the quaternion of a
rotation by ``theta`` about the z axis.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Tuple

import numpy as np

from .errors import FormatError, PathLike, number_rows

TUM_HEADER = "timestamp x y z qx qy qz qw"
TUM_FIELDS = ("timestamp", "x", "y", "z", "qx", "qy", "qz", "qw")
TUM_ROWS_PER_WRITE = 10_000


def write_tum(path: PathLike, stamps_secs: np.ndarray, poses: np.ndarray) -> Path:
    """Write 2D poses ``(N, 3)`` of ``x, y, theta`` at ``stamps_secs`` ``(N,)``.

    Stamps and coordinates get six decimals (microseconds on 1e9-second Unix
    stamps), quaternion components nine. Parent folders are created.
    Returns the path written.
    """
    stamps_secs = np.asarray(stamps_secs, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    if stamps_secs.ndim != 1:
        raise ValueError(f"stamps_secs must have shape (N,), got {stamps_secs.shape}")
    if poses.shape != (stamps_secs.shape[0], 3):
        raise ValueError(
            f"poses must have shape ({stamps_secs.shape[0]}, 3) to match stamps_secs, "
            f"got {poses.shape}"
        )
    half_theta = 0.5 * poses[:, 2]
    zeros = np.zeros_like(stamps_secs)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(f"# {TUM_HEADER}\n")
        if len(stamps_secs):
            table = np.column_stack(
                [stamps_secs, poses[:, 0], poses[:, 1], zeros, zeros, zeros,
                 np.sin(half_theta), np.cos(half_theta)]
            )
            # The lines np.savetxt writes, formatted by one % per block of rows, not
            # one per row (a team's hour is 70,000 lines).
            row = " ".join(["%.6f"] * 4 + ["%.9f"] * 4) + "\n"
            for start in range(0, len(table), TUM_ROWS_PER_WRITE):
                block = table[start:start + TUM_ROWS_PER_WRITE]
                f.write((row * len(block)) % tuple(block.ravel().tolist()))
    return path


def read_tum(path: PathLike) -> Tuple[np.ndarray, np.ndarray]:
    """Read a TUM file into ``(stamps_secs (N,), poses (N, 3) of x, y, theta)``.

    Lines starting with ``#`` and blank lines are skipped. The yaw is taken
    from the full quaternion (it need not be a pure z rotation nor unit
    length); z, roll and pitch are dropped. Raises :class:`FormatError`
    naming the file, line and field of a bad line.
    """
    stamps = []
    rows = []
    for line_no, values in number_rows(path, TUM_FIELDS):
        t, x, y, _z, qx, qy, qz, qw = values
        norm2 = qx * qx + qy * qy + qz * qz + qw * qw
        if norm2 < 1e-12:
            raise FormatError(path, "quaternion has zero length", line_no, "qx qy qz qw")
        # yaw (z of a z-y-x Euler decomposition); both arguments scale with
        # |q|^2, so non-unit quaternions give the right angle too.
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), qw * qw + qx * qx - qy * qy - qz * qz)
        stamps.append(t)
        rows.append((x, y, yaw))
    stamps_secs = np.asarray(stamps, dtype=np.float64)
    poses = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    return stamps_secs, poses


__all__ = ["read_tum", "write_tum", "TUM_HEADER"]
