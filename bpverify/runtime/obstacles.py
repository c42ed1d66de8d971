"""Dynamic obstacles that move continuously along a route of cell centres (a patrol of the world file).

A route is a sequence of cells, each one legal move (a neighbour, 8- or 26-connected) from the one
before, or the same cell, which makes the obstacle wait as long as an axis move takes; a cyclic route
also returns from its last cell to its first. The obstacle starts at the centre of the first cell at
t = 0 and moves at constant `speed`. `deviate` injects a fault: from a given time the obstacle leaves its
route and heads for another cell, along straight lines through given cells' centres.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from itertools import product

import numpy as np

from bpverify.errors import InvalidArgument

__all__ = ["MovingObstacle", "along", "arcs", "boxes_gap", "cells_gap", "obstacle_arrays", "settled_cell"]


def _number(name: str, value: float, positive: bool = True) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(f"{name} must be a number, got {name}={value!r}") from exc
    if not math.isfinite(x) or x < 0 or (positive and x == 0):
        raise InvalidArgument(f"{name} must be a finite number {'>' if positive else '>='} 0, "
                              f"got {name}={value!r}")
    return x


def _cell(name: str, value: Iterable[int], dims: int | None) -> tuple[int, ...]:
    try:
        items = list(value)
        cell = tuple(int(c) for c in items)
        ok = all(c == i for c, i in zip(items, cell, strict=True)) and len(cell) in (2, 3) \
            and dims in (None, len(cell))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        want = f"{dims}" if dims else "2 or 3"
        raise InvalidArgument(f"{name} must be a cell of {want} ints, got {name}={value!r}")
    return cell


class MovingObstacle:
    """An obstacle (a ball, or a vertical cylinder in a 2D world) moving along a route of cell centres.

    Parameters
    ----------
    route : sequence of cells
        Cells ``(i, j)`` or ``(i, j, k)``; consecutive cells are neighbours or equal (a wait).
    speed : float
        Speed along the route (m/s).
    radius : float
        Radius of its body (m).
    cell_size : float
        Cell edge (m).
    cyclic : bool
        After the last cell, go on to the first (which must then be a neighbour or equal); otherwise stop
        at the last cell.
    altitude : float
        The z of the centre for a 2D route (m).

    Examples
    --------
    >>> ob = MovingObstacle([(0, 0), (1, 0), (2, 0)], speed=0.5, radius=0.3, cell_size=1.0, cyclic=False)
    >>> ob.position(1.0).tolist(), ob.cell(1.0), sorted(ob.cells_within(1.0, 2.0))
    ([1.0, 0.5, 0.0], (1, 0), [(1, 0), (2, 0)])
    """

    def __init__(self, route: Sequence[Sequence[int]], speed: float, radius: float, cell_size: float,
                 cyclic: bool = True, altitude: float = 0.0):
        if isinstance(route, str | bytes) or not isinstance(route, Sequence) or len(route) == 0:
            raise InvalidArgument(f"route must be a non-empty sequence of cells, got route={route!r}")
        first = _cell("route[0]", route[0], None)
        self.route = tuple(_cell(f"route[{i}]", c, len(first)) for i, c in enumerate(route))
        self.dims = len(first)
        self.speed = _number("speed", speed)
        self.radius = _number("radius", radius)
        self.cell_size = _number("cell_size", cell_size)
        self.cyclic = bool(cyclic)
        self.altitude = float(altitude)
        if not math.isfinite(self.altitude):
            raise InvalidArgument(f"altitude must be a finite number of metres, got altitude={altitude!r}")
        nodes = list(self.route) + ([self.route[0]] if self.cyclic and len(self.route) > 1 else [])
        for i, (a, b) in enumerate(zip(nodes, nodes[1:], strict=False)):
            if max(abs(p - q) for p, q in zip(a, b, strict=True)) > 1:
                what = "the last and the first cell" if i == len(self.route) - 1 else \
                    f"route[{i}] and route[{i + 1}]"
                raise InvalidArgument(f"{what} of a route must be neighbours or equal, got {a} -> {b}: "
                                      f"insert the cells between them (or pass cyclic=False)")
        self._nodes = tuple(nodes)
        self._centres = np.array([self._centre(c) for c in nodes])
        steps = np.linalg.norm(np.diff(self._centres, axis=0), axis=1)
        self._lengths = np.where(steps > 0, steps, self.cell_size)  # a wait lasts as long as an axis move
        self._arc = np.concatenate([[0.0], np.cumsum(self._lengths)])  # arc position of each node
        self._deviation: tuple[float, np.ndarray, float] | None = None

    def _centre(self, cell: Sequence[int]) -> np.ndarray:
        xyz = (np.array(cell, dtype=np.float64) + 0.5) * self.cell_size
        return xyz if self.dims == 3 else np.append(xyz, self.altitude)

    @property
    def lap_time(self) -> float:
        """Seconds a lap of a cyclic route takes (a one-way route: its whole length)."""
        return float(self._arc[-1]) / self.speed if len(self._lengths) else math.inf

    def _time(self, t: float) -> float:
        return _number("t", t, positive=False)

    def _arc_at(self, t: float) -> float:
        """Arc position on the route at time t, unwrapped (it grows past one lap on a cyclic route)."""
        s = self.speed * t
        return s if self.cyclic else min(s, float(self._arc[-1]))

    def _on_route(self, s: float) -> np.ndarray:
        if len(self._lengths) == 0:
            return self._centres[0].copy()
        s = s % self._arc[-1] if self.cyclic else s
        i = min(int(np.searchsorted(self._arc, s, side="right")) - 1, len(self._lengths) - 1)
        frac = (s - self._arc[i]) / self._lengths[i]
        return self._centres[i] + frac * (self._centres[i + 1] - self._centres[i])

    def deviate(self, at_time: float, towards: Sequence[int], speed: float | None = None,
                via: Sequence[Sequence[int]] = ()) -> None:
        """Inject a fault: from `at_time` on, leave the route and fly through the centres of the cells `via`, in
        order, then to the centre of `towards`, along straight lines.

        The obstacle moves at `speed` (default its route speed) and stays at that centre on arrival. A
        later call replaces the deviation. `cells_within` keeps predicting the route, so the fault shows as
        `cell` leaving that prediction.
        """
        start = self._time(at_time)
        legs = [self._centre(_cell(f"via[{i}]", c, self.dims)) for i, c in enumerate(via)]
        legs.append(self._centre(_cell("towards", towards, self.dims)))
        pace = self.speed if speed is None else _number("speed", speed)
        points = np.array([self._on_route(self._arc_at(start))] + legs)
        self._deviation = (start, points, arcs(points), pace)

    def position(self, t: float) -> np.ndarray:
        """Centre of the obstacle at time `t` (s): shape (3,)."""
        t = self._time(t)
        if self._deviation is None or t < self._deviation[0]:
            return self._on_route(self._arc_at(t))
        t0, points, arc, pace = self._deviation
        return along(points, arc, pace * (t - t0))

    def _node_zones(self) -> tuple[np.ndarray, np.ndarray]:
        """Arc interval [lo, hi) in which each node of one lap is the obstacle's cell."""
        half = self._lengths / 2
        lo = self._arc[:-1] - np.concatenate([[half[-1] if self.cyclic else np.inf], half[:-1]])
        hi = self._arc[:-1] + half
        if not self.cyclic:
            lo, hi = np.append(lo, self._arc[-1] - half[-1]), np.append(hi, np.inf)
        return lo, hi

    def cell(self, t: float) -> tuple[int, ...]:
        """The cell the obstacle is in at time `t`.

        On the route this is the route cell it is closest to along the route (it changes at the midpoint
        of each step, where the centre crosses the cell boundary); after `deviate`, the cell containing
        its centre.
        """
        t = self._time(t)
        if self._deviation is not None and t >= self._deviation[0]:
            xyz = self.position(t)[: self.dims]
            return tuple(int(i) for i in np.floor(xyz / self.cell_size))
        return next(iter(self._route_cells(self._arc_at(t), self._arc_at(t))))

    def _route_cells(self, s0: float, s1: float) -> set[tuple[int, ...]]:
        if len(self._lengths) == 0:
            return {self.route[0]}
        lo, hi = self._node_zones()
        nodes = self._nodes[: len(lo)]
        if not self.cyclic:
            return {nodes[i] for i in np.flatnonzero((lo <= s1) & (hi > s0))}
        lap = float(self._arc[-1])
        if s1 - s0 >= lap:
            return set(nodes)
        cells = set()
        for k in range(math.floor(s0 / lap) - 1, math.floor(s1 / lap) + 2):
            cells.update(nodes[i] for i in np.flatnonzero((lo + k * lap <= s1) & (hi + k * lap > s0)))
        return cells

    def cells_within(self, t: float, horizon: float) -> set[tuple[int, ...]]:
        """The cells the route takes the obstacle through during ``[t, t + horizon]`` (its prediction).

        This ignores `deviate`: it is what a model of the obstacle expects. See `reachable_cells` for a
        bound that holds whatever the obstacle does at its speed.
        """
        t, h = self._time(t), _number("horizon", horizon, positive=False)
        return self._route_cells(self._arc_at(t), self._arc_at(t + h))

    def reachable_cells(self, t: float, horizon: float) -> set[tuple[int, ...]]:
        """Every cell its centre can reach within `horizon` from where it is at `t`, moving at ``speed``.

        The cells that meet the closed ball (disk in 2D) of radius ``speed * horizon`` around
        ``position(t)``; this holds for any motion at the route speed, on the route or not.
        """
        t, h = self._time(t), _number("horizon", horizon, positive=False)
        centre = self.position(t)[: self.dims]
        reach = self.speed * h
        c = self.cell_size
        ranges = [range(math.floor((x - reach) / c), math.floor((x + reach) / c) + 1) for x in centre]
        cells = np.array(list(product(*ranges)), dtype=np.int64)
        nearest = np.clip(centre, cells * c, (cells + 1) * c)
        close = np.linalg.norm(nearest - centre, axis=1) <= reach
        return {tuple(int(i) for i in row) for row in cells[close]}


def settled_cell(here: Sequence[int], centre: Sequence[float], radius: float, cell_size: float) -> tuple[int, ...]:
    """The cell a model should hear of a body of `radius` centred at `centre` that it last heard of in `here`:
    `here` until the body has left it entirely, then the cell containing the centre. Reported so, a body
    moving at most ``cell_size - 2 radius`` between two reports stays inside the reported cell and the one
    it moves to (`bpverify.runtime.refinement.obstacle_round_facts`).

    >>> settled_cell((0, 0), (1.2, 0.5), 0.3, 1.0), settled_cell((0, 0), (1.31, 0.5), 0.3, 1.0)
    ((0, 0), (1, 0))
    """
    if cells_gap(here, centre, cell_size) < radius:
        return tuple(int(i) for i in here)
    return tuple(int(i) for i in np.floor(np.asarray(centre, dtype=np.float64)[:len(here)] / cell_size))


def cells_gap(corner: Sequence[int], point: Sequence[float], cell_size: float, span: int = 1) -> float:
    """Distance (m) from `point` to the box of `span` cells a side whose lowest cell is `corner` (0 inside),
    over the cell's axes.

    >>> cells_gap((0, 0), (1.3, 0.5), 1.0), cells_gap((0, 0), (1.3, 0.5), 1.0, span=2)
    (0.30000000000000004, 0.0)
    """
    lo = np.asarray(corner, dtype=np.float64) * cell_size
    p = np.asarray(point, dtype=np.float64)[:len(corner)]
    gap = np.maximum(np.maximum(lo - p, p - (lo + span * cell_size)), 0.0)
    return math.sqrt(float(gap @ gap))


def arcs(points: np.ndarray) -> np.ndarray:
    """The arc length (m) at each of the polyline's `points` (n, 3), from the first."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def along(points: np.ndarray, arc: np.ndarray, s: float) -> np.ndarray:
    """The point `s` metres along the polyline `points` (its `arcs`), the last once past its end: shape (3,).

    >>> along(np.array([[0.0, 0, 0], [1, 0, 0], [1, 2, 0]]), np.array([0.0, 1, 3]), 2.0).tolist()
    [1.0, 1.0, 0.0]
    """
    s = min(s, float(arc[-1]))
    i = min(int(np.searchsorted(arc, s, side="right")) - 1, len(points) - 2)
    if arc[i + 1] == arc[i]:
        return points[i + 1].copy()
    return points[i] + (points[i + 1] - points[i]) * ((s - arc[i]) / (arc[i + 1] - arc[i]))


def boxes_gap(lo: Sequence[int], hi: Sequence[int], points: np.ndarray, cell_size: float) -> np.ndarray:
    """Distance (m) from each row of `points` (n, >= d) to the box of cells from `lo` to `hi` (inclusive), over
    the cells' d axes (0 inside).

    >>> boxes_gap((0, 0), (1, 0), np.array([[2.5, 0.5], [1.0, 1.5]]), 1.0)
    array([0.5, 0.5])
    """
    a = np.minimum(lo, hi) * cell_size
    b = (np.maximum(lo, hi) + 1) * cell_size
    p = np.asarray(points, dtype=np.float64)[:, : len(lo)]
    gap = np.maximum(np.maximum(a - p, p - b), 0.0)
    return np.sqrt((gap * gap).sum(axis=1))


def obstacle_arrays(obstacles: Iterable[MovingObstacle], t: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(K, 3)`` and radii ``(K,)`` of `obstacles` at time `t`, as `Lidar.scan` takes them."""
    obs = list(obstacles)
    centres = np.array([o.position(t) for o in obs], dtype=np.float64).reshape(len(obs), 3)
    return centres, np.array([o.radius for o in obs], dtype=np.float64)
