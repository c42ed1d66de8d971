"""A* with the Moving AI movement rules (nav_bthreads.planner), checked against the published optima."""

from __future__ import annotations

import heapq
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from helpers import MOVINGAI  # noqa: E402

from bpverify.errors import InvalidArgument, ModelError
from nav_bthreads.planner import astar, format_plan_text, neighbors, plan_scenarios
from nav_bthreads.worlds import (
    Grid,
    load_movingai_map,
    load_scenarios,
    load_voxel_map,
    load_world,
    parse_world,
)

WORLDS = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds"
SQRT2, SQRT3 = math.sqrt(2), math.sqrt(3)


def _benchmarks() -> list[tuple[Path, Path]]:
    pairs = [(MOVINGAI / "grid" / "arena.map", MOVINGAI / "grid" / "arena.map.scen"),
             (MOVINGAI / "grid" / "maze512-32-9.map", MOVINGAI / "grid" / "maze512-32-9.map.scen"),
             (MOVINGAI / "voxel" / "Simple.3dmap", MOVINGAI / "voxel" / "Simple.3dmap.3dscen")]
    pairs += [(m, next(MOVINGAI.glob(f"mapf/{m.stem}-*.scen"))) for m in sorted(MOVINGAI.glob("mapf/*.map"))]
    return pairs


def _sample(scenarios: list, k: int = 15) -> list:
    """`k` scenarios spread over the file sorted by length, from the shortest to the longest."""
    ordered = sorted(scenarios, key=lambda s: (s.optimal, s.line))
    return [ordered[round(i * (len(ordered) - 1) / (k - 1))] for i in range(k)]


def _load(path: Path) -> Grid:
    return load_voxel_map(path) if path.suffix == ".3dmap" else load_movingai_map(path)


def _assert_valid(grid: Grid, path, start, goal, blocked_extra=frozenset()):
    assert path.cells[0] == tuple(start) and path.cells[-1] == tuple(goal)
    length = 0.0
    for a, b in zip(path.cells, path.cells[1:], strict=False):
        step = dict(neighbors(grid, a, blocked_extra - {tuple(start)}))
        assert b in step, f"{a} -> {b} is not a legal move"
        length += step[b]
    assert path.length == pytest.approx(length, abs=1e-9)


def test_the_benchmark_pairs_cover_every_scenario_file():
    assert {scen.name for _, scen in _benchmarks()} == {p.name for p in MOVINGAI.glob("*/*scen")}


@pytest.mark.parametrize("map_path, scen_path", _benchmarks(), ids=lambda p: p.name)
def test_sample_reproduces_published_optimum(map_path, scen_path):
    grid = _load(map_path)
    for sc in _sample(load_scenarios(scen_path)):
        path = astar(grid, sc.start, sc.goal)
        assert path is not None and abs(path.length - sc.optimal) <= 1e-4, (scen_path.name, sc.line)
        assert path.cost == path.length
        _assert_valid(grid, path, sc.start, sc.goal)


@pytest.mark.parametrize("name", ["maze-32-32-2", "room-32-32-4", "den312d"])
def test_plain_astar_with_zero_penalty_reproduces_published_optimum(name):
    """A `cost_fn` switches the 2D search from jump point search to plain A*: both must be optimal."""
    grid = load_movingai_map(MOVINGAI / "mapf" / f"{name}.map")
    for sc in _sample(load_scenarios(next(MOVINGAI.glob(f"mapf/{name}-*.scen"))), 8):
        path = astar(grid, sc.start, sc.goal, cost_fn=lambda cell: 0.0)
        assert abs(path.length - sc.optimal) <= 1e-4 and path.cost == path.length


def _dijkstra(grid: Grid, start, goal, blocked_extra=frozenset(), cost_fn=None) -> float | None:
    """The reference: Dijkstra over `neighbors`, the start exempt from `blocked_extra`."""
    start, goal = tuple(start), tuple(goal)
    if start == goal:
        return 0.0
    extra = blocked_extra - {start}
    dist, heap = {start: 0.0}, [(0.0, start)]
    while heap:
        d, u = heapq.heappop(heap)
        if u == goal:
            return d
        if d > dist[u]:
            continue
        for v, step in neighbors(grid, u, extra):
            dv = d + step + (cost_fn(v) if cost_fn else 0.0)
            if dv < dist.get(v, math.inf):
                dist[v] = dv
                heapq.heappush(heap, (dv, v))
    return None


@pytest.mark.parametrize("dims", [2, 3])
def test_random_grids_match_dijkstra(dims):
    rng = np.random.default_rng(7 + dims)
    checked = 0
    for _ in range(150 if dims == 2 else 60):
        shape = tuple(int(n) for n in rng.integers(2, 14 if dims == 2 else 6, size=dims))
        grid = Grid(rng.random(shape) < rng.uniform(0.0, 0.45))
        free = [tuple(int(c) for c in cell) for cell in np.argwhere(~grid.occupied)]
        if len(free) < 2:
            continue
        for _ in range(3):
            start, goal = (free[i] for i in rng.integers(len(free), size=2))
            extra = frozenset(free[i] for i in rng.integers(len(free), size=int(rng.integers(0, 4))))
            for cost_fn in (None, lambda c: 0.0, lambda c: 0.3 * (sum(c) % 3)):
                path = astar(grid, start, goal, extra, cost_fn)
                expected = _dijkstra(grid, start, goal, extra, cost_fn)
                if expected is None:
                    assert path is None
                else:
                    assert path.cost == pytest.approx(expected, abs=1e-9)
                    _assert_valid(grid, path, start, goal, extra)
                    assert not set(path.cells[1:]) & extra
                checked += 1
    assert checked > 400


def test_no_corner_cutting_in_2d():
    grid = parse_world("world w\nmap\nS.\n#G\n").grid  # S at (0, 0), blocked (0, 1), G at (1, 1)
    assert dict(neighbors(grid, (0, 0))) == {(1, 0): 1.0}
    path = astar(grid, (0, 0), (1, 1))
    assert path.cells == ((0, 0), (1, 0), (1, 1)) and path.length == 2.0
    assert astar(grid, (1, 1), (0, 0)).length == 2.0
    diagonal_wall = Grid(np.array([[False, True], [True, False]]))
    assert astar(diagonal_wall, (0, 0), (1, 1)) is None
    assert list(neighbors(diagonal_wall, (0, 0))) == []
    open_grid = Grid(np.zeros((2, 2), dtype=bool))
    assert astar(open_grid, (0, 0), (1, 1)).cells == ((0, 0), (1, 1))
    assert dict(neighbors(open_grid, (0, 0))) == {(0, 1): 1.0, (1, 0): 1.0, (1, 1): SQRT2}


def test_3d_moves_need_their_whole_bounding_box_free():
    occupied = np.zeros((2, 2, 2), dtype=bool)
    occupied[1, 0, 0] = True
    grid = Grid(occupied)
    # (1,1,1), (1,1,0), (1,0,1) all have (1,0,0) in their bounding box
    assert dict(neighbors(grid, (0, 0, 0))) == {(0, 0, 1): 1.0, (0, 1, 0): 1.0, (0, 1, 1): SQRT2}
    assert astar(grid, (0, 0, 0), (1, 1, 1)).length == pytest.approx(1 + SQRT2)
    assert astar(Grid(np.zeros((2, 2, 2))), (0, 0, 0), (1, 1, 1)).length == pytest.approx(SQRT3)
    occupied = np.zeros((2, 2, 2), dtype=bool)
    occupied[1, 1, 0] = True  # a corner of the box of (0,0,0) -> (1,1,1), but of no axis move
    assert astar(Grid(occupied), (0, 0, 0), (1, 1, 1)).length == pytest.approx(1 + SQRT2)
    assert (1, 0, 0) in dict(neighbors(Grid(occupied), (0, 0, 0)))


def test_blocked_extra_forces_a_detour():
    grid = Grid(np.zeros((5, 5), dtype=bool))
    assert astar(grid, (0, 2), (4, 2)).length == 4.0
    wall = frozenset((2, y) for y in range(1, 4))
    path = astar(grid, (0, 2), (4, 2), blocked_extra=wall)
    # around the wall's end: no diagonal past (2, 1) or (2, 3)
    assert not set(path.cells) & wall and path.length == pytest.approx(4 + 2 * SQRT2)
    _assert_valid(grid, path, (0, 2), (4, 2), wall)
    path3 = astar(Grid(np.zeros((5, 5, 1), dtype=bool)), (0, 2, 0), (4, 2, 0),
                  blocked_extra=frozenset((2, y, 0) for y in range(1, 4)))
    assert path3.length == pytest.approx(4 + 2 * SQRT2)
    # the start is exempt (the vehicle is there); cells outside the grid are ignored
    assert astar(grid, (0, 2), (4, 2), blocked_extra=frozenset({(0, 2), (9, 9)})).length == 4.0
    # a blocked corner forbids the diagonal past it too
    assert astar(grid, (0, 0), (1, 1), blocked_extra=frozenset({(1, 0)})).length == 2.0


def test_tower_world_blocked_ground_passage_forces_a_climb():
    tower = load_world(WORLDS / "tower.world")
    ground = astar(tower.grid, tower.start, tower.goal)
    assert ground.length == 8.0 and all(z == 0 for *_, z in ground.cells)
    closed = frozenset((7, 2, z) for z in range(3))
    climb = astar(tower.grid, tower.start, tower.goal, blocked_extra=closed)
    assert climb.length > ground.length and max(z for *_, z in climb.cells) == 2


def test_unreachable_goal_gives_none():
    grid = parse_world("world w\nmap\nS.#..\n..#.G\n").grid
    assert astar(grid, (0, 0), (4, 1)) is None
    assert astar(grid, (0, 0), (2, 0)) is None  # the goal is blocked
    assert astar(grid, (0, 0), (1, 1), blocked_extra=frozenset({(1, 1)})) is None
    assert astar(grid, (0, 0), (1, 1), cost_fn=lambda c: 1.0).cost == pytest.approx(SQRT2 + 1.0)
    assert astar(grid, (2, 0), (3, 0)) is None  # the start is blocked
    assert astar(grid, (1, 1), (1, 1)).cells == ((1, 1),)


def test_cost_fn_penalises_entered_cells():
    grid = Grid(np.zeros((5, 3), dtype=bool))
    middle = astar(grid, (0, 1), (4, 1))
    assert middle.cells == tuple((x, 1) for x in range(5))
    path = astar(grid, (0, 1), (4, 1), cost_fn=lambda c: 5.0 if c[1] == 1 and 0 < c[0] < 4 else 0.0)
    assert path.length == pytest.approx(2 * SQRT2 + 2) and path.cost == path.length  # it leaves the row
    assert all(y != 1 for _, y in path.cells[1:-1])
    path = astar(grid, (0, 1), (4, 1), cost_fn=lambda c: 1.0 + 10 * (c == (0, 1)))
    assert path.length == 4.0 and path.cost == 8.0  # the start is not entered: its penalty does not count
    path = astar(grid, (0, 1), (4, 1), cost_fn=lambda c: 2.0 + 3.0 * (c[1] == 1 and 0 < c[0] < 4))
    assert path.length == pytest.approx(2 * SQRT2 + 2) and path.cost == pytest.approx(path.length + 8.0)
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(InvalidArgument, match="penalties must be finite and >= 0"):
            astar(grid, (0, 1), (4, 1), cost_fn=lambda c, bad=bad: bad)


def test_bad_cells_are_invalid_arguments():
    grid = Grid(np.zeros((3, 3), dtype=bool))
    for start in ((3, 0), (0, 0, 0), (-1, 0)):
        with pytest.raises(InvalidArgument, match="is not a cell of grid"):
            astar(grid, start, (1, 1))
    with pytest.raises(InvalidArgument, match="is not a cell of grid"):
        neighbors(grid, (0, 5))
    with pytest.raises(InvalidArgument, match="integers"):
        astar(grid, (0.5, 0), (1, 1))
    assert astar(grid, np.array([0, 0]), [2, 2]).cells == ((0, 0), (1, 1), (2, 2))


def test_plan_scenarios_and_text(tmp_path):
    mapf = MOVINGAI / "mapf"
    results = plan_scenarios(mapf / "empty-8-8.map", mapf / "empty-8-8-even-10.scen")
    assert len(results) == 32 and results[0]["start"] == [1, 0] and results[0]["goal"] == [6, 1]
    assert set(results[0]) == {"start", "goal", "length", "optimal", "seconds"}
    assert all(abs(r["length"] - r["optimal"]) <= 1e-4 and r["seconds"] >= 0 for r in results)
    text = format_plan_text(results)
    lines = text.splitlines()
    assert lines[0].split() == ["start", "goal", "length", "optimal", "status", "ms"]
    assert lines[1].split()[:5] == ["1,0", "6,1", "5.414214", "5.414214", "ok"]
    assert lines[-1].startswith("32 scenarios, 32 match within 1e-4, ") and lines[-1].endswith(" s total")
    worse = [dict(results[0], length=None), dict(results[1], length=results[1]["length"] + 0.01)]
    assert [ln.split()[4] for ln in format_plan_text(worse).splitlines()[1:3]] == ["mismatch", "mismatch"]
    assert format_plan_text(worse).splitlines()[1].split()[2] == "none"
    assert len(plan_scenarios(MOVINGAI / "grid" / "arena.map")) == 160  # the default MAP.scen


def test_plan_scenarios_3d_default_and_missing_files(tmp_path):
    shutil.copy(MOVINGAI / "voxel" / "Simple.3dmap", tmp_path / "Simple.3dmap")
    lines = (MOVINGAI / "voxel" / "Simple.3dmap.3dscen").read_text().splitlines()[:6]
    (tmp_path / "Simple.3dmap.3dscen").write_text("\n".join(lines) + "\n")
    results = plan_scenarios(tmp_path / "Simple.3dmap")
    assert [r["start"] for r in results[:1]] == [[56, 76, 52]] and len(results) == 4
    assert all(abs(r["length"] - r["optimal"]) <= 1e-4 for r in results)
    with pytest.raises(ModelError, match=r"empty-8-8\.map: no scenario file .*empty-8-8\.map\.scen"):
        plan_scenarios(MOVINGAI / "mapf" / "empty-8-8.map")
    (tmp_path / "Simple.3dmap.3dscen").write_text("version 1\nSimple.3dmap\n50 50 50 1 1 1 3.0 1.0\n")
    with pytest.raises(ModelError, match=r"Simple\.3dmap\.3dscen:3: start \(50, 50, 50\) is blocked"):
        plan_scenarios(tmp_path / "Simple.3dmap")
    (tmp_path / "far.scen").write_text("version 1\n0\tm\t9\t9\t8\t8\t0\t0\t1\n")
    with pytest.raises(ModelError, match=r"far\.scen:2: start \(8, 8\) is outside the map"):
        plan_scenarios(MOVINGAI / "mapf" / "empty-8-8.map", tmp_path / "far.scen")
