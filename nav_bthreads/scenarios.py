"""Seeded random navigation scenarios: worlds, start / goal pairs, moving and hidden obstacles.

`make_scenario(seed, ...)` draws one reproducible scenario: the same arguments give the same world on any
machine (numpy's PCG64 seeded with `seed`). A map is a crop of a Moving AI map (`source="movingai"`: the
shipped Berlin street map, and the Moving AI test maps of a checkout) or a generated one of a given
obstacle `density` (`source="random"`, 2D or 3D). Start and goal are drawn among the free cells of the
map's largest connected part so that their optimal distance is at least half the crop's size. Then:

- ``movers`` patrols (1-4) whose routes cross the optimal route: a straight line of free cells across it,
  meeting it in the crossing cell alone (a line stops short of any other cell of the route, so that no
  patrol flies along it), flown there and back, with a random phase and a random speed (the lap a whole
  number of control periods, as `NavPlan.schedule` needs);
- ``roamers``: random walkers in a 3 x 3 region on the optimal route that does not cut the start from the
  goal (some route at flight level keeps out of the region; the region may still force a detour);
- ``hidden`` static obstacles on the optimal route that only the lidar finds (the map shows them free).

Cells near the start and the goal stay clear of all of them. The scenario's `describe` is what an
experiment's run row carries as its ``scenario`` object.
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from bpverify.errors import InvalidArgument

from .planner import astar
from .worlds import DEFAULT_SPEED, Grid, World, load_movingai_map

__all__ = ["SOURCES", "Scenario", "make_scenario", "movingai_maps"]

SOURCES = ("random", "movingai")
_MAPS = Path(__file__).resolve().parent / "maps"
_TEST_MAPS = Path(__file__).resolve().parent.parent / "tests" / "data" / "movingai"
_SPEEDS = (0.08, 0.25)  # m/s: the patrols' speeds (at most (1 m - 2 x 0.25 m) / 2 s: the default model's bound)
_PERIOD = 2.0  # s: the control period the patrols' laps are whole multiples of (NavOptions.period)
_TRIES = 200
_MIN_LINE = 4  # cells in a patrol's line: a shorter one in a corridor would bar it for good
_LINES = {2: ((1, 0), (0, 1)), 3: ((1, 0, 0), (0, 1, 0))}  # the directions a patrol's line may take
_FLIGHT_LEVEL = 1  # 3D: the lowest level the UAV flies at (the models' NavOptions.min_height)


@dataclass(frozen=True)
class Scenario:
    """One drawn scenario: the world, the hidden cells, and how it was drawn."""

    seed: int
    source: str
    map: str
    origin: tuple[int, ...]  # where the crop starts in its map
    world: World
    hidden: tuple[tuple[int, ...], ...]
    optimal: float  # the optimal route's length (cells), hidden obstacles unknown
    optimal_known: float  # the optimal route's length with the hidden obstacles known

    def describe(self) -> dict:
        """The JSON object of a run row's ``scenario``."""
        w = self.world
        return {"seed": self.seed, "source": self.source, "map": self.map, "origin": list(self.origin),
                "shape": list(w.grid.shape), "start": list(w.start), "goal": list(w.goal),
                "optimal_length": round(self.optimal, 6), "optimal_length_known": round(self.optimal_known, 6),
                "patrols": [[list(c) for c in r] for r in w.patrols], "roamers": [[list(c) for c in r]
                                                                                   for r in w.roamers],
                "speeds": list(w.speeds), "hidden": [list(c) for c in self.hidden]}


def movingai_maps() -> list[Path]:
    """The 2D Moving AI maps scenarios crop: the shipped one, and those of a checkout's test data."""
    found = {p.name: p for p in sorted(_MAPS.glob("*.map"))}
    if _TEST_MAPS.is_dir():
        found.update((p.name, p) for p in sorted(_TEST_MAPS.glob("*/*.map")) if p.name not in found)
    return [found[k] for k in sorted(found)]


@functools.lru_cache(maxsize=64)  # an experiment draws a scenario to check it, then its model draws it again
def make_scenario(seed: int, source: str = "random", dims: int = 2, size: int = 12, density: float = 0.2,
                  movers: int = 2, roamers: int = 0, hidden: int = 0) -> Scenario:
    """Draw scenario `seed` (see the module's docstring); `InvalidArgument` for arguments out of range or a
    draw that finds no valid scenario in its tries."""
    if source not in SOURCES:
        raise InvalidArgument(f"scenario source must be one of {', '.join(SOURCES)}, got {source!r}")
    if dims not in (2, 3) or (source == "movingai" and dims != 2):
        raise InvalidArgument(f"scenario dims must be 2 or 3 (Moving AI crops are 2D), got dims={dims!r}")
    if not 6 <= size <= 64 or not 0 <= density < 0.5:
        raise InvalidArgument(f"scenario size must be in 6..64 and density in [0, 0.5), got size={size!r}, "
                              f"density={density!r}")
    if not 0 <= movers <= 4 or not 0 <= roamers <= 2 or not 0 <= hidden <= 4:
        raise InvalidArgument(f"scenario movers must be in 0..4, roamers in 0..2, hidden in 0..4; got "
                              f"movers={movers!r}, roamers={roamers!r}, hidden={hidden!r}")
    rng = np.random.default_rng(seed)
    for _ in range(_TRIES):
        drawn = _draw(rng, seed, source, dims, size, density, movers, roamers, hidden)
        if drawn is not None:
            return drawn
    raise InvalidArgument(f"scenario {seed}: no valid {source} scenario of size {size} in {_TRIES} draws")


def _draw(rng: np.random.Generator, seed: int, source: str, dims: int, size: int, density: float, movers: int,
          roamers: int, hidden: int) -> Scenario | None:
    if source == "movingai":
        maps = movingai_maps()
        path = maps[int(rng.integers(len(maps)))]
        full = _load(path)
        if min(full.shape) < size:
            return None
        origin = tuple(int(rng.integers(s - size + 1)) for s in full.shape)
        occ = full.crop(origin, (size, size)).occupied.copy()
        name = path.name
    else:
        shape = (size, size) if dims == 2 else (size, size, max(3, size // 3))
        occ = rng.random(shape) < density
        if dims == 3:  # buildings: a blocked cell blocks the column below it
            occ = np.flip(np.logical_or.accumulate(np.flip(occ, axis=2), axis=2), axis=2)
            occ[..., -1] = False  # the top level stays open
        origin, name = (0,) * dims, "random"
    grid = Grid(occ, 1.0, name)
    free = [tuple(int(x) for x in c) for c in np.argwhere(~occ)]
    if dims == 3:
        free = [c for c in free if c[2] == 0 or occ[c[:2] + (c[2] - 1,)]]  # on the ground or on a roof
    part = _largest_part(grid, free)
    if len(part) < size:
        return None
    start = part[int(rng.integers(len(part)))]
    far = [c for c in part if math.dist(c, start) >= size / 2]
    if not far:
        return None
    goal = far[int(rng.integers(len(far)))]
    if dims == 3 and (start[2] != 0 or goal[2] != 0):
        return None  # take off and land on the ground
    route = astar(grid, start, goal)
    if route is None or route.length < size / 2:
        return None
    cells = route.cells
    keep_out = {n for c in (start, goal) for n in _near(grid, c, 1)}
    body = [c for c in cells[1:-1] if c not in keep_out]
    hidden_cells: list[tuple[int, ...]] = []
    for _ in range(hidden):
        choices = [c for c in body if c not in hidden_cells]
        if not choices:
            return None
        hidden_cells.append(choices[int(rng.integers(len(choices)))])
    known = grid
    if hidden_cells:
        occ2 = occ.copy()
        for c in hidden_cells:
            occ2[c] = True
        known = Grid(occ2, 1.0, name)
        detour = astar(known, start, goal)
        if detour is None:
            return None
        optimal_known = detour.length
    else:
        optimal_known = route.length
    taken = set(hidden_cells) | keep_out
    patrols, speeds = [], []
    for _ in range(movers):
        patrol = _patrol(rng, known, cells, taken)
        if patrol is None:
            return None
        taken |= {n for c in patrol for n in _near(known, c, 1)}
        lap = 2.0 * (len(patrol) // 2)  # m: out and back along the line
        laps = max(1, math.ceil(lap / (float(rng.uniform(*_SPEEDS)) * _PERIOD)))
        speeds.append(lap / (laps * _PERIOD))  # exactly: the schedule needs the lap a whole number of periods
        phase = int(rng.integers(len(patrol)))
        patrols.append(patrol[phase:] + patrol[:phase])
    regions = []
    for _ in range(roamers):
        choices = [c for c in body if not any(n in taken for n in _near(known, c, 1))]
        if not choices:
            return None
        centre = choices[int(rng.integers(len(choices)))]
        region = [c for c in _near(known, centre, 1) if known.passable(c)]
        if _cuts(known, start, goal, region):
            return None
        region.remove(centre)
        regions.append([centre, *region])
        taken |= {n for c in region for n in _near(known, c, 1)}
        speeds.append(DEFAULT_SPEED)
    try:
        world = World.from_grid(known, start, goal, patrols=patrols, roamers=regions, speeds=speeds)
    except InvalidArgument:  # a diagonal patrol that cuts a corner
        return None
    return Scenario(seed, source, name, origin, world, tuple(hidden_cells), route.length, optimal_known)


@functools.lru_cache(maxsize=16)
def _load(path: Path) -> Grid:
    return load_movingai_map(path)


def _near(grid: Grid, c: tuple[int, ...], r: int) -> list[tuple[int, ...]]:
    """The cells of `grid` within Chebyshev distance `r` of `c`."""
    ranges = [range(max(0, x - r), min(s, x + r + 1)) for x, s in zip(c, grid.shape, strict=True)]
    return list(itertools.product(*ranges))


def _largest_part(grid: Grid, free: list[tuple[int, ...]]) -> list[tuple[int, ...]]:
    """The cells of `free` in the largest part of the free space connected through faces and corners (the
    route found between two of them confirms the planner's moves connect them), in a fixed order."""
    labels, _ = ndimage.label(~grid.occupied, structure=np.ones((3,) * grid.dims, dtype=bool))
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    best = int(np.argmax(counts))
    return sorted(c for c in free if labels[c] == best)


def _cuts(grid: Grid, start: tuple[int, ...], goal: tuple[int, ...], region: list[tuple[int, ...]]) -> bool:
    """Whether every route from `start` to `goal` sweeps a cell of `region` (in 3D, at flight level)."""
    blocked = set(region)
    if grid.dims == 3:
        start, goal = start[:2] + (_FLIGHT_LEVEL,), goal[:2] + (_FLIGHT_LEVEL,)
        blocked |= {(x, y, z) for x in range(grid.shape[0]) for y in range(grid.shape[1]) for z in range(_FLIGHT_LEVEL)}
    return astar(grid, start, goal, blocked_extra=frozenset(blocked)) is None


def _patrol(rng: np.random.Generator, grid: Grid, route: tuple, taken: set) -> list[tuple[int, ...]] | None:
    """A cyclic patrol route across `route`: a straight line of free cells through one of its cells,
    along an axis other than the route's there, up to 4 cells to each side (short of `taken` cells and of
    the route's other cells) and `_MIN_LINE` in all, flown out and back; None if no crossing has room."""
    on_route = set(route)
    for i in rng.permutation(np.arange(2, len(route) - 2)):
        here = np.array(route[i])
        if route[i] in taken:
            continue
        step = tuple(int(x) for x in np.array(route[i + 1]) - here)
        lines = [d for d in _LINES[len(step)] if d != step and tuple(-x for x in d) != step]
        across = np.array(lines[int(rng.integers(len(lines)))])
        sides = []
        for sign in (-1, 1):
            side = []
            for k in range(1, int(rng.integers(2, 5)) + 1):
                c = tuple(int(x) for x in here + sign * k * across)
                if not grid.passable(c) or c in taken or c in on_route:
                    break
                side.append(c)
            sides.append(side)
        if len(sides[0]) + len(sides[1]) >= _MIN_LINE - 1:
            line = sides[0][::-1] + [route[i]] + sides[1]
            return line + line[-2:0:-1]
    return None
