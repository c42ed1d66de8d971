"""The fail-safe that avoids: after an alarm, a manoeuvre clear of the intruders, then a landing.

When the monitor raises an alarm the engine stops, and the UAV must come down without meeting what broke
the model's assumptions. `plan_failsafe` chooses among a few manoeuvres, each a short sequence of the
vehicle's own reference moves ending in a landing:

- during the climb: *reverse* it (`VehiclePort.halt` brakes the climb, then the vehicle lands where it
  stopped), or finish it and go on as in flight;
- in flight: finish the current move, or halt (and land where it stopped, or fly back to the cell it came
  from); then land there, or first fly up to two legal moves over the known map (free of static obstacles,
  inside the fence) and land there; in 3D only over a column with nothing known below it, else along the
  nearest way to one.

Each manoeuvre's reference is sampled at the integration step with the vehicle's profile (`plan_speed`,
`plan_accel`, ``climb_rate``, ``land_rate``), the tube around it the vehicle's body and proved tracking
error. Two checks decide:

- the *model's*: every dynamic obstacle still inside the cells the model lets it sweep is bounded by the
  `NavPlan` tables the keep-clear b-threads read (its sweep in each round, as the model steps it: a
  patrol's schedule, a roamer's neighbours); the cells the tube touches in a round must avoid them;
- the *perception's*: each intruder (an obstacle the alarm names, or one seen outside its model cells) is
  where the monitor sees it (the ground truth, or its lidar track grown by the track's uncertainty) and may
  fly anywhere at its world's speed from there: its reach at time t is a ball (a disk at the flight
  altitude in 2D) growing at that speed. The margin of a manoeuvre is the least gap between its tube and
  every intruder's reach over the whole manoeuvre, touchdown included.

The choice: among the manoeuvres the model proves clear with a positive margin, the largest margin (the
shortest on ties); without one, the largest margin over every obstacle's reach, and the row says the
landing rests on the perception alone. The bound holds as long as the intruders keep their speed: a
faster one is outside what any fail-safe can promise.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..vehicles.pointmass import VehicleParams

__all__ = ["Body", "Manoeuvre", "Situation", "intruder_of", "plan_failsafe", "reach_gap", "sample_reference"]

Cell = tuple[int, ...]
_EPS = 1e-9
_ESCAPE = 2  # legal moves an escape may take before landing


@dataclass(frozen=True)
class Body:
    """A dynamic obstacle as the fail-safe sees it at the alarm.

    ``centre`` is where the monitor sees it (m), ``reach`` how far beyond that its body may be now (radius,
    the perception's uncertainty and a margin), ``speed`` its world's speed (m/s). ``modelled``: still
    inside the cells the model lets it sweep, so the model's tables bound it from its ``position`` (a
    patrol's schedule index, a roamer's cell) in round ``steps``.
    """

    k: int
    centre: np.ndarray
    reach: float
    speed: float
    modelled: bool
    steps: int = 0
    position: object = None

    def radius(self, elapsed: np.ndarray) -> np.ndarray:
        """How far (m) from `centre` its body may be `elapsed` seconds after the alarm."""
        return self.reach + self.speed * np.maximum(elapsed, 0.0)


@dataclass(frozen=True)
class Situation:
    """What the fail-safe knows at the alarm (time `t0`).

    ``truth`` and ``velocity`` are the vehicle's position and velocity as it knows them; ``phase`` its
    flight phase name; ``busy`` whether its reference is still moving; ``target`` the reference it is
    flying to and ``target_end`` when that move ends (s); ``cell`` the model's cell of the UAV (the one it
    is flying to) and ``previous`` the one it came from; ``tube`` the vehicle's radius plus its proved
    tracking error (m); ``known`` the static obstacles the vehicle knows of (hidden ones it has seen).

    When the vehicle exposes its reference (the point mass, RotorPy: ``reference_state``), ``reference`` and
    ``reference_velocity`` are its state at `t0` (what `VehiclePort.halt` brakes from), and ``ahead`` its
    times and points from `t0` to where it comes to rest if no move follows (every integration step and that
    instant): a continuous move passes `target` at the pass speed and brakes beyond it. Without them (MAVLink)
    the fail-safe predicts from ``truth`` and ``velocity``, rest to rest. ``tick`` is how often (s) the
    mission checks whether a move has ended before it sends the next (None: at once).
    """

    t0: float
    truth: np.ndarray
    velocity: np.ndarray
    phase: str
    busy: bool
    target: np.ndarray
    target_end: float
    cell: Cell
    previous: Cell
    tube: float
    bodies: Sequence[Body]
    known: frozenset[Cell] = frozenset()
    reference: np.ndarray | None = None
    reference_velocity: np.ndarray | None = None
    ahead: tuple[np.ndarray, np.ndarray] | None = None
    tick: float | None = None


@dataclass
class Manoeuvre:
    """A fail-safe manoeuvre: optionally halt, fly `legs` (cell centres), land at `land_cell`.

    ``times`` and ``points`` are its sampled reference from the alarm to touchdown, ``slack`` (m) how far
    the vehicle may be from each beyond the tube (a prediction's error); ``margin`` the least gap (m) to the
    intruders' reach (inf: none), ``model_clear`` whether the model's tables prove it clear of the modelled
    obstacles; ``proof`` is ``"model"`` or ``"perception"`` once chosen.
    """

    name: str
    halt: bool
    legs: list[Cell]
    land_cell: Cell
    times: np.ndarray = field(repr=False)
    points: np.ndarray = field(repr=False)
    slack: np.ndarray = field(repr=False)
    margin: float = math.inf
    model_clear: bool = True
    proof: str = "perception"
    checked_from: int = 0  # the samples before it are the move the model let it make this round

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    def to_json(self) -> dict:
        """The flight log's ``failsafe`` field."""
        return {"manoeuvre": self.name, "halt": self.halt, "legs": [list(c) for c in self.legs],
                "land_cell": list(self.land_cell), "proof": self.proof, "model_clear": self.model_clear,
                "margin": None if math.isinf(self.margin) else round(self.margin, 4)}


def intruder_of(event: str | None) -> int | None:
    """The obstacle an environment alarm's event names (``obstacle(k,(..))``), else None."""
    m = re.match(r"obstacle\((\d+),", event or "")
    return int(m.group(1)) if m else None


# -- the reference the vehicle will fly ---------------------------------------------------------------------
def _profile(length: float, speed: float, accel: float, tau: np.ndarray) -> np.ndarray:
    """Distance (m) along a rest-to-rest time-optimal move of `length` at times `tau` from its start
    (the point mass's and RotorPy's reference profile)."""
    peak = min(speed, math.sqrt(accel * length)) if length > 0 else 0.0
    if peak == 0:
        return np.zeros_like(tau)
    t_acc = peak / accel
    end = length / peak + t_acc
    tau = np.clip(tau, 0.0, end)
    rest = end - tau
    return np.where(tau < t_acc, accel * tau * tau / 2,
                    np.where(tau <= end - t_acc, peak * t_acc / 2 + peak * (tau - t_acc),
                             length - accel * rest * rest / 2))


def _duration(length: float, speed: float, accel: float) -> float:
    peak = min(speed, math.sqrt(accel * length)) if length > 0 else 0.0
    return 0.0 if peak == 0 else length / peak + peak / accel


def _next_check(origin: float, t: float, every: float) -> float:
    """The first of the times ``origin + k * every`` (k >= 0) at or after `t`: when the mission, checking
    every `every` seconds from `origin`, sees a move that ends at `t` over and sends the next command."""
    return origin + max(0, math.ceil((t - origin) / every - 1e-6 / every)) * every


def sample_reference(start: np.ndarray, t_start: float, legs: Sequence[tuple[np.ndarray, float]],
                     vp: VehicleParams, dt: float, tick: float | None = None, commanded: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Times (n,) and points (n, 3) of the reference flying `legs` (end point, speed limit) one after the
    other from rest at `start` at `t_start`, every `dt` seconds (each leg's end included).

    Without `tick` each leg starts where the one before ends. With it, as the mission flies them: it sends a
    leg (the first at `commanded`, default `t_start`), lets the vehicle take it in one step, then checks every
    `tick` seconds whether the move is over and sends the next then."""
    times, points = [np.array([t_start])], [np.asarray(start, dtype=np.float64)[None]]
    here, t = np.asarray(start, dtype=np.float64), t_start
    sent = t_start if commanded is None else commanded
    for end, limit in legs:
        end = np.asarray(end, dtype=np.float64)
        gap = end - here
        length = float(np.linalg.norm(gap))
        speed = min(vp.plan_speed, limit)
        span = _duration(length, speed, vp.plan_accel)
        if span > 0:
            tau = np.append(np.arange(dt, span, dt), span)
            s = _profile(length, speed, vp.plan_accel, tau)
            times.append(t + tau)
            points.append(here + np.outer(s / length, gap))
        if tick is None:
            here, t = end, t + span
        else:
            sent = _next_check(sent + dt, t + span, tick)
            here, t = end, max(sent, t + span)
    return np.concatenate(times), np.concatenate(points)


# -- the two checks --------------------------------------------------------------------------------------------
def reach_gap(points: np.ndarray, elapsed: np.ndarray, body: Body, dims: int, altitude: float) -> np.ndarray:
    """Distance (m) from each point (n, 3) to where `body`'s surface may be `elapsed` (n,) seconds after the
    alarm: to a ball around its centre (3D), or to a disk at `altitude` (2D: the obstacles fly at it),
    grown by its speed; 0 inside."""
    r = body.radius(elapsed)
    if dims == 3:
        return np.maximum(np.linalg.norm(points - body.centre, axis=1) - r, 0.0)
    across = np.maximum(np.linalg.norm(points[:, :2] - body.centre[:2], axis=1) - (r - body.reach), 0.0)
    return np.maximum(np.hypot(across, points[:, 2] - altitude) - body.reach, 0.0)


def _margin(m: Manoeuvre, bodies: Sequence[Body], t0: float, tube: float, dims: int, altitude: float) -> float:
    if not bodies or not len(m.times):
        return math.inf
    clear = [reach_gap(m.points, m.times - t0, b, dims, altitude) - tube - m.slack for b in bodies]
    return float(np.min(clear))


class _Tables:
    """The model's bound on a modelled obstacle: the cells it may sweep in each round (`NavPlan` tables)."""

    def __init__(self, plan, body: Body):
        self.plan, self.k = plan, body.k
        self.kind, self.cells = plan.obstacle_routes()[body.k]
        self.rounds: list[frozenset] = [frozenset([body.position])]  # its possible positions, per round
        self.sweeps: list[frozenset[Cell]] = []
        self.base = body.steps

    def _next(self, positions: frozenset) -> frozenset:
        if self.kind == "patrol":
            return frozenset(self.plan.next_position(self.k, p) for p in positions)
        return frozenset(n for p in positions for n in self.plan.roam_steps(self.cells, p))

    def sweep(self, round_: int) -> frozenset[Cell]:
        """The cells it may sweep in absolute round `round_` (rounds before its last report: its current one)."""
        i = max(0, round_ - self.base)
        while len(self.sweeps) <= i:
            positions = self.rounds[len(self.sweeps)]
            if self.kind == "patrol":
                cells = frozenset().union(*(self.plan.obstacle_sweep(self.k, p) for p in positions))
            else:
                steps = self.plan.roam_steps
                cells = frozenset().union(*(self.plan.threat(p, steps(self.cells, p)) for p in positions))
            self.sweeps.append(cells)
            self.rounds.append(self._next(positions))
        return self.sweeps[i]


def _box_gaps(points: np.ndarray, cells: Sequence[Cell], cell: float) -> np.ndarray:
    """Distance (m) from each point (n, dims) to the nearest of the boxes of `cells` (inf: none)."""
    if not cells:
        return np.full(len(points), np.inf)
    lo = np.asarray(cells, dtype=np.float64) * cell  # (m, dims)
    gap = np.maximum(np.maximum(lo[None] - points[:, None], points[:, None] - (lo[None] + cell)), 0.0)
    return np.sqrt((gap * gap).sum(axis=2)).min(axis=1)


def _touched(point: np.ndarray, radius: float, cell: float, dims: int) -> list[Cell]:
    """The cells (of `dims` axes) whose boxes come within `radius` of `point`."""
    p = point[:dims]
    lo, hi = np.floor((p - radius) / cell).astype(int), np.floor((p + radius) / cell).astype(int)
    cells = [tuple(int(v) for v in lo + np.array(c)) for c in np.ndindex(*(hi - lo + 1))]
    return [c for c in cells if _box_gaps(p[None], [c], cell)[0] < radius]


def _model_clear(m: Manoeuvre, tables: Sequence[_Tables], plan, tube: float, altitude: float, period: float
                 ) -> bool:
    """Whether the tube avoids every modelled obstacle's sweep in each round (2D: while the vehicle is low
    enough to meet a body at the flight altitude, the radius the model reserves for it)."""
    if not tables:
        return True
    grid = plan.world.grid
    times, points, slack = m.times[m.checked_from:], m.points[m.checked_from:], m.slack[m.checked_from:]
    near = np.ones(len(times), dtype=bool) if grid.dims == 3 else \
        np.abs(points[:, 2] - altitude) < tube + plan.options.body_radius + slack
    rounds = np.floor(times / period + _EPS).astype(int)
    for r in np.unique(rounds[near]):
        here = near & (rounds == r)
        cells = sorted(frozenset().union(*(tb.sweep(int(r)) for tb in tables)))
        if (_box_gaps(points[here, :grid.dims], cells, grid.cell_size) < tube + slack[here]).any():
            return False
    return True


# -- the choice ----------------------------------------------------------------------------------------------------
class _Builder:
    """The candidate manoeuvres of a `Situation`, sampled."""

    def __init__(self, s: Situation, plan, vp: VehicleParams, centre: Callable[[Cell], np.ndarray]):
        self.s, self.plan, self.vp, self.centre = s, plan, vp, centre
        self.dt = vp.sim_dt
        self.known = _known_map(plan, s.known)
        self.track = max(s.tube - vp.radius, 0.0)  # the tracking error: how far the reference may be from the truth
        self.between = vp.plan_speed * self.dt / 2  # how far the reference moves between two samples, halved
        self.out: list[Manoeuvre] = []

    def prefix(self, a: np.ndarray, b: np.ndarray, t_b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A move under way from about `a` (the truth) to `b`, ending by `t_b`: where on the segment the
        reference is, is known only within the tracking error, so the whole segment counts at the alarm and
        at `t_b` (the model let it sweep these cells this round: the model's check skips it)."""
        n = max(2, int(math.ceil(float(np.linalg.norm(b - a)) / 0.02)) + 1)
        pts = a + np.outer(np.linspace(0.0, 1.0, n), b - a)
        return (np.concatenate([np.full(n, self.s.t0), np.full(n, max(t_b, self.s.t0))]),
                np.concatenate([pts, pts]), np.full(2 * n, self.track))

    def after(self, t: float) -> float:
        """When the mission sends its first command after the alarm, to a vehicle whose move ends at `t`."""
        s = self.s
        return max(t, s.t0) if s.tick is None else _next_check(s.t0, t, s.tick)

    def exact(self, times: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Samples of the vehicle's own reference (known exactly): the sampling's slack only."""
        return times, points, np.full(len(times), self.between)

    def stop(self) -> tuple[np.ndarray, float, tuple, float]:
        """Where and when `VehiclePort.halt` brings the reference to rest, the braking's samples, and the doubt
        on the stop (m).

        With the vehicle's reference state (`Situation.reference`): braking at ``plan_accel`` along its
        velocity, exactly as the vehicle does (from a continuous move too, where the reference may be faster
        than the truth sampled and off the segment between the cells); doubt 0. Without it: predicted from the
        estimate and the last sampled velocity, the reference known only within the tracking error (a
        `prefix`)."""
        s, vp = self.s, self.vp
        if s.reference is not None and s.reference_velocity is not None:
            p, v = np.asarray(s.reference, dtype=np.float64), np.asarray(s.reference_velocity, dtype=np.float64)
            speed = float(np.linalg.norm(v))
            span = speed / vp.plan_accel
            tau = np.append(np.arange(0.0, span, self.dt), span)
            decel = v * (vp.plan_accel / speed) if speed > 0 else np.zeros(3)
            points = p + np.outer(tau, v) - np.outer(tau * tau / 2, decel)
            return points[-1].copy(), s.t0 + span, self.exact(s.t0 + tau, points), 0.0
        v = np.asarray(s.velocity, dtype=np.float64)
        speed = float(np.linalg.norm(v))
        stop = s.truth + v * (speed / (2 * vp.plan_accel))  # where braking at plan_accel ends
        t_stop = s.t0 + speed / vp.plan_accel
        return stop, t_stop, self.prefix(s.truth, stop, t_stop), self.track

    def finish(self) -> tuple[np.ndarray, float, float, tuple, tuple | None]:
        """Where the reference rests once the current move (or climb) is over, when the mission's next command
        starts from there and when it is sent (a continuous move's braking goes on after its end); the move's
        part the model let it make this round (a `prefix`-like triple, skipped by the model's check) and what
        follows it (times, points: checked), a continuous move's braking beyond its cell centre.

        With the vehicle's reference (`Situation.ahead`) both are its own samples; without, the move is a
        rest-to-rest one to `target`, ending at `target_end`."""
        s = self.s
        if s.ahead is not None:
            times, points = s.ahead
            cut = max(int(np.searchsorted(times, s.target_end + _EPS, side="right")), 1)
            sent = self.after(s.target_end)
            return (points[-1].copy(), max(float(times[-1]), sent), sent, self.exact(times[:cut], points[:cut]),
                    (times[cut:], points[cut:]))
        sent = self.after(s.target_end)
        return s.target.copy(), sent, sent, self.prefix(s.truth, s.target, s.target_end), None

    def build(self, name: str, halt: bool, start: np.ndarray, t_start: float, pre, legs: list[Cell], land: Cell,
              doubt: float = 0.0, lead=None, commanded: float | None = None) -> None:
        """Fly `legs` from rest at `start` (known within `doubt` m, which the first leg's end removes), then
        land; `pre` is the part before (`prefix`, the model's check skips it), `lead` what comes between it and
        `start` (checked: the vehicle's own samples as times and points, or a `prefix`-like triple)."""
        vp = self.vp
        moves = [(self.centre(c), vp.plan_speed) for c in legs]
        ground = (moves[-1][0] if moves else start).copy()
        ground[2] = -(self.track + 0.02)  # the landing aims below the ground, as the vehicles do
        times, points = sample_reference(start, t_start, moves + [(ground, vp.land_rate)], vp, self.dt, self.s.tick,
                                         commanded)
        slack = np.full(len(times), self.between)
        if doubt and moves:  # a reference from an uncertain start to an exact end: the doubt shrinks along it
            first = float(np.linalg.norm(moves[0][0] - start))
            done = np.minimum(np.linalg.norm(points - start, axis=1) / max(first, _EPS), 1.0)
            slack += doubt * np.where(times <= t_start + _duration(first, vp.plan_speed, vp.plan_accel) + _EPS,
                                      1 - done, 0.0)
        elif doubt:
            slack += doubt
        keep = points[:, 2] > -self.track - _EPS  # until the reference is that far below the ground: touchdown
        t_pre, p_pre, s_pre = pre
        if lead is None:
            t_lead, p_lead, s_lead = np.zeros(0), np.zeros((0, 3)), np.zeros(0)
        elif len(lead) == 2:
            t_lead, p_lead, s_lead = self.exact(*lead)
        else:
            t_lead, p_lead, s_lead = lead
        self.out.append(Manoeuvre(name, halt, legs, land, np.concatenate([t_pre, t_lead, times[keep]]),
                                  np.concatenate([p_pre, p_lead, points[keep]]),
                                  np.concatenate([s_pre, s_lead, slack[keep]]), checked_from=len(t_pre)))

    def from_cell(self, c: Cell, t_c: float, pre, tag: str, halt: bool, start: np.ndarray | None = None,
                  doubt: float = 0.0, rest: np.ndarray | None = None, lead=None, commanded: float | None = None
                  ) -> None:
        """Land at c, or first fly to a cell within `_ESCAPE` legal moves of it (the shortest way); in 3D only
        where nothing is known below, else along the nearest way to such a cell. With `start`, the vehicle
        first flies from there (known within `doubt`) to c; with `rest`, it is in c resting there (a
        continuous move's braking ends beyond the cell centre) and flies on (or lands) from there; `lead` as
        in `build`."""
        first = [] if start is None else [c]
        origin = (self.centre(c) if rest is None else rest) if start is None else start
        paths = _paths(self.plan, c, self.s.known, _ESCAPE)
        found = False
        for n, path in paths.items():
            if _clear_below(self.known, n):
                found = True
                self.build(f"{tag}{'land' if n == c else 'escape'}", halt, origin, t_c, pre, first + path, n, doubt,
                           lead, commanded)
        if not found and self.plan.world.grid.dims == 3:
            path = _column_path(self.plan, c, self.s.known, self.known)
            if path:
                self.build(f"{tag}to-column", halt, origin, t_c, pre, first + path, path[-1], doubt, lead,
                           commanded)

    def candidates(self, can_halt: bool) -> list[Manoeuvre]:
        s, grid = self.s, self.plan.world.grid
        none = (np.zeros(0), np.zeros((0, 3)), np.zeros(0))
        stop, t_stop, braking, doubt = self.stop()
        # a halt's braking: a `prefix` when predicted (the model's check skips it, as the move it interrupts),
        # else the vehicle's own samples, checked with the rest (a continuous move's may leave that move's line)
        pre_stop, lead_stop = (braking, None) if doubt else (none, braking)
        t_after = self.after(t_stop)  # the mission's next command after the halt
        rest, t_rest, sent, pre, lead = self.finish()
        if s.phase == "taking_off":
            if can_halt:  # down the column it came up
                self.build("reverse-climb", True, stop, t_after, pre_stop, [], s.cell, doubt, lead_stop)
            self.from_cell(s.cell, t_rest, pre, "climb-then-", False, rest=rest, lead=lead, commanded=sent)
        elif s.busy:
            self.from_cell(s.cell, t_rest, pre, "", False, rest=rest, lead=lead, commanded=sent)
            if can_halt:
                if _footprint_clear(self.known, stop, s.tube + self.track, grid.cell_size):
                    self.build("halt-land", True, stop, t_after, pre_stop, [], _cell_of(stop, grid), doubt,
                               lead_stop)
                if s.previous != s.cell:
                    self.from_cell(s.previous, t_after, pre_stop, "back-", True, start=stop, doubt=doubt,
                                   lead=lead_stop)
        elif s.ahead is not None:  # the move is over; a continuous one may still brake beyond the cell centre
            self.from_cell(s.cell, t_rest, pre, "", False, rest=rest, lead=lead, commanded=sent)
        else:
            self.from_cell(s.cell, s.t0, none, "", False)
        if not self.out:  # no way to a cell known clear below: where it is, at the end of its move
            self.build("land-here", False, rest, t_rest, pre, [], s.cell, lead=lead, commanded=sent)
        return self.out


def plan_failsafe(s: Situation, plan, vp: VehicleParams, centre: Callable[[Cell], np.ndarray], altitude: float,
                  can_halt: bool = True) -> tuple[Manoeuvre, list[Manoeuvre]]:
    """The manoeuvre to fly after an alarm, and every one considered (the module docstring's rule).

    `centre` maps a cell to its centre (m); `altitude` is a 2D world's flight height (m); `can_halt` says
    whether the vehicle can brake a move or a climb (`VehiclePort.halt`).
    """
    dims = plan.world.grid.dims
    candidates = _Builder(s, plan, vp, centre).candidates(can_halt)
    intruders = [b for b in s.bodies if not b.modelled]
    tables = [_Tables(plan, b) for b in s.bodies if b.modelled]
    for m in candidates:
        m.margin = _margin(m, intruders, s.t0, s.tube, dims, altitude)
        m.model_clear = _model_clear(m, tables, plan, s.tube, altitude, vp.control_period)
    proved = [m for m in candidates if m.model_clear and m.margin > 0]
    if proved:
        best = max(proved, key=lambda m: (min(m.margin, 1e9), -m.duration))
        best.proof = "model"
    else:  # the model proves none clear: the best the perception says, of every obstacle
        for m in candidates:
            m.margin = _margin(m, list(s.bodies), s.t0, s.tube, dims, altitude)
        best = max(candidates, key=lambda m: (min(m.margin, 1e9), -m.duration))
    return best, candidates


def _known_map(plan, seen: frozenset[Cell]) -> np.ndarray:
    occ = plan.world.grid.occupied.copy()
    for c in plan.hidden - seen:
        occ[c] = False
    return occ


def _cell_of(p: np.ndarray, grid) -> Cell:
    return tuple(int(v) for v in np.floor(p[: grid.dims] / grid.cell_size))


def _clear_below(known: np.ndarray, c: Cell) -> bool:
    """Nothing the vehicle knows of under (and in) cell c: a landing there meets no static obstacle."""
    if not all(0 <= x < n for x, n in zip(c, known.shape, strict=True)):
        return False
    if known.ndim == 2:
        return not known[c]
    return not known[c[0], c[1], : c[2] + 1].any()


def _footprint_clear(known: np.ndarray, point: np.ndarray, radius: float, cell: float) -> bool:
    """Whether nothing known lies in or under the cells a body of `radius` at `point` touches."""
    return all(_clear_below(known, c) for c in _touched(point, radius, cell, known.ndim))


def _paths(plan, start: Cell, seen: frozenset[Cell], depth: int) -> dict[Cell, list[Cell]]:
    """The shortest ways (lists of cells after `start`) by legal moves over the known map to every cell
    within `depth` moves of `start` (itself: the empty way)."""
    out: dict[Cell, list[Cell]] = {start: []}
    frontier = [start]
    for _ in range(depth):
        nxt = []
        for c in frontier:
            for n, _ in plan.steps(c, seen, frozenset()):
                if n not in out:
                    out[n] = out[c] + [n]
                    nxt.append(n)
        frontier = nxt
    return out


def _column_path(plan, start: Cell, seen: frozenset[Cell], known: np.ndarray) -> list[Cell]:
    """3D: the cells, by legal moves at the level of `start` breadth first, to the nearest cell with nothing
    known below it (empty: none reachable)."""
    parent: dict[Cell, Cell | None] = {start: None}
    frontier = [start]
    while frontier:
        nxt = []
        for c in frontier:
            for n, _ in plan.steps(c, seen, frozenset()):
                if n in parent or n[2] != start[2]:
                    continue
                parent[n] = c
                if _clear_below(known, n):
                    path = [n]
                    while parent[path[-1]] != start:
                        path.append(parent[path[-1]])
                    return path[::-1]
                nxt.append(n)
        frontier = nxt
    return []
