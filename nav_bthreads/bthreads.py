"""The navigation b-threads: mission, path planning, avoidance, safety, battery, and the environment.

Each factory takes the mission's `NavPlan` (and an obstacle index where it concerns one obstacle). System
b-threads are what flies; environment b-threads (``env=True``) model the world during verification and
are replaced by the simulator's events at run time. docs/NAVIGATION.md explains each one and the
assumptions about the world the proofs rest on.
"""

from __future__ import annotations

from bpverify import EventSet, assert_that, bthread, sync

from .events import (
    BATTERY_LOW,
    COMMANDS,
    LANDINGS,
    TAKEOFF,
    TICK,
    UAV_ACTIONS,
    box,
    obstacle,
    operator,
    replan,
    seen,
    steps_of,
    swept,
)
from .plan import NavPlan

__all__ = ["navigator", "mission", "rounds", "battery", "no_static_collision", "geofence", "min_height",
           "no_collision", "keep_clear", "potential_field", "schedule_planner", "patrol", "roamer", "operator_link",
           "lidar", "steps_of"]


# -- the UAV ------------------------------------------------------------------------------------------
@bthread
def navigator(plan: NavPlan):
    """Path planning and navigation control: take off, then each round request every legal move with the
    planner's cost f = g + h (step cost plus exact cost-to-go), hovering, and landing (free at the target);
    obey operator commands and the battery, replan when a hidden obstacle is seen or when the potential
    field holds the UAV in a local minimum: rounds in which a field or a block deflected it from its planner's
    own choice (`NavPlan.watch`: hovering or oscillating in front of the field) make it request ``replan(c)``
    and plan on with the trapping cells (`NavPlan.trap_cells`) blocked, once per mission. With the space-time
    planner (`NavOptions.timing`) its moves and hovers cost nothing here: `schedule_planner` gives them their
    costs, and it does not watch for local minima (`NavPlan.replanning`)."""
    yield sync(request=TAKEOFF)
    cell, target, known, trap, hold = plan.flight_start, plan.flight_goal, frozenset(), frozenset(), 0
    stall = 0  # deflections since the plan last changed, less the undeflected rounds between (`NavPlan.watch`)
    while True:
        if stall >= plan.stall_limit:
            yield sync(request=replan(cell), block=UAV_ACTIONS)
            trap, stall = plan.trap_cells(cell, target, known), 0
            continue
        e = yield plan.nav_sync(cell, target, known, trap, hold > 0)
        if e.name == "land":
            return
        if e.name in ("move", "hover"):
            if plan.replanning and not trap and not hold and target is not None:  # watch for a local minimum
                stall = plan.watch(stall, cell, target, known, e)
            if e.name == "move":
                cell = e.data[1]
            hold = max(0, hold - 1)
        elif e.name == "operator":
            cmd = e.data[0]
            if cmd == "hold":
                hold = plan.options.hold_rounds
            elif cmd == "home" and target is not None:
                target = plan.flight_home
            elif cmd == "land":
                target = None
            stall = 0
            del cmd
        elif e == BATTERY_LOW and target is not None:
            target, stall = plan.flight_home, 0
        elif e.name == "seen":
            known, stall = known | {e.data[0]}, 0
        del e


@bthread
def mission(plan: NavPlan):
    """The liveness goal: hot from take-off until the UAV lands at the goal — or where an ending the model
    declares (`NavOptions.accept`) allows: at home once the battery or the operator sent it home, anywhere
    once the operator ordered "land now"."""
    yield sync(wait_for=TAKEOFF)
    accept = plan.options.accept
    allowed = plan.flight_goal
    orders = {BATTERY_LOW: "home-on-battery", operator("home"): "home-on-operator",
              operator("land"): "anywhere-on-operator"}
    waits = [e for e, ending in orders.items() if ending in accept]
    while True:
        e = yield sync(wait_for=EventSet(lambda ev: ev.name == "land" or ev in waits, "landing-or-orders"),
                       hot=True)
        if e.name == "land":
            break
        if e == operator("land"):
            allowed = None
        elif allowed is not None:
            allowed = plan.flight_home
        del e
    if allowed is not None and e.data[0] != allowed:
        del e, allowed, waits
        yield sync(hot=True)  # landed in the wrong place: the mission never completes


@bthread
def rounds(plan: NavPlan, n_obstacles: int):
    """One UAV action, the tick, then one step of each dynamic obstacle in index order: a control period."""
    action, tick = sync(wait_for=UAV_ACTIONS), sync(request=TICK, block=UAV_ACTIONS)
    steps = tuple(sync(wait_for=steps_of(k), block=UAV_ACTIONS) for k in range(n_obstacles))
    landed = False
    while not landed:
        landed = (yield action).name == "land"
        yield tick  # a landing takes its round too: the battery pays it
        yield from steps


@bthread
def battery(plan: NavPlan):
    """Every round in flight spends one unit (at its tick). At the low threshold (the longest way home plus a
    margin) the battery sends the UAV home; with one unit left only landing is allowed; a round on an empty
    battery fails."""
    left = plan.battery
    reserve = 0 if plan.options.battery_bug else 1
    yield sync(wait_for=TAKEOFF)
    sent = False
    while True:
        if left <= plan.low_threshold and not sent:
            yield sync(request=BATTERY_LOW, block=UAV_ACTIONS)
            sent = True
        yield plan.battery_sync(left <= reserve)
        assert_that(left > 0, "the battery is empty in flight")
        left -= 1


# -- safety monitors (assertions: the properties) --------------------------------------------------------
@bthread
def no_static_collision(plan: NavPlan):
    """Never enter, or cut the corner of, a cell a static obstacle occupies (hidden ones included)."""
    occupied = plan.world.grid.occupied
    yield sync(wait_for=EventSet(lambda e: e.name == "move" and any(occupied[c] for c in box(*e.data)),
                                 "moves-into-obstacles"))
    assert False, "the UAV entered a cell occupied by a static obstacle"


@bthread
def geofence(plan: NavPlan):
    """Never leave the geofence, nor the route corridor (`NavOptions.corridor`)."""
    yield sync(wait_for=EventSet(lambda e: e.name == "move" and not (plan.in_fence(e.data[1])
                                                                     and plan.in_corridor(e.data[1])),
                                 "fence-exits"))
    assert False, "the UAV left the geofence or its corridor"


@bthread
def min_height(plan: NavPlan):
    """3D worlds: no flight below the minimum height outside take-off and landing."""
    h = plan.options.min_height
    yield sync(wait_for=EventSet(lambda e: e.name in ("move", "hover") and e.data[-1][2] < h, "too-low"))
    assert False, "the UAV flew below the minimum height"


@bthread
def no_collision(plan: NavPlan, k: int):
    """Within each round, the cells the UAV sweeps and the cells obstacle k sweeps never meet: a roamer's
    cell and the one it moves to, a patrol's cell and the next cell of its route (its front may cross into
    it in a round it is still reported where it was). A patrol's sweep is known at the start of the round,
    so its monitor looks only at the actions that sweep a cell of it."""
    patrols = plan.obstacle_routes()[k][0] == "patrol"
    first = None if patrols else sync(wait_for=sorted(plan.actions_touching_zone(k)) + [TICK])
    tick, steps = sync(wait_for=TICK), sync(wait_for=steps_of(k))
    here, pos = plan.obstacle_routes()[k][1][0], 0  # a patrol's `here` is its schedule's cell at `pos`
    while True:
        e = yield plan.sweep_watch(k, pos) if patrols else first  # a patrol's: only the actions that may hit it
        if e.name == "land":
            return
        mine = swept(e, plan.flight_start) & plan.around(here)  # all a one-cell step can sweep (none: the tick)
        if patrols:  # only the cells of the patrol's sweep matter, and that is known already
            mine &= plan.obstacle_sweep(k, pos)
        if e == TICK:
            del e
        else:  # an action near the obstacle's cells: the round's tick follows (the action itself is no state)
            del e
            yield tick
        there = (yield steps).data[1]
        if patrols:
            theirs, pos = plan.obstacle_sweep(k, pos), plan.next_position(k, pos)
            there = plan.obstacle_routes()[k][1][pos]  # what the patrol reports (the schedule, no other cell)
        else:
            theirs = box(here, there)
        assert_that(not mine & theirs, f"the UAV collided with obstacle {k} near {there}")
        here = there
        del mine, there, theirs


# -- safety and avoidance (what keeps the monitors quiet) ---------------------------------------------------
@bthread
def keep_clear(plan: NavPlan, k: int):
    """Block every UAV action that would sweep a cell obstacle k may sweep in this round."""
    patrols = plan.obstacle_routes()[k][0] == "patrol"
    pos = 0 if patrols else plan.obstacle_routes()[k][1][0]  # the schedule index of a patrol, a roamer's cell
    while True:
        e = yield plan.keep_clear_sync(k, pos)
        pos = plan.next_position(k, pos) if patrols else e.data[1]
        del e


@bthread
def potential_field(plan: NavPlan, k: int):
    """The artificial potential field of obstacle k as event costs U(n), added to the planner's g + h."""
    kind, cells = plan.obstacle_routes()[k]
    here = cells[0]
    while True:
        here = (yield plan.field_sync(k, here)).data[1]


@bthread
def schedule_planner(plan: NavPlan):
    """The space-time planner: it counts the rounds (the ticks), and so knows where every patrol is in each
    one; each round it gives every move and hover its cost g + V(t + 1, n), the cost-to-go over space and
    time of the cell the action ends in (`NavPlan.timing_costs`), for the target (home once the battery sent
    the UAV there) over the map as the lidar made it known. The navigator requests the legal actions; the
    sum of their costs and the fields' is what the priority strategy minimises. The battery sends the UAV home
    in the goal's horizon round, and no round after a target's horizon costs differently: counting stops there."""
    t, target, known = 0, plan.flight_goal, frozenset()
    while True:
        e = yield plan.timing_sync(t, target, known)
        if e == TICK:
            t = min(t + 1, plan.horizon(target))
        elif e == BATTERY_LOW:
            t, target = max(t, plan.horizon(target)), plan.flight_home
        else:
            known = known | {e.data[0]}
        del e


# -- the environment -------------------------------------------------------------------------------------
def _trigger(k: int):
    """What obstacle k steps after: the round's tick (k = 0) or obstacle k - 1's step. After landing there
    are no more ticks, so the obstacles stop with the mission."""
    return sync(wait_for=TICK if k == 0 else steps_of(k - 1))


@bthread(env=True)
def patrol(plan: NavPlan, k: int):
    """Dynamic obstacle k flies its cyclic route at its world's speed: each round it is reported in the next
    cell of its schedule (`NavPlan.schedule`; a cell repeats where it stays a round)."""
    trigger = _trigger(k)
    i = 0
    while True:
        yield trigger
        i = plan.next_position(k, i)
        yield sync(request=obstacle(k, plan.obstacle_routes()[k][1][i]))


@bthread(env=True)
def roamer(plan: NavPlan, k: int):
    """Dynamic obstacle k moves nondeterministically inside its region: any neighbour, or stays."""
    region = plan.obstacle_routes()[k][1]
    trigger = _trigger(k)
    here = region[0]
    while True:
        yield trigger
        here = (yield sync(request=[obstacle(k, c) for c in plan.roam_steps(region, here)])).data[1]


@bthread(env=True)
def operator_link(plan: NavPlan):
    """The operator may send one command (hold, return home, land now) at any moment of the flight."""
    yield sync(wait_for=TAKEOFF)
    yield sync(request=[operator(c) for c in COMMANDS], wait_for=LANDINGS)


@bthread(env=True)
def lidar(plan: NavPlan):
    """Hidden static obstacles: the lidar reports each one once the UAV is within range, before the UAV's
    next action (the world waits for the sensor: an assumption of the proof)."""
    yield sync(wait_for=TAKEOFF)
    cell, found = plan.flight_start, frozenset()
    while True:
        due = plan.due_sightings(cell, found)
        if due:
            found = found | {(yield sync(request=[seen(c) for c in due], block=UAV_ACTIONS)).data[0]}
            continue
        e = yield sync(wait_for=plan.departures(cell))
        if e.name == "land":
            return
        cell = e.data[1]
        del e

