"""The space-time planner (`NavOptions.timing`) against a brute-force search over (cell, round) written here
from the patrols' schedules alone; the flight it makes; the conventional arm's costs; and the scenario rules
it relies on (a patrol's line meets the route once, a roamer's region never cuts the start from the goal)."""

import functools
import heapq
import itertools
import json
import math

import pytest
from helpers import field_by_definition

from bpverify.check import CheckOptions, check_model
from bpverify.runtime.conventional import ConventionalEngine
from bpverify.runtime.experiment import SCENARIO_MODEL, scenario_params
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from nav_bthreads.events import hover, move
from nav_bthreads.plan import LATE_COST, WAIT_COST, NavOptions, NavPlan
from nav_bthreads.planner import astar
from nav_bthreads.scenarios import make_scenario
from nav_bthreads.worlds import parse_world

# A corridor one cell wide crossed by a patrol's lane: the UAV must wait for the patrol to leave the crossing.
LANE = """
world lane
cell_size 1.0
map
#########
####.####
####.####
#S.....G#
####.####
####.####
#########
patrol 4,1 4,5 speed=0.2
"""
LANE_MODEL = f'''"""The lane world, planned in space and time without the field: a route costs its length and waits."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = """{LANE}"""


def model(timing: bool = True):
    return navigation_program(parse_world(WORLD, "lane"), NavOptions(timing=timing, repulsion=0.0), name="lane")
'''


def box(a: tuple, b: tuple) -> set:
    return set(itertools.product(*(range(min(x, y), max(x, y) + 1) for x, y in zip(a, b, strict=True))))


def legal_moves(occupied, c: tuple):
    """8- (26-) connected moves whose bounding box is free (no corner cutting), with their lengths."""
    for d in itertools.product((-1, 0, 1), repeat=len(c)):
        n = tuple(x + dx for x, dx in zip(c, d, strict=True))
        if any(d) and all(0 <= x < s for x, s in zip(n, occupied.shape, strict=True)) and \
                not any(occupied[b] for b in box(c, n)):
            yield n, math.sqrt(sum(x * x for x in d))


def sweep(schedule: tuple, p: int) -> set:
    """The cells a patrol reported at schedule position p may sweep in its round: its cell and the next other one."""
    here = schedule[p]
    nxt = next((schedule[(p + i) % len(schedule)] for i in range(1, len(schedule) + 1)
                if schedule[(p + i) % len(schedule)] != here), here)
    return box(here, nxt)


def brute_force(plan: NavPlan, cell: tuple, first: int, field: bool) -> float:
    """The least cost from `cell` at round `first` to landing at the goal before the horizon: Dijkstra over
    (cell, round), an action unsafe when it sweeps a cell a patrol may sweep in its round or ends in one it may
    sweep in the next (the keep-clear rule), a move costing its length, a hover WAIT_COST, plus the field: the
    patrols' (the plan's `field_costs`, tested on their own in test_field.py) and the walls' (from its definition)."""
    goal, horizon = plan.flight_goal, plan.horizon(plan.flight_goal)
    occupied = plan.world.grid.occupied
    patrols = [s for kind, s in plan.obstacle_routes() if kind == "patrol"]

    walls = [tuple(map(int, o)) for o in zip(*occupied.nonzero(), strict=True)]
    walls_field = functools.cache(lambda c, n: field_by_definition(walls, c, n, eta=plan.options.repulsion))

    def extra(c, n, t):
        if not field:
            return 0.0
        ev = hover(c) if c == n else move(c, n)
        return sum(plan.field_costs(s[t % len(s)]).get(ev, 0.0) for s in patrols) + \
            (walls_field(c, n) if c != n else 0.0)

    dist, heap = {(cell, first): 0.0}, [(0.0, cell, first)]
    while heap:
        d, c, t = heapq.heappop(heap)
        if d > dist[c, t]:
            continue
        if c == goal:  # landing costs nothing
            return d
        if t + 1 >= horizon:
            continue
        for n, step in [*legal_moves(occupied, c), (c, WAIT_COST)]:
            if any(box(c, n) & sweep(s, t % len(s)) or n in sweep(s, (t + 1) % len(s)) for s in patrols):
                continue
            nd = d + step + extra(c, n, t)
            if nd < dist.get((n, t + 1), math.inf) - 1e-12:
                dist[n, t + 1] = nd
                heapq.heappush(heap, (nd, n, t + 1))
    return math.inf


def table(plan: NavPlan):
    events, _, _, _, values = plan.space_time(plan.flight_goal, frozenset())
    cells = sorted(plan.distances(plan.flight_goal, frozenset()))
    return {c: i for i, c in enumerate(cells)}, values


def _patrol_worlds():
    yield "lane", parse_world(LANE, "lane")
    for seed in (3, 5, 12):
        yield f"scenario-{seed}", make_scenario(seed, "random", 2, 8, 0.15, 2).world


@pytest.mark.parametrize("field", [False, True], ids=["no-field", "field"])
@pytest.mark.parametrize("name,world", list(_patrol_worlds()), ids=lambda x: x if isinstance(x, str) else "")
def test_the_cost_to_go_is_the_brute_force_optimum(name, world, field):
    plan = NavPlan(world, NavOptions(timing=True, repulsion=4.0 if field else 0.0))
    index, values = table(plan)
    cells = sorted(index)
    samples = [(plan.flight_start, 1)] + [(cells[i], t) for i, t in zip(range(0, len(cells), 7), itertools.count(2, 3),
                                                                       strict=False)]
    for cell, t in samples:
        best = brute_force(plan, cell, t, field)
        got = values[t][index[cell]]
        if math.isinf(best):  # no way to land in time: the planner's value says so
            assert got >= LATE_COST
        else:
            assert got == pytest.approx(best), (cell, t)


def test_the_verified_model_flies_a_route_of_the_optimal_space_time_cost(tmp_path):
    path = tmp_path / "lane.py"
    path.write_text(LANE_MODEL)
    timed = check_model(path, {}, CheckOptions())
    assert timed.verdict == "verified" and timed.complete
    assert any(b.name == "schedule_planner" for b in timed.program.bthreads)
    mission = load_mission(path, {})
    plan = mission.plan
    result = fly(mission, MissionConfig(seed=0), record=tmp_path / "run.jsonl")
    assert result.outcome == "reached_goal" and result.min_clearance > 0
    steps = [json.loads(line)["event"] for line in (tmp_path / "run.jsonl").read_text().splitlines()
             if json.loads(line)["type"] == "step"]
    cost, cell = 0.0, plan.flight_start
    for e in steps:
        if e.startswith("hover"):
            cost += WAIT_COST
        elif e.startswith("move"):
            n = tuple(int(x) for x in e[e.rindex("(") + 1:-2].split(","))
            cost, cell = cost + math.dist(cell, n), n
    assert cell == plan.flight_goal and any(e.startswith("hover") for e in steps)  # it waited for the patrol
    assert cost == pytest.approx(brute_force(plan, plan.flight_start, 1, field=False))


def test_a_roamer_on_the_route_no_longer_keeps_the_uav_from_the_goal():
    """A roamer's region across the optimal route: the static planner waits in front of it until the battery
    sends the UAV home (some walk of the roamer keeps it there); the space-time planner goes round it."""
    params = scenario_params(SCENARIO_MODEL, {}, 0, 24)
    assert params["roamers"] == 1 and params["dims"] == 2
    static = check_model(SCENARIO_MODEL, {**params, "timing": False}, CheckOptions(strategy="priority"))
    assert [v["kind"] for v in static.violations] == ["hot-terminal"]
    timed = check_model(SCENARIO_MODEL, params, CheckOptions(strategy="priority"))
    assert timed.verdict == "verified" and timed.complete


def test_the_conventional_arm_and_the_b_threads_use_the_same_costs():
    plan = NavPlan(parse_world(LANE, "lane"), NavOptions(timing=True))
    nav = ConventionalEngine(plan)
    nav.step(nav.initial, nav.index("takeoff"))
    first = nav.objects[nav.choose(nav._snapshot())]
    nav.step(nav._snapshot(), nav.index(first))
    assert nav.rounds == 2
    cell, goal = nav.cell, plan.flight_goal
    own = plan.nav_sync(cell, goal, frozenset(), frozenset(), False).cost  # the navigator's, then the planner's
    planner = plan.timing_sync(2, goal, frozenset()).cost
    both = plan.action_costs(cell, goal, frozenset(), frozenset(), False, nav.rounds)
    assert set(both) == set(own) and all(both[e] == pytest.approx(own[e] + planner.get(e, 0.0)) for e in both)
    index, values = table(plan)
    walls = [tuple(map(int, o)) for o in zip(*plan.world.grid.occupied.nonzero(), strict=True)]
    for e in both:  # a move costs its length, the walls' field and the cost-to-go of its end in the next round
        if e.name == "move":
            assert both[e] == pytest.approx(math.dist(*e.data) + field_by_definition(walls, *e.data)
                                            + values[3][index[e.data[1]]])


def test_timing_subsumes_the_replan_and_refuses_the_operator():
    """The replan is on by default; with the space-time planner (whose cost-to-go has the patrols' fields and
    blocks) the navigator does not watch for local minima. The operator link does not combine with it."""
    world = parse_world(LANE, "lane")
    assert NavOptions().replan and NavOptions(timing=True).replan
    assert not NavPlan(world, NavOptions(timing=True)).replanning
    assert NavPlan(world, NavOptions(timing=False)).replanning
    assert NavPlan(world, NavOptions(timing=True, avoidance=False)).replanning  # no field: the static planner
    with pytest.raises(ValueError, match="timing"):
        NavOptions(timing=True, operator=True)


def _scenarios(n: int):
    for i in range(n):
        p = scenario_params(SCENARIO_MODEL, {}, 0, i)
        yield make_scenario(*(p[k] for k in ("seed", "source", "dims", "size", "density", "movers", "roamers",
                                            "hidden")))


def _reaches(occupied, start: tuple, goal: tuple, region: set, lowest: int) -> bool:
    """A breadth-first search at flight level (3D: from `lowest` up) whose moves sweep no cell of `region`."""
    seen, todo = {start}, [start]
    while todo:
        c = todo.pop()
        if c == goal:
            return True
        for n, _ in legal_moves(occupied, c):
            if n not in seen and not box(c, n) & region and (len(n) == 2 or n[2] >= lowest):
                seen.add(n)
                todo.append(n)
    return False


def test_scenario_patrols_cross_the_route_once_and_roamers_never_cut_it():
    roamers = 0
    for s in _scenarios(120):
        grid = s.world.grid
        known = grid.occupied.copy()
        for c in s.hidden:
            known[c] = False
        route = set(astar(grid.__class__(known, 1.0), s.world.start, s.world.goal).cells)
        for lane in s.world.patrols:
            assert len(route & set(lane)) == 1, (s.seed, lane)
        for region in s.world.roamers:
            roamers += 1
            start, goal = s.world.start, s.world.goal
            if grid.dims == 3:
                start, goal = start[:2] + (1,), goal[:2] + (1,)
            assert _reaches(grid.occupied, start, goal, set(region), 1), (s.seed, region)
    assert roamers >= 10
