"""ROS bags and `fleetslam team`: --bag-out on a team run, read back with rosbags."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from fleetslam import _native
from fleetslam.cli import main
from fleetslam.io import read_map, read_tum
from fleetslam.team import map_from_odom
from test_team_cli import SCANS, write_team


def read_mcap(path: Path) -> dict:
    from rosbags.highlevel import AnyReader

    seen = {}
    with AnyReader([path]) as reader:
        for conn, _, raw in reader.messages():
            seen.setdefault(conn.topic, []).append((conn.msgtype, reader.deserialize(raw, conn.msgtype)))
    return seen


def test_team_bag_out_reads_back(tmp_path):
    team = write_team(tmp_path / "room")
    out, mcap = tmp_path / "out", tmp_path / "team.mcap"
    assert main(["team", str(team), "-o", str(out), "--particles", "8", "--seed", "2", "-q", "--bag-out", str(mcap)]) == 0
    seen = read_mcap(mcap)
    assert {t: [m for m, _ in v] for t, v in seen.items()} == {
        "/map": ["nav_msgs/msg/OccupancyGrid"],
        "/a/path": ["nav_msgs/msg/Path"],
        "/b/path": ["nav_msgs/msg/Path"],
        "/tf_static": ["tf2_msgs/msg/TFMessage"],
    }
    prob, resolution_m, origin_xy = read_map(out / "map.yaml")[:3]
    grid = seen["/map"][0][1]
    assert grid.header.frame_id == "map" and (grid.info.height, grid.info.width) == prob.shape
    assert abs(grid.info.resolution - resolution_m) < 1e-6
    assert abs(grid.info.origin.position.x - origin_xy[0]) < 1e-6 and abs(grid.info.origin.position.y - origin_xy[1]) < 1e-6
    cells = grid.data.reshape(prob.shape)
    assert (cells == -1).any() and (cells > 50).any() and (cells == 0).any()

    tfs = seen["/tf_static"][0][1].transforms
    assert sorted(tf.child_frame_id for tf in tfs) == ["a/odom", "b/odom"]
    for name in ("a", "b"):
        stamps, poses = read_tum(out / "trajectories" / f"{name}.tum")
        path = seen[f"/{name}/path"][0][1]
        assert path.header.frame_id == "map" and len(path.poses) == len(stamps) == SCANS
        end = path.poses[-1].pose.position
        assert abs(end.x - poses[-1, 0]) < 1e-5 and abs(end.y - poses[-1, 1]) < 1e-5
        # map -> <robot>/odom takes the robot's odometry at its last scan onto its last pose.
        log = _native.read_carmen(team / f"{name}.clf")
        odom = log.scan_odometry(1)[-1]
        tf = next(t for t in tfs if t.child_frame_id == f"{name}/odom")
        assert tf.header.frame_id == "map"
        q, v = tf.transform.rotation, tf.transform.translation
        x, y, th = v.x, v.y, 2 * math.atan2(q.z, q.w)
        want = map_from_odom(poses[-1], odom)
        assert abs(x - want[0]) < 1e-4 and abs(y - want[1]) < 1e-4
        assert abs(math.remainder(th - want[2], 2 * math.pi)) < 1e-4
        c, s = math.cos(th), math.sin(th)
        assert np.allclose([x + c * odom[0] - s * odom[1], y + s * odom[0] + c * odom[1]], poses[-1, :2], atol=1e-4)
