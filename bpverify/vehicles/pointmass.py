"""A simulated multirotor: a 3D point mass, the *true* vehicle, flown on its autopilot's position estimate.

Each new reference (a cell centre) starts a straight, rest-to-rest, time-optimal move of the *reference
point* from the previous reference: a trapezoidal speed profile limited by `VehicleParams.plan_speed` and
`VehicleParams.plan_accel`. References are followed in the order given; one that arrives while the
reference point is still moving waits for that move to end (`Vehicle.busy`). `Vehicle.fly_through` is the
continuous alternative: a move of exactly one control period that reaches its reference at a given velocity,
each axis on its own profile (`flow_profile`) within `flow_limits` (the vector within ``plan_accel`` and
``plan_speed``), continued by the next such move from its end, or else braking to rest. The vehicle's true state
integrates its dynamics; the autopilot sees its position only through the estimate ``p + e`` (e the
estimation error, given at each `Vehicle.step`) and its velocity through its inertial sensors. It tracks
the reference point with a PD law plus the profile's acceleration as feedforward:

    a = a_ref - w² (p + e - r) - 2 w (v - v_ref) + d,    w = bandwidth,

commanded within ``max_accel - drag * max_gust`` so that with the wind disturbance ``d = drag * wind`` the
true acceleration stays within ``max_accel`` (and the speed governor keeps it within ``max_speed``). The
true tracking error ε = p - r obeys ε'' = -w² ε - 2w ε' - w² e + d. Its guarantee
(`tracking_error_bound`) is the L1 norm of that error system's impulse response to d, computed exactly for
the discretised simulation, times the largest disturbance; the estimation error adds at most `estimate_gain`
times its own bound (the filter w²/(s+w)² has a positive impulse response: the gain is 1 up to
discretisation). The analysis needs of the reference only that its velocity is continuous and within
``plan_speed`` and its acceleration within ``plan_accel``, so it holds for both kinds of move. Rest to rest,
r always lies on the segment between the previous and the current reference, so the sum is also the
largest distance of the vehicle from that segment. The estimate may move against the truth
(an estimator's correction) at no more than ``estimate_slew``: `plan_accel` and `plan_speed` keep back the
reserve the feedback needs for the wind, the sampling and such corrections, so the saturation never acts
within the declared envelope and the analysis is exact as long as gusts stay below ``max_gust``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from numpy.typing import ArrayLike

from bpverify.errors import InvalidArgument

from .port import Phase

__all__ = ["Vehicle", "VehicleParams", "error_loop", "estimate_gain", "flow_limits", "flow_profile", "move_time",
           "tracking_error_bound"]

_TOUCHDOWN_MARGIN = 0.02  # m the landing reference goes below the ground beyond the tracking bound
_SAME_REFERENCE = 1e-9  # m: references closer than this are the same reference
_SAME_TIME = 1e-6  # s: a reference this close to a move's end continues that move (the period's boundary)
_BISECTIONS = 200  # halvings of the coast speed's interval: to the float's resolution
_RESPONSE_STEPS = 100_000  # steps of `_estimate_gains`'s responses (the rounding keeps some from settling)


def _positive(name: str, value: float, fix: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(f"{name} must be a positive number, got {name}={value!r}: {fix}") from exc
    if not (math.isfinite(x) and x > 0):
        raise InvalidArgument(f"{name} must be a positive finite number, got {name}={value!r}: {fix}")
    return x


def _vector(name: str, value: ArrayLike) -> np.ndarray:
    arr = value.copy() if type(value) is np.ndarray and value.dtype == np.float64 else np.array(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise InvalidArgument(f"{name} must be 3 finite numbers (x, y, z in metres), got {name}={value!r}")
    return arr


@lru_cache(maxsize=64)
def error_loop(bandwidth: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The discrete tracking-error loop of `Vehicle.step` without saturation: ``x' = A x + b e`` for the true
    error ``x = (p - r, v - v_ref)`` along one axis, e the estimation error held over the step (read-only)."""
    w = bandwidth
    step = np.array([[1 - (w * dt) ** 2 / 2, dt - w * dt**2], [-(w**2) * dt, 1 - 2 * w * dt]])
    b = -(w**2) * np.array([dt**2 / 2, dt])
    step.setflags(write=False)
    b.setflags(write=False)
    return step, b


@lru_cache(maxsize=64)
def _error_gains(bandwidth: float, dt: float) -> np.ndarray:
    """L1 norms of the discrete tracking-error impulse responses (memoised, read-only).

    Returns the 2x3 array ``g`` with ``g[i, j]`` the gain from input i (0: disturbance acceleration held
    over a step, 1: a position error injected once) to output j (0: position error, 1: velocity error,
    2: feedback acceleration ``w² e + 2w e'``).
    """
    w = bandwidth
    step, _ = error_loop(bandwidth, dt)
    if max(abs(np.linalg.eigvals(step))) >= 1:
        raise InvalidArgument(f"bandwidth * sim_dt = {w * dt:.3g} makes the discrete controller unstable: "
                              f"use a smaller sim_dt or bandwidth (bandwidth * sim_dt <= 0.5)")
    out = np.array([[1, 0], [0, 1], [w**2, 2 * w]])
    state = np.array([[dt**2 / 2, 1.0], [dt, 0.0]])  # columns: the two inputs
    gains = np.zeros((2, 3))
    while np.abs(state).max() > 1e-18:
        gains += np.abs(out @ state).T
        state = step @ state
    gains *= 1 + 1e-9
    gains.setflags(write=False)
    return gains


@lru_cache(maxsize=64)
def _estimate_gains(bandwidth: float, dt: float) -> tuple[float, float, float]:
    """How the estimation error e reaches the vehicle: the L1 norm of the impulse response from e to the true
    position error, and the L1 norms of the step responses from e to the velocity error and to the feedback
    acceleration (they bound the effect of e's increments, at most ``estimate_slew * dt`` a step)."""
    w = bandwidth
    step, b = error_loop(bandwidth, dt)

    def response(held: bool) -> np.ndarray:
        x, total = np.zeros(2), np.zeros(3)
        for k in range(_RESPONSE_STEPS):
            e = 1.0 if held or k == 0 else 0.0
            new = step @ x + b * e
            e = 1.0 if held else 0.0
            out = np.array([new[0], new[1], -(w**2) * (new[0] + e) - 2 * w * new[1]])
            dev = np.abs(out - (-e, 0.0, 0.0))  # held: the position settles at -e, the rest at 0
            total += dev
            if k > 10 and dev.max() < 1e-15:
                break
            if k > 10 and np.array_equal(new, x):  # a fixed point in floats: every later step adds `dev` again
                rest = np.broadcast_to(dev, (_RESPONSE_STEPS - 1 - k, 3))
                total = np.add.accumulate(np.vstack([total, rest]), axis=0)[-1]  # one addition after another
                break
            x = new
        return total * (1 + 1e-9)

    pos = float(response(held=False)[0])
    _, vel, acc = (float(g) for g in response(held=True))
    return pos, vel, acc


@dataclass(frozen=True)
class VehicleParams:
    """Limits and gains of the simulated vehicle (SI units).

    Parameters
    ----------
    max_speed, max_accel : float
        Hard limits on the speed (m/s) and the commanded acceleration (m/s²).
    radius : float
        Radius of the ball that contains the vehicle (m).
    control_period : float
        Time between two discrete events, i.e. two reference updates (s).
    sim_dt : float
        Integration step (s).
    takeoff_height, climb_rate, land_rate : float
        Height of the hover after take-off (m) and the vertical speeds of take-off and landing (m/s).
    bandwidth : float
        w of the tracking loop (rad/s): position gain w², velocity gain 2w (critically damped).
    drag : float
        Gust sensitivity (1/s): a wind of velocity u pushes the vehicle with acceleration ``drag * u``
        (the autopilot compensates the drag of still air).
    max_gust : float
        The largest wind speed (m/s) the vehicle is declared to tolerate: the guarantees hold up to it.
    estimate_slew : float
        The fastest (m/s) the position estimate may move against the truth: estimator corrections reach the
        controller at no more than this speed (`SimVehicle` eases them in).

    The defaults move one 1 m cell per 2 s period in every one of the 26 directions (the longest, a
    sqrt(3) m diagonal, takes `move_time` 1.32 s) with a tracking error below 5.3 cm in 2 m/s gusts.
    """

    max_speed: float = 3.0
    max_accel: float = 6.0
    radius: float = 0.3
    control_period: float = 2.0
    sim_dt: float = 0.02
    takeoff_height: float = 1.5
    climb_rate: float = 1.5
    land_rate: float = 0.5
    bandwidth: float = 4.0
    drag: float = 0.3
    max_gust: float = 2.0
    estimate_slew: float = 0.2

    def __post_init__(self):
        for name in ("max_speed", "max_accel", "radius", "control_period", "sim_dt", "takeoff_height",
                     "climb_rate", "land_rate", "bandwidth"):
            object.__setattr__(self, name, _positive(name, getattr(self, name), "give it in SI units"))
        for name in ("drag", "max_gust", "estimate_slew"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise InvalidArgument(f"{name} must be a finite number >= 0, got {name}={value!r}")
            object.__setattr__(self, name, float(value))
        if self.sim_dt > self.control_period:
            raise InvalidArgument(f"sim_dt={self.sim_dt} is longer than control_period={self.control_period}:"
                                  f" integrate in steps shorter than a period")
        if self.bandwidth * self.sim_dt > 0.5:
            raise InvalidArgument(f"bandwidth * sim_dt = {self.bandwidth * self.sim_dt:.3g} is too coarse: "
                                  f"use bandwidth <= {0.5 / self.sim_dt:.3g} rad/s or a smaller sim_dt")
        if self.plan_accel <= 0 or self.plan_speed <= 0:
            raise InvalidArgument(f"max_gust={self.max_gust} m/s leaves no acceleration or speed to plan "
                                  f"with (max_accel={self.max_accel}, max_speed={self.max_speed}): declare a "
                                  f"smaller max_gust or a stronger vehicle")

    @cached_property
    def _gains(self) -> np.ndarray:
        return _error_gains(self.bandwidth, self.sim_dt)

    @property
    def max_disturbance(self) -> float:
        """The largest disturbance acceleration ``drag * max_gust`` (m/s²)."""
        return self.drag * self.max_gust

    @property
    def command_limit(self) -> float:
        """The largest commanded acceleration (m/s²): ``max_accel`` less the largest disturbance, so that the
        true acceleration stays within ``max_accel`` in gusts up to ``max_gust``."""
        return self.max_accel - self.max_disturbance

    @property
    def _slew_step(self) -> float:
        return self.estimate_slew * self.sim_dt

    @property
    def _mismatch(self) -> float:
        # the position a step of constant acceleration misses of a reference whose acceleration
        # (norm <= max_accel) changes within the step: |∫ (dt/2 - s) a(s) ds| <= max_accel dt² / 4
        return self.max_accel * self.sim_dt**2 / 4

    @cached_property
    def plan_accel(self) -> float:
        """Acceleration the reference profile may use (m/s²): `command_limit` less the feedback's reserve.

        The reserve is the larger of the discrete bound at ``sim_dt`` and the continuous-time one,
        ``(1 + 2 e⁻²) drag max_gust``, plus what estimate corrections at ``estimate_slew`` can demand.
        """
        d, (g_d, g_m) = self.max_disturbance, self._gains
        reserve = max(d * g_d[2] + self._mismatch * g_m[2], d * (1 + 2 * math.exp(-2)))
        reserve += _estimate_gains(self.bandwidth, self.sim_dt)[2] * self._slew_step
        return float(self.command_limit - reserve)

    @cached_property
    def plan_speed(self) -> float:
        """Speed the reference profile may use (m/s): ``max_speed`` less the velocity error's bound (wind,
        sampling and estimate corrections)."""
        d, (g_d, g_m) = self.max_disturbance, self._gains
        reserve = max(d * g_d[1] + self._mismatch * g_m[1], 2 * d / (math.e * self.bandwidth))
        reserve += _estimate_gains(self.bandwidth, self.sim_dt)[1] * self._slew_step
        return float(self.max_speed - reserve - d * self.sim_dt)


def tracking_error_bound(params: VehicleParams, dt: float | None = None) -> float:
    """The guaranteed largest distance (m) of the vehicle from its reference point.

    The reference point always lies on the straight segment between the previous and the current
    reference, so this is also a bound on the distance from that segment, for any sequence of references
    (one cell per control period or not) and any wind of speed at most ``params.max_gust``.

    Parameters
    ----------
    params : VehicleParams
    dt : float, optional
        The integration step used with `Vehicle.step` (default ``params.sim_dt``); the saturation reserve
        is sized for ``params.sim_dt``, so use no longer step.

    Returns
    -------
    float
        ``L1(dt) * drag * max_gust + L1m(dt) * max_accel * dt² / 4``: the gains of the disturbance and of
        the sampling of the reference profile on the position error.

    Examples
    --------
    >>> round(tracking_error_bound(VehicleParams()), 4)
    0.0525
    """
    step = params.sim_dt if dt is None else _positive("dt", dt, "give the integration step in seconds")
    if step > params.sim_dt:
        raise InvalidArgument(f"dt={dt} is longer than sim_dt={params.sim_dt}: the reserve is sized for "
                              f"sim_dt, use dt <= sim_dt")
    g_d, g_m = _error_gains(params.bandwidth, step)
    return float(params.max_disturbance * g_d[0] + params.max_accel * step**2 / 4 * g_m[0])


def estimate_gain(params: VehicleParams) -> float:
    """How much of the estimation error reaches the true position error: the vehicle is within
    ``tracking_error_bound + estimate_gain * E`` of its reference when the estimate errs by at most E
    (1 up to the discretisation: the error filter's impulse response is positive).

    >>> round(estimate_gain(VehicleParams()), 6)
    1.0
    """
    return _estimate_gains(params.bandwidth, params.sim_dt)[0]


def move_time(params: VehicleParams, distance: float, speed_limit: float | None = None) -> float:
    """Time (s) the reference point needs for a straight rest-to-rest move of `distance` metres.

    The profile accelerates at ``plan_accel`` up to ``min(plan_speed, speed_limit)``, cruises, and brakes
    at ``plan_accel``; this is the least time under those limits.

    >>> p = VehicleParams()
    >>> round(move_time(p, 1.0), 3), round(move_time(p, 3 ** 0.5), 3)
    (1.001, 1.317)
    """
    if not (math.isfinite(distance) and distance >= 0):
        raise InvalidArgument(f"distance must be a finite number >= 0, got distance={distance!r}")
    return _Segment.profile(distance, _speed_limit(params, speed_limit), params.plan_accel)[2]


def _speed_limit(params: VehicleParams, speed_limit: float | None) -> float:
    if speed_limit is None:
        return params.plan_speed
    return min(params.plan_speed, _positive("speed_limit", speed_limit, "give a speed in m/s"))


class _EndsAtRest:
    """A reference segment that is at rest where and when it ends (``rest``, ``t_rest``, as `_Flow` has them)."""

    __slots__ = ()

    @property
    def rest(self) -> np.ndarray:
        return self.end

    @property
    def t_rest(self) -> float:
        return self.t_end


class _Segment(_EndsAtRest):
    """A straight rest-to-rest move of the reference point, starting at time `t0`; it rests at `end` from
    ``t_end`` on (``rest``, ``t_rest``: as a `_Flow`'s)."""

    __slots__ = ("start", "end", "t0", "t_end", "_unit", "_length", "_speed", "_accel", "_t_acc")

    def __init__(self, start: np.ndarray, end: np.ndarray, t0: float, speed: float, accel: float):
        self.start, self.end, self.t0 = start, end, t0
        self._length = float(np.linalg.norm(end - start))
        self._unit = (end - start) / self._length if self._length > 0 else np.zeros(3)
        self._speed, self._t_acc, duration = self.profile(self._length, speed, accel)
        self._accel = accel
        self.t_end = t0 + duration

    @staticmethod
    def profile(length: float, speed: float, accel: float) -> tuple[float, float, float]:
        """Peak speed, acceleration time and duration of the time-optimal rest-to-rest profile."""
        peak = min(speed, math.sqrt(accel * length))
        if peak == 0:
            return 0.0, 0.0, 0.0
        t_acc = peak / accel
        return peak, t_acc, length / peak + t_acc

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity at time `t`."""
        tau = t - self.t0
        if tau >= self.t_end - self.t0:
            return self.end, np.zeros(3)
        if tau <= 0:
            return self.start, np.zeros(3)
        a, vp, ta, te = self._accel, self._speed, self._t_acc, self.t_end - self.t0
        if tau < ta:
            s, v = a * tau * tau / 2, a * tau
        elif tau <= te - ta:
            s, v = vp * ta / 2 + vp * (tau - ta), vp
        else:
            rest = te - tau
            s, v = self._length - a * rest * rest / 2, a * rest
        return self.start + s * self._unit, v * self._unit


def flow_limits(params: VehicleParams, axes: int) -> tuple[float, float]:
    """The acceleration (m/s²) and speed (m/s) each axis of a `Vehicle.fly_through` profile may use when
    `axes` axes move at once: ``plan_accel`` and ``plan_speed`` over sqrt(axes), so that the vector stays
    within them.

    >>> [round(x, 3) for x in flow_limits(VehicleParams(), 2)]
    [2.825, 1.87]
    """
    if axes not in (1, 2, 3):
        raise InvalidArgument(f"axes must be 1, 2 or 3, got axes={axes!r}")
    return params.plan_accel / math.sqrt(axes), params.plan_speed / math.sqrt(axes)


def _coast_area(u: float, coast: float, exit_: float, period: float, accel: float) -> float:
    """Distance covered by the ramp u -> coast, the coast and the ramp coast -> exit_ in `period`."""
    t1, t3 = abs(coast - u) / accel, abs(exit_ - coast) / accel
    return (u + coast) / 2 * t1 + coast * (period - t1 - t3) + (coast + exit_) / 2 * t3


def flow_profile(u: float, distance: float, exit_: float, period: float, accel: float, speed: float
                 ) -> tuple[float, float, float]:
    """The one-axis profile of `Vehicle.fly_through`: from speed `u` to `exit_` over `distance` (signed, m) in
    exactly `period` s: a ramp at ``±accel`` to a coast speed, the coast, a ramp at ``±accel`` to `exit_`.

    The distance grows with the coast speed (its derivative is the coast's duration), so the coast speed is
    unique where the coast lasts; it is found by bisection. Returns (coast speed, first ramp's duration, last
    ramp's duration). Raises `InvalidArgument` when no such profile within ``|v| <= speed`` exists.

    >>> flow_profile(0.5, 1.0, 0.5, 2.0, 2.0, 1.5)  # a straight run at the cruise speed: all coast
    (0.5, 0.0, 0.0)
    """
    lo = max(-speed, (u + exit_ - accel * period) / 2)  # |coast - u| + |exit_ - coast| <= accel * period
    hi = min(speed, (u + exit_ + accel * period) / 2)
    if not (max(abs(u), abs(exit_)) <= speed and lo <= hi):
        raise InvalidArgument(f"no profile from {u:g} m/s to {exit_:g} m/s in {period:g} s within {accel:g} m/s² "
                              f"and {speed:g} m/s")
    low, high = _coast_area(u, lo, exit_, period, accel), _coast_area(u, hi, exit_, period, accel)
    slack = 1e-9 * max(1.0, abs(distance))
    if not low - slack <= distance <= high + slack:
        raise InvalidArgument(f"no profile covers {distance:g} m from {u:g} m/s to {exit_:g} m/s in {period:g} s "
                              f"within {accel:g} m/s² and {speed:g} m/s (it covers {low:.4g} to {high:.4g} m)")
    for _ in range(_BISECTIONS):
        mid = (lo + hi) / 2
        if mid in (lo, hi):
            break
        if _coast_area(u, mid, exit_, period, accel) < distance:
            lo = mid
        else:
            hi = mid
    coast = lo if abs(_coast_area(u, lo, exit_, period, accel) - distance) <= \
        abs(_coast_area(u, hi, exit_, period, accel) - distance) else hi
    return coast, abs(coast - u) / accel, abs(exit_ - coast) / accel


class _Flow:
    """A move of the reference point through `end` at velocity `exit`, one control period long from `t0`.

    Each axis follows its `flow_profile` from the start velocity. At ``t_end`` the move is over; unless another
    move continues it from there (`Vehicle.fly_through` at that time), the reference brakes at the axis
    acceleration and rests at ``rest`` from ``t_rest`` on: the vehicle can always stop after the move.
    """

    __slots__ = ("start", "end", "exit", "t0", "t_end", "t_rest", "rest", "_axes", "_accel", "_period")

    def __init__(self, start: np.ndarray, velocity: np.ndarray, end: np.ndarray, exit_: np.ndarray, t0: float,
                 period: float, accel: float, speed: float):
        self.start, self.end, self.exit, self.t0, self._accel, self._period = start, end, exit_, t0, accel, period
        self._axes = []  # per axis: start, start speed, coast speed, ramp and coast durations, ramp signs
        for i in range(3):
            u, x = float(velocity[i]), float(exit_[i])
            coast, t1, t3 = flow_profile(u, float(end[i] - start[i]), x, period, accel, speed)
            self._axes.append((float(start[i]), u, coast, t1, max(period - t1 - t3, 0.0), t3,
                               math.copysign(1.0, coast - u), math.copysign(1.0, x - coast)))
        self.t_end = t0 + period
        self.t_rest = self.t_end + float(np.abs(exit_).max()) / accel
        self.rest = end + exit_ * np.abs(exit_) / (2 * accel)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity at time `t` (braking after ``t_end``, at rest after ``t_rest``)."""
        tau, a = t - self.t0, self._accel
        if tau >= self._period:  # the move is over: its end, then the brake
            e, x = self.exit, np.abs(self.exit)
            r4 = np.minimum(tau - self._period, x / a)
            return self.end + e * r4 - np.sign(e) * a * r4 * r4 / 2, e - np.sign(e) * a * r4
        pos, vel = [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        for i, (x0, u, coast, t1, t2, t3, s1, s3) in enumerate(self._axes):
            r1 = min(max(tau, 0.0), t1)
            r2 = min(max(tau - t1, 0.0), t2)
            r3 = min(max(tau - t1 - t2, 0.0), t3)
            pos[i] = x0 + u * r1 + s1 * a * r1 * r1 / 2 + coast * (r2 + r3) + s3 * a * r3 * r3 / 2
            vel[i] = u + s1 * a * r1 + s3 * a * r3
        return np.array(pos), np.array(vel)


class _Brake(_EndsAtRest):
    """The reference point braking to rest from `position` and `velocity` at `t0`, at `accel`, along its line
    (what `Vehicle.halt` leaves of the queued moves: of a rest-to-rest `_Segment`, of a `_Flow` or its braking
    tail, or of an earlier brake); it rests at `end` from ``t_end`` on (``rest``, ``t_rest``: as a `_Flow`'s)."""

    __slots__ = ("start", "end", "t0", "t_end", "_velocity", "_decel")

    def __init__(self, position: np.ndarray, velocity: np.ndarray, t0: float, accel: float):
        speed = float(np.linalg.norm(velocity))
        stop = speed / accel
        self.start, self.t0, self.t_end = position.copy(), t0, t0 + stop
        self._velocity = velocity.copy()
        self._decel = velocity * (accel / speed) if speed > 0 else np.zeros(3)
        self.end = position + velocity * (stop / 2)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Reference position and velocity at time `t`."""
        tau = min(max(t - self.t0, 0.0), self.t_end - self.t0)
        return self.start + self._velocity * tau - self._decel * (tau * tau / 2), self._velocity - self._decel * tau


def _brake(segments: deque, t: float, position: np.ndarray, velocity: np.ndarray, accel: float) -> np.ndarray:
    """Replace the queued moves of `segments` by braking to rest from the reference's `position` and
    `velocity` at `t` (the halt of `Vehicle` and the RotorPy port); where it comes to rest."""
    segments.clear()
    segments.append(_Brake(position, velocity, t, accel))
    return segments[-1].end.copy()


class Vehicle:
    """The simulated vehicle on its own clock; the ground is the plane z = 0. Its state is the truth.

    Parameters
    ----------
    params : VehicleParams, optional
    position : array_like of 3 floats
        Start position (m); on the ground (z = 0) unless `airborne`.
    airborne : bool
        Start hovering at `position` in phase ``flying`` instead of grounded.
    axes : int
        How many axes a `fly_through` move may change at once (2 in a 2D world, 3 in 3D): each axis's profile
        keeps within `flow_limits`.

    Examples
    --------
    >>> v = Vehicle(position=(0.5, 0.5, 0.0))
    >>> v.takeoff()
    >>> while v.phase != Phase.FLYING:
    ...     _ = v.step(v.params.sim_dt)
    >>> for _ in range(100):
    ...     _ = v.step(v.params.sim_dt, reference=(1.5, 0.5, 1.5))
    >>> bool(np.linalg.norm(v.position - (1.5, 0.5, 1.5)) < tracking_error_bound(v.params))
    True
    """

    def __init__(self, params: VehicleParams | None = None, position: ArrayLike = (0.0, 0.0, 0.0),
                 airborne: bool = False, axes: int = 3):
        if params is None:
            params = VehicleParams()
        elif not isinstance(params, VehicleParams):
            raise InvalidArgument(f"params must be a VehicleParams, got params={params!r}")
        self.params = params
        self._p = _vector("position", position)
        if not airborne and self._p[2] != 0:
            raise InvalidArgument(f"a grounded vehicle starts on the ground (z = 0), got "
                                  f"position={position!r}: set z to 0 or pass airborne=True")
        self._v = np.zeros(3)
        self._a = np.zeros(3)
        self._offset = np.zeros(3)  # the estimation error the autopilot flies on
        self._t = 0.0
        self._odometry = 0.0
        self._phase = Phase.FLYING if airborne else Phase.GROUNDED
        self._anchor = self._p.copy()  # where the reference rests once every segment has ended
        self._segments: deque[_Segment | _Flow | _Brake] = deque()
        self._bound = tracking_error_bound(params)
        self._flow = flow_limits(params, axes)
        self.axes = axes
        self._memo: tuple[float, tuple[np.ndarray, np.ndarray]] | None = None  # the last reference evaluated

    @property
    def position(self) -> np.ndarray:
        """Position (m), a copy."""
        return self._p.copy()

    @property
    def estimate(self) -> np.ndarray:
        """The position the autopilot believes (m): the truth plus the last step's estimation error."""
        return self._p + self._offset

    @property
    def velocity(self) -> np.ndarray:
        """Velocity (m/s), a copy."""
        return self._v.copy()

    @property
    def acceleration(self) -> np.ndarray:
        """True acceleration during the last step, commanded plus disturbance (m/s²), a copy."""
        return self._a.copy()

    @property
    def time(self) -> float:
        """The simulated clock (s)."""
        return self._t

    @property
    def odometry(self) -> float:
        """True path length flown so far (m)."""
        return self._odometry

    @property
    def phase(self) -> Phase:
        """The current flight phase."""
        return self._phase

    @property
    def reference(self) -> np.ndarray:
        """Where the reference point is now (the vehicle is within `tracking_error_bound` of it, plus the
        estimation error: `estimate_gain`)."""
        return self._reference(self._t)[0].copy()

    @property
    def target(self) -> np.ndarray:
        """The last reference accepted (where the last move ends)."""
        return (self._segments[-1].end if self._segments else self._anchor).copy()

    @property
    def rest(self) -> np.ndarray:
        """Where the reference point comes to rest if no move follows: the last reference, or beyond it by the
        braking distance of a move that ends moving (`fly_through`)."""
        return (self._segments[-1].rest if self._segments else self._anchor).copy()

    @property
    def busy(self) -> bool:
        """True while the reference point is still in a move or has moves queued (not while it brakes after a
        move that ended moving)."""
        return bool(self._segments) and self._segments[-1].t_end > self._t + _SAME_TIME

    @property
    def move_end(self) -> float:
        """When the last move queued ends (s; now when none is): `busy` until then."""
        return max(self._segments[-1].t_end, self._t) if self._segments else self._t

    @property
    def rest_time(self) -> float:
        """When the reference point comes to rest if no move follows (s): the last move's end, or the end of
        its braking (`fly_through`, `halt`)."""
        return max(self._segments[-1].t_rest, self._t) if self._segments else self._t

    def reference_state(self, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The reference point's position (m) and velocity (m/s) at time `t` (default now; a later time: if no
        move is added before then), copies. `halt` brakes from its state now."""
        pos, vel = self._reference(self._t if t is None else float(t))
        return pos.copy(), vel.copy()

    def takeoff(self) -> None:
        """Climb vertically to ``takeoff_height`` at ``climb_rate``; the phase is ``flying`` at the top."""
        if self._phase not in (Phase.GROUNDED, Phase.LANDED):
            raise InvalidArgument(f"takeoff() needs the vehicle grounded or landed, it is {self._phase}")
        top = self._p + np.array([0.0, 0.0, self.params.takeoff_height])
        self._plan(top, self.params.climb_rate)
        self._phase = Phase.TAKING_OFF

    def land(self, margin: float = 0.0) -> None:
        """After the queued moves (and the braking of one that ended moving), descend vertically at
        ``land_rate``; ``landed`` on touching the ground. `margin` (m) is how far the height estimate may err:
        the descent aims that much further down."""
        if self._phase != Phase.FLYING:
            raise InvalidArgument(f"land() needs the vehicle flying, it is {self._phase}")
        below = self.rest
        below[2] = -(self._bound + margin + _TOUCHDOWN_MARGIN)  # aim below the ground: touch-down is certain
        self._plan(below, self.params.land_rate)
        self._phase = Phase.LANDING

    def halt(self) -> np.ndarray:
        """Abandon the queued moves (a climb included): the reference point brakes to rest at ``plan_accel``
        along its line from where it is, and the vehicle hovers there (phase ``flying``). Returns that point."""
        if self._phase not in (Phase.TAKING_OFF, Phase.FLYING):
            raise InvalidArgument(f"halt() needs the vehicle taking off or flying, it is {self._phase}")
        pos, vel = self._reference(self._t)
        pos, vel = pos.copy(), vel.copy()
        self._anchor = pos
        self._phase = Phase.FLYING
        self._memo = None
        return _brake(self._segments, self._t, pos, vel, self.params.plan_accel)

    def step(self, dt: float, reference: ArrayLike | None = None,
             wind: ArrayLike | None = None, offset: ArrayLike | None = None) -> np.ndarray:
        """Advance the clock by `dt` and return the new (true) position.

        Parameters
        ----------
        dt : float
            Step length (s), at most ``params.sim_dt``.
        reference : array_like of 3 floats, optional
            The reference position (a cell centre, m). Used only while flying; a reference different from
            `target` starts a move there (after the queued ones). None keeps the current one.
        wind : array_like of 3 floats, optional
            Wind velocity (m/s); it pushes the vehicle with ``drag * wind`` while airborne.
        offset : array_like of 3 floats, optional
            The estimation error (estimate minus truth, m) the autopilot flies on during this step; it should
            change by at most ``estimate_slew * dt`` a step for the guarantees to hold. None keeps the last.
        """
        dt = _positive("dt", dt, "give the step in seconds")
        if dt > self.params.sim_dt:
            raise InvalidArgument(f"dt={dt} is longer than sim_dt={self.params.sim_dt}: take smaller steps")
        gust = np.zeros(3) if wind is None else _vector("wind", wind)
        if offset is not None:
            self._offset = _vector("offset", offset)
        if reference is not None:
            ref = _vector("reference", reference)
            if self._phase == Phase.FLYING and np.linalg.norm(ref - self.target) > _SAME_REFERENCE:
                self._plan(ref, None)
        if self._phase in (Phase.GROUNDED, Phase.LANDED):
            self._t += dt
            return self.position
        self._integrate(dt, gust)
        return self.position

    def fly_through(self, end: ArrayLike, velocity: ArrayLike) -> None:
        """Move the reference point to `end` (m), reaching it at `velocity` (m/s) exactly one control period
        from now, each axis within `flow_limits` (`flow_profile`).

        Given at the end of a move made by `fly_through` (within a microsecond), it continues that move from
        its end and velocity; otherwise it starts from rest, after the queued moves and any braking. Only while
        flying; raises `InvalidArgument` when the profile does not exist or moves more than `axes` axes.
        """
        if self._phase != Phase.FLYING:
            raise InvalidArgument(f"fly_through() needs the vehicle flying, it is {self._phase}")
        end, exit_ = _vector("end", end), _vector("velocity", velocity)
        last = self._segments[-1] if self._segments else None
        if isinstance(last, _Flow) and self._t <= last.t_end + _SAME_TIME:
            start, speed, start_time = last.end, last.exit, last.t_end
        else:
            start, speed = self.rest, np.zeros(3)
            start_time = max(self._t, last.t_rest) if last is not None else self._t
        moving = int(np.count_nonzero((np.abs(end - start) > _SAME_REFERENCE) | (speed != 0) | (exit_ != 0)))
        if moving > self.axes:
            raise InvalidArgument(f"fly_through() moves {moving} axes, the vehicle was made for axes={self.axes}")
        accel, top = self._flow
        self._segments.append(_Flow(start, speed, end, exit_, start_time, self.params.control_period, accel, top))
        self._memo = None

    def _plan(self, end: np.ndarray, speed_limit: float | None) -> None:
        last = self._segments[-1] if self._segments else None
        start_time = max(self._t, last.t_rest) if last is not None else self._t
        speed = _speed_limit(self.params, speed_limit)
        self._segments.append(_Segment(self.rest, end, start_time, speed, self.params.plan_accel))
        self._memo = None

    def _reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The reference's position and velocity at `t` (read-only; a step asks for the same time thrice)."""
        if self._memo is not None and self._memo[0] == t:
            return self._memo[1]
        pos, vel = self._anchor, np.zeros(3)
        for seg in self._segments:
            if t < seg.t0:
                break
            pos, vel = seg.state(t)
        self._memo = (t, (pos, vel))
        return pos, vel

    def _integrate(self, dt: float, gust: np.ndarray) -> None:
        p, v, par = self._p, self._v, self.params
        r, v_r = self._reference(self._t)
        _, v_r_next = self._reference(self._t + dt)
        w = par.bandwidth
        limit = par.command_limit
        cmd = (v_r_next - v_r) / dt - w * w * (p + self._offset - r) - 2 * w * (v - v_r)
        cmd = _limit(cmd, limit)
        v_cmd = v + cmd * dt
        top = par.max_speed - par.max_disturbance * dt  # the gust may add this much in a step
        if _norm(v_cmd) > top:  # speed governor: inactive within the declared envelope
            cmd = _limit((_limit(v_cmd, top) - v) / dt, limit)
        acc = cmd + par.drag * gust
        p_new = p + v * dt + acc * (dt * dt / 2)
        v_new = v + acc * dt
        self._t += dt
        if p_new[2] <= 0:  # ground contact
            p_new[2] = 0.0
            if self._phase == Phase.LANDING:
                v_new[:] = 0.0
                self._phase = Phase.LANDED
                self._segments.clear()
            else:
                v_new[2] = max(v_new[2], 0.0)
        self._odometry += _norm(p_new - p)
        self._p, self._v, self._a = p_new, v_new, acc
        while self._segments and (self._segments[0].t_rest <= self._t or
                                  (len(self._segments) > 1 and self._segments[1].t0 <= self._t)):
            self._anchor = self._segments.popleft().rest
            self._memo = None
        if self._phase == Phase.LANDED:
            self._anchor = p_new.copy()
            self._memo = None
        elif self._phase == Phase.TAKING_OFF and not self._segments:
            self._phase = Phase.FLYING


def _limit(vec: np.ndarray, norm: float) -> np.ndarray:
    n = _norm(vec)
    return vec * (norm / n) if n > norm else vec


def _norm(vec: np.ndarray) -> float:
    """The Euclidean norm of a 3-vector (a fraction of `np.linalg.norm`'s overhead)."""
    return math.sqrt(float(vec @ vec))
