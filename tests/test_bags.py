"""`fleetslam map BAG`: ROS 1 and ROS 2 bags written by the test from the built-in
example log map like the log itself; `[input]` overrides change what the engine gets
and show in config.toml; the real Intel and fr079 bags, with their configs, map like
their CARMEN logs; bad bags, wrong topics and bad overrides are one-line errors."""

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


def write_bag(clf: Path, out: Path, kind: str, scan_topics=("/scan",), odom_stamp_offset: float = 0.0,
              mount=(0.0, 0.0, 0.0)) -> Path:
    """The log as a bag: LaserScan on `scan_topics`, Odometry on /odom at the scan
    stamps (the pose each FLASER line carries; written, and recorded, just before its
    scan, but stamped `odom_stamp_offset` later), the laser `mount` on /tf_static."""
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
        static_tf = T["geometry_msgs/msg/TransformStamped"](
            header=header(t0, "base_link"), child_frame_id="laser",
            transform=T["geometry_msgs/msg/Transform"](translation=vec(mount[0], mount[1]), rotation=quat(mount[2])))
        writer.write(static, int(t0 * 1e9), serialize(T["tf2_msgs/msg/TFMessage"](transforms=[static_tf]), "tf2_msgs/msg/TFMessage"))
        for i, (t, r, o) in enumerate(zip(stamps, ranges, odom)):
            pose = T["geometry_msgs/msg/Pose"](position=vec(o[0], o[1], kind="geometry_msgs/msg/Point"), orientation=quat(o[2]))
            twist = T["geometry_msgs/msg/Twist"](linear=vec(), angular=vec())
            msg = T["nav_msgs/msg/Odometry"](
                header=header(t + odom_stamp_offset, "odom", i), child_frame_id="base_link",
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


CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def engine_inputs(path: Path, config_toml: str = "") -> dict:
    """What the filter and the front end get of each scan (`Mapper.scan_records`)."""
    from fleetslam import _native
    from fleetslam.io.bags import read_input

    return _native.Mapper(read_input(path), config_toml).scan_records()


def config_of(tmp_path: Path, text: str) -> str:
    from fleetslam.config import load_config

    path = tmp_path / "input.toml"
    path.write_text(text)
    return load_config(path)


OVERRIDES = "[input]\nscan_angle_min_rad = -1.5\nscan_angle_increment_rad = 0.02\nlaser_mount = [-0.04, 0.01, 0.1]\n"


@pytest.mark.parametrize("kind,name", [("ros1", "room.bag"), ("ros2", "room_mcap")])
def test_geometry_overrides_change_what_the_engine_gets(kind, name, room, tmp_path):
    bag = write_bag(room, tmp_path / name, kind, mount=(0.1, 0.0, 0.0))
    own = engine_inputs(bag)
    # Without overrides: each message's own geometry (float32 in the message) and the
    # /tf_static mount.
    assert np.all(own["angle_min"] == np.float32(-math.pi / 2)) and np.all(own["angle_increment"] == np.float32(math.pi / 180))
    np.testing.assert_allclose(own["robot_from_laser"], [[0.1, 0.0, 0.0]] * len(own["stamps"]), atol=1e-12)
    got = engine_inputs(bag, config_of(tmp_path, OVERRIDES))
    assert np.all(got["angle_min"] == -1.5) and np.all(got["angle_increment"] == 0.02)
    assert np.all(got["robot_from_laser"] == [-0.04, 0.01, 0.1])
    # Nothing else moves: stamps, ranges, odometry, max range.
    for key in ("stamps", "odometry", "max_range"):
        np.testing.assert_array_equal(got[key], own[key])
    assert all(np.array_equal(a, b, equal_nan=True) for a, b in zip(got["ranges"], own["ranges"]))
    # One override alone leaves the rest the message's.
    mount_only = engine_inputs(bag, config_of(tmp_path, "[input]\nlaser_mount = [0.0, 0.0, 0.0]\n"))
    np.testing.assert_array_equal(mount_only["angle_increment"], own["angle_increment"])
    assert np.all(mount_only["robot_from_laser"] == 0.0)


def test_geometry_overrides_apply_to_carmen_logs_too(room, tmp_path):
    own = engine_inputs(room)
    got = engine_inputs(room, config_of(tmp_path, OVERRIDES))
    assert np.all(own["angle_increment"] == math.pi / 180) and np.all(got["angle_increment"] == 0.02)
    assert np.all(got["angle_min"] == -1.5) and np.all(got["robot_from_laser"] == [-0.04, 0.01, 0.1])
    np.testing.assert_array_equal(got["odometry"], own["odometry"])


@pytest.mark.parametrize("kind,name", [("ros1", "late.bag"), ("ros2", "late_mcap")])
def test_latest_odometry_is_the_last_message_recorded_before_each_scan(kind, name, room, tmp_path):
    # Each odometry message is recorded just before its scan but stamped 0.05 s later:
    # interpolating at the scan stamps misses the poses, holding the latest one in
    # record order gives them back.
    bag = write_bag(room, tmp_path / name, kind, odom_stamp_offset=0.05)
    carried = np.array(read_room_clf(room)[2])
    interpolated = engine_inputs(bag)["odometry"]
    latest = engine_inputs(bag, config_of(tmp_path, '[input]\nscan_odometry = "latest"\n'))["odometry"]
    def gap(poses):
        return np.hypot(*(poses[:, :2] - carried[:, :2]).T).max(), np.abs(np.angle(np.exp(1j * (poses[:, 2] - carried[:, 2])))).max()

    assert max(gap(latest)) < 1e-12, gap(latest)
    assert gap(interpolated)[0] > 0.01, gap(interpolated)


def test_config_toml_of_the_run_holds_the_overrides(room, tmp_path):
    import json

    from fleetslam.config import parse_toml

    bag = write_bag(room, tmp_path / "room.bag", "ros1")
    cfg = tmp_path / "bag.toml"
    cfg.write_text(OVERRIDES + 'scan_odometry = "latest"\n')
    out = tmp_path / "out"
    assert main(["map", str(bag), "-o", str(out), "--config", str(cfg), "--particles", "3", "-q"]) == 0
    want = {"scan_angle_min_rad": -1.5, "scan_angle_increment_rad": 0.02, "laser_mount": [-0.04, 0.01, 0.1],
            "scan_odometry": "latest"}
    written = parse_toml((out / "config.toml").read_text())["input"]
    assert {k: written[k] for k in want} == want, written
    assert {k: json.loads((out / "run.json").read_text())["config"]["input"][k] for k in want} == want
    # Without them, config.toml says which odometry the scans got, and no overrides.
    assert main(["map", str(bag), "-o", str(tmp_path / "plain"), "--particles", "3", "-q"]) == 0
    assert parse_toml((tmp_path / "plain" / "config.toml").read_text())["input"] == {
        "laser_id": 1, "motion": "lodometry", "scan_odometry": "interpolate"}


@pytest.mark.parametrize(
    "text,needle",
    [
        ("scan_angle_increment_rad = 0.0", "[input] scan_angle_increment_rad: must be a non-zero angle"),
        ("scan_angle_min_rad = nan", "[input] scan_angle_min_rad: must be a finite angle"),
        ("laser_mount = [-0.04, 0.0]", "[input] laser_mount: must be [x, y, theta]"),
        ('laser_mount = "behind"', "line 2, column 15: [input] laser_mount: invalid type"),
        ('scan_odometry = "nearest"', "[input] scan_odometry: unknown variant `nearest`"),
        ("scan_angle_increment = 0.017", "unknown field `scan_angle_increment`"),
    ],
)
def test_bad_overrides_exit_2_naming_the_file_and_field(text, needle, room, tmp_path, capsys):
    bag = write_bag(room, tmp_path / "r.bag", "ros1")
    cfg = tmp_path / "bad.toml"
    cfg.write_text(f"[input]\n{text}\n")
    assert main(["map", str(bag), "-o", str(tmp_path / "out"), "-q", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{cfg}: " in err and needle in err, err


def real(name: str):
    bag, clf, relations = DATASETS / f"{name}.bag", DATASETS / f"{name}.clf.gz", DATASETS / f"{name}.relations"
    if not (bag.exists() and clf.exists() and relations.exists()):
        pytest.skip(f"needs {bag.name}, {clf.name} and {relations.name} in {DATASETS} (the shared datasets folder)")
    return bag, clf, relations


@pytest.mark.dataset
def test_intel_bag_with_its_config_gives_the_engine_the_logs_inputs():
    from fleetslam.config import load_config

    bag, clf, _ = real("intel")
    got = engine_inputs(bag, load_config(CONFIGS / "intel-bag.toml"))
    want = engine_inputs(clf)
    for key in ("stamps", "angle_min", "angle_increment"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert all(np.array_equal(a, b) for a, b in zip(got["ranges"], want["ranges"]))
    # The odometry each FLASER line carries, back from the bag's record order; the
    # headings come through quaternions, which round them by up to an ulp or two.
    np.testing.assert_array_equal(got["odometry"][:, :2], want["odometry"][:, :2])
    assert np.abs(got["odometry"][:, 2] - want["odometry"][:, 2]).max() <= 4.5e-16
    # The log's mount is the difference of two equal pose triples: zero, up to rounding.
    assert np.all(got["robot_from_laser"] == 0.0) and np.abs(want["robot_from_laser"]).max() < 1e-13
    # The bag says range_max 80 m, the log's reader 81.8 m: no reading lies between,
    # and the sensor model uses 30 m of either, so the same beams are returns.
    ranges = np.concatenate(want["ranges"])
    assert set(got["max_range"]) == {80.0} and set(want["max_range"]) == {81.8}
    assert not np.any((ranges >= 80.0) & (ranges < 81.8))


@pytest.mark.dataset
@pytest.mark.slow
@pytest.mark.parametrize("name", ["intel", "fr079"])
def test_real_bag_with_its_config_maps_like_the_log(name, tmp_path):
    # Intel: the engine's inputs are the log's (see above), and the filter's outputs
    # come out byte for byte the same (measured at seeds 1-3). Loop closing, whose
    # correlative searches pick among grid cells, turns the headings' last-ulp
    # differences into up to 0.4 mm, so Intel is compared with `[loops]` off. fr079:
    # the odometry poses its FLASER lines carry are not in the bag (interpolating
    # /odom comes within 2.7 mm of them on average), so the runs differ a little: at
    # seeds 1-3, 0.035 m against 0.034 m. Default config, seed 1, for both.
    bag, clf, relations = real(name)
    errors = {}
    bag_config = (CONFIGS / f"{name}-bag.toml").read_text()
    if name == "intel":
        (tmp_path / "bag.toml").write_text(bag_config + "\n[loops]\nenabled = false\n")
        (tmp_path / "log.toml").write_text("[loops]\nenabled = false\n")
    else:
        (tmp_path / "bag.toml").write_text(bag_config)
        (tmp_path / "log.toml").write_text("")
    for kind, path in (("bag", bag), ("log", clf)):
        assert main(["map", str(path), "-o", str(tmp_path / kind), "-q", "--config", str(tmp_path / f"{kind}.toml")]) == 0
        errors[kind] = relation_error(tmp_path / kind / "trajectory.tum", relations)
    if name == "intel":
        assert (tmp_path / "bag" / "trajectory.tum").read_bytes() == (tmp_path / "log" / "trajectory.tum").read_bytes(), errors
        assert (tmp_path / "bag" / "map.pgm").read_bytes() == (tmp_path / "log" / "map.pgm").read_bytes()
    else:
        assert abs(errors["bag"] - errors["log"]) < 0.005, errors
    assert errors["log"] < 0.04, errors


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
