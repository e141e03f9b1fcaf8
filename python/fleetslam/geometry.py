"""SE(2) poses (x, y, theta) in Python, once: on single poses or arrays of them
(``(..., 3)``). The engine's ``Pose2`` is the same algebra in Rust.

Frames in names, as in the engine: ``compose(a_from_b, b_from_c)`` is ``a_from_c``.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, b) -> np.ndarray:
    """``a * b``: a_from_c from a_from_b and b_from_c. The angles add, unwrapped."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     a[..., 2] + b[..., 2]], axis=-1)


def inverse(a) -> np.ndarray:
    """``a^-1``: b_from_a from a_from_b."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-(c * a[..., 0] + s * a[..., 1]), s * a[..., 0] - c * a[..., 1], -a[..., 2]], axis=-1)


def relative_poses(from_poses, to_poses) -> np.ndarray:
    """``from^-1 * to`` (the engine's ``between``), the angle wrapped."""
    a = np.asarray(from_poses, dtype=np.float64)
    b = np.asarray(to_poses, dtype=np.float64)
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    c = np.cos(a[..., 2])
    s = np.sin(a[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def apply_se2(transform, poses) -> np.ndarray:
    """``transform * pose`` for poses ``(N, 3)`` (angles wrapped), or positions ``(N, 2)``."""
    x, y, theta = (float(v) for v in transform)
    poses = np.asarray(poses, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    out = poses.copy()
    out[:, 0] = c * poses[:, 0] - s * poses[:, 1] + x
    out[:, 1] = s * poses[:, 0] + c * poses[:, 1] + y
    if poses.shape[1] > 2:
        out[:, 2] = wrap_angle(poses[:, 2] + theta)
    return out
