"""``bpverify run`` (fly a verified navigation model in the simulator) and ``bpverify experiment`` (many
scenarios, each checked and flown by the b-threads and by the conventional navigator), registered by
`add_commands`."""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from bpverify.errors import BPError, InvalidArgument, ModelError

from .. import __version__
from ..models import parse_params
from ..vehicles.envelope import AIRFRAMES, VEHICLE_MODELS
from ..vehicles.factory import vehicle_params
from .engine import STRATEGIES
from .experiment import ARMS, FAULTS, SCENARIO_MODEL, TABLE1, run_experiment, scenario_summary
from .experiment_report import format_markdown, format_text, write_plots
from .monitor import require_verified

if TYPE_CHECKING:
    from .mission import MissionConfig, MissionResult

__all__ = ["add_commands", "config_from_args", "experiment_args", "experiment_command", "format_run_text",
           "run_command"]


def _probability(text: str) -> float:
    try:
        p = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1), got {text!r}") from None
    if not 0 <= p < 1:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1), got {text!r}")
    return p


def _metres(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}") from None
    if not x >= 0 or x == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return x


def _positive(text: str) -> float:
    x = _metres(text)
    if x == 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return x


def _numbers(text: str, what: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _deviation(text: str) -> tuple[int, float, tuple[int, ...] | None]:
    """``K@T`` or ``K@T:X,Y[,Z]``: obstacle K leaves its route at T s, for cell X,Y (default: the UAV's cell)."""
    head, _, cell = text.partition(":")
    k, at, t = head.partition("@")
    try:
        k_, t_ = int(k), float(t)
        target = tuple(int(v) for v in cell.split(",")) if cell else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"--deviate {text!r}: expected K@T or K@T:X,Y (obstacle index, seconds, "
                                         f"target cell), e.g. 1@8:5,3") from None
    if not at or k_ < 0 or t_ < 0:
        raise argparse.ArgumentTypeError(f"--deviate {text!r}: expected K@T with K >= 0 and T >= 0, e.g. 1@8")
    return k_, t_, target


def _gps_jump(text: str) -> tuple[float, tuple[float, ...]]:
    """``T:DX,DY[,DZ]``: from T s the GPS is off by (DX, DY[, DZ]) m."""
    t, sep, off = text.partition(":")
    offset = _numbers(off, "--gps-jump") if sep else ()
    try:
        t_ = float(t)
    except ValueError:
        t_ = -1.0
    if t_ < 0 or len(offset) not in (2, 3):
        raise argparse.ArgumentTypeError(f"--gps-jump {text!r}: expected T:DX,DY (seconds, metres), e.g. 10:1.5,0")
    return t_, offset


def _operator(text: str) -> tuple[str, float]:
    """``CMD@T``: the operator sends hold, home or land at T s."""
    cmd, _, t = text.partition("@")
    try:
        t_ = float(t)
    except ValueError:
        t_ = -1.0
    if cmd not in ("hold", "home", "land") or t_ < 0:
        raise argparse.ArgumentTypeError(f"--operator {text!r}: expected CMD@T with CMD hold, home or land, e.g. "
                                         f"home@12")
    return cmd, t_


def add_commands(subparsers) -> None:
    """Register ``run`` and ``experiment`` on the `subparsers` of ``bpverify``'s argument parser."""
    r = subparsers.add_parser(
        "run", help="fly a verified navigation model in the simulator (exit 0 at the goal, 1 otherwise, 2 error)",
        description="Fly MODEL's compiled tables in the kinematic UAV simulation, every event from the world checked "
                    "by the conformance monitor. Refuses a model without a passing `bpverify check` of these "
                    "contents (recorded in verified.json in $BPVERIFY_CACHE, else ~/.cache/bpverify) unless "
                    "--unverified, and parameters for which the refinement to the flight is not proved. Exit code: "
                    "0 landed at the goal (or at an ending the model accepts), 1 landed elsewhere, failsafe, "
                    "collision or timeout, 2 an error.")
    r.add_argument("model", help="a navigation model file (.py)")
    r.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter, as a JSON literal (repeatable)")
    r.add_argument("--seed", type=int, default=0, help="seeds the wind, sensors, roamers and faults (default 0)")
    r.add_argument("--record", metavar="FILE.jsonl", help="write the flight log, one JSON line per BP step")
    r.add_argument("--plot", metavar="FILE.png", help="draw the flight (needs the 'plot' extra)")
    r.add_argument("--format", choices=["text", "json"], default="text",
                   help="text for people (default), json for programs")
    r.add_argument("--unverified", action="store_true", help="fly even without a passing check of the model")
    r.add_argument("--strategy", choices=STRATEGIES, default="priority",
                   help="the event selection strategy (default priority: the one liveness was verified for)")
    f = r.add_argument_group("faults and weather")
    f.add_argument("--lidar-dropout", type=_probability, default=0.0, metavar="P", help="probability a ray is lost")
    f.add_argument("--perception", choices=["truth", "lidar"], default="lidar",
                   help="where the dynamic obstacles come from: lidar tracks (default), so that dropout, noise and "
                        "occlusion matter, or the simulator's ground truth (an idealised flight)")
    f.add_argument("--lidar-noise", type=_metres, default=0.0, metavar="M", help="lidar range noise (std, m)")
    f.add_argument("--position-noise", type=_metres, default=0.0, metavar="M", help="GPS and barometer noise (m)")
    f.add_argument("--gust", type=_metres, default=0.0, metavar="M/S", help="largest wind gust (m/s)")
    f.add_argument("--deviate", type=_deviation, action="append", default=[], metavar="K@T[:X,Y]",
                   help="obstacle K leaves its route at T s for cell X,Y (default: the UAV's cell); repeatable")
    f.add_argument("--gps-jump", type=_gps_jump, default=None, metavar="T:DX,DY",
                   help="from T s the GPS is off by (DX, DY) m")
    f.add_argument("--operator", type=_operator, action="append", default=[], metavar="CMD@T",
                   help="operator command hold, home or land at T s (needs a model with -p operator=true)")
    w = r.add_argument_group("vehicle and world")
    _vehicle_options(w)
    w.add_argument("--control-period", type=_positive, default=None, metavar="S",
                   help="seconds per BP round (default 2)")
    w.add_argument("--reference", choices=["continuous", "rest-to-rest"], default="continuous",
                   help="continuous (default): each move flies through the next cell centre at the pass speed, "
                        "braking only when no move follows (the point mass; RotorPy flies rest to rest); "
                        "rest-to-rest: each move stops at its cell centre")
    w.add_argument("--pass-speed", type=_metres, default=None, metavar="M/S",
                   help="the continuous reference's speed through a cell centre, per axis (default: cell / period, "
                        "less where braking needs it; the preflight refuses one too fast)")
    w.add_argument("--uav-radius", type=_positive, default=None, metavar="M", help="the UAV's radius (default 0.3)")
    w.add_argument("--climb-rate", type=_positive, default=None, metavar="M/S",
                   help="the take-off's climb rate (default 1; the climb must fit in a control period)")
    w.add_argument("--max-speed", type=_positive, default=None, metavar="M/S",
                   help="the vehicle's speed limit, which sets the reference profile's (default 3; RotorPy: its "
                        "airframe's rating)")
    w.add_argument("--max-accel", type=_positive, default=None, metavar="M/S2",
                   help="the vehicle's acceleration limit, likewise (default 6; RotorPy: its airframe's rating)")
    w.add_argument("--max-gust", type=_metres, default=None, metavar="M/S",
                   help="the gust the proof is declared for (default 2; RotorPy: its airframe's rating); --gust "
                        "above it is a fault the monitor must catch")
    w.add_argument("--obstacle-radius", type=_positive, default=0.12, metavar="M",
                   help="the dynamic obstacles' radius (default 0.12; with the perception's error it must fit in "
                        "the model's NavOptions.body_radius, 0.25)")
    w.add_argument("--obstacle-speed", type=_positive, default=None, metavar="M/S",
                   help="fly every dynamic obstacle at this speed instead of its world's (the preflight refuses a "
                        "speed the model's schedules do not cover)")
    w.add_argument("--max-time", type=_positive, default=None, metavar="S",
                   help="simulated seconds before a timeout (default: the battery's rounds and a margin)")
    ros = r.add_argument_group("ROS 1 (docs/ROS.md)")
    ros.add_argument("--ros", action="store_true",
                     help="publish the flight on ROS topics as it flies (the topics of export --to rosbag1, and "
                          "/clock); needs rospy and a running roscore")
    ros.add_argument("--ros-master", metavar="URI", default=None,
                     help="--ros: the ROS master (default $ROS_MASTER_URI, else http://localhost:11311)")
    ros.add_argument("--ros-speed", type=_metres, default=1.0, metavar="X",
                     help="--ros: publish at X times real time (default 1; 0: as fast as the simulation runs)")
    r.set_defaults(func=run_command)
    x = subparsers.add_parser(
        "experiment", help="check and fly many seeded scenarios with the b-threads and with a conventional navigator",
        description="Draw --runs seeded scenarios (random worlds from models/nav_scenario.py by default, or MODEL's "
                    "world), verify each one (arm 'bp' flies only what passed its check) and fly it with the "
                    "verified b-threads (arm 'bp') and with the same navigation written as one plain-Python loop "
                    "(arm 'conventional'); --table1 adds the seed's 2 x 2 feasibility table. Rows are the same for "
                    "any --jobs. Exit code: 0 done and the bp arm never collided, 1 a bp-arm collision, 2 an error.")
    x.add_argument("model", nargs="?", default=None, metavar="MODEL",
                   help="a navigation model (default: the shipped models/nav_scenario.py, a new random scenario "
                        "per run)")
    x.add_argument("--model", dest="model_option", default=None, help=argparse.SUPPRESS)  # the old spelling
    x.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter for every scenario and arm, as a JSON literal (repeatable)")
    x.add_argument("--runs", type=int, default=100, help="scenarios, each flown by every arm (default 100)")
    x.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: the cores)")
    x.add_argument("--seed", type=int, default=0, help="the experiment's seed: scenario i is drawn from it and i, "
                                                       "and flies with seed + i (default 0)")
    x.add_argument("--faults", choices=sorted(FAULTS), default="moderate",
                   help="sensor and weather faults: moderate = 10%% lidar dropout, 0.1 m position noise, 2 m/s gusts "
                        "(default); strong = 30%%, 0.15 m, 2 m/s")
    x.add_argument("--perception", choices=["truth", "lidar"], default="truth",
                   help="where both arms' dynamic obstacles come from: the ground truth (default: the seed's "
                        "comparison of the navigators, an idealised perception) or lidar tracks, as `run` flies")
    x.add_argument("--table1", action="store_true",
                   help="fly the seed's Table 1 arms too: with / without the safety and avoidance b-threads x with / "
                        "without the moving obstacles (flown unchecked)")
    x.add_argument("--engine", choices=["local", "ray"], default="local",
                   help="local worker processes (default), or Ray tasks (the 'distributed' extra)")
    x.add_argument("--address", default=None, metavar="auto|HOST:PORT",
                   help="--engine ray: the cluster to join (default: a local Ray instance)")
    x.add_argument("-o", "--output", dest="out", metavar="DIR",
                   help="write runs.jsonl (one row per run, as each scenario ends), runs.csv, experiment.json, "
                        "report.md, and the plots (with the 'plot' extra) into DIR")
    x.add_argument("--out", dest="out_option", default=None, help=argparse.SUPPRESS)  # the old spelling
    x.add_argument("--format", choices=["text", "json"], default="text",
                   help="text for people (default), json for programs")
    _vehicle_options(x)
    x.set_defaults(func=experiment_command)


def _vehicle_options(group) -> None:
    """``--vehicle`` and ``--airframe``, for ``run`` and ``experiment``."""
    group.add_argument("--vehicle", choices=VEHICLE_MODELS, default="point",
                       help="what flies: the project's point mass (default) or RotorPy's quadrotor and SE(3) "
                            "controller (the 'rotorpy' extra)")
    group.add_argument("--airframe", choices=AIRFRAMES, default="hummingbird",
                       help="RotorPy's parameter set (default hummingbird)")


def config_from_args(args: argparse.Namespace, dims: int = 2) -> MissionConfig:
    """The `MissionConfig` of parsed ``bpverify run`` arguments, for a `dims`-D world."""
    from .mission import MissionConfig

    vehicle = vehicle_params(args.vehicle, args.airframe, dims)
    given = {k: getattr(args, k) for k in ("max_speed", "max_accel", "max_gust") if getattr(args, k) is not None}
    if given:
        vehicle = replace(vehicle, **given)
    if args.control_period is not None:
        vehicle = replace(vehicle, control_period=args.control_period)
    if args.uav_radius is not None:
        vehicle = replace(vehicle, radius=args.uav_radius)
    if args.climb_rate is not None:
        vehicle = replace(vehicle, climb_rate=args.climb_rate)
    return MissionConfig(seed=args.seed, vehicle=vehicle, vehicle_model=args.vehicle, airframe=args.airframe,
                         strategy=args.strategy,
                         obstacle_radius=args.obstacle_radius, obstacle_speed=args.obstacle_speed,
                         lidar_noise=args.lidar_noise,
                         lidar_dropout=args.lidar_dropout, position_noise=args.position_noise, gust=args.gust,
                         perception=args.perception,
                         deviations=tuple(args.deviate), gps_jump=args.gps_jump, operator=tuple(args.operator),
                         max_time=args.max_time, reference=args.reference, pass_speed=args.pass_speed)


def format_run_text(result: MissionResult, name: str = "") -> str:
    """A readable summary of a flight."""
    head = f"{result.model}{f' [{name}]' if name else ''} seed {result.seed}: {result.outcome} — {result.reason}"
    nav = "—" if result.navigation_time is None else f"{result.navigation_time:.2f} s"
    clear = "—" if result.min_clearance is None else f"{result.min_clearance:.3f} m"
    lines = [head,
             f"  navigation time {nav}, simulated {result.sim_time:.2f} s in {result.wall_time:.2f} s of wall time",
             f"  odometry {result.odometry:.2f} m, min clearance {clear}, {result.replans} replans, "
             f"{result.bp_steps} BP steps, {result.monitor_alarms} monitor alarms"]
    for t, kind, message in result.notices:
        lines.append(f"  notice ({kind}, t={t:.2f} s): {message}")
    for a in result.alarms:
        lines.append(f"  alarm ({a.kind}, t={a.time:.2f} s): {a.message}")
        if a.assumption:
            lines.append(f"    assumption: {a.assumption}")
    if result.collision:
        c = result.collision
        lines.append(f"  collision at t={c['time']:.2f} s with {c['with']}, {c['depth']:.3f} m deep, at "
                     f"{c['position']}")
    return "\n".join(lines)


def _error(command: str, exc: BPError | OSError) -> int:
    """Print a command's error as one line (no traceback) and return exit code 2."""
    text = str(exc) if isinstance(exc, BPError) else f"{exc.filename or ''}: {exc.strerror}"
    print(f"bpverify {command}: {text}", file=sys.stderr)
    return 2


def run_command(args: argparse.Namespace) -> int:
    """``bpverify run``: 0 landed at the goal (or at an ending the model accepts), 1 anywhere else, a fail-safe,
    a collision or a timeout, 2 an error (one message, no traceback)."""
    from ..cli import Progress
    from .mission import fly, load_mission  # the simulator loads only when a mission flies

    try:
        config = config_from_args(args)
        if not args.ros and (args.ros_master is not None or args.ros_speed != 1.0):
            raise InvalidArgument("--ros-master and --ros-speed go with --ros")
        if args.vehicle == "rotorpy":
            from ..vehicles.rotorpy import require_rotorpy

            require_rotorpy()
        if args.plot:
            from .plot import require_matplotlib

            require_matplotlib()
        params = parse_params(args.param)
        sinks = []
        if args.ros:  # before compiling: no master, or no rospy, is an error at once
            from .rosbridge import RosBridge

            sinks.append(RosBridge(args.ros_master, args.ros_speed))
        progress = Progress(args.model) if sys.stderr.isatty() else None
        try:
            mission = load_mission(args.model, params, progress.compiling if progress else None)
        finally:
            if progress:
                progress.done()
        config = config_from_args(args, mission.plan.world.grid.dims)
        if args.unverified:
            print(f"bpverify run: warning: flying {args.model} without checking that it was verified",
                  file=sys.stderr)
        else:
            require_verified(mission.program, args.model)
        result = fly(mission, config, record=args.record, sinks=sinks)
        if args.plot:
            from .plot import plot_mission

            plot_mission(result, args.plot)
    except (BPError, OSError) as exc:
        return _error("run", exc)
    if args.format == "json":
        print(json.dumps(result.to_json(), indent=1))
    else:
        print(format_run_text(result, mission.program.name))
    return 0 if result.outcome == "reached_goal" or result.accepted else 1


def experiment_args(args: argparse.Namespace) -> argparse.Namespace:
    """``experiment``'s arguments with the old spellings (``--model M``, ``--out D``) resolved, with a warning,
    and the default model filled in."""
    for old, new in (("model", "the model first, bpverify experiment MODEL"), ("out", "-o/--output")):
        if getattr(args, f"{old}_option") is not None:
            print(f"bpverify experiment: --{old} is deprecated: give {new}", file=sys.stderr)
    args.model = args.model_option or args.model or str(SCENARIO_MODEL)
    args.out = args.out or args.out_option
    return args


def experiment_command(args: argparse.Namespace) -> int:
    """``bpverify experiment``: 0 done with no collision in the bp arm, 1 a bp-arm collision, 2 an error."""
    args = experiment_args(args)
    from .mission import MissionConfig

    wall = time.perf_counter()
    try:
        params = parse_params(args.param)
        if args.runs < 1 or args.jobs < 1:
            raise ModelError(f"experiment: --runs and --jobs must be at least 1, got runs={args.runs}, "
                             f"jobs={args.jobs}")
        arms = ARMS + (tuple(a for a in TABLE1 if a != "nav+obstacles") if args.table1 else ())
        out = Path(args.out) if args.out else None
        config = MissionConfig(**FAULTS[args.faults], vehicle_model=args.vehicle, airframe=args.airframe,
                               perception=args.perception)
        rows, summary = run_experiment(args.model, args.runs, args.seed, args.jobs, config, out, params, arms,
                                       progress=sys.stderr.isatty(), engine=args.engine, address=args.address)
    except (BPError, OSError) as exc:
        return _error("experiment", exc)
    if args.table1:  # the seed's "with navigation b-threads, with obstacles" cell is the bp arm
        bp = next(a for a in summary["arms"] if a["name"] == "bp")
        summary["arms"].append({**bp, "name": "nav+obstacles"})
    report = {"version": __version__, "model": str(args.model), "runs": args.runs, "seed": args.seed,
              "faults": args.faults, "perception": args.perception, "jobs": args.jobs, "engine": args.engine,
              "seconds": round(time.perf_counter() - wall, 3), "scenarios": scenario_summary(rows), **summary}
    if out is not None:
        (out / "experiment.json").write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
        command = "bpverify experiment " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        (out / "report.md").write_text(format_markdown(report, command) + "\n", encoding="utf-8")
        write_plots(rows, out)
    print(json.dumps(report, indent=1) if args.format == "json" else format_text(report))
    return 1 if any(a["collisions"] for a in summary["arms"] if a["name"] == "bp") else 0
