"""Navigation, the static potential field: a hall with an L-shaped pillar beside the diagonal way to the goal
(nav_bthreads/worlds/pillar.world). Plain A* (``-p avoidance=false``) flies right under the pillar, through
(3,5) and (4,5); with the field of the pillar and the walls (the default) the route keeps a row further off,
through (3,6) and (4,6), as short and in as many rounds.

Proved for every strategy: no collision with the pillar or the walls, geofence, battery; for the runtime's
priority strategy: the UAV lands at the goal, the only ending accepted."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import load_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds" / "pillar.world"


def model(avoidance: bool = True) -> BProgram:
    return navigation_program(load_world(WORLD), NavOptions(avoidance=avoidance), name="nav-pillar")
