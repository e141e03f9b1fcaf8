"""The `fleetslam` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

from fleetslam import __version__

EXIT_BAD_INPUT = 2
# A bug in the engine, reported as such (see main).
EXIT_INTERNAL = 3


def _error(message: str) -> int:
    print(f"fleetslam: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that writes a run's outputs; they mean the same on each."""
    p.add_argument("-o", "--output", metavar="OUTDIR", type=Path, required=True, help="folder for the outputs (created if missing)")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML config over the defaults (see `fleetslam config`)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")


PARTICLES_HELP = "number of particles (overrides [filter] particles; default 30 for one robot, 60 for a team)"


def _add_filter_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that runs the particle filter."""
    _add_run_options(p)
    p.add_argument("--particles", type=int, help=PARTICLES_HELP)
    p.add_argument("--seed", type=int, help="seed of the random streams (overrides [filter] seed)")


def _add_live_options(p: argparse.ArgumentParser) -> None:
    """The live view (Rerun); needs the viz extra."""
    p.add_argument("--rerun", action="store_true", help="stream the map, particles, paths and encounters to the Rerun "
                   "viewer while the run goes (spawns one, or connects to a running one); needs fleetslam[viz]")
    p.add_argument("--rerun-save", type=Path, metavar="FILE.rrd", help="record the same stream to a Rerun .rrd file "
                   "(no viewer unless --rerun too)")


def _live_view(args: argparse.Namespace, app_id: str):
    """The LiveView the options ask for, or None; raises RerunMissing."""
    if not getattr(args, "rerun", False) and getattr(args, "rerun_save", None) is None:
        return None
    from fleetslam.viz.live import LiveView

    return LiveView(app_id, spawn=args.rerun, save_path=args.rerun_save)


def _input_errors() -> tuple:
    """The exceptions that mean the user's input is at fault: one line, exit 2."""
    from fleetslam import _native
    from fleetslam.io import FormatError
    from fleetslam.viz.live import RerunMissing

    from fleetslam.net import ZenohMissing

    return (_native.LogFormatError, _native.ConfigError, _native.TeamDataError, FormatError, RerunMissing, ZenohMissing)


def _os_error(e: OSError) -> int:
    return _error(f"{e.filename}: {e.strerror or e}" if e.filename else str(e))


def _bad_filter_options(args: argparse.Namespace) -> Optional[str]:
    """What is wrong with --particles / --seed, if anything."""
    particles, seed = getattr(args, "particles", None), getattr(args, "seed", None)
    if particles is not None and particles < 1:
        return "--particles must be at least 1"
    if seed is not None and seed < 0:
        return "--seed must be >= 0"
    return None


def _cmd_map(args: argparse.Namespace) -> int:
    return _map_like(args, "map")


def _cmd_lodo(args: argparse.Namespace) -> int:
    return _map_like(args, "lodo")


def _map_like(args: argparse.Namespace, command: str) -> int:
    from fleetslam.config import load_config
    from fleetslam.pipeline import LODOMETRY_ONLY, run_map

    particles, seed = getattr(args, "particles", None), getattr(args, "seed", None)
    bad = _bad_filter_options(args)
    if bad:
        return _error(bad)
    if args.log is None:
        from fleetslam.datasets import write_room_log

        args.output.mkdir(parents=True, exist_ok=True)
        args.log = args.output / "example.clf"
        write_room_log(args.log)
        if not args.quiet:
            print(f"no LOG given: mapping the built-in example log {args.log}", file=sys.stderr)
    overrides = {"filter": {"particles": particles, "seed": seed}}
    if command == "lodo":
        overrides = LODOMETRY_ONLY
    config = load_config(args.config, overrides)
    live = _live_view(args, f"fleetslam {command}")
    result = run_map(
        args.log, args.output, config, progress=not args.quiet, command=command, drift_figure=getattr(args, "drift_figure", False),
        scan_topic=getattr(args, "scan_topic", None), odom_topic=getattr(args, "odom_topic", None),
        bag_out=getattr(args, "bag_out", None), live=live,
    )
    if live is not None:
        live.close()
    if not args.quiet:
        t = result.summary["timings"]
        c = result.summary["counts"]
        rtf = t["real_time_factor"]
        print(
            f"{'interrupted: ' if result.interrupted else ''}mapped {c['scans_read']} scans "
            f"({c['scans_used']} used by the filter) in {t['mapping_secs']:.1f} s; "
            f"{t['data_secs']:.0f} s of data" + (f", {rtf:.1f}x real time" if rtf else ""),
            file=sys.stderr,
        )
        print(f"outputs in {result.outdir}/: {' '.join(result.summary['outputs'])}", file=sys.stderr)
    return 130 if result.interrupted else 0


def _cmd_team(args: argparse.Namespace) -> int:
    from fleetslam.config import load_config, team_defaults
    from fleetslam.io.bags import is_bag
    from fleetslam.team import load_team, load_team_bag, print_summary, run_team

    bad = _bad_filter_options(args)
    if bad:
        return _error(bad)
    patterns = {"scan": args.scan_topic, "odom": args.odom_topic, "detections": args.detections_topic}
    topics = None
    if any(v is not None for v in patterns.values()):
        from fleetslam.io.bags import TeamTopics

        topics = TeamTopics(**{k: v for k, v in patterns.items() if v is not None})
        if topics.problem():
            return _error(topics.problem())
        if not is_bag(args.dir):
            return _error(f"{args.dir}: --scan-topic, --odom-topic and --detections-topic are for a team bag, not a folder")
    if is_bag(args.dir):
        team = load_team_bag(args.dir, origin=args.origin, topics=topics)
    else:
        team = load_team(args.dir, origin=args.origin)
    overrides = {"filter": {"particles": args.particles, "seed": args.seed}, "team": {"mode": args.mode}}
    config = load_config(args.config, overrides, team_defaults(len(team.logs)))
    if not args.quiet and len(team.logs) == 1:
        print(f"{args.dir}: a team of one robot ({team.logs[0][0]}): this is single-robot mapping", file=sys.stderr)
    live = _live_view(args, "fleetslam team")
    # Each robot alone (--robot-maps) maps with one robot's defaults.
    single = load_config(args.config, overrides) if args.robot_maps else None
    result = run_team(team, args.output, config, progress=not args.quiet, robot_maps=single, bag_out=args.bag_out,
                      live=live)
    if live is not None:
        live.close()
    if not args.quiet:
        print_summary(result)
    return 130 if result.interrupted else 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from fleetslam.demo import run_demo

    bad = _bad_filter_options(args)
    if bad:
        return _error(bad)
    live = _live_view(args, "fleetslam demo")
    report = run_demo(args.output, config_path=args.config, particles=args.particles, seed=args.seed, progress=not args.quiet, live=live)
    if live is not None:
        live.close()
    print(f"demo written to {args.output}/: read {report} (figures: map.png, map_vs_truth.png, robot_maps.png, encounters.png)")
    return 0


def _cmd_config(args: argparse.Namespace) -> int:
    from fleetslam.config import printed_defaults

    sys.stdout.write(printed_defaults())
    return 0


def _cmd_eval_relations(args: argparse.Namespace) -> int:
    from fleetslam.evaluation import evaluate_relations_files

    result = evaluate_relations_files(args.trajectory, args.relations, tolerance_secs=args.tolerance)
    if args.json:
        out = result.to_dict()
        if args.by_span:
            out["by_span"] = result.by_span()
        print(json.dumps(out, indent=2))
    else:
        print(result.summary())
        if args.by_span and result.matched:
            print(result.span_table())
    if result.matched == 0:
        return _error("no relation matched a pose of the trajectory (check the timestamps)")
    return 0


def _cmd_eval_team(args: argparse.Namespace) -> int:
    from fleetslam.evaluation.team import EVAL_JSON, FIGURE_PNG, evaluate_team

    if not args.tolerance >= 0:
        return _error("--tolerance must be >= 0")
    if not args.delta > 0:
        return _error("--delta must be > 0")
    result = evaluate_team(args.outdir, args.truthdir, tolerance_secs=args.tolerance, delta_secs=args.delta)
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print(result.summary())
        written = [EVAL_JSON] + ([FIGURE_PNG] if result.map is not None else [])
        print(f"wrote {' '.join(str(args.outdir / name) for name in written)}", file=sys.stderr)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    import math

    from fleetslam.simulate import simulate_team

    if args.robots is not None and not 1 <= args.robots <= 64:
        return _error("--robots must be between 1 and 64")
    if args.duration is not None and not (math.isfinite(args.duration) and 0 < args.duration <= 86400):
        return _error("--duration must be a positive number of seconds (at most 86400)")
    if args.seed is not None and not 0 <= args.seed < 2**64:
        return _error("--seed must be between 0 and 2^64 - 1")
    world = None if args.world == "generated" else Path(args.world)
    if world is not None and world.suffix.lower() not in (".yaml", ".yml", ".png"):
        return _error(f"--world must be 'generated', a map_server FILE.yaml or a FILE.png, not {args.world!r}")
    result = simulate_team(
        args.output, world=world, robots=args.robots, duration_s=args.duration, seed=args.seed,
        config=args.config, progress=not args.quiet,
    )
    if not args.quiet:
        cross = result.first_cross_encounter_s
        print(
            f"{'interrupted: ' if result.interrupted else ''}simulated {len(result.robots)} robots for "
            f"{result.simulated_secs:.0f} s in {result.wall_secs:.1f} s: {sum(result.scans.values())} scans, "
            f"{result.detections} detections"
            + (f"; the start pairs first meet at {cross:.1f} s" if cross is not None else ""),
            file=sys.stderr,
        )
        print(f"team dataset in {result.outdir}/: {' '.join(result.outputs)}", file=sys.stderr)
    return 130 if result.interrupted else 0


def _cmd_node(args: argparse.Namespace) -> int:
    import math

    from fleetslam.config import load_config, team_defaults
    from fleetslam.net.node import Node, NodeOptions
    from fleetslam.net.source import ReplaySource
    from fleetslam.net.wire import check_name

    bad = _bad_filter_options(args)
    for name, what in [(args.robot, "--robot"), (args.team, "--team")] + [(r, "--robots") for r in args.robots or []]:
        bad = bad or check_name(name, what)
    if not (math.isfinite(args.rate) and args.rate > 0):
        bad = bad or "--rate must be a positive number"
    for flag in ("publish_period", "fsync_interval", "cycle_budget", "max_lag"):
        v = getattr(args, flag)
        if not (math.isfinite(v) and v > 0):
            bad = bad or f"--{flag.replace('_', '-')} must be a positive number of seconds"
    if not (math.isfinite(args.loops_period) and args.loops_period >= 0):
        bad = bad or "--loops-period must be 0 or a positive number of seconds"
    if args.source is not None and not args.source.exists():
        bad = bad or f"{args.source}: no such file or folder (--source)"
    if bad:
        return _error(bad)
    # A node is one of a team, whose robots it may learn only later, from a teammate.
    config = load_config(args.config, {"filter": {"particles": args.particles, "seed": args.seed}}, team_defaults())
    opts = NodeOptions(
        robot=args.robot, team=args.team, data=args.data, config_toml=config, source=args.source, rate=args.rate,
        connect=args.connect or [], listen=args.listen, robots=args.robots, zenoh_config=args.zenoh_config,
        publish_period_s=args.publish_period, fsync_interval_s=args.fsync_interval, cycle_budget_s=args.cycle_budget,
        loops_period_s=args.loops_period, max_lag_s=args.max_lag, linger_s=args.linger, bag_out=args.bag_out,
    )
    args.data.mkdir(parents=True, exist_ok=True)
    source = None
    if args.source is not None:
        from fleetslam.config import parse_toml

        source = ReplaySource(args.source, args.robot, args.rate, laser_id=int(parse_laser(config)),
                              scan_odometry=parse_toml(config)["input"]["scan_odometry"])
    node = Node(opts, source)
    if not args.quiet:
        print(f"node {args.robot} of team {args.team}: robots {', '.join(node.robots)}; data in {args.data}/", file=sys.stderr)
    return node.run()


def parse_laser(config_toml: str) -> int:
    from fleetslam.config import parse_toml

    return int(parse_toml(config_toml)["input"]["laser_id"])


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fleetslam", description="Multi-robot 2D laser SLAM with particle filters.")
    parser.add_argument("--version", action="version", version=f"fleetslam {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("map", help="map one robot's laser log (CARMEN .clf/.log, optionally .gz, or a ROS 1/2 bag)")
    p.add_argument("log", type=Path, metavar="LOG", nargs="?", help="the log or bag (.bag, .mcap, .db3, a ROS 2 bag folder); "
                   "without it, the built-in example log (written to OUTDIR/example.clf)")
    _add_filter_options(p)
    p.add_argument("--scan-topic", metavar="TOPIC", help="a bag's sensor_msgs/LaserScan topic (default: the only one)")
    p.add_argument("--odom-topic", metavar="TOPIC", help="a bag's nav_msgs/Odometry topic, or a TF topic (default: the only "
                   "Odometry topic, else the odom->base transforms on /tf)")
    p.add_argument("--bag-out", type=Path, metavar="FILE.mcap", help="also write the map (nav_msgs/OccupancyGrid on /map) and "
                   "the path (nav_msgs/Path on /path) to a ROS 2 MCAP file, for Foxglove or RViz")
    p.add_argument("--drift-figure", action="store_true", help="also write drift.png: odometry's and lodometry's short-interval error against the result (the paper's Fig. 9)")
    _add_live_options(p)
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("lodo", help="laser-stabilized odometry alone: its trajectory and the map made from it")
    p.add_argument("log", type=Path, metavar="LOG", nargs="?", help="the log; without it, the built-in example log (written to OUTDIR/example.clf)")
    _add_run_options(p)
    p.set_defaults(func=_cmd_lodo)

    p = sub.add_parser("team", help="map a team: one log per robot in a folder; robots join at encounters")
    p.add_argument("dir", type=Path, metavar="DIR", help="team dataset folder (<robot>.clf[.gz] logs and an optional "
                   "team.toml), or a team bag (/<robot>/scan, /<robot>/odom, /<robot>/detections; see docs/inputs.md)")
    _add_filter_options(p)
    p.add_argument("--origin", metavar="ROBOT", help="the robot that seeds the map (default: team.toml's origin, else the first name)")
    p.add_argument("--mode", choices=("known", "join", "virtual"), help="known initial poses, joins at encounters, "
                   "or joins plus acausal virtual robots (default: [team] mode, virtual)")
    p.add_argument("--robot-maps", action="store_true", help="also map each robot alone, for comparison (robot_maps.png), with one "
                   "robot's particle count unless --particles or the config sets it")
    p.add_argument("--scan-topic", metavar="PATTERN", help="a team bag's LaserScan topics, {robot} for each robot's name "
                   "(default: each namespace's one LaserScan topic, /{robot}/scan)")
    p.add_argument("--odom-topic", metavar="PATTERN", help="a team bag's Odometry topics (default /{robot}/odom)")
    p.add_argument("--detections-topic", metavar="PATTERN", help="a team bag's PoseStamped detections (default /{robot}/detections)")
    p.add_argument("--bag-out", type=Path, metavar="FILE.mcap", help="also write the combined map (/map), each joined robot's "
                   "path (/<robot>/path) and the map -> <robot>/odom transforms (/tf_static) to a ROS 2 MCAP file")
    _add_live_options(p)
    p.set_defaults(func=_cmd_team)

    p = sub.add_parser("node", help="one robot's node of a team mapping together over Zenoh: publishes its records, "
                       "logs everyone's, runs the team filter on-line")
    p.add_argument("--robot", required=True, metavar="NAME", help="this node's robot (its log is DIR/NAME.clf)")
    p.add_argument("--team", required=True, metavar="TEAM", help="the team name: key expressions fleetslam/TEAM/..., "
                   "and payloads of other teams are refused")
    p.add_argument("--data", required=True, type=Path, metavar="DIR", help="folder of every robot's log, a team dataset "
                   "(`fleetslam team DIR` replays it); the node's own outputs go to DIR/node/")
    p.add_argument("--source", type=Path, metavar="LOG|BAG", help="replay this robot's records from a CARMEN log or a bag "
                   "(without it the node only listens, maps and serves)")
    p.add_argument("--rate", type=float, default=1.0, metavar="X", help="replay at X times real time (default 1)")
    p.add_argument("--connect", nargs="+", action="extend", metavar="ENDPOINT", help="Zenoh endpoints to connect to, "
                   "e.g. tcp/127.0.0.1:7447")
    p.add_argument("--listen", metavar="ENDPOINT", help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7448")
    p.add_argument("--robots", nargs="+", action="extend", metavar="NAME", help="the team's robots (default: the logs "
                   "beside --source, else asked of a teammate)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE", help="a Zenoh config (JSON5) for TLS, access control, "
                   "... (default: peer mode, multicast scouting off)")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML config over the defaults (see `fleetslam config`)")
    p.add_argument("--particles", type=int, help=PARTICLES_HELP)
    p.add_argument("--seed", type=int, help="seed of the random streams (overrides [filter] seed)")
    p.add_argument("--publish-period", type=float, default=1.0, metavar="SECS", help="publish the map, poses and "
                   "encounters this often (default 1)")
    p.add_argument("--fsync-interval", type=float, default=0.1, metavar="SECS", help="write and fsync the logs' new "
                   "lines this often (default 0.1)")
    p.add_argument("--cycle-budget", type=float, default=0.05, metavar="SECS", help="team filter time per cycle (default 0.05)")
    p.add_argument("--loops-period", type=float, default=5.0, metavar="SECS", help="close the team's loops this often "
                   "while mapping, in a background thread, and publish the closed map (default 5; 0: only at the end)")
    p.add_argument("--max-lag", type=float, default=10.0, metavar="SECS", help="a robot silent this long stops holding "
                   "the filter back (default 10)")
    p.add_argument("--linger", type=float, metavar="SECS", help="exit this long after the team's data is all mapped "
                   "(default: serve until interrupted)")
    p.add_argument("--bag-out", type=Path, metavar="FILE.mcap", help="at the end also write the closed map (/map), each "
                   "joined robot's path (/<robot>/path) and map -> <robot>/odom (/tf_static) as one ROS 2 MCAP file, "
                   "as fleetslam team --bag-out")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=_cmd_node)

    p = sub.add_parser("demo", help="simulate the built-in 4-robot team, map it, score it, and write a report")
    p.add_argument("-o", "--output", metavar="OUTDIR", type=Path, default=Path("fleetslam-demo"),
                   help="folder for the outputs (default: ./fleetslam-demo)")
    p.add_argument("--config", type=Path, metavar="FILE", help="TOML config over the defaults (see `fleetslam config`)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.add_argument("--particles", type=int, help=PARTICLES_HELP)
    p.add_argument("--seed", type=int, help="seed of the filter's random streams (overrides [filter] seed)")
    _add_live_options(p)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser(
        "simulate",
        help="simulate a team of robots exploring a building; writes a team dataset folder",
        description="Simulates a team and writes OUTDIR/robot*.clf, team.toml, truth/ and sim.toml. "
        "--config takes a simulator TOML: any subset of the sections of an OUTDIR/sim.toml.",
    )
    _add_run_options(p)
    p.add_argument("--world", default="generated", metavar="WORLD", help="'generated' (a floor plan from the seed, the default), a map_server FILE.yaml, or a FILE.png (dark = wall)")
    p.add_argument("--robots", type=int, metavar="N", help="number of robots (default 4: two pairs far apart)")
    p.add_argument("--duration", type=float, metavar="SECS", help="simulated seconds (default 600)")
    p.add_argument("--seed", type=int, help="seed of the world and every random draw (overrides [sim] seed)")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("config", help="print the default config (TOML)")
    p.set_defaults(func=_cmd_config)

    p = sub.add_parser("eval", help="evaluate results")
    esub = p.add_subparsers(dest="what", metavar="WHAT")
    esub.required = True
    e = esub.add_parser("relations", help="the SLAM benchmark's relation error of a TUM trajectory")
    e.add_argument("trajectory", type=Path, metavar="TRAJ", help="trajectory in TUM format")
    e.add_argument("relations", type=Path, metavar="RELATIONS", help="relations file (t1 t2 x y z roll pitch yaw)")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.add_argument("--tolerance", type=float, default=1e-3, metavar="SECS", help="largest stamp difference that matches (default 0.001)")
    e.add_argument("--by-span", action="store_true",
                   help="also split the translational error by t2 - t1: under 5 s (local accuracy), 5-100 s, 100 s and more (loop closing)")
    e.set_defaults(func=_cmd_eval_relations)
    e = esub.add_parser("team", help="a team run (fleetslam team) against the simulator's ground truth: ATE, RPE, coverage, map accuracy")
    e.add_argument("outdir", type=Path, metavar="OUTDIR", help="output folder of `fleetslam team` (eval.json and map_vs_truth.png are written into it)")
    e.add_argument("truthdir", type=Path, metavar="TRUTHDIR", help="folder with <robot>.tum and map.yaml, or a team dataset folder with truth/")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.add_argument("--tolerance", type=float, default=1e-3, metavar="SECS", help="largest stamp difference that matches (default 0.001)")
    e.add_argument("--delta", type=float, default=1.0, metavar="SECS", help="time between the poses of a relative pose error (default 1.0)")
    e.set_defaults(func=_cmd_eval_team)
    return parser


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from fleetslam import _native

    # Every command's errors, handled here once: the input's fault is one line and exit 2.
    try:
        return args.func(args)
    except _native.InternalError as e:
        # A bug in the engine, caught at the boundary: one line naming the input.
        print(f"fleetslam: internal error: {e}", file=sys.stderr)
        return EXIT_INTERNAL
    except OSError as e:
        return _os_error(e)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        if isinstance(e, _input_errors()):
            return _error(str(e))
        raise


if __name__ == "__main__":
    sys.exit(main())
