"""Navigation, 3D world with height layers: the UAV climbs over a tower to reach its goal while a drone
patrols level 1 and a bird roams a box on level 2 (nav_bthreads/worlds/tower.world).

Proved for every strategy: no collision, geofence, minimum flight height outside take-off and landing,
battery; for the runtime's priority strategy: the UAV lands at the goal, the only ending accepted."""

from pathlib import Path

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import load_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = Path(__file__).resolve().parent.parent / "nav_bthreads" / "worlds" / "tower.world"


def model(obstacles: bool = True, safety: bool = True, avoidance: bool = True) -> BProgram:
    # 0.35 m reserved for a 0.12 m body: the 1.5 m cells leave room for the lidar's error under 0.1 m GPS noise
    # (0.19 m in 3D; the default 0.25 m made the preflight refuse lidar perception under the fault sweep's calm
    # faults), and a period's 0.4 m of flight plus twice that radius still fits a cell
    options = NavOptions(obstacles=obstacles, safety=safety, avoidance=avoidance, body_radius=0.35)
    return navigation_program(load_world(WORLD), options, name="nav-tower")
