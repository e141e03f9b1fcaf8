"""TUM trajectory files."""

import math

import numpy as np
import pytest

from fleetslam.io import FormatError, read_tum, write_tum
from fleetslam.io.tum import TUM_ROWS_PER_WRITE


def test_round_trip_keeps_unix_stamps_and_yaw(tmp_path):
    stamps = 976052857.337284 + np.arange(50) * 0.2
    rng = np.random.default_rng(1)
    poses = np.column_stack([rng.uniform(-50, 50, 50), rng.uniform(-50, 50, 50),
                             rng.uniform(-math.pi, math.pi, 50)])
    path = write_tum(tmp_path / "deep" / "traj.tum", stamps, poses)
    assert path.exists()
    text = path.read_text().splitlines()
    assert text[0] == "# timestamp x y z qx qy qz qw"
    assert text[1].split()[0] == "976052857.337284"
    assert len(text[1].split()) == 8

    stamps_back, poses_back = read_tum(path)
    assert stamps_back.shape == (50,) and poses_back.shape == (50, 3)
    assert np.max(np.abs(stamps_back - stamps)) < 2e-6
    assert np.allclose(poses_back[:, :2], poses[:, :2], atol=1e-6)
    yaw_gap = (poses_back[:, 2] - poses[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.max(np.abs(yaw_gap)) < 1e-8


def test_the_lines_are_numpys_savetxt_lines_across_blocks(tmp_path):
    # More rows than one block of writing, with a NaN, a negative zero and a long stamp.
    n = 2 * TUM_ROWS_PER_WRITE + 7
    rng = np.random.default_rng(3)
    stamps = 1232658478.161285 + np.arange(n) * 0.61
    poses = np.column_stack([rng.uniform(-400, 400, n), rng.uniform(-250, 250, n), rng.uniform(-4, 4, n)])
    poses[5, 0], poses[6, 1] = math.nan, -0.0
    path = write_tum(tmp_path / "t.tum", stamps, poses)
    half = 0.5 * poses[:, 2]
    table = np.column_stack([stamps, poses[:, 0], poses[:, 1], np.zeros(n), np.zeros(n), np.zeros(n),
                             np.sin(half), np.cos(half)])
    expected = tmp_path / "expected.txt"
    np.savetxt(expected, table, fmt=["%.6f"] * 4 + ["%.9f"] * 4)
    lines = path.read_text().splitlines()
    assert lines[0] == "# timestamp x y z qx qy qz qw"
    assert lines[1:] == expected.read_text().splitlines()


def test_general_quaternion_and_comments(tmp_path):
    path = tmp_path / "t.txt"
    c, s = math.cos(0.3), math.sin(0.3)  # yaw 0.6, scaled by 2 (non-unit)
    path.write_text(
        "# a comment\n\n"
        f"1.5 1 2 0 0 0 {2 * s} {2 * c}\n"
        # (qx, qy, qz, qw) = (cos a, sin a, 0, 0), a = 0.3: a half turn about
        # an axis in the xy-plane at angle a; its yaw is 2a (qz and qw are 0).
        f"2.5 0 0 0 {c} {s} 0 0\n"
    )
    stamps, poses = read_tum(path)
    assert list(stamps) == [1.5, 2.5]
    assert poses[0] == pytest.approx([1, 2, 0.6])
    assert poses[1, 2] == pytest.approx(0.6)


def test_empty_file(tmp_path):
    path = write_tum(tmp_path / "empty.tum", np.zeros(0), np.zeros((0, 3)))
    stamps, poses = read_tum(path)
    assert stamps.shape == (0,) and poses.shape == (0, 3)


@pytest.mark.parametrize(
    "line, field",
    [("1 2 3 4 5 6 7", None), ("1 2 x 0 0 0 0 1", "y"), ("nan 0 0 0 0 0 0 1", "timestamp"),
     ("1 0 0 0 0 0 0 0", "qx qy qz qw")],
)
def test_bad_lines_name_file_line_and_field(tmp_path, line, field):
    path = tmp_path / "bad.tum"
    path.write_text("# header\n1 0 0 0 0 0 0 1\n" + line + "\n")
    with pytest.raises(FormatError) as caught:
        read_tum(path)
    error = caught.value
    assert isinstance(error, ValueError)
    assert error.line == 3 and error.field == field
    assert "bad.tum:3:" in str(error)
    if field:
        assert f"field {field}" in str(error)


def test_shape_mismatch_is_rejected(tmp_path):
    with pytest.raises(ValueError):
        write_tum(tmp_path / "x.tum", np.zeros(3), np.zeros((2, 3)))
