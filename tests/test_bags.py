"""`fleetslam map BAG`: ROS 1 and ROS 2 bags written by the test from the built-in
example log map like the log itself; the real Intel bag maps like intel.clf.gz; bad
bags and wrong topics are one-line errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from conftest import DATASETS
from fleetslam.cli import main
from fleetslam.datasets import write_room_log
from fleetslam.io import read_tum


def read_room_clf(path: Path):
    """(stamps, ranges, odometry poses carried by the FLASER lines, max range)."""
    stamps, ranges, odom = [], [], []
    max_range = 81.9
    for line in path.read_text().splitlines():
        t = line.split()
        if t and t[0] == "PARAM" and t[1] == "robot_front_laser_max":
            max_range = float(t[2])
        if t and t[0] == "FLASER":
            n = int(t[1])
            ranges.append(np.array(t[2 : 2 + n], dtype=np.float32))
            odom.append([float(v) for v in t[2 + n + 3 : 2 + n + 6]])
            stamps.append(float(t[-3]))
    return stamps, ranges, odom, max_range


def write_bag(clf: Path, out: Path, kind: str, scan_topics=("/scan",)) -> Path:
    """The log as a bag: LaserScan on `scan_topics`, Odometry on /odom at the scan
    stamps (the pose each FLASER line carries), the laser mount on /tf_static."""
    from rosbags.typesys import Stores, get_typestore

    stamps, ranges, odom, max_range = read_room_clf(clf)
    ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        from rosbags.typesys import get_types_from_msg

        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    ros1 = kind == "ros1"

    def header(t: float, frame: str, seq: int = 0):
        sec = int(math.floor(t))
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((t - sec) * 1e9)))
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id=frame) if ros1 else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def quat(theta: float):
        return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2))

    def vec(x=0.0, y=0.0, z=0.0, kind="geometry_msgs/msg/Vector3"):
        return T[kind](x=x, y=y, z=z)

    cov = np.zeros(36)
    if ros1:
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(out), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer, serialize = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP), ts.serialize_cdr
    with writer:
        def connection(topic, msgtype):
            return writer.add_connection(topic, msgtype, typestore=ts)

        scans = [connection(t, "sensor_msgs/msg/LaserScan") for t in scan_topics]
        odom_conn = connection("/odom", "nav_msgs/msg/Odometry")
        static = connection("/tf_static", "tf2_msgs/msg/TFMessage")
        t0 = stamps[0]
        mount = T["geometry_msgs/msg/TransformStamped"](
            header=header(t0, "base_link"), child_frame_id="laser",
            transform=T["geometry_msgs/msg/Transform"](translation=vec(), rotation=quat(0.0)))
        writer.write(static, int(t0 * 1e9), serialize(T["tf2_msgs/msg/TFMessage"](transforms=[mount]), "tf2_msgs/msg/TFMessage"))
        for i, (t, r, o) in enumerate(zip(stamps, ranges, odom)):
            pose = T["geometry_msgs/msg/Pose"](position=vec(o[0], o[1], kind="geometry_msgs/msg/Point"), orientation=quat(o[2]))
            twist = T["geometry_msgs/msg/Twist"](linear=vec(), angular=vec())
            msg = T["nav_msgs/msg/Odometry"](
                header=header(t, "odom", i), child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov))
            writer.write(odom_conn, int(round(t * 1e9)), serialize(msg, "nav_msgs/msg/Odometry"))
            scan = T["sensor_msgs/msg/LaserScan"](
                header=header(t, "laser", i), angle_min=-math.pi / 2, angle_max=math.pi / 2,
                angle_increment=math.pi / 180, time_increment=0.0, scan_time=0.0, range_min=0.0,
                range_max=max_range, ranges=r, intensities=np.zeros(0, dtype=np.float32))
            for conn in scans:
                writer.write(conn, int(round(t * 1e9)), serialize(scan, "sensor_msgs/msg/LaserScan"))
    return out


@pytest.fixture(scope="module")
def room(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("room") / "room.clf"
    np.save(path.with_suffix(".truth.npy"), np.array(write_room_log(path)))
    return path


@pytest.fixture(scope="module")
def room_mapped(room, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("room-out")
    assert main(["map", str(room), "-o", str(out), "--particles", "20", "--seed", "3", "-q"]) == 0
    return out


@pytest.mark.parametrize("kind,name", [("ros1", "room.bag"), ("ros2", "room_mcap")])
def test_bag_maps_like_its_log(kind, name, room, room_mapped, tmp_path):
    bag = write_bag(room, tmp_path / name, kind)
    out = tmp_path / "out"
    assert main(["map", str(bag), "-o", str(out), "--particles", "20", "--seed", "3", "-q"]) == 0
    stamps, poses = read_tum(out / "trajectory.tum")
    want_stamps, want_poses = read_tum(room_mapped / "trajectory.tum")
    np.testing.assert_allclose(stamps, want_stamps, atol=1e-6)
    # The bag's angles and max range are float32, the log's float64: the filter starts
    # a hair apart and the runs drift a few centimetres apart, equally good.
    truth = np.load(room.with_suffix(".truth.npy"))
    bag_err_m = np.hypot(*(poses[:, :2] - truth[:, :2]).T).mean()
    log_err_m = np.hypot(*(want_poses[:, :2] - truth[:, :2]).T).mean()
    gap_m = np.hypot(*(poses[:, :2] - want_poses[:, :2]).T)
    assert gap_m.mean() < 0.06 and gap_m.max() < 0.15, (gap_m.mean(), gap_m.max())
    assert bag_err_m < log_err_m + 0.03, (bag_err_m, log_err_m)


def test_topic_flags_pick_among_several(room, tmp_path, capsys):
    bag = write_bag(room, tmp_path / "two.bag", "ros1", scan_topics=("/front/scan", "/rear/scan"))
    out = tmp_path / "out"
    assert main(["map", str(bag), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "/front/scan" in err and "/rear/scan" in err and "--scan-topic" in err, err
    assert main(["map", str(bag), "-o", str(out), "-q", "--scan-topic", "/front/scan", "--particles", "5"]) == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--scan-topic", "/nope"], "/nope: no such topic"),
        (["--odom-topic", "/scan"], "not nav_msgs/msg/Odometry"),
        (["--scan-topic", "/odom"], "not sensor_msgs/msg/LaserScan"),
    ],
)
def test_wrong_topics_exit_2_with_one_line(args, needle, room, tmp_path, capsys):
    bag = write_bag(room, tmp_path / "r.bag", "ros1")
    assert main(["map", str(bag), "-o", str(tmp_path / "out"), "-q", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bag) in err and needle in err, err


@pytest.mark.parametrize("content", [b"", b"#ROSBAG V2.0\n" + b"\x00" * 64, b"not a bag at all\n" * 10])
def test_bad_bags_exit_2_with_one_line(content, tmp_path, capsys):
    bag = tmp_path / "bad.bag"
    bag.write_bytes(content)
    assert main(["map", str(bag), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bag) in err, err


def test_missing_bag_and_topic_flag_on_a_log(room, tmp_path, capsys):
    assert main(["map", str(tmp_path / "nope.bag"), "-o", str(tmp_path / "out"), "-q"]) == 2
    assert main(["map", str(room), "-o", str(tmp_path / "out"), "-q", "--scan-topic", "/scan"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "nope.bag" in err[0] and "ROS bags" in err[1], err


def relation_error(trajectory: Path, relations: Path) -> float:
    from fleetslam.evaluation import evaluate_relations_files

    return evaluate_relations_files(trajectory, relations).translation_mean_m


# Measured (see the bags section of README): intel.bag declares angle_increment =
# pi/179 where the CARMEN reader uses SICK's 1 deg for 180 beams, and its /odom holds
# only the log's ODOM lines, not the pose each FLASER line carries: 0.215 m against
# 0.029 m. Strict, so that a corrected bag (or reader) shows up as XPASS -> FAIL.
@pytest.mark.xfail(strict=True, reason="intel.bag's beam geometry and odometry differ from intel.clf.gz (0.215 vs 0.029 m)")
def test_intel_bag_maps_like_the_log(tmp_path):
    bag, clf, relations = DATASETS / "intel.bag", DATASETS / "intel.clf.gz", DATASETS / "intel.relations"
    if not (bag.exists() and clf.exists() and relations.exists()):
        pytest.skip(f"needs intel.bag, intel.clf.gz and intel.relations in {DATASETS} (the shared datasets folder)")
    errors = {}
    for name, path in (("bag", bag), ("log", clf)):
        assert main(["map", str(path), "-o", str(tmp_path / name), "-q"]) == 0
        errors[name] = relation_error(tmp_path / name / "trajectory.tum", relations)
    assert abs(errors["bag"] - errors["log"]) < 0.01, errors


def test_bag_out_reads_back(room, tmp_path):
    from rosbags.highlevel import AnyReader

    from fleetslam.io import read_map

    out, mcap = tmp_path / "out", tmp_path / "result.mcap"
    assert main(["map", str(room), "-o", str(out), "--particles", "5", "-q", "--bag-out", str(mcap)]) == 0
    prob, resolution_m, origin_xy = read_map(out / "map.yaml")[:3]
    stamps, poses = read_tum(out / "trajectory.tum")
    seen = {}
    with AnyReader([mcap]) as reader:
        for conn, _, raw in reader.messages():
            seen[conn.topic] = (conn.msgtype, reader.deserialize(raw, conn.msgtype))
    assert {t: m for t, (m, _) in seen.items()} == {"/map": "nav_msgs/msg/OccupancyGrid", "/path": "nav_msgs/msg/Path"}
    grid, path = seen["/map"][1], seen["/path"][1]
    assert grid.header.frame_id == "map" and (grid.info.height, grid.info.width) == prob.shape
    assert abs(grid.info.resolution - resolution_m) < 1e-6
    cells = grid.data.reshape(prob.shape)
    assert set(np.unique(cells)) <= set(range(-1, 101)) and (cells == -1).any() and (cells > 50).any() and (cells == 0).sum() > 0
    assert len(path.poses) == len(stamps)
    end = path.poses[-1].pose.position
    assert abs(end.x - poses[-1, 0]) < 1e-5 and abs(end.y - poses[-1, 1]) < 1e-5  # TUM keeps 6 decimals
