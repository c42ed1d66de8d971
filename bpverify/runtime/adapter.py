"""The navigation adapter: a `NavPlan`'s world in metres, the simulated vehicle, and the world's events.

Geometry: cell ``(i, j[, k])`` covers ``[i c, (i+1) c) x [j c, (j+1) c) [x [k c, (k+1) c)]``, c the cell
size; a 2D world is flown at the take-off height, its static obstacles are infinitely tall and its
dynamic obstacles are balls at that height (the planar lidar sees their equator, as it sees cylinders).
A UAV action names the reference the vehicle tracks for one control period: the centre of the cell it
names (``takeoff``: climb at the start cell; ``move(c, n)``: the centre of n; ``hover(c)``: stay;
``land(c)``: descend).

Dynamic obstacles (`ObstacleTrack`) are `MovingObstacle`s that fly their routes at their world's speeds,
whatever the control period: a patrol along its cyclic route, a roamer along a seeded random walk in its
region (staying allowed). At the end of a period each one's cell becomes ``obstacle(k, cell)``: the cell
the model last heard of until the body has left it entirely, then the cell of its centre (`settled`), so
that within a round the body stays in the reported cell and the one it moves to — the preflight proves
it of the world's speeds, the radius and the period.

The vehicle (`SimVehicle`) is `Vehicle`, whose state is the truth, flown on the autopilot's *estimate* of
its position: GPS and barometer fixes (`PoseEstimator`) taken at the true position are blended into the
estimate at `gps_rate`, and the vehicle tracks its reference in that estimate. The estimator's corrections
move the estimate only, eased in at the vehicle's ``estimate_slew``; the truth follows through the
dynamics. Lidar scans matched against the static map (`ScanMatcher`) check the estimate. A GPS whose fixes are
implausible, or disagree with the map beyond the estimation allowance (a GPS jump), is ignored from then
on; the lidar's fixes stand in for it while they are precise enough, else the flight must fail safe.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from bpverify.errors import InvalidArgument
from nav_bthreads.events import box

from ..events import Event
from .obstacles import MovingObstacle, cells_gap, settled_cell
from .sensors import GPS, Barometer, Lidar, WindGusts
from .vehicle import Phase, Vehicle, VehicleParams, error_loop, tracking_error_bound

__all__ = ["UAV_ACTIONS", "MapFix", "NavWorld", "ObstacleTrack", "PoseEstimator", "Samples", "ScanMatcher",
           "SimVehicle", "VehiclePort", "describe_event", "estimation_allowance", "fmt_cell"]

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
    """Dynamic obstacle `k` of the world, moving at its world's speed whatever the control period.

    Parameters
    ----------
    k : int
    kind : str
        ``"patrol"`` (the cyclic `cells` of the world, waits included) or ``"roam"`` (`cells` is its region;
        the walk, staying allowed, is drawn from `rng`).
    cells : sequence of cells
    world : NavWorld
    radius : float
        Body radius (m).
    speed : float
        Its speed along its route (m/s).
    duration : float
        Roamers: how long (s) the drawn walk must last.
    rng : numpy.random.Generator
        Roamers: the walk's random choices.

    The model's view of a patrol (`NavPlan.obstacle_routes`) is its schedule for the model's period;
    `report` follows it as the model does.
    """

    def __init__(self, k: int, kind: str, cells: Sequence[Cell], world: NavWorld, radius: float, speed: float,
                 duration: float = 0.0, rng: np.random.Generator | None = None):
        self.k, self.kind, self.world, self.speed = k, kind, world, float(speed)
        self.region = tuple(cells)
        c = world.cell_size
        if kind == "patrol":
            route = list(cells)
            cyclic = len(route) > 1
        elif kind == "roam":
            if rng is None:
                raise InvalidArgument(f"roaming obstacle {k} needs rng to draw its walk")
            route = [cells[0]]
            for _ in range(max(1, math.ceil(duration * self.speed / c) + 2)):
                options = world.plan.roam_steps(self.region, route[-1])
                route.append(options[int(rng.integers(len(options)))])
            cyclic = False
        else:
            raise InvalidArgument(f"obstacle kind must be 'patrol' or 'roam', got kind={kind!r}")
        self.route = tuple(route)
        self.body = MovingObstacle(route, speed=self.speed, radius=radius, cell_size=c, cyclic=cyclic,
                                   altitude=world.altitude)
        nodes = route + ([route[0]] if cyclic else [])
        self._centres = np.array([world.centre(n) for n in nodes])
        lengths = np.linalg.norm(np.diff(self._centres, axis=0), axis=1)
        self._lengths = np.where(lengths > 0, lengths, c)  # a wait lasts as long as an axis move
        self._arc = np.concatenate([[0.0], np.cumsum(self._lengths)])
        self._cyclic = cyclic
        self._model = world.plan.obstacle_routes()[k][1] if kind == "patrol" else ()  # its schedule
        self._segments: tuple[tuple[Cell, int], np.ndarray, np.ndarray] | None = None
        self._deviation: float | None = None  # when it left its route
        self.here: Cell = tuple(route[0])  # the cell the model last heard of
        self.pos = 0  # a patrol's index in the model's route
        self.steps = 0  # steps reported to the model

    @property
    def radius(self) -> float:
        return self.body.radius

    def position(self, t: float) -> np.ndarray:
        """Centre of the body at time `t` (m)."""
        return self.body.position(max(t, 0.0))

    def positions(self, ts: np.ndarray) -> np.ndarray:
        """Centres at the times `ts` (n,): shape (n, 3); vectorised along the route, as `position` computes."""
        n = len(self._lengths)
        out = np.empty((len(ts), 3))
        off = np.zeros(len(ts), dtype=bool) if self._deviation is None else ts >= self._deviation
        on = ~off
        if n == 0:
            out[on] = self._centres[0]
        elif on.any():
            arc = np.maximum(ts[on], 0.0) * self.speed
            arc = arc % self._arc[-1] if self._cyclic else np.minimum(arc, self._arc[-1])
            i = np.minimum(np.searchsorted(self._arc, arc, side="right") - 1, n - 1)
            u = (arc - self._arc[i]) / self._lengths[i]
            a = self._centres[i]
            out[on] = a + u[:, None] * (self._centres[i + 1] - a)
        for j in np.flatnonzero(off):
            out[j] = self.position(float(ts[j]))
        return out

    def settled(self, centre: np.ndarray) -> Cell:
        """The cell the model should hear of a body centred at `centre`: `settled_cell` with the radius the
        model reserves for a body (`NavOptions.body_radius`: its own radius and the perception's error)."""
        return settled_cell(self.here, centre, self.world.plan.options.body_radius, self.world.cell_size)

    def could_be(self, centre: np.ndarray, uncertainty: float, cell: Cell) -> bool:
        """Whether `settled` of some centre within `uncertainty` (m) of `centre` is `cell`."""
        c, big = self.world.cell_size, self.world.plan.options.body_radius
        here = cells_gap(self.here, centre, c)
        if tuple(cell) == self.here:
            return here < big + uncertainty
        return here + uncertainty >= big and cells_gap(cell, centre, c) <= uncertainty

    def deviate(self, t: float, towards: Sequence[int]) -> None:
        """A fault: from time `t`, leave the route for the centre of cell `towards` at the route speed."""
        self.body.deviate(t, towards)
        self._deviation = t

    def report(self, cell: Cell) -> None:
        """The model heard that it is in `cell` now: follow it as the model does."""
        if self.kind == "patrol":
            self.pos = (self.pos + 1) % len(self._model)
        self.here, self.steps = tuple(cell), self.steps + 1

    def options(self) -> tuple[Cell, ...]:
        """Where the model lets it be reported at the end of this round: a patrol's next cell of its schedule,
        a roamer's neighbours or its cell."""
        if self.kind == "patrol":
            return (self._model[(self.pos + 1) % len(self._model)],)
        return tuple(self.world.plan.roam_steps(self.region, self.here))

    def corridor_excess(self, positions: np.ndarray, margin: float = 0.0) -> tuple[float, int]:
        """How far (m) the body strays beyond the cells the model lets it sweep this round, and where.

        Those are a patrol's `NavPlan.obstacle_sweep`, a roamer's cell and the one it moves to (boxes of
        cells); the body is grown by `margin` (m: how uncertain the positions are). Returns the largest
        excess over `positions` (<= 0 while inside) and its index.
        """
        d, c, r = self.world.dims, self.world.cell_size, self.radius + margin
        key = (self.here, self.steps)
        if self._segments is None or self._segments[0] != key:
            boxes = [self.world.plan.obstacle_sweep(self.k, self.pos)] if self.kind == "patrol" else \
                [box(self.here, o) for o in self.options()]
            lo = np.array([[min(cell[a] for cell in b) * c for a in range(d)] for b in boxes])  # (m, d)
            hi = np.array([[(max(cell[a] for cell in b) + 1) * c for a in range(d)] for b in boxes])
            self._segments = (key, lo, hi)
        _, lo, hi = self._segments
        p = positions[:, None, :d]  # (n, 1, d)
        out = np.maximum(lo - (p - r), (p + r) - hi).max(axis=2)  # (n, m): beyond the box, per box
        best = out.min(axis=1)
        i = int(np.argmax(best))
        return float(best[i]), i


_RATE = 10.0  # GPS fixes per second
_TIME_CONSTANT = 2.0  # s: how slowly the estimate follows the fixes
_WINDOW = 10  # fixes whose mean innovation the drift gate tests
_MIN_RAYS = 8  # rays across an axis a lidar fix needs
_INCIDENCE = 0.5  # least |cos| between a ray and the normal of the face it hits (60 degrees)
_TOLERANCE = 0.001  # m a lidar fix may err beyond its standard errors (rounding)
_RECHECK = 0.9  # of its gate: when the error the lidar predicts is beyond, it checks at once
_RECHECK_FIXES = 10  # fixes after which the lidar checks the estimate anyway


def estimation_allowance(noise_std: float, dims: int, rate: float = _RATE, time_constant: float = _TIME_CONSTANT
                         ) -> float:
    """A bound (m) on the norm of `PoseEstimator`'s error over `dims` axes: 4 standard deviations of the blend
    of fixes with noise `noise_std` (in steady state; a fault such as a GPS jump is not noise)."""
    a = min(1.0, 1.0 / (rate * time_constant))
    return 4.0 * noise_std * math.sqrt(a / (2 - a)) * math.sqrt(dims)


@dataclass(frozen=True)
class MapFix:
    """What a lidar scan matched against the map says of the position estimate along x and y.

    ``offset[k]`` is the estimate's error (estimate minus truth) along axis k, ``std[k]`` its standard error
    and ``rays[k]`` the rays that measured it; ``offset`` and ``std`` are nan where fewer than the matcher's
    ``min_rays`` saw mapped structure across axis k.
    """

    offset: np.ndarray  # (2,) m
    std: np.ndarray  # (2,) m
    rays: np.ndarray  # (2,) int


class ScanMatcher:
    """Lidar scans matched against the static map: how far off the position estimate is, along x and y.

    Seen from the estimate, a return lands at ``q = estimate + range * u`` (u the ray's direction). Each is
    matched with the nearest cell face across x and across y that the map shows (a world's hidden obstacles
    are not on it) and that the ray can hit: entering a blocked cell from a free one, at an incidence within
    60 degrees. A return matching both (a corner) or neither is not used, nor a dropout, nor a return within
    4 noise standard deviations of ``max_range`` (where noise is cut). If the vehicle is truly at ``estimate
    - e`` and the ray hit that face, ``q`` lies ``e_k`` beyond it along its axis k, plus range noise: the
    point-to-plane residual. The faces are axis-aligned planes, so the least-squares offset (Gauss-Newton
    converges in one step) is the mean residual of each axis, once the residuals beyond 3 robust standard
    deviations (1.4826 MAD, at least the range noise's) of their median are dropped: returns from dynamic or
    hidden obstacles near a face, or from another face near a corner. The standard error is the residuals'
    spread, at least the range noise's, over the square root of their number.

    Parameters
    ----------
    world : NavWorld
    lidar : Lidar
        The lidar whose scans are matched (its directions, range and range noise).
    min_rays : int
        Rays an axis needs for a fix.
    """

    def __init__(self, world: NavWorld, lidar: Lidar, min_rays: int = _MIN_RAYS):
        self.cell, self.min_rays = world.cell_size, int(min_rays)
        self.noise, self.max_range = lidar.noise_std, lidar.max_range
        d = self.dims = world.dims
        sizes = [n + 2 for n in world.shape]
        grid = np.zeros(sizes, dtype=bool)  # a free border: indices beyond the map are clipped into it
        grid[(slice(1, -1),) * d] = world.occupied
        for cell in world.hidden:
            grid[tuple(np.asarray(cell) + 1)] = False
        self._grid = grid.ravel()
        self._top = np.array(sizes) - 1
        self._strides = np.array([math.prod(sizes[m + 1:]) for m in range(d)])
        u = lidar.directions
        self._dirs = u[:, None, :d]  # (n, 1, d)
        self._steep = np.abs(u[:, :2]) >= _INCIDENCE  # (n, 2)
        self._back = np.where(self._steep, 1.0 / np.where(self._steep, u[:, :2], 1.0), 0.0)  # 1 / u_k
        self._spread = lidar.noise_std * np.abs(u[:, :2])  # of a residual, by the range noise
        self._ahead = np.where(u[:, :2] > 0, 1.0, -1.0)
        self._axes = np.arange(2)

    def match(self, estimate: np.ndarray, ranges: np.ndarray) -> MapFix:
        """Match the scan `ranges` (`Lidar.scan` order), taken where the vehicle truly is, against the map
        seen from `estimate` (m)."""
        c, d, k = self.cell, self.dims, self._axes
        r = np.asarray(ranges, dtype=np.float64)
        seen = (r > 0) & (r <= self.max_range - 4 * self.noise)  # no dropout (inf)
        q = np.asarray(estimate, dtype=np.float64)[:d] / c + np.where(seen, r / c, 0.0)[:, None] * self._dirs[:, 0]
        face = np.round(q[:, :2])  # the nearest boundary across x and across y, in cells
        residual = q[:, :2] - face  # (n, 2)
        cells = q[:, None, :] - (residual * self._back)[:, :, None] * self._dirs  # (n, 2, d): where the ray meets it
        np.floor(cells, out=cells)
        cells += 1  # indices in the padded grid
        cells[:, k, k] = face + (self._ahead > 0)  # the cell beyond the face
        fits = self._blocked(cells)
        cells[:, k, k] -= self._ahead  # the cell before it
        fits &= ~self._blocked(cells) & self._steep & seen[:, None]
        fits &= ~fits[:, ::-1]  # not a corner
        residual *= c
        offset, std, rays = np.full(2, np.nan), np.full(2, np.nan), np.zeros(2, dtype=np.int64)
        for axis in range(2):
            e, spread = residual[fits[:, axis], axis], self._spread[fits[:, axis], axis]
            if len(e) < self.min_rays:
                continue
            mid = np.partition(e, len(e) // 2)[len(e) // 2]
            dev = np.abs(e - mid)
            keep = dev <= max(3 * 1.4826 * np.partition(dev, len(e) // 2)[len(e) // 2], 3 * self.noise, 1e-6 * c)
            e, spread = e[keep], spread[keep]
            n = len(e)
            if n >= self.min_rays:
                mean = e.sum() / n
                var = max((e @ e - n * mean * mean) / (n - 1), spread @ spread / n)  # of one residual
                offset[axis], std[axis], rays[axis] = mean, math.sqrt(var / n), n
        return MapFix(offset, std, rays)

    def _blocked(self, idx: np.ndarray) -> np.ndarray:
        """Whether each padded cell index (..., dims) is blocked on the map."""
        return self._grid[np.clip(idx, 0, self._top).astype(np.int64) @ self._strides]


class PoseEstimator:
    """The autopilot's position estimate: GPS (x, y) and barometer (z) fixes blended at `rate`, checked
    against the lidar's fixes on the map.

    Each fix moves the estimate by ``alpha = 1 / (rate * time_constant)`` of its innovation (fix minus
    estimate). Three gates find the GPS faulty (a jump): one fix beyond ``6 sigma + 0.1 m`` on some axis;
    the mean of the last `window` beyond ``5 sigma / sqrt(window) + 0.05 m`` (a smaller jump, caught before
    the slow blend has absorbed much of it); and the lidar's fix (`locate`) placing the estimate off along
    x or y by more than ``sqrt(A^2 + (5 s)^2) + 1 mm``, A the `estimation_allowance` and s the fix's
    standard error (a jump too small for the others, caught as the blend carries the estimate beyond the
    allowance). The lidar checks every 10 fixes in the air, and at the next fix when its last one lacked an
    axis or the error it predicts passes 90 % of its gate: its last fix plus what the GPS fixes moved the
    estimate since, as nothing else changes the error between two lidar fixes (dead reckoning is exact
    here). A faulty GPS is ignored from then on (the barometer still blends z) and the estimate takes each
    lidar fix, on each axis that has one. That keeps the error within the allowance while every lidar fix is
    trustworthy: on x and y, ``4 s + 1 mm <= 4 sigma sqrt(alpha / (2 - alpha))``, 4 standard deviations of
    the blend. `update` says when the GPS is found faulty and whether the flight must fail safe (the lidar
    cannot stand in for it, or no longer can). The estimation error (estimate minus truth) is kept.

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
    dims : int
        Axes of the world (2 or 3): the allowance's.
    locate : callable, optional
        ``locate(t, truth, estimate)``: the `MapFix` of a scan at time `t` taken at the true position;
        without it only the GPS gates watch the fixes.
    """

    def __init__(self, noise_std: float, rng: np.random.Generator, jump: tuple[float, Sequence[float]] | None = None,
                 rate: float = _RATE, time_constant: float = _TIME_CONSTANT, window: int = _WINDOW, dims: int = 3,
                 locate: Callable[[float, np.ndarray, np.ndarray], MapFix] | None = None):
        if jump is not None:
            off = tuple(float(x) for x in jump[1])
            jump = (float(jump[0]), off + (0.0,) * (3 - len(off)))
        self.gps = GPS(noise_std, jump)
        self.baro = Barometer(noise_std)
        self.noise_std = float(noise_std)
        self.rng = rng
        self.locate = locate
        self.interval = 1.0 / rate
        self.alpha = min(1.0, self.interval / time_constant)
        self.gate = 6.0 * self.noise_std + 0.1
        self.drift_gate = 5.0 * self.noise_std / math.sqrt(window) + 0.05
        self.allowance = estimation_allowance(noise_std, dims, rate, time_constant)
        self.blend_std = self.noise_std * math.sqrt(self.alpha / (2 - self.alpha))
        self._recent: deque[np.ndarray] = deque(maxlen=window)
        self._predicted = np.zeros(2)  # the error along x and y by the lidar's last fix and the GPS fixes since
        self._gate = np.full(2, np.inf)  # the last lidar fix's gate
        self._stale = _RECHECK_FIXES  # fixes since the lidar's last
        self.error = np.zeros(3)
        self.rejected = False  # the GPS is faulty and ignored
        self.lost = False  # ... and the lidar could not stand in for it

    def update(self, t: float, truth: np.ndarray, airborne: bool = True) -> tuple[str, bool] | None:
        """Take the fixes at time `t` at the true position `truth`: a message when the GPS is found faulty
        or the lidar can no longer stand in for it, and whether the flight must fail safe. On the ground
        (not `airborne`) the lidar, whose plane may be at the floor, does not check."""
        fix = self.gps.measure(truth, t, self.rng)
        fix[2] = self.baro.measure(truth, self.rng)
        estimate = truth + self.error
        fault = None
        if self.rejected:
            self.error[2] += self.alpha * (fix[2] - estimate[2])
        else:
            fault = self._gps_gates(fix, fix - estimate)
        if self.locate is None or not airborne:
            if fault is None:
                return None
            self.rejected = self.lost = True
            return fault + "; the GPS is ignored from now on", True
        self._stale += 1
        with np.errstate(invalid="ignore"):  # nan: the last lidar fix lacked the axis
            near = np.any(~(np.abs(self._predicted) <= _RECHECK * self._gate))
        if fault is None and not near and self._stale < _RECHECK_FIXES:
            return None
        self._stale = 0
        found = self.locate(t, estimate - self.error, estimate)
        self._gate = np.sqrt(self.allowance ** 2 + (5 * found.std) ** 2) + _TOLERANCE
        self._predicted = found.offset.copy()
        if fault is None and not self.rejected:
            fault = self._map_gate(found)
        if fault is None and not self.rejected:
            return None
        known = np.isfinite(found.offset)
        self.error[:2][known] -= found.offset[known]
        self._predicted[known] = 0.0
        doubt = self._doubt(found)
        if fault is not None:
            self.rejected, self.lost = True, doubt is not None
            if doubt is None:
                return (f"{fault}; the GPS is ignored from now on and the estimate follows the lidar's fixes on "
                        f"the map (moved by ({-found.offset[0]:.3f}, {-found.offset[1]:.3f}) m)"), False
            return f"{fault}; the GPS is ignored from now on and the lidar cannot stand in for it: {doubt}", True
        if doubt is not None and not self.lost:
            self.lost = True
            return f"the lidar, standing in for the faulty GPS, {doubt}: no position fix within the allowance", True
        return None

    def _gps_gates(self, fix: np.ndarray, innovation: np.ndarray) -> str | None:
        """Blend the fix, or say why the GPS is faulty."""
        self._recent.append(innovation)
        mean = np.mean(self._recent, axis=0) if len(self._recent) == self._recent.maxlen else np.zeros(3)
        where = f"GPS fix ({', '.join(f'{x:.2f}' for x in fix)})"
        if np.any(np.abs(innovation) > self.gate):
            return (f"{where} is {np.linalg.norm(innovation):.2f} m from the estimate, beyond the "
                    f"{self.gate:.2f} m gate: a GPS jump")
        if np.any(np.abs(mean) > self.drift_gate):
            return (f"{where}: the last {len(self._recent)} fixes are off the estimate by "
                    f"{np.linalg.norm(mean):.2f} m on average, beyond the {self.drift_gate:.2f} m gate: a GPS jump")
        self.error += self.alpha * innovation
        self._predicted += self.alpha * innovation[:2]
        return None

    def _map_gate(self, found: MapFix) -> str | None:
        """Why the lidar's fix finds the GPS faulty, if it does."""
        gate = self._gate
        with np.errstate(invalid="ignore"):  # nan: no fix along the axis
            off = np.abs(found.offset) > gate
        if not off.any():
            return None
        k = int(np.argmax(off))
        dx, dy = (0.0 if math.isnan(v) else v for v in found.offset)
        return (f"the lidar's fix on the map ({found.rays[k]} rays) places the estimate ({dx:.3f}, {dy:.3f}) m "
                f"off the vehicle, beyond the {gate[k]:.3f} m gate along {'xy'[k]} (the {self.allowance:.3f} m "
                f"estimation allowance and 5 standard errors of the fix): a GPS jump")

    def _doubt(self, found: MapFix) -> str | None:
        """Why the lidar's fix cannot keep the estimate within the allowance, if it cannot."""
        for k in range(2):
            if found.rays[k] == 0:
                return f"sees too little mapped structure across {'xy'[k]} for a fix"
            if 4 * found.std[k] + _TOLERANCE > 4 * self.blend_std:
                return (f"fixes {'xy'[k]} only to a standard error of {found.std[k]:.4f} m, more than the "
                        f"{self.blend_std:.4f} m the {self.allowance:.3f} m allowance needs")
        return None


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
    velocity: np.ndarray  # (n, 3) true velocity, m/s
    acceleration: np.ndarray  # (n, 3) true acceleration over the step, m/s²
    alarms: list[tuple[float, str, str]]  # (time, kind, message) of broken assumptions
    notices: list[tuple[float, str, str]] = field(default_factory=list)  # (time, kind, message) of faults handled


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
    """The simulated vehicle port: `Vehicle` (the truth) in gusts, flown on its `PoseEstimator`'s estimate.

    The estimator's error reaches the autopilot eased in at ``params.estimate_slew``: a correction moves the
    estimate at most that fast, never the vehicle. The tracking monitor watches what an autopilot can see:
    the estimate's offset from the reference, less the loop's known response to the estimate's own
    corrections (`error_loop`), must stay within `tracking_error_bound` — what is left is the wind's and the
    sampling's part, the one the bound covers.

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
        self._offset = estimator.error.copy()  # the estimation error the autopilot flies on
        self._loop = error_loop(params.bandwidth, params.sim_dt)
        self._response = np.zeros((2, 3))  # the loop's response to the estimation error, per axis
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
        return self.vehicle.position

    def estimate(self) -> np.ndarray:
        return self.vehicle.position + self._offset

    def takeoff(self) -> None:
        self.vehicle.takeoff()

    def land(self) -> None:
        self.vehicle.land(margin=self.estimator.allowance)

    def goto(self, reference: np.ndarray) -> None:
        """Track `reference` (m) from the next step on."""
        self._pending = np.asarray(reference, dtype=np.float64)

    def advance(self, n: int) -> Samples:
        """Integrate `n` steps of ``sim_dt``."""
        v, est, dt = self.vehicle, self.estimator, self.params.sim_dt
        slew = self.params.estimate_slew * dt
        ts = np.empty(n)
        truth = np.empty((n, 3))
        estimate = np.empty((n, 3))
        velocity = np.empty((n, 3))
        acceleration = np.empty((n, 3))
        airborne = np.empty(n, dtype=bool)
        alarms: list[tuple[float, str, str]] = []
        notices: list[tuple[float, str, str]] = []
        offset, response = self._offset, self._response
        step, b = self._loop
        for j in range(n):
            gap = est.error - offset
            norm = math.sqrt(float(gap @ gap))
            if norm > 0:
                offset = offset + (gap if norm <= slew else gap * (slew / norm))
            wind = None if self.wind is None else self.wind.step(dt)
            flying = v.phase == Phase.FLYING
            integrated = v.phase in AIRBORNE
            x = v.step(dt, self._pending, wind, offset)
            response = step @ response + np.outer(b, offset) if integrated else np.zeros((2, 3))
            if flying:  # the vehicle takes references only while flying: keep one sent during the climb
                self._pending = None
            t = v.time
            phase = v.phase
            seen = x + offset
            if phase in (Phase.TAKING_OFF, Phase.FLYING):
                err = float(np.linalg.norm(seen - v.reference - response[0] - offset))
                if err > self.bound + 1e-9 and not self._tracking_alarm:
                    self._tracking_alarm = True
                    alarms.append((t, "tracking", f"tracking error {err:.4f} m (the estimate's offset from the "
                                                  f"reference less the response to its corrections) exceeds the "
                                                  f"proved bound {self.bound:.4f} m (wind beyond the vehicle's "
                                                  f"max_gust {self.params.max_gust:g} m/s?)"))
            if t >= self._next_fix - 1e-9:
                self._next_fix += est.interval
                report = est.update(t, x, phase in AIRBORNE)
                if report is not None:
                    (alarms if report[1] else notices).append((t, "gps", report[0]))
            ts[j], truth[j], estimate[j], airborne[j] = t, x, seen, phase in AIRBORNE
            velocity[j], acceleration[j] = v.velocity, v.acceleration
        self._offset, self._response = offset, response
        return Samples(ts, truth, estimate, airborne, velocity, acceleration, alarms, notices)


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
