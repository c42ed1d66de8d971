"""A z3 proof that the discrete no-collision proof carries over to the continuous flight.

The discrete model moves the UAV one legal move per control period, from cell A to a neighbour B (8- or
26-connected, no corner cutting: every cell of the axis-aligned bounding box of A and B is free), and
lets each dynamic obstacle stay in its cell or enter a neighbour per step. It is sound for the flight if,
during every period,

(a) the UAV's body stays inside the cells its move sweeps, the bounding box of A and B, which the
    discrete model checked free and keeps away from the obstacles (facts ``uav-in-swept-cells``);
(b) an obstacle's centre changes cell by at most one along each axis, to its current cell or a
    neighbour, exactly the steps the discrete model lets it take (``obstacle-one-cell-per-period``), and
    its body stays inside that cell and its neighbours (``obstacle-body-in-neighbour-cells``);
(c) the move fits in the period: the vehicle's reference reaches B, at rest, before the next event, so
    the flight never lags behind the model (``move-feasible``).

Then a discrete run in which the cells of (a) and the cells of (b) are disjoint at every step is a
flight in which the bodies are disjoint at every instant. The vehicle enters only through two numbers:
its distance from its reference point is at most ``tracking_error``
(`bpverify.vehicles.pointmass.tracking_error_bound` proves it for `Vehicle`), and its reference profile is
time-optimal rest-to-rest under ``max_speed`` and ``max_accel`` (so it lies on the segment between
consecutive references), or the continuous one below.

Each fact is one z3 query over the reals (linear, or polynomial of degree 2, both decidable), asking for
a violation; unsat is a proof, a model is a counterexample with concrete numbers. (a) is checked for every
move, with the body and the deviation as balls. (b) is reasoned per axis, which is exact: the cells
form an axis-aligned box, a ball lies inside a box iff each of its projections lies inside the box's
interval, the projection of a ball of radius r is an interval of half-width r, and an obstacle moving at
speed v for time T ends anywhere within v T of its start, at every time of the period, so each coordinate
moves by any amount in [-v T, v T]. The obstacle may start anywhere in its cell and move in any direction,
so (b) holds off its route too, as long as its speed is bounded. (c) uses the least time of a rest-to-rest
move of length D with |a| <= A and |v| <= V: ``D / p + p / A`` with peak speed ``p = min(V, sqrt(A D))``,
that is ``2 sqrt(D / A)`` when ``D <= V² / A`` (so the move fits iff ``D <= A T² / 4``) and
``D / V + V / A`` otherwise (iff ``D <= V (T - V / A)``).

The continuous reference (``RefinementParams.pass_speed`` set; `Vehicle.fly_through`) moves each axis on its
own profile of exactly one period, within a = A / sqrt(dims) and V / sqrt(dims) (`flow_axis_limits`, so the
vector keeps within A and V): a ramp at ±a to a coast speed, the coast, a ramp at ±a to the exit speed. An
axis enters a round at rest or at ±w, the pass speed (the last round's exit), and leaves it at w in the
direction it moves, or at rest when it does not move (or, into the mission's target, when the move reverses no
axis). The facts are then per axis, exact for the same reason as (a): the ball and the deviation project to
intervals of half-width r and the tracking error, the swept cells to ``[min(0, D) - c/2, max(0, D) + c/2]``
from the start centre, for a move of D = -c, 0 or c along the axis. For each distinct case (start speed,
distance, exit speed) up to the mirror x -> -x, ``uav-in-swept-cells <case>`` asks z3 for any profile that
satisfies the profile's equations (the coast speed is a variable: whatever the vehicle's solver finds is
among them) and a time in one of its phases at which the reference, grown by the tracking error and the
radius, leaves that interval; ``uav-in-swept-cells brake`` does the same for the braking that follows a move
when no move continues it, ``w t - a t² / 2 + tracking_error + radius <= c / 2`` for t in [0, w / a], that is
``w² / 2a + tracking_error + radius <= c / 2``; ``move-feasible <case>`` asks z3 for a profile within the
period and the axis speed (sat is the proof, the model is the profile). The distance a profile covers grows
with its coast speed (its derivative is the coast's duration), so where the coast lasts the profile is
unique.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from itertools import product

import z3

from bpverify.errors import InvalidArgument

from ..vehicles.pointmass import VehicleParams, flow_profile, tracking_error_bound

__all__ = ["RefinementParams", "RefinementResult", "default_pass_speed", "flow_axis_limits", "format_refinement",
           "prove_refinement"]

_AXES = "xyz"
_CLASS_NAMES = {1: "axis", 2: "diagonal", 3: "body-diagonal"}
_TIMEOUT_MS = 20_000


@dataclass(frozen=True)
class RefinementParams:
    """The numbers the refinement proof depends on (SI units).

    Parameters
    ----------
    cell_size : float
        Cell edge (m).
    uav_radius : float
        Radius of the ball containing the UAV (m).
    max_speed, max_accel : float
        Limits of the UAV's rest-to-rest reference profile (m/s, m/s²); for a `Vehicle` these are
        `VehicleParams.plan_speed` and `VehicleParams.plan_accel`.
    control_period : float
        Time between two discrete events (s).
    tracking_error : float
        Largest distance of the UAV's centre from the segment between the previous and the next
        reference (m).
    obstacle_speed, obstacle_radius : float
        Largest speed (m/s) and body radius (m) of a dynamic obstacle.
    dims : int
        2 (8-connected moves; the cells are infinitely tall) or 3 (26-connected).
    pass_speed : float, optional
        None: the UAV flies rest to rest (the facts above). A number: it flies the continuous reference
        (`Vehicle.fly_through`), each axis passing a cell centre at this speed (m/s) or at rest, within
        `flow_axis_limits` (the facts of the continuous reference, in the module docstring).
    """

    cell_size: float
    uav_radius: float
    max_speed: float
    max_accel: float
    control_period: float
    tracking_error: float
    obstacle_speed: float
    obstacle_radius: float
    dims: int = 3
    pass_speed: float | None = None

    def __post_init__(self):
        for name in ("cell_size", "uav_radius", "max_speed", "max_accel", "control_period",
                     "obstacle_radius", "tracking_error", "obstacle_speed"):
            value = getattr(self, name)
            zero_ok = name in ("tracking_error", "obstacle_speed")
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                    or value < 0 or (value == 0 and not zero_ok):
                raise InvalidArgument(f"RefinementParams.{name} must be a finite number "
                                      f"{'>=' if zero_ok else '>'} 0, got {name}={value!r}")
            object.__setattr__(self, name, float(value))
        if self.dims not in (2, 3):
            raise InvalidArgument(f"RefinementParams.dims must be 2 or 3, got dims={self.dims!r}")
        if self.pass_speed is not None:
            w = self.pass_speed
            if isinstance(w, bool) or not isinstance(w, int | float) or not math.isfinite(w) or w < 0:
                raise InvalidArgument(f"RefinementParams.pass_speed must be None or a finite number >= 0, got "
                                      f"pass_speed={w!r}")
            object.__setattr__(self, "pass_speed", float(w))

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams | None = None, cell_size: float = 1.0,
                     obstacle_speed: float = 0.3, obstacle_radius: float = 0.3,
                     dims: int = 3) -> RefinementParams:
        """The parameters of a `Vehicle` with `vehicle` (default `VehicleParams()`) in a world.

        The tracking error is `tracking_error_bound` of the vehicle, which holds in gusts up to its
        ``max_gust``. ``RefinementParams.from_vehicle()`` are the project's default parameters.
        """
        v = VehicleParams() if vehicle is None else vehicle
        if not isinstance(v, VehicleParams):
            raise InvalidArgument(f"vehicle must be a VehicleParams, got vehicle={vehicle!r}")
        return cls(cell_size=cell_size, uav_radius=v.radius, max_speed=v.plan_speed, max_accel=v.plan_accel,
                   control_period=v.control_period, tracking_error=tracking_error_bound(v),
                   obstacle_speed=obstacle_speed, obstacle_radius=obstacle_radius, dims=dims)


@dataclass(frozen=True)
class RefinementResult:
    """What `prove_refinement` found.

    Attributes
    ----------
    ok : bool
        True iff every fact was proved.
    facts : list of (str, bool, str)
        Name, proved, and a sentence with the numbers (the margin, or what goes wrong).
    counterexample : dict or None
        The z3 model of the first fact that failed, as plain numbers, with the fact's name under
        ``"fact"``; None when every fact holds (or z3 gave no answer).
    """

    ok: bool
    facts: list[tuple[str, bool, str]]
    counterexample: dict | None


def _q(x: float) -> z3.ArithRef:
    f = Fraction(x)
    return z3.RealVal(f"{f.numerator}/{f.denominator}")


def _val(model: z3.ModelRef, var: z3.ArithRef) -> float:
    x = model.eval(var, model_completion=True)
    if z3.is_algebraic_value(x):
        x = x.approx(20)
    if z3.is_int_value(x):
        return float(x.as_long())
    return float(x.as_fraction())


def _check(constraints: list) -> tuple[z3.CheckSatResult, z3.ModelRef | None, str]:
    solver = z3.Solver()
    solver.set("timeout", _TIMEOUT_MS)
    solver.add(*constraints)
    verdict = solver.check()
    if verdict == z3.sat:
        return verdict, solver.model(), ""
    return verdict, None, solver.reason_unknown() if verdict == z3.unknown else ""


def _profile_time(s: float, length: float, speed: float, accel: float) -> float:
    """Time at which the time-optimal rest-to-rest profile of `length` has covered `s` metres."""
    if length == 0:
        return 0.0
    peak = min(speed, math.sqrt(accel * length))
    t_acc, d_acc = peak / accel, peak * peak / (2 * accel)
    total = length / peak + t_acc
    if s <= d_acc:
        return math.sqrt(2 * s / accel)
    if s <= length - d_acc:
        return t_acc + (s - d_acc) / peak
    return total - math.sqrt(max(2 * (length - s) / accel, 0.0))


def _interval(lo: float, hi: float) -> str:
    return f"[{lo:g}, {hi:g}]"


def _uav_fact(p: RefinementParams, axes: int) -> tuple[bool, str, dict | None]:
    """(a) for every move changing `axes` coordinates."""
    c, n = p.cell_size, p.dims
    moves = [d for d in product((-1, 0, 1), repeat=n) if sum(map(abs, d)) == axes]
    for delta in moves:
        s = z3.Real("s")
        dev = [z3.Real(f"e{_AXES[i]}") for i in range(n)]
        body = [z3.Real(f"u{_AXES[i]}") for i in range(n)]
        lo = [min(0, d) * c for d in delta]
        hi = [(max(0, d) + 1) * c for d in delta]
        point = [_q(c / 2) + s * _q(d * c) + dev[i] + body[i] for i, d in enumerate(delta)]
        outside = z3.Or([z3.Or(point[i] < _q(lo[i]), point[i] > _q(hi[i])) for i in range(n)])
        verdict, model, why = _check([
            s >= 0, s <= 1,
            z3.Sum([e * e for e in dev]) <= _q(p.tracking_error) ** 2,
            z3.Sum([u * u for u in body]) <= _q(p.uav_radius) ** 2,
            outside,
        ])
        if verdict == z3.unknown:
            return False, f"z3 gave no answer for the move {delta}: {why}", None
        if verdict == z3.sat:
            frac = _val(model, s)
            length = c * math.sqrt(axes)
            t = _profile_time(frac * length, length, p.max_speed, p.max_accel)
            e = [_val(model, x) for x in dev]
            u = [_val(model, x) for x in body]
            centre = [c / 2 + frac * d * c + e[i] for i, d in enumerate(delta)]
            pt = [centre[i] + u[i] for i in range(n)]
            excess = [max(lo[k] - pt[k], pt[k] - hi[k]) for k in range(n)]
            i = max(range(n), key=excess.__getitem__)
            out = excess[i]
            box = " x ".join(_interval(a, b) for a, b in zip(lo, hi, strict=True))
            detail = (f"moving {delta} from the centre of cell A = {(0,) * n} to B: at t={t:.2f} s "
                      f"({frac:.2f} of the way) the UAV centre is {math.hypot(*e):.3f} m off the segment, at "
                      f"({', '.join(f'{x:.3f}' for x in centre)}), and its body reaches {_AXES[i]}="
                      f"{pt[i]:.3f} m, {out:.3f} m outside the cells the move sweeps ({box} m)")
            cex = {"move": delta, "time": t, "fraction": frac, "centre": centre, "deviation": e,
                   "body_point": pt, "axis": _AXES[i], "outside_by": out,
                   "cells_box": list(zip(lo, hi, strict=True))}
            return False, detail, cex
    margin = c / 2 - p.uav_radius - p.tracking_error
    return True, (f"proved for the {len(moves)} {_CLASS_NAMES[axes]} moves: radius {p.uav_radius:g} + "
                  f"tracking error {p.tracking_error:.4g} leaves {margin:.4g} m to the edge of the swept "
                  f"cells"), None


def _obstacle_step_fact(p: RefinementParams) -> tuple[bool, str, dict | None]:
    """(b), the centre: a coordinate starting in cell 0 ends in cell -1, 0 or 1."""
    c, reach = p.cell_size, p.obstacle_speed * p.control_period
    x, d = z3.Real("x"), z3.Real("d")
    end_cell = z3.ToInt((x + d) / _q(c))
    verdict, model, why = _check([x >= 0, x < _q(c), d >= -_q(reach), d <= _q(reach),
                                  z3.Or(end_cell < -1, end_cell > 1)])
    if verdict == z3.unknown:
        return False, f"z3 gave no answer: {why}", None
    if verdict == z3.sat:
        x0, dx = _val(model, x), _val(model, d)
        cell = math.floor((x0 + dx) / c)
        detail = (f"an obstacle at x={x0:.3f} m (cell 0) moving {abs(dx):.3f} m in one period "
                  f"({p.obstacle_speed:g} m/s x {p.control_period:g} s) reaches x={x0 + dx:.3f} m, cell "
                  f"{cell}: {abs(cell)} cells in one step, the discrete model allows one")
        return False, detail, {"start": x0, "displacement": dx, "end": x0 + dx, "end_cell": cell}
    return True, (f"proved: it moves at most {reach:.4g} m <= one cell ({c:g} m) per period, so it stays in "
                  f"its cell or enters a neighbour"), None


def _obstacle_body_fact(p: RefinementParams) -> tuple[bool, str, dict | None]:
    """(b), the body: inside the 3 (per axis) cells around its start cell for the whole period."""
    c, reach, r = p.cell_size, p.obstacle_speed * p.control_period, p.obstacle_radius
    x, d, w = z3.Real("x"), z3.Real("d"), z3.Real("w")
    verdict, model, why = _check([x >= 0, x < _q(c), d >= -_q(reach), d <= _q(reach), w >= -_q(r), w <= _q(r),
                                  z3.Or(x + d + w < -_q(c), x + d + w > _q(2 * c))])
    if verdict == z3.unknown:
        return False, f"z3 gave no answer: {why}", None
    if verdict == z3.sat:
        x0, dx, wx = _val(model, x), _val(model, d), _val(model, w)
        edge = x0 + dx + wx
        out = -c - edge if edge < -c else edge - 2 * c
        detail = (f"an obstacle starting at x={x0:.3f} m in cell 0 and moving {dx:+.3f} m within the period "
                  f"has body (radius {r:g} m) reaching x={edge:.3f} m, {out:.3f} m beyond its neighbour "
                  f"cells [{-c:g}, {2 * c:g}] m")
        return False, detail, {"start": x0, "displacement": dx, "body_offset": wx, "body_edge": edge,
                               "outside_by": out}
    margin = c - reach - r
    return True, (f"proved: travel {reach:.4g} m + radius {r:g} m leaves {margin:.4g} m, so the body stays "
                  f"in its cell and the neighbours all period"), None


def _feasible_fact(p: RefinementParams, axes: int) -> tuple[bool, str, dict | None]:
    """(c) for a move of sqrt(axes) cells."""
    c, v_max, a_max, period = p.cell_size, p.max_speed, p.max_accel, p.control_period
    dist, peak, t = z3.Real("D"), z3.Real("peak"), z3.Real("t")
    verdict, model, why = _check([
        dist >= 0, dist * dist == _q(axes * c * c),
        peak > 0, peak <= _q(v_max), peak * peak <= _q(a_max) * dist,
        z3.Or(peak == _q(v_max), peak * peak == _q(a_max) * dist),
        t * _q(a_max) * peak == dist * _q(a_max) + peak * peak,  # t = D / peak + peak / A
        t > _q(period),
    ])
    name = _CLASS_NAMES[axes]
    if verdict == z3.unknown:
        return False, f"z3 gave no answer: {why}", None
    if verdict == z3.sat:
        length, top, need = _val(model, dist), _val(model, peak), _val(model, t)
        detail = (f"the {name} move of {length:.3f} m needs {need:.3f} s rest to rest (peak speed "
                  f"{top:.3f} m/s at {a_max:g} m/s², limit {v_max:g} m/s) > control period {period:g} s")
        return False, detail, {"distance": length, "peak_speed": top, "move_time": need, "period": period}
    length = c * math.sqrt(axes)
    top = min(v_max, math.sqrt(a_max * length))
    need = length / top + top / a_max
    return True, (f"proved: the {name} move of {length:.3f} m takes {need:.3f} s <= {period:g} s "
                  f"(peak speed {top:.3f} m/s)"), None


# The one-axis cases of a continuous move (pass speed w): start speed, cells moved, exit speed, in units of
# (w, cell, w), up to the mirror x -> -x. A move changes each axis by -1, 0 or 1 cells; each axis enters a round
# at rest or at ±w (the last round's exit) and leaves it at w in its direction, or at rest when it does not
# move, or (a move that reverses no axis, into the mission's target) at rest.
_FLOW_CASES = (("start-rest", 0, 1, 0, "from rest to rest"), ("run-rest", 1, 1, 0, "a run ending at rest"),
               ("start", 0, 1, 1, "from rest into a run"), ("run", 1, 1, 1, "a straight run"),
               ("reverse", -1, 1, 1, "a run reversed"), ("halt", 1, 0, 0, "a run that stops (a turn or a hover)"))


def flow_axis_limits(p: RefinementParams) -> tuple[float, float]:
    """The acceleration and speed of each axis of a continuous move (`flow_limits`): ``max_accel`` and
    ``max_speed`` over sqrt(dims)."""
    return p.max_accel / math.sqrt(p.dims), p.max_speed / math.sqrt(p.dims)


def default_pass_speed(p: RefinementParams) -> float:
    """The speed (m/s, per axis) a continuous move passes a cell centre at: the cruise speed ``cell_size /
    control_period`` (a straight run at constant speed), less where braking from it at the axis acceleration
    would take the body out of the cell (``w²/2a + tracking_error + uav_radius <= cell_size / 2``) or where a
    move from it (a reversal) has no profile within the period; rounded down to 1 mm/s, 0 when none fits."""
    accel, speed = flow_axis_limits(p)
    room = p.cell_size / 2 - p.tracking_error - p.uav_radius
    top = min(p.cell_size / p.control_period, speed, math.sqrt(2 * accel * room) if room > 0 else 0.0)

    def fits(w: float) -> bool:
        try:
            for _, u, d, x, _ in _FLOW_CASES:
                flow_profile(u * w, d * p.cell_size, x * w, p.control_period, accel, speed)
        except InvalidArgument:
            return False
        return True

    if not fits(top):
        low, high = 0.0, top
        for _ in range(40):
            mid = (low + high) / 2
            low, high = (mid, high) if fits(mid) else (low, mid)
        top = low
    return math.floor(1000 * top) / 1000


def _flow_cases(p: RefinementParams) -> list[tuple[str, float, float, float, str]]:
    """(name, start speed, distance, exit speed, what) of each distinct one-axis case."""
    w, c = p.pass_speed or 0.0, p.cell_size
    seen, cases = set(), []
    for name, u, d, x, what in _FLOW_CASES:
        key = (u * w, d * c, x * w)
        if key not in seen and any(key):
            seen.add(key)
            cases.append((name, *key, what))
    return cases


def _flow_profile(p: RefinementParams, u: float, dist: float, exit_: float, tau: z3.ArithRef):
    """z3 terms of a one-axis continuous profile (`flow_profile`): its constraints, the coast speed, the phases'
    durations, and per phase (name, position at `tau` into it, duration)."""
    accel, _ = flow_axis_limits(p)
    a = _q(accel)
    vc, t1, t3, s1, s3 = (z3.Real(n) for n in ("coast", "t_ramp1", "t_ramp2", "s1", "s3"))
    t2 = _q(p.control_period) - t1 - t3
    x1 = _q(u) * t1 + s1 * a * t1 * t1 / 2
    x2 = x1 + vc * t2
    constraints = [s1 * s1 == 1, s3 * s3 == 1, a * t1 == s1 * (vc - _q(u)), t1 >= 0,
                   a * t3 == s3 * (_q(exit_) - vc), t3 >= 0, t2 >= 0, x2 + vc * t3 + s3 * a * t3 * t3 / 2 == _q(dist)]
    phases = (("ramping to the coast speed", _q(u) * tau + s1 * a * tau * tau / 2, t1), ("coasting", x1 + vc * tau, t2),
              ("ramping to the exit speed", x2 + vc * tau + s3 * a * tau * tau / 2, t3))
    return constraints, vc, (t1, t2, t3), phases


def _flow_uav_fact(p: RefinementParams, name: str, u: float, dist: float, exit_: float, what: str
                   ) -> tuple[bool, str, dict | None]:
    """(a) for one axis of a continuous move: the reference, the deviation and the body stay in the cells the
    move sweeps along that axis, ``[min(0, D) - c/2, max(0, D) + c/2]`` from the start cell's centre."""
    c, reach = p.cell_size, p.tracking_error + p.uav_radius
    lo, hi = min(0.0, dist) - c / 2, max(0.0, dist) + c / 2
    tau = z3.Real("tau")
    constraints, vc, durations, phases = _flow_profile(p, u, dist, exit_, tau)
    for k, (phase, pos, duration) in enumerate(phases):
        verdict, model, why = _check([*constraints, tau >= 0, tau <= duration,
                                      z3.Or(pos + _q(reach) > _q(hi), pos - _q(reach) < _q(lo))])
        if verdict == z3.unknown:
            return False, f"z3 gave no answer for {what}: {why}", None
        if verdict == z3.sat:
            t = sum(_val(model, d) for d in durations[:k]) + _val(model, tau)
            ref = _val(model, pos)
            out = max(ref + reach - hi, lo - (ref - reach))
            detail = (f"{what} ({u:g} m/s to {exit_:g} m/s over {dist:g} m in {p.control_period:g} s): at t={t:.3f} s, "
                      f"{phase}, the reference is {ref:.3f} m from the start cell's centre along the axis, and with "
                      f"the tracking error {p.tracking_error:.4g} m and radius {p.uav_radius:g} m the body reaches "
                      f"{out:.3f} m outside the cells the move sweeps ({_interval(lo, hi)} m)")
            return False, detail, {"case": name, "start_speed": u, "distance": dist, "exit_speed": exit_,
                                   "time": t, "phase": phase, "reference": ref, "coast_speed": _val(model, vc),
                                   "outside_by": out, "cells": [lo, hi]}
    return True, (f"proved for {what} ({u:g} to {exit_:g} m/s over {dist:g} m): the reference, "
                  f"{p.tracking_error:.4g} m of tracking error and the radius {p.uav_radius:g} m stay within "
                  f"{_interval(lo, hi)} m"), None


def _flow_brake_fact(p: RefinementParams) -> tuple[bool, str, dict | None]:
    """(a) for the braking after a move that ends at the pass speed w with no move to continue it: from the cell
    centre, ``w t - a t² / 2`` for t in [0, w / a] plus the tracking error and the radius stays in the cell."""
    accel, _ = flow_axis_limits(p)
    w, c, reach = p.pass_speed or 0.0, p.cell_size, p.tracking_error + p.uav_radius
    t = z3.Real("t")
    pos = _q(w) * t - _q(accel) * t * t / 2
    verdict, model, why = _check([t >= 0, t * _q(accel) <= _q(w), pos + _q(reach) > _q(c / 2)])
    stop = w * w / (2 * accel)
    if verdict == z3.unknown:
        return False, f"z3 gave no answer: {why}", None
    if verdict == z3.sat:
        when = _val(model, t)
        at = w * when - accel * when * when / 2
        detail = (f"braking from the pass speed {w:g} m/s at {accel:.4g} m/s² takes {stop:.3f} m: at t={when:.3f} s "
                  f"the reference is {at:.3f} m past the centre, and with the tracking error {p.tracking_error:.4g} m "
                  f"and radius {p.uav_radius:g} m the body reaches {at + reach - c / 2:.3f} m outside the cell: "
                  f"w²/2a + tracking error + radius must be <= {c / 2:g} m (a lower pass speed, or rest to rest)")
        return False, detail, {"case": "brake", "pass_speed": w, "accel": accel, "time": when, "reference": at,
                               "braking_distance": stop, "outside_by": at + reach - c / 2}
    return True, (f"proved: braking from the pass speed {w:g} m/s takes {stop:.4g} m, and with the tracking error "
                  f"{p.tracking_error:.4g} m and radius {p.uav_radius:g} m leaves {c / 2 - stop - reach:.4g} m of "
                  f"the cell"), None


def _flow_feasible_fact(p: RefinementParams, name: str, u: float, dist: float, exit_: float, what: str
                        ) -> tuple[bool, str, dict | None]:
    """(c) for one axis of a continuous move: a profile of the period exists within the axis limits (z3 finds
    it: the coast speed is unique where the coast lasts, so it is the one the vehicle flies)."""
    accel, speed = flow_axis_limits(p)
    constraints, vc, _, _ = _flow_profile(p, u, dist, exit_, z3.Real("tau"))
    limits = [vc <= _q(speed), vc >= -_q(speed), _q(abs(u)) <= _q(speed), _q(abs(exit_)) <= _q(speed)]
    verdict, model, why = _check([*constraints, *limits])
    if verdict == z3.unknown:
        return False, f"z3 gave no answer for {what}: {why}", None
    if verdict == z3.unsat:
        detail = (f"{what}: no profile goes from {u:g} m/s to {exit_:g} m/s over {dist:g} m in the control period "
                  f"{p.control_period:g} s within {accel:.4g} m/s² and {speed:.4g} m/s per axis")
        return False, detail, {"case": name, "start_speed": u, "distance": dist, "exit_speed": exit_,
                               "period": p.control_period, "axis_accel": accel, "axis_speed": speed}
    return True, (f"proved for {what}: the profile of the {p.control_period:g} s period coasts at "
                  f"{_val(model, vc):.4g} m/s (axis limits {accel:.4g} m/s², {speed:.4g} m/s)"), None


def obstacle_round_facts(k: int, cell_size: float, radius: float, speed: float, period: float
                         ) -> list[tuple[str, bool, str, dict | None]]:
    """What the model assumes of dynamic obstacle k moving at `speed` along its route, proved with z3.

    The runtime reports an obstacle's cell as the one the model last heard of until its body (radius
    `radius`) has left that cell entirely, then the cell of its centre (`ObstacleTrack.settled`). With x
    the centre's position along the route from where it entered the reported cell, that cell is reported
    while ``radius <= x < cell_size + radius``. ``obstacle-in-swept-cells``: within a period it moves at
    most ``speed * period``, and its body stays inside the reported cell and the next one,
    ``x + speed * period + radius <= 2 cell_size`` — so it also enters at most one new cell a period.

    Returns (name, proved, detail, counterexample) per fact.
    """
    c, reach = cell_size, speed * period
    x, d = z3.Real("x"), z3.Real("d")
    verdict, model, why = _check([x >= _q(radius), x < _q(c + radius), d >= 0, d <= _q(reach),
                                  x + d + _q(radius) > _q(2 * c)])
    facts = []
    name = f"obstacle-in-swept-cells({k})"
    if verdict == z3.unknown:
        facts.append((name, False, f"z3 gave no answer: {why}", None))
    elif verdict == z3.sat:
        x0, dx = _val(model, x), _val(model, d)
        over = x0 + dx + radius - 2 * c
        facts.append((name, False,
                      f"obstacle {k} reported at x={x0:.3f} m into its cell, moving {dx:.3f} m of the {reach:g} m "
                      f"one period allows ({speed:g} m/s x {period:g} s), reaches {over:.3f} m beyond the next cell "
                      f"with its body (radius {radius:g} m): speed * period + 2 radius must be <= the cell ({c:g} m)",
                      {"fact": name, "start": x0, "displacement": dx, "outside_by": over}))
    else:
        facts.append((name, True, f"proved: obstacle {k} moves at most {reach:.4g} m a period, and with its "
                                  f"radius {radius:g} m twice that leaves {c - reach - 2 * radius:.4g} m of its "
                                  f"{c:g} m cell: its body stays in its cell and the next one", None))
    return facts


def prove_refinement(params: RefinementParams | None = None) -> RefinementResult:
    """Prove facts (a), (b) and (c) of the module docstring with z3.

    Parameters
    ----------
    params : RefinementParams, optional
        Default ``RefinementParams.from_vehicle()``.

    Returns
    -------
    RefinementResult

    Examples
    --------
    >>> result = prove_refinement()
    >>> result.ok, [name for name, _, _ in result.facts][:2]
    (True, ['uav-in-swept-cells axis', 'uav-in-swept-cells diagonal'])
    """
    p = RefinementParams.from_vehicle() if params is None else params
    if not isinstance(p, RefinementParams):
        raise InvalidArgument(f"params must be a RefinementParams, got params={params!r}")
    classes = range(1, p.dims + 1)
    obstacles = [("obstacle-one-cell-per-period", lambda: _obstacle_step_fact(p)),
                 ("obstacle-body-in-neighbour-cells", lambda: _obstacle_body_fact(p))]
    if p.pass_speed is None:
        checks = [(f"uav-in-swept-cells {_CLASS_NAMES[k]}", lambda k=k: _uav_fact(p, k)) for k in classes]
        checks += obstacles
        checks += [(f"move-feasible {_CLASS_NAMES[k]}", lambda k=k: _feasible_fact(p, k)) for k in classes]
    else:
        cases = _flow_cases(p)
        checks = [("uav-in-swept-cells brake", lambda: _flow_brake_fact(p))]
        checks += [(f"uav-in-swept-cells {case[0]}", lambda case=case: _flow_uav_fact(p, *case)) for case in cases]
        checks += obstacles
        checks += [(f"move-feasible {case[0]}", lambda case=case: _flow_feasible_fact(p, *case)) for case in cases]
    facts, counterexample = [], None
    for name, check in checks:
        ok, detail, cex = check()
        facts.append((name, ok, detail))
        if cex is not None and counterexample is None:
            counterexample = {"fact": name, **cex}
    return RefinementResult(all(ok for _, ok, _ in facts), facts, counterexample)


def format_refinement(result: RefinementResult, notes: Sequence[str] = ()) -> str:
    """A readable report: the verdict, one line per fact, the `notes`, and the counterexample's numbers."""
    failed = sum(not ok for _, ok, _ in result.facts)
    verdict = "PROVED" if result.ok else f"NOT PROVED ({failed} of {len(result.facts)} facts fail)"
    lines = [f"refinement of the discrete model to the flight: {verdict}"]
    lines += [f"  [{'ok' if ok else 'FAIL'}] {name}: {detail}" for name, ok, detail in result.facts]
    lines += [f"  note: {n}" for n in notes]
    if result.counterexample is not None:
        cex = dict(result.counterexample)
        lines.append(f"  counterexample ({cex.pop('fact')}):")
        lines += [f"    {key} = {_show(value)}" for key, value in cex.items()]
    return "\n".join(lines)


def _show(value: object) -> object:
    if isinstance(value, float):
        return round(value, 4)
    if isinstance(value, list | tuple):
        return type(value)(_show(v) for v in value)
    return value
