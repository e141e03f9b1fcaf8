"""Map figures."""

import struct

import numpy as np
import pytest

from fleetslam.viz import MapPath, plot_map
from fleetslam.viz.maps import map_rgb, nice_length

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    blob = path.read_bytes()
    assert blob[:8] == PNG_SIGNATURE
    assert blob[12:16] == b"IHDR"
    return struct.unpack(">II", blob[16:24])


def _room(n=200, resolution_m=0.05):
    prob = np.full((n, n), np.nan)
    prob[40:160, 30:170] = 0.05
    prob[40:43, 30:170] = prob[157:160, 30:170] = 0.95
    prob[40:160, 30:33] = prob[40:160, 167:170] = 0.95
    return prob


def test_writes_png_of_map_with_path(tmp_path):
    prob = _room()
    t = np.linspace(0, 2 * np.pi, 2000)
    xy = np.column_stack([5 + 2.5 * np.cos(t), 5 + 2 * np.sin(t)])
    png = plot_map(tmp_path / "figs" / "room.png", prob, 0.05, (0.0, 0.0),
                   paths=[MapPath("robot 0", xy), MapPath(None, xy * 0.5 + 2, color="k", style="--")],
                   title="room", dpi=100)
    width, height = _png_size(png)
    assert 300 <= width <= 2000 and 300 <= height <= 2000

    import matplotlib.image as mpimg

    image = mpimg.imread(png)[:, :, :3]
    flat = image.reshape(-1, 3)
    assert (flat.min(axis=1) > 0.98).any()  # free white
    assert (flat.max(axis=1) < 0.05).any()  # walls black
    blue = (flat[:, 2] > 0.6) & (flat[:, 0] < 0.3)
    assert blue.sum() > 100  # the path


def test_all_unknown_map_and_no_paths(tmp_path):
    png = plot_map(tmp_path / "empty.png", np.full((10, 20), np.nan), 0.1, (-1.0, -1.0))
    width, height = _png_size(png)
    assert width > 100 and height > 100


def test_a_big_map_is_drawn(tmp_path):
    # (Its speed is the benchmarks' business, not a test's.)
    import matplotlib.image

    rng = np.random.default_rng(0)
    prob = np.full((1000, 1000), np.nan)
    prob[100:900, 100:900] = rng.uniform(0.0, 1.0, (800, 800))
    xy = np.cumsum(rng.normal(0, 0.05, (15000, 2)), axis=0) + 25.0
    plot_map(tmp_path / "big.png", prob, 0.05, (0.0, 0.0), paths=[MapPath("walk", xy)])
    grey = matplotlib.image.imread(tmp_path / "big.png")[..., :3].mean(axis=2)
    assert (grey < 0.2).mean() > 0.01 and (grey > 0.8).mean() > 0.01, "occupied and free cells drawn"


def test_colours():
    rgb = map_rgb(np.array([[0.0, 1.0, np.nan, 0.4]]))
    assert rgb[0, 0].tolist() == [1, 1, 1]
    assert rgb[0, 1].tolist() == [0, 0, 0]
    assert 0.7 < rgb[0, 2].mean() < 0.9
    assert 0.2 < rgb[0, 3].mean() < 0.8


@pytest.mark.parametrize("target, length", [(8.0, 5.0), (2.9, 2.0), (1.0, 1.0), (0.37, 0.2), (140, 100)])
def test_nice_length(target, length):
    assert nice_length(target) == pytest.approx(length)


def test_bad_path_shape(tmp_path):
    with pytest.raises(ValueError):
        plot_map(tmp_path / "x.png", _room(), 0.05, (0, 0), paths=[MapPath("p", np.zeros((5, 3)))])


def test_a_map_wider_than_the_picture_is_drawn_a_block_per_pixel_with_its_walls(tmp_path):
    import matplotlib.image

    # 600 m of corridor at 0.05 m: 12000 cells across, several per pixel. Its two
    # walls are one cell thick, and would fade to grey in a plain average.
    prob = np.full((200, 12000), np.nan, dtype=np.float32)
    prob[60:140] = 0.05
    prob[60] = prob[139] = 0.95
    png = plot_map(tmp_path / "long.png", prob, 0.05, (0.0, 0.0), dpi=100)
    grey = matplotlib.image.imread(png)[..., :3].mean(axis=2)
    black_rows = np.flatnonzero((grey < 0.1).sum(axis=1) > 0.5 * grey.shape[1])
    assert len(black_rows) >= 2, "both walls drawn across the whole picture"
    assert (grey > 0.97).sum() > 1000, "the corridor's free cells are white"


def test_block_colours():
    from fleetslam.viz.maps import UNKNOWN_RGB, block_mean_rgb

    prob = np.array([[0.0, np.nan, 0.0, 0.0], [np.nan, np.nan, 0.0, 0.9]], dtype=np.float32)
    rgb = block_mean_rgb(prob, 2)
    assert rgb.shape == (1, 2, 3)
    # A quarter free (white), three quarters unknown: the box filter's colour.
    assert np.allclose(rgb[0, 0], 0.25 * 1.0 + 0.75 * np.array(UNKNOWN_RGB), atol=1e-6)
    assert rgb[0, 1].tolist() == [0.0, 0.0, 0.0], "a block with an occupied cell is black"
    # Where no block has an occupied cell, it is the plain mean of map_rgb.
    rng = np.random.default_rng(3)
    free = rng.uniform(0.0, 0.6, (9, 10)).astype(np.float32)
    free[rng.uniform(size=free.shape) < 0.3] = np.nan
    padded = np.full((9, 12), np.nan, dtype=np.float32)
    padded[:, :10] = free
    assert np.allclose(block_mean_rgb(free, 3), map_rgb(padded).reshape(3, 3, 4, 3, 3).mean(axis=(1, 3)), atol=1e-6)


def test_a_map_read_a_band_at_a_time_is_drawn_as_the_whole_map(tmp_path):
    from fleetslam.io import GridBands
    from fleetslam.io.mapfiles import BAND_ROWS
    from fleetslam.viz.maps import block_mean_rgb

    # A floor wider than the picture (drawn in blocks) and taller than a band.
    rng = np.random.default_rng(5)
    prob = rng.uniform(0.0, 1.0, (3 * BAND_ROWS + 7, 3100)).astype(np.float32)
    prob[rng.uniform(size=prob.shape) < 0.4] = np.nan
    prob[:, :40] = np.nan  # the known box starts 40 cells in
    asked = []

    def rows(start, stop):
        asked.append(stop - start)
        return prob[start:stop]

    box = (40, prob.shape[1], 0, prob.shape[0])
    bands = GridBands(prob.shape, rows, box)
    assert GridBands.of_array(prob).known_box == box
    cells = (37, 2901, 5, 700)
    assert np.array_equal(block_mean_rgb(bands, 4, cells), block_mean_rgb(prob[5:700, 37:2901], 4), equal_nan=True)
    path = [MapPath("path", np.array([[10.0, 10.0], [100.0, 30.0]]))]
    whole = plot_map(tmp_path / "whole.png", prob, 0.05, (1.0, -2.0), paths=path, title="t")
    asked.clear()
    banded = plot_map(tmp_path / "banded.png", bands, 0.05, (1.0, -2.0), paths=path, title="t")
    assert banded.read_bytes() == whole.read_bytes()
    assert 0 < max(asked) <= BAND_ROWS, "the rows are read a band at a time, never whole"


@pytest.mark.parametrize(
    "shape, extent", [((37, 53), (-1.3, 4.0, 0.2, 3.9)), ((200, 120), (0.013, 6.1, -10.07, 0.03)), ((50, 31), (0.013, 6.1, -10.07, 0.03))]
)
def test_cells_are_drawn_as_matplotlib_draws_them_nearest(shape, extent):
    # CellImage puts the cells' pixels on the canvas itself; it must be the picture
    # that imshow with nearest-neighbour interpolation gives, pixel for pixel,
    # including where the image runs past the axes. (The extents keep pixel centres
    # off cell borders, where the two may round a tie apart.)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from fleetslam.viz.maps import CellImage

    rng = np.random.default_rng(1)
    rgba = rng.integers(0, 256, shape + (4,), dtype=np.uint8)
    rgba[:, :, 3] = 255

    def picture(draw):
        fig = Figure(figsize=(4.1, 3.3), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
        draw(ax)
        ax.set_xlim(extent[0] + 0.4, extent[1] + 0.7)  # cut on the left, short on the right
        ax.set_ylim(extent[2] - 0.3, extent[3] - 0.5)
        ax.set_aspect("equal", adjustable="box")
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba()).copy()

    ours = picture(lambda ax: ax.add_artist(CellImage(rgba, extent)))
    theirs = picture(lambda ax: ax.imshow(rgba, origin="lower", extent=extent, interpolation="nearest", zorder=0))
    assert (ours != 255).any()
    assert np.array_equal(ours, theirs)


def test_map_rgba_is_map_rgb_in_bytes():
    from fleetslam.viz.maps import map_rgba, rgba_bytes

    prob = np.random.default_rng(2).uniform(-0.1, 1.1, (31, 17)).astype(np.float32)
    prob[::3, ::2] = np.nan
    assert np.array_equal(map_rgba(prob), rgba_bytes(map_rgb(prob)))
