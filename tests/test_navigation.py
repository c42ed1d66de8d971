"""The navigation models: the seed's Table 1 ablations, a planted bug, the operator link, 3D worlds."""

import pytest
from helpers import ROOT

from bpverify import Event
from bpverify.check import CheckOptions, check_model
from bpverify.errors import InvalidArgument

CROSSING = ROOT / "models" / "nav_crossing.py"
TRAP = ROOT / "models" / "nav_trap.py"


def check(path, **params):
    return check_model(path, params, CheckOptions())


@pytest.mark.parametrize("bthreads", [True, False])
@pytest.mark.parametrize("obstacles", [True, False])
def test_table_1_ablations(bthreads, obstacles):
    r = check(CROSSING, obstacles=obstacles, safety=bthreads, avoidance=bthreads)
    if obstacles and not bthreads:
        collision = next(v for v in r.violations if v["kind"] == "assertion")
        assert collision["bthread"].startswith("no_collision") and "collided" in collision["message"]
        assert collision["strategy"] == "all"
    else:
        assert r.verdict == "verified" and r.complete, r.message


def test_planted_battery_bug_is_caught():
    r = check(CROSSING, battery_bug=True)
    assert [(v["kind"], v["message"]) for v in r.violations] == [("assertion", "the battery is empty in flight")]


def test_operator_commands_are_obeyed_safely():
    r = check(CROSSING, operator=True)
    assert r.verdict == "verified" and r.states > check(CROSSING).states


def test_3d_world_with_height_layers():
    r = check(ROOT / "models" / "nav_tower.py")
    assert r.verdict == "verified" and r.expected
    assert any(b.name == "min_height" for b in r.program.bthreads)


def test_liveness_is_checked_under_the_runtime_strategy():
    r = check(CROSSING)
    assert [(p["strategy"], p["properties"]) for p in r.passes] == [("all", ["deadlock", "safety"]),
                                                                   ("priority", ["liveness"])]


def _crossing(**options):
    from bpverify.check import check_program
    from bpverify.compiler import compile_program
    from nav_bthreads.plan import NavOptions
    from nav_bthreads.program import navigation_program
    from nav_bthreads.worlds import load_world

    world = load_world(ROOT / "nav_bthreads" / "worlds" / "crossing.world")
    program = compile_program(navigation_program(world, NavOptions(**options)), strategy="priority")
    _, violations = check_program(program, CheckOptions())
    return program, violations


def test_partial_knowledge_every_order_of_discovery():
    """Two static obstacles unknown until the lidar sees them: the planner replans, nothing collides."""
    program, violations = _crossing(hidden=((4, 3), (5, 3)))
    assert violations == []
    assert any(b.name == "lidar" for b in program.bthreads)
    assert {"seen((4,3))", "seen((5,3))"} <= set(program.events)


def test_the_replan_watches_only_where_a_drone_can_hold_the_uav():
    """Replanning is on by default, and watches for local minima where a hovering drone holds the UAV: in the
    crossing the patrols fly on, so nothing is held and no replan can happen; in the trap (the model's field)
    the short gap is held on the way to the goal, and home-bound only cells below the wall, beside the drone."""
    from nav_bthreads.plan import NavOptions, NavPlan
    from nav_bthreads.worlds import load_world

    program, violations = _crossing()
    assert violations == [] and not any(e.startswith("replan(") for e in program.events)
    crossing = NavPlan(load_world(ROOT / "nav_bthreads" / "worlds" / "crossing.world"))
    assert crossing.drones == () and crossing.held(crossing.flight_goal, frozenset()) == frozenset()
    trap = NavPlan(load_world(ROOT / "nav_bthreads" / "worlds" / "trap.world"), NavOptions(repulsion=10.0))
    # the gap's mouth, and the two cells beside the drone (5,5) on the goal's side whose ways on it repels
    assert trap.drones == (0,) and trap.held(trap.flight_goal, frozenset()) == {(5, 3), (6, 4), (6, 6)}
    assert all(c[1] > 3 for c in trap.held(trap.flight_home, frozenset()))  # home-bound, only below the wall


def test_the_replan_frees_the_uav_from_the_fields_local_minimum():
    """nav_trap: a drone beyond the short gap; its field holds the UAV at the gap. Without the replan the UAV
    hovers in it or steps back and forth there until the battery sends it home, which the strict mission
    rejects."""
    r = check(TRAP, replan=False)
    (v,) = r.violations
    assert (v["kind"], v["bthread"], v["strategy"]) == ("hot-terminal", "mission", "priority")
    trace = v["trace"]
    low = trace.index("battery_low")
    actions = [e for e in trace[:low] if e.startswith(("move", "hover"))]
    held = actions[actions.index("move((5,2),(5,3))") + 1:]
    assert len(held) > 20 and set(held) <= {"hover((5,3))", "move((5,3),(5,2))", "move((5,2),(5,3))"}  # no progress
    assert trace[-3] == "land((5,1))"  # home, not the goal
    r = check(TRAP)
    assert r.verdict == "verified" and r.complete and r.expected
    assert "replan((5,3))" in r.program.events or "replan((5,2))" in r.program.events


def test_the_replanned_flight_lands_at_the_goal():
    from bpverify.runtime.mission import fly, load_mission

    freed = fly(load_mission(TRAP, {}))
    assert (freed.outcome, freed.landed_at) == ("reached_goal", (2, 6))
    assert freed.sent_to == "goal" and freed.replans == 1
    trapped = fly(load_mission(TRAP, {"replan": False}))
    assert (trapped.outcome, trapped.landed_at, trapped.sent_to) == ("landed", (5, 1), "home")


def test_the_route_corridor_is_flown_and_proved():
    """NavOptions.corridor: the navigator flies only cells near the global A* route (the abstraction of
    models/large/nav_berlin_full.py); the geofence monitor proves it, and catches a navigator that strays."""
    from dataclasses import replace

    from bpverify import BProgram
    from bpverify.check import check_program
    from bpverify.compiler import compile_program
    from nav_bthreads.bthreads import geofence
    from nav_bthreads.plan import NavOptions, NavPlan
    from nav_bthreads.program import navigation_program
    from nav_bthreads.worlds import load_world

    world = load_world(ROOT / "nav_bthreads" / "worlds" / "crossing.world")
    plan = NavPlan(world, NavOptions(corridor=1))
    assert plan.route[0] == world.start and plan.route[-1] == world.goal
    assert all(n in plan.corridor for c in plan.corridor for n, _ in plan.steps(c, frozenset(), frozenset()))
    assert NavPlan(world).corridor is None
    program, violations = _crossing(corridor=1, battery_slack=24)  # waits at the patrols inside the corridor
    assert violations == []
    free, _ = _crossing()
    assert 0 < sum(e.startswith("move") for e in program.events) < sum(e.startswith("move") for e in free.events)
    stray = navigation_program(world)  # flies anywhere, watched by the fence of a one-cell-wide corridor
    fence = replace(geofence(NavPlan(world, NavOptions(corridor=0))), name="geofence")
    stray = BProgram([fence if b.name == "geofence" else b for b in stray.bthreads], name="stray")
    _, violations = check_program(compile_program(stray, strategy="priority"), CheckOptions())
    assert ("assertion", "the UAV left the geofence or its corridor") in {(v["kind"], v["message"]) for v in violations}


def test_action_events_are_one_object_each_and_typed():
    """move/hover/land give one object per action (the compiler finds it by identity), equal to the Event
    written out, and a cell of True or a list is not the int cell's event."""
    from nav_bthreads.events import hover, land, move

    assert move((1, 2), (1, 3)) is move((1, 2), (1, 3)) and hover((4, 5)) is hover((4, 5))
    assert move((1, 2), (1, 3)) == Event("move", ((1, 2), (1, 3))) and land((0, 0)) == Event("land", ((0, 0),))
    assert move((True, 2), (1, 3)) != move((1, 2), (1, 3)) and str(move((True, 2), (1, 3))).startswith("move((True")
    with pytest.raises(InvalidArgument):
        move([1, 2], [1, 3])
