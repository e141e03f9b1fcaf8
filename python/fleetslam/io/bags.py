"""ROS bags in: one robot's scans and odometry from a ROS 1 bag (``.bag``) or a ROS 2
bag (a folder with ``metadata.yaml`` and sqlite3 ``.db3`` or ``.mcap`` storage, or a
bare ``.mcap`` file), read with ``rosbags`` (no ROS install).

What is read:

- scans: ``sensor_msgs/msg/LaserScan``, stamped by their header stamp; readings below
  ``range_min`` and non-finite ones are no-returns, and so are readings at or beyond
  ``range_max`` (the engine's max range). Scans are taken in the order they were
  taken: a ROS 1 bag's ``header.seq`` where it numbers them uniquely, else the bag's
  record order (stamps can jitter: Intel's by up to 0.9 s, so sorting by stamp
  would shuffle its scans).
- odometry: ``nav_msgs/msg/Odometry`` (header stamp, ``pose.pose``), or, when the bag
  has no Odometry topic, the ``/tf`` transforms from an odometry frame to the robot's
  base frame. The engine interpolates it at each scan's stamp, or, with ``[input]
  scan_odometry = "latest"``, holds the last odometry message before the scan in the
  bag's record order: a ROS 1 bag's messages in the order they were written (chunk,
  then place in it), which a bag made from a CARMEN log keeps where its stamps
  jitter; a ROS 2 bag's record time, odometry first at equal times. Each scan's and
  odometry message's place in that order goes to the engine as its ``line``.
- the laser's mount pose: ``/tf_static`` from the base frame to the scan's
  ``header.frame_id`` (chains are composed), projected to the plane; identity if absent.

The reader hands the engine each message's own geometry; ``[input]
scan_angle_min_rad``, ``scan_angle_increment_rad`` and ``laser_mount`` override it in
the engine, for bags and logs alike, and show in every run's config.toml.

Topics are found automatically when unambiguous (exactly one LaserScan topic; one
Odometry topic, else TF); ``scan_topic`` / ``odom_topic`` override. Every problem is a
:class:`~fleetslam.io.FormatError` that names the bag.
"""

from __future__ import annotations

import heapq
import math
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from fleetslam.geometry import compose
from fleetslam.io.errors import FormatError, PathLike

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"
DETECTION_TYPE = "geometry_msgs/msg/PoseStamped"
BAG_SUFFIXES = (".bag", ".mcap", ".db3")


def is_bag(path: PathLike) -> bool:
    """A ROS 1 bag, a ROS 2 bag folder (metadata.yaml), or a bare .mcap/.db3 file."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file())


def _stamp_secs(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _frame(name: str) -> str:
    return name.lstrip("/")


def _open(path: Path):
    from rosbags.highlevel import AnyReader

    if not path.exists():
        raise FileNotFoundError(2, "No such file or directory", os.fspath(path))
    # A .db3/.mcap file inside a bag folder: read the folder (its metadata.yaml).
    if path.is_file() and path.suffix.lower() in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        path = path.parent
    return AnyReader([path])


def _topics_line(connections) -> str:
    seen = sorted({(c.topic, c.msgtype) for c in connections})
    return ", ".join(f"{t} ({m})" for t, m in seen) or "none"


def _pick(bag: Path, connections, msgtype: str, topic: Optional[str], what: str, flag: str) -> Optional[str]:
    """The topic of `msgtype` to read: `topic` if given (checked), else the only one;
    None if there is none and `topic` was not given."""
    candidates = sorted({c.topic for c in connections if c.msgtype == msgtype})
    if topic is not None:
        types = {c.msgtype for c in connections if c.topic == topic}
        if not types:
            raise FormatError(bag, f"{flag} {topic}: no such topic (topics: {_topics_line(connections)})")
        if msgtype not in types:
            raise FormatError(bag, f"{flag} {topic}: is {', '.join(sorted(types))}, not {msgtype} (candidates: {', '.join(candidates) or 'none'})")
        return topic
    if len(candidates) > 1:
        raise FormatError(bag, f"{len(candidates)} {what} topics ({', '.join(candidates)}): pick one with {flag}")
    return candidates[0] if candidates else None


def _keyed_messages(reader, connections, rank: int):
    """``reader.messages(connections=connections)`` as (key, connection, time, raw): the
    keys of all messages sort in the bag's record order. ROS 1: (chunk position, offset
    in the chunk), the order the messages were written; ROS 2: (record time, `rank`)."""
    connections = list(connections)
    owners = {id(getattr(c, "owner", None)) for c in connections}
    indexes = getattr(getattr(connections[0], "owner", None), "indexes", None) if connections else None
    if reader.is2 or indexes is None or len(owners) != 1:
        for conn, t, raw in reader.messages(connections=connections):
            yield (t, rank), conn, t, raw
        return
    # rosbags' ROS 1 reader yields one bag's messages in the order of this merge of its
    # per-connection indexes; each index entry also says where the message lies.
    entries = heapq.merge(*[indexes[c.id] for c in connections])
    for entry, (conn, t, raw) in zip(entries, reader.messages(connections=connections)):
        if entry.time != t:
            raise RuntimeError("the bag's index and its messages disagree (record order unknown)")
        yield (entry.chunk_pos, entry.offset), conn, t, raw


def _tf_edges(reader, connections) -> Dict[Tuple[str, str], List[Tuple[float, Tuple[float, float, float], tuple]]]:
    """(parent, child) -> [(stamp, parent_from_child, record key)] of every transform on
    the topics (see `_keyed_messages` for the key)."""
    edges: Dict[Tuple[str, str], list] = {}
    for record, conn, _, raw in _keyed_messages(reader, connections, 0):
        msg = reader.deserialize(raw, conn.msgtype)
        for tf in msg.transforms:
            t, q = tf.transform.translation, tf.transform.rotation
            key = (_frame(tf.header.frame_id), _frame(tf.child_frame_id))
            edges.setdefault(key, []).append((_stamp_secs(tf.header.stamp), (t.x, t.y, _yaw(q)), record))
    return edges


def _mount(static: Dict[Tuple[str, str], list], laser_frame: str, base_frame: Optional[str]) -> Tuple[float, float, float]:
    """base_from_laser from the static transforms: walk up from the laser frame (to
    `base_frame` if known, else to the top of the chain); identity if none."""
    parent_of = {child: (parent, v[-1][1]) for (parent, child), v in static.items()}
    frame, base_from_laser, hops = laser_frame, (0.0, 0.0, 0.0), 0
    while frame != base_frame and frame in parent_of and hops < 32:
        parent, parent_from_frame = parent_of[frame]
        base_from_laser = tuple(float(v) for v in compose(parent_from_frame, base_from_laser))
        frame, hops = parent, hops + 1
    if base_frame is not None and frame != base_frame:
        return (0.0, 0.0, 0.0)  # the laser frame is not below the base frame
    return base_from_laser


def read_bag_arrays(path: PathLike, *, scan_topic: Optional[str] = None, odom_topic: Optional[str] = None) -> dict:
    """The scans, odometry and laser mount of one robot in a bag, as arrays (the
    keyword arguments of ``_native.log_from_arrays``, less ``source``), with each
    scan's and odometry message's place in the bag's record order (``scan_lines``,
    ``odom_lines``)."""
    bag = Path(path)
    reader = _open_checked(bag)
    try:
        return _read(bag, reader, scan_topic, odom_topic)
    except FormatError:
        raise
    except Exception as e:
        raise FormatError(bag, f"cannot read the bag: {type(e).__name__}: {e}") from None
    finally:
        reader.close()


def _read(bag: Path, reader, scan_topic: Optional[str], odom_topic: Optional[str]) -> dict:
    conns = reader.connections
    scan_topic = _pick(bag, conns, SCAN_TYPE, scan_topic, "LaserScan", "--scan-topic")
    if scan_topic is None:
        raise FormatError(bag, f"no {SCAN_TYPE} topic (topics: {_topics_line(conns)})")
    odom_from_tf = odom_topic is not None and any(c.topic == odom_topic and c.msgtype == TF_TYPE for c in conns)
    if not odom_from_tf:
        odom_topic = _pick(bag, conns, ODOM_TYPE, odom_topic, "Odometry", "--odom-topic")
    if odom_topic is None:
        odom_topic = "/tf" if any(c.topic == "/tf" and c.msgtype == TF_TYPE for c in conns) else None
        odom_from_tf = odom_topic is not None
    if odom_topic is None:
        raise FormatError(bag, f"no odometry: no {ODOM_TYPE} topic and no /tf (topics: {_topics_line(conns)})")

    # Scans, by header stamp.
    stamps, ranges, angle_min, angle_inc, max_range, seqs, scan_keys = [], [], [], [], [], [], []
    laser_frame = None
    for key, conn, _, raw in _keyed_messages(reader, [c for c in conns if c.topic == scan_topic], 1):
        msg = reader.deserialize(raw, conn.msgtype)
        scan_keys.append(key)
        if not reader.is2:
            seqs.append(struct.unpack_from("<I", raw, 0)[0])  # ROS 1 Header: seq comes first
        r = np.asarray(msg.ranges, dtype=np.float32).copy()
        r[~(r >= msg.range_min)] = np.nan  # below range_min (or NaN): no return
        stamps.append(_stamp_secs(msg.header.stamp))
        ranges.append(r)
        angle_min.append(msg.angle_min)
        angle_inc.append(msg.angle_increment)
        max_range.append(msg.range_max)
        laser_frame = laser_frame or _frame(msg.header.frame_id)

    # Odometry: Odometry messages, or the odom -> base transforms on /tf.
    odom_stamps, odom_poses, odom_keys, base_frame = [], [], [], None
    odom_conns = [c for c in conns if c.topic == odom_topic]
    if not odom_from_tf:
        for key, conn, _, raw in _keyed_messages(reader, odom_conns, 0):
            msg = reader.deserialize(raw, conn.msgtype)
            p = msg.pose.pose
            odom_keys.append(key)
            odom_stamps.append(_stamp_secs(msg.header.stamp))
            odom_poses.append((p.position.x, p.position.y, _yaw(p.orientation)))
            base_frame = base_frame or _frame(msg.child_frame_id) or None
    else:
        edges = _tf_edges(reader, odom_conns)
        odom_edges = [k for k in edges if "odom" in k[0] and k[1] != laser_frame]
        if len(odom_edges) != 1:
            pairs = ", ".join(f"{p}->{c}" for p, c in sorted(edges)) or "none"
            raise FormatError(bag, f"{odom_topic}: {'no' if not odom_edges else len(odom_edges)} odom->base transforms "
                                   f"to take as odometry (transforms: {pairs}); name an Odometry topic with --odom-topic")
        base_frame = odom_edges[0][1]
        for stamp, pose, key in edges[odom_edges[0]]:
            odom_stamps.append(stamp)
            odom_poses.append(pose)
            odom_keys.append(key)

    static_conns = [c for c in conns if c.topic == "/tf_static" and c.msgtype == TF_TYPE]
    mount = _mount(_tf_edges(reader, static_conns), laser_frame or "", base_frame) if static_conns else (0.0, 0.0, 0.0)

    unique_seqs = len(seqs) == len(stamps) and len(set(seqs)) == len(seqs)
    order = np.argsort(np.asarray(seqs), kind="stable") if unique_seqs else np.arange(len(stamps))
    odom_order = np.argsort(np.asarray(odom_stamps, dtype=np.float64), kind="stable")
    # Each message's place in the record order (scans and odometry together), from 1;
    # TF messages holding several odometry transforms give them consecutive places.
    keys = [(k, 1, i) for i, k in enumerate(scan_keys)] + [(k, 0, i) for i, k in enumerate(odom_keys)]
    scan_lines, odom_lines = [0] * len(scan_keys), [0] * len(odom_keys)
    for place, (_, kind, i) in enumerate(sorted(keys), start=1):
        (scan_lines if kind else odom_lines)[i] = place
    return dict(
        scan_stamps=np.asarray(stamps, dtype=np.float64)[order],
        ranges=[ranges[i] for i in order],
        angle_min=np.asarray(angle_min, dtype=np.float64)[order],
        angle_increment=np.asarray(angle_inc, dtype=np.float64)[order],
        max_range=np.asarray(max_range, dtype=np.float64)[order],
        robot_from_laser=tuple(float(v) for v in mount),
        odom_stamps=np.asarray(odom_stamps, dtype=np.float64)[odom_order],
        odom_poses=np.asarray(odom_poses, dtype=np.float64).reshape(-1, 3)[odom_order],
        scan_lines=[scan_lines[i] for i in order],
        odom_lines=[odom_lines[i] for i in odom_order],
    )


def read_bag(path: PathLike, *, scan_topic: Optional[str] = None, odom_topic: Optional[str] = None):
    """One robot's bag as the engine's ``CarmenLog`` (the class ``read_carmen`` returns)."""
    from fleetslam import _native

    return _native.log_from_arrays(os.fspath(path), **read_bag_arrays(path, scan_topic=scan_topic, odom_topic=odom_topic))


def read_input(path: PathLike, *, scan_topic: Optional[str] = None, odom_topic: Optional[str] = None):
    """A CARMEN log or a ROS bag, by its suffix (or a bag folder's metadata.yaml)."""
    from fleetslam import _native

    if is_bag(path):
        return read_bag(path, scan_topic=scan_topic, odom_topic=odom_topic)
    if scan_topic is not None or odom_topic is not None:
        raise FormatError(path, "--scan-topic and --odom-topic apply to ROS bags (.bag, .mcap, .db3, or a bag folder)")
    return _native.read_carmen(path)


def _open_checked(bag: Path):
    try:
        reader = _open(bag)
        reader.open()
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError):
        raise
    except Exception as e:  # rosbags raises its own errors, and others on garbage
        raise FormatError(bag, f"not a readable ROS bag: {e}") from None
    return reader


def _namespace(topic: str) -> Optional[str]:
    parts = topic.strip("/").split("/")
    return parts[0] if len(parts) >= 2 and parts[0] else None


@dataclass(frozen=True)
class TeamTopics:
    """A team bag's topic names, `{robot}` standing for each robot's name (`fleetslam
    team BAG --scan-topic /{robot}/front/scan ...`)."""

    scan: str = "/{robot}/scan"
    odom: str = "/{robot}/odom"
    detections: str = "/{robot}/detections"

    def problem(self) -> Optional[str]:
        """What is wrong with the patterns, or None."""
        for flag, pattern in (("--scan-topic", self.scan), ("--odom-topic", self.odom), ("--detections-topic", self.detections)):
            if pattern.count("{robot}") != 1 or not pattern.startswith("/"):
                return f"{flag} {pattern!r}: a topic pattern starts with / and holds {{robot}} once, e.g. /{{robot}}/scan"
        return None

    def robot_of(self, scan_topic: str) -> Optional[str]:
        """The robot whose scan topic this is, if it matches the scan pattern."""
        head, tail = self.scan.split("{robot}")
        if scan_topic.startswith(head) and scan_topic.endswith(tail) and len(scan_topic) > len(head) + len(tail):
            name = scan_topic[len(head):len(scan_topic) - len(tail)]
            return name if "/" not in name else None
        return None


def read_team_bag(path: PathLike, *, topics: Optional[TeamTopics] = None) -> Dict[str, object]:
    """A team bag as one ``CarmenLog`` per robot (name -> log). Without `topics`, the
    robots are the namespaces with a LaserScan topic: ``/<robot>/scan`` (the
    namespace's only LaserScan topic), ``/<robot>/odom`` (``nav_msgs/msg/Odometry``;
    else the namespace's only Odometry topic) and, optionally, ``/<robot>/detections``:
    ``geometry_msgs/msg/PoseStamped``, the observed robot's pose in the observer's
    base frame, with the observed robot's name in ``header.frame_id``. With `topics`,
    the robots are the names that fill its scan pattern, and each robot's topics are
    exactly its patterns'."""
    from fleetslam import _native

    bag = Path(path)
    reader = _open_checked(bag)
    try:
        conns = reader.connections
        if topics is None:
            robots = sorted({ns for c in conns if c.msgtype == SCAN_TYPE and (ns := _namespace(c.topic))})
            where = f"/<robot>/... {SCAN_TYPE} topic"
        else:
            robots = sorted({r for c in conns if c.msgtype == SCAN_TYPE and (r := topics.robot_of(c.topic))})
            where = f"{SCAN_TYPE} topic named {topics.scan}"
        if not robots:
            raise FormatError(bag, f"not a team bag: no {where} (topics: {_topics_line(conns)})")
        logs = {}
        for robot in robots:
            mine = [c for c in conns if _namespace(c.topic) == robot]
            if topics is None:
                scans = sorted({c.topic for c in mine if c.msgtype == SCAN_TYPE})
                if len(scans) > 1:
                    raise FormatError(bag, f"robot {robot}: {len(scans)} LaserScan topics ({', '.join(scans)}); a team bag has one per robot")
                odoms = sorted({c.topic for c in mine if c.msgtype == ODOM_TYPE})
                odom = f"/{robot}/odom" if f"/{robot}/odom" in odoms else (odoms[0] if len(odoms) == 1 else None)
                if odom is None:
                    raise FormatError(bag, f"robot {robot}: {'no' if not odoms else len(odoms)} {ODOM_TYPE} topics under /{robot}/ "
                                           f"(expected /{robot}/odom)")
                detections = f"/{robot}/detections"
            else:
                scans = [topics.scan.format(robot=robot)]
                odom = topics.odom.format(robot=robot)
                if not any(c.topic == odom and c.msgtype == ODOM_TYPE for c in conns):
                    raise FormatError(bag, f"robot {robot}: no {ODOM_TYPE} topic {odom} (--odom-topic {topics.odom}; topics: {_topics_line(conns)})")
                detections = topics.detections.format(robot=robot)
            try:
                arrays = _read(bag, reader, scans[0], odom)
            except FormatError:
                raise
            except Exception as e:
                raise FormatError(bag, f"robot {robot}: cannot read the bag: {type(e).__name__}: {e}") from None
            det_stamps, det_names, det_poses = [], [], []
            det_conns = [c for c in conns if c.topic == detections and c.msgtype == DETECTION_TYPE]
            for conn, _, raw in reader.messages(connections=det_conns) if det_conns else ():
                msg = reader.deserialize(raw, conn.msgtype)
                p = msg.pose
                det_stamps.append(_stamp_secs(msg.header.stamp))
                det_names.append(_frame(msg.header.frame_id))
                det_poses.append((p.position.x, p.position.y, _yaw(p.orientation)))
            logs[robot] = _native.log_from_arrays(
                f"{bag} (robot {robot})", **arrays,
                detection_stamps=np.asarray(det_stamps, dtype=np.float64),
                detection_names=det_names,
                detection_poses=np.asarray(det_poses, dtype=np.float64).reshape(-1, 3))
        return logs
    finally:
        reader.close()


def write_team_bag(team_dir: PathLike, out_path: PathLike, *, topics: Optional[TeamTopics] = None) -> Path:
    """Writes a team dataset folder (``<robot>.clf[.gz]`` logs, read by the engine's
    CARMEN reader: their front laser's scans, each with the odometry pose it carries,
    and their ROBOTSEEN lines) as a ROS 2 team bag in the convention
    :func:`read_team_bag` reads: per robot ``/<robot>/scan`` (LaserScan, frame
    ``<robot>/laser``), ``/<robot>/odom`` (Odometry ``<robot>/odom`` ->
    ``<robot>/base_link``, one message per scan: the odometry pose the scan carries),
    ``/<robot>/detections`` (PoseStamped, frame_id = the observed robot), and the laser
    mounts (the first scan's) on ``/tf_static``. `out_path` ending in ``.mcap`` is one
    MCAP file; anything else a ROS 2 bag folder (MCAP storage). `topics` renames the
    scan, odometry and detection topics."""
    import shutil
    import tempfile

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from fleetslam import _native
    from fleetslam.io.teamfolder import team_logs

    names = topics or TeamTopics()
    out = Path(out_path)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    zeros36 = np.zeros(36)

    def header(t: float, frame: str):
        sec = int(math.floor(t))
        ns = int(round((t - sec) * 1e9))
        if ns >= 1_000_000_000:
            sec, ns = sec + 1, ns - 1_000_000_000
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id=frame)

    def quat(th: float):
        return T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))

    def pose(p):
        return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=0.0),
                                           orientation=quat(float(p[2])))

    vec0 = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    messages = []  # (stamp, order, topic, msgtype, msg)
    mounts = []
    t_first = math.inf
    for name, log_path in team_logs(team_dir):
        log = _native.read_carmen(os.fspath(log_path))  # (its errors name the file, line and field)
        records = log.scan_records()  # laser 1, each scan's own odometry, as the mappers read it
        stamps = records["stamps"]
        if not len(stamps):
            raise FormatError(log_path, "no laser scans to write")
        t_first = min(t_first, float(stamps[0]))
        mount = records["robot_from_laser"][0]
        mounts.append(T["geometry_msgs/msg/TransformStamped"](
            header=header(float(stamps[0]), f"{name}/base_link"), child_frame_id=f"{name}/laser",
            transform=T["geometry_msgs/msg/Transform"](
                translation=T["geometry_msgs/msg/Vector3"](x=float(mount[0]), y=float(mount[1]), z=0.0),
                rotation=quat(float(mount[2])))))
        for i, stamp in enumerate(stamps):
            stamp = float(stamp)
            ranges = records["ranges"][i]
            n, angle_min, inc = len(ranges), float(records["angle_min"][i]), float(records["angle_increment"][i])
            twist = T["geometry_msgs/msg/TwistWithCovariance"](twist=T["geometry_msgs/msg/Twist"](linear=vec0, angular=vec0),
                                                               covariance=zeros36)
            odom = T[ODOM_TYPE](header=header(stamp, f"{name}/odom"), child_frame_id=f"{name}/base_link",
                                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(records["odometry"][i]),
                                                                               covariance=zeros36),
                                twist=twist)
            scan = T[SCAN_TYPE](header=header(stamp, f"{name}/laser"), angle_min=angle_min,
                                angle_max=angle_min + inc * max(n - 1, 0), angle_increment=inc,
                                time_increment=0.0, scan_time=0.0, range_min=0.0,
                                range_max=float(records["max_range"][i]),
                                ranges=np.asarray(ranges, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32))
            messages.append((stamp, 0, names.odom.format(robot=name), ODOM_TYPE, odom))
            messages.append((stamp, 1, names.scan.format(robot=name), SCAN_TYPE, scan))
        for stamp, observed, p in log.detections():
            messages.append((stamp, 2, names.detections.format(robot=name), DETECTION_TYPE,
                             T[DETECTION_TYPE](header=header(stamp, observed), pose=pose(p))))
    messages.sort(key=lambda m: (m[0], m[1]))

    out.parent.mkdir(parents=True, exist_ok=True)
    bare = out.suffix.lower() == ".mcap"
    tmp = Path(tempfile.mkdtemp(prefix=".team-bag-", dir=out.parent)) if bare else None
    bag_dir = tmp / "bag" if bare else out
    try:
        with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns = {}

            def conn(topic, msgtype):
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
                return conns[topic]

            writer.write(conn("/tf_static", TF_TYPE), int(round(t_first * 1e9)),
                         ts.serialize_cdr(T[TF_TYPE](transforms=mounts), TF_TYPE))
            for stamp, _, topic, msgtype, msg in messages:
                writer.write(conn(topic, msgtype), int(round(stamp * 1e9)), ts.serialize_cdr(msg, msgtype))
        if bare:
            shutil.move(os.fspath(next(bag_dir.glob("*.mcap"))), os.fspath(out))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def write_results_mcap(
    out: PathLike,
    prob: np.ndarray,
    resolution_m: float,
    origin_xy: Tuple[float, float],
    paths: Dict[str, Tuple[np.ndarray, np.ndarray]],
    *,
    transforms: Optional[Dict[str, Tuple[float, float, float]]] = None,
) -> Path:
    """Writes a run's results as one ROS 2 MCAP file (CDR): the map as
    ``nav_msgs/msg/OccupancyGrid`` on ``/map`` (frame ``map``; occupancy 0-100, -1
    unknown, row 0 the lowest y as ROS wants), each path as ``nav_msgs/msg/Path``
    on ``topic`` for every ``topic -> (stamps, poses)`` of `paths`, and, if
    `transforms` is given, one ``tf2_msgs/msg/TFMessage`` on ``/tf_static`` holding a
    ``map -> child`` transform (map_from_child, x y theta) for every ``child -> pose``."""
    import shutil
    import tempfile

    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types

    def stamp(t: float):
        sec = int(math.floor(t))
        return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=min(int(round((t - sec) * 1e9)), 999_999_999))

    def pose(x: float, y: float, theta: float):
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))

    last = max((float(s[-1]) for s, _ in paths.values() if len(s)), default=0.0)
    h, w = prob.shape
    data = np.where(np.isnan(prob), -1, np.rint(np.nan_to_num(prob) * 100)).astype(np.int8).ravel()
    grid = T["nav_msgs/msg/OccupancyGrid"](
        header=T["std_msgs/msg/Header"](stamp=stamp(last), frame_id="map"),
        info=T["nav_msgs/msg/MapMetaData"](map_load_time=stamp(last), resolution=float(resolution_m), width=w, height=h,
                                           origin=pose(origin_xy[0], origin_xy[1], 0.0)),
        data=data)
    tmp = Path(tempfile.mkdtemp(prefix=".bag-out-", dir=out.parent if out.parent.exists() else None))
    try:
        bag_dir = tmp / "bag"
        with Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conn = writer.add_connection("/map", "nav_msgs/msg/OccupancyGrid", typestore=ts)
            writer.write(conn, int(last * 1e9), ts.serialize_cdr(grid, "nav_msgs/msg/OccupancyGrid"))
            for topic, (stamps, poses) in paths.items():
                msg = T["nav_msgs/msg/Path"](
                    header=T["std_msgs/msg/Header"](stamp=stamp(last), frame_id="map"),
                    poses=[T["geometry_msgs/msg/PoseStamped"](header=T["std_msgs/msg/Header"](stamp=stamp(t), frame_id="map"),
                                                              pose=pose(*p)) for t, p in zip(stamps, poses)])
                conn = writer.add_connection(topic, "nav_msgs/msg/Path", typestore=ts)
                writer.write(conn, int(last * 1e9), ts.serialize_cdr(msg, "nav_msgs/msg/Path"))
            if transforms:
                tfs = [T["geometry_msgs/msg/TransformStamped"](
                    header=T["std_msgs/msg/Header"](stamp=stamp(last), frame_id="map"), child_frame_id=child,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=0.0),
                        rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2))))
                    for child, (x, y, th) in transforms.items()]
                conn = writer.add_connection("/tf_static", TF_TYPE, typestore=ts)
                writer.write(conn, int(last * 1e9), ts.serialize_cdr(T[TF_TYPE](transforms=tfs), TF_TYPE))
        files = list(bag_dir.glob("*.mcap"))
        shutil.move(os.fspath(files[0]), os.fspath(out))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
