"""The navigation adapter: a `NavPlan`'s world in metres, the simulated vehicle, and the world's events.

Geometry: cell ``(i, j[, k])`` covers ``[i c, (i+1) c) x [j c, (j+1) c) [x [k c, (k+1) c)]``, c the cell
size; a 2D world is flown at the take-off height, its static obstacles are infinitely tall and its
dynamic obstacles are balls at that height (the planar lidar sees their equator, as it sees cylinders).
A UAV action names the reference the vehicle tracks for one control period: the centre of the cell it
names (``takeoff``: climb at the start cell; ``move(c, n)``: the centre of n; ``hover(c)``: stay;
``land(c)``: descend).

Dynamic obstacles (`ObstacleTrack`) are `MovingObstacle`s that take one step of their route per control
period, from cell centre to cell centre, as the environment b-threads say: a patrol along its cyclic
route, a roamer along a seeded random walk in its region (staying allowed). At the end of a period the
cell each one is in becomes ``obstacle(k, cell)``.

The vehicle (`SimVehicle`) is `Vehicle` driven by the autopilot's *estimate* of its position: GPS and
barometer fixes (`PoseEstimator`) are blended into the estimate at `gps_rate`, and the vehicle tracks
its reference in that estimate, so the true position is the simulated one less the estimation error.
A fix whose innovation is implausibly large (a GPS jump) is rejected and raises an alarm.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from bpverify.errors import InvalidArgument

from ..events import Event
from .obstacles import MovingObstacle
from .sensors import GPS, Barometer, WindGusts
from .vehicle import Phase, Vehicle, VehicleParams, tracking_error_bound

__all__ = ["UAV_ACTIONS", "NavWorld", "ObstacleTrack", "PoseEstimator", "Samples", "SimVehicle", "VehiclePort",
           "describe_event", "estimation_allowance", "fmt_cell"]

Cell = tuple[int, ...]
UAV_ACTIONS = frozenset({"takeoff", "move", "hover", "land"})
AIRBORNE = (Phase.TAKING_OFF, Phase.FLYING, Phase.LANDING)


def fmt_cell(c: Sequence[int]) -> str:
    """A cell as event strings write it: ``(5,4)``."""
    return "(" + ",".join(str(int(x)) for x in c) + ")"


class NavWorld:
    """A `NavPlan`'s world in metres, for a vehicle flying 2D worlds at ``altitude``.

    Parameters
    ----------
    plan : nav_bthreads.plan.NavPlan
    altitude : float
        Height (m) of a 2D world's cell centres: the vehicle's take-off height.
    """

    def __init__(self, plan, altitude: float):
        self.plan = plan
        grid = plan.world.grid
        self.dims = grid.dims
        self.cell_size = grid.cell_size
        self.shape = grid.shape
        self.occupied = grid.occupied
        self.hidden = frozenset(plan.hidden)
        self.altitude = float(altitude)
        self._tree, self._boxes = self._boundary()
        self._near: dict[Cell, np.ndarray] = {}

    def centre(self, cell: Sequence[int]) -> np.ndarray:
        """The centre of `cell` (m), shape (3,); a 2D cell's centre is at ``altitude``."""
        xyz = (np.asarray(cell, dtype=np.float64) + 0.5) * self.cell_size
        return xyz if self.dims == 3 else np.append(xyz, self.altitude)

    def cell_of(self, pos: np.ndarray) -> Cell:
        """The cell containing the point `pos` (m)."""
        return tuple(int(v) for v in np.floor(np.asarray(pos)[: self.dims] / self.cell_size))

    def ground(self, cell: Sequence[int]) -> np.ndarray:
        """The point on the ground below the centre of `cell`."""
        p = self.centre(cell)
        p[2] = 0.0
        return p

    def _boundary(self) -> tuple[cKDTree | None, np.ndarray]:
        """A KD-tree over the occupied cells next to a free one (the only ones a free point can be nearest to)."""
        occ = self.occupied
        free = np.pad(~occ, 1, constant_values=True)
        near = np.zeros_like(occ)
        for delta in np.ndindex(*(3,) * occ.ndim):
            near |= free[tuple(slice(d, d + s) for d, s in zip(delta, occ.shape, strict=True))]
        cells = np.argwhere(occ & near)
        if len(cells) == 0:
            return None, np.zeros((0, self.dims))
        return cKDTree((cells + 0.5) * self.cell_size), cells.astype(np.float64) * self.cell_size

    def _candidates(self, cell: Cell) -> np.ndarray:
        """The corners of the occupied boxes that can be nearest to some point of `cell` (cached)."""
        found = self._near.get(cell)
        if found is None:
            c = self.cell_size
            centre = (np.asarray(cell, dtype=np.float64) + 0.5) * c
            diag = c * math.sqrt(self.dims)
            nearest, _ = self._tree.query(centre)
            found = self._boxes[self._tree.query_ball_point(centre, float(nearest) + diag)]
            self._near[cell] = found
        return found

    def static_clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance (m) from each point (N, 3) to the nearest occupied cell (2D: horizontally), 0 inside one."""
        p = np.asarray(points, dtype=np.float64)[:, : self.dims]
        if self._tree is None:
            return np.full(len(p), np.inf)
        cells = {tuple(int(v) for v in row) for row in np.floor(p / self.cell_size)}
        lo = np.concatenate([self._candidates(cell) for cell in cells])
        c = self.cell_size
        gap = np.maximum(np.maximum(lo[None] - p[:, None], p[:, None] - (lo[None] + c)), 0.0)
        return np.sqrt((gap * gap).sum(axis=2)).min(axis=1)


class ObstacleTrack:
    """Dynamic obstacle `k` of the world, one route step per control period.

    Parameters
    ----------
    k : int
    kind : str
        ``"patrol"`` (cyclic `cells`) or ``"roam"`` (`cells` is its region; the walk is drawn from `rng`).
    cells : sequence of cells
    world : NavWorld
    radius : float
        Body radius (m).
    period : float
        Control period (s).
    steps : int
        Roamers: how many steps of walk to draw.
    rng : numpy.random.Generator
        Roamers: the walk's random choices.
    """

    def __init__(self, k: int, kind: str, cells: Sequence[Cell], world: NavWorld, radius: float, period: float,
                 steps: int = 0, rng: np.random.Generator | None = None):
        self.k, self.kind, self.world, self.period = k, kind, world, float(period)
        self.region = tuple(cells)
        c = world.cell_size
        if kind == "patrol":
            route = list(cells)
            cyclic = len(route) > 1
        elif kind == "roam":
            if rng is None:
                raise InvalidArgument(f"roaming obstacle {k} needs rng to draw its walk")
            route = [cells[0]]
            for _ in range(max(1, steps)):
                options = world.plan.roam_steps(self.region, route[-1])
                route.append(options[int(rng.integers(len(options)))])
            cyclic = False
        else:
            raise InvalidArgument(f"obstacle kind must be 'patrol' or 'roam', got kind={kind!r}")
        self.route = tuple(route)
        self.body = MovingObstacle(route, speed=c / self.period, radius=radius, cell_size=c, cyclic=cyclic,
                                   altitude=world.altitude)
        nodes = route + ([route[0]] if cyclic else [])
        self._centres = np.array([world.centre(n) for n in nodes])
        lengths = np.linalg.norm(np.diff(self._centres, axis=0), axis=1)
        self._lengths = np.where(lengths > 0, lengths, c)
        self._arc = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self._cyclic = cyclic
        self._segments: tuple[tuple[Cell, int], np.ndarray, np.ndarray] | None = None
        self._deviation: tuple[float, float] | None = None  # (t, route time) where it left its route
        self.here: Cell = tuple(route[0])  # the cell the model last heard of
        self.steps = 0  # steps reported to the model

    @property
    def radius(self) -> float:
        return self.body.radius

    def _route_time(self, t: float) -> float:
        """The `MovingObstacle` time at which it is where one step per period puts it at time `t`."""
        if self._deviation is not None and t >= self._deviation[0]:
            return self._deviation[1] + (t - self._deviation[0])
        n = len(self._lengths)
        if n == 0:
            return 0.0
        q = max(t, 0.0) / self.period
        r = math.floor(q)
        u = q - r
        if self._cyclic:
            arc = self._arc[-1] * (r // n) + self._arc[r % n] + u * self._lengths[r % n]
        elif r >= n:
            arc = self._arc[-1]
        else:
            arc = self._arc[r] + u * self._lengths[r]
        return float(arc) / self.body.speed

    def position(self, t: float) -> np.ndarray:
        """Centre of the body at time `t` (m)."""
        return self.body.position(self._route_time(t))

    def positions(self, ts: np.ndarray) -> np.ndarray:
        """Centres at the times `ts` (n,): shape (n, 3); vectorised along the route, as `position` computes."""
        n = len(self._lengths)
        out = np.empty((len(ts), 3))
        off = np.zeros(len(ts), dtype=bool) if self._deviation is None else ts >= self._deviation[0]
        on = ~off
        if n == 0:
            out[on] = self._centres[0]
        elif on.any():
            q = np.maximum(ts[on], 0.0) / self.period
            r = np.floor(q)
            u = q - r
            r = r.astype(np.int64)
            if self._cyclic:
                i = r % n
            else:
                u = np.where(r >= n, 1.0, u)
                i = np.minimum(r, n - 1)
            a = self._centres[i]
            out[on] = a + u[:, None] * (self._centres[i + 1] - a)
        for j in np.flatnonzero(off):
            out[j] = self.position(float(ts[j]))
        return out

    def cell(self, t: float) -> Cell:
        """The cell it is in at time `t`."""
        return tuple(self.body.cell(self._route_time(t)))

    def deviate(self, t: float, towards: Sequence[int]) -> None:
        """A fault: from time `t`, leave the route for the centre of cell `towards` at the route speed."""
        tau = self._route_time(t)
        self.body.deviate(tau, towards)
        self._deviation = (t, tau)

    def options(self) -> tuple[Cell, ...]:
        """Where the model lets it step this round: the next route cell, or a roamer's neighbours."""
        if self.kind == "patrol":
            return (tuple(self.route[(self.steps + 1) % len(self.route)]),)
        return tuple(self.world.plan.roam_steps(self.region, self.here))

    def corridor_excess(self, positions: np.ndarray) -> tuple[float, int]:
        """How far (m) the body strays beyond the cells the model lets it sweep this round, and where.

        The model lets it sweep the box of its cell and the next one; moving from centre to centre its body
        stays inside while its centre is within ``c/2 - radius`` of that segment. Returns the largest
        excess over `positions` (<= 0 while inside) and its index.
        """
        w = self.world.cell_size / 2 - self.radius
        d = self.world.dims
        key = (self.here, self.steps)
        if self._segments is None or self._segments[0] != key:
            a = self.world.centre(self.here)[:d]
            ab = np.array([self.world.centre(n)[:d] - a for n in self.options()])  # (m, d)
            self._segments = (key, a, ab)
        _, a, ab = self._segments
        rel = positions[:, None, :d] - a  # (n, 1, d)
        length2 = (ab * ab).sum(axis=1)
        s = np.clip((rel * ab).sum(axis=2) / np.where(length2 > 0, length2, 1.0), 0.0, 1.0)  # (n, m)
        gap = rel - s[:, :, None] * ab
        best = np.sqrt((gap * gap).sum(axis=2)).min(axis=1)
        i = int(np.argmax(best))
        return float(best[i] - w), i


_RATE = 10.0  # GPS fixes per second
_TIME_CONSTANT = 2.0  # s: how slowly the estimate follows the fixes
_WINDOW = 10  # fixes whose mean innovation the drift gate tests


def estimation_allowance(noise_std: float, dims: int, rate: float = _RATE, time_constant: float = _TIME_CONSTANT
                         ) -> float:
    """A bound (m) on the norm of `PoseEstimator`'s error over `dims` axes: 4 standard deviations of the blend
    of fixes with noise `noise_std` (in steady state; a fault such as a GPS jump is not noise)."""
    a = min(1.0, 1.0 / (rate * time_constant))
    return 4.0 * noise_std * math.sqrt(a / (2 - a)) * math.sqrt(dims)


class PoseEstimator:
    """The autopilot's position estimate: GPS (x, y) and barometer (z) fixes blended at `rate`.

    Each fix moves the estimate by ``alpha = 1 / (rate * time_constant)`` of its innovation (fix minus
    estimate). Two gates watch the innovations: one fix beyond ``6 sigma + 0.1 m`` on some axis (a jump),
    or the mean of the last `window` beyond ``5 sigma / sqrt(window) + 0.05 m`` (a smaller jump, caught
    before the slow blend has absorbed much of it). Then that fix and every later one is rejected (the
    GPS is faulty) and an alarm is raised. The estimation error (estimate minus truth) is kept.

    Parameters
    ----------
    noise_std : float
        Noise of the GPS and of the barometer (m).
    rng : numpy.random.Generator
    jump : (time, offset), optional
        A GPS fault: from `time` every fix is off by `offset` (2 or 3 numbers, m).
    rate, time_constant : float
        Fixes per second; the blend's time constant (s).
    window : int
        Fixes averaged by the drift gate.
    """

    def __init__(self, noise_std: float, rng: np.random.Generator, jump: tuple[float, Sequence[float]] | None = None,
                 rate: float = _RATE, time_constant: float = _TIME_CONSTANT, window: int = _WINDOW):
        if jump is not None:
            off = tuple(float(x) for x in jump[1])
            jump = (float(jump[0]), off + (0.0,) * (3 - len(off)))
        self.gps = GPS(noise_std, jump)
        self.baro = Barometer(noise_std)
        self.noise_std = float(noise_std)
        self.rng = rng
        self.interval = 1.0 / rate
        self.alpha = min(1.0, self.interval / time_constant)
        self.gate = 6.0 * self.noise_std + 0.1
        self.drift_gate = 5.0 * self.noise_std / math.sqrt(window) + 0.05
        self._recent: deque[np.ndarray] = deque(maxlen=window)
        self.error = np.zeros(3)
        self.rejected = False

    def update(self, t: float, truth: np.ndarray) -> str | None:
        """Take a fix at the true position `truth`; the alarm's message if the GPS is found faulty."""
        fix = self.gps.measure(truth, t, self.rng)
        fix[2] = self.baro.measure(truth, self.rng)
        if self.rejected:
            return None
        innovation = fix - (truth + self.error)
        self._recent.append(innovation)
        mean = np.mean(self._recent, axis=0) if len(self._recent) == self._recent.maxlen else np.zeros(3)
        where = f"GPS fix ({', '.join(f'{x:.2f}' for x in fix)})"
        if np.any(np.abs(innovation) > self.gate):
            message = (f"{where} is {np.linalg.norm(innovation):.2f} m from the estimate, beyond the "
                       f"{self.gate:.2f} m gate: a GPS jump")
        elif np.any(np.abs(mean) > self.drift_gate):
            message = (f"{where}: the last {len(self._recent)} fixes are off the estimate by "
                       f"{np.linalg.norm(mean):.2f} m on average, beyond the {self.drift_gate:.2f} m gate: a GPS jump")
        else:
            self.error += self.alpha * innovation
            return None
        self.rejected = True
        return message + "; the GPS is ignored from now on"


@functools.lru_cache(maxsize=16)
def _bound(params: VehicleParams) -> float:
    return tracking_error_bound(params)


@dataclass
class Samples:
    """What one stretch of flight produced, one row per integration step."""

    t: np.ndarray  # (n,) s
    truth: np.ndarray  # (n, 3) true position, m
    estimate: np.ndarray  # (n, 3) the autopilot's estimate, m
    airborne: np.ndarray  # (n,) bool
    alarms: list[tuple[float, str, str]]  # (time, kind, message) of broken assumptions


class VehiclePort(Protocol):
    """What a mission commands and reads of a vehicle (`SimVehicle`, or a real one over MAVLink).

    `time` is the mission clock (s, 0 at the start); `advance(n)` lets ``n`` integration steps of the
    mission's ``sim_dt`` pass and returns what the vehicle did meanwhile.
    """

    @property
    def time(self) -> float: ...
    @property
    def phase(self) -> Phase: ...
    @property
    def busy(self) -> bool: ...
    @property
    def odometry(self) -> float: ...
    def truth(self) -> np.ndarray: ...
    def estimate(self) -> np.ndarray: ...
    def takeoff(self) -> None: ...
    def land(self) -> None: ...
    def goto(self, reference: np.ndarray) -> None: ...
    def advance(self, n: int) -> Samples: ...


class SimVehicle:
    """The simulated vehicle port: `Vehicle` in gusts, flown on its `PoseEstimator`'s estimate.

    Parameters
    ----------
    params : VehicleParams
    position : array_like
        Start position on the ground (m).
    estimator : PoseEstimator
    wind : WindGusts, optional
    """

    def __init__(self, params: VehicleParams, position: Sequence[float], estimator: PoseEstimator,
                 wind: WindGusts | None = None):
        self.params = params
        self.vehicle = Vehicle(params, position)
        self.estimator = estimator
        self.wind = wind
        self.bound = _bound(params)
        self._pending: np.ndarray | None = None
        self._next_fix = 0.0
        self._tracking_alarm = False

    @property
    def time(self) -> float:
        return self.vehicle.time

    @property
    def phase(self) -> Phase:
        return self.vehicle.phase

    @property
    def busy(self) -> bool:
        return self.vehicle.busy

    @property
    def odometry(self) -> float:
        return self.vehicle.odometry

    def truth(self) -> np.ndarray:
        return self.vehicle.position - self.estimator.error

    def estimate(self) -> np.ndarray:
        return self.vehicle.position

    def takeoff(self) -> None:
        self.vehicle.takeoff()

    def land(self) -> None:
        self.vehicle.land()

    def goto(self, reference: np.ndarray) -> None:
        """Track `reference` (m) from the next step on."""
        self._pending = np.asarray(reference, dtype=np.float64)

    def advance(self, n: int) -> Samples:
        """Integrate `n` steps of ``sim_dt``."""
        v, est, dt = self.vehicle, self.estimator, self.params.sim_dt
        ts = np.empty(n)
        truth = np.empty((n, 3))
        estimate = np.empty((n, 3))
        airborne = np.empty(n, dtype=bool)
        alarms: list[tuple[float, str, str]] = []
        for j in range(n):
            wind = None if self.wind is None else self.wind.step(dt)
            flying = v.phase == Phase.FLYING
            x = v.step(dt, self._pending, wind)
            if flying:  # the vehicle takes references only while flying: keep one sent during the climb
                self._pending = None
            t = v.time
            phase = v.phase
            if phase in (Phase.TAKING_OFF, Phase.FLYING):
                err = float(np.linalg.norm(x - v.reference))
                if err > self.bound + 1e-9 and not self._tracking_alarm:
                    self._tracking_alarm = True
                    alarms.append((t, "tracking", f"tracking error {err:.4f} m exceeds the proved bound "
                                                  f"{self.bound:.4f} m (wind beyond the vehicle's max_gust "
                                                  f"{self.params.max_gust:g} m/s?)"))
            real = x - est.error
            if t >= self._next_fix - 1e-9:
                self._next_fix += est.interval
                message = est.update(t, real)
                if message is not None:
                    alarms.append((t, "gps", message))
                real = x - est.error
            ts[j], truth[j], estimate[j], airborne[j] = t, real, x, phase in AIRBORNE
        return Samples(ts, truth, estimate, airborne, alarms)


def describe_event(event: Event | str, allowed: list) -> str:
    """The sentence of a monitor alarm for the navigation events."""
    if isinstance(event, Event) and event.name == "obstacle":
        k, cell = event.data
        cells = [fmt_cell(a.data[1]) for a in allowed]
        return (f"obstacle {k} reported in {fmt_cell(cell)}, the model allows only "
                f"{' or '.join(cells) if cells else 'no step of it now'}")
    if isinstance(event, Event) and event.name == "seen":
        cells = [fmt_cell(a.data[0]) for a in allowed]
        return (f"the lidar reported hidden obstacle {fmt_cell(event.data[0])}, the model expects "
                f"{' or '.join(cells) if cells else 'no sighting now'}")
    if isinstance(event, Event) and event.name == "operator":
        cmds = [repr(a.data[0]) for a in allowed]
        return (f"operator command {event.data[0]!r} is not allowed now: the model allows "
                f"{', '.join(cmds) if cmds else 'no operator command (an operator link needs -p operator=true)'}")
    alts = ", ".join(map(str, allowed)) or "nothing of the kind"
    return f"{event} is not allowed by the environment model: it allows only {alts}"
