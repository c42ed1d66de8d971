"""Navigation in a seeded random scenario (nav_bthreads.scenarios): a crop of a Moving AI map or a generated
map, 1-4 patrols crossing the optimal route, roamers, and hidden obstacles only the lidar finds.

`bpverify experiment` checks and flies many of these; with its defaults this is one small 2D scenario.
Proved for the runtime's priority strategy: the UAV lands at the goal, the only ending accepted. The
navigator plans over space and time (`timing`, docs/NAVIGATION.md), which subsumes the replan out of local
minima; `timing=false` flies the static planner g + h + U with the replan (and `replan=false` without it)."""

from bpverify import BProgram
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.scenarios import make_scenario

EXPECT = "verified"
STRATEGY = "priority"


def model(seed: int = 0, source: str = "random", dims: int = 2, size: int = 12, density: float = 0.2,
          movers: int = 2, roamers: int = 0, hidden: int = 0, obstacles: bool = True, safety: bool = True,
          avoidance: bool = True, replan: bool = True, timing: bool = True) -> BProgram:
    s = make_scenario(seed, source, dims, size, density, movers, roamers, hidden)
    options = NavOptions(obstacles=obstacles, safety=safety, avoidance=avoidance, replan=replan,
                         timing=timing, hidden=s.hidden)
    return navigation_program(s.world, options, name=f"nav-scenario-{source}-{seed}")
