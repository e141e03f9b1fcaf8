"""`fleetslam node`: one robot's process in a team that maps together over Zenoh.

One cycle of the node (`Node.cycle`), each step bounded:
1. take what arrived (teammates' records, replies to catch-up queries): check it, append it to the robot's log;
2. publish the own robot's records that are due (the source), and append them too;
3. release records into the team filter in time order (everything older than the watermark);
4. run the team filter for at most `cycle_budget_s`;
5. write and fsync the logs' new lines (a batch);
6. ask teammates for records known to be missing (a gap, a silent robot, a start from scratch);
7. every `loops_period_s`: take the team's loop closing as it stands (`TeamMapper.loop_job`, a copy) and
   solve it in a thread while the cycles go on; once solved, keep it (`apply_loops`): the published map,
   poses and transforms are then the closed ones, carried on to the scans mapped since;
8. every `publish_period_s`: publish the map, the joined robots' poses, their map -> odom transforms and
   the encounters; write status.json.

Once all data is in and the filter is done, the whole team's loops are closed in one
pose graph (`[loops]`) over all of it, as `fleetslam team` does, and the closed map and
trajectories are written and published.

The watermark: the team filter must see the records in the order the complete logs
would give (see the engine's ``TeamMapper::incremental``), so a record is released
only once every robot's log has a scan later than it (or the robot's data has ended).
A robot silent for `max_lag_s` no longer holds the others back (its later records
then come out of that order, and the map may differ from an offline run).
"""

from __future__ import annotations

import base64
import json
import math
import os
import queue
import signal
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from fleetslam import __version__, _native
from fleetslam.config import parse_toml
from fleetslam.io import FormatError
from fleetslam.net import ZenohMissing, wire
from fleetslam.net.store import RobotLog
from fleetslam.results import (log_odds_to_probability, overlap_rows, peak_rss_bytes, write_config, write_encounters,
                               write_mapper_map, write_run_json, write_team_trajectories)

#: Events handed to the team filter per call, between checks of the cycle's time.
STEP_EVENTS = 10
#: Catch-up queries wait this long for replies.
QUERY_TIMEOUT_S = 2.0
#: The node's own files inside DIR (DIR itself stays a team dataset).
NODE_DIR = "node"


def _zenoh():
    try:
        import zenoh
    except ImportError:
        raise ZenohMissing("fleetslam node needs the eclipse-zenoh package: pip install eclipse-zenoh") from None
    return zenoh


@dataclass
class NodeOptions:
    robot: str
    team: str
    data: Path
    config_toml: str
    source: Optional[Path] = None
    rate: float = 1.0
    connect: List[str] = field(default_factory=list)
    listen: Optional[str] = None
    robots: Optional[List[str]] = None
    zenoh_config: Optional[Path] = None
    publish_period_s: float = 1.0
    fsync_interval_s: float = 0.1
    cycle_budget_s: float = 0.05
    loops_period_s: float = 5.0
    max_lag_s: float = 10.0
    catchup_interval_s: float = 0.5
    linger_s: Optional[float] = None
    spec_wait_s: float = 30.0
    bag_out: Optional[Path] = None

    def settings(self) -> Dict[str, Any]:
        return {k: (os.fspath(v) if isinstance(v, Path) else v) for k, v in self.__dict__.items() if k != "config_toml"}


def zenoh_config(opts: NodeOptions):
    """The session's config: the --zenoh-config file (TLS, access control, ...) if
    given, else peer mode with multicast scouting off; then the endpoints of
    --listen / --connect."""
    zenoh = _zenoh()
    if opts.zenoh_config is not None:
        try:
            conf = zenoh.Config.from_file(os.fspath(opts.zenoh_config))
        except Exception as e:  # zenoh raises its own error type
            raise FormatError(opts.zenoh_config, f"not a usable Zenoh config: {e}") from None
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("scouting/multicast/enabled", "false")
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps([opts.listen]))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    return conf


def occupancy_payload(team: str, node: str, log_odds: np.ndarray, resolution_m: float, origin_xy) -> bytes:
    """The map as a ROS OccupancyGrid would hold it (0-100, -1 unknown; row 0 the
    lowest y), int8 cells zlib-compressed and base64-encoded in a JSON object."""
    prob = log_odds_to_probability(log_odds)
    cells = np.where(np.isnan(prob), -1, np.rint(np.nan_to_num(prob) * 100)).astype(np.int8)
    return json.dumps({
        "v": wire.PROTOCOL, "team": team, "node": node, "sent": time.time(),
        "width": int(cells.shape[1]), "height": int(cells.shape[0]), "resolution_m": float(resolution_m),
        "origin": [float(origin_xy[0]), float(origin_xy[1])], "encoding": "int8-occupancy+zlib+base64",
        "data": base64.b64encode(zlib.compress(cells.tobytes(), 6)).decode("ascii"),
    }).encode("utf-8")


def decode_occupancy(payload: bytes) -> Dict[str, Any]:
    """A map payload back: the dict with `cells` (height, width) int8."""
    d = json.loads(payload.decode("utf-8"))
    cells = np.frombuffer(zlib.decompress(base64.b64decode(d.pop("data"))), dtype=np.int8)
    d["cells"] = cells.reshape(d["height"], d["width"])
    return d


class Node:
    def __init__(self, opts: NodeOptions, source=None):
        self.opts = opts
        self.source = source
        self.outdir = opts.data / NODE_DIR
        self.outdir.mkdir(parents=True, exist_ok=True)
        self.t_start = time.perf_counter()
        self.cpu_start = time.process_time()
        self.inbox: "queue.SimpleQueue" = queue.SimpleQueue()
        self.stopping = False
        self.counts: Dict[str, int] = {"published": 0, "published_messages": 0, "received": 0, "received_messages": 0,
                                       "appended": 0, "duplicates": 0, "fetched": 0, "queries": 0, "queries_served": 0,
                                       "lagged_releases": 0, "push_errors": 0, "loop_closings": 0}
        self.refused: Dict[str, int] = {"foreign_team": 0, "malformed": 0, "unknown_robot": 0}
        self.last_refusal: Optional[str] = None
        self.latencies_s: List[float] = []
        self._awaiting_sync: List[float] = []
        zenoh = _zenoh()
        self.session = zenoh.open(zenoh_config(opts))
        self._zenoh = zenoh
        self.robots, self.team_toml = self._team()
        self.logs = {r: RobotLog(opts.data / f"{r}.clf", r) for r in self.robots}
        self.torn = {r: log.torn_bytes_dropped for r, log in self.logs.items() if log.torn_bytes_dropped}
        self.mapper = self._mapper()
        self.config = parse_toml(self.mapper.config_toml)
        self.laser_id = int(self.config["input"]["laser_id"])
        write_config(self.outdir, self.mapper.config_toml)
        (self.outdir / "node.json").write_text(json.dumps(opts.settings(), indent=2) + "\n", encoding="utf-8")
        # Release state per robot: lines released, the latest scan stamp, last news.
        now = time.monotonic()
        self.released = {r: 0 for r in self.robots}
        self.scanned = {r: 0 for r in self.robots}
        self.latest_scan = {r: -math.inf for r in self.robots}
        self.params: Dict[str, List[str]] = {r: [] for r in self.robots}
        self.ended_in_mapper = {r: False for r in self.robots}
        self.last_news = {r: now for r in self.robots}
        self.last_query: Dict[str, float] = {}
        self.done_at: Optional[float] = None
        self.t_done: Optional[float] = None
        self.map_payload: Optional[bytes] = None
        self.loops: Optional[Dict[str, Any]] = None
        self._loop_job = None
        self._loop_thread: Optional[threading.Thread] = None
        self._loop_result: Dict[str, Any] = {}
        self._loop_job_ms: List[float] = []
        self._next_loops = now + opts.loops_period_s if opts.loops_period_s > 0 else math.inf
        self._next_publish = now
        self._next_sync = now
        self._next_catchup = now
        self._next_end_announce = now
        self._declare()
        if self.source is not None:
            own = self.logs.get(opts.robot)
            if own is None:
                raise FormatError(opts.data, f"robot {opts.robot!r} is not in the team ({', '.join(self.robots)})")
            self.source.start(len(own))

    # ---- Setup -------------------------------------------------------------------

    def _team(self):
        """The team's robots and team.toml: from an earlier run in DIR, else --robots
        and the source's folder, else from a teammate (the spec queryable)."""
        opts = self.opts
        saved = self.outdir / "team.json"
        if saved.exists():
            d = json.loads(saved.read_text(encoding="utf-8"))
            robots, toml = d["robots"], d["team_toml"]
        else:
            robots, toml = opts.robots, None
            folder = opts.source.parent if opts.source is not None else None
            if folder is not None and (folder / "team.toml").is_file():
                toml = (folder / "team.toml").read_text(encoding="utf-8")
            elif (opts.data / "team.toml").is_file():
                toml = (opts.data / "team.toml").read_text(encoding="utf-8")
            if robots is None and folder is not None:
                from fleetslam.io.teamfolder import robot_name

                robots = sorted({n for p in folder.iterdir() if (n := robot_name(p)) is not None})
            if robots is None:
                robots, fetched_toml = self._fetch_spec()
                toml = toml or fetched_toml
            robots = sorted(set(robots))
            if toml is None:
                toml = f'origin = "{robots[0]}"\n'
            saved.write_text(json.dumps({"team": opts.team, "robots": robots, "team_toml": toml}, indent=2) + "\n",
                             encoding="utf-8")
        for r in robots:
            bad = wire.check_name(r, "robot")
            if bad:
                raise FormatError(saved, bad)
        if opts.source is not None and opts.robot not in robots:
            raise FormatError(opts.data, f"robot {opts.robot!r} is not in the team ({', '.join(robots)}); see --robots")
        path = opts.data / "team.toml"
        if not path.exists() or path.read_text(encoding="utf-8") != toml:
            path.write_text(toml, encoding="utf-8")
        return robots, toml

    def _fetch_spec(self):
        """Asks the teammates for the team's robots (a node with no source and no
        --robots), for up to spec_wait_s."""
        deadline = time.monotonic() + self.opts.spec_wait_s
        while time.monotonic() < deadline and not self.stopping:
            for reply in self.session.get(wire.key(self.opts.team, "spec"), timeout=1.0):
                try:
                    d = json.loads(reply.ok.payload.to_bytes().decode("utf-8"))
                    if d.get("team") == self.opts.team and isinstance(d.get("robots"), list) and d["robots"]:
                        return [str(r) for r in d["robots"]], str(d.get("team_toml") or "")
                except Exception:  # a reply that is an error or malformed: ask the next one
                    continue
            time.sleep(0.5)
        raise FormatError(self.opts.data, f"no teammate of team {self.opts.team!r} answered with the team's robots "
                                          f"within {self.opts.spec_wait_s:.0f} s; give --robots or --source")

    def _mapper(self):
        from fleetslam.team import TeamDataset, read_team_toml

        team = TeamDataset(folder=self.opts.data, logs=[], origin=self.robots[0])
        read_team_toml(self.opts.data / "team.toml", team, self.robots)
        if team.origin not in self.robots:
            raise FormatError(self.opts.data / "team.toml", f"robot {team.origin!r} is not in the team", field="origin")
        self.spec = team
        return _native.TeamMapper.incremental(self.robots, team.origin, config_toml=self.opts.config_toml,
                                              **team.mapper_spec())

    def _declare(self) -> None:
        team, me, s = self.opts.team, self.opts.robot, self.session
        put = self.inbox.put
        self._subscriber = s.declare_subscriber(
            wire.key(team, "records"), lambda sample: put(("records", str(sample.key_expr), sample.payload.to_bytes())))
        self._publisher = s.declare_publisher(wire.key(team, "records", me))
        self._map_publisher = s.declare_publisher(wire.key(team, "map", me))
        self._state_publisher = s.declare_publisher(wire.key(team, "state", me))
        self._queryables = [
            s.declare_queryable(wire.key(team, "log"), self._serve_log),
            s.declare_queryable(wire.key(team, "spec", me), self._serve_spec),
            s.declare_queryable(wire.key(team, "map", me), self._serve_map),
        ]

    # ---- Queryables (Zenoh's threads) --------------------------------------------

    def _serve_log(self, query) -> None:
        try:
            robot = str(query.key_expr).rsplit("/", 1)[-1]
            log = self.logs.get(robot)
            if log is None:
                return
            p = query.parameters
            start = max(0, int(p.get("from") or 0))
            stop = min(int(p.get("to") or start + wire.MAX_LINES), start + wire.MAX_LINES)
            lines = log.read(start, stop)
            payload = wire.encode_records(wire.Records(self.opts.team, robot, start, lines, end=log.end))
            query.reply(str(query.key_expr), payload)
            self.counts["queries_served"] += 1
        except Exception:  # a bad selector must not take the node down
            pass

    def _serve_spec(self, query) -> None:
        try:
            query.reply(str(query.key_expr), json.dumps(
                {"v": wire.PROTOCOL, "team": self.opts.team, "robots": self.robots, "team_toml": self.team_toml}).encode())
        except Exception:
            pass

    def _serve_map(self, query) -> None:
        try:
            if self.map_payload is not None:
                query.reply(str(query.key_expr), self.map_payload)
        except Exception:
            pass

    # ---- The cycle ---------------------------------------------------------------

    def run(self) -> int:
        def stop(*_):
            self.stopping = True

        old = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGINT)}
        try:
            while not self.stopping:
                busy = self.cycle()
                if self.opts.linger_s is not None and self.done_at is not None \
                        and time.monotonic() - self.done_at >= self.opts.linger_s:
                    break
                if not busy:
                    time.sleep(0.005)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
            self.close()
        return 0

    def cycle(self) -> bool:
        """One cycle; returns whether there was work (no sleep before the next)."""
        now = time.monotonic()
        busy = self._take_inbox(now)
        busy |= self._publish_own(now)
        busy |= self._release(now)
        busy |= self._map()
        busy |= self._close_loops_on_line(now)
        if now >= self._next_sync:
            self._sync()
            self._next_sync = now + self.opts.fsync_interval_s
        if now >= self._next_catchup:
            self._catch_up(now)
            self._next_catchup = now + self.opts.catchup_interval_s
        if now >= self._next_publish:
            self._publish_results()
            self._next_publish = now + self.opts.publish_period_s
        return busy

    def _take_inbox(self, now: float, budget_s: float = 0.05) -> bool:
        deadline = time.monotonic() + budget_s
        took = False
        while time.monotonic() < deadline:
            try:
                kind, key, payload = self.inbox.get_nowait()
            except queue.Empty:
                break
            took = True
            key_robot = key.rsplit("/", 1)[-1]
            try:
                rec = wire.decode_records(payload, self.opts.team, self.robots, key_robot)
            except wire.Refused as e:
                self.refused[e.reason] += 1
                self.last_refusal = str(e)[:300]
                continue
            if kind == "records" and rec.robot == self.opts.robot and self.source is not None:
                continue  # our own publication, back
            self._accept(rec, fetched=kind == "reply")
        return took

    def _accept(self, rec: wire.Records, fetched: bool = False) -> None:
        log = self.logs[rec.robot]
        if rec.end is not None:
            log.set_end(rec.end)
        if not rec.lines:
            return
        appended, duplicates = log.add(rec.seq, rec.lines)
        self.counts["appended"] += appended
        self.counts["duplicates"] += duplicates
        if fetched:
            self.counts["fetched"] += appended
        elif rec.robot != self.opts.robot:
            self.counts["received"] += len(rec.lines)
            self.counts["received_messages"] += 1
            if rec.sent is not None and appended:
                self._awaiting_sync.extend([rec.sent] * appended)
        if appended:
            self.last_news[rec.robot] = time.monotonic()

    def _publish_own(self, now: float) -> bool:
        if self.source is None:
            return False
        first = self.source.next
        lines = self.source.poll()
        me = self.opts.robot
        if lines:
            rec = wire.Records(self.opts.team, me, first, lines, sent=time.time())
            self._publisher.put(wire.encode_records(rec))
            self.counts["published"] += len(lines)
            self.counts["published_messages"] += 1
            self._accept(rec)
        if self.source.ended and now >= self._next_end_announce:
            # Said again now and then, for teammates that start or come back later.
            self.logs[me].set_end(len(self.source))
            self._publisher.put(wire.encode_end(self.opts.team, me, len(self.source)))
            self._next_end_announce = now + 2.0
        return bool(lines)

    def _release(self, now: float) -> bool:
        """Hands the team filter every record older than the watermark, robot by
        robot (the engine sorts the batch as the complete logs would be)."""
        if not self.mapper.is_open:
            return False
        horizons = {}
        for r, log in self.logs.items():
            for k in range(self.scanned[r], len(log)):
                line = log.lines[k]
                if wire.laser_of(line) == self.laser_id:
                    self.latest_scan[r] = log.stamps[k]
                elif line.startswith("PARAM "):
                    self.params[r].append(line)
            self.scanned[r] = len(log)
            if log.complete:
                horizons[r] = math.inf
            elif now - self.last_news[r] > self.opts.max_lag_s:
                horizons[r] = math.inf  # silent: no longer holds the team back
            else:
                horizons[r] = self.latest_scan[r]
        watermark = min(horizons.values())
        released = False
        for i, (r, log) in enumerate(self.logs.items()):
            start = k = self.released[r]
            while k < len(log) and log.stamps[k] < watermark:
                k += 1
            if k > start:
                if self.latest_scan[r] != horizons[r] and not log.complete:
                    self.counts["lagged_releases"] += 1
                self._push(i, r, log, start, k)
                self.released[r] = k
                released = True
            if log.complete and self.released[r] == len(log) and not self.ended_in_mapper[r]:
                self.mapper.end_robot(i)
                self.ended_in_mapper[r] = True
        if all(self.ended_in_mapper.values()):
            self.mapper.finish()
        return released

    def _push(self, i: int, r: str, log: RobotLog, start: int, stop: int) -> None:
        # PARAMs before the piece apply to its scans, as in the whole log.
        prefix = [p for p in self.params[r] if p not in log.lines[start:stop]]
        text = "\n".join(prefix + log.lines[start:stop]) + "\n"
        try:
            piece = _native.parse_carmen_piece(text, os.fspath(log.path), max(1, start + 1 - len(prefix)))
            self.mapper.push_log(i, piece)
        except ValueError as e:  # checked on arrival already; counted, never fatal
            self.counts["push_errors"] += 1
            self.last_refusal = str(e)[:300]

    def _map(self) -> bool:
        if self.mapper.done:
            return False
        deadline = time.monotonic() + self.opts.cycle_budget_s
        worked = False
        while time.monotonic() < deadline:
            if self.mapper.is_open and self.mapper.events_waiting == 0:
                break
            self.mapper.step(STEP_EVENTS)
            worked = True
            if self.mapper.done:
                # The whole team's loops closed in one graph, as `fleetslam team` does.
                self._drop_loop_job()
                self.loops = self.mapper.close_loops()
                self.done_at = time.monotonic()
                self.t_done = time.perf_counter()
                self._write_results()
                self._publish_results()
                break
        return worked

    def _close_loops_on_line(self, now: float) -> bool:
        """Step 7: keeps a loop closing solved in the background, or starts the next one."""
        if self._loop_thread is not None:
            if self._loop_thread.is_alive():
                return False
            self._loop_thread.join()
            job, result, self._loop_thread, self._loop_job = self._loop_job, self._loop_result, None, None
            if "error" in result:
                self.last_refusal = f"on-line loop closing: {result['error']}"[:300]
                return False
            self.mapper.apply_loops(job)
            self.loops = result["stats"]
            self.counts["loop_closings"] += 1
            return True
        if self.mapper.done or now < self._next_loops:
            return False
        self._next_loops = now + self.opts.loops_period_s
        if not any(r["joined"] for r in self.mapper.reports()):
            return False
        t = time.perf_counter()
        job = self.mapper.loop_job()
        self._loop_job_ms.append((time.perf_counter() - t) * 1e3)
        del self._loop_job_ms[:-1000]
        if job is None:  # [loops] enabled = false
            self._next_loops = math.inf
            return False
        result: Dict[str, Any] = {}

        def solve():
            try:
                result["stats"] = job.run()  # the GIL released while it solves
            except Exception as e:  # reported in status.json; the final closing still runs
                result["error"] = str(e)

        self._loop_job, self._loop_result = job, result
        self._loop_thread = threading.Thread(target=solve, name="fleetslam-loops", daemon=True)
        self._loop_thread.start()
        return True

    def _drop_loop_job(self) -> None:
        """Waits for a background loop closing and drops it (the final one replaces it)."""
        if self._loop_thread is not None:
            self._loop_thread.join()
            self._loop_thread = self._loop_job = None

    def _sync(self) -> None:
        for log in self.logs.values():
            log.sync()
        if self._awaiting_sync:
            t = time.time()
            self.latencies_s.extend(t - s for s in self._awaiting_sync)
            self._awaiting_sync = []
            del self.latencies_s[:-200_000]

    def _catch_up(self, now: float) -> None:
        """Asks the teammates' logs for what is missing: after a gap, for a robot not
        heard from lately, and at the start (a restart or a late start)."""
        for r, log in self.logs.items():
            if log.complete or (r == self.opts.robot and self.source is not None):
                continue
            quiet = now - self.last_news[r] > 1.0
            first = r not in self.last_query
            waiting = now - self.last_query.get(r, -math.inf) < QUERY_TIMEOUT_S
            if waiting or not (first or quiet or log.gap()):
                continue
            self.last_query[r] = now
            self.counts["queries"] += 1
            put = self.inbox.put

            def on_reply(reply, r=r):
                if reply.ok is not None:
                    put(("reply", str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
                else:
                    self.last_query.pop(r, None)  # (the callback also ends the query)

            n = len(log)
            self.session.get(f"{wire.key(self.opts.team, 'log', r)}?from={n};to={n + wire.MAX_LINES}", on_reply,
                             target=self._zenoh.QueryTarget.ALL, consolidation=self._zenoh.ConsolidationMode.NONE,
                             timeout=QUERY_TIMEOUT_S)

    # ---- Results -----------------------------------------------------------------

    def _poses(self) -> Dict[str, List[float]]:
        poses = {}
        for i, rep in enumerate(self.mapper.reports()):
            if rep["joined"]:
                causal, _ = self.mapper.instance_paths(i)
                if len(causal):
                    poses[rep["name"]] = [float(v) for v in causal[-1]]
        return poses

    def _map_from_odom(self) -> Dict[str, List[float]]:
        """Each joined robot's map -> <robot>/odom transform (x, y, theta)."""
        out = {}
        for i, rep in enumerate(self.mapper.reports()):
            t = self.mapper.map_from_odom(i) if rep["joined"] else None
            if t is not None:
                out[rep["name"]] = [float(v) for v in t]
        return out

    def _encounters(self) -> List[Dict[str, Any]]:
        """The encounters that joined or weighed, and the joins by map overlap."""
        rows = self.mapper.encounters() + overlap_rows(self.mapper.reports())
        return [{k: e[k] for k in ("stamp", "observer", "observed", "instance", "outcome")}
                for e in rows if e["outcome"] in ("joined", "weighed")]

    def _publish_results(self) -> None:
        log_odds, resolution_m, origin_xy = self.mapper.map_log_odds()
        self.map_payload = occupancy_payload(self.opts.team, self.opts.robot, log_odds, resolution_m, origin_xy)
        self._map_publisher.put(self.map_payload)
        self._state_publisher.put(json.dumps({
            "v": wire.PROTOCOL, "team": self.opts.team, "node": self.opts.robot, "sent": time.time(),
            "poses": self._poses(), "map_from_odom": self._map_from_odom(), "encounters": self._encounters(),
            "done": self.mapper.done,
        }).encode("utf-8"))
        self._write_status()

    def status(self) -> Dict[str, Any]:
        lat = np.asarray(self.latencies_s)
        stats = self.mapper.stats()
        return {
            "fleetslam_version": __version__,
            "command": "node",
            "robot": self.opts.robot,
            "team": self.opts.team,
            "robots": {r: {"records": len(log), "end": log.end, "complete": log.complete, "held_ahead": len(log.ahead),
                           "released": self.released[r]} for r, log in self.logs.items()},
            "counts": dict(self.counts),
            "refused": dict(self.refused),
            "last_refusal": self.last_refusal,
            "torn_bytes_dropped": self.torn,
            "mapper": {"events_read": self.mapper.events_read, "events": self.mapper.event_count,
                       "open": self.mapper.is_open, "done": self.mapper.done,
                       "joined": [r["name"] for r in self.mapper.reports() if r["joined"]],
                       "update_ms_p99": float(np.percentile(stats["update_secs"], 99) * 1e3) if len(stats["update_secs"]) else None,
                       "loop_job_ms_max": max(self._loop_job_ms) if self._loop_job_ms else None,
                       "warnings": list(self.mapper.warnings)},
            "latency_ms": {"count": int(len(lat)), "p50": float(np.percentile(lat, 50) * 1e3) if len(lat) else None,
                           "p99": float(np.percentile(lat, 99) * 1e3) if len(lat) else None},
            "cpu_secs": time.process_time() - self.cpu_start,
            "wall_secs": time.perf_counter() - self.t_start,
            "mapping_done_secs": (self.t_done - self.t_start) if self.t_done else None,
            "peak_rss_bytes": peak_rss_bytes(),
        }

    def _write_status(self, name: str = "status.json") -> None:
        tmp = self.outdir / f".{name}.tmp"
        tmp.write_text(json.dumps(self.status(), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, self.outdir / name)

    def _write_results(self) -> None:
        """The finished map: map.pgm/yaml, trajectories/<robot>.tum and encounters.csv,
        as `fleetslam team` writes them, and with --bag-out the MCAP file (map, paths,
        map -> <robot>/odom)."""
        grid, resolution_m, origin_xy = write_mapper_map(self.outdir, self.mapper)
        if self.opts.bag_out is not None:
            from fleetslam.team import write_team_mcap

            write_team_mcap(self.opts.bag_out, self.mapper, self.mapper.reports(), grid.dense(), resolution_m, origin_xy)
        write_team_trajectories(self.outdir, self.mapper, self.mapper.reports())
        write_encounters(self.outdir / "encounters.csv", self.mapper.encounters() + overlap_rows(self.mapper.reports()))

    def close(self) -> None:
        self._drop_loop_job()
        self._sync()
        for log in self.logs.values():
            log.close()
        run = self.status()
        run["settings"] = self.opts.settings()
        run["config"] = self.config
        run["interrupted"] = not self.mapper.done
        run["loops"] = self.loops
        write_run_json(self.outdir / "run.json", run)
        # Publish-to-fsynced-in-this-log latency of every teammate record, for benchmarks.
        np.save(self.outdir / "latencies_s.npy", np.asarray(self.latencies_s, dtype=np.float64))
        self._write_status()
        try:
            self.session.close()
        except Exception:
            pass
