"""Navigation, a local minimum: a drone hovers beyond the short gap of a wall, and its potential field
holds the UAV in the gap (the field's f = g + h + U has a local minimum there; the gap itself is
never blocked). The navigator detects the lack of progress, requests ``replan(c)`` and plans on with the
trapping cells blocked, through the far gap.

Proved for every strategy: no collision, geofence, battery. Proved for the runtime's priority strategy:
the UAV lands at the goal, and before the battery would send it home (no other ending is accepted). With
``-p replan=false`` the same check fails: the UAV hovers in the gap until the battery sends
it home (a hot-terminal counterexample)."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import load_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds" / "trap.world"


def model(replan: bool = True, repulsion: float = 10.0) -> BProgram:
    options = NavOptions(replan=replan, repulsion=repulsion)
    return navigation_program(load_world(WORLD), options, name="nav-trap")
