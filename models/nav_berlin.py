"""Navigation on a 32 x 32 crop of a Moving AI city map (Berlin_1_256, streets between building blocks):
the UAV crosses the city while two drones patrol the streets it must cross.

Proved for every strategy: no collision, geofence, battery; for the runtime's priority strategy: the UAV
lands at the goal, the only ending accepted."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import World, load_movingai_map

EXPECT = "verified"
STRATEGY = "priority"
MAP = Path(__file__).resolve().parent.parent / "nav_bthreads" / "maps" / "Berlin_1_256.map"


def berlin_world(size: int = 32) -> World:
    grid = load_movingai_map(MAP).crop((0, 0), (size, size))
    street = [(9, y) for y in range(14, 25)] + [(9, y) for y in range(23, 14, -1)]  # between two blocks
    avenue = [(x, 5) for x in range(8, 20)] + [(x, 5) for x in range(18, 8, -1)]  # across the open north
    return World.from_grid(grid, (2, 2), (size - 3, size - 3), patrols=[street, avenue])


def model(size: int = 32, obstacles: bool = True, safety: bool = True, avoidance: bool = True,
          replan: bool = True) -> BProgram:
    options = NavOptions(obstacles=obstacles, safety=safety, avoidance=avoidance, replan=replan)
    return navigation_program(berlin_world(size), options, name=f"nav-berlin-{size}")
