"""Occupancy-grid worlds: Moving AI maps and scenarios, and a small text format for hand-made worlds.

Cells are tuples of ints indexed like the occupancy array: ``(x, y)`` in 2D (x is the column and y the
row of a Moving AI map, (0, 0) is the top-left corner) and ``(x, y, z)`` in 3D (z is the height level).

Movement (see `moves`) follows the Moving AI rules: 8-connected in 2D and 26-connected in 3D with costs
1 / sqrt(2) / sqrt(3), and no corner cutting: a move is legal only if every cell of the axis-aligned
bounding box of the move (the 2x2 or 2x2x2 block) is free.

World text format
-----------------
A ``.world`` file is line based; blank lines and lines whose first non-blank character is ``;`` are
ignored. Every other line starts with a keyword, or is a row of the map section above it::

    ; a courtyard patrolled by one drone and crossed by a roaming bird
    world courtyard          required, the first line: the world's name (the rest of the line)
    cell_size 2.5            optional: edge length of a cell in metres (default 1.0)
    map                      a 2D world: the rows follow, one per y, top row y = 0
    ##########
    #S.......#               '.' free, '#' blocked, 'S' start and 'G' goal (both free cells;
    #..##..G.#               each appears exactly once in the file)
    ##########
    patrol 2,1 7,1           a cyclic route of a dynamic obstacle, see below
    roam 5,2..6,2 8,1        a region where an obstacle moves nondeterministically, see below
    home 1,2                 optional: the home cell (default: the start)

A 3D world replaces ``map`` by one section per height level, ``layer 0``, ``layer 1``, ... in this order,
each with the same number of rows of the same width; its cells have three coordinates ``x,y,z``.

``patrol`` lists waypoints. Consecutive waypoints, and the last and the first, are joined by the cells of
a straight line (horizontal, vertical or diagonal, each step one legal move), so ``patrol 2,1 7,1`` goes
back and forth along row 1. Repeating a waypoint makes the obstacle wait a step. ``World.patrols`` holds
the expanded routes; the route is cyclic (the step after the last cell returns to the first).
``roam`` lists cells and boxes ``x1,y1..x2,y2`` (all cells between the two corners, inclusive, in order of
z, then y, then x); the region must be connected by legal moves, and its first cell is where the obstacle
starts. Every cell of a route or region must be free. Either line may end with ``speed=M/S``, the
obstacle's speed in metres per second (default `DEFAULT_SPEED`): the world keeps it whatever the
vehicle's control period. `dumps_world` writes this format back.

Errors
------
Every malformed input raises `bpverify.errors.ModelError` naming the file, the line and the problem, e.g.
``arena.map:7: row has 48 characters, expected 49``.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache, cached_property
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from bpverify.errors import InvalidArgument, ModelError

__all__ = ["DEFAULT_SPEED", "Cell", "Grid", "Move", "Scenario", "World", "dumps_world", "load_movingai_map",
           "load_scenarios", "load_voxel_map", "load_world", "moves", "parse_world"]

Cell = tuple[int, ...]
DEFAULT_SPEED = 0.2  # m/s of a dynamic obstacle whose world gives none

_MAP_FREE = frozenset(".GS")
_MAP_BLOCKED = frozenset("@OTW")


@dataclass(frozen=True, eq=False, repr=False)
class Grid:
    """A 2D or 3D occupancy grid.

    Parameters
    ----------
    occupied : numpy.ndarray
        Boolean array, True where a cell is blocked, indexed ``[x, y]`` or ``[x, y, z]``. It is copied and
        made read-only.
    cell_size : float
        Edge length of a cell in metres.
    name : str
        A label used in messages.

    Grids compare and hash by value (occupancy, cell size and name).
    """

    occupied: np.ndarray
    cell_size: float = 1.0
    name: str = "grid"
    free_cells: frozenset[Cell] = field(init=False, compare=False)  # every free cell, made with the grid

    def __post_init__(self):
        occ = np.array(self.occupied, dtype=bool)
        if occ.ndim not in (2, 3) or 0 in occ.shape:
            raise InvalidArgument(f"Grid needs a non-empty 2D or 3D array, got shape {occ.shape}")
        size = float(self.cell_size)
        if not (math.isfinite(size) and size > 0):
            raise InvalidArgument(f"Grid cell_size must be a positive number of metres, "
                                  f"got {self.cell_size!r}")
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "free_cells", frozenset(map(tuple, np.argwhere(~occ).tolist())))
        object.__setattr__(self, "cell_size", size)
        object.__setattr__(self, "name", str(self.name))

    @property
    def dims(self) -> int:
        """Number of dimensions, 2 or 3."""
        return self.occupied.ndim

    @cached_property
    def search(self) -> Any:
        """The grid compiled for the planner's searches (`nav_bthreads.planner`), made on first use."""
        from .planner import _Compiled  # the planner builds on this module

        return _Compiled(self)

    @property
    def shape(self) -> tuple[int, ...]:
        """Number of cells along x, y (and z)."""
        return self.occupied.shape

    def in_bounds(self, cell: Sequence[int]) -> bool:
        """True if `cell` has `dims` coordinates, all inside the grid."""
        return len(cell) == self.dims and all(0 <= c < s for c, s in zip(cell, self.shape, strict=True))

    def passable(self, cell: Sequence[int]) -> bool:
        """True if `cell` is inside the grid and free."""
        return tuple(cell) in self.free_cells

    def crop(self, origin: Sequence[int], shape: Sequence[int]) -> Grid:
        """The sub-grid of `shape` cells whose cell (0, 0[, 0]) is `origin` of this grid.

        Raises
        ------
        InvalidArgument
            If the box does not lie inside this grid or is empty.
        """
        origin, shape = _cells((origin, shape))
        if len(origin) != self.dims or len(shape) != self.dims:
            raise InvalidArgument(f"crop of a {self.dims}D grid needs {self.dims} coordinates, "
                                  f"got origin={origin} shape={shape}")
        if any(s < 1 for s in shape) or not self.in_bounds(origin) or not self.in_bounds(
                tuple(o + s - 1 for o, s in zip(origin, shape, strict=True))):
            raise InvalidArgument(f"crop origin={origin} shape={shape} does not fit in grid {self.name!r} "
                                  f"of shape {self.shape}")
        box = tuple(slice(o, o + s) for o, s in zip(origin, shape, strict=True))
        label = ",".join(f"{b.start}:{b.stop}" for b in box)
        return Grid(self.occupied[box], self.cell_size, f"{self.name}[{label}]")

    @cached_property
    def _key(self) -> tuple:
        return self.shape, self.cell_size, self.name, self.occupied.tobytes()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Grid) and self._key == other._key

    def __hash__(self) -> int:
        return hash(self._key)

    def __repr__(self) -> str:
        return (f"Grid(name={self.name!r}, shape={self.shape}, blocked={int(self.occupied.sum())}, "
                f"cell_size={self.cell_size})")


@dataclass(frozen=True)
class Move:
    """One move of the movement model.

    Attributes
    ----------
    delta : tuple of int
        Offset from the source cell to the target cell, each component in {-1, 0, 1}.
    cost : float
        1, sqrt(2) or sqrt(3): the Euclidean length of the move, in cells.
    support : tuple of tuple of int
        Offsets (from the source) of every cell of the move's bounding box except the source, the target
        included: all of them must be free for the move to be legal (no corner cutting).
    """

    delta: Cell
    cost: float
    support: tuple[Cell, ...]


@cache
def moves(dims: int) -> tuple[Move, ...]:
    """The 8 (2D) or 26 (3D) moves, in lexicographic order of `Move.delta`."""
    if dims not in (2, 3):
        raise InvalidArgument(f"moves(dims) needs dims 2 or 3, got {dims!r}")
    out = []
    for delta in product((-1, 0, 1), repeat=dims):
        if any(delta):
            corners = product(*(((0, d) if d else (0,)) for d in delta))
            out.append(Move(delta, math.sqrt(sum(map(abs, delta))), tuple(c for c in corners if any(c))))
    return tuple(out)


def _step_problem(grid: Grid, a: Cell, b: Cell) -> str | None:
    delta = tuple(q - p for p, q in zip(a, b, strict=True))
    if not any(delta):
        return None
    if any(abs(d) > 1 for d in delta):
        return f"{_fmt(a)} -> {_fmt(b)} is not a single move"
    move = next(m for m in moves(grid.dims) if m.delta == delta)
    for off in move.support:
        corner = tuple(p + o for p, o in zip(a, off, strict=True))
        if not grid.passable(corner):
            return f"the move {_fmt(a)} -> {_fmt(b)} cuts the blocked corner {_fmt(corner)}"
    return None


def _cell_problem(grid: Grid, cell: Cell) -> str | None:
    if len(cell) != grid.dims:
        return f"cell {_fmt(cell)} has {len(cell)} coordinates, expected {grid.dims}"
    if not grid.in_bounds(cell):
        return f"cell {_fmt(cell)} is outside the grid of shape {'x'.join(map(str, grid.shape))}"
    if grid.occupied[cell]:
        return f"cell {_fmt(cell)} is blocked"
    return None


def _route_problem(grid: Grid, route: tuple[Cell, ...]) -> str | None:
    if not route:
        return "a patrol route needs at least one cell"
    for cell in route:
        if problem := _cell_problem(grid, cell):
            return problem
    for i, a in enumerate(route):
        if problem := _step_problem(grid, a, route[(i + 1) % len(route)]):
            return problem
    return None


def _region_problem(grid: Grid, region: tuple[Cell, ...]) -> str | None:
    if not region:
        return "a roam region needs at least one cell"
    for cell in region:
        if problem := _cell_problem(grid, cell):
            return problem
    cells = set(region)
    if len(cells) != len(region):
        dup = next(c for i, c in enumerate(region) if c in region[:i])
        return f"roam region lists cell {_fmt(dup)} twice"
    seen, todo = {region[0]}, [region[0]]
    while todo:
        a = todo.pop()
        for m in moves(grid.dims):
            b = tuple(p + d for p, d in zip(a, m.delta, strict=True))
            if b in cells and b not in seen and _step_problem(grid, a, b) is None:
                seen.add(b)
                todo.append(b)
    if len(seen) != len(cells):
        lost = next(c for c in region if c not in seen)
        return f"roam region is not connected: {_fmt(lost)} cannot be reached from {_fmt(region[0])}"
    return None


def _fmt(cell: Sequence[int]) -> str:
    return ",".join(map(str, cell))


def _cells(items: Iterable[Iterable[int]]) -> tuple[Cell, ...]:
    try:
        return tuple(tuple(operator.index(c) for c in cell) for cell in items)
    except TypeError:
        raise InvalidArgument(f"cells must be sequences of integers, got {list(items)!r}") from None


@dataclass(frozen=True)
class World:
    """A grid with a mission (start, goal, home) and dynamic obstacles.

    Attributes
    ----------
    grid : Grid
        The static obstacles.
    start, goal : tuple of int
        Distinct free cells.
    patrols : tuple of tuple of cells
        Cyclic routes of patrolling obstacles; consecutive cells (and the last and the first) are equal
        or one legal move apart.
    roamers : tuple of tuple of cells
        Regions of free cells, each connected by legal moves, in which an obstacle moves
        nondeterministically; the first cell is where it starts.
    home : tuple of int
        A free cell; defaults to `start`.
    speeds : tuple of float
        The speed (m/s) of each dynamic obstacle, patrols first, then roamers; empty: every one at
        `DEFAULT_SPEED`. The world keeps its speeds whatever the vehicle's control period: the preflight
        refuses a period too long or too short for them.
    """

    grid: Grid
    start: Cell
    goal: Cell
    patrols: tuple[tuple[Cell, ...], ...] = ()
    roamers: tuple[tuple[Cell, ...], ...] = ()
    home: Cell | None = None
    speeds: tuple[float, ...] = ()

    def __post_init__(self):
        if not isinstance(self.grid, Grid):
            raise InvalidArgument(f"World grid must be a Grid, got {type(self.grid).__name__}")
        start, goal = _cells((self.start, self.goal))
        home = start if self.home is None else _cells((self.home,))[0]
        patrols = tuple(_cells(route) for route in self.patrols)
        roamers = tuple(_cells(region) for region in self.roamers)
        for what, cell in (("start", start), ("goal", goal), ("home", home)):
            if problem := _cell_problem(self.grid, cell):
                raise InvalidArgument(f"World {what}: {problem}")
        if start == goal:
            raise InvalidArgument(f"World start and goal are the same cell {_fmt(start)}")
        for i, route in enumerate(patrols):
            if problem := _route_problem(self.grid, route):
                raise InvalidArgument(f"World patrol {i}: {problem}")
        for i, region in enumerate(roamers):
            if problem := _region_problem(self.grid, region):
                raise InvalidArgument(f"World roamer {i}: {problem}")
        speeds = tuple(float(v) for v in self.speeds) or (DEFAULT_SPEED,) * (len(patrols) + len(roamers))
        if len(speeds) != len(patrols) + len(roamers) or not all(math.isfinite(v) and v > 0 for v in speeds):
            raise InvalidArgument(f"World speeds must be one positive speed (m/s) per dynamic obstacle "
                                  f"({len(patrols) + len(roamers)}), got {self.speeds!r}")
        for name, value in (("start", start), ("goal", goal), ("home", home), ("patrols", patrols),
                            ("roamers", roamers), ("speeds", speeds)):
            object.__setattr__(self, name, value)

    @classmethod
    def from_grid(cls, grid: Grid, start: Sequence[int], goal: Sequence[int],
                  patrols: Iterable[Iterable[Sequence[int]]] = (),
                  roamers: Iterable[Iterable[Sequence[int]]] = (),
                  home: Sequence[int] | None = None, speeds: Sequence[float] = ()) -> World:
        """Build a world from any sequences of coordinates (lists, arrays); see the class attributes."""
        return cls(grid, tuple(start), tuple(goal), tuple(tuple(r) for r in patrols),
                   tuple(tuple(r) for r in roamers), None if home is None else tuple(home), tuple(speeds))


@dataclass(frozen=True)
class Scenario:
    """One benchmark query: `optimal` is the published shortest-path length from `start` to `goal`.

    `line` is the line of the scenario file it came from (0 when built by hand); it is not compared.
    """

    start: Cell
    goal: Cell
    optimal: float
    line: int = field(default=0, compare=False)


def _read_lines(path: str | Path) -> list[str]:
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ModelError(f"{path}: cannot read the file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ModelError(f"{path}:{line}: not a text file "
                         f"(byte 0x{data[exc.start]:02x} is not UTF-8)") from None
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    return [ln.rstrip("\r") for ln in lines]


def _int(path, lineno: int, token: str, what: str, minimum: int | None = None) -> int:
    try:
        value = int(token)
    except ValueError:
        raise ModelError(f"{path}:{lineno}: {what} must be an integer, got {token!r}") from None
    if minimum is not None and value < minimum:
        raise ModelError(f"{path}:{lineno}: {what} must be at least {minimum}, got {value}")
    return value


def _float(path, lineno: int, token: str, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise ModelError(f"{path}:{lineno}: {what} must be a number, got {token!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ModelError(f"{path}:{lineno}: {what} must be a finite number >= 0, got {token!r}")
    return value


def load_movingai_map(path: str | Path) -> Grid:
    """Load a Moving AI ``.map`` file (2D) as a grid indexed ``[x, y]``.

    ``.``, ``G`` and ``S`` are free; ``@``, ``O``, ``T`` and ``W`` are blocked. The grid is named after the
    file's stem.

    Raises
    ------
    ModelError
        If the file cannot be read or is malformed (the message names the file and the line).
    """
    lines = _read_lines(path) or [""]
    if lines[0].split() != ["type", "octile"]:
        raise ModelError(f"{path}:1: expected the header line 'type octile', got {lines[0]!r}")
    size: dict[str, int] = {}
    lineno = 1
    while True:
        lineno += 1
        if lineno > len(lines):
            raise ModelError(f"{path}:{lineno}: the file ends before the 'map' line")
        words = lines[lineno - 1].split()
        if words == ["map"]:
            break
        if len(words) != 2 or words[0] not in ("height", "width") or words[0] in size:
            raise ModelError(f"{path}:{lineno}: expected 'height N', 'width N' or 'map', "
                             f"got {lines[lineno - 1]!r}")
        size[words[0]] = _int(path, lineno, words[1], words[0], minimum=1)
    missing = [k for k in ("height", "width") if k not in size]
    if missing:
        raise ModelError(f"{path}:{lineno}: the header has no '{missing[0]}' line before 'map'")
    width, height = size["width"], size["height"]
    rows = lines[lineno:lineno + height]
    if len(rows) < height:
        raise ModelError(f"{path}:{len(lines)}: the file ends after {len(rows)} map rows, expected {height}")
    extra = next((i for i in range(lineno + height, len(lines)) if lines[i].strip()), None)
    if extra is not None:
        raise ModelError(f"{path}:{extra + 1}: unexpected text after the {height} map rows")
    occupied = np.zeros((width, height), dtype=bool)
    for y, row in enumerate(rows):
        where = f"{path}:{lineno + y + 1}"
        if len(row) != width:
            raise ModelError(f"{where}: row has {len(row)} characters, expected {width}")
        bad = next((i for i, ch in enumerate(row) if ch not in _MAP_FREE and ch not in _MAP_BLOCKED), None)
        if bad is not None:
            raise ModelError(f"{where}: unexpected character {row[bad]!r} in column {bad + 1} "
                             "(expected one of . G S @ O T W)")
        occupied[:, y] = [ch in _MAP_BLOCKED for ch in row]
    return Grid(occupied, 1.0, Path(path).stem)


def load_voxel_map(path: str | Path) -> Grid:
    """Load a Moving AI ``.3dmap`` voxel file (header ``voxel X Y Z``, then one blocked ``x y z`` a line).

    Raises
    ------
    ModelError
        If the file cannot be read or is malformed (the message names the file and the line).
    """
    lines = _read_lines(path) or [""]
    head = lines[0].split()
    if len(head) != 4 or head[0] != "voxel":
        raise ModelError(f"{path}:1: expected the header line 'voxel X Y Z', got {lines[0]!r}")
    shape = tuple(_int(path, 1, tok, f"voxel size {axis}", minimum=1)
                  for tok, axis in zip(head[1:], "XYZ", strict=True))
    occupied = np.zeros(shape, dtype=bool)
    for lineno, line in enumerate(lines[1:], start=2):
        words = line.split()
        if not words:
            continue
        if len(words) != 3:
            raise ModelError(f"{path}:{lineno}: expected 'x y z' (3 integers), got {line!r}")
        cell = tuple(_int(path, lineno, tok, axis, minimum=0) for tok, axis in zip(words, "xyz", strict=True))
        if not all(c < s for c, s in zip(cell, shape, strict=True)):
            raise ModelError(f"{path}:{lineno}: voxel {_fmt(cell)} is outside the map of size "
                             f"{'x'.join(map(str, shape))}")
        occupied[cell] = True
    return Grid(occupied, 1.0, Path(path).stem)


def load_scenarios(path: str | Path) -> list[Scenario]:
    """Load a Moving AI scenario file: ``.3dscen`` (3D) or otherwise ``.scen`` (2D).

    A ``.scen`` file starts with ``version 1`` or ``version 1.0`` and has 9 tab-separated fields a line:
    bucket, map, map width, map height, start x, start y, goal x, goal y, optimal length. A ``.3dscen`` file
    starts with ``version 1`` and the map's name, then ``sx sy sz gx gy gz optimal heuristic_ratio``.

    Raises
    ------
    ModelError
        If the file cannot be read or is malformed (the message names the file and the line).
    """
    lines = _read_lines(path) or [""]
    three_d = str(path).endswith(".3dscen")
    versions = (["version", "1"],) if three_d else (["version", "1"], ["version", "1.0"])
    if lines[0].split() not in versions:
        raise ModelError(f"{path}:1: expected {' or '.join(repr(' '.join(v)) for v in versions)}, "
                         f"got {lines[0]!r}")
    if not three_d:
        return [_scenario_2d(path, n, line) for n, line in enumerate(lines[1:], start=2) if line.strip()]
    if len(lines) < 2 or len(lines[1].split()) != 1:
        raise ModelError(f"{path}:2: expected the map's file name, got {(lines + [''])[1]!r}")
    return [_scenario_3d(path, n, line) for n, line in enumerate(lines[2:], start=3) if line.strip()]


def _scenario_2d(path, lineno: int, line: str) -> Scenario:
    fields = line.split("\t")
    if len(fields) != 9:
        raise ModelError(f"{path}:{lineno}: expected 9 tab-separated fields (bucket, map, width, height, "
                         f"start x, start y, goal x, goal y, optimal length), found {len(fields)}")
    _int(path, lineno, fields[0], "bucket", minimum=0)
    width = _int(path, lineno, fields[2], "map width", minimum=1)
    height = _int(path, lineno, fields[3], "map height", minimum=1)
    nums = [_int(path, lineno, tok, what, minimum=0) for tok, what in
            zip(fields[4:8], ("start x", "start y", "goal x", "goal y"), strict=True)]
    for (x, y), what in ((nums[:2], "start"), (nums[2:], "goal")):
        if x >= width or y >= height:
            raise ModelError(f"{path}:{lineno}: {what} {x},{y} is outside the {width}x{height} map")
    return Scenario((nums[0], nums[1]), (nums[2], nums[3]), _float(path, lineno, fields[8], "optimal length"),
                    lineno)


def _scenario_3d(path, lineno: int, line: str) -> Scenario:
    fields = line.split()
    if len(fields) != 8:
        raise ModelError(f"{path}:{lineno}: expected 8 fields (sx sy sz gx gy gz optimal_length "
                         f"heuristic_ratio), found {len(fields)}")
    nums = [_int(path, lineno, tok, what, minimum=0) for tok, what in
            zip(fields[:6], ("sx", "sy", "sz", "gx", "gy", "gz"), strict=True)]
    _float(path, lineno, fields[7], "heuristic ratio")
    optimal = _float(path, lineno, fields[6], "optimal length")
    return Scenario(tuple(nums[:3]), tuple(nums[3:]), optimal, lineno)


_KEYWORDS = frozenset(("world", "cell_size", "map", "layer", "patrol", "roam", "home"))
_ROW_CHARS = frozenset(".#SG")


def load_world(path: str | Path) -> World:
    """Load a hand-made ``.world`` file (the format is described in the module docstring).

    Raises
    ------
    ModelError
        If the file cannot be read or is malformed (the message names the file and the line).
    """
    return parse_world("\n".join(_read_lines(path)), str(path))


def parse_world(text: str, source: str = "<world>") -> World:
    """Parse the text of a ``.world`` file; `source` names it in error messages."""
    name, cell_size, sections = None, 1.0, None
    layers: list[tuple[int, list[tuple[int, str]]]] = []
    keyed: list[tuple[int, str, list[str]]] = []
    last = 0
    for lineno, raw in enumerate(text.split("\n"), start=1):
        line = raw.strip()
        if not line or line.startswith(";"):
            continue
        last = lineno
        word, *args = line.split()
        where = f"{source}:{lineno}"
        if name is None:
            if word != "world" or not args:
                raise ModelError(f"{where}: a world file starts with 'world NAME', got {line!r}")
            name = line[len("world"):].strip()
        elif word == "world":
            raise ModelError(f"{where}: a second 'world' line")
        elif word == "cell_size":
            if len(args) != 1 or layers:
                raise ModelError(f"{where}: 'cell_size METRES' takes one number and comes before the map")
            cell_size = _float(source, lineno, args[0], "cell_size")
            if cell_size == 0:
                raise ModelError(f"{where}: cell_size must be positive")
        elif word in ("map", "layer"):
            if keyed:
                raise ModelError(f"{where}: map sections come before the patrol, roam and home lines")
            sections = _section(where, word, args, sections, len(layers))
            layers.append((lineno, []))
        elif word in _KEYWORDS:
            keyed.append((lineno, word, args))
        elif sections is None or keyed or args:  # map rows have no spaces
            raise ModelError(f"{where}: expected a keyword ({', '.join(sorted(_KEYWORDS))}), got {line!r}")
        else:
            bad = next((i for i, ch in enumerate(line) if ch not in _ROW_CHARS), None)
            if bad is not None:
                raise ModelError(f"{where}: unexpected character {line[bad]!r} in column {bad + 1} of a map "
                                 "row (rows use '.' free, '#' blocked, 'S' start, 'G' goal)")
            layers[-1][1].append((lineno, line))
    if name is None:
        raise ModelError(f"{source}:1: empty world file (it starts with 'world NAME')")
    if not layers:
        raise ModelError(f"{source}:{last}: no 'map' or 'layer 0' section")
    grid, marks = _grid_from_layers(source, name, cell_size, sections == "map", layers)
    for mark, what in (("S", "start"), ("G", "goal")):
        if mark not in marks:
            raise ModelError(f"{source}:{last}: no '{mark}' ({what}) mark in the map")
    patrols, roamers, home, speeds = [], [], None, {"patrol": [], "roam": []}
    for lineno, word, args in keyed:
        where = f"{source}:{lineno}"
        if word in ("patrol", "roam"):
            given = [a for a in args if a.startswith("speed=")]
            args = [a for a in args if not a.startswith("speed=")]
            if len(given) > 1:
                raise ModelError(f"{where}: {word} takes at most one speed=M/S")
            speed = _float(source, lineno, given[0][len("speed="):], "speed") if given else DEFAULT_SPEED
            if not speed > 0:
                raise ModelError(f"{where}: {word}: speed must be positive (m/s), got {speed:g}")
            speeds[word].append(speed)
        if word == "home":
            if home is not None or len(args) != 1:
                raise ModelError(f"{where}: 'home CELL' takes one cell and appears at most once")
            home = _parse_cell(where, args[0], grid.dims)
            problem = _cell_problem(grid, home)
        elif word == "patrol":
            route = _expand_patrol(where, grid, [_parse_cell(where, a, grid.dims) for a in args])
            problem = _route_problem(grid, route)
            patrols.append(route)
        else:
            region = tuple(c for a in args for c in _parse_box(where, a, grid.dims))
            problem = _region_problem(grid, region)
            roamers.append(region)
        if problem:
            raise ModelError(f"{where}: {word}: {problem}")
    return World(grid, marks["S"], marks["G"], tuple(patrols), tuple(roamers), home,
                 tuple(speeds["patrol"] + speeds["roam"]))


def _section(where: str, word: str, args: list[str], sections: str | None, count: int) -> str:
    if word == "map":
        if args or sections is not None:
            raise ModelError(f"{where}: 'map' takes no argument and a world has one map (or layers instead)")
        return "map"
    if sections == "map":
        raise ModelError(f"{where}: a 2D world (with 'map') has no layers")
    if args != [str(count)]:
        raise ModelError(f"{where}: expected 'layer {count}' (layers are numbered 0, 1, 2, ... in order), "
                         f"got {' '.join([word, *args])!r}")
    return "layer"


def _grid_from_layers(source: str, name: str, cell_size: float, flat: bool,
                      layers: list[tuple[int, list[tuple[int, str]]]]) -> tuple[Grid, dict[str, Cell]]:
    head, first = layers[0]
    if not first:
        raise ModelError(f"{source}:{head}: the map section has no rows")
    height, width = len(first), len(first[0][1])
    occupied = np.zeros((width, height, len(layers)), dtype=bool)
    marks: dict[str, Cell] = {}
    for z, (head, rows) in enumerate(layers):
        if len(rows) != height:
            raise ModelError(f"{source}:{head}: layer {z} has {len(rows)} rows, "
                             f"expected {height} like layer 0")
        for y, (lineno, row) in enumerate(rows):
            if len(row) != width:
                raise ModelError(f"{source}:{lineno}: row has {len(row)} characters, expected {width}")
            occupied[:, y, z] = [ch == "#" for ch in row]
            for x, ch in enumerate(row):
                if ch in "SG":
                    if ch in marks:
                        raise ModelError(f"{source}:{lineno}: a second '{ch}' mark (the first is at "
                                         f"{_fmt(marks[ch])})")
                    marks[ch] = (x, y) if flat else (x, y, z)
    return Grid(occupied[:, :, 0] if flat else occupied, cell_size, name), marks


def _parse_cell(where: str, token: str, dims: int) -> Cell:
    parts = token.split(",")
    try:
        cell = tuple(int(p) for p in parts)
    except ValueError:
        cell = ()
    if len(cell) != dims:
        raise ModelError(f"{where}: expected a cell {'x,y' if dims == 2 else 'x,y,z'} "
                         f"(integers separated by commas), got {token!r}")
    return cell


def _parse_box(where: str, token: str, dims: int) -> list[Cell]:
    ends = token.split("..")
    if len(ends) == 1:
        return [_parse_cell(where, token, dims)]
    if len(ends) != 2:
        raise ModelError(f"{where}: expected a cell or a box CELL..CELL, got {token!r}")
    a, b = (_parse_cell(where, e, dims) for e in ends)
    axes = [range(min(p, q), max(p, q) + 1) for p, q in zip(a, b, strict=True)]
    return [tuple(reversed(c)) for c in product(*reversed(axes))]


def _expand_patrol(where: str, grid: Grid, waypoints: list[Cell]) -> tuple[Cell, ...]:
    if not waypoints:
        raise ModelError(f"{where}: 'patrol' needs at least one cell")
    route = [waypoints[0]]
    for i, b in enumerate([*waypoints[1:], waypoints[0]]):
        a = route[-1]
        delta = [q - p for p, q in zip(a, b, strict=True)]
        steps = {abs(d) for d in delta if d}
        if len(steps) > 1:
            raise ModelError(f"{where}: patrol waypoint {_fmt(b)} is not on a straight line (horizontal, "
                             f"vertical or diagonal) from {_fmt(a)}")
        unit = [(d > 0) - (d < 0) for d in delta]
        line = [tuple(p + k * u for p, u in zip(a, unit, strict=True))
                for k in range(1, max(steps, default=0) + 1)]
        if i == len(waypoints) - 1:
            route.extend(line[:-1])  # the closing segment ends at the first waypoint, already in the route
        else:
            route.extend(line or [b])  # a repeated waypoint is a wait
    return tuple(route)


def dumps_world(world: World) -> str:
    """The ``.world`` text of `world`; `parse_world` of it gives back an equal world."""
    grid = world.grid
    occ = grid.occupied if grid.dims == 3 else grid.occupied[:, :, None]
    lines = [f"world {grid.name}", f"cell_size {grid.cell_size!r}"]
    marks = {world.start: "S", world.goal: "G"}
    for z in range(occ.shape[2]):
        lines.append("map" if grid.dims == 2 else f"layer {z}")
        for y in range(occ.shape[1]):
            cells = [(x, y) if grid.dims == 2 else (x, y, z) for x in range(occ.shape[0])]
            lines.append("".join(marks.get(c, "#" if occ[c[0], y, z] else ".") for c in cells))
    speeds = iter(world.speeds)
    for route in world.patrols:
        lines.append("patrol " + " ".join(_fmt(c) for c in _waypoints(route)) + f" speed={next(speeds)!r}")
    for region in world.roamers:
        lines.append("roam " + " ".join(_fmt(c) for c in region) + f" speed={next(speeds)!r}")
    if world.home != world.start:
        lines.append(f"home {_fmt(world.home)}")
    return "\n".join(lines) + "\n"


def _waypoints(route: tuple[Cell, ...]) -> list[Cell]:
    """The waypoints whose expansion by `_expand_patrol` is `route`: drop cells inside straight runs."""
    def step(a: Cell, b: Cell) -> Cell:
        return tuple(q - p for p, q in zip(a, b, strict=True))

    n = len(route)
    kept = [route[0]]
    for i in range(1, n):
        d_in, d_out = step(route[i - 1], route[i]), step(route[i], route[(i + 1) % n])
        if d_in != d_out or not any(d_in):
            kept.append(route[i])
    return kept
