"""The RotorPy vehicle port: a rigid-body quadrotor (RotorPy's `Multirotor`: motor dynamics, rotor and frame
drag, wind) tracking the BP moves with RotorPy's `SE3Control`, flown on its autopilot's position estimate.

Each UAV action becomes the same reference trajectory the point mass flies: a straight, rest-to-rest,
time-optimal move of the reference point (`VehicleParams.plan_speed`, ``plan_accel``), handed to the SE(3)
controller as position, velocity and acceleration feedforward with the yaw held, at RotorPy's physics step
(`PHYSICS_DT`). The controller sees the truth's velocity and attitude (its inertial sensors) and the
*estimate* of the position; the estimator's corrections reach it eased in at ``estimate_slew``, as for
`SimVehicle`. The wind (`WindGusts`) enters RotorPy's aerodynamics as the air's velocity. Every physics step
is one `Samples` row of RotorPy's own state (its acceleration the velocity's change over the step, except a
step that ends on the ground, whose change is the ground's reaction: 0 there).

No closed form bounds this loop's tracking error: `benchmarks/rotorpy_tracking.py` measures it for each
airframe over a sweep of moves, gusts and constant winds, and `MEASURED` keeps the result with its margin.
The preflight proves the flight with that bound only when the flight is inside the sweep (`rotorpy_envelope`'s
facts); the monitor fails safe when a flight leaves it.

RotorPy is an optional extra (``pip install 'bpverify[rotorpy]'``); it is imported when a port is built.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from bpverify.errors import BPError, InvalidArgument

from ..runtime.estimator import PoseEstimator
from ..runtime.sensors import WindGusts
from .envelope import AIRFRAMES, Envelope
from .pointmass import VehicleParams, _brake, _Segment
from .port import Phase, Samples

__all__ = ["MEASURED", "PHYSICS_DT", "Airframe", "Sweep", "RotorPyVehicle", "airframe", "require_rotorpy",
           "rotorpy_envelope", "se3_error_loop"]

PHYSICS_DT = 0.01  # s: RotorPy's step (its examples' and simulate()'s rate)
_TOUCHDOWN_MARGIN = 0.02  # m the landing reference goes below the ground beyond the tracking bound
_ON_GROUND = 0.001  # m: RotorPy's own ground test (Multirotor._on_ground)
_SAME_REFERENCE = 1e-9
AIRBORNE = (Phase.TAKING_OFF, Phase.FLYING, Phase.LANDING)


@dataclass(frozen=True)
class Sweep:
    """One cell of the tracking sweep: the moves of a `dims`-D world of `cell` m cells (and its take-off), with
    reference profiles up to ``plan_speed`` (m/s) and ``plan_accel`` (m/s²) in winds up to ``wind`` (m/s); the
    largest true distance from the reference point found (``tracking``, m) and the true vehicle's top speed and
    acceleration (m/s, m/s²)."""

    dims: int
    cell: float
    plan_speed: float
    plan_accel: float
    wind: float
    tracking: float
    top_speed: float
    top_accel: float


@dataclass(frozen=True)
class Airframe:
    """One of RotorPy's stock airframes and what `benchmarks/rotorpy_tracking.py` measured of it.

    ``extent`` (m) is the ball around the centre of mass that holds the arms and rotors (the UAV's radius must be
    at least that); ``rated`` the `VehicleParams` keywords ``bpverify run --vehicle rotorpy`` flies it with by
    default (its profile and declared gust inside the sweep); ``sweeps`` the measured cells; ``margin`` what the
    bound and the limits add to the measured largest.
    """

    name: str
    module: str
    extent: float
    rated: dict
    sweeps: tuple[Sweep, ...]
    margin: float = 1.25

    def covering(self, dims: int, cell: float, plan_speed: float, plan_accel: float, wind: float
                 ) -> tuple[Sweep, Sweep] | None:
        """The smallest swept cell of this world's moves whose profile and wind cover these, and the largest
        measured at or below it (the bound is that times the margin); None when the sweep covers no such flight."""
        same = [c for c in self.sweeps if c.dims == dims and abs(c.cell - cell) < 1e-9]
        covering = [c for c in same if plan_speed <= c.plan_speed + 1e-9 and plan_accel <= c.plan_accel + 1e-9
                    and wind <= c.wind + 1e-9]
        if not covering:
            return None
        top = min(covering, key=lambda c: (c.plan_speed, c.plan_accel, c.wind))
        below = [c for c in same if c.plan_speed <= top.plan_speed + 1e-9 and c.plan_accel <= top.plan_accel + 1e-9
                 and c.wind <= top.wind + 1e-9]
        worst = replace(top, tracking=max(c.tracking for c in below), top_speed=max(c.top_speed for c in below),
                        top_accel=max(c.top_accel for c in below))
        return top, worst


# Measured by `PYTHONPATH=. nice python benchmarks/rotorpy_tracking.py --jobs 2` (docs/ROTORPY.md): per world
# kind, profile and wind, the largest at or below that wind (calm flights, steady winds from 8 directions, gusts).
_HUMMINGBIRD = (
    Sweep(2, 1.0, 1.8, 2.0, 0.0, 0.0754, 1.695, 2.898),
    Sweep(2, 1.0, 1.8, 2.0, 0.5, 0.0991, 1.701, 2.95),
    Sweep(2, 1.0, 1.8, 2.0, 1.0, 0.1398, 1.707, 3.035),
    Sweep(2, 1.0, 1.8, 2.0, 2.0, 0.2295, 1.734, 3.788),
    Sweep(3, 1.5, 2.3, 3.5, 0.0, 0.1353, 2.432, 5.041),
    Sweep(3, 1.5, 2.3, 3.5, 0.5, 0.1581, 2.432, 5.177),
    Sweep(3, 1.5, 2.3, 3.5, 1.0, 0.2028, 2.437, 5.318),
    Sweep(3, 1.5, 2.3, 3.5, 2.0, 1.1086, 4.938, 45.152),  # a descending body diagonal in 2 m/s: control lost
)
_CRAZYFLIE = (
    Sweep(2, 1.0, 1.8, 2.0, 0.0, 0.1351, 1.919, 3.95),
    Sweep(2, 1.0, 1.8, 2.0, 0.5, 0.1437, 1.919, 3.952),
    Sweep(2, 1.0, 1.8, 2.0, 1.0, 0.1624, 1.919, 3.954),
    Sweep(2, 1.0, 1.8, 2.0, 2.0, 0.2, 1.919, 3.957),
    Sweep(3, 1.5, 2.3, 3.5, 0.0, 0.2464, 2.792, 6.532),
    Sweep(3, 1.5, 2.3, 3.5, 0.5, 0.2551, 2.792, 6.533),
    Sweep(3, 1.5, 2.3, 3.5, 1.0, 0.2747, 2.792, 6.558),
    Sweep(3, 1.5, 2.3, 3.5, 2.0, 0.3139, 2.792, 6.608),
)
# The ratings: profiles inside the sweep that fit the shipped worlds' moves in a 2 s period, gusts up to 0.5 m/s,
# and a radius that holds the airframe (the Hummingbird's 0.27 m arms and rotors: 0.28 m leaves the 1 m cells
# room for its bound and 0.1 m GPS noise; the point mass's 0.3 m does not).
MEASURED: dict[str, Airframe] = {
    "hummingbird": Airframe("hummingbird", "rotorpy.vehicles.hummingbird_params", extent=0.27,
                            rated={2: dict(max_speed=2.0, max_accel=2.6, max_gust=0.5, radius=0.28),
                                   3: dict(max_speed=2.5, max_accel=4.4, max_gust=0.5)},
                            sweeps=_HUMMINGBIRD),
    "crazyflie": Airframe("crazyflie", "rotorpy.vehicles.crazyflie_params", extent=0.066,
                          rated={2: dict(max_speed=2.0, max_accel=2.6, max_gust=0.5, radius=0.1),
                                 3: dict(max_speed=2.5, max_accel=4.4, max_gust=0.5, radius=0.1)},
                          sweeps=_CRAZYFLIE),
}


def airframe(name: str) -> Airframe:
    """The measured `Airframe` called `name` (``hummingbird`` or ``crazyflie``)."""
    if name not in MEASURED:
        raise InvalidArgument(f"airframe must be one of {', '.join(AIRFRAMES)}, got airframe={name!r}")
    return MEASURED[name]


def require_rotorpy() -> tuple[type, type]:
    """Import RotorPy's `Multirotor` and `SE3Control`, or raise `BPError` naming the extra."""
    try:
        from rotorpy.controllers.quadrotor_control import SE3Control
        from rotorpy.vehicles.multirotor import Multirotor
    except ImportError as exc:
        raise BPError(f"the RotorPy vehicle needs the optional 'rotorpy' extra: pip install 'bpverify[rotorpy]' "
                      f"(or pip install rotorpy); importing it failed: {exc}") from None
    return Multirotor, SE3Control


def _quad_params(frame: Airframe) -> dict:
    require_rotorpy()
    import importlib

    return importlib.import_module(frame.module).quad_params


@functools.lru_cache(maxsize=8)
def se3_error_loop(kp: float, kd: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The linear part of `SE3Control`'s position loop along one axis, ``e'' = -kp (e + o) - kd e'`` for the
    error ``e`` driven by the estimation error ``o``, discretised exactly for `o` held over a step of `dt`:
    ``x' = A x + b o`` with ``x = (e, e')`` (read-only)."""
    from scipy.linalg import expm

    m = np.zeros((3, 3))
    m[:2, :2] = [[0.0, 1.0], [-kp, -kd]]
    m[1, 2] = -kp
    ez = expm(m * dt)
    step, b = ez[:2, :2].copy(), ez[:2, 2].copy()
    step.setflags(write=False)
    b.setflags(write=False)
    return step, b


@functools.lru_cache(maxsize=8)
def _estimate_gain(kp: float, kd: float, dt: float) -> float:
    """L1 norm of the impulse response from the estimation error to the true position error of the linear
    loop (the total variation of its step response): how much of an estimation error bounded by E reaches
    the truth."""
    step, b = se3_error_loop(kp, kd, dt)
    # o is a held step input; the response to its increments: sum |e_k - e_{k-1}| of the step response
    x, prev, total = np.zeros(2), 0.0, 0.0
    for _ in range(100_000):
        x = step @ x + b
        total += abs(x[0] - prev)
        if abs(x[0] - prev) < 1e-15 and abs(x[0] + 1) < 1e-12:
            break
        prev = x[0]
    return total * (1 + 1e-9)


# SE3Control's stock position gains (rotorpy.controllers.quadrotor_control.SE3Control.__init__)
_KP = (6.5, 6.5, 15.0)
_KD = (4.0, 4.0, 9.0)


def rotorpy_envelope(vp: VehicleParams, name: str, cell_size: float, dims: int) -> Envelope:
    """The `Envelope` of RotorPy airframe `name` flying `vp`'s reference profile in gusts up to ``vp.max_gust``
    in a `dims`-D world of `cell_size` m cells: the measured bound of the sweep cell that covers the flight, and
    the facts that it is inside the sweep."""
    frame = airframe(name)
    gain = max(_estimate_gain(kp, kd, PHYSICS_DT) for kp, kd in zip(_KP, _KD, strict=True))
    found = frame.covering(dims, cell_size, vp.plan_speed, vp.plan_accel, vp.max_gust)
    flight = (f"this flight's moves ({dims}D, {cell_size:g} m cells), profile {vp.plan_speed:.4g} m/s, "
              f"{vp.plan_accel:.4g} m/s², gusts up to {vp.max_gust:g} m/s")
    if found is None:
        swept = "; ".join(f"{c.dims}D {c.cell:g} m cells, {c.plan_speed:g} m/s, {c.plan_accel:g} m/s², {c.wind:g} m/s"
                          for c in frame.sweeps)
        facts = [("tracking-bound-measured", False, f"outside the sweep: {flight}; the {name} was measured at "
                                                    f"{swept or 'nothing yet'} (benchmarks/rotorpy_tracking.py)")]
        bound, speed, accel = math.inf, math.inf, math.inf
    else:
        cell, worst = found
        bound, speed, accel = (x * frame.margin for x in (worst.tracking, worst.top_speed, worst.top_accel))
        facts = [("tracking-bound-measured", True,
                  f"proved by measurement: {flight} lie in the sweep's cell up to {cell.plan_speed:g} m/s, "
                  f"{cell.plan_accel:g} m/s², {cell.wind:g} m/s, where the {name} kept within {worst.tracking:.4f} m "
                  f"of its reference (bound {bound:.4f} m with the margin {frame.margin:g})")]
    fits = frame.extent <= vp.radius
    facts.append(("airframe-in-radius", fits, f"{'proved' if fits else 'too small'}: the {name}'s arms and rotors "
                                              f"reach {frame.extent:g} m from its centre, the UAV's radius is "
                                              f"{vp.radius:g} m"))
    steps = vp.sim_dt / PHYSICS_DT
    whole = abs(steps - round(steps)) < 1e-9
    facts.append(("physics-step", whole, f"{'proved' if whole else 'no'}: sim_dt {vp.sim_dt:g} s is "
                                         f"{'a' if whole else 'not a'} whole number of RotorPy's {PHYSICS_DT:g} s "
                                         f"steps"))
    return Envelope("rotorpy", bound, gain, speed, accel, PHYSICS_DT, tuple(facts),
                    source=f"measured for RotorPy's {name} (benchmarks/rotorpy_tracking.py), margin {frame.margin:g}")


class _Reference:
    """The reference point: rest-to-rest moves queued in order (the point mass's, `_Segment`)."""

    def __init__(self, position: np.ndarray, speed: float, accel: float):
        self.anchor = position.copy()
        self.segments: deque[_Segment] = deque()
        self.speed, self.accel = speed, accel

    @property
    def target(self) -> np.ndarray:
        return (self.segments[-1].end if self.segments else self.anchor).copy()

    def plan(self, end: np.ndarray, t: float, speed_limit: float | None = None) -> None:
        start = max(t, self.segments[-1].t_end if self.segments else t)
        speed = self.speed if speed_limit is None else min(self.speed, speed_limit)
        self.segments.append(_Segment(self.target, end, start, speed, self.accel))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        pos, vel = self.anchor, np.zeros(3)
        for seg in self.segments:
            if t < seg.t0:
                break
            pos, vel = seg.state(t)
        return pos, vel

    def busy(self, t: float) -> bool:
        return bool(self.segments) and self.segments[-1].t_end > t

    def halt(self, t: float) -> np.ndarray:
        """Brake to rest from the reference's state at `t`, dropping the queued moves; where it rests."""
        pos, vel = self.at(t)
        self.anchor = pos.copy()
        return _brake(self.segments, t, pos, vel, self.accel)

    def retire(self, t: float) -> None:
        while self.segments and self.segments[0].t_end <= t:
            self.anchor = self.segments.popleft().end


class RotorPyVehicle:
    """The RotorPy vehicle port (`VehiclePort`): RotorPy's multirotor and SE(3) controller, flown on a
    `PoseEstimator`'s estimate, in `WindGusts`.

    The tracking monitor is `SimVehicle`'s: the offset of the estimate from the reference, less the
    estimation error the autopilot flies on and the linear loop's known response to it (`se3_error_loop`),
    must stay within the measured bound; beyond it the port raises a ``tracking`` alarm.

    Parameters
    ----------
    params : VehicleParams
        The reference profile, take-off and landing, the mission's step ``sim_dt`` (a whole number of
        `PHYSICS_DT`), ``estimate_slew``.
    airframe : str
        ``hummingbird`` (RotorPy's default, 0.5 kg) or ``crazyflie`` (30 g).
    position : array_like
        Start position on the ground (m).
    estimator : PoseEstimator
    wind : WindGusts, optional
    cell_size, dims : float, int
        The world's cells (m) and dimensions: the sweep cell the tracking bound is read from.
    """

    def __init__(self, params: VehicleParams, airframe: str, position: Sequence[float], estimator: PoseEstimator,
                 wind: WindGusts | None = None, cell_size: float = 1.0, dims: int = 2):
        multirotor, se3 = require_rotorpy()
        self.params = params
        self.envelope = rotorpy_envelope(params, airframe, cell_size, dims)
        bad = [detail for name, ok, detail in self.envelope.facts if not ok and name == "physics-step"]
        if bad:
            raise InvalidArgument(bad[0])
        self.substeps = round(params.sim_dt / PHYSICS_DT)
        quad = _quad_params(MEASURED[airframe])
        hover = math.sqrt(quad["mass"] * 9.81 / (quad["num_rotors"] * quad["k_eta"]))
        p = np.array(position, dtype=np.float64)
        self._state = {"x": p.copy(), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]), "w": np.zeros(3),
                       "wind": np.zeros(3), "rotor_speeds": np.full(quad["num_rotors"], hover)}
        self._multirotor = multirotor(quad, self._state, control_abstraction="cmd_motor_speeds", aero=True,
                                      enable_ground=True)
        self._controller = se3(quad)
        if not (np.allclose(self._controller.kp_pos, _KP) and np.allclose(self._controller.kd_pos, _KD)):
            raise BPError(f"this RotorPy's SE3Control gains (kp_pos {self._controller.kp_pos}, kd_pos "
                          f"{self._controller.kd_pos}) are not the ones the tracking bound was measured with "
                          f"({_KP}, {_KD}): run benchmarks/rotorpy_tracking.py again")
        self.estimator, self.wind = estimator, wind
        self.bound = self.envelope.tracking_error
        self._reference = _Reference(p, params.plan_speed, params.plan_accel)
        self._t = 0.0
        self._phase = Phase.GROUNDED
        self._odometry = 0.0
        self._pending: np.ndarray | None = None
        self._offset = estimator.error.copy()
        self._loops = [se3_error_loop(kp, kd, PHYSICS_DT) for kp, kd in zip(_KP, _KD, strict=True)]
        self._response = np.zeros((2, 3))
        self._next_fix = 0.0
        self._tracking_alarm = False
        self.worst_tracking = 0.0  # the largest monitored tracking error so far (m)

    @property
    def time(self) -> float:
        return self._t

    @property
    def phase(self) -> Phase:
        return self._phase

    @property
    def busy(self) -> bool:
        return self._reference.busy(self._t)

    @property
    def odometry(self) -> float:
        return self._odometry

    @property
    def state(self) -> dict:
        """RotorPy's state of the vehicle (x, v, q, w, wind, rotor_speeds), copies."""
        return {k: np.array(v, copy=True) for k, v in self._state.items()}

    def reference(self) -> np.ndarray:
        """Where the reference point is now (m)."""
        return self._reference.at(self._t)[0].copy()

    def truth(self) -> np.ndarray:
        return np.array(self._state["x"], dtype=np.float64)

    def estimate(self) -> np.ndarray:
        return self.truth() + self._offset

    def takeoff(self) -> None:
        if self._phase not in (Phase.GROUNDED, Phase.LANDED):
            raise InvalidArgument(f"takeoff() needs the vehicle grounded or landed, it is {self._phase}")
        top = self.truth() + np.array([0.0, 0.0, self.params.takeoff_height])
        self._reference.anchor = self.truth()
        self._reference.plan(top, self._t, self.params.climb_rate)
        self._phase = Phase.TAKING_OFF

    def land(self) -> None:
        if self._phase != Phase.FLYING:
            raise InvalidArgument(f"land() needs the vehicle flying, it is {self._phase}")
        below = self._reference.target
        below[2] = -(self.bound + self.estimator.allowance + _TOUCHDOWN_MARGIN)
        self._reference.plan(below, self._t, self.params.land_rate)
        self._phase = Phase.LANDING

    @property
    def move_end(self) -> float:
        segs = self._reference.segments
        return max(segs[-1].t_end, self._t) if segs else self._t

    rest_time = move_end  # rest to rest (and a halt's brake): at rest when the last move ends

    def reference_state(self, t: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The reference's position (m) and velocity (m/s) at `t` (default now; later: if no move is added)."""
        pos, vel = self._reference.at(self._t if t is None else float(t))
        return pos.copy(), vel.copy()

    def halt(self) -> np.ndarray:
        """Brake the reference to rest along its line from where it is (a climb too) and hover there; returns
        that point."""
        if self._phase not in (Phase.TAKING_OFF, Phase.FLYING):
            raise InvalidArgument(f"halt() needs the vehicle taking off or flying, it is {self._phase}")
        self._pending = None
        self._phase = Phase.FLYING
        return self._reference.halt(self._t)

    def goto(self, reference: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Track `reference` (m) from the next step on, rest to rest: the measured envelope covers only those
        moves, so a `velocity` is refused."""
        if velocity is not None:
            raise InvalidArgument("RotorPy flies rest to rest only: its tracking bound was measured for those "
                                  "moves (docs/ROTORPY.md)")
        self._pending = np.asarray(reference, dtype=np.float64)

    def advance(self, n: int) -> Samples:
        """Let `n` steps of ``sim_dt`` pass: ``n * substeps`` RotorPy steps, one row each."""
        m = n * self.substeps
        dt, est, ref = PHYSICS_DT, self.estimator, self._reference
        slew = self.params.estimate_slew * dt
        ts, airborne = np.empty(m), np.empty(m, dtype=bool)
        truth, estimate, velocity, acceleration = (np.empty((m, 3)) for _ in range(4))
        alarms: list[tuple[float, str, str]] = []
        notices: list[tuple[float, str, str]] = []
        offset, response = self._offset, self._response
        for j in range(m):
            gap = est.error - offset
            norm = math.sqrt(float(gap @ gap))
            if norm > 0:
                offset = offset + (gap if norm <= slew else gap * (slew / norm))
            wind = np.zeros(3) if self.wind is None else self.wind.step(dt)
            if self._phase == Phase.FLYING and self._pending is not None:
                if np.linalg.norm(self._pending - ref.target) > _SAME_REFERENCE:
                    ref.plan(self._pending, self._t)
                self._pending = None
            v_old = np.array(self._state["v"], dtype=np.float64)
            x_old = self.truth()
            if self._phase in AIRBORNE:
                self._fly(dt, offset, wind)
                response = np.stack([loop[0] @ response[:, k] + loop[1] * offset[k]
                                     for k, loop in enumerate(self._loops)], axis=1)
            else:
                response = np.zeros((2, 3))
            self._t += dt
            x = self.truth()
            if self._phase == Phase.LANDING and x[2] <= _ON_GROUND:
                self._phase = Phase.LANDED
                ref.segments.clear()
                ref.anchor = x.copy()
                self._state["v"] = np.zeros(3)
                self._state["w"] = np.zeros(3)
            ref.retire(self._t)
            if self._phase == Phase.TAKING_OFF and not ref.segments:
                self._phase = Phase.FLYING
            self._odometry += float(np.linalg.norm(x - x_old))
            v_new = np.array(self._state["v"], dtype=np.float64)
            if self._phase in (Phase.TAKING_OFF, Phase.FLYING):
                r = ref.at(self._t)[0]
                err = float(np.linalg.norm(x - r - response[0]))
                self.worst_tracking = max(self.worst_tracking, err)
                if err > self.bound + 1e-9 and not self._tracking_alarm:
                    self._tracking_alarm = True
                    alarms.append((self._t, "tracking",
                                   f"tracking error {err:.4f} m (the estimate's offset from the reference less the "
                                   f"response to its corrections) exceeds the {self.envelope.model} vehicle's "
                                   f"measured bound {self.bound:.4f} m (wind beyond the {self.params.max_gust:g} m/s "
                                   f"it was measured in?)"))
            if self._t >= self._next_fix - 1e-9:
                self._next_fix += est.interval
                report = est.update(self._t, x, self._phase in AIRBORNE)
                if report is not None:
                    (alarms if report[1] else notices).append((self._t, "gps", report[0]))
            ts[j], truth[j], estimate[j], airborne[j] = self._t, x, x + offset, self._phase in AIRBORNE
            # a step that ends on the ground: its velocity change is the ground's reaction (touch-down), not
            # the vehicle's own acceleration, which the row reports
            velocity[j], acceleration[j] = v_new, (v_new - v_old) / dt if x[2] > _ON_GROUND else np.zeros(3)
        self._offset, self._response = offset, response
        return Samples(ts, truth, estimate, airborne, velocity, acceleration, alarms, notices)

    def _fly(self, dt: float, offset: np.ndarray, wind: np.ndarray) -> None:
        """One RotorPy step: the SE(3) controller on the estimate, then the multirotor's dynamics."""
        r, v_r = self._reference.at(self._t)
        _, v_next = self._reference.at(self._t + dt)
        flat = {"x": r, "x_dot": v_r, "x_ddot": (v_next - v_r) / dt, "x_dddot": np.zeros(3),
                "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0}
        s = self._state
        seen = {"x": s["x"] + offset, "v": s["v"], "q": s["q"], "w": s["w"]}
        control = self._controller.update(self._t, seen, flat)
        s["wind"] = wind
        self._state = self._multirotor.step(s, control, dt)
