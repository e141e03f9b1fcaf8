"""Team figures: the team map, the encounter diagram, the robots' own maps, map vs truth."""

import struct

import numpy as np
import pytest

from fleetslam.viz.team import (
    ROBOT_COLORS,
    plot_encounter_diagram,
    plot_map_vs_truth,
    plot_robot_maps,
    plot_team_map,
    robot_colors,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _png_size(path):
    blob = path.read_bytes()
    assert blob[:8] == PNG_SIGNATURE and blob[12:16] == b"IHDR"
    return struct.unpack(">II", blob[16:24])


def _pixels_of(png, color, tol=0.1):
    """How many pixels of the PNG are within `tol` of `color` in every channel."""
    import matplotlib.image as mpimg
    from matplotlib.colors import to_rgb

    flat = mpimg.imread(png)[:, :, :3].reshape(-1, 3)
    return int((np.abs(flat - np.asarray(to_rgb(color) if isinstance(color, str) else color)).max(axis=1) < tol).sum())


def _over_white(color, alpha):
    from matplotlib.colors import to_rgb

    return alpha * np.asarray(to_rgb(color)) + (1.0 - alpha) * np.ones(3)


def _room(n=160):
    prob = np.full((n, n), np.nan)
    prob[20:140, 20:140] = 0.0
    prob[20:23, 20:140] = prob[137:140, 20:140] = 1.0
    prob[20:140, 20:23] = prob[20:140, 137:140] = 1.0
    return prob


def _circle(cx, cy, r, k=200):
    t = np.linspace(0, 2 * np.pi, k)
    return np.column_stack([cx + r * np.cos(t), cy + r * np.sin(t)])


def test_robot_colors_are_fixed_by_natural_name_order():
    colors = robot_colors(["robot10", "robot2", "robot1"])
    assert colors == {"robot1": ROBOT_COLORS[0], "robot2": ROBOT_COLORS[1], "robot10": ROBOT_COLORS[2]}
    assert robot_colors(["robot1", "robot2"])["robot2"] == colors["robot2"]


def test_team_map(tmp_path):
    paths = {
        "robot0": [("causal", _circle(4, 4, 2))],
        "robot1": [("acausal", _circle(4, 4, 1.5)[:100]), ("causal", _circle(4, 4, 1.5)[100:])],
    }
    png = plot_team_map(tmp_path / "team.png", _room(), 0.05, (0.0, 0.0), paths, title="team", dpi=80)
    width, height = _png_size(png)
    assert 250 <= width <= 2000 and 250 <= height <= 2000

    import matplotlib.image as mpimg
    from matplotlib.colors import to_rgb

    flat = mpimg.imread(png)[:, :, :3].reshape(-1, 3)
    for color in (ROBOT_COLORS[0], ROBOT_COLORS[1]):
        assert (np.abs(flat - np.asarray(to_rgb(color))).max(axis=1) < 0.1).sum() > 30


def test_team_map_refuses_an_unknown_kind(tmp_path):
    with pytest.raises(ValueError, match="causal or acausal"):
        plot_team_map(tmp_path / "x.png", _room(), 0.05, (0, 0), {"r": [("sideways", np.zeros((3, 2)))]})


def test_encounter_diagram(tmp_path):
    robots = [
        {"name": "robot0", "first_stamp": 1000.0, "last_stamp": 1100.0, "in_map": [(1000.0, 1100.0, "causal")]},
        {"name": "robot1", "first_stamp": 1005.0, "last_stamp": 1090.0,
         "in_map": [(1005.0, 1040.0, "acausal"), (1040.0, 1090.0, "causal")]},
        {"name": "robot2", "first_stamp": 1010.0, "last_stamp": 1110.0, "in_map": []},
    ]
    encounters = [
        {"stamp": 1040.0, "observer": "robot0", "observed": "robot1", "outcome": "joined"},
        {"stamp": 1050.0, "observer": "robot2", "observed": "robot1", "outcome": "unused"},
        {"stamp": 1060.0, "observer": "robot1", "observed": "robot0", "outcome": "ignored"},
    ]
    png = plot_encounter_diagram(tmp_path / "enc.png", robots, encounters, title="encounters", dpi=80)
    width, height = _png_size(png)
    assert 500 <= width <= 1500 and 150 <= height <= 800
    # The causal spans in the map, each robot's colour over white: robot0's whole
    # span, robot1's after its join; robot2 never entered the map.
    assert _pixels_of(png, _over_white(ROBOT_COLORS[0], 0.55), 0.03) > 500
    assert _pixels_of(png, _over_white(ROBOT_COLORS[1], 0.55), 0.03) > 200
    assert _pixels_of(png, _over_white(ROBOT_COLORS[2], 0.55), 0.03) < 20


def test_encounter_diagram_refuses_an_unknown_robot(tmp_path):
    robots = [{"name": "a", "first_stamp": 0.0, "last_stamp": 1.0, "in_map": []}]
    with pytest.raises(ValueError, match="'b'"):
        plot_encounter_diagram(tmp_path / "x.png", robots,
                               [{"stamp": 0.5, "observer": "a", "observed": "b", "outcome": "joined"}])


def test_robot_maps_side_by_side(tmp_path):
    maps = [
        ("robot0", _room(), 0.05, (0.0, 0.0), _circle(4, 4, 2)),
        ("robot1", _room(100), 0.05, (10.0, 0.0), _circle(12, 3, 1)),
        ("robot2", _room(), 0.1, (-5.0, -5.0), _circle(3, 3, 3)),
    ]
    png = plot_robot_maps(tmp_path / "robots.png", maps, title="own maps", dpi=60)
    width, height = _png_size(png)
    assert width > height > 150 and width <= 2000
    for color in ROBOT_COLORS[:3]:  # each panel's path in its robot's colour
        assert _pixels_of(png, color, 0.25) > 50, color
    assert _pixels_of(png, (0.0, 0.0, 0.0), 0.2) > 300, "the walls"


def test_map_vs_truth(tmp_path):
    truth = _room()
    estimate = np.zeros(truth.shape, dtype=bool)
    estimate[22:25, 20:140] = True
    png = plot_map_vs_truth(tmp_path / "mvt.png", truth, 0.05, (0.0, 0.0), estimate,
                            {"robot0": _circle(4, 4, 2)}, dpi=80)
    width, height = _png_size(png)
    assert 250 <= width <= 2000 and 250 <= height <= 2000
    from fleetslam.viz.team import ESTIMATE_WALL_COLOR, TRUE_WALL_GREY

    # One estimated wall (3 x 120 cells) in colour, the other true walls in grey, the path.
    assert _pixels_of(png, ESTIMATE_WALL_COLOR) > 200
    assert _pixels_of(png, (TRUE_WALL_GREY,) * 3, 0.05) > 3 * _pixels_of(png, ESTIMATE_WALL_COLOR)
    assert _pixels_of(png, ROBOT_COLORS[0]) > 30


# A corridor 300 m × 40 m at 0.05 m, several cells a pixel, crossed by a one-cell wall
# every 37 cells.
WIDE_WALLS = np.arange(18, 6000, 37)


def _wide_map(walls: bool) -> np.ndarray:
    prob = np.full((800, 6000), 0.05, dtype=np.float32)
    if walls:
        prob[:, WIDE_WALLS] = 0.95
    return prob


def _walls_shown(png, is_wall, where: float) -> int:
    """The wall columns in a row of the picture, `where` (0 top, 1 bottom) of the way
    down the rows that show walls, within the first panel's map: from the end of its
    left unknown margin to the start of its right one (its frame lies outside them)."""
    import matplotlib.image

    from fleetslam.viz.maps import UNKNOWN_RGB

    grey = matplotlib.image.imread(png)[..., :3].mean(axis=2)
    rows = np.flatnonzero(is_wall(grey).sum(axis=1) > 100)
    assert len(rows), "no row of the picture shows walls"
    row = grey[rows[int(where * len(rows))]]
    unknown = np.abs(row - np.mean(UNKNOWN_RGB)) < 0.02
    starts = np.flatnonzero(unknown[1:] & ~unknown[:-1]) + 1
    ends = np.flatnonzero(~unknown[1:] & unknown[:-1]) + 1
    wall = is_wall(row[ends[0] : starts[1]])
    return int(np.count_nonzero(wall[1:] & ~wall[:-1]) + wall[0])


def test_robot_maps_wider_than_their_panels_keep_every_wall(tmp_path):
    # Three panels, the first with the walls: each must show as a dark column. (Blocks
    # sized for a share of the figure's width, margins included, come out smaller than
    # the panel's pixels, and the nearest block then skips walls.)
    xy = np.array([[1.0, 3.0], [299.0, 3.0]])
    maps = [("robot0", _wide_map(True), 0.05, (0.0, 0.0), xy)]
    maps += [(f"robot{k}", _wide_map(False), 0.05, (0.0, 0.0), xy) for k in (1, 2)]
    png = plot_robot_maps(tmp_path / "wide.png", maps, dpi=100)
    # A row through the upper part of the maps, clear of the paths and the scale bars.
    shown = _walls_shown(png, lambda grey: grey < 0.2, 0.25)
    assert shown == len(WIDE_WALLS), f"{shown} dark columns for {len(WIDE_WALLS)} walls"


def test_map_vs_truth_wider_than_its_axes_keeps_every_true_wall(tmp_path):
    from fleetslam.viz.team import TRUE_WALL_GREY

    # The true walls, mid grey, each a one-cell column of a map cut to blocks. A plain
    # mean of the colours would fade them to a light grey.
    truth = _wide_map(True)
    xy = np.array([[1.0, 3.0], [299.0, 3.0]])
    png = plot_map_vs_truth(tmp_path / "wide.png", truth, 0.05, (0.0, 0.0), np.zeros(truth.shape, bool),
                            {"robot0": xy}, dpi=100)
    # A row half way up the map: below the legend, above the path and the scale bar.
    shown = _walls_shown(png, lambda grey: np.abs(grey - TRUE_WALL_GREY) < 0.05, 0.5)
    assert shown == len(WIDE_WALLS), f"{shown} grey columns for {len(WIDE_WALLS)} walls"
