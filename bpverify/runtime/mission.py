"""Flying a navigation mission: the engine selects, the simulated world answers, the monitors watch.

One *round* lasts one control period: the engine selects a UAV action (the priority strategy's choice,
so the flight follows a verified path), the vehicle tracks the cell centre it names while the dynamic
obstacles take their step, and at the end of the period what the world did becomes environment events,
in order: ``obstacle(k, cell)`` for each obstacle, ``seen(c)`` for hidden static obstacles the lidar
found within the model's range, and due operator commands. The monitor checks each one against the
verified environment model before it is stepped. Other system events (``battery_low``, ``replan``) take
no time.

Assumptions the proof needs of the continuous world are watched as well: each obstacle's body stays in the
cells the model lets it sweep this round (its track), the tracking error stays within the proved bound,
the position estimate stays within the estimation allowance (the GPS fixes are plausible and agree with
the lidar's fixes on the static map; once the GPS is found faulty, the lidar's fixes stand in for it while
they are precise enough, a fault handled that the log records as a notice), every move ends within its
period, and the lidar reports every hidden obstacle the model says it sees. Where the lidar sees no mapped
structure it cannot check the estimate, and only the GPS's own gates do. Any broken assumption is an
alarm: the engine stops and the fail-safe (`bpverify.runtime.failsafe`) flies a manoeuvre clear of the
intruders and lands (outcome ``failsafe``): it reverses a climb, finishes or halts the current move, perhaps
moves to a neighbouring cell first, choosing by the model's tables for the obstacles that keep to the model
(look-ahead 2 keeps the UAV's cell clear for the round the descent needs to leave the flight level) and by
each intruder's reach at its speed from where the monitor sees it. ``collision`` means the simulated
bodies actually met: the UAV's ball and an obstacle's (balls; a 2D world's obstacles fly at the flight
altitude), or the UAV's ball and an occupied cell.

Before flying, `preflight` proves that the discrete model refines the flight for these parameters
(`prove_refinement` for the vehicle, plus the obstacle and take-off facts of the simulated world), and
`fly` refuses (`UnsafeParameters`) when it does not.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from bpverify.errors import BPError, InvalidArgument, ModelError
from nav_bthreads.events import TICK

from ..events import Event
from ..models import compile_model, load_bprogram
from ..program import CompiledProgram
from ..vehicles import Phase, Samples, VehiclePort
from ..vehicles.envelope import AIRFRAMES, VEHICLE_MODELS, Envelope, envelope
from ..vehicles.factory import make_vehicle
from ..vehicles.pointmass import VehicleParams, move_time
from .conventional import ConventionalEngine, ConventionalMonitor
from .engine import STRATEGIES, Engine, bits
from .estimator import MapFix, PoseEstimator, ScanMatcher, estimation_allowance
from .failsafe import Body, Situation, intruder_of, plan_failsafe
from .monitor import Alarm, Monitor
from .obstacles import boxes_gap
from .perception import ObstacleTracker, line_fit_error
from .refinement import (
    RefinementParams,
    RefinementResult,
    default_pass_speed,
    flow_axis_limits,
    format_refinement,
    obstacle_round_facts,
    prove_refinement,
)
from .sensors import Lidar, WindGusts
from .world import UAV_ACTIONS, NavWorld, ObstacleTrack, describe_event, fmt_cell

__all__ = ["OUTCOMES", "REFERENCES", "FlightLog", "Mission", "MissionConfig", "MissionResult", "Preflight", "RowSink",
           "UnsafeParameters", "fly", "format_preflight", "load_mission", "preflight", "vehicle_for"]

OUTCOMES = ("reached_goal", "landed", "failsafe", "collision", "timeout")
REFERENCES = ("continuous", "rest-to-rest")
_TOUCH = 1e-6  # m: a body this close to a cell's edge touches it (the clock's rounding decides no more)
_TICK = 0.1  # s between the checks of the continuous assumptions (and the tracking scans)
_TRACKING_RAYS = 720  # a tracking scan's rays per line (0.5 degrees: a 0.24 m body at 8 m spans 3 or more)
# 3D: 33 scan lines 5 degrees apart to +-80 degrees (a 0.24 m body within 2.7 m meets one), of 360 rays each (1
# degree: a body at 6 m spans 2 or more). 9 lines 10 degrees apart to +-40 left nav_tower's bird above the UAV's
# next cell between them, and 25 to +-60 left it above the top line when the UAV flew beneath it: unseen, its
# region reached the move and the flight failed safe (seed 0 at 3.6 s; 6 of seeds 0-7). Now seeds 0-11 land.
_TRACKING_LINES = np.arange(-80, 81, 5)
_TRACKING_RAYS_3D = 360
_REPLANS = frozenset({"replan", "seen", "battery_low", "operator('home')", "operator('land')"})
_LIVELOCK = 10_000  # system events without a UAV action before the flight counts as stuck
_ASSUMPTIONS = {"tracking": "gusts stay within the vehicle's max_gust, so the tracking error stays within its bound",
                "gps": "the position estimate errs by no more than the estimation allowance: GPS noise, or the "
                       "lidar's fixes on the map once the GPS is faulty"}


@dataclass(frozen=True)
class MissionConfig:
    """The simulated world's parameters and the faults to inject (SI units).

    Parameters
    ----------
    seed : int
        Seeds every random choice (roamers' walks, wind, sensor noise, the ``random`` strategy).
    vehicle : VehicleParams
    vehicle_model : str
        What flies: ``"point"`` (the project's point mass, `SimVehicle`) or ``"rotorpy"`` (RotorPy's quadrotor
        and SE(3) controller, `bpverify.vehicles.rotorpy`; the optional ``rotorpy`` extra).
    airframe : str
        RotorPy's parameter set: ``"hummingbird"`` (default) or ``"crazyflie"``.
    strategy : str
        ``"priority"`` (the verified one) or ``"random"``.
    obstacle_radius : float
        Radius of the dynamic obstacles' bodies (m). The model reserves `NavOptions.body_radius` for a body:
        its radius and the perception's error must fit in it (the preflight proves it).
    perception : str
        ``"truth"`` (default): the dynamic obstacles reach the model and the monitor from the simulator's
        ground truth; ``"lidar"``: from lidar tracks (`bpverify.runtime.perception`), so that dropout, noise
        and occlusion matter (an obstacle unseen or uncertain near the UAV trips the track monitor).
    obstacle_speed : float, optional
        A scenario's speed (m/s) for every dynamic obstacle instead of its world's (`World.speeds`). The
        obstacles keep their speed whatever the control period; the preflight proves with z3 that the
        model's steps cover them (`obstacle_round_facts`) and refuses the flight when they do not.
    lidar_rays, lidar_range, lidar_noise, lidar_dropout
        The lidar (`Lidar`): rays, range (m), range noise (m), probability a ray gives no return. Its scans
        find hidden obstacles and check the position estimate against the map (`ScanMatcher`).
    position_noise : float
        Standard deviation of the GPS and barometer fixes (m).
    gust : float
        Largest speed of the simulated gusts (m/s); above ``vehicle.max_gust`` the proof's assumption breaks.
    deviations : tuple of (k, time, cell or None)
        Faults: obstacle k leaves its route at `time` for `cell` (None: the UAV's cell at that time).
    gps_jump : (time, offset), optional
        Fault: from `time` the GPS is off by `offset` (2 or 3 numbers, m).
    operator : tuple of (command, time)
        Operator commands (``hold``, ``home``, ``land``), sent at the end of the first round after `time`.
    max_time : float, optional
        Simulated seconds before the outcome is ``timeout`` (default: the battery's rounds and a margin).
    rescans : int
        Extra lidar scans at the end of a round while a hidden obstacle in range has not been seen.
    reference : str
        How UAV actions become the vehicle's reference: ``"continuous"`` (default; the point mass only, RotorPy
        falls back to rest to rest) flies each move through the next cell centre at the pass speed, without
        stopping (`Vehicle.fly_through`); ``"rest-to-rest"`` starts each move from rest and ends it at rest.
    pass_speed : float, optional
        The continuous reference's speed through a cell centre, per axis (m/s); default `default_pass_speed`
        (the cruise speed cell / period, less where braking or a reversal needs it). The preflight refuses one
        too fast.
    """

    seed: int = 0
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    vehicle_model: str = "point"
    airframe: str = "hummingbird"
    strategy: str = "priority"
    obstacle_radius: float = 0.12
    perception: str = "truth"
    obstacle_speed: float | None = None
    lidar_rays: int = 180
    lidar_range: float = 10.0
    lidar_noise: float = 0.0
    lidar_dropout: float = 0.0
    position_noise: float = 0.0
    gust: float = 0.0
    deviations: tuple[tuple[int, float, tuple[int, ...] | None], ...] = ()
    gps_jump: tuple[float, tuple[float, ...]] | None = None
    operator: tuple[tuple[str, float], ...] = ()
    max_time: float | None = None
    rescans: int = 4
    reference: str = "continuous"
    pass_speed: float | None = None

    def __post_init__(self):
        if not isinstance(self.vehicle, VehicleParams):
            raise InvalidArgument(f"vehicle must be a VehicleParams, got vehicle={self.vehicle!r}")
        if self.vehicle_model not in VEHICLE_MODELS:
            raise InvalidArgument(f"vehicle_model must be one of {', '.join(VEHICLE_MODELS)}, got "
                                  f"vehicle_model={self.vehicle_model!r}")
        if self.airframe not in AIRFRAMES:
            raise InvalidArgument(f"airframe must be one of {', '.join(AIRFRAMES)}, got airframe={self.airframe!r}")
        if self.strategy not in STRATEGIES:
            raise InvalidArgument(f"strategy must be one of {STRATEGIES}, got strategy={self.strategy!r}")
        _number("lidar_range", self.lidar_range, positive=True)
        for name in ("lidar_noise", "position_noise", "gust"):
            _number(name, getattr(self, name))
        if not 0 <= self.lidar_dropout < 1:
            raise InvalidArgument(f"lidar_dropout must be a probability in [0, 1), got {self.lidar_dropout!r}")
        _number("obstacle_radius", self.obstacle_radius, positive=True)
        if self.perception not in ("lidar", "truth"):
            raise InvalidArgument(f"perception must be 'lidar' or 'truth', got perception={self.perception!r}")
        if self.reference not in REFERENCES:
            raise InvalidArgument(f"reference must be one of {', '.join(REFERENCES)}, got reference={self.reference!r}")
        if self.pass_speed is not None:
            _number("pass_speed", self.pass_speed)
        for name in ("max_time", "obstacle_speed"):
            if getattr(self, name) is not None:
                _number(name, getattr(self, name), positive=True)
        for cmd, t in self.operator:
            if cmd not in ("hold", "home", "land"):
                raise InvalidArgument(f"operator command must be hold, home or land, got {cmd!r}")
            _number("operator time", t)
        for k, t, _ in self.deviations:
            if not isinstance(k, int) or k < 0:
                raise InvalidArgument(f"a deviation needs an obstacle index >= 0, got {k!r}")
            _number("deviation time", t)
        if self.gps_jump is not None:
            t, off = self.gps_jump
            _number("gps jump time", t)
            if len(off) not in (2, 3):
                raise InvalidArgument(f"a GPS jump offset has 2 or 3 numbers (m), got {off!r}")
        steps = self.vehicle.control_period / self.vehicle.sim_dt
        if abs(steps - round(steps)) > 1e-6:
            raise InvalidArgument(f"control_period={self.vehicle.control_period} must be a whole number of "
                                  f"sim_dt={self.vehicle.sim_dt} steps")


def _number(name: str, value: Any, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) or value < 0 \
            or (positive and value == 0):
        raise InvalidArgument(f"{name} must be a finite number {'>' if positive else '>='} 0, got {name}={value!r}")
    return float(value)


# -- loading ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Mission:
    """A navigation model ready to fly: the compiled tables and the `NavPlan` they were compiled from."""

    path: str
    program: CompiledProgram | None  # None: flown by the conventional navigator (`load_plan`)
    plan: Any  # nav_bthreads.plan.NavPlan
    params: dict


_LOADED: dict[tuple, Mission] = {}  # the last missions loaded, at most _LOADED_MAX (an experiment loads hundreds)
_LOADED_MAX = 8


def load_mission(path: str | os.PathLike, params: dict | None = None,
                 progress: Callable[[str, int, int], None] | None = None) -> Mission:
    """Load and compile a navigation model file (the last `_LOADED_MAX` memoised per process by file, contents'
    time and params; the tables come from the compile cache when `bpverify check` compiled them). `progress` is
    the compiler's callback (b-thread, local states, transitions), called only when it compiles.

    Raises `ModelError` when the model is not a navigation model (its b-program has no ``meta["plan"]``).
    """
    from nav_bthreads.plan import NavPlan

    p = Path(path)
    if p.suffix == ".json":
        raise ModelError(f"{p}: a JSON model has no world to fly; run a navigation model (.py)")
    if not p.is_file():
        raise ModelError(f"{p}: no such model file")
    params = dict(params or {})
    key = (str(p.resolve()), p.stat().st_mtime_ns, json.dumps(params, sort_keys=True, default=repr))
    if key not in _LOADED:
        model = compile_model(p, params, **({} if progress is None else {"progress": progress}))
        plan = model.bprogram.meta.get("plan")
        if not isinstance(plan, NavPlan):
            raise ModelError(f"{p}: not a navigation model: its b-program has no NavPlan in meta['plan'] "
                             f"(build it with nav_bthreads.program.navigation_program)")
        if len(_LOADED) >= _LOADED_MAX:
            del _LOADED[next(iter(_LOADED))]
        _LOADED[key] = Mission(str(path), model.program, plan, model.used)
    return _LOADED[key]


def load_plan(path: str | os.PathLike, params: dict | None = None) -> Mission:
    """A navigation model's plan without its compiled b-threads: what the conventional navigator
    (`bpverify.runtime.conventional`) flies. Raises `ModelError` as `load_mission` does."""
    from nav_bthreads.plan import NavPlan

    p = Path(path)
    if p.suffix == ".json" or not p.is_file():
        raise ModelError(f"{p}: no navigation model file (.py)")
    bprogram, _, used = load_bprogram(p, dict(params or {}))
    plan = bprogram.meta.get("plan")
    if not isinstance(plan, NavPlan):
        raise ModelError(f"{p}: not a navigation model: its b-program has no NavPlan in meta['plan']")
    return Mission(str(path), None, plan, used)


# -- the refinement, before flying -------------------------------------------------------------------------
class UnsafeParameters(BPError):
    """The discrete model does not provably refine the flight for these parameters."""


@dataclass(frozen=True)
class Preflight:
    """The facts that make the verified discrete run a safe flight, and whether each was proved."""

    ok: bool
    facts: list[tuple[str, bool, str]]
    counterexample: dict | None
    params: RefinementParams
    notes: list[str]


def vehicle_for(plan, params: VehicleParams) -> VehicleParams:
    """The vehicle's parameters for `plan`'s world: 3D worlds take off to the centre of the flight start cell."""
    if plan.world.grid.dims == 3:
        return replace(params, takeoff_height=(plan.flight_start[2] + 0.5) * plan.world.grid.cell_size)
    return params


def preflight(plan, config: MissionConfig) -> Preflight:
    """Prove, for the vehicle, the cell size and the obstacles of `config`, that the discrete model refines
    the flight.

    Facts: `prove_refinement`'s ``uav-in-swept-cells`` and ``move-feasible`` with the vehicle's tracking error
    bound (`Envelope`: computed for the point mass, measured for RotorPy, whose facts say the flight is inside
    the measurement) plus the estimation allowance of the position noise, for the reference flown (rest to
    rest, or continuous at the pass speed, with its braking: ``uav-in-swept-cells brake``); per dynamic
    obstacle, at its world's speed (or `MissionConfig.obstacle_speed`), `obstacle_round_facts`:
    ``obstacle-in-swept-cells(k)`` (a body of the radius the model reserves stays in its reported cell and the
    next within a period), for a patrol
    ``obstacle-schedule(k)`` (the flight's period and speed give the model's schedule), and
    ``perception-margin(k)`` (the body's radius and the perception's error fit in the reserved radius);
    ``takeoff-fits`` (the climb ends within a period);
    ``landing-leaves-the-level`` (the model forgets the UAV once it lands, but keeps its last cell clear for
    one more round with look-ahead 2: within that round the descent, after braking from the pass speed, must
    take the UAV's ball below the obstacles' balls at the flight level).
    """
    vp = vehicle_for(plan, config.vehicle)
    grid = plan.world.grid
    c, dims, period = grid.cell_size, grid.dims, vp.control_period
    allowance = estimation_allowance(config.position_noise, dims)
    env = envelope(config.vehicle_model, vp, config.airframe, c, dims)
    facts = list(env.facts)
    cex = next(({"fact": name, "detail": detail} for name, ok, detail in facts if not ok), None)
    rp = _uav_params(config, vp, env, c, dims)
    brake = 0.0 if rp.pass_speed is None else rp.pass_speed / flow_axis_limits(rp)[0]  # s before a landing descends
    if math.isfinite(env.tracking_error):
        proof = _prove(rp)
        uav = ("uav-in-swept-cells", "move-feasible")
        facts += [f for f in proof.facts if f[0].startswith(uav)]
        cex = cex or proof.counterexample
    r, reserved = config.obstacle_radius, plan.options.body_radius
    for k, (kind, cells, speed) in enumerate(plan.obstacle_motion()):
        v = speed if config.obstacle_speed is None else config.obstacle_speed
        for name, ok, detail, found in obstacle_round_facts(k, c, reserved, v, period):
            facts.append((name, ok, detail))
            cex = cex or found
        if kind == "patrol":
            name, ok, detail, found = _schedule_fact(plan, k, cells, v, reserved, period)
            facts.append((name, ok, detail))
            cex = cex or found
        margin = perception_margin(config, dims) + (v * _TICK if config.perception == "lidar" else 0.0)
        fits = r + margin <= reserved
        facts.append((f"perception-margin({k})", fits,
                      ("proved: " if fits else "") + f"obstacle {k}'s radius {r:g} m and the perception's error "
                      f"{margin:.4g} m (the estimate's allowance, the fit's, a scan interval at {v:g} m/s) "
                      f"{'fit within' if fits else 'exceed'} the {reserved:g} m the model reserves for a body "
                      f"(NavOptions.body_radius)"))
        if not fits:
            cex = cex or {"fact": f"perception-margin({k})", "radius": r, "margin": margin, "reserved": reserved}
    climb = move_time(vp, vp.takeoff_height, vp.climb_rate)
    if climb <= period:
        facts.append(("takeoff-fits", True, f"proved: the climb to {vp.takeoff_height:g} m takes {climb:.3f} s "
                                            f"<= {period:g} s"))
    else:
        facts.append(("takeoff-fits", False, f"the climb to {vp.takeoff_height:g} m takes {climb:.3f} s > the "
                                             f"control period {period:g} s"))
        cex = cex or {"fact": "takeoff-fits", "climb_time": climb, "period": period}
    lookahead = plan.options.lookahead
    drop = vp.radius + r + env.tracking_error
    descent = brake + _descent_time(vp, drop)
    braking = f"braking from the pass speed for {brake:.3f} s, then " if brake else ""
    if lookahead >= 2 and descent <= period:
        facts.append(("landing-leaves-the-level", True,
                      f"proved: {braking}descending {drop:.3f} m (both radii and the tracking error) takes "
                      f"{descent:.3f} s <= {period:g} s, the round the model's look-ahead {lookahead} keeps the "
                      f"landing cell clear"))
    else:
        why = (f"the model keeps the landing cell clear for no round after the UAV's last action (look-ahead "
               f"{lookahead})" if lookahead < 2 else
               f"{braking}descending {drop:.3f} m below the obstacles at the flight level takes {descent:.3f} s > "
               f"{period:g} s")
        facts.append(("landing-leaves-the-level", False, why))
        cex = cex or {"fact": "landing-leaves-the-level", "descent": drop, "descent_time": descent,
                      "period": period, "lookahead": lookahead}
    notes = [f"tracking error {rp.tracking_error:.4g} m = the {env.model} vehicle's bound {env.tracking_error:.4g} m "
             f"in gusts up to {vp.max_gust:g} m/s ({env.source}) + {env.estimate_gain:.4g} x the estimation allowance "
             f"{allowance:.4g} m (position noise {config.position_noise:g} m)",
             "the obstacles fly at their world's speeds; each is reported in a cell until its body has left it "
             "(obstacle-in-swept-cells), and the track monitor alarms when a body strays from its modelled step",
             _reference_note(config, rp, env)]
    return Preflight(all(ok for _, ok, _ in facts), facts, cex, rp, notes)


def _uav_params(config: MissionConfig, vp: VehicleParams, env: Envelope, cell: float, dims: int) -> RefinementParams:
    """The refinement proof's parameters of the UAV: the vehicle's tracking bound (`Envelope`, where finite) plus
    the estimation allowance, and the reference's pass speed. The UAV's facts read neither obstacle parameter; a
    still obstacle of a quarter cell keeps `prove_refinement`'s (first) counterexample one of them (`preflight`
    adds the obstacle facts of the world)."""
    rp = RefinementParams.from_vehicle(vp, cell_size=cell, obstacle_speed=0.0, obstacle_radius=cell / 4, dims=dims)
    if math.isfinite(env.tracking_error):
        allowance = estimation_allowance(config.position_noise, dims)
        rp = replace(rp, tracking_error=env.tracking_error + env.estimate_gain * allowance)
    return replace(rp, pass_speed=_pass_speed(config, rp, env))


def _pass_speed(config: MissionConfig, rp: RefinementParams, env: Envelope) -> float | None:
    """The continuous reference's pass speed (m/s, per axis) for `config` with the proof's parameters `rp`, or
    None when the UAV flies rest to rest: asked to, or a vehicle whose bound holds only for those moves."""
    if config.reference != "continuous" or not env.continuous:
        return None
    return default_pass_speed(rp) if config.pass_speed is None else config.pass_speed


def _reference_note(config: MissionConfig, rp: RefinementParams, env: Envelope) -> str:
    if rp.pass_speed is not None:
        accel, _ = flow_axis_limits(rp)
        return (f"continuous reference: each move passes the next cell centre at {rp.pass_speed:.4g} m/s per axis "
                f"(cruise {rp.cell_size / rp.control_period:.4g} m/s, braking at {accel:.4g} m/s² per axis), or ends "
                f"at rest when it reverses no axis into the mission's target")
    if config.reference == "continuous":
        return (f"rest-to-rest reference: the {env.model} vehicle's tracking bound holds for rest-to-rest moves only "
                f"({env.source}), so it does not fly the continuous one")
    return "rest-to-rest reference (asked for)"


def _schedule_fact(plan, k: int, route, speed: float, radius: float, period: float
                   ) -> tuple[str, bool, str, dict | None]:
    """``obstacle-schedule(k)``: patrol k, flying at `speed` with `radius` in rounds of `period`, is reported
    in exactly the cells of the schedule the model was compiled with (`NavPlan.schedule`)."""
    model = plan.obstacle_routes()[k][1]
    opts = plan.options
    name = f"obstacle-schedule({k})"
    if (period, radius, speed) == (opts.period, opts.body_radius, plan.world.speeds[k]):
        return name, True, (f"proved: the model's schedule of patrol {k} ({len(model)} rounds) is the one of its "
                            f"world's {speed:g} m/s, radius {radius:g} m and period {period:g} s"), None
    try:
        flown = replace(plan, options=replace(opts, period=period, body_radius=radius)).schedule(route, speed)
    except ValueError as exc:
        flown, why = (), str(exc)
    else:
        why = ""
    n = next((i for i in range(min(len(flown), len(model)) or 1) if not flown or flown[i] != model[i]),
             min(len(flown), len(model)))
    detail = (f"patrol {k} at {speed:g} m/s, radius {radius:g} m, period {period:g} s is not the model's "
              f"({plan.world.speeds[k]:g} m/s, {opts.body_radius:g} m, {opts.period:g} s)" +
              (f": at round {n} it is in {flown[n] if n < len(flown) else 'a later cycle'}, the model says "
               f"{model[n] if n < len(model) else 'a new cycle'}" if flown else f": {why}") +
              "; check the model for this period and radius (NavOptions.period, body_radius)")
    return name, False, detail, {"fact": name, "round": n, "period": period, "model_period": opts.period,
                                 "radius": radius, "model_radius": opts.body_radius, "speed": speed}


def perception_margin(config: MissionConfig, dims: int) -> float:
    """The bound (m) on how far a lidar track's centre may be from the body's, seen within the last scan
    interval: the estimate's allowance (the points are read from the estimate), four standard errors of a
    fit of the range noise (plus 2 mm of rounding) over a short arc — in 3D at least the bound of a body
    crossed by one scan line (`line_fit_error`) — and a scan interval's flight at the world's speed is
    added by `preflight`."""
    if config.perception == "truth":
        return 0.0
    fit = 4 * 2 * (config.lidar_noise + 0.002)
    if dims == 3:  # a body crossed by one scan line (`line_fit_error`)
        fit = max(fit, line_fit_error(config.obstacle_radius, config.lidar_noise))
    return estimation_allowance(config.position_noise, dims) + fit


def _descent_time(vp: VehicleParams, drop: float) -> float:
    """Time (s) the landing reference needs to descend `drop` metres from rest (land_rate, plan_accel)."""
    v, a = min(vp.land_rate, vp.plan_speed), vp.plan_accel
    if drop <= v * v / (2 * a):
        return math.sqrt(2 * drop / a)
    return v / a + (drop - v * v / (2 * a)) / v


@functools.lru_cache(maxsize=64)
def _prove(params: RefinementParams):
    """`prove_refinement`, once per parameters (missions of one world and vehicle share the proof)."""
    return prove_refinement(params)


def format_preflight(p: Preflight) -> str:
    """A readable report of `preflight`: the verdict, one line per fact, notes, the counterexample."""
    return format_refinement(RefinementResult(p.ok, p.facts, p.counterexample), p.notes)


# -- the flight log ------------------------------------------------------------------------------------------
class RowSink(Protocol):
    """Where a flight's rows go as they are made: the JSON Lines `FlightLog`, the ROS bridge
    (`bpverify.runtime.rosbridge.RosBridge`). A sink must not change the rows it is given."""

    def write(self, obj: dict) -> None: ...

    def close(self) -> None: ...


class _Rows:
    """Every row to each sink, in order."""

    def __init__(self, sinks: Sequence[RowSink]):
        self.sinks = list(sinks)

    def write(self, obj: dict) -> None:
        for sink in self.sinks:
            sink.write(obj)

    def close(self) -> None:
        with contextlib.ExitStack() as stack:  # every sink closed, whichever fails
            for sink in self.sinks:
                stack.callback(sink.close)


class FlightLog:
    """A JSON Lines flight log, one object a line, each flushed as it is written (crash-safe)."""

    def __init__(self, path: str | os.PathLike):
        try:
            self._file = open(path, "w", encoding="utf-8", buffering=1)
        except OSError as exc:
            raise InvalidArgument(f"cannot write the flight log {path}: {exc.strerror}") from None
        self.path = Path(path)

    def write(self, obj: dict) -> None:
        self._file.write(json.dumps(obj, separators=(",", ":")) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _xyz(p: np.ndarray | None) -> list[float] | None:
    return None if p is None else [round(float(x), 4) for x in p]


# -- the result ------------------------------------------------------------------------------------------------
@dataclass
class MissionResult:
    """What a flight did: the outcome and metrics of ``bpverify run``, and the trace for plots.

    ``navigation_time`` runs from take-off to the touchdown of a landed mission (None otherwise);
    ``sim_time`` is all simulated time; ``min_clearance`` the least distance (m) between the UAV's body and
    any obstacle's (static cells included) while airborne; ``replans`` counts the events after which the
    planner's costs change (``replan``, ``seen``, ``battery_low``, operator ``home`` and ``land``);
    ``landing_site`` is ``goal``, ``home`` or ``elsewhere`` and ``sent_to`` where the mission logic wanted
    it (``goal``, ``home``, or ``anywhere`` after "land now"). ``outcome`` is ``reached_goal`` for a landing at
    the goal and ``landed`` for one elsewhere, ``accepted`` when the model declares that ending acceptable
    (`nav_bthreads.plan.NavOptions.accept`). ``perception`` (with lidar tracking): scans, the largest distance
    of a fresh track from its body, the longest an obstacle went unseen at a round's end, and how many
    reports came a period or more after the last sighting. ``top_speed`` and ``top_accel`` are the true
    vehicle's largest, over every integration step. ``notices`` are the faults handled without
    failing safe (time, kind, message): a GPS jump the lidar stands in for. The trace: ``times`` (N,),
    ``trajectory`` (N, 3) true positions, ``obstacle_tracks`` (K, N, 3), one sample per check interval, and
    ``references`` (time, event, reference point) per UAV action. ``logic_seconds`` is the CPU time the
    navigation logic took: choosing and taking events (the compiled program's engine, or the conventional
    navigator).
    """

    outcome: str
    reason: str
    navigation_time: float | None
    sim_time: float
    wall_time: float
    odometry: float
    min_clearance: float | None
    replans: int
    bp_steps: int
    alarms: list[Alarm]
    landed_at: tuple[int, ...] | None = None
    landing_site: str | None = None
    sent_to: str = "goal"
    accepted: bool = False
    collision: dict | None = None
    top_speed: float = 0.0
    top_accel: float = 0.0
    perception: dict | None = None
    seed: int = 0
    model: str = ""
    notices: list[tuple[float, str, str]] = field(default_factory=list)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    trajectory: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)), repr=False)
    obstacle_tracks: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)), repr=False)
    references: list[tuple[float, str, list[float]]] = field(default_factory=list, repr=False)
    world: NavWorld | None = field(default=None, repr=False)
    logic_seconds: float = 0.0

    @property
    def monitor_alarms(self) -> int:
        return len(self.alarms)

    def to_json(self) -> dict:
        """The object ``bpverify run --format json`` prints."""
        def r(x):
            return None if x is None else round(float(x), 6)
        return {"outcome": self.outcome, "navigation_time": r(self.navigation_time), "sim_time": r(self.sim_time),
                "wall_time": r(self.wall_time), "odometry": r(self.odometry), "min_clearance": r(self.min_clearance),
                "replans": self.replans, "bp_steps": self.bp_steps, "monitor_alarms": self.monitor_alarms,
                "reason": self.reason, "landed_at": None if self.landed_at is None else list(self.landed_at),
                "landing_site": self.landing_site, "sent_to": self.sent_to,
                "accepted": self.accepted, "collision": self.collision,
                "top_speed": r(self.top_speed), "top_accel": r(self.top_accel), "perception": self.perception,
                "logic_seconds": r(self.logic_seconds),
                "alarms": [a.to_json() for a in self.alarms],
                "notices": [{"time": round(t, 6), "kind": k, "message": m} for t, k, m in self.notices],
                "seed": self.seed, "model": self.model}


# -- the flight ------------------------------------------------------------------------------------------------
def fly(mission: Mission, config: MissionConfig | None = None, record: str | os.PathLike | None = None,
        vehicle: VehiclePort | None = None, sinks: Sequence[RowSink] = ()) -> MissionResult:
    """Fly `mission` and return what happened.

    `vehicle` is the vehicle to command (default: the simulated one `config.vehicle_model` names, the point
    mass's `SimVehicle` or RotorPy's `RotorPyVehicle`, with `config`'s wind and GPS faults;
    `bpverify.vehicles.mavlink.MavlinkVehicle` flies one over MAVLink). Raises `UnsafeParameters`
    (with `format_preflight`'s report) when the refinement is not proved, and `InvalidArgument` for faults
    that do not fit the world. `record` names a JSON Lines flight log; `sinks` get the same rows as they are
    made (after the log), and are closed when the flight ends. A mission without a compiled program
    (`load_plan`) is flown by the conventional navigator, with no preflight and no model to monitor.
    """
    config = config or MissionConfig()
    check = preflight(mission.plan, config) if mission.program is not None else None
    if check is not None and not check.ok:
        raise UnsafeParameters(f"{mission.path}: refusing to fly, the model is not proved to refine the flight "
                               f"for these parameters\n{format_preflight(check)}")
    flight = _Flight(mission, config, vehicle)
    rows = _Rows(sinks)
    try:
        if record is not None:
            rows.sinks.insert(0, FlightLog(record))
        flight.log = rows if rows.sinks else None
        return flight.run()
    finally:
        rows.close()


class _Flight:
    """The state of one flight; `run` is the loop of rounds."""

    def __init__(self, mission: Mission, config: MissionConfig, vehicle: VehiclePort | None):
        self.mission, self.config = mission, config
        plan = self.plan = mission.plan
        self.vp = vp = vehicle_for(plan, config.vehicle)
        self.world = NavWorld(plan, vp.takeoff_height)
        self.period = vp.control_period
        self.steps_per_period = round(self.period / vp.sim_dt)
        self.tick_steps = max(1, round(_TICK / vp.sim_dt))
        seeds = np.random.SeedSequence(config.seed).spawn(6)
        rng_obs, rng_wind, rng_gps, self.rng_lidar, rng_fix, self.rng_track = (np.random.default_rng(s)
                                                                              for s in seeds)
        self.max_time = config.max_time if config.max_time is not None else (plan.battery + 10) * self.period
        self.tracks = [ObstacleTrack(k, kind, cells, self.world, config.obstacle_radius,
                                     speed if config.obstacle_speed is None else config.obstacle_speed,
                                     self.max_time + 2 * self.period, rng_obs)
                       for k, (kind, cells, speed) in enumerate(plan.obstacle_motion())]
        for k, _, _ in config.deviations:
            if k >= len(self.tracks):
                raise InvalidArgument(f"deviation of obstacle {k}: the world has {len(self.tracks)} dynamic "
                                      f"obstacles (0..{len(self.tracks) - 1})" if self.tracks else
                                      f"deviation of obstacle {k}: the world has no dynamic obstacles")
        self.pending_deviations = sorted(config.deviations, key=lambda d: d[1])
        self.pending_operator = sorted(config.operator, key=lambda o: o[1])
        self.lidar = Lidar(config.lidar_rays, config.lidar_range, config.lidar_noise, config.lidar_dropout)
        # 3D: scan lines up and down too, for bodies and hidden obstacles (to 80 degrees: the cells right above and
        # below) on the levels around the UAV
        beams = (0.0,) if self.world.dims == 2 else tuple(np.radians(_TRACKING_LINES))
        self.searcher = self.lidar if self.world.dims == 2 else Lidar(
            config.lidar_rays, config.lidar_range, config.lidar_noise, config.lidar_dropout,
            elevations=tuple(np.radians(np.arange(-80, 81, 20))))
        self.tracker: ObstacleTracker | None = None
        if config.perception == "lidar" and self.tracks:
            self.scanner = Lidar(_TRACKING_RAYS if self.world.dims == 2 else _TRACKING_RAYS_3D, config.lidar_range,
                                 config.lidar_noise, config.lidar_dropout, elevations=beams)
            known = self.world.occupied.copy()
            for cell in self.world.hidden:
                known[cell] = False
            self.tracker = ObstacleTracker(self.scanner, known, self.world.cell_size,
                                           config.obstacle_radius, [tr.speed for tr in self.tracks],
                                           [tr.position(0.0) for tr in self.tracks], config.lidar_noise,
                                           perception_margin(config, self.world.dims))
        self.perceived = {"scans": 0, "max_error": 0.0, "max_age": 0.0, "unseen_rounds": 0, "unsound": 0}
        self.matcher = ScanMatcher(self.world, self.lidar,
                                   height_error=estimation_allowance(config.position_noise, self.world.dims))

        def locate(t: float, truth: np.ndarray, estimate: np.ndarray) -> MapFix:
            ranges = self.lidar.scan(truth, self.world.occupied, self.world.cell_size, *self._bodies(t), rng_fix)
            self._log_scan(t, truth, self.lidar, ranges, "map")
            return self.matcher.match(estimate, ranges)

        estimator = PoseEstimator(config.position_noise, rng_gps, config.gps_jump, dims=self.world.dims,
                                  locate=locate)
        self.allowance = estimator.allowance  # how far the estimate may err: how deep a return is read
        wind = WindGusts(config.gust, rng_wind) if config.gust > 0 else None
        self.envelope: Envelope = envelope(config.vehicle_model, vp, config.airframe, self.world.cell_size,
                                           self.world.dims)
        rp = _uav_params(config, vp, self.envelope, self.world.cell_size, self.world.dims)
        self.pass_speed = rp.pass_speed
        self.brake = 0.0 if rp.pass_speed is None else rp.pass_speed / flow_axis_limits(rp)[0]
        self.descent = _descent_time(vp, vp.radius + config.obstacle_radius + rp.tracking_error)
        self.exit = np.zeros(3)  # the velocity the last move ends with (continuous reference)
        self.port: VehiclePort = vehicle or make_vehicle(config.vehicle_model, vp, self.world.ground(plan.flight_start),
                                                         estimator, wind, config.airframe, self.world.cell_size,
                                                         self.world.dims)
        self.modelled = mission.program is not None
        if self.modelled:
            self.engine = Engine(mission.program, config.strategy, config.seed)
            self.monitor = Monitor(self.engine, describe_event)
            objects = mission.program.event_objects
            if objects is None:
                raise ModelError(f"{mission.path}: the compiled program has no event objects to fly")
        else:
            self.engine = ConventionalEngine(plan)
            self.monitor = ConventionalMonitor()
            objects = self.engine.objects  # grows as the navigator names events
        self.objects: Sequence[Event] = objects
        self.state = self.engine.initial
        self.cell = plan.flight_start  # the UAV's cell as the model knows it
        self.came_from = plan.flight_start  # the cell the current move started from
        self.reference: np.ndarray | None = None
        self.detected: set = set()
        self.reported: frozenset = frozenset()
        self.sent_to = "goal"
        self.ending: str | None = None  # the NavOptions.accept ending the mission logic was sent to
        self.bp_steps = self.replans = 0
        self.logic = 0.0  # CPU seconds in the navigation logic
        self.alarm: Alarm | None = None
        self.notices: list[tuple[float, str, str]] = []
        self.collision: dict | None = None
        self.min_clearance = math.inf
        self.top_speed = self.top_accel = 0.0  # the true vehicle's, over every sample
        self.velocity = np.zeros(3)
        self.log: RowSink | None = None
        self.times: list[float] = []
        self.trajectory: list[np.ndarray] = []
        self.obstacle_tracks: list[np.ndarray] = []
        self.references: list[tuple[float, str, list[float]]] = []
        self.takeoff_time: float | None = None
        self.touchdown: float | None = None
        self.landed: tuple[tuple[int, ...], str] | None = None
        self.accepted = False  # landed elsewhere than the goal, at an ending the model accepts
        self.idle = 0  # system events since the last UAV action

    # -- the loop -------------------------------------------------------------------------------------------
    def run(self) -> MissionResult:
        wall = time.perf_counter()
        if self.log:
            program = self.mission.program
            self.log.write({"type": "start", "model": self.mission.path,
                            "name": program.name if program else "conventional",
                            "fingerprint": program.fingerprint() if program else None, "params": self.mission.params,
                            "seed": self.config.seed, "strategy": self.config.strategy if program else "conventional",
                            "bthreads": [b.name for b in program.bthreads] if program else [],
                            "cell_size": self.world.cell_size, "period": self.period,
                            "max_speed": self.envelope.max_speed, "max_accel": self.envelope.max_accel,
                            "radius": self.vp.radius, "sim_dt": self.vp.sim_dt, "vehicle": self.config.vehicle_model,
                            "reference": "rest-to-rest" if self.pass_speed is None else "continuous",
                            "pass_speed": self.pass_speed,
                            **({"airframe": self.config.airframe, "sample_dt": self.envelope.sample_dt}
                               if self.config.vehicle_model != "point" else {}), "world": self._world_json()})
        outcome, reason = self._fly()
        result = self._result(outcome, reason, time.perf_counter() - wall)
        if self.log:
            self.log.write({"type": "end", **result.to_json()})
        return result

    def _world_json(self) -> dict:
        """The start row's map: grid, static obstacles (hidden ones included and listed), the flight's cells."""
        w, plan = self.world, self.plan
        return {"dims": w.dims, "shape": list(w.shape), "cell_size": w.cell_size, "altitude": w.altitude,
                "occupied": np.argwhere(w.occupied).tolist(), "hidden": sorted(list(c) for c in w.hidden),
                "start": list(plan.flight_start), "goal": list(plan.flight_goal), "home": list(plan.flight_home),
                "obstacle_radius": self.config.obstacle_radius}

    def _log_scan(self, t: float, origin: np.ndarray, lidar: Lidar, ranges: np.ndarray, sensor: str) -> None:
        """A ``scan`` row: the horizontal line of a lidar scan taken at `origin` (null: no return)."""
        if self.log:
            n = lidar.n_rays
            line = int(np.argmin(np.abs(lidar.directions[::n, 2])))  # the scan line nearest elevation 0
            ring = ranges[line * n:(line + 1) * n]
            self.log.write({"type": "scan", "t": round(t, 6), "sensor": sensor, "origin": _xyz(origin),
                            "angle_min": 0.0, "angle_increment": 2 * math.pi / n, "range_max": lidar.max_range,
                            "ranges": [None if not math.isfinite(r) else round(float(r), 3) for r in ring]})

    def _fly(self) -> tuple[str, str]:
        while self.alarm is None:
            if self.port.time >= self.max_time:
                return "timeout", f"no landing within {self.max_time:g} s"
            e = self._choose()
            if e is None:
                self._stuck()
                break
            ev = self.objects[e]
            if self.tracker is not None and ev.name in ("move", "hover"):
                e = self._shield(e)
                if e is None:
                    break
                ev = self.objects[e]
            self._step(e, ev, "system")
            if self.alarm is not None:
                break
            if ev.name not in UAV_ACTIONS:
                self._other_system_event(ev)
                continue
            self.idle = 0
            self._command(ev)
            if ev.name == "land":
                return self._land(ev)
            if self._run(self.steps_per_period, watch=True):
                return "collision", self._collision_reason()
            if self.alarm is None:
                self._end_of_round()
        return self._failsafe()

    def _choose(self) -> int | None:
        cpu = time.process_time()
        e = self.engine.choose(self.state)
        self.logic += time.process_time() - cpu
        return e

    def _stuck(self) -> None:
        """No system event is enabled: the model waits for the world, or is deadlocked (unverified)."""
        waiting = self.engine.allowed_env(self.state)
        if waiting:
            events = ", ".join(str(self.objects[e]) for e in bits(waiting))
            self._raise("waiting", f"no system event is enabled and the world did not report what the model waits "
                                   f"for: {events}",
                        "; ".join(f"{n} [{lab}]" for n, lab in
                                  self.engine.labels(self.state, self.engine.env_ids).items()))
        elif not self.engine.requested(self.state):
            self._raise("deadlock", "the program ended before the UAV landed", "")
        else:
            self._raise("deadlock", f"no system event is enabled: {self.engine.describe(self.state)}", "")

    def _other_system_event(self, ev: Event) -> None:
        """Book a stepped system event that is not a UAV action; too many in a row are a livelock."""
        self._count(ev)
        self.idle += 1
        if self.idle > _LIVELOCK:
            self._raise("livelock", f"{_LIVELOCK} system events without a UAV action (the last: {ev})", "")

    def _count(self, ev: Event) -> None:
        text = str(ev)
        if ev.name in _REPLANS or text in _REPLANS:
            self.replans += 1
        if self.sent_to == "anywhere":
            return
        if ev.name == "battery_low" or text == "operator('home')":
            self.sent_to = "home"
            self.ending = "home-on-battery" if ev.name == "battery_low" else "home-on-operator"
        elif text == "operator('land')":
            self.sent_to, self.ending = "anywhere", "anywhere-on-operator"

    def _step(self, e: int, ev: Event, source: str) -> None:
        """Step the engine on `ev` and log it; a failed b-thread (possible only in unverified models) is an alarm."""
        who = self.engine.attribution(self.state) if self.log else {}
        cpu = time.process_time()
        self.state = self.engine.step(self.state, e)
        self.logic += time.process_time() - cpu
        self.bp_steps += 1
        self._log_step(ev, source, who)
        failed = self.engine.failed(self.state)
        if failed is not None:
            self._raise("failure", f"b-thread {failed[0]} failed after {ev}: {failed[1]}", failed[0], str(ev))

    def _log_step(self, ev: Event, source: str, who: dict) -> None:
        """One line per BP step: time, state, event, who requested it and who blocked what was requested
        (`Engine.attribution` of the state before), pose, the reference commanded (by `ev` if it is a UAV
        action), the obstacles and the hidden obstacles reported."""
        if self.log:
            t = self.port.time
            ref = self._target(ev)
            text = str(ev)
            self.log.write({"type": "step", "n": self.bp_steps, "t": round(t, 6), "event": text, "source": source,
                            "requested_by": who.get(text, {}).get("requested_by", []),
                            "blocked": {e: w["blocked_by"] for e, w in who.items() if w["blocked_by"]},
                            "state": list(self.state), "pose": _xyz(self.port.estimate()),
                            "truth": _xyz(self.port.truth()), "reference": _xyz(self.reference if ref is None else ref),
                            "obstacles": [{"k": tr.k, "cell": list(tr.here), "position": _xyz(tr.position(t))}
                                          for tr in self.tracks],
                            "seen": [list(c) for c in sorted(self.reported)]})

    def _target(self, ev: Event) -> np.ndarray | None:
        """The reference a UAV action commands: the centre of the cell it names (the ground for a landing)."""
        if ev.name == "takeoff":
            return self.world.centre(self.plan.flight_start)
        if ev.name in ("move", "hover"):
            return self.world.centre(ev.data[-1])
        if ev.name == "land":
            return self.world.ground(ev.data[0])
        return None

    def _command(self, ev: Event) -> None:
        port = self.port
        self.reference = self._target(ev)
        if ev.name == "takeoff":
            port.takeoff()
            self.takeoff_time = port.time
        elif ev.name in ("move", "hover"):
            self.came_from = self.cell
            if self.pass_speed is None:
                port.goto(self.reference)
            else:
                self.exit = self._exit(ev)
                port.goto(self.reference, self.exit)
            self.cell = tuple(ev.data[-1])
        elif ev.name == "land":
            port.land()
        self.references.append((port.time, str(ev), _xyz(self.reference)))

    def _exit(self, ev: Event) -> np.ndarray:
        """The velocity a continuous move ends with: the pass speed along each axis it moves, so that a straight
        run cruises through the cell centres and, whatever comes next, the vehicle can still brake within the
        cell; at rest after a hover, and into the mission's target when it reverses no axis (the navigator
        lands there: no braking before the descent)."""
        step = np.zeros(3)
        if ev.name == "move":
            here, there = ev.data
            step[:len(there)] = np.sign(np.subtract(there, here))
        target = {"goal": self.plan.flight_goal, "home": self.plan.flight_home}.get(self.sent_to)
        if ev.name == "hover" or (tuple(ev.data[-1]) == target and not np.any(step * self.exit < 0)):
            return np.zeros(3)
        return self.pass_speed * step

    # -- the continuous world --------------------------------------------------------------------------
    def _run(self, steps: int, watch: bool, until=None) -> bool:
        """Fly `steps` integration steps (fewer once `until()` holds, or, with `watch`, once an alarm is
        raised); True on a collision."""
        done = 0
        while done < steps:
            if until is not None and until():
                return False
            self._deviations()
            n = min(self.tick_steps, steps - done)
            samples = self.port.advance(n)
            done += n
            self._perceive()
            if self._physics(samples, watch):
                return True
            if watch and self.alarm is not None:
                return False
        return False

    def _deviations(self) -> None:
        t = self.port.time
        while self.pending_deviations and self.pending_deviations[0][1] <= t + 1e-9:
            k, _, cell = self.pending_deviations.pop(0)
            self.tracks[k].deviate(t, cell if cell is not None else self.world.cell_of(self.port.truth()))

    def _physics(self, s: Samples, watch: bool) -> bool:
        """Record a stretch of flight, measure clearances, check the continuous assumptions; True on a collision."""
        obstacles = np.array([tr.positions(s.t) for tr in self.tracks]).reshape(len(self.tracks), len(s.t), 3)
        self.velocity = s.velocity[-1]  # what the inertial sensors read last (the fail-safe's braking)
        self.top_speed = max(self.top_speed, float(np.sqrt((s.velocity ** 2).sum(axis=1)).max()))
        self.top_accel = max(self.top_accel, float(np.sqrt((s.acceleration ** 2).sum(axis=1)).max()))
        if self.log:
            for j in range(len(s.t)):
                self.log.write({"type": "sample", "t": round(float(s.t[j]), 6), "truth": _xyz(s.truth[j]),
                                "velocity": _xyz(s.velocity[j]), "estimate": _xyz(s.estimate[j])})
            if self.tracks:  # the bodies once per check interval (10 Hz), for viewers
                self.log.write({"type": "obstacles", "t": round(float(s.t[-1]), 6),
                                "positions": [_xyz(p) for p in obstacles[:, -1]]})
        self.times.append(float(s.t[-1]))
        self.trajectory.append(s.truth[-1])
        self.obstacle_tracks.append(obstacles[:, -1] if len(self.tracks) else np.zeros((0, 3)))
        air = s.airborne
        if air.any():
            pts = s.truth[air]
            gaps = np.empty((1 + len(self.tracks), len(pts)))
            gaps[0] = self.world.static_clearance(pts) - self.vp.radius
            for j, (tr, ob) in enumerate(zip(self.tracks, obstacles, strict=True)):
                gaps[1 + j] = np.linalg.norm(pts - ob[air], axis=1) - self.vp.radius - tr.radius
            who, i = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            self.min_clearance = min(self.min_clearance, float(gaps[who, i]))
            if gaps[who, i] < 0:
                self.collision = {"time": round(float(s.t[air][i]), 6),
                                  "with": f"obstacle {who - 1}" if who else "a static obstacle",
                                  "position": _xyz(pts[i]), "depth": round(-float(gaps[who, i]), 6)}
                if self.log:
                    self.log.write({"type": "collision", **self.collision})
                return True
        for t, kind, message in s.notices:
            self.notices.append((t, kind, message))
            if self.log:
                self.log.write({"type": "notice", "t": round(t, 6), "kind": kind, "message": message})
        for t, kind, message in s.alarms:
            if self.alarm is None:
                self._raise(kind, message, _ASSUMPTIONS[kind], time_=t)
        if watch and self.alarm is None and self.modelled:  # the model's assumptions about the obstacles
            t = float(s.t[-1])
            for tr, ob in zip(self.tracks, obstacles, strict=True):
                if self.tracker is None:  # the ground truth
                    (excess, i), seen, u = tr.corridor_excess(ob), ob, 0.0
                else:  # where the lidar leaves it possible, where that can reach the UAV's move in time
                    excess, seen, u = self._threat(tr, t)
                    i = len(s.t) - 1
                    seen = seen[[0] * len(s.t)]
                if excess > 0:
                    p = seen[i]
                    at = f"({', '.join(f'{x:.2f}' for x in p[:self.world.dims])})"
                    sweep = f"from {fmt_cell(tr.here)} to {' or '.join(fmt_cell(c) for c in tr.options())}"
                    message = (f"obstacle {tr.k} at {at} reaches {excess:.2f} m beyond the cells the model lets it "
                               f"sweep this round, {sweep}") if self.tracker is None else (
                        f"obstacle {tr.k} may be at {at} (the lidar leaves it possible there), outside the cells "
                        f"the model lets it sweep this round ({sweep}) and {u:.2f} m from the UAV's move: within "
                        f"the fail-safe's {self._horizon():.1f} s it could reach {excess:.2f} m into it")
                    self._raise("obstacle-track", message,
                                f"obstacle {tr.k} follows its modelled route at its world's speed",
                                time_=float(s.t[i]))
                    break
        return False

    def _shield(self, e: int) -> int | None:
        """The UAV action to take instead of the strategy's choice `e` (a move or a hover) when the lidar leaves
        an obstacle possible, outside its modelled cells, where it could meet that action (`_move_threat`):
        the strategy's next choice among the moves and hovers the model enables, skipping each such one (and
        every other event: a landing there is the fail-safe's to choose, clear of such an obstacle's reach) —
        every one of them is an action the model's safety proof covers, for every strategy. When none is left
        (or the conventional navigator flies), the alarm for `e` (None), while the fail-safe that finishes
        the last move is still clear."""
        skipped, first = 0, None
        while e is not None:
            ev = self.objects[e]
            movement = ev.name in ("move", "hover")
            threat = self._move_threat(ev) if movement else None
            if movement and threat is None:
                if first is not None:
                    self.notices.append((self.port.time, "shield", f"{ev} instead of {first[0]}: {first[2]}"))
                return e
            if first is None:
                first = (ev, *threat)
            if not self.modelled:  # the conventional navigator's choice is its own: no other is proved safe
                break
            skipped |= 1 << e
            e = self.engine.choose(self.state, skipped)
        ev, k, why = first
        self._raise("obstacle-track", why, f"obstacle {k} follows its modelled route at its world's speed", str(ev))
        return None

    def _move_threat(self, ev: Event) -> tuple[int, str] | None:
        """Which obstacle, and why, a centre the lidar leaves possible outside its modelled cells could meet
        the move (or hover) `ev` if it started now (within the move, its braking and the descent after it);
        None if none could."""
        move = (self.cell, tuple(ev.data[-1]))
        t = self.port.time
        for tr in self.tracks:
            excess, seen, gap = self._threat(tr, t, move, self.period + self.brake)
            if excess > 0:
                at = f"({', '.join(f'{x:.2f}' for x in seen[0][:self.world.dims])})"
                return tr.k, (f"obstacle {tr.k} may be at {at} (the lidar leaves it possible there), outside the "
                              f"cells the model lets it sweep, {gap:.2f} m from the move {ev} about to start: "
                              f"within the fail-safe's {self._horizon(self.period + self.brake):.1f} s it could "
                              f"reach {excess:.2f} m into it")
        return None

    def _horizon(self, ahead: float | None = None) -> float:
        """How long (s) the fail-safe that finishes the current move may take from an alarm raised a check
        interval late: until the reference rests (`ahead` s, or the vehicle's ``rest_time``; a period and
        the braking from the pass speed when it has none), then the descent below the obstacles."""
        if ahead is None:
            rest = getattr(self.port, "rest_time", None)
            ahead = self.period + self.brake if rest is None else max(0.0, rest - self.port.time)
        return ahead + self.descent + _TICK

    def _threat(self, tr: ObstacleTrack, t: float, move: tuple | None = None, ahead: float | None = None
                ) -> tuple[float, np.ndarray, float]:
        """The lidar's monitor of obstacle `tr` at `t` (runtime assurance): of the centres its region leaves
        possible, those whose body is beyond the cells the model lets it sweep are outside the proof; the
        excess (m) is how far the nearest of them could reach into the box of the UAV's current move (the
        cells it came from and flies to, where every fail-safe finishing or halting that move stays) within
        the fail-safe's horizon at the obstacle's speed (> 0: alarm). Also that centre and its gap (m).
        `move` (from, to) and `ahead` (s until it rests) name a move about to be sent instead."""
        lo, hi = move or (self.came_from, self.cell)
        c = self.world.cell_size
        reach = self.tracker.slack(tr.k, t) + tr.radius + tr.speed * self._horizon(ahead)
        # only the centres within `reach` of the move's box can reach into it (the others' excess is < 0)
        a, b = np.minimum(lo, hi) * c - reach, (np.maximum(lo, hi) + 1) * c + reach
        points, slack = self.tracker.possible_within(tr.k, t, a, b)
        out = tr.excesses(points, slack) > 0 if len(points) else np.zeros(0, dtype=bool)
        if not out.any():
            return -math.inf, self.tracker.tracks[tr.k].centre[None].copy(), math.inf
        gaps = boxes_gap(lo, hi, points[out], c)
        i = int(np.argmin(gaps))
        centre = self.tracker.tracks[tr.k].centre.copy()
        centre[: self.world.dims] = points[out][i]
        return reach - float(gaps[i]), centre[None], float(gaps[i])

    def _perceive(self) -> None:
        """A tracking scan (at the true position, of the true bodies, read from the estimate), and how far
        the tracks it updated are from the truth."""
        if self.tracker is None:
            return
        t = self.port.time
        centres, radii = self._bodies(t)
        ranges = self.scanner.scan(self.port.truth(), self.world.occupied, self.world.cell_size, centres, radii,
                                   self.rng_track)
        self._log_scan(t, self.port.truth(), self.scanner, ranges, "tracking")
        self.tracker.update(t, self.port.estimate(), ranges)
        self.perceived["scans"] += 1
        for k, track in enumerate(self.tracker.tracks):
            if track.seen == t:
                err = float(np.linalg.norm((track.centre - centres[k])[: self.world.dims]))
                self.perceived["max_error"] = max(self.perceived["max_error"], err)
            # the region's promise, against the ground truth (a statistic: nothing the runtime decides)
            self.perceived["unsound"] += not self.tracker.regions[k].contains(centres[k])

    def _collision_reason(self) -> str:
        c = self.collision or {}
        return f"the UAV hit {c.get('with')} at t={c.get('time', 0):.2f} s"

    # -- the discrete world ---------------------------------------------------------------------------
    def _end_of_round(self) -> None:
        t = self.port.time
        if self.port.busy or self.port.phase == Phase.TAKING_OFF:
            self._raise("timing", f"the vehicle had not reached {fmt_cell(self.cell)} when the control period ended",
                        "every UAV action ends within its control period")
            return
        e = self._choose()
        while e is not None and self.objects[e] != TICK and self.objects[e].name not in UAV_ACTIONS:
            self._step(e, self.objects[e], "system")  # a system event the strategy takes first (a replan)
            if self.alarm is None:
                self._other_system_event(self.objects[e])
            if self.alarm is not None:
                return
            e = self._choose()
        if e is not None and self.objects[e] == TICK:  # the round's clock, before the world's steps
            self._step(e, TICK, "system")
        for tr in self.tracks:
            cell = self._observed_cell(tr, t)
            if not self.modelled:  # the conventional navigator reads the position itself
                self.engine.observe(tr.k, *self._observed_body(tr, t))
            if not self._world_event(Event("obstacle", (tr.k, cell)), t):
                return
            tr.report(cell)
        if self.world.hidden and not self._sense(t):
            return
        while self.pending_operator and self.pending_operator[0][1] <= t + 1e-9:
            cmd, _ = self.pending_operator.pop(0)
            if not self._world_event(Event("operator", (cmd,)), t):
                return

    def _observed_cell(self, tr: ObstacleTrack, t: float) -> tuple[int, ...]:
        """What the world reports of obstacle `tr` at the end of a round: from the ground truth, or from its
        lidar track — the cell the model expects when the track, within its uncertainty, is consistent with
        it, else the track's own (which the monitor then refuses)."""
        if self.tracker is None:  # a body touching a cell's edge is either side of it: the model's side
            pos = tr.position(t)
            return next((c for c in tr.options() if tr.could_be(pos, _TOUCH, c)), tr.settled(pos))
        track = self.tracker.tracks[tr.k]
        points, slack = self.tracker.possible(tr.k, t)
        age = t - track.seen
        self.perceived["max_age"] = max(self.perceived["max_age"], age)
        self.perceived["unseen_rounds"] += age >= self.period
        expected = tr.options()
        return next((c for c in expected if tr.could_be_any(points, slack, c)),
                    tr.settled(self.tracker.bound(tr.k, t)[0]))

    def _observed_body(self, tr: ObstacleTrack, t: float) -> tuple[np.ndarray, float]:
        """Where obstacle `tr` is seen at `t` (ground truth, or its lidar track) and how far from there its body
        can reach within a period: its speed, its radius, the track's uncertainty and a 0.05 m margin."""
        if self.tracker is None:
            return tr.position(t), tr.speed * self.period + tr.radius + 0.05
        centre, u = self.tracker.bound(tr.k, t)
        return centre, tr.speed * self.period + tr.radius + u + 0.05

    def _sense(self, t: float) -> bool:
        """Scan; report hidden obstacles found within the model's lidar range (rescanning while one in range
        is missing). False on an alarm."""
        due: list = []
        for _ in range(1 + self.config.rescans):
            self._scan(t)
            due = self.plan.due_sightings(self.cell, self.reported)
            if all(c in self.detected for c in due):
                break
        for c in due:
            if c in self.detected:
                if not self._world_event(Event("seen", (c,)), t):
                    return False
                self.reported = self.reported | {c}
        return True

    def _bodies(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The dynamic obstacles' centres (K, 3) and radii (K,) at time `t`."""
        centres = np.array([tr.position(t) for tr in self.tracks]).reshape(len(self.tracks), 3)
        return centres, np.array([tr.radius for tr in self.tracks])

    def _scan(self, t: float) -> None:
        truth = self.port.truth()
        ranges = self.searcher.scan(truth, self.world.occupied, self.world.cell_size, *self._bodies(t),
                                    self.rng_lidar)
        self._log_scan(t, truth, self.searcher, ranges, "hidden")
        cells = self.searcher.detections(self.port.estimate(), ranges, self.world.cell_size, self.world.shape,
                                         self.allowance)
        found = (cells & self.world.hidden) - self.detected
        self.matcher.chart(found)  # the map fixes match against what the lidar has found
        if self.tracker is not None:
            self.tracker.chart(found)
        self.detected |= found

    def _world_event(self, ev: Event, t: float) -> bool:
        """Check `ev` with the monitor and step it; False (and the alarm raised) if the model does not allow it."""
        alarm = self.monitor.check(self.state, ev, t)
        if alarm is not None:
            self._alarm(alarm)
            return False
        self._step(self.engine.index(ev), ev, "world")
        self._count(ev)
        return self.alarm is None

    # -- alarms and the fail-safe --------------------------------------------------------------------------
    def _raise(self, kind: str, message: str, assumption: str, event: str | None = None,
               time_: float | None = None) -> None:
        t = self.port.time if time_ is None else time_
        alarm = Alarm(t, kind, message, assumption, event, self.state)
        self.monitor.alarms.append(alarm)
        self._alarm(alarm)

    def _alarm(self, alarm: Alarm) -> None:
        if self.alarm is None:
            self.alarm = alarm
        if self.log:
            self.log.write({"type": "alarm", **alarm.to_json()})

    def _failsafe(self) -> tuple[str, str]:
        """Fly the manoeuvre `plan_failsafe` chooses (halt or finish the current move or climb, perhaps move
        clear of the intruders), then land."""
        alarm = self.alarm
        reason = f"{alarm.kind} alarm at t={alarm.time:.2f} s: {alarm.message}"
        port = self.port
        if port.phase == Phase.GROUNDED:
            return "failsafe", reason + " (still on the ground)"
        choice, considered = plan_failsafe(self._situation(), self.plan, self.vp, self.world.centre,
                                           self.world.altitude)
        if self.log:
            self.log.write({"type": "failsafe", "t": round(port.time, 6), "reason": reason,
                            "position": _xyz(port.truth()), "failsafe": {**choice.to_json(),
                                                                          "considered": len(considered)}})
        cap = self.steps_per_period * 3
        if choice.halt:
            self.references.append((port.time, "failsafe halt", _xyz(port.halt())))
        if self._run(cap, watch=False, until=lambda: not port.busy and port.phase == Phase.FLYING):
            return "collision", self._collision_reason()
        if port.phase == Phase.FLYING:
            for cell in choice.legs:
                port.goto(self.world.centre(cell))
                self.references.append((port.time, "failsafe move", _xyz(self.world.centre(cell))))
                # one step for the vehicle to take the reference, then until the move has ended
                if self._run(1, watch=False) or self._run(cap, watch=False, until=lambda: not port.busy):
                    return "collision", self._collision_reason()
                self.cell = cell
            self.cell = choice.land_cell
            port.land()
            self.references.append((port.time, "failsafe land", _xyz(np.append(choice.points[-1][:2], 0.0))))
        if self._run(self._landing_steps(), watch=False, until=lambda: port.phase == Phase.LANDED):
            return "collision", self._collision_reason()
        self.touchdown = port.time if port.phase == Phase.LANDED else None
        return "failsafe", reason

    def _situation(self) -> Situation:
        """What the fail-safe knows at the alarm: the vehicle's estimate and velocity, its move, the model's
        cells, and each obstacle as the monitor sees it (the ground truth, or its lidar track); with a vehicle
        that exposes its reference (``reference_state``), that reference now and ahead to where it rests."""
        port, t, vp = self.port, self.port.time, self.vp
        start = [p for _, _, p in self.references[-2:-1]]
        if port.phase == Phase.TAKING_OFF:
            span = move_time(vp, vp.takeoff_height, vp.climb_rate)
        else:
            span = move_time(vp, float(np.linalg.norm(np.subtract(self.reference, start[0])))) if start else 0.0
        end = self.references[-1][0] + vp.sim_dt + span if self.references and port.busy else t
        state = getattr(port, "reference_state", None)  # the point mass's and RotorPy's own reference
        reference = velocity = ahead = None
        if state is not None:
            reference, velocity = state()
            if port.busy:
                end = port.move_end
            rest = port.rest_time
            times = np.append(np.arange(t, rest - 1e-9, vp.sim_dt), rest) if rest > t else np.array([t])
            ahead = (times, np.array([state(x)[0] for x in times]))
        named = intruder_of(self.alarm.event) if self.alarm.kind == "environment" else None
        bodies = []
        for tr in self.tracks:
            if self.tracker is None:
                centre, u = tr.position(t), 0.0
                inside = tr.corridor_excess(centre[None], u)[0] <= 0
            else:  # the region's part the fail-safe's manoeuvres (a few cells, its horizon) can meet
                points, slack = self.tracker.possible(tr.k, t)
                inside = not (tr.excesses(points, slack) > 0).any()
                near = 3 * self.world.cell_size + tr.speed * 3 * self._horizon() + tr.radius
                centre, u = self.tracker.bound(tr.k, t, port.estimate(), near)
            inside = self.modelled and tr.k != named and inside
            bodies.append(Body(tr.k, np.asarray(centre, dtype=np.float64), tr.radius + u + 0.05, tr.speed, inside,
                               tr.steps, tr.pos if tr.kind == "patrol" else tr.here))
        tracking = self.envelope.tracking_error + self.envelope.estimate_gain * self.allowance
        return Situation(t, port.estimate(), self.velocity, port.phase.value, port.busy,
                         np.asarray(self.reference, dtype=np.float64), end, self.cell,
                         self.world.cell_of(start[0]) if start else self.cell, vp.radius + tracking, bodies,
                         frozenset(self.reported) | frozenset(self.detected), reference, velocity, ahead,
                         self.tick_steps * vp.sim_dt)

    def _landing_steps(self) -> int:
        return round((self.vp.takeoff_height / self.vp.land_rate + 2 * self.period) / self.vp.sim_dt) + \
            self.steps_per_period

    def _land(self, ev: Event) -> tuple[str, str]:
        port = self.port
        if self._run(self._landing_steps(), watch=False, until=lambda: port.phase == Phase.LANDED):
            return "collision", self._collision_reason()
        if port.phase != Phase.LANDED:
            return "timeout", "the vehicle did not touch down"
        self.touchdown = port.time
        cell = tuple(ev.data[0])
        site = "goal" if cell == self.plan.flight_goal else "home" if cell == self.plan.flight_home else "elsewhere"
        self.landed = (cell, site)
        if site == "goal":
            return "reached_goal", f"landed at the goal {fmt_cell(cell)}"
        where = f"the {site} {fmt_cell(cell)}" if site != "elsewhere" else f"{fmt_cell(cell)}, neither goal nor home"
        ordered = self.ending is not None and (self.ending == "anywhere-on-operator" or site == self.sent_to)
        self.accepted = ordered and self.ending in self.plan.options.accept
        why = {"home-on-battery": "the battery sent it home", "home-on-operator": "the operator sent it home",
               "anywhere-on-operator": "the operator ordered it to land"}.get(self.ending or "", "")
        return "landed", (f"landed at {where}" + (f" ({why})" if ordered else "") +
                          ("; the model accepts this ending" if self.accepted else ", not the goal"))

    def _result(self, outcome: str, reason: str, wall: float) -> MissionResult:
        landed = self.landed
        nav = None
        if outcome in ("reached_goal", "landed") and self.takeoff_time is not None and self.touchdown is not None:
            nav = self.touchdown - self.takeoff_time
        tracks = np.array(self.obstacle_tracks).reshape(len(self.times), len(self.tracks), 3).transpose(1, 0, 2)
        return MissionResult(
            outcome, reason, nav, self.port.time, wall, self.port.odometry,
            None if math.isinf(self.min_clearance) else self.min_clearance, self.replans, self.bp_steps,
            list(self.monitor.alarms), landed[0] if landed else None, landed[1] if landed else None, self.sent_to,
            self.accepted, self.collision, self.top_speed, self.top_accel,
            None if self.tracker is None else {k: round(v, 6) for k, v in self.perceived.items()}, self.config.seed,
            self.mission.path, list(self.notices),
            np.array(self.times), np.array(self.trajectory).reshape(len(self.times), 3), tracks, self.references,
            self.world, self.logic)
