"""A* on occupancy grids with the Moving AI movement rules, and a runner for Moving AI benchmarks.

Movement is 8-connected (2D) or 26-connected (3D) with costs 1 / sqrt(2) / sqrt(3) and no corner
cutting (`nav_bthreads.worlds.moves`). The heuristic is the octile distance (2D) or the voxel octile
distance (3D): admissible and consistent, so `astar` returns shortest paths.

Speed: each grid is compiled once (and cached while the grid lives) into a padded flat array, so a cell
is an int, and every cell gets the index of its tuple of legal ``(offset, cost)`` moves, computed with
numpy. The search is a binary heap with ties broken towards the larger g; in 2D without penalties it
prunes with jump point search (see `astar`). On the 512x512 maze benchmark a 3200-cell path takes about
0.05 s (plain A* expands 244,000 cells in about 0.9 s).
"""

from __future__ import annotations

import heapq
import math
import pathlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from bpverify.errors import InvalidArgument, ModelError

from .worlds import Cell, Grid, _cells, load_movingai_map, load_scenarios, load_voxel_map, moves

__all__ = ["Path", "astar", "format_plan_text", "neighbors", "plan_scenarios"]

_SQRT2 = math.sqrt(2.0)
_SQRT3 = math.sqrt(3.0)
_TOLERANCE = 1e-4
_ALL_DIRECTIONS = [(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if dx or dy]


@dataclass(frozen=True)
class Path:
    """A path found by `astar`.

    Attributes
    ----------
    cells : tuple of cells
        From the start to the goal, both included.
    length : float
        Euclidean length in cells: the sum of the step costs 1, sqrt(2), sqrt(3).
    cost : float
        `length` plus the penalties ``cost_fn(cell)`` of every entered cell (equal to `length` without one).
    """

    cells: tuple[Cell, ...]
    length: float
    cost: float


def neighbors(grid: Grid, cell: Sequence[int], blocked_extra: frozenset[Cell] = frozenset()
              ) -> Iterator[tuple[Cell, float]]:
    """An iterator over the cells one legal move from `cell` and the move costs, in the order of `moves`.

    `blocked_extra` cells count as blocked. A blocked `cell` has no neighbours.

    Raises
    ------
    InvalidArgument
        If `cell` is not a cell of `grid`.
    """
    (cell,) = _cells((cell,))
    if not grid.in_bounds(cell):
        raise InvalidArgument(f"neighbors: {cell} is not a cell of grid {grid.name!r} of shape {grid.shape}")

    free = grid.free_cells
    if blocked_extra:
        free = _Without(free, blocked_extra)
    if cell not in free:
        return iter(())
    shifted = _SHIFTS[grid.dims]
    return iter([(shifted(cell, m.delta), m.cost) for m in moves(grid.dims)
                 if all(shifted(cell, off) in free for off in m.support)])


class _Without:
    """The cells of `cells` not in `removed`, as a membership test."""

    __slots__ = ("cells", "removed")

    def __init__(self, cells: frozenset[Cell], removed: frozenset[Cell]):
        self.cells, self.removed = cells, removed

    def __contains__(self, c: Cell) -> bool:
        return c in self.cells and c not in self.removed


_SHIFTS = {2: lambda c, d: (c[0] + d[0], c[1] + d[1]), 3: lambda c, d: (c[0] + d[0], c[1] + d[1], c[2] + d[2])}


class _Compiled:
    """A grid compiled for search: cells are flat indices into the grid padded by one blocked cell."""

    def __init__(self, grid: Grid):
        occ = np.pad(grid.occupied, 1, constant_values=True)
        self.dims = grid.dims
        self.strides = tuple(int(np.prod(occ.shape[i + 1:])) for i in range(grid.dims))
        free = ~occ
        self.shape = occ.shape
        self.free_array = free
        self.free = free.ravel().tolist()
        self.moves = [(sum(d * s for d, s in zip(m.delta, self.strides, strict=True)), m.cost,
                       tuple(sum(o * s for o, s in zip(off, self.strides, strict=True)) for off in m.support))
                      for m in moves(grid.dims)]
        flat = free.ravel()
        mask = np.zeros(flat.size, dtype=np.int64)
        for bit, (_, _, support) in enumerate(self.moves):
            legal = flat.copy()
            for off in support:
                legal &= np.roll(flat, -off)  # free[u + off]; the padding keeps u + off inside the array
            mask |= legal.astype(np.int64) << bit
        mask[~flat] = 0
        masks, kind = np.unique(mask, return_inverse=True)
        self.kind = kind.ravel().tolist()
        self.adj = [self._adjacency(int(m)) for m in masks]

    @cached_property
    def jumps(self) -> dict[int, list[int]]:
        """2D only: for each straight direction (a flat offset d) and each cell u, the first cell after u
        along d that is blocked or stops a straight jump (see `_jump_search`), ignoring the goal."""
        sy = self.strides[0]
        flat = self.free_array.ravel()
        xs, ys = np.indices(self.shape)
        out = {}
        for d, side, axis in ((sy, 1, 0), (-sy, 1, 0), (1, sy, 1), (-1, sy, 1)):
            rear = np.roll(flat, d)  # rear[n] = free[n - d]
            forced = (np.roll(flat, -side) & ~np.roll(rear, -side)) | (np.roll(flat, side) & ~np.roll(rear, side))
            stop = np.moveaxis((~flat | forced).reshape(self.shape), axis, -1)  # scan along the last axis
            pos = np.arange(stop.shape[-1])
            after = np.full(stop.shape, -1)
            if d > 0:  # the smallest stopping coordinate > p
                first = np.minimum.accumulate(np.where(stop, pos, stop.shape[-1])[:, ::-1], axis=-1)[:, ::-1]
                after[:, :-1] = first[:, 1:]
            else:  # the largest stopping coordinate < p
                after[:, 1:] = np.maximum.accumulate(np.where(stop, pos, -1), axis=-1)[:, :-1]
            after = np.moveaxis(after, -1, axis)
            target = after * sy + ys if axis == 0 else xs * sy + after
            # only padding cells have no stop ahead; they are never looked up: point them at cell 0 (padding)
            valid = (after >= 0) & (after < self.shape[axis])
            out[d] = np.where(valid, target, 0).ravel().tolist()
        return out

    def _adjacency(self, mask: int) -> tuple[tuple[int, float], ...]:
        return tuple((off, cost) for bit, (off, cost, _) in enumerate(self.moves) if mask >> bit & 1)

    def index(self, cell: Cell) -> int:
        return int(sum((c + 1) * s for c, s in zip(cell, self.strides, strict=True)))

    def cell(self, index: int) -> Cell:
        out = []
        for s in self.strides:
            c, index = divmod(index, s)
            out.append(c - 1)
        return tuple(out)

    def overrides(self, extra: set[int]) -> dict[int, tuple[tuple[int, float], ...]]:
        """The adjacency of the cells that lose moves when the `extra` cells are blocked too."""
        touched = {e - off for e in extra for _, _, support in self.moves for off in support} - extra
        out = {}
        free = self.free
        for u in touched:
            if not free[u]:
                continue
            mask = 0
            for bit, (_, _, support) in enumerate(self.moves):
                if all(free[u + off] and u + off not in extra for off in support):
                    mask |= 1 << bit
            out[u] = self._adjacency(mask)
        return out


def _compiled(grid: Grid) -> _Compiled:
    """`grid` compiled for search, made once per grid (`Grid.search`)."""
    return grid.search


def astar(grid: Grid, start: Sequence[int], goal: Sequence[int], blocked_extra: frozenset[Cell] = frozenset(),
          cost_fn: Callable[[Cell], float] | None = None) -> Path | None:
    """A shortest path from `start` to `goal`, or None if there is none.

    Parameters
    ----------
    grid : Grid
        The static obstacles.
    start, goal : sequence of int
        Cells of `grid`.
    blocked_extra : frozenset of cells
        Further cells treated as blocked (discovered obstacles, local minima to avoid). The start is exempt:
        the vehicle is already there. Cells outside the grid are ignored.
    cost_fn : callable, optional
        ``cost_fn(cell) -> float >= 0``: a penalty added to the cost of entering `cell`. The path then
        minimises length + penalties (the heuristic stays admissible, so the result is optimal for it).

    Returns
    -------
    Path or None
        None when the goal cannot be reached, including when the start or the goal is blocked.

    Raises
    ------
    InvalidArgument
        If `start` or `goal` is not a cell of `grid`, or `cost_fn` returns a negative or non-finite value.

    Notes
    -----
    In 2D without `cost_fn` the search is A* with jump point search pruning (Harabor & Grastien, AAAI 2011,
    in its variant without corner cutting): it expands the same optimal cost, but only at the cells where
    a shortest path may turn, which on large open or maze maps is 10-20 times faster than plain A*.
    """
    start, goal = _cells((start, goal))
    for what, cell in (("start", start), ("goal", goal)):
        if not grid.in_bounds(cell):
            raise InvalidArgument(f"astar: {what} {cell} is not a cell of grid {grid.name!r} "
                                  f"of shape {grid.shape}")
    comp = _compiled(grid)
    s, t = comp.index(start), comp.index(goal)
    extra = {comp.index(c) for c in blocked_extra if grid.in_bounds(c)}
    extra.discard(s)
    if not comp.free[s] or not comp.free[t] or t in extra:
        return None
    penalty = None if cost_fn is None else _penalty(comp, cost_fn)
    if comp.dims == 2 and penalty is None:
        free = comp.free
        if extra:
            free = free.copy()
            for e in extra:
                free[e] = False
        parent = _jump_search(comp, s, t, free, None if extra else comp.jumps)
    else:
        parent = _search(comp, s, t, comp.overrides(extra) if extra else {}, penalty)
    if parent is None:
        return None
    chain = [t]
    while chain[-1] != s:
        chain.append(parent[chain[-1]])
    points = [comp.cell(u) for u in reversed(chain)]
    cells, pieces = [points[0]], []
    for b in points[1:]:  # consecutive points are joined by straight lines (one step in plain A*)
        a = cells[-1]
        unit = [(q > p) - (q < p) for p, q in zip(a, b, strict=True)]
        steps = max(abs(q - p) for p, q in zip(a, b, strict=True))
        cells.extend(tuple(p + k * d for p, d in zip(a, unit, strict=True)) for k in range(1, steps + 1))
        pieces.append(steps * math.sqrt(sum(map(abs, unit))))
    length = math.fsum(pieces)
    cost = length if penalty is None else length + math.fsum(penalty(comp.index(c)) for c in cells[1:])
    return Path(tuple(cells), length, cost)


def _penalty(comp: _Compiled, cost_fn: Callable[[Cell], float]) -> Callable[[int], float]:
    memo: dict[int, float] = {}

    def penalty(u: int) -> float:
        value = memo.get(u)
        if value is None:
            cell = comp.cell(u)
            value = float(cost_fn(cell))
            if not (math.isfinite(value) and value >= 0):
                raise InvalidArgument(f"astar: cost_fn{cell} returned {value!r}; "
                                      "penalties must be finite and >= 0")
            memo[u] = value
        return value

    return penalty


def _heuristic(comp: _Compiled, t: int) -> Callable[[int], float]:
    """Octile (2D) or voxel octile (3D) distance from a flat index to `t`."""
    k1, k2 = _SQRT2 - 1.0, _SQRT3 - _SQRT2
    if comp.dims == 2:
        sy = comp.strides[0]
        tx, ty = divmod(t, sy)

        def h(v: int) -> float:
            x, y = divmod(v, sy)
            dx, dy = abs(x - tx), abs(y - ty)
            return dx + k1 * dy if dx > dy else dy + k1 * dx
    else:
        sx, sy = comp.strides[0], comp.strides[1]
        tx, rest = divmod(t, sx)
        ty, tz = divmod(rest, sy)

        def h(v: int) -> float:
            x, rest = divmod(v, sx)
            y, z = divmod(rest, sy)
            a, b, c = abs(x - tx), abs(y - ty), abs(z - tz)
            if a < b:
                a, b = b, a
            if b < c:
                b, c = c, b
                if a < b:
                    a, b = b, a
            return a + k1 * b + k2 * c  # a >= b >= c

    return h


def _search(comp: _Compiled, s: int, t: int, override: dict, penalty: Callable[[int], float] | None
            ) -> dict[int, int] | None:
    """A* from flat index `s` to `t`: the parent links of a shortest path, or None.

    A heap entry is ``(f, -g, cell)``; an entry whose g is above the best known g of its cell is stale.
    """
    adj, kind, get_override, h = comp.adj, comp.kind, override.get, _heuristic(comp, t)
    heappush, heappop, inf = heapq.heappush, heapq.heappop, math.inf
    g = {s: 0.0}
    get_g = g.get
    parent: dict[int, int] = {}
    heap = [(h(s), -0.0, s)]
    while heap:
        _, neg_gu, u = heappop(heap)
        if u == t:
            return parent
        gu = -neg_gu
        if gu > g[u]:
            continue
        step = get_override(u)
        for off, cost in adj[kind[u]] if step is None else step:
            v = u + off
            gv = gu + cost if penalty is None else gu + cost + penalty(v)
            if gv < get_g(v, inf):
                g[v] = gv
                parent[v] = u
                heappush(heap, (gv + h(v), -gv, v))
    return None


def _jump_search(comp: _Compiled, s: int, t: int, free: list[bool], jumps: dict[int, list[int]] | None
                 ) -> dict[int, int] | None:
    """A* with jump point search pruning on a 2D grid, no corner cutting: parent links between jump points.

    Only the moves that may start a shortest path are followed from a cell: every move from the start;
    after a diagonal move (dx, dy) the moves (dx, 0), (0, dy) and (dx, dy); after a straight move, the same
    move, both sideways moves and the two diagonals between them. Each is followed by a jump: straight
    until a cell with a free side cell whose rear neighbour is blocked (a forced neighbour), diagonal until
    a cell from which a straight jump along one of its two components finds such a cell; the goal always
    stops a jump. Straight jumps scan `free` cell by cell, or, given `jumps` (`_Compiled.jumps`, valid
    when `free` is the grid's own), look their stop up (as in JPS+, Harabor & Grastien, ICAPS 2014).
    """
    sy = comp.strides[0]
    tx, ty = divmod(t, sy)
    h = _heuristic(comp, t)
    heappush, heappop, inf = heapq.heappush, heapq.heappop, math.inf

    def scan(u: int, d: int, side: int) -> int | None:
        while True:
            n = u + d
            if not free[n]:
                return None
            if n == t or (free[n + side] and not free[u + side]) or (free[n - side] and not free[u - side]):
                return n
            u = n

    def look_up(u: int, d: int, side: int) -> int | None:
        e = jumps[d][u]
        if (u % sy == ty if side == 1 else u // sy == tx) and (u < t <= e if d > 0 else e <= t < u):
            return t  # the goal lies on the jump: it stops there
        return e if free[e] else None

    straight = scan if jumps is None else look_up

    def diagonal(u: int, ox: int, oy: int) -> int | None:
        while free[u + ox] and free[u + oy]:
            n = u + ox + oy
            if not free[n]:
                return None
            if n == t or straight(n, ox, 1) is not None or straight(n, oy, sy) is not None:
                return n
            u = n
        return None

    g = {s: 0.0}
    parent: dict[int, int] = {}
    heap = [(h(s), -0.0, s)]
    while heap:
        _, neg_gu, u = heappop(heap)
        if u == t:
            return parent
        gu = -neg_gu
        if gu > g[u]:
            continue
        ux, uy = divmod(u, sy)
        if u == s:
            dirs = _ALL_DIRECTIONS
        else:
            px, py = divmod(parent[u], sy)
            dx, dy = (ux > px) - (ux < px), (uy > py) - (uy < py)
            if dx and dy:
                dirs = [(dx, 0), (0, dy), (dx, dy)]
            elif dx:
                dirs = [(dx, 0), (0, 1), (0, -1), (dx, 1), (dx, -1)]
            else:
                dirs = [(0, dy), (1, 0), (-1, 0), (1, dy), (-1, dy)]
        for dx, dy in dirs:
            ox = dx * sy
            if dx and dy:
                n = diagonal(u, ox, dy)
                cost = _SQRT2
            else:
                n = straight(u, ox, 1) if dx else straight(u, dy, sy)
                cost = 1.0
            if n is None:
                continue
            nx, ny = divmod(n, sy)
            gv = gu + cost * max(abs(nx - ux), abs(ny - uy))
            if gv < g.get(n, inf):
                g[n] = gv
                parent[n] = u
                heappush(heap, (gv + h(n), -gv, n))
    return None


def plan_scenarios(map_path: str | pathlib.Path, scen_path: str | pathlib.Path | None = None) -> list[dict]:
    """Run `astar` on every scenario of a Moving AI benchmark.

    Parameters
    ----------
    map_path : str or pathlib.Path
        A ``.map`` (2D) or ``.3dmap`` (3D) file.
    scen_path : str or pathlib.Path, optional
        The scenario file; by default ``MAP.scen`` (2D) or ``MAP.3dscen`` (3D) next to the map.

    Returns
    -------
    list of dict
        One ``{"start": [x, y(, z)], "goal": [...], "length": float or None, "optimal": float,
        "seconds": float}`` per scenario, in file order; ``seconds`` is the time of the `astar` call
        (the map is compiled for search before the first one, in 0.03 s for 512x512 cells and 0.4 s for
        the 105x132x105 voxel map).

    Raises
    ------
    ModelError
        If a file is missing or malformed, or a scenario's start or goal is not a free cell of the map.
    """
    map_path = str(map_path)
    three_d = map_path.endswith(".3dmap")
    if scen_path is None:
        scen_path = map_path + (".3dscen" if three_d else ".scen")
        if not pathlib.Path(scen_path).is_file():
            raise ModelError(f"{map_path}: no scenario file {scen_path} next to the map; "
                             "give the scenario file explicitly (scen_path)")
    grid = load_voxel_map(map_path) if three_d else load_movingai_map(map_path)
    comp = _compiled(grid)
    if grid.dims == 2:
        comp.jumps  # noqa: B018 -- compile the jump tables now, outside the timed searches
    results = []
    for sc in load_scenarios(scen_path):
        for what, cell in (("start", sc.start), ("goal", sc.goal)):
            if not grid.passable(cell):
                state = "blocked" if grid.in_bounds(cell) else "outside the map"
                raise ModelError(f"{scen_path}:{sc.line}: {what} {cell} is {state} in {map_path} "
                                 f"(shape {grid.shape})")
        t0 = time.perf_counter()
        path = astar(grid, sc.start, sc.goal)
        seconds = time.perf_counter() - t0
        results.append({"start": list(sc.start), "goal": list(sc.goal),
                        "length": None if path is None else path.length, "optimal": sc.optimal,
                        "seconds": seconds})
    return results


def _matches(result: dict) -> bool:
    return result["length"] is not None and abs(result["length"] - result["optimal"]) <= _TOLERANCE


def format_plan_text(results: list[dict]) -> str:
    """A table of `plan_scenarios` results, then a summary line (a match is within 1e-4 of `optimal`).

    The text has no final newline.
    """
    rows = [("start", "goal", "length", "optimal", "status", "ms")]
    for r in results:
        rows.append((",".join(map(str, r["start"])), ",".join(map(str, r["goal"])),
                     "none" if r["length"] is None else f"{r['length']:.6f}", f"{r['optimal']:.6f}",
                     "ok" if _matches(r) else "mismatch", f"{1000 * r['seconds']:.2f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(cell.rjust(w) for cell, w in zip(row, widths, strict=True)) for row in rows]
    total = sum(r["seconds"] for r in results)
    lines.append(f"{len(results)} scenarios, {sum(map(_matches, results))} match within 1e-4, "
                 f"{total:.3f} s total")
    return "\n".join(lines)
