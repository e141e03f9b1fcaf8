"""`fleetslam simulate` -> `fleetslam team` -> `fleetslam eval team` on simulated teams.

Every robot follows a scripted route (sim.toml ``[[robots]] start`` and ``route``), so
who meets whom, and when, is fixed by the simulator seed. The generated floor plan
depends on that seed too: every coordinate below is for ``SIM_SEED = 1``'s world,
36 x 22 m, a corridor ring (centre lines y = 5.5 and y = 16.5, x = 5.5 and x = 30.5)
around an inner block, rooms outside it; the top-left room (x 0-6.3, y 17.5-22) has
its door at x = 5.45 and the top-right room (x 29.7-36) its door at x = 30.65.

- The relay (teams of 2, 3 and 4 robots, the first N of ``RELAY_STARTS``), no two in
  sight of each other at the start: robot1 drives west along the bottom corridor into
  robot0's view, then back east and up the right corridor, where robot2 (out of a
  room) waits at the top-right corner; robot3 leaves the top-left room and drives
  east along the top corridor into robot2's view. So robot1 joins by robot0, robot2
  by robot1, robot3 by robot2, each by a causal encounter at a later time.
- The paper's Fig. 8: robot2 starts beside robot1 and goes into the top-right room at
  once; robot1 drives to robot0 and is seen there ~50 s later. robot2 meets nobody
  else, so it can join only through robot1's acausal instance.

- Without a detector (``[detector] range_m = 0``): the simulator's own team, whose
  robots join where their scans fit the map (``[team] join_by_overlap``), and a
  robot of another floor plan beside the relay's robot0, which must never join.

The encounter tests turn the joins by overlap off (``run_team``'s ``overlap``): they
check the paper's joins, which a join by overlap would otherwise come before.

Bounds (ATE, map precision and recall) come from runs of these teams with team seeds
1-6 at ``PARTICLES`` particles (the numbers are in the comments beside them): a bound
that only held for the one seed the tests use would break on any harmless change to
the filter's random draws.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import pytest

from fleetslam.evaluation.team import evaluate_team
from fleetslam.io import read_tum

SIM_SEED = 1
TEAM_SEED = 1
PARTICLES = 15
#: A join comes at the first sighting by a robot in the map (a robot standing still
#: is queued at its scan nearest the sighting, though decimation skipped it); the
#: slack only covers the stamps' rounding.
JOIN_SLACK_S = 0.5

RELAY_STARTS = [[5.5, 5.5, 1.5708], [30.5, 9.0, -1.5708], [33.5, 21.0, 3.14159], [3.0, 21.0, 0.0]]
RELAY_ROUTES = [
    # robot0 (origin): up the left corridor and back, then a little east; stops at (9, 5.5).
    [[5.5, 10.0], [5.5, 5.5], [9.0, 5.5]],
    # robot1: west along the bottom corridor into robot0's view, back east, up the right corridor.
    [[30.5, 5.5], [15.0, 5.5], [30.5, 5.5], [30.5, 13.0]],
    # robot2: two rounds of the top-right room, then out to the top-right corner, where it stops.
    [[35.0, 21.0], [35.0, 18.5], [31.5, 18.5], [31.5, 21.0], [35.0, 21.0], [35.0, 18.5], [30.65, 18.3], [30.5, 16.5]],
    # robot3: two rounds of the top-left room, then east along the top corridor.
    [[1.0, 21.0], [1.0, 18.5], [4.5, 18.5], [4.5, 21.0], [1.0, 21.0], [1.0, 18.5], [4.5, 18.5], [5.45, 17.0],
     [5.5, 16.5], [24.0, 16.5]],
]
#: Simulated seconds per team size: each robot's join plus 40 s or more.
RELAY_DURATION_S = {2: 120.0, 3: 150.0, 4: 180.0}

FIG8_STARTS = [[5.5, 5.5, 1.5708], [30.5, 15.2, -1.5708], [30.6, 16.5, 1.5708]]
FIG8_ROUTES = [
    [[5.5, 10.0], [5.5, 5.5], [9.0, 5.5]],
    # robot1: down the right corridor, west along the bottom one into robot0's view.
    [[30.5, 5.5], [15.0, 5.5]],
    # robot2: 1.3 m from robot1 at t = 0, through the door into the top-right room, stays there.
    [[30.65, 18.5], [33.0, 21.0], [35.0, 21.0], [35.0, 18.5], [32.0, 18.5]],
]
FIG8_DURATION_S = 120.0

# ATE RMSE bounds (m) per team size, mode and robot (robot0 first), from team seeds 1-6
# at PARTICLES particles: max(2 x seed 1's, 1.25 x the worst seed's, 0.1 m) rounded up
# to 0.05 m. Measured (seed 1 / worst of 1-6):
#   2 robots virtual 0.030/0.032 0.043/0.056; join 0.064/0.076 0.106/0.137
#   3 robots virtual 0.026/0.074 0.057/0.095 0.047/0.105; join 0.084/0.121 0.081/0.098 0.099/0.169
#   4 robots virtual 0.038/0.244 0.057/0.100 0.054/0.078 0.078/0.267;
#            join 0.101/0.168 0.072/0.104 0.065/0.107 0.087/0.224
RELAY_ATE_BOUND_M = {
    2: {"virtual": [0.1, 0.1], "join": [0.15, 0.25]},
    3: {"virtual": [0.1, 0.15, 0.15], "join": [0.2, 0.2, 0.25]},
    4: {"virtual": [0.35, 0.15, 0.15, 0.35], "join": [0.25, 0.15, 0.15, 0.3]},
}
# Map: (occupied precision, occupied recall of the observed walls) at least 0.8 x the
# worst of seeds 1-6, rounded down to 0.05. Measured (seed 1 / worst):
#   2 virtual P 0.984/0.962 R 0.927/0.927; join P 0.841/0.786 R 0.899/0.873
#   3 virtual P 0.955/0.810 R 0.928/0.876; join P 0.812/0.745 R 0.884/0.853
#   4 virtual P 0.925/0.650 R 0.942/0.756; join P 0.816/0.689 R 0.870/0.772
RELAY_MAP_BOUND = {
    2: {"virtual": (0.75, 0.7), "join": (0.6, 0.65)},
    3: {"virtual": (0.6, 0.7), "join": (0.55, 0.65)},
    4: {"virtual": (0.5, 0.6), "join": (0.55, 0.6)},
}
# Fig. 8, the same rules. Measured: virtual 0.047/0.094 0.041/0.059 0.074/0.104,
# P 0.969/0.848 R 0.952/0.884; join 0.017/0.030 0.009/0.032, P 0.992/0.912 R 0.894/0.864.
FIG8_ATE_BOUND_M = {"virtual": [0.15, 0.1, 0.15], "join": [0.1, 0.1]}
FIG8_MAP_BOUND = {"virtual": (0.65, 0.7), "join": (0.7, 0.65)}


# --------------------------------------------------------------------------
# Helpers


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fleetslam", *args], capture_output=True, text=True, timeout=300)


def sim_config(duration_s: float, starts: List[List[float]], routes: List[List[List[float]]]) -> str:
    text = f"[sim]\nseed = {SIM_SEED}\nrobots = {len(starts)}\nduration_s = {duration_s}\n"
    for start, route in zip(starts, routes):
        text += f"\n[[robots]]\nstart = {start}\nroute = {route}\n"
    return text


def simulate(folder: Path, config: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sim_in.toml").write_text(config)
    data = folder / "data"
    r = run_cli("simulate", "-o", str(data), "--config", str(folder / "sim_in.toml"), "-q")
    assert r.returncode == 0, r.stderr
    return data


def run_team(data: Path, out: Path, mode: str, seed: int = TEAM_SEED, overlap: bool = False, team: str = "") -> Dict:
    """`fleetslam team` at PARTICLES; joins by map overlap only with `overlap`; `team`:
    more `[team]` lines."""
    out.parent.mkdir(parents=True, exist_ok=True)
    config = out.parent / f"{out.name}-config.toml"
    config.write_text(f"[team]\njoin_by_overlap = {'true' if overlap else 'false'}\n{team}")
    r = run_cli("team", str(data), "-o", str(out), "--particles", str(PARTICLES), "--seed", str(seed),
                "--mode", mode, "--config", str(config), "-q")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr and "panicked" not in r.stderr, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["mode"] == mode and run["origin"] == "robot0" and not run["interrupted"]
    return run


def sightings(data: Path) -> List[Tuple[float, str, str]]:
    """Every ROBOTSEEN of the logs: (stamp, observer, observed), in time order."""
    seen = []
    for log in sorted(data.glob("robot*.clf")):
        for line in log.read_text().splitlines():
            if line.startswith("ROBOTSEEN "):
                f = line.split()
                seen.append((float(f[5]), log.stem, f[1]))
    return sorted(seen)


def encounters(out: Path) -> List[Dict[str, str]]:
    with open(out / "encounters.csv", newline="") as f:
        return list(csv.DictReader(f))


def first_causal_sighting(seen, robot: str, robots: Dict) -> Optional[Tuple[float, str]]:
    """The first sighting of `robot` by a robot whose causal data is in the map at that
    time (joined at or before it, per run.json): where join mode should join it."""
    for t, observer, observed in seen:
        o = robots[observer]
        if observed == robot and o["joined"] and o["via"] != "acausal" and o["joined_at"] <= t:
            return t, observer
    return None


def truth_stamps(data: Path, robot: str) -> np.ndarray:
    return read_tum(data / "truth" / f"{robot}.tum")[0]


def check_virtual(data: Path, out: Path, run: Dict, names: List[str]):
    """Every robot joined, every scan of every robot in the map; returns the evaluation."""
    ev = evaluate_team(out, data, write_outputs=False)
    for name in names:
        r = run["robots"][name]
        assert r["joined"], (name, r)
        assert r["scans"] == len(truth_stamps(data, name)) and r["scans_in_map"] == r["scans"], (name, r)
        assert r["in_map_span"] == [r["first_stamp"], r["last_stamp"]], (name, r)
        stamps, _ = read_tum(out / "trajectories" / f"{name}.tum")
        np.testing.assert_allclose(stamps, truth_stamps(data, name), atol=1e-6)
        assert ev.robots[name].coverage == 1.0, name
    return ev


def check_map(ev, bound: Tuple[float, float], label: str) -> None:
    m = ev.map
    assert m is not None, ev.map_note
    precision_min, recall_min = bound
    assert m.occupied_precision >= precision_min, (label, m.occupied_precision)
    assert m.occupied_recall_observed >= recall_min, (label, m.occupied_recall_observed)


# --------------------------------------------------------------------------
# Teams of 2, 3 and 4 that start far apart and meet one after the other


@pytest.fixture(scope="module", params=[2, 3, 4], ids=lambda n: f"{n}robots")
def relay(request, tmp_path_factory) -> Tuple[int, Path]:
    n = request.param
    folder = tmp_path_factory.mktemp(f"relay{n}")
    data = simulate(folder, sim_config(RELAY_DURATION_S[n], RELAY_STARTS[:n], RELAY_ROUTES[:n]))
    seen = sightings(data)
    # Far apart: nobody sees anybody in the first 30 s.
    assert seen and seen[0][0] > 30.0, seen[:3]
    return n, data


def test_relay_virtual_mode_maps_every_scan_of_every_robot(relay, tmp_path: Path) -> None:
    n, data = relay
    names = [f"robot{i}" for i in range(n)]
    run = run_team(data, tmp_path / "out", "virtual")
    assert set(run["robots"]) == set(names)
    ev = check_virtual(data, tmp_path / "out", run, names)
    # Each robot joined by the one before it in the relay, through a causal encounter.
    for i in range(1, n):
        r = run["robots"][f"robot{i}"]
        assert r["via"] == "causal" and r["joined_by"] == f"robot{i - 1}", (i, r)
    for i, name in enumerate(names):
        bound = RELAY_ATE_BOUND_M[n]["virtual"][i]
        assert ev.robots[name].ate_rmse_m < bound, (name, ev.robots[name].ate_rmse_m, bound)
    check_map(ev, RELAY_MAP_BOUND[n]["virtual"], f"{n} robots, virtual")


def test_relay_join_mode_maps_each_robot_from_its_join_on(relay, tmp_path: Path) -> None:
    n, data = relay
    names = [f"robot{i}" for i in range(n)]
    out = tmp_path / "out"
    run = run_team(data, out, "join")
    ev = evaluate_team(out, data, write_outputs=False)
    seen = sightings(data)
    rows = encounters(out)
    origin = run["robots"]["robot0"]
    assert origin["via"] == "origin" and origin["scans_in_map"] == origin["scans"]
    assert ev.robots["robot0"].coverage == 1.0
    join_times = [origin["first_stamp"]]
    for i in range(1, n):
        name = f"robot{i}"
        r = run["robots"][name]
        assert r["joined"] and r["via"] == "causal" and r["joined_by"] == f"robot{i - 1}", (name, r)
        # Where the logs say: at the first sighting by a robot already in the map
        # (within JOIN_SLACK_S), by an encounter of joined_by at that stamp.
        first = first_causal_sighting(seen, name, run["robots"])
        assert first is not None and first[1] == r["joined_by"], (name, first, r)
        assert first[0] <= r["joined_at"] <= first[0] + JOIN_SLACK_S, (name, first, r)
        joined = [e for e in rows if e["observed"] == name and e["outcome"] == "joined"]
        assert len(joined) == 1, (name, joined)
        assert joined[0]["observer"] == r["joined_by"] and joined[0]["instance"] == "causal"
        assert float(joined[0]["stamp"]) == pytest.approx(r["joined_at"], abs=1e-6)
        # Only the scans from the join on are in the map.
        stamps, _ = read_tum(out / "trajectories" / f"{name}.tum")
        assert abs(stamps[0] - r["joined_at"]) <= 1.0, (name, stamps[0], r["joined_at"])
        truth = truth_stamps(data, name)
        after = truth[truth >= stamps[0] - 1e-6]
        np.testing.assert_allclose(stamps, after, atol=1e-6)
        assert r["scans_in_map"] == len(after) < r["scans"], (name, r)
        assert ev.robots[name].coverage == pytest.approx(len(after) / len(truth))
        assert 0.0 < ev.robots[name].coverage < 1.0
        join_times.append(r["joined_at"])
    # One after the other: each join at least 10 s after the one before.
    assert all(b > a + 10.0 for a, b in zip(join_times, join_times[1:])), join_times
    for i, name in enumerate(names):
        bound = RELAY_ATE_BOUND_M[n]["join"][i]
        assert ev.robots[name].ate_rmse_m < bound, (name, ev.robots[name].ate_rmse_m, bound)
    check_map(ev, RELAY_MAP_BOUND[n]["join"], f"{n} robots, join")


# --------------------------------------------------------------------------
# Fig. 8: a robot that joins only through an acausal instance


@pytest.fixture(scope="module")
def fig8(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fig8")
    return simulate(folder, sim_config(FIG8_DURATION_S, FIG8_STARTS, FIG8_ROUTES))


@pytest.fixture(scope="module")
def fig8_virtual(fig8: Path, tmp_path_factory) -> Tuple[Path, Dict]:
    out = tmp_path_factory.mktemp("fig8_virtual") / "out"
    return out, run_team(fig8, out, "virtual")


def test_fig8_scenario_is_as_scripted(fig8: Path) -> None:
    seen = sightings(fig8)
    pair = lambda a, b: [t for t, o, s in seen if {o, s} == {a, b}]  # noqa: E731
    # robot1 and robot2 see each other from t = 0, for a few seconds only.
    assert min(pair("robot1", "robot2")) == 0.0 and max(pair("robot1", "robot2")) < 15.0
    # robot0 and robot2 never meet; robot0 and robot1 meet well after that.
    assert pair("robot0", "robot2") == []
    assert min(pair("robot0", "robot1")) > 30.0


def test_fig8_virtual_mode_joins_robot2_through_robot1s_acausal_instance(fig8: Path, fig8_virtual) -> None:
    out, run = fig8_virtual
    robots = run["robots"]
    r1, r2 = robots["robot1"], robots["robot2"]
    assert r1["via"] == "causal" and r1["joined_by"] == "robot0", r1
    assert r2["joined"] and r2["via"] == "acausal" and r2["joined_by"] == "robot1", r2
    assert r2["joined_at"] < r1["joined_at"] - 30.0, (r1, r2)
    # The encounter that joined robot2 is one of robot1's before robot1's join, reached
    # by its acausal instance; no encounter with robot2 came from causal data.
    rows = encounters(out)
    of_robot2 = [e for e in rows if e["observed"] == "robot2"]
    assert of_robot2 and all(e["observer"] == "robot1" for e in of_robot2), of_robot2
    joined = [e for e in of_robot2 if e["outcome"] == "joined"]
    assert [(e["observer"], e["instance"]) for e in joined] == [("robot1", "acausal")], joined
    assert float(joined[0]["stamp"]) == pytest.approx(r2["joined_at"], abs=1e-6)
    assert all(e["instance"] == "acausal" and float(e["stamp"]) < r1["joined_at"] for e in of_robot2), of_robot2
    # robot2's own sightings of robot1 came when robot1 was in the map already.
    assert all(e["outcome"] == "ignored" for e in rows if e["observer"] == "robot2"), rows
    assert first_causal_sighting(sightings(fig8), "robot2", robots) is None

    # `fleetslam eval team` (the CLI) against the truth.
    r = run_cli("eval", "team", str(out), str(fig8), "--json")
    assert r.returncode == 0, r.stderr
    ev = json.loads(r.stdout)
    for i, name in enumerate(["robot0", "robot1", "robot2"]):
        e = ev["robots"][name]
        assert robots[name]["scans_in_map"] == robots[name]["scans"] and e["coverage"] == 1.0, (name, e)
        assert e["ate_rmse_m"] < FIG8_ATE_BOUND_M["virtual"][i], (name, e["ate_rmse_m"])
    assert ev["map"]["occupied_precision"] >= FIG8_MAP_BOUND["virtual"][0], ev["map"]
    assert ev["map"]["occupied_recall_observed"] >= FIG8_MAP_BOUND["virtual"][1], ev["map"]


REFINED_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "refined.toml"


def test_fig8_virtual_mode_with_the_refinement_keeps_the_backward_paths_whole(fig8: Path, tmp_path: Path) -> None:
    """`configs/refined.toml` on the Fig. 8 team: only causal instances climb. Climbing
    the acausal ones pulled them towards what their later scans had mapped, so the
    backward paths came out 2% short and the ATE 0.12-0.18 m at this seed; with causal
    climbs only it is 0.015-0.034 m (docs/design/refinement.md)."""
    out = tmp_path / "out"
    r = run_cli("team", str(fig8), "-o", str(out), "--particles", str(PARTICLES), "--seed", str(TEAM_SEED),
                "--mode", "virtual", "--config", str(REFINED_CONFIG), "-q")
    assert r.returncode == 0, r.stderr
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["refine"] == {**run["config"]["refine"], "enabled": True, "acausal": False}
    # The causal updates climbed, the acausal ones did not.
    assert 0 < run["filter"]["refined_updates"] < run["filter"]["updates"], run["filter"]
    ev = evaluate_team(out, fig8, write_outputs=False)
    for name in ["robot0", "robot1", "robot2"]:
        assert ev.robots[name].coverage == 1.0 and ev.robots[name].ate_rmse_m < 0.07, (name, ev.robots[name].ate_rmse_m)
    check_map(ev, (0.9, 0.7), "fig8, virtual, refined")


def test_fig8_join_mode_never_joins_robot2(fig8: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    run = run_team(fig8, out, "join")
    r1, r2 = run["robots"]["robot1"], run["robots"]["robot2"]
    assert r1["joined"] and r1["via"] == "causal" and r1["joined_by"] == "robot0", r1
    assert not r2["joined"] and r2["scans_in_map"] == 0 and r2["via"] is None, r2
    assert not (out / "trajectories" / "robot2.tum").exists()
    assert all(e["outcome"] == "unused" and e["instance"] == ""
               for e in encounters(out) if "robot2" in (e["observer"], e["observed"]))
    ev = evaluate_team(out, fig8, write_outputs=False)
    assert not ev.robots["robot2"].joined and ev.robots["robot2"].coverage == 0.0
    assert ev.robots["robot1"].coverage < 1.0
    for i, name in enumerate(["robot0", "robot1"]):
        assert ev.robots[name].ate_rmse_m < FIG8_ATE_BOUND_M["join"][i], (name, ev.robots[name].ate_rmse_m)
    check_map(ev, FIG8_MAP_BOUND["join"], "fig8, join")


# --------------------------------------------------------------------------
# No detector: joins where the scans fit the map

#: The simulator's own team (4 robots in two pairs far apart, wandering) without a
#: detector, for 400 s: its robots come into the mapped part from other rooms, where
#: the relay's meet in bare corridors, which fit anywhere along themselves. From
#: t = 354 s to 374 s robot2 drives at robot3 along the top corridor, about 0.43 m
#: from it, and robot3 backs away before it in steps.
BLIND_DURATION_S = 400.0
#: Team ATE bound (m) by the rule above. Measured, team seeds 1-6: 0.061 0.068 0.062
#: 0.070 0.059 0.046 m, every robot joined by overlap at every seed.
BLIND_ATE_BOUND_M = 0.15
#: robot3's ATE bound (m), with and without `[team] odometry_near_teammates`.
#: Measured, team seeds 1-6: with it 0.060 0.067 0.061 0.065 0.056 0.050 m; without
#: it 0.275 0.275 0.265 0.258 0.285 0.289 m (lodometry has it stand still while robot2
#: pushes it back 0.9 m, and the loop graph's motion edges follow lodometry).
PUSHED_ATE_BOUND_M = 0.15
NO_DETECTOR = "\n[detector]\nrange_m = 0.0\n"


@pytest.fixture(scope="module")
def blind_team(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("blind_team")
    data = simulate(folder, f"[sim]\nseed = {SIM_SEED}\nduration_s = {BLIND_DURATION_S}\n" + NO_DETECTOR)
    assert sightings(data) == []
    return data


@pytest.fixture(scope="module")
def blind_run(blind_team: Path, tmp_path_factory) -> Tuple[Path, Dict]:
    """The blind team mapped at the defaults (joins by overlap on): (output, run.json)."""
    out = tmp_path_factory.mktemp("blind_run") / "out"
    return out, run_team(blind_team, out, "virtual", overlap=True)


def test_robots_without_a_detector_join_where_their_scans_fit_the_map(blind_team: Path, blind_run, tmp_path: Path) -> None:
    names = [f"robot{i}" for i in range(4)]
    out, run = blind_run
    ev = check_virtual(blind_team, out, run, names)
    assert run["robots"]["robot0"]["joined_how"] == "origin"
    rows = [e for e in encounters(out) if e["via"] == "overlap"]
    for name in names[1:]:
        r = run["robots"][name]
        assert r["joined_how"] == "overlap" and r["via"] == "overlap" and r["joined_by"] is None, (name, r)
        o = r["overlap"]
        assert o["tries"] >= o["matches"] >= run["config"]["team"]["overlap_verify"] and o["secs"] > 0.0, (name, o)
        assert o["match"]["score"] >= run["config"]["team"]["overlap_min_score"], (name, o)
        assert o["match"]["near"] in names and o["match"]["near"] != name, (name, o)
        # encounters.csv has the join, at its time, with its score.
        row = [e for e in rows if e["observed"] == name]
        assert len(row) == 1 and row[0]["outcome"] == "joined" and row[0]["observer"] == o["match"]["near"], (name, row)
        assert float(row[0]["stamp"]) == pytest.approx(r["joined_at"], abs=1e-6)
        assert float(row[0]["score"]) == pytest.approx(o["match"]["score"], abs=1e-4)
    assert ev.team_ate_rmse_m < BLIND_ATE_BOUND_M, ev.team_ate_rmse_m
    # Turned off, nobody joins.
    run = run_team(blind_team, tmp_path / "off", "virtual", overlap=False)
    assert [n for n, r in run["robots"].items() if r["joined"]] == ["robot0"], run["robots"]


def test_a_robot_pushed_along_a_corridor_by_a_teammate_it_cannot_detect_keeps_its_place(
        blind_team: Path, blind_run, tmp_path: Path) -> None:
    # robot3 backs away before robot2 along the top corridor (BLIND_DURATION_S). Its
    # front end, which has no way to know where robot2 is, matches robot2's front for
    # a wall and has it stand still. The filter does know: where its particles see
    # robot2 in robot3's scans, in space their maps hold empty, it moves robot3 by
    # its raw odometry.
    out, run = blind_run
    ev = evaluate_team(out, blind_team, write_outputs=False)
    assert ev.robots["robot3"].ate_rmse_m < PUSHED_ATE_BOUND_M, ev.robots["robot3"].ate_rmse_m
    assert run["config"]["team"]["odometry_near_teammates"] is True
    assert run["robots"]["robot3"]["updates_by_odometry"] > 0, run["robots"]["robot3"]
    # Without it, robot3 is left behind.
    off = tmp_path / "off"
    run = run_team(blind_team, off, "virtual", overlap=True, team="odometry_near_teammates = false\n")
    assert run["robots"]["robot3"]["joined"] and run["robots"]["robot3"]["updates_by_odometry"] == 0
    ev = evaluate_team(off, blind_team, write_outputs=False)
    assert ev.robots["robot3"].ate_rmse_m > PUSHED_ATE_BOUND_M, ev.robots["robot3"].ate_rmse_m


def test_a_robot_in_another_building_never_joins_by_overlap(tmp_path: Path) -> None:
    # robot0's relay route in SIM_SEED's world; robot1 from another seed's floor plan.
    data = simulate(tmp_path / "a", sim_config(RELAY_DURATION_S[2], RELAY_STARTS[:2], RELAY_ROUTES[:2]) + NO_DETECTOR)
    other = tmp_path / "b"
    other.mkdir()
    (other / "sim_in.toml").write_text(f"[sim]\nseed = {SIM_SEED + 1}\nrobots = 1\nduration_s = {RELAY_DURATION_S[2]}\n"
                                       + NO_DETECTOR)
    r = run_cli("simulate", "-o", str(other / "data"), "--config", str(other / "sim_in.toml"), "-q")
    assert r.returncode == 0, r.stderr
    assert (other / "data" / "truth" / "map.pgm").read_bytes() != (data / "truth" / "map.pgm").read_bytes()
    (data / "robot1.clf").write_text((other / "data" / "robot0.clf").read_text())
    run = run_team(data, tmp_path / "out", "virtual", overlap=True)
    r1 = run["robots"]["robot1"]
    assert not r1["joined"] and r1["overlap"]["tries"] > 10, r1
    assert not [e for e in encounters(tmp_path / "out") if e["via"] == "overlap"]


# --------------------------------------------------------------------------
# Determinism


def test_same_seeds_give_byte_identical_data_and_trajectories(fig8: Path, fig8_virtual, tmp_path: Path) -> None:
    again = simulate(tmp_path / "sim", sim_config(FIG8_DURATION_S, FIG8_STARTS, FIG8_ROUTES))
    for name in ["robot0.clf", "robot1.clf", "robot2.clf", "team.toml", "truth/robot2.tum", "truth/map.pgm"]:
        assert (again / name).read_bytes() == (fig8 / name).read_bytes(), name
    out, _ = fig8_virtual
    run_team(again, tmp_path / "same", "virtual", seed=TEAM_SEED)
    for name in ["robot0", "robot1", "robot2"]:
        path = Path("trajectories") / f"{name}.tum"
        assert (tmp_path / "same" / path).read_bytes() == (out / path).read_bytes(), name
    assert (tmp_path / "same" / "map.pgm").read_bytes() == (out / "map.pgm").read_bytes()
    assert (tmp_path / "same" / "encounters.csv").read_bytes() == (out / "encounters.csv").read_bytes()
    # The team seed matters: another one gives other trajectories.
    run_team(again, tmp_path / "other", "virtual", seed=TEAM_SEED + 1)
    other = (tmp_path / "other" / "trajectories" / "robot2.tum").read_bytes()
    assert other != (out / "trajectories" / "robot2.tum").read_bytes()
