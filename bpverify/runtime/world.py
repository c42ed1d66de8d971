"""The navigation world in metres: a `NavPlan`'s cells, its moving obstacles, and the sentences of its events.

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
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from bpverify.errors import InvalidArgument
from nav_bthreads.events import box
from nav_bthreads.planner import astar

from ..events import Event
from .obstacles import MovingObstacle, boxes_gap, cells_gap, settled_cell

__all__ = ["UAV_ACTIONS", "NavWorld", "ObstacleTrack", "describe_event", "fmt_cell"]

Cell = tuple[int, ...]
UAV_ACTIONS = frozenset({"takeoff", "move", "hover", "land"})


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

    def could_be_any(self, centres: np.ndarray, uncertainty: float, cell: Cell) -> bool:
        """Whether `could_be` holds for some row of `centres` (n, >= dims)."""
        c, big = self.world.cell_size, self.world.plan.options.body_radius
        here = boxes_gap(self.here, self.here, centres, c)
        if tuple(cell) == self.here:
            return bool((here < big + uncertainty).any())
        return bool(((here + uncertainty >= big) & (boxes_gap(cell, cell, centres, c) <= uncertainty)).any())

    def deviate(self, t: float, towards: Sequence[int], straight: bool = False) -> None:
        """A fault: from time `t`, leave the route for the centre of cell `towards` at the route speed, by a
        shortest way through free space (`astar`: legal moves, no corner cutting; a body never overlaps a
        static cell), from the centre of the cell it is in; with no such way, it stops there. `straight`:
        from where it is straight to `towards` (a trace's step to a neighbour, `bpverify replay`)."""
        if straight:
            way: tuple = (tuple(towards),)
        else:
            here = self.world.cell_of(self.position(t))
            path = astar(self.world.plan.world.grid, here, tuple(towards))
            way = path.cells if path is not None else (here,)
        self.body.deviate(t, way[-1], via=way[:-1])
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
        best = self.excesses(positions, margin)
        i = int(np.argmax(best))
        return float(best[i]), i

    def excesses(self, positions: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """`corridor_excess` of each row of `positions` (n,)."""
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
        return (np.maximum(lo - (p - r), (p + r) - hi).max(axis=2)).min(axis=1)  # beyond each box; the best box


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
