"""ROS map_server map files."""

import numpy as np
import pytest

from fleetslam.io import FormatError, read_map, write_map


def _grid():
    prob = np.full((30, 40), np.nan)
    prob[5:25, 5:35] = 0.1
    prob[5, 5:35] = 0.9
    prob[24, 5:35] = 0.7
    prob[10, 10] = 0.4  # between the thresholds: unknown in trinary
    prob[20, 30] = 0.196  # exactly free_thresh: free
    return prob


def test_round_trip(tmp_path):
    prob = _grid()
    pgm_path, yaml_path = write_map(tmp_path / "maps" / "room", prob, 0.05, (-1.25, 3.5))
    assert pgm_path.name == "room.pgm" and yaml_path.name == "room.yaml"
    blob = pgm_path.read_bytes()
    assert blob.startswith(b"P5")
    assert set(np.unique(np.frombuffer(blob[-40 * 30:], np.uint8))) <= {0, 205, 254}
    text = yaml_path.read_text()
    assert "image: room.pgm" in text and "mode: trinary" in text and "negate: 0" in text
    assert "origin: [-1.25, 3.5, 0.0]" in text

    back, resolution_m, origin_xy = read_map(yaml_path)
    assert back.shape == prob.shape
    assert resolution_m == 0.05 and origin_xy == (-1.25, 3.5)
    expected = np.full(prob.shape, np.nan)
    expected[prob <= 0.196] = 0.0
    expected[prob >= 0.65] = 1.0
    assert np.array_equal(back, expected, equal_nan=True)
    # Row 0 is the lowest y: the image's last row.
    raster = np.frombuffer(blob[-40 * 30:], np.uint8).reshape(30, 40)
    assert raster[-1 - 5, 5] == 0 and raster[0, 0] == 205


def test_pgm_rows_are_flipped(tmp_path):
    prob = np.zeros((2, 3))
    prob[0, 0] = 1.0  # lower-left cell
    pgm_path, _ = write_map(tmp_path / "m.pgm", prob, 1.0, (0, 0))
    raster = np.frombuffer(pgm_path.read_bytes()[-6:], np.uint8).reshape(2, 3)
    assert raster.tolist() == [[254, 254, 254], [0, 254, 254]]


def test_hand_written_yaml_ascii_pgm_and_negate(tmp_path):
    (tmp_path / "img dir").mkdir()
    (tmp_path / "img dir" / "a.pgm").write_text(
        "P2\n# made by hand\n3 2\n255\n0 205 254\n255 100 10\n"
    )
    (tmp_path / "a.yaml").write_text(
        "# map\n"
        "image: 'img dir/a.pgm'   # quoted, with a space\n"
        "resolution: 0.1\n"
        "origin: [ 2, -3.0, 0 ]\n"
        "occupied_thresh: 0.65\n"
        "free_thresh: 0.196\n"
    )
    prob, resolution_m, origin_xy = read_map(tmp_path / "a.yaml")
    assert resolution_m == 0.1 and origin_xy == (2.0, -3.0)
    nan = np.nan
    # Row 0 is the image's bottom row. p = (255 - v) / 255: 255 -> 0 free,
    # 100 -> 0.61 unknown, 10 -> 0.96 occupied; 205 -> 0.19608 just above free.
    assert np.array_equal(prob, [[0.0, nan, 1.0], [1.0, nan, 0.0]], equal_nan=True)

    (tmp_path / "b.yaml").write_text(
        'image: "img dir/a.pgm"\nresolution: 0.1\norigin: [0, 0, 0]\nnegate: 1\n'
    )
    prob, _, _ = read_map(tmp_path / "b.yaml")
    # p = v / 255: 255 -> 1, 100 -> 0.39, 10 -> 0.04; 0 -> 0, 205 -> 0.80, 254 -> 1
    assert np.array_equal(prob, [[1.0, nan, 0.0], [0.0, 1.0, 1.0]], equal_nan=True)


def test_png_image(tmp_path):
    import matplotlib.image as mpimg

    image = np.array([[0, 254, 205]], dtype=np.float64) / 255.0
    rgb = np.repeat(image[:, :, None], 3, axis=2)
    mpimg.imsave(tmp_path / "m.png", rgb)
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n")
    prob, _, _ = read_map(tmp_path / "m.yaml")
    assert np.array_equal(prob, [[1.0, 0.0, np.nan]], equal_nan=True)


@pytest.mark.parametrize(
    "yaml_text, field",
    [
        ("resolution: 0.05\norigin: [0, 0, 0]\n", "image"),
        ("image: m.pgm\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: fine\norigin: [0, 0, 0]\n", "resolution"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, zero, 0]\n", "origin"),
        ("image: m.pgm\nresolution: 0.05\norigin: 0\n", "origin"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0.5]\n", "origin"),
        ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n", "mode"),
    ],
)
def test_bad_yaml_names_file_and_key(tmp_path, yaml_text, field):
    write_map(tmp_path / "m", np.zeros((2, 2)), 0.05, (0, 0))
    (tmp_path / "m.yaml").write_text(yaml_text)
    with pytest.raises(FormatError) as caught:
        read_map(tmp_path / "m.yaml")
    assert caught.value.field == field
    assert "m.yaml" in str(caught.value) and field in str(caught.value)


def test_truncated_pgm(tmp_path):
    pgm_path, yaml_path = write_map(tmp_path / "m", np.zeros((20, 20)), 0.05, (0, 0))
    pgm_path.write_bytes(pgm_path.read_bytes()[:-10])
    with pytest.raises(FormatError, match="raster"):
        read_map(yaml_path)


def test_missing_image_is_oserror(tmp_path):
    (tmp_path / "m.yaml").write_text("image: nothere.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(OSError):
        read_map(tmp_path / "m.yaml")


def test_yaml_is_standard_yaml(tmp_path):
    yaml = pytest.importorskip("yaml")
    _, yaml_path = write_map(tmp_path / "m", np.zeros((2, 2)), 0.05, (-10.5, 1e-5))
    data = yaml.safe_load(yaml_path.read_text())
    assert data == {"image": "m.pgm", "mode": "trinary", "resolution": 0.05,
                    "origin": [-10.5, 0.00001, 0.0], "negate": 0,
                    "occupied_thresh": 0.65, "free_thresh": 0.196}


def test_scale_and_raw_modes(tmp_path):
    (tmp_path / "s.pgm").write_text("P2 4 1 255 0 100 250 255\n")
    base = "image: s.pgm\nresolution: 1.0\norigin: [0, 0, 0]\n"
    (tmp_path / "scale.yaml").write_text(base + "mode: scale\n")
    prob, _, _ = read_map(tmp_path / "scale.yaml")
    # 100 -> p = 0.608, between the thresholds: (1 + 98 * ratio) / 100
    ratio = ((255 - 100) / 255 - 0.196) / (0.65 - 0.196)
    assert prob[0].tolist() == pytest.approx([1.0, (1 + 98 * ratio) / 100, 0.0, 0.0])
    (tmp_path / "raw.yaml").write_text(base + "mode: raw\n")
    prob, _, _ = read_map(tmp_path / "raw.yaml")
    assert np.array_equal(prob, [[0.0, 1.0, np.nan, np.nan]], equal_nan=True)


def test_a_map_written_a_band_at_a_time_is_the_map_written_whole(tmp_path):
    from fleetslam.io import GridBands
    from fleetslam.io.mapfiles import BAND_ROWS

    rng = np.random.default_rng(2)
    prob = rng.uniform(0.0, 1.0, (2 * BAND_ROWS + 3, 70)).astype(np.float32)
    prob[rng.uniform(size=prob.shape) < 0.3] = np.nan
    prob[0, 0], prob[1, 1] = np.float32(0.65), np.float32(0.196)  # the thresholds, as float32 cells
    asked = []

    def rows(start, stop):
        asked.append((start, stop))
        return prob[start:stop]

    whole, _ = write_map(tmp_path / "whole", prob, 0.05, (0.0, 0.0))
    banded, _ = write_map(tmp_path / "banded", GridBands(prob.shape, rows, None), 0.05, (0.0, 0.0))
    assert banded.read_bytes() == whole.read_bytes()
    assert asked[0] == (2 * BAND_ROWS, 2 * BAND_ROWS + 3), "the top image row (highest y) first"
    assert sorted(asked) == [(0, BAND_ROWS), (BAND_ROWS, 2 * BAND_ROWS), (2 * BAND_ROWS, 2 * BAND_ROWS + 3)]
    back, _, _ = read_map(tmp_path / "banded.yaml")
    occupied = prob.astype(np.float64) >= 0.65  # compared in float64, as map_saver's doubles
    assert occupied.any() and (back[occupied] == 1.0).all() and not occupied[0, 0]
