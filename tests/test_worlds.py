"""Occupancy grids, the Moving AI loaders and the hand-made world format (nav_bthreads.worlds)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from helpers import MOVINGAI  # noqa: E402

from bpverify.errors import InvalidArgument, ModelError
from nav_bthreads.worlds import (
    Grid,
    Scenario,
    World,
    dumps_world,
    load_movingai_map,
    load_scenarios,
    load_voxel_map,
    load_world,
    moves,
    parse_world,
)

WORLDS = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds"
MAPS = sorted(MOVINGAI.glob("*/*.map"))
SCENARIO_COUNTS = {"empty-8-8-even-10.scen": 32, "random-32-32-10-even-10.scen": 90,
                   "maze-32-32-2-even-10.scen": 260, "room-32-32-4-even-10.scen": 130,
                   "den312d-even-10.scen": 270, "warehouse-10-20-10-2-1-even-10.scen": 450,
                   "Berlin_1_256-even-10.scen": 950, "arena.map.scen": 160, "maze512-32-9.map.scen": 8010,
                   "Simple.3dmap.3dscen": 10000}


def test_the_benchmark_files_are_there():
    assert len(MAPS) == 9
    assert {p.name for p in MOVINGAI.glob("*/*scen")} == set(SCENARIO_COUNTS)


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.name)
def test_every_shipped_map_loads_as_in_its_text(path):
    lines = path.read_text().splitlines()
    height, width = int(lines[1].split()[1]), int(lines[2].split()[1])
    grid = load_movingai_map(path)
    assert grid.dims == 2 and grid.shape == (width, height) and grid.name == path.stem
    rows = lines[4:4 + height]
    assert int(grid.occupied.sum()) == sum(row.count("@") + row.count("T") for row in rows)
    for y in (0, height // 2, height - 1):  # indexed [x, y]: x the column, y the row
        assert [grid.passable((x, y)) for x in range(width)] == [ch == "." for ch in rows[y]]


def test_voxel_map_loads():
    grid = load_voxel_map(MOVINGAI / "voxel" / "Simple.3dmap")
    assert grid.dims == 3 and grid.shape == (105, 132, 105) and int(grid.occupied.sum()) == 512
    assert grid.occupied[50, 50, 50] and not grid.passable((50, 50, 50)) and grid.passable((0, 0, 0))


@pytest.mark.parametrize("name", sorted(SCENARIO_COUNTS))
def test_every_shipped_scenario_file_loads(name):
    (path,) = MOVINGAI.glob(f"*/{name}")
    scenarios = load_scenarios(path)
    assert len(scenarios) == SCENARIO_COUNTS[name]
    dims = 3 if name.endswith(".3dscen") else 2
    assert all(len(s.start) == len(s.goal) == dims and s.optimal >= 0 for s in scenarios)


def test_scenario_fields_and_both_version_lines(tmp_path):
    (first,) = load_scenarios(MOVINGAI / "mapf" / "empty-8-8-even-10.scen")[:1]
    assert first == Scenario((1, 0), (6, 1), 5.41421356) and first.line == 2
    body = "0\tm.map\t8\t8\t1\t2\t3\t4\t2.5\n"
    for version in ("version 1", "version 1.0"):
        path = tmp_path / "v.scen"
        path.write_text(f"{version}\n{body}")
        assert load_scenarios(path) == [Scenario((1, 2), (3, 4), 2.5)]
    (voxel,) = load_scenarios(MOVINGAI / "voxel" / "Simple.3dmap.3dscen")[:1]
    assert voxel == Scenario((56, 76, 52), (48, 85, 45), 15.31710829) and voxel.line == 3


ARENA_HEAD = "type octile\nheight 3\nwidth 4\nmap\n"


@pytest.mark.parametrize("name, text, where, what", [
    ("bad.map", ARENA_HEAD + "....\n...\n....\n", "bad.map:6:", "row has 3 characters, expected 4"),
    ("bad.map", ARENA_HEAD + "....\n..x.\n....\n", "bad.map:6:", "unexpected character 'x' in column 3"),
    ("bad.map", "type hex\nheight 3\nwidth 4\nmap\n", "bad.map:1:", "type octile"),
    ("bad.map", "type octile\nheight three\nwidth 4\nmap\n", "bad.map:2:", "height must be an integer"),
    ("bad.map", "type octile\nwidth 4\nmap\n", "bad.map:3:", "no 'height' line"),
    ("bad.map", "type octile\nheight 3\nwidth 4\n", "bad.map:4:", "ends before the 'map' line"),
    ("bad.map", ARENA_HEAD + "....\n....\n", "bad.map:6:", "ends after 2 map rows, expected 3"),
    ("bad.map", ARENA_HEAD + "....\n....\n....\n....\n", "bad.map:8:",
     "unexpected text after the 3 map rows"),
    ("bad.3dmap", "voxel 4 4\n", "bad.3dmap:1:", "'voxel X Y Z'"),
    ("bad.3dmap", "voxel 4 4 4\n1 2 3\n1 2\n", "bad.3dmap:3:", "expected 'x y z'"),
    ("bad.3dmap", "voxel 4 4 4\n1 2 4\n", "bad.3dmap:2:", "voxel 1,2,4 is outside the map of size 4x4x4"),
    ("bad.3dmap", "voxel 4 4 4\n1 -2 3\n", "bad.3dmap:2:", "y must be at least 0"),
    ("bad.scen", "version 2\n", "bad.scen:1:", "expected 'version 1' or 'version 1.0'"),
    ("bad.scen", "version 1\n0\tm.map\t8\t8\t1\t2\t3\t4\n", "bad.scen:2:", "expected 9 tab-separated fields"),
    ("bad.scen", "version 1\n0\tm.map\t8\t8\t1\t2\t3\t4\t1\n0\tm.map\t8\t8\t1\tb\t3\t4\t1\n", "bad.scen:3:",
     "start y must be an integer, got 'b'"),
    ("bad.scen", "version 1\n0\tm.map\t8\t8\t1\t2\t9\t4\t1\n", "bad.scen:2:",
     "goal 9,4 is outside the 8x8 map"),
    ("bad.scen", "version 1\n0\tm.map\t8\t8\t1\t2\t3\t4\tfar\n", "bad.scen:2:",
     "optimal length must be a number"),
    ("bad.3dscen", "version 1\n", "bad.3dscen:2:", "expected the map's file name"),
    ("bad.3dscen", "version 1\nm.3dmap\n1 2 3 4 5 6 7.0\n", "bad.3dscen:3:", "expected 8 fields"),
    ("bad.3dscen", "version 1\nm.3dmap\n1 2 3 4 5 6 nan 1.0\n", "bad.3dscen:3:", "finite number >= 0"),
])
def test_malformed_benchmark_files_name_file_and_line(tmp_path, name, text, where, what):
    path = tmp_path / name
    path.write_text(text)
    load = {".map": load_movingai_map, ".3dmap": load_voxel_map}.get(path.suffix, load_scenarios)
    with pytest.raises(ModelError) as info:
        load(path)
    message = str(info.value)
    assert message.startswith(str(path.parent)) and where in message and what in message, message


def test_unreadable_files_are_model_errors(tmp_path):
    with pytest.raises(ModelError, match=r"nothere\.map: cannot read the file"):
        load_movingai_map(tmp_path / "nothere.map")
    path = tmp_path / "binary.map"
    path.write_bytes(b"type octile\nheight 1\n\xff\xfe\n")
    with pytest.raises(ModelError, match=r"binary\.map:3: not a text file \(byte 0xff"):
        load_movingai_map(path)


def test_grid_basics_and_crop():
    occupied = np.zeros((6, 4), dtype=bool)
    occupied[2, 1] = occupied[5, 3] = True
    grid = Grid(occupied, 0.5, "g")
    occupied[0, 0] = True  # the grid holds a copy
    assert grid.dims == 2 and grid.shape == (6, 4) and grid.cell_size == 0.5
    assert grid.passable((0, 0)) and not grid.passable((2, 1))
    assert not grid.in_bounds((6, 0)) and not grid.in_bounds((-1, 0)) and not grid.in_bounds((1, 1, 1))
    assert not grid.passable((6, 0))
    with pytest.raises(ValueError):
        grid.occupied[0, 0] = True
    sub = grid.crop((2, 1), (4, 3))
    assert sub.shape == (4, 3) and sub.cell_size == 0.5 and sub.name == "g[2:6,1:4]"
    assert not sub.passable((0, 0)) and not sub.passable((3, 2)) and int(sub.occupied.sum()) == 2
    assert np.array_equal(sub.occupied, grid.occupied[2:6, 1:4])
    assert grid.crop((0, 0), grid.shape) == Grid(grid.occupied, 0.5, "g[0:6,0:4]")
    for origin, shape in (((3, 1), (4, 3)), ((0, 0), (0, 2)), ((-1, 0), (2, 2)), ((0, 0), (2, 2, 2))):
        with pytest.raises(InvalidArgument):
            grid.crop(origin, shape)
    voxels = load_voxel_map(MOVINGAI / "voxel" / "Simple.3dmap").crop((48, 48, 48), (5, 5, 5))
    assert voxels.shape == (5, 5, 5) and voxels.occupied[2, 2, 2]
    assert voxels.name == "Simple[48:53,48:53,48:53]"


def test_grid_equality_hash_and_validation():
    a = Grid(np.eye(3, dtype=bool), name="e")
    assert a == Grid(np.eye(3), name="e") and hash(a) == hash(Grid(np.eye(3), name="e"))
    assert a != Grid(np.eye(3), name="f") and a != Grid(np.zeros((3, 3)), name="e")
    assert repr(a) == "Grid(name='e', shape=(3, 3), blocked=3, cell_size=1.0)"
    for bad in (dict(occupied=np.zeros(3)), dict(occupied=np.zeros((0, 2))),
                dict(occupied=np.zeros((2, 2)), cell_size=0),
                dict(occupied=np.zeros((2, 2)), cell_size=math.nan)):
        with pytest.raises(InvalidArgument):
            Grid(**bad)


def test_moves_have_the_moving_ai_costs_and_bounding_boxes():
    two, three = moves(2), moves(3)
    assert len(two) == 8 and len(three) == 26
    assert sorted({m.cost for m in three}) == [1.0, math.sqrt(2), math.sqrt(3)]
    for m in (*two, *three):
        nonzero = sum(map(abs, m.delta))
        assert m.cost == pytest.approx(math.sqrt(nonzero)) and len(m.support) == 2 ** nonzero - 1
        assert m.delta in m.support
    diagonal = next(m for m in three if m.delta == (1, -1, 1))
    assert set(diagonal.support) == {(1, 0, 0), (0, -1, 0), (0, 0, 1), (1, -1, 0), (1, 0, 1), (0, -1, 1),
                                     (1, -1, 1)}


def test_shipped_worlds_load():
    courtyard = load_world(WORLDS / "courtyard.world")
    assert courtyard.grid.name == "courtyard" and courtyard.grid.shape == (12, 7)
    assert courtyard.grid.cell_size == 2.0
    assert courtyard.start == (1, 1) and courtyard.goal == (9, 4) and courtyard.home == (1, 2)
    assert courtyard.patrols == (tuple((x, 5) for x in [*range(2, 10), *range(8, 2, -1)]),)
    assert courtyard.roamers == (((8, 1), (9, 1), (10, 1), (8, 2), (9, 2), (10, 2)),)
    tower = load_world(WORLDS / "tower.world")
    assert tower.grid.dims == 3 and tower.grid.shape == (9, 7, 3) and tower.grid.cell_size == 1.5
    assert tower.start == (1, 1, 0) and tower.goal == (7, 3, 0) and tower.home == tower.start
    assert tower.patrols[0][:2] == ((1, 5, 1), (2, 5, 1)) and len(tower.patrols[0]) == 12
    assert tower.roamers == (((2, 1, 2), (3, 1, 2), (2, 2, 2), (3, 2, 2)),)


def test_world_text_round_trip(tmp_path):
    for path in sorted(WORLDS.glob("*.world")):
        world = load_world(path)
        again = tmp_path / path.name
        again.write_text(dumps_world(world))
        assert load_world(again) == world
    occupied = np.zeros((5, 4), dtype=bool)
    occupied[2, 2] = True
    world = World.from_grid(Grid(occupied, 0.25, "small"), [0, 0], np.array([4, 3]),
                            patrols=[[(1, 1), (1, 1), (2, 1), (3, 1), (3, 2), (3, 1), (2, 1)], [(4, 0)]],
                            roamers=[[(0, 3), (0, 2), (1, 3)]], home=(4, 0))
    text = dumps_world(world)
    assert "patrol 1,1 1,1 3,1 3,2 3,1 speed=0.2\n" in text and "patrol 4,0 speed=0.2\n" in text
    assert "roam 0,3 0,2 1,3 speed=0.2\n" in text and "home 4,0\n" in text
    assert parse_world(text) == world
    assert dumps_world(parse_world(text)) == text


def test_world_format_features():
    world = parse_world("""
        ; a comment, then blank lines

        world two words
        cell_size 0.5
        layer 0
        S...
        ....
        layer 1
        ..#.
        ...G
        patrol 0,0,1 1,1,1
        roam 1,0,0..2,1,0 3,0,0
        """)
    assert world.grid.name == "two words" and world.grid.shape == (4, 2, 2) and world.grid.cell_size == 0.5
    assert world.grid.occupied[2, 0, 1] and int(world.grid.occupied.sum()) == 1
    assert world.start == (0, 0, 0) and world.goal == (3, 1, 1)
    assert world.patrols == (((0, 0, 1), (1, 1, 1)),)
    assert world.roamers == (((1, 0, 0), (2, 0, 0), (1, 1, 0), (2, 1, 0), (3, 0, 0)),)


GOOD = "world w\nmap\n#####\n#S.G#\n#...#\n#####\n"


@pytest.mark.parametrize("text, line, what", [
    ("map\n", 1, "starts with 'world NAME'"),
    ("", 1, "empty world file"),
    ("world w\n", 1, "no 'map' or 'layer 0' section"),
    ("world w\nmap\n#S.G#\n#..#\n", 4, "row has 4 characters, expected 5"),
    ("world w\nmap\n#S.G*\n", 3, "unexpected character '*' in column 5"),
    ("world w\nmap\n#S..#\n", 3, "no 'G' (goal) mark"),
    ("world w\nmap\n#SSG#\n", 3, "a second 'S' mark (the first is at 1,0)"),
    ("world w\ncell_size -1\nmap\n#SG#\n", 2, "cell_size must be a finite number >= 0"),
    ("world w\ncell_size 0\nmap\n#SG#\n", 2, "cell_size must be positive"),
    ("world w\nmap\n#SG#\ncell_size 2\n", 4, "comes before the map"),
    ("world w\nlayer 0\n#SG#\nlayer 2\n#..#\n", 4, "expected 'layer 1'"),
    ("world w\nlayer 0\n#SG#\nlayer 1\n#..#\n#..#\n", 4, "layer 1 has 2 rows, expected 1"),
    ("world w\nmap\n#SG#\nlayer 1\n", 4, "a 2D world (with 'map') has no layers"),
    ("world w\nmap\n#SG#\nmap\n", 4, "a world has one map"),
    ("world w\nmap\n#SG#\nfly 1,1\n", 4, "expected a keyword"),
    ("world w\nmap\n#SG#\nhome 1,0\nlayer 0\n", 5, "map sections come before"),
    (GOOD + "home 0,0\n", 7, "home: cell 0,0 is blocked"),
    (GOOD + "home 1,1\nhome 2,2\n", 8, "appears at most once"),
    (GOOD + "patrol 1,2 9,2\n", 7, "patrol: cell 4,2 is blocked"),
    (GOOD + "patrol 1,2 3,1\n", 7, "not on a straight line"),
    (GOOD + "patrol 1,2 2\n", 7, "expected a cell x,y"),
    (GOOD + "patrol 1,1,0\n", 7, "expected a cell x,y"),
    (GOOD + "patrol\n", 7, "'patrol' needs at least one cell"),
    (GOOD.replace("#...#", "#.#.#") + "patrol 1,1 3,1 3,2 2,1 1,2\n", 7, "cuts the blocked corner 2,2"),
    (GOOD + "roam 1,1 3,2\n", 7, "roam region is not connected: 3,2 cannot be reached from 1,1"),
    (GOOD + "roam 1,1..2,2 2,1\n", 7, "roam region lists cell 2,1 twice"),
    (GOOD + "roam 1,1..2\n", 7, "expected a cell x,y"),
    (GOOD + "roam 1,1..2,2..3,2\n", 7, "expected a cell or a box"),
    (GOOD + "roam\n", 7, "a roam region needs at least one cell"),
])
def test_malformed_world_files_name_file_and_line(tmp_path, text, line, what):
    path = tmp_path / "bad.world"
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        load_world(path)
    assert str(info.value).startswith(f"{path}:{line}: ") and what in str(info.value), str(info.value)


def test_world_constructor_validates():
    grid = parse_world(GOOD).grid
    assert World.from_grid(grid, (1, 1), (3, 1)).home == (1, 1)
    for kwargs, what in ((dict(start=(0, 0)), "start: cell 0,0 is blocked"),
                         (dict(goal=(1, 1)), "start and goal are the same cell 1,1"),
                         (dict(home=(9, 9)), "home: cell 9,9 is outside the grid of shape 5x4"),
                         (dict(patrols=[[(1, 1), (3, 1)]]), "patrol 0: 1,1 -> 3,1 is not a single move"),
                         (dict(patrols=[[]]), "patrol 0: a patrol route needs at least one cell"),
                         (dict(roamers=[[(1, 1, 0)]]), "roamer 0: cell 1,1,0 has 3 coordinates, expected 2"),
                         (dict(start=(1.5, 1)), "cells must be sequences of integers")):
        args = dict(start=(1, 1), goal=(3, 1)) | kwargs
        with pytest.raises(InvalidArgument, match=what):
            World.from_grid(grid, **args)
