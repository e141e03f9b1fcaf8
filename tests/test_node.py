"""`fleetslam node`: a team of node processes on loopback (explicit TCP endpoints,
no multicast), fed by a simulated team at 8x real time. One node is killed with
SIGKILL mid-run (and its log torn) and restarted, a listening node starts late, and
bad payloads are injected. At the end every node holds every record of every robot
exactly once and in order, all robots joined, and each node's map and trajectories
(closed on-line in the background, then once more over all the data) equal the
offline `fleetslam team` run's on the same logs."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh", reason="fleetslam node needs eclipse-zenoh (pip install eclipse-zenoh)")

pytestmark = pytest.mark.network

from fleetslam.net import free_loopback_ports, wire  # noqa: E402
from fleetslam.net.store import RobotLog  # noqa: E402

ROBOTS = ["robot0", "robot1", "robot2"]
TEAM = "alpha"
RATE = 8.0
SIM_TOML = """
[sim]
robots = 3
duration_s = 40.0
[[robots]]
start = [35.15, 21.15, 2.780602]
group = 0
[[robots]]
start = [35.15, 19.95, 1.010559]
group = 0
[[robots]]
start = [34.0, 20.5, 0.0]
group = 0
"""


def fleetslam(*args, **kw):
    return subprocess.run([sys.executable, "-m", "fleetslam", *map(str, args)], capture_output=True, text=True, **kw)


def source_lines(path: Path):
    return [line.strip() for line in path.read_text().splitlines()
            if line.strip() and not line.startswith("#") and line.split(None, 1)[0] in wire.UNDERSTOOD]


def log_lines(path: Path):
    return [line for line in path.read_text().splitlines() if not line.startswith("#")]


def status(data: Path):
    try:
        return json.loads((data / "node" / "status.json").read_text())
    except (OSError, ValueError):
        return None


@pytest.fixture(scope="module")
def sim_team(tmp_path_factory):
    root = tmp_path_factory.mktemp("node_sim")
    (root / "sim.toml").write_text(SIM_TOML)
    r = fleetslam("simulate", "-o", root / "team", "--config", root / "sim.toml", "-q")
    assert r.returncode == 0, r.stderr
    return root / "team"


def start_node(robot, data, port, peers, source=None, extra=()):
    args = [sys.executable, "-m", "fleetslam", "node", "--robot", robot, "--team", TEAM, "--data", data,
            "--listen", f"tcp/127.0.0.1:{port}", "--particles", "10", "--seed", "3", "--loops-period", "0.5", "-q", *extra]
    if peers:
        args += ["--connect", *[f"tcp/127.0.0.1:{p}" for p in peers]]
    if source is not None:
        args += ["--source", source, "--rate", str(RATE)]
    return subprocess.Popen(list(map(str, args)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def inject_bad_payloads(port):
    """From a session of its own: garbage, a foreign team's records, a malformed line,
    an unknown robot, all on this team's key expressions."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    s = zenoh.open(conf)
    try:
        time.sleep(0.5)
        good = "ODOM 0.0 0.0 0.0 0 0 0 1.0 h 1.0"
        bad = [
            ("robot0", b"\xff\x00 not json"),
            ("robot1", wire.encode_records(wire.Records("beta", "robot1", 0, [good]))),
            ("robot1", wire.encode_records(wire.Records(TEAM, "robot1", 5, ["ODOM 0 zero 0 0 0 0 1.0 h 1.0"]))),
            ("robot1", wire.encode_records(wire.Records(TEAM, "robot1", 0, ["ROBOTLASER1 torn"]))),
            ("intruder", wire.encode_records(wire.Records(TEAM, "intruder", 0, [good]))),
        ]
        for robot, payload in bad:
            s.put(wire.key(TEAM, "records", robot), payload)
        time.sleep(0.5)
    finally:
        s.close()


def test_a_team_of_nodes_loses_nothing_and_maps_as_offline(sim_team, tmp_path):
    ports = free_loopback_ports(4)
    data = [tmp_path / f"node{i}" for i in range(4)]
    t0 = time.monotonic()
    procs = {}
    try:
        for i, robot in enumerate(ROBOTS):
            extra = ("--bag-out", tmp_path / "node0.mcap") if i == 0 else ()
            procs[i] = start_node(robot, data[i], ports[i], ports[:i], sim_team / f"{robot}.clf", extra)
        # Kill robot1's node in the middle of its replay.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            s = status(data[1])
            if s and s["robots"]["robot1"]["records"] > 250:
                break
            time.sleep(0.1)
        else:
            pytest.fail("robot1's node did not get going")
        procs[1].send_signal(signal.SIGKILL)
        procs[1].wait()
        killed_at = status(data[1])["robots"]["robot1"]["records"]
        # As if the kill came in the middle of a write. (It may really have: then a
        # log already ends in part of a line, and the restart drops that part too.)
        torn = {}
        for robot in ROBOTS:
            log = data[1] / f"{robot}.clf"
            tail = len(log.read_bytes().rpartition(b"\n")[2]) if log.exists() else 0
            if tail or robot == "robot0":
                torn[robot] = tail + (len("ROBOTLASER1 0 -1.57 3.14") if robot == "robot0" else 0)
        with open(data[1] / "robot0.clf", "a") as f:
            f.write("ROBOTLASER1 0 -1.57 3.14")
        inject_bad_payloads(ports[0])
        procs[1] = start_node("robot1", data[1], ports[1], [ports[0], ports[2]], sim_team / "robot1.clf")
        restarted_at = time.monotonic() - t0
        # A node with no data of its own, started late, learns the team from a teammate.
        time.sleep(1.5)
        procs[3] = start_node("watcher", data[3], ports[3], [ports[2]])
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            ss = [status(d) for d in data]
            if all(s and s["mapper"]["done"] for s in ss):
                break
            time.sleep(0.2)
        else:
            pytest.fail(f"not all nodes finished: {[(s or {}).get('mapper') for s in ss]}")
        mapped_at = time.monotonic() - t0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
    for i, p in procs.items():
        assert p.returncode == 0, (i, p.stderr.read())
    runs = [json.loads((d / "node" / "run.json").read_text()) for d in data]

    # Every node holds every record of every robot: none lost, none twice, in order.
    for i, d in enumerate(data):
        for robot in ROBOTS:
            want = source_lines(sim_team / f"{robot}.clf")
            got = log_lines(d / f"{robot}.clf")
            assert got == want, f"node {i}: {robot}'s log differs ({len(got)} records, {len(want)} expected)"
            assert (d / f"{robot}.clf").read_text().endswith(f"# fleetslam end {len(want)}\n")
        assert runs[i]["robots"].keys() == set(ROBOTS)
    assert runs[1]["torn_bytes_dropped"] == torn
    assert runs[3]["counts"]["fetched"] > 0, "the late node caught up through queries"
    assert runs[1]["counts"]["fetched"] > 0, "the restarted node fetched what it missed"

    # Bad payloads were refused and counted.
    refused = runs[0]["refused"]
    assert refused["malformed"] >= 3 and refused["foreign_team"] >= 1 and refused["unknown_robot"] >= 1, refused

    # All joined; each node's map and trajectories equal the offline run's.
    off = tmp_path / "offline"
    r = fleetslam("team", data[0], "-o", off, "--particles", "10", "--seed", "3", "-q", "--bag-out", tmp_path / "offline.mcap")
    assert r.returncode == 0, r.stderr
    offline = json.loads((off / "run.json").read_text())
    assert all(v["joined"] for v in offline["robots"].values())
    # The nodes that mapped from the start closed the team's loops on-line too, in the
    # background, and that changed nothing at the end: they close them over all the
    # data as `fleetslam team` does.
    for i in (0, 2):
        assert runs[i]["counts"]["loop_closings"] >= 1, f"node {i}: {runs[i]['counts']}"
    edges = {k: v for k, v in offline["loops"].items() if k != "secs"}
    assert edges["encounter_edges"] > 0 and edges["motion_edges"] > 0, edges
    for i, d in enumerate(data):
        assert sorted(runs[i]["mapper"]["joined"]) == ROBOTS
        assert runs[i]["mapper"]["warnings"] == offline["warnings"], f"node {i}: other warnings"
        assert {k: v for k, v in runs[i]["loops"].items() if k != "secs"} == edges, f"node {i}: another graph"
        assert (d / "node" / "map.pgm").read_bytes() == (off / "map.pgm").read_bytes(), f"node {i}: map differs"
        for robot in ROBOTS:
            assert (d / "node" / "trajectories" / f"{robot}.tum").read_text() == \
                (off / "trajectories" / f"{robot}.tum").read_text(), f"node {i}: {robot}'s trajectory differs"
        assert (d / "node" / "config.toml").exists()
    # Node 0's --bag-out: the closed map, the paths and map -> <robot>/odom, as the offline run's.
    from test_team_bags import read_mcap

    def transforms(path):
        tfs = read_mcap(path)["/tf_static"][0][1].transforms
        return {t.child_frame_id: (t.transform.translation.x, t.transform.translation.y, t.transform.rotation.z)
                for t in tfs}

    node_tf, offline_tf = transforms(tmp_path / "node0.mcap"), transforms(tmp_path / "offline.mcap")
    assert sorted(node_tf) == sorted(offline_tf) == [f"{r}/odom" for r in ROBOTS]
    assert node_tf == offline_tf
    print(f"\nkilled robot1's node at {killed_at} records, restarted at {restarted_at:.1f} s; all mapped at "
          f"{mapped_at:.1f} s; late node fetched {runs[3]['counts']['fetched']} records; refused {refused}; "
          f"latency p50/p99 {[(x['latency_ms']['p50'], x['latency_ms']['p99']) for x in runs[:3]]} ms")


def test_a_log_drops_its_torn_tail_and_takes_records_once_in_order(tmp_path):
    path = tmp_path / "r.clf"
    log = RobotLog(path, "r")
    a, b, c = ("ODOM 0 0 0 0 0 0 %d.0 h %d.0" % (t, t) for t in (1, 2, 3))
    assert log.add(1, [b]) == (0, 0) and log.gap()      # ahead of a gap: held
    assert log.add(0, [a]) == (2, 0)                    # the gap filled: both appended
    assert log.add(0, [a, b]) == (0, 2)                 # duplicates
    log.set_end(3)
    assert log.add(2, [c]) == (1, 0) and log.complete
    log.close()
    with open(path, "a") as f:
        f.write("ODOM 0 0")
    again = RobotLog(path, "r")
    assert again.lines == [a, b, c] and again.end == 3 and again.torn_bytes_dropped == len("ODOM 0 0")
    assert path.read_text() == f"{a}\n{b}\n{c}\n# fleetslam end 3\n"
    again.close()


def test_payloads_are_checked():
    good = wire.encode_records(wire.Records(TEAM, "robot0", 0, ["ODOM 0 0 0 0 0 0 1.0 h 1.0"], sent=1.0))
    assert wire.decode_records(good, TEAM, ROBOTS, "robot0").lines
    cases = {
        b"[]": "malformed",
        b"[" * 100_000: "malformed",
        good.replace(b'"alpha"', b'"beta"'): "foreign_team",
        good: "unknown_robot",  # on another robot's key
        good.replace(b'"seq":0', b'"seq":-1'): "malformed",
        good.replace(b"ODOM 0 0 0", b"ODOM 0 x 0"): "malformed",
        good.replace(b"ODOM", b"TRUEPOS"): "malformed",
    }
    for payload, reason in cases.items():
        with pytest.raises(wire.Refused) as e:
            wire.decode_records(payload, TEAM, ROBOTS, "robot1" if reason == "unknown_robot" else "robot0")
        assert e.value.reason == reason, payload


def test_every_laser_the_engine_reads_goes_over_the_wire():
    for n in (1, 2, 3, 4):
        line = (f"ROBOTLASER{n} 0 -1.5708 3.1416 1.5708 81.9 0.01 0 3 1.0 2.0 3.0 0 "
                "0.1 0.0 0.0 0.0 0.0 0.0 0 0 0.5 0.5 0 1.0 h 1.0")
        payload = wire.encode_records(wire.Records(TEAM, "robot0", 0, [line], sent=1.0))
        assert wire.decode_records(payload, TEAM, ROBOTS, "robot0").lines == [line]
        assert wire.laser_of(line) == n


@pytest.mark.parametrize("args, message", [
    (["--rate", "0"], "--rate"),
    (["--team", "a/b"], "--team"),
    (["--source", "missing.clf"], "missing.clf"),
])
def test_node_usage_errors_exit_2(tmp_path, args, message):
    base = {"--robot": "robot0", "--team": TEAM, "--data": str(tmp_path / "d")}
    for k, v in zip(args[::2], args[1::2]):
        base[k] = v
    r = fleetslam("node", *[x for kv in base.items() for x in kv], cwd=tmp_path, timeout=30)
    assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr
