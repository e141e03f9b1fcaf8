"""Team figures in the look of :mod:`fleetslam.viz.maps`: the team map with every
robot's causal and acausal paths, the encounter diagram (the paper's Fig. 13),
the robots' own maps side by side (Fig. 14), and an estimated map over the true one.

Every robot keeps one colour in every figure: :func:`robot_colors` gives the
palette in natural name order (``robot2`` before ``robot10``). Pass the same
``colors`` mapping to figures that show different subsets of one team.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from ..io import PathLike
from .maps import (
    MAX_FIGURE_INCHES,
    MapPath,
    check_grid,
    check_paths,
    draw_paths,
    finish_axes,
    map_figure,
    map_rgb,
    plot_map,
    save_figure,
    save_map_figure,
    view_box,
)

# Okabe & Ito's colour-blind-safe palette; its vermillion is kept for estimated walls.
ROBOT_COLORS = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#000000", "#F0E442")
ESTIMATE_WALL_COLOR = "#D55E00"
TRUE_WALL_GREY = 0.45  # true occupied cells under an estimate: mid grey, not black
PATH_KINDS = ("causal", "acausal")
PATH_STYLES = {"causal": "-", "acausal": "--"}
OUTCOMES = ("joined", "ignored", "weighed", "unused")
MAX_ROW_INCHES = 16.0


def _natural_key(name: str):
    return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", name) if part]


def robot_colors(names: Sequence[str]) -> Dict[str, str]:
    """Robot name -> colour, by natural name order, cycling the palette."""
    ordered = sorted(set(names), key=_natural_key)
    return {name: ROBOT_COLORS[k % len(ROBOT_COLORS)] for k, name in enumerate(ordered)}


def plot_team_map(
    png_path: PathLike,
    prob: np.ndarray,
    resolution_m: float,
    origin_xy: Tuple[float, float],
    paths: Mapping[str, Sequence[Tuple[str, np.ndarray]]],
    *,
    title: Optional[str] = None,
    colors: Optional[Mapping[str, str]] = None,
    dpi: int = 150,
) -> Path:
    """The team map with each robot's paths: ``paths`` maps a robot name to a
    list of ``(kind, xy (K, 2))``, kind ``"causal"`` (solid) or ``"acausal"``
    (dashed). One colour per robot (:func:`robot_colors` unless ``colors``),
    one legend entry per robot and kind, real scale, scale bar."""
    colors = dict(colors) if colors is not None else robot_colors(list(paths))
    map_paths = []
    for name in sorted(paths, key=_natural_key):
        labelled = set()
        # Causal first, so each robot's solid line leads its legend entries.
        for kind, xy in sorted(paths[name], key=lambda item: item[0] != "causal"):
            if kind not in PATH_KINDS:
                raise ValueError(f"robot {name!r}: path kind must be causal or acausal, got {kind!r}")
            label = None
            if kind not in labelled:
                label = name if kind == "causal" else f"{name} (acausal)"
                labelled.add(kind)
            map_paths.append(MapPath(label, xy, color=colors.get(name, "#000000"), style=PATH_STYLES[kind]))
    return plot_map(png_path, prob, resolution_m, origin_xy, paths=map_paths, title=title, dpi=dpi)


def plot_map_vs_truth(
    png_path: PathLike,
    truth_prob: np.ndarray,
    resolution_m: float,
    origin_xy: Tuple[float, float],
    estimate_occupied: np.ndarray,
    paths: Mapping[str, np.ndarray],
    *,
    title: Optional[str] = None,
    colors: Optional[Mapping[str, str]] = None,
    dpi: int = 150,
) -> Path:
    """The true map in grey with the estimated occupied cells in colour
    (``estimate_occupied``: a boolean mask on the true grid) and the aligned
    estimated paths (robot name -> ``xy (K, 2)`` in the truth frame)."""
    truth_prob, resolution_m, origin_xy = check_grid(truth_prob, resolution_m, origin_xy)
    estimate_occupied = np.asarray(estimate_occupied, dtype=bool)
    if estimate_occupied.shape != truth_prob.shape:
        raise ValueError(f"estimate_occupied must have shape {truth_prob.shape}, got {estimate_occupied.shape}")
    colors = dict(colors) if colors is not None else robot_colors(list(paths))
    names = sorted(paths, key=_natural_key)
    map_paths = [MapPath(name, paths[name], color=colors.get(name, "#000000")) for name in names]
    path_arrays = check_paths(map_paths)

    # Known truth cells lightened so black becomes mid grey; unknown stays as it is.
    rgb = map_rgb(truth_prob)
    known = ~np.isnan(truth_prob)
    rgb[known] = 1.0 - (1.0 - TRUE_WALL_GREY) * (1.0 - rgb[known])
    rgb[estimate_occupied] = to_rgb(ESTIMATE_WALL_COLOR)
    # The view covers the truth and the estimate's walls wherever they fall.
    view_prob = np.where(estimate_occupied, 1.0, truth_prob).astype(np.float32)
    box = view_box(view_prob, resolution_m, origin_xy, path_arrays)

    fig, ax = map_figure(box, title, dpi)
    handles = draw_paths(ax, map_paths, path_arrays)
    finish_axes(ax, box, title)
    handles = [
        Patch(facecolor=(TRUE_WALL_GREY,) * 3, label="true walls"),
        Patch(facecolor=ESTIMATE_WALL_COLOR, label="estimated walls"),
    ] + handles
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    return save_map_figure(fig, png_path, dpi, [(ax, view_prob, resolution_m, origin_xy, box, rgb)])


def plot_robot_maps(
    png_path: PathLike,
    maps: Sequence[Tuple[str, np.ndarray, float, Tuple[float, float], np.ndarray]],
    *,
    title: Optional[str] = None,
    colors: Optional[Mapping[str, str]] = None,
    dpi: int = 150,
) -> Path:
    """Several robots' own maps side by side at one common scale (the paper's
    Fig. 14): ``maps`` is a list of ``(name, prob, resolution_m, origin_xy,
    xy path (K, 2))``; each panel has its robot's path in its colour and a
    scale bar."""
    if not maps:
        raise ValueError("maps is empty: nothing to draw")
    colors = dict(colors) if colors is not None else robot_colors([m[0] for m in maps])
    panels = []
    for name, prob, resolution_m, origin_xy, xy in maps:
        prob, resolution_m, origin_xy = check_grid(prob, resolution_m, origin_xy)
        map_path = MapPath(None, xy, color=colors.get(name, "#000000"))
        path_arrays = check_paths([map_path])
        box = view_box(prob, resolution_m, origin_xy, path_arrays)
        panels.append((name, prob, resolution_m, origin_xy, map_path, path_arrays, box))

    spans_x = [p[6][1] - p[6][0] for p in panels]
    spans_y = [p[6][3] - p[6][2] for p in panels]
    inches_per_m = min(MAX_FIGURE_INCHES / max(spans_y), MAX_ROW_INCHES / sum(spans_x))
    fig_w = max(3.5, sum(spans_x) * inches_per_m + 1.0 * len(panels))
    fig_h = max(3.0, max(spans_y) * inches_per_m + (1.6 if title else 1.2))
    fig = Figure(figsize=(fig_w, fig_h), dpi=dpi)
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(1, len(panels), width_ratios=spans_x)
    grids = []
    for k, (name, prob, resolution_m, origin_xy, map_path, path_arrays, box) in enumerate(panels):
        ax = fig.add_subplot(grid[0, k])
        draw_paths(ax, [map_path], path_arrays)
        finish_axes(ax, box, name)
        if k:
            ax.set_ylabel("")
        grids.append((ax, prob, resolution_m, origin_xy, box, None))
    if title:
        fig.suptitle(title)
    return save_map_figure(fig, png_path, dpi, grids)


def plot_encounter_diagram(
    png_path: PathLike,
    robots: Sequence[Mapping[str, object]],
    encounters: Sequence[Mapping[str, object]],
    *,
    title: Optional[str] = None,
    colors: Optional[Mapping[str, str]] = None,
    dpi: int = 150,
) -> Path:
    """The encounter diagram (the paper's Fig. 13).

    ``robots``: dicts ``{"name", "first_stamp", "last_stamp", "in_map": [(t0,
    t1, kind), ...]}``, one line each (top to bottom in the given order) over
    its data's time span, with the spans whose data entered the map as thick
    bars (causal solid, acausal hatched and lighter). ``encounters``: dicts
    ``{"stamp", "observer", "observed", "outcome"}``, outcome joined, ignored
    or unused, each a vertical line between the two robots' lines; the
    encounters that joined a robot have filled circles. A join by map overlap
    (``"via": "overlap"``, the observer the robot whose scan lay nearest the
    match) is a dashed line with filled diamonds. Time is in seconds from the
    team's first stamp.
    """
    if not robots:
        raise ValueError("robots is empty: nothing to draw")
    names = [str(r["name"]) for r in robots]
    if len(set(names)) != len(names):
        raise ValueError(f"robot names repeat: {names}")
    colors = dict(colors) if colors is not None else robot_colors(names)
    row = {name: len(names) - 1 - k for k, name in enumerate(names)}
    t0 = min(float(r["first_stamp"]) for r in robots)

    fig = Figure(figsize=(9.0, 1.4 + 0.55 * len(names) + (0.3 if title else 0.0)), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    bar_height = 0.32
    for robot in robots:
        name = str(robot["name"])
        y, color = row[name], colors.get(name, "#000000")
        ax.plot([float(robot["first_stamp"]) - t0, float(robot["last_stamp"]) - t0], [y, y],
                "-", color=color, linewidth=1.2, zorder=2)
        for start, end, kind in robot.get("in_map", ()) or ():
            if kind not in PATH_KINDS:
                raise ValueError(f"robot {name!r}: in-map span kind must be causal or acausal, got {kind!r}")
            causal = kind == "causal"
            ax.broken_barh(
                [(float(start) - t0, float(end) - float(start))], (y - bar_height / 2, bar_height),
                facecolors=color, alpha=0.55 if causal else 0.25, hatch=None if causal else "///",
                edgecolor=color, linewidth=0.6, zorder=1,
            )

    # Each encounter a vertical line between its two robots, ends marked; drawn one
    # collection per outcome (an hour's team has thousands of encounters).
    segments: Dict[str, List[Tuple[Tuple[float, float], Tuple[float, float]]]] = {outcome: [] for outcome in OUTCOMES}
    overlaps: List[Tuple[Tuple[float, float], Tuple[float, float]]] = []
    for encounter in encounters:
        observer, observed = str(encounter["observer"]), str(encounter["observed"])
        outcome = str(encounter["outcome"])
        for who in (observer, observed):
            if who not in row:
                raise ValueError(f"encounter at {encounter['stamp']}: robot {who!r} is not in robots")
        if outcome not in OUTCOMES:
            raise ValueError(f"encounter at {encounter['stamp']}: outcome must be one of {OUTCOMES}, got {outcome!r}")
        x = float(encounter["stamp"]) - t0
        line = ((x, row[observer]), (x, row[observed]))
        (overlaps if encounter.get("via") == "overlap" else segments[outcome]).append(line)
    for outcome, lines in segments.items():
        if not lines:
            continue
        joined = outcome == "joined"
        style = {"joined": ("solid", "black", 1.4), "ignored": ("solid", "0.45", 0.8), "weighed": ("solid", "#0072B2", 0.8),
                 "unused": ("dotted", "0.45", 0.8)}[outcome]
        on_top = 0.5 if joined else 0.0  # the joins over the rest
        ax.add_collection(LineCollection(lines, linestyles=style[0], colors=style[1], linewidths=style[2], zorder=3 + on_top))
        ends = np.asarray(lines, dtype=float).reshape(-1, 2)
        ax.plot(ends[:, 0], ends[:, 1], "o", markersize=7 if joined else 4,
                markerfacecolor="0.35" if joined else "white", markeredgecolor=style[1],
                markeredgewidth=0.9, linestyle="none", zorder=4 + on_top)

    if overlaps:
        ax.add_collection(LineCollection(overlaps, linestyles="dashed", colors="#D55E00", linewidths=1.4, zorder=3.5))
        ends = np.asarray(overlaps, dtype=float).reshape(-1, 2)
        ax.plot(ends[:, 0], ends[:, 1], "D", markersize=6, markerfacecolor="#D55E00", markeredgecolor="#D55E00",
                linestyle="none", zorder=4.5)

    ax.set_yticks([row[name] for name in names])
    ax.set_yticklabels(names)
    ax.set_ylim(-0.7, len(names) - 0.3)
    ax.set_xlabel("time [s]")
    ax.tick_params(labelsize=8)
    ax.grid(axis="x", color="0.9", linewidth=0.6)
    ax.set_axisbelow(True)
    if title:
        ax.set_title(title)
    grey = (0.4, 0.4, 0.4)
    legend = [
        Patch(facecolor=grey, alpha=0.55, label="in map (causal)"),
        Patch(facecolor=grey, alpha=0.25, hatch="///", label="in map (acausal)"),
        Line2D([], [], color="black", linewidth=1.4, marker="o", markersize=7, markerfacecolor="0.35", label="encounter: joined"),
        Line2D([], [], color="0.45", linewidth=0.8, marker="o", markersize=4, markerfacecolor="white", label="ignored"),
        Line2D([], [], color="0.45", linewidth=0.8, linestyle=":", marker="o", markersize=4, markerfacecolor="white", label="unused"),
    ]
    if overlaps:
        legend.append(Line2D([], [], color="#D55E00", linewidth=1.4, linestyle="--", marker="D", markersize=6,
                             markerfacecolor="#D55E00", label="joined by map overlap"))
    if any(str(e["outcome"]) == "weighed" for e in encounters):
        legend.append(Line2D([], [], color="#0072B2", linewidth=0.8, marker="o", markersize=4, markerfacecolor="white",
                             label="weighed the particles"))
    ax.legend(handles=legend, loc="upper center", bbox_to_anchor=(0.5, -0.32 if len(names) < 4 else -0.18),
              ncol=len(legend), fontsize=7, frameon=False)
    return save_figure(fig, png_path, dpi)


__all__ = [
    "ROBOT_COLORS",
    "robot_colors",
    "plot_team_map",
    "plot_map_vs_truth",
    "plot_robot_maps",
    "plot_encounter_diagram",
]
