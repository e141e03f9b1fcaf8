"""ROS bags and `fleetslam team`: --bag-out on a team run, read back with rosbags."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from fleetslam import _native
from fleetslam.cli import main
from fleetslam.io import read_map, read_tum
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
        assert abs(math.remainder(th + odom[2] - poses[-1, 2], 2 * math.pi)) < 1e-4
        c, s = math.cos(th), math.sin(th)
        assert np.allclose([x + c * odom[0] - s * odom[1], y + s * odom[0] + c * odom[1]], poses[-1, :2], atol=1e-4)


def gaps_m(out_a: Path, out_b: Path, name: str) -> np.ndarray:
    sa, pa = read_tum(out_a / "trajectories" / f"{name}.tum")
    sb, pb = read_tum(out_b / "trajectories" / f"{name}.tum")
    np.testing.assert_allclose(sa, sb, atol=1e-6)
    return np.hypot(*(pa[:, :2] - pb[:, :2]).T)


def joined(out: Path) -> dict:
    import json

    return {n: r["joined"] for n, r in json.loads((out / "run.json").read_text())["robots"].items()}


def test_team_bag_maps_like_its_folder(tmp_path):
    from fleetslam.io.bags import read_team_bag, write_team_bag

    team = write_team(tmp_path / "room")
    bag = write_team_bag(team, tmp_path / "room.mcap")
    logs = read_team_bag(bag)
    assert sorted(logs) == ["a", "b"]
    assert [(logs[n].scan_count, logs[n].detection_count) for n in "ab"] == [(SCANS, 1), (SCANS, 0)]
    args = ["--particles", "8", "--seed", "3", "-q"]
    assert main(["team", str(team), "-o", str(tmp_path / "folder"), *args]) == 0
    assert main(["team", str(bag), "-o", str(tmp_path / "bag"), *args]) == 0
    assert joined(tmp_path / "bag") == joined(tmp_path / "folder") == {"a": True, "b": True}
    for name in "ab":
        gap = gaps_m(tmp_path / "bag", tmp_path / "folder", name)
        # float32 beam angles in the bag: a few centimetres apart, as for `fleetslam map`.
        assert gap.mean() < 0.06 and gap.max() < 0.15, (name, gap.mean(), gap.max())
    # --origin overrides the first name; a name not in the bag is a one-line error.
    assert main(["team", str(bag), "-o", str(tmp_path / "b-origin"), "--origin", "b", *args]) == 0
    import json

    assert json.loads((tmp_path / "b-origin" / "run.json").read_text())["origin"] == "b"
    assert main(["team", str(bag), "-o", str(tmp_path / "x"), "--origin", "zed", "-q"]) == 2


def test_single_robot_bag_is_not_a_team_bag(tmp_path, capsys):
    from test_bags import write_bag

    from fleetslam.datasets import write_room_log

    write_room_log(tmp_path / "room.clf", n=20)
    bag = write_bag(tmp_path / "room.clf", tmp_path / "solo_mcap", "ros2")
    assert main(["team", str(bag), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not a team bag" in err and "/scan" in err, err


def test_simulated_team_round_trips_through_a_ros2_bag(tmp_path):
    from fleetslam.io.bags import write_team_bag

    sim = tmp_path / "sim"
    assert main(["simulate", "-o", str(sim), "--duration", "60", "--robots", "2", "--seed", "1", "-q"]) == 0
    bag = write_team_bag(sim, tmp_path / "sim_bag")  # a ROS 2 bag folder
    assert (bag / "metadata.yaml").is_file()
    args = ["--particles", "10", "--seed", "4", "-q"]
    assert main(["team", str(sim), "-o", str(tmp_path / "folder"), *args]) == 0
    assert main(["team", str(bag), "-o", str(tmp_path / "bag"), *args]) == 0
    want = joined(tmp_path / "folder")
    assert joined(tmp_path / "bag") == want and sum(want.values()) == 2, want
    for name in want:
        gap = gaps_m(tmp_path / "bag", tmp_path / "folder", name)
        print(f"{name}: bag vs folder {gap.mean():.4f} m mean, {gap.max():.4f} m max")
        assert gap.mean() < 0.05, (name, gap.mean(), gap.max())


def test_team_bag_topic_names_can_be_given(tmp_path):
    # A bag whose robots publish under other names maps with --scan-topic,
    # --odom-topic and --detections-topic patterns.
    from fleetslam.io.bags import TeamTopics, read_team_bag, write_team_bag

    team = write_team(tmp_path / "room")
    names = TeamTopics(scan="/fleet/{robot}/front_scan", odom="/fleet/{robot}/wheel_odom", detections="/seen/{robot}")
    bag = write_team_bag(team, tmp_path / "renamed.mcap", topics=names)
    logs = read_team_bag(bag, topics=names)
    assert [(n, logs[n].scan_count, logs[n].detection_count) for n in sorted(logs)] == [("a", SCANS, 1), ("b", SCANS, 0)]
    args = ["--particles", "8", "--seed", "3", "-q"]
    flags = ["--scan-topic", names.scan, "--odom-topic", names.odom, "--detections-topic", names.detections]
    assert main(["team", str(bag), "-o", str(tmp_path / "out"), *flags, *args]) == 0
    assert joined(tmp_path / "out") == {"a": True, "b": True}
    # Without the detections' name, b is never seen: it joins only where its scans fit
    # the map, and not at all with that off.
    assert main(["team", str(bag), "-o", str(tmp_path / "no-seen"), *flags[:4], *args]) == 0
    run = json.loads((tmp_path / "no-seen" / "run.json").read_text())
    assert run["robots"]["b"]["joined_how"] == "overlap", run["robots"]["b"]
    no_overlap = tmp_path / "no-overlap.toml"
    no_overlap.write_text("[team]\njoin_by_overlap = false\n")
    assert main(["team", str(bag), "-o", str(tmp_path / "no-seen-2"), *flags[:4], *args,
                 "--config", str(no_overlap)]) == 0
    assert joined(tmp_path / "no-seen-2") == {"a": True, "b": False}
    # A pattern without {robot}, or patterns for a folder, are usage errors.
    assert main(["team", str(bag), "-o", str(tmp_path / "x"), "--scan-topic", "/scan", "-q"]) == 2
    assert main(["team", str(team), "-o", str(tmp_path / "x"), "--scan-topic", "/{robot}/scan", "-q"]) == 2
