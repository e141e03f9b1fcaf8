"""The drift figure, like the paper's Fig. 9: the error of the pose change over short
intervals, for raw odometry and for laser-stabilized odometry, against the SLAM
result."""

from __future__ import annotations

from pathlib import Path
from typing import Dict

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..evaluation.drift import interval_errors
from ..io import PathLike
from .maps import PATH_COLORS


def plot_drift(
    png_path: PathLike,
    stamps_secs: np.ndarray,
    reference: np.ndarray,
    estimates: Dict[str, np.ndarray],
    *,
    interval_secs: float = 2.0,
    title: str = "",
    dpi: int = 150,
) -> Path:
    """Scatter of translational error (x against y) and rotational error per interval,
    one colour per estimate; returns the PNG's path."""
    fig = Figure(figsize=(10, 4.6))
    FigureCanvasAgg(fig)
    ax_xy, ax_rot = fig.subplots(1, 2)
    for k, (name, poses) in enumerate(estimates.items()):
        e = interval_errors(stamps_secs, reference, poses, interval_secs)
        if not len(e):
            continue
        color = PATH_COLORS[k % len(PATH_COLORS)]
        trans = np.hypot(e[:, 0], e[:, 1])
        rot_deg = np.degrees(e[:, 2])
        label = f"{name}: {trans.mean():.3f} m, {np.abs(rot_deg).mean():.2f}° mean"
        ax_xy.scatter(e[:, 0], e[:, 1], s=3, alpha=0.4, color=color, label=label, linewidths=0)
        ax_rot.scatter(np.arange(len(rot_deg)), rot_deg, s=3, alpha=0.4, color=color, label=name, linewidths=0)
    ax_xy.set_xlabel("error along the robot's heading [m]")
    ax_xy.set_ylabel("error across [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.axhline(0, color="0.7", lw=0.5)
    ax_xy.axvline(0, color="0.7", lw=0.5)
    ax_xy.legend(loc="upper right", fontsize=8, markerscale=4)
    ax_xy.set_title(f"translation error over {interval_secs:g} s intervals", fontsize=10)
    ax_rot.set_xlabel("interval (in time order)")
    ax_rot.set_ylabel("rotation error [°]")
    ax_rot.axhline(0, color="0.7", lw=0.5)
    ax_rot.set_title(f"rotation error over {interval_secs:g} s intervals", fontsize=10)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=dpi)
    return png_path
