"""Navigation across the whole 256 x 256 Moving AI map Berlin_1_256, from its north-west corner to its
south-east corner, while two drones patrol across the route: one sweeps a street the route runs down
(row 107), one flies up and down across the route's long eastward stretch (column 165).

The abstraction is a route corridor, as a global planner with a local one uses it: the navigator flies
only cells within Chebyshev distance `corridor` of the global A* route over the whole map
(`NavOptions.corridor`), and the geofence monitor proves that the UAV never leaves it. The battery is
sized for the route: the way to the goal, `slack` rounds for waiting and detours, and the longest way home.

Proved for every strategy: no collision with buildings or drones, no deadlock, corridor, battery; for the
runtime's priority strategy: the UAV lands at the goal within the battery budget (the only ending accepted)."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import World, load_movingai_map

EXPECT = "verified"
STRATEGY = "priority"
MAP = Path(__file__).resolve().parents[2] / "nav_bthreads" / "maps" / "Berlin_1_256.map"


def berlin_world(street: tuple[int, int] = (56, 60), crossing: tuple[int, int] = (223, 227)) -> World:
    """The whole map; patrols back and forth along row 107 over columns `street` and along column 165 over
    rows `crossing` (both span the corridor where the route passes)."""
    grid = load_movingai_map(MAP)
    west, east = street
    north, south = crossing
    street_route = [(x, 107) for x in range(west, east + 1)] + [(x, 107) for x in range(east - 1, west, -1)]
    crossing_route = [(165, y) for y in range(north, south + 1)] + [(165, y) for y in range(south - 1, north, -1)]
    return World.from_grid(grid, (2, 2), (253, 253), patrols=[street_route, crossing_route])


def model(corridor: int = 2, slack: int = 40, street: tuple[int, int] = (56, 60),
          crossing: tuple[int, int] = (223, 227), obstacles: bool = True, safety: bool = True,
          avoidance: bool = True) -> BProgram:
    options = NavOptions(obstacles=obstacles, safety=safety, avoidance=avoidance, corridor=corridor,
                         battery_slack=slack)
    return navigation_program(berlin_world(street, crossing), options, name=f"nav-berlin-full-w{corridor}")
