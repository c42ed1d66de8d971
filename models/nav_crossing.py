"""Navigation, small 2D world: a UAV crosses two lanes patrolled by drones to reach its goal.

Proved for every strategy (deadlock, safety): no collision with a static or dynamic obstacle, the geofence
holds, the battery never runs out in flight. Proved for the runtime's priority strategy (liveness): the UAV
lands at the goal (with the operator link, also at home or anywhere when the operator orders it: the
check's notes name those endings). Parameters switch the seed's Table 1 ablations and the operator link."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import load_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds" / "crossing.world"


def model(obstacles: bool = True, safety: bool = True, avoidance: bool = True, operator: bool = False,
          battery_bug: bool = False) -> BProgram:
    accept = ("home-on-operator", "anywhere-on-operator") if operator else ()  # the operator's orders stand
    options = NavOptions(obstacles=obstacles, safety=safety, avoidance=avoidance, operator=operator,
                         battery_bug=battery_bug, accept=accept)
    return navigation_program(load_world(WORLD), options, name="nav-crossing")
