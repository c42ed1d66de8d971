"""Assembling a navigation b-program from a world and options."""

from __future__ import annotations

from dataclasses import replace

from bpverify import BProgram, BThreadSpec

from .bthreads import (
    battery,
    geofence,
    keep_clear,
    lidar,
    min_height,
    mission,
    navigator,
    no_collision,
    no_static_collision,
    operator_link,
    patrol,
    potential_field,
    roamer,
    rounds,
    schedule_planner,
)
from .plan import ENDINGS, NavOptions, NavPlan
from .worlds import World

__all__ = ["navigation_program"]


def _named(spec: BThreadSpec, name: str) -> BThreadSpec:
    return replace(spec, name=name)


def navigation_program(world: World, options: NavOptions | None = None, name: str | None = None) -> BProgram:
    """The navigation b-program for `world`: the UAV's b-threads, the monitors and the environment."""
    plan = NavPlan(world, options or NavOptions())
    opts = plan.options
    bts = [_named(navigator(plan), "navigator"), _named(mission(plan), "mission"),
           _named(battery(plan), "battery"), _named(no_static_collision(plan), "no_static_collision"),
           _named(geofence(plan), "geofence")]
    if world.grid.dims == 3:
        bts.append(_named(min_height(plan), "min_height"))
    routes = plan.obstacle_routes()
    bts.append(_named(rounds(plan, len(routes)), "rounds"))  # the clock, with or without obstacles
    for k, (kind, _) in enumerate(routes):
        bts.append(_named((patrol if kind == "patrol" else roamer)(plan, k), f"{kind}({k})"))
        bts.append(_named(no_collision(plan, k), f"no_collision({k})"))
        if opts.safety:
            bts.append(_named(keep_clear(plan, k), f"keep_clear({k})"))
        if opts.avoidance:
            bts.append(_named(potential_field(plan, k), f"potential_field({k})"))
    if plan.timing:
        bts.append(_named(schedule_planner(plan), "schedule_planner"))
    if opts.operator:
        bts.append(_named(operator_link(plan), "operator"))
    if plan.hidden:
        bts.append(_named(lidar(plan), "lidar"))
    notes = ["liveness: the UAV lands at the goal; also accepted: " + "; ".join(ENDINGS[a] for a in opts.accept)
             ] if opts.accept else []
    return BProgram(bts, name=name or f"nav-{world.grid.name}", meta={"plan": plan, "notes": notes})
