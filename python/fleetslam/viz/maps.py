"""Map figures with one look: occupancy grid at real scale, paths, scale bar.

Figures are drawn on matplotlib's Agg canvas directly (no pyplot, no global
backend switch), so this works headless and leaves an interactive session's
backend alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
from matplotlib.artist import Artist
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

from ..io import GridBands, PathLike, as_bands
from ..io.mapfiles import BAND_ROWS

UNKNOWN_RGB = (0.80, 0.81, 0.83)  # light, slightly cool grey
PATH_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#17becf", "#e377c2", "#8c564b")
FREE_PROB = 0.196  # at or below: white (map_server's free threshold)
OCCUPIED_PROB = 0.65  # at or above: black (map_server's occupied threshold)
MARGIN_M = 1.0
MAX_FIGURE_INCHES = 9.0


@dataclass
class MapPath:
    """A path to draw: ``xy`` ``(K, 2)`` in world metres."""

    name: Optional[str]
    xy: np.ndarray
    color: Optional[str] = None
    style: str = "-"


def map_rgb(prob: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float image: free (``p <= FREE_PROB``) white, occupied
    (``p >= OCCUPIED_PROB``) black, a linear grey ramp between, unknown (NaN)
    light grey."""
    prob = np.asarray(prob, dtype=np.float32)
    grey = _grey(prob)
    rgb = np.repeat(grey[:, :, None], 3, axis=2)
    unknown = np.isnan(prob)
    rgb[unknown] = UNKNOWN_RGB
    return rgb


def map_rgba(prob: np.ndarray) -> np.ndarray:
    """:func:`map_rgb` as opaque 8-bit RGBA (``rgba_bytes(map_rgb(prob))``), made
    without the float RGB image: each cell one little-endian 32-bit number."""
    prob = np.asarray(prob, dtype=np.float32)
    grey = (np.nan_to_num(_grey(prob), copy=False) * np.float32(255.0) + np.float32(0.5)).astype("<u4")
    unknown = np.frombuffer(rgba_bytes(np.asarray([[UNKNOWN_RGB]], np.float32)).tobytes(), "<u4")[0]
    packed = np.where(np.isnan(prob), unknown, grey * np.uint32(0x010101) + np.uint32(0xFF000000)).astype("<u4", copy=False)
    return packed.view(np.uint8).reshape(prob.shape + (4,))


def _grey(prob: np.ndarray) -> np.ndarray:
    """The grey level of each cell: 1 free, 0 occupied, the ramp between; NaN stays NaN."""
    return np.clip((OCCUPIED_PROB - prob) / (OCCUPIED_PROB - FREE_PROB), 0.0, 1.0)


def nice_length(target: float) -> float:
    """The 1, 2 or 5 times a power of ten nearest below ``target`` (> 0)."""
    if not target > 0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(target))
    for step in (5.0, 2.0, 1.0):
        if step * power <= target:
            return step * power
    return power


def plot_map(
    png_path: PathLike,
    prob: Union[np.ndarray, GridBands],
    resolution_m: float,
    origin_xy: Tuple[float, float],
    *,
    paths: Sequence[MapPath] = (),
    title: Optional[str] = None,
    dpi: int = 150,
    rgb: Optional[np.ndarray] = None,
) -> Path:
    """Draw the grid ``prob[iy, ix]`` (project convention; an array or
    :class:`GridBands`, read a band at a time) and ``paths`` to a PNG.

    The view is cropped to the known cells and the paths plus a margin of
    ``MARGIN_M``; named paths get a legend; each path's start is marked with
    a circle. ``rgb`` (``(H, W, 3)``, same cells as ``prob``) is drawn instead
    of :func:`map_rgb` of ``prob`` when given; ``prob`` still sets the view.
    Parent folders are created. Returns the path written.
    """
    prob, resolution_m, origin_xy = check_grid(prob, resolution_m, origin_xy)
    if rgb is not None:
        rgb = np.asarray(rgb)
        if rgb.shape != prob.shape + (3,):
            raise ValueError(f"rgb must have shape {prob.shape + (3,)}, got {rgb.shape}")
    path_arrays = check_paths(paths)
    box = view_box(prob, resolution_m, origin_xy, path_arrays)
    fig, ax = map_figure(box, title, dpi)
    handles = draw_paths(ax, paths, path_arrays)
    finish_axes(ax, box, title)
    if handles:
        ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    return save_map_figure(fig, png_path, dpi, [(ax, prob, resolution_m, origin_xy, box, rgb)])


def save_map_figure(fig: Figure, png_path: PathLike, dpi: int, grids: Sequence[tuple]) -> Path:
    """Lay the figure out, draw each of ``grids`` (``(ax, prob, resolution_m,
    origin_xy, box, rgb)``, as :func:`draw_grid` takes them) into its axes, and write
    the PNG (:func:`save_figure`). The grids come last, at their laid-out axes' width
    in pixels: a floor's map is cut to that many blocks, so that a block is no
    smaller than a pixel."""
    fig.tight_layout()
    for ax, prob, resolution_m, origin_xy, box, rgb in grids:
        draw_grid(ax, prob, resolution_m, origin_xy, box, pixels_across=ax.get_window_extent().width, rgb=rgb)
    return save_figure(fig, png_path, dpi, laid_out=True)


def map_figure(box: Tuple[float, float, float, float], title: Optional[str], dpi: int):
    """A figure with one axes sized for ``box`` at real scale (the larger side
    ``MAX_FIGURE_INCHES``); returns ``(fig, ax)``."""
    x_lo, x_hi, y_lo, y_hi = box
    span_x, span_y = x_hi - x_lo, y_hi - y_lo
    scale = MAX_FIGURE_INCHES / max(span_x, span_y)
    fig_w = max(3.5, span_x * scale + 1.2)
    fig_h = max(3.0, span_y * scale + (1.3 if title else 1.0))
    fig = Figure(figsize=(fig_w, fig_h), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def check_grid(
    prob: Union[np.ndarray, GridBands], resolution_m: float, origin_xy: Tuple[float, float]
) -> Tuple[Union[np.ndarray, GridBands], float, Tuple[float, float]]:
    """The grid as float32 (bands as they are), the resolution as a float, the
    origin as floats; ``ValueError`` for a grid that is not 2D or a resolution that
    is not positive."""
    if not isinstance(prob, GridBands):
        prob = np.asarray(prob, dtype=np.float32)
    if len(prob.shape) != 2:
        raise ValueError(f"prob must be 2D prob[iy, ix], got shape {prob.shape}")
    resolution_m = float(resolution_m)
    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise ValueError(f"resolution_m must be a positive number, got {resolution_m}")
    origin_x, origin_y = (float(v) for v in origin_xy)
    return prob, resolution_m, (origin_x, origin_y)


def check_paths(paths: Sequence[MapPath]) -> List[np.ndarray]:
    """Each path's ``xy`` as a float array; ``ValueError`` unless ``(K, 2)``."""
    arrays = []
    for item in paths:
        xy = np.asarray(item.xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"path {item.name!r}: xy must have shape (K, 2), got {xy.shape}")
        arrays.append(xy)
    return arrays


def view_box(
    prob: Union[np.ndarray, GridBands],
    resolution_m: float,
    origin_xy: Tuple[float, float],
    path_arrays: Sequence[np.ndarray] = (),
) -> Tuple[float, float, float, float]:
    """``(x_lo, x_hi, y_lo, y_hi)`` in metres: the known cells and the paths,
    plus a margin of ``MARGIN_M`` (or 3 % of the larger span)."""
    origin_x, origin_y = origin_xy
    height, width = prob.shape
    x_lo, x_hi, y_lo, y_hi = math.inf, -math.inf, math.inf, -math.inf
    box = as_bands(prob).known_box if height and width else None
    if box is not None:
        ix0, ix1, iy0, iy1 = box
        x_lo, x_hi = origin_x + ix0 * resolution_m, origin_x + ix1 * resolution_m
        y_lo, y_hi = origin_y + iy0 * resolution_m, origin_y + iy1 * resolution_m
    for xy in path_arrays:
        finite = xy[np.isfinite(xy).all(axis=1)]
        if len(finite):
            x_lo, x_hi = min(x_lo, finite[:, 0].min()), max(x_hi, finite[:, 0].max())
            y_lo, y_hi = min(y_lo, finite[:, 1].min()), max(y_hi, finite[:, 1].max())
    if not math.isfinite(x_lo):  # nothing known: the whole grid
        x_lo, x_hi = origin_x, origin_x + max(width, 1) * resolution_m
        y_lo, y_hi = origin_y, origin_y + max(height, 1) * resolution_m
    margin = max(MARGIN_M, 0.03 * max(x_hi - x_lo, y_hi - y_lo))
    return x_lo - margin, x_hi + margin, y_lo - margin, y_hi + margin


def draw_grid(
    ax,
    prob: Union[np.ndarray, GridBands],
    resolution_m: float,
    origin_xy: Tuple[float, float],
    box: Tuple[float, float, float, float],
    pixels_across: float,
    rgb: Optional[np.ndarray] = None,
) -> None:
    """Draw the cells of ``prob`` (or of ``rgb``, the same cells) in ``box``;
    the background is the unknown colour. Cut to blocks, a block with a wall of
    ``prob`` is drawn in its walls' colour."""
    origin_x, origin_y = origin_xy
    x_lo, x_hi, y_lo, y_hi = box
    grid = as_bands(prob)
    height, width = grid.shape
    ax.set_facecolor(UNKNOWN_RGB)
    # Only the cells in view are drawn.
    ix0 = max(0, int(math.floor((x_lo - origin_x) / resolution_m)))
    ix1 = min(width, int(math.ceil((x_hi - origin_x) / resolution_m)))
    iy0 = max(0, int(math.floor((y_lo - origin_y) / resolution_m)))
    iy1 = min(height, int(math.ceil((y_hi - origin_y) / resolution_m)))
    if ix1 <= ix0 or iy1 <= iy0:
        return
    # A map of more cells across than the picture has pixels (a building's floor) is
    # cut to blocks of no more than one a pixel first: the full grid would take
    # gigabytes in the float RGB image, for no more detail.
    step = max(1, math.ceil((ix1 - ix0) / max(pixels_across, 1.0)))
    if step > 1:
        ix1 = ix0 + -(-(ix1 - ix0) // step) * step
        iy1 = iy0 + -(-(iy1 - iy0) // step) * step
    if rgb is None and step == 1:
        rgba = map_rgba(grid.rows(iy0, iy1)[:, ix0:ix1])
    elif rgb is None:
        rgba = rgba_bytes(block_mean_rgb(grid, step, (ix0, ix1, iy0, iy1)))
    else:
        wall = grid.rows(iy0, iy1)[:, ix0:ix1] >= OCCUPIED_PROB if step > 1 else None
        rgba = rgba_bytes(block_mean(rgb[iy0:iy1, ix0:ix1], step, wall))
    ax.add_artist(
        CellImage(
            rgba,
            (
                origin_x + ix0 * resolution_m,
                origin_x + ix1 * resolution_m,
                origin_y + iy0 * resolution_m,
                origin_y + iy1 * resolution_m,
            ),
        )
    )


def rgba_bytes(rgb: np.ndarray) -> np.ndarray:
    """An ``(H, W, 3)`` float image in [0, 1] as opaque 8-bit RGBA."""
    rgba = np.full(rgb.shape[:2] + (4,), 255, np.uint8)
    rgba[:, :, :3] = np.clip(rgb, 0.0, 1.0, dtype=np.float32) * np.float32(255.0) + np.float32(0.5)
    return rgba


class CellImage(Artist):
    """A grid's cells as pixels: each pixel of the axes takes the colour of the cell
    (or block of cells) under its centre, and goes to the renderer as it is.

    It is the picture of ``imshow(..., interpolation="nearest")``, pixel for pixel
    (``test_viz.py``), without matplotlib's resampler, which turns the image into
    float RGBA at the picture's size and back: for Intel's map that was a quarter of
    the picture's time. ``draw_grid`` cuts a map wider than its ``pixels_across``
    (the laid-out axes' width) to blocks first, so a cell or block is no smaller than
    a pixel and the nearest one is all the filter a pixel needs.
    """

    zorder = 0

    def __init__(self, rgba: np.ndarray, extent: Tuple[float, float, float, float]):
        super().__init__()
        self.set_in_layout(False)
        self.rgba = np.ascontiguousarray(rgba, dtype=np.uint8)  # (rows, cols, 4), row 0 at the bottom (y up)
        self.extent = extent  # (x_lo, x_hi, y_lo, y_hi) in data units

    def draw(self, renderer) -> None:
        if not self.get_visible() or self.axes is None:
            return
        x_lo, x_hi, y_lo, y_hi = self.extent
        (px_lo, py_lo), (px_hi, py_hi) = self.axes.transData.transform([(x_lo, y_lo), (x_hi, y_hi)])
        clip = self.axes.bbox
        # The whole pixels inside both the image and the axes.
        ix0, ix1 = math.ceil(max(px_lo, clip.x0) - 0.5), math.floor(min(px_hi, clip.x1) + 0.5)
        iy0, iy1 = math.ceil(max(py_lo, clip.y0) - 0.5), math.floor(min(py_hi, clip.y1) + 0.5)
        if ix1 <= ix0 or iy1 <= iy0 or px_hi <= px_lo or py_hi <= py_lo:
            return
        rows, cols = self.rgba.shape[:2]
        # The cell under each pixel's centre (Agg takes the rows bottom up, as they are).
        col = ((np.arange(ix0, ix1) + 0.5 - px_lo) * (cols / (px_hi - px_lo))).astype(np.intp)
        row = ((np.arange(iy0, iy1) + 0.5 - py_lo) * (rows / (py_hi - py_lo))).astype(np.intp)
        # A pixel as one 32-bit number: a gather of numbers, not of 4-byte rows.
        packed = self.rgba.view(np.uint32).reshape(rows, cols)
        picked = np.take(packed[np.clip(row, 0, rows - 1)], np.clip(col, 0, cols - 1), axis=1)
        pixels = np.ascontiguousarray(picked).view(np.uint8).reshape(picked.shape + (4,))
        gc = renderer.new_gc()
        gc.set_clip_rectangle(clip)
        renderer.draw_image(gc, ix0, iy0, pixels)
        gc.restore()
        self.stale = False


def _blocks(a: np.ndarray, step: int, fill) -> np.ndarray:
    """``a`` (``(H, W)`` or ``(H, W, 3)``) padded with ``fill`` (a value, or a
    colour) to whole ``step`` × ``step`` blocks, shaped ``(rows, step, cols, step, ...)``."""
    height, width = a.shape[:2]
    rows, cols = -(-height // step), -(-width // step)
    padded = np.empty((rows * step, cols * step) + a.shape[2:], dtype=np.float32)
    padded[...] = fill
    padded[:height, :width] = a
    return padded.reshape((rows, step, cols, step) + a.shape[2:])


def block_mean_rgb(
    prob: Union[np.ndarray, GridBands], step: int, cells: Optional[Tuple[int, int, int, int]] = None
) -> np.ndarray:
    """:func:`map_rgb` of ``prob`` (or of its ``cells``, ``(ix0, ix1, iy0, iy1)``,
    exclusive ends) over ``step`` × ``step`` blocks, a band of rows at a time,
    without the full-size float image: a block with an occupied cell is black, so
    that walls stay drawn; any other is the mean colour of its cells (the box filter
    of an antialiased picture). Cells past the grid's edge are unknown."""
    grid = as_bands(prob)
    ix0, ix1, iy0, iy1 = cells or (0, grid.shape[1], 0, grid.shape[0])
    iy1, ix1 = min(iy1, grid.shape[0]), min(ix1, grid.shape[1])
    band = step * max(1, 64 // step)  # a few MB of temporaries a band
    out = np.empty((-(-(iy1 - iy0) // step), -(-(ix1 - ix0) // step), 3), dtype=np.float32)
    for first, rows in grid.bands(iy0, iy1, band):
        rgb = _block_mean_rgb(np.asarray(rows[:, ix0:ix1], dtype=np.float32), step)
        out[(first - iy0) // step : (first - iy0) // step + len(rgb)] = rgb
    return out


def _block_mean_rgb(prob: np.ndarray, step: int) -> np.ndarray:
    blocks = _blocks(prob, step, np.nan)
    wall = (blocks >= OCCUPIED_PROB).any(axis=(1, 3))
    grey = _grey(blocks)
    del blocks
    known_count = (~np.isnan(grey)).sum(axis=(1, 3))
    known_share = known_count / (step * step)
    mean_known = np.nan_to_num(grey, copy=False).sum(axis=(1, 3)) / np.maximum(known_count, 1)
    rgb = (known_share * mean_known)[:, :, None] + (1.0 - known_share)[:, :, None] * np.asarray(UNKNOWN_RGB, np.float32)
    rgb[wall] = 0.0
    return rgb


def block_mean(rgb: np.ndarray, step: int, wall: Optional[np.ndarray] = None) -> np.ndarray:
    """An ``(H, W, 3)`` image averaged over ``step`` × ``step`` blocks; past its
    edge, the unknown colour. With ``wall`` (``(H, W)`` bools), a block with a wall
    cell takes the mean colour of its wall cells, so that walls stay drawn (as
    :func:`block_mean_rgb` keeps them black)."""
    if step <= 1:
        return rgb
    blocks = _blocks(rgb, step, UNKNOWN_RGB)
    mean = blocks.mean(axis=(1, 3))
    if wall is None:
        return mean
    walls = _blocks(wall, step, 0.0)  # 1.0 on a wall cell
    count = walls.sum(axis=(1, 3))
    wall_sum = (blocks * walls[..., None]).sum(axis=(1, 3))
    has_wall = count > 0
    mean[has_wall] = wall_sum[has_wall] / count[has_wall][:, None]
    return mean


def draw_paths(ax, paths: Sequence[MapPath], path_arrays: Sequence[np.ndarray]) -> list:
    """Draw each path with its start marked; return the lines of named paths
    (for a legend)."""
    handles = []
    for k, (item, xy) in enumerate(zip(paths, path_arrays)):
        if len(xy) == 0:
            continue
        color = item.color or PATH_COLORS[k % len(PATH_COLORS)]
        (line,) = ax.plot(
            xy[:, 0], xy[:, 1], item.style, color=color, linewidth=1.2, alpha=0.9,
            label=item.name or None, zorder=2,
        )
        ax.plot(
            xy[0, 0], xy[0, 1], "o", markersize=6, markerfacecolor=color,
            markeredgecolor="white", markeredgewidth=1.0, zorder=3,
        )
        if item.name:
            handles.append(line)
    return handles


def finish_axes(ax, box: Tuple[float, float, float, float], title: Optional[str] = None) -> None:
    """Limits, equal aspect (real scale), labels, title and the scale bar."""
    x_lo, x_hi, y_lo, y_hi = box
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.tick_params(labelsize=8)
    if title:
        ax.set_title(title)
    _scale_bar(ax, x_lo, x_hi, y_lo, y_hi)


def save_figure(fig: Figure, png_path: PathLike, dpi: int, laid_out: bool = False) -> Path:
    """Lay out (unless ``laid_out`` already), write the PNG (parent folders created),
    free the figure."""
    if not laid_out:
        fig.tight_layout()  # it draws the figure once to measure it
    # tight_layout leaves a placeholder layout engine behind, for which a draw would
    # lay the figure out once more.
    fig.set_layout_engine(None)
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.set_dpi(dpi)
    fig.canvas.draw()
    write_png(png_path, np.asarray(fig.canvas.buffer_rgba()), dpi)
    fig.clear()
    return png_path


#: zlib's level; matplotlib writes 6. Intel's map.png encodes in 0.045 s instead of 0.072, 14% larger.
PNG_COMPRESS_LEVEL = 3


def write_png(png_path: Path, rgba: np.ndarray, dpi: int) -> None:
    """An ``(H, W, 4)`` uint8 picture as a PNG: RGB when it is opaque (a quarter
    fewer bytes to compress than matplotlib's RGBA, the same picture)."""
    from PIL import Image  # matplotlib's own PNG writer

    image = Image.frombuffer("RGBA", (rgba.shape[1], rgba.shape[0]), np.ascontiguousarray(rgba), "raw", "RGBA", 0, 1)
    if bool((rgba[:, :, 3] == 255).all()):
        image = image.convert("RGB")
    image.save(png_path, format="png", dpi=(dpi, dpi), compress_level=PNG_COMPRESS_LEVEL)


def _scale_bar(ax, x_lo: float, x_hi: float, y_lo: float, y_hi: float) -> None:
    """A round-length bar, about a fifth of the view's width, lower left."""
    length = nice_length((x_hi - x_lo) / 5.0)
    label = f"{length:g} m" if length >= 1 else f"{length * 100:g} cm"
    bar = AnchoredSizeBar(
        ax.transData, length, label, loc="lower left", pad=0.4, borderpad=0.6, sep=3,
        color="black", frameon=True, size_vertical=0.008 * (y_hi - y_lo),
        fontproperties=FontProperties(size=8),
    )
    bar.patch.set_facecolor("white")
    bar.patch.set_edgecolor("none")
    bar.patch.set_alpha(0.8)
    bar.set_zorder(5)
    ax.add_artist(bar)


__all__ = ["MapPath", "plot_map", "map_rgb", "nice_length"]
