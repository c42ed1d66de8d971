"""The static potential field (walls and lidar-found obstacles) against its definition, the cost-to-go over it
against a brute-force search, the route it changes in the shipped pillar world, corridors it leaves passable,
and the stall rule of the replan."""

import heapq
import itertools
import json
import math

import numpy as np
import pytest
from helpers import ROOT, field_by_definition

from bpverify.check import CheckOptions, check_model
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from nav_bthreads.events import hover, move
from nav_bthreads.plan import NavOptions, NavPlan
from nav_bthreads.worlds import load_world, parse_world

PILLAR = ROOT / "models" / "nav_pillar.py"
WORLDS = ROOT / "nav_bthreads" / "worlds"

# A corridor one cell wide that winds three times: every move of the only route has a wall ahead or beside.
WINDING = """
world winding
map
#######
#S....#
#####.#
#.....#
#.#####
#....G#
#######
"""


def legal_moves(occupied, c: tuple):
    """8- (26-) connected moves whose bounding box is free of `occupied` cells (no corner cutting), with lengths."""
    for d in itertools.product((-1, 0, 1), repeat=len(c)):
        n = tuple(x + dx for x, dx in zip(c, d, strict=True))
        if not any(d) or not all(0 <= x < s for x, s in zip(n, occupied.shape, strict=True)):
            continue
        box = itertools.product(*(range(min(a, b), max(a, b) + 1) for a, b in zip(c, n, strict=True)))
        if not any(occupied[b] for b in box):
            yield n, math.sqrt(sum(x * x for x in d))


def obstacle_cells(occupied) -> list[tuple]:
    return [tuple(map(int, o)) for o in zip(*occupied.nonzero(), strict=True)]


def least_costs(occupied, source: tuple, weight) -> dict:
    """Bellman-Ford from `source` over the legal moves: the least sum of weight(c, n, step) to every cell."""
    cells = [tuple(map(int, c)) for c in zip(*(~occupied).nonzero(), strict=True)]
    cost = {c: math.inf for c in cells}
    cost[source] = 0.0
    for _ in cells:
        changed = False
        for c in cells:
            for n, step in legal_moves(occupied, c) if cost[c] < math.inf else ():
                if cost[c] + weight(c, n, step) < cost[n] - 1e-12:
                    cost[n], changed = cost[c] + weight(c, n, step), True
        if not changed:
            return cost
    return cost


def test_the_static_field_is_its_definition():
    """Every legal move's static field, in 2D and 3D, before and after the lidar finds hidden obstacles
    (found ones repel, unfound ones do not), equals the definition written out."""
    crossing = load_world(WORLDS / "crossing.world")
    cases = [(crossing, ((4, 3), (5, 3))), (load_world(WORLDS / "tower.world"), ()),
             (load_world(WORLDS / "pillar.world"), ())]
    for world, hidden in cases:
        plan = NavPlan(world, NavOptions(hidden=hidden))
        occupied = world.grid.occupied
        for known in {frozenset(), frozenset(hidden[:1]), frozenset(hidden)}:
            obstacles = [o for o in obstacle_cells(occupied) if o not in set(hidden) - known]
            for c in obstacle_cells(~occupied):
                for n, _ in plan.steps(c, known, frozenset()):
                    assert plan.static_field(c, n, known) == pytest.approx(field_by_definition(obstacles, c, n)), \
                        (world.grid.name, known, c, n)
    assert NavPlan(crossing, NavOptions(avoidance=False)).edges((1, 1), frozenset(), frozenset()) == \
        tuple((n, s, s, s) for n, s in legal_moves(crossing.grid.occupied, (1, 1)))  # plain A*: no field


@pytest.mark.parametrize("name", ["pillar", "crossing", "tower"])
def test_the_cost_to_go_is_the_least_cost_over_the_field(name):
    world = load_world(WORLDS / f"{name}.world")
    plan = NavPlan(world, NavOptions(obstacles=False))
    occupied = world.grid.occupied
    walls = obstacle_cells(occupied)
    goal = plan.flight_goal
    for c in [plan.flight_start] + obstacle_cells(~occupied)[::9]:
        if not plan.flyable(c):
            continue
        oracle = least_costs(occupied, c, lambda a, b, step: step + field_by_definition(walls, a, b))
        assert plan.distances(goal, frozenset())[c] == pytest.approx(oracle[goal]), c


def _flown(tmp_path, avoidance: bool):
    record = tmp_path / f"flight-{avoidance}.jsonl"
    result = fly(load_mission(PILLAR, {"avoidance": avoidance}), MissionConfig(seed=0), record=record)
    rows = [json.loads(line) for line in record.read_text().splitlines()]
    moves = [r["event"] for r in rows if r["type"] == "step" and r["event"].startswith("move")]
    ends = [tuple(int(x) for x in m[m.rindex("(") + 1:-2].split(",")) for m in moves]
    return result, [tuple(int(x) for x in moves[0][6:moves[0].index(")")].split(","))] + ends


def test_the_field_pushes_the_route_off_the_pillar(tmp_path):
    """nav_pillar: plain A* flies right under the L-shaped pillar; the field picks, among the shortest routes,
    one a row further off. Oracles: Dijkstra over (length, field cost) and Bellman-Ford over length + field,
    written from the definition; the flown routes and clearances."""
    world = load_world(WORLDS / "pillar.world")
    occupied = world.grid.occupied
    walls = obstacle_cells(occupied)
    pillar = {(3, 3), (3, 4), (4, 4)}
    assert {tuple(int(x) + 1 for x in c) for c in np.argwhere(occupied[1:-1, 1:-1])} == pillar
    field = {}

    def u(c, n):
        if (c, n) not in field:
            field[c, n] = field_by_definition(walls, c, n)
        return field[c, n]

    # the least (length, field cost) from the start, by Dijkstra; and the least field cost (Bellman-Ford)
    start, goal = world.start, world.goal
    best = {start: (0.0, 0.0)}
    heap = [(0.0, 0.0, start)]
    while heap:
        length, cost, c = heapq.heappop(heap)
        if (length, cost) > best[c]:
            continue
        for n, step in legal_moves(occupied, c):
            cand = (length + step, cost + step + u(c, n))
            if n not in best or cand < tuple(b - 1e-12 for b in best[n]):
                best[n] = cand
                heapq.heappush(heap, (*cand, n))
    shortest, field_of_shortest = best[goal]
    least = least_costs(occupied, start, lambda a, b, step: step + u(a, b))[goal]
    assert least == pytest.approx(field_of_shortest) == pytest.approx(shortest)  # a shortest route has no field

    assert check_model(PILLAR, {}, CheckOptions()).verdict == "verified"
    assert check_model(PILLAR, {"avoidance": False}, CheckOptions()).verdict == "verified"
    plain, plain_route = _flown(tmp_path, avoidance=False)
    pushed, pushed_route = _flown(tmp_path, avoidance=True)
    for result, route in ((plain, plain_route), (pushed, pushed_route)):
        assert result.outcome == "reached_goal" and route[0] == start and route[-1] == goal

    def length(route):
        return sum(math.dist(a, b) for a, b in itertools.pairwise(route))

    def air(route):  # the least distance between a cell of the route and one of the pillar, centre to centre
        return min(math.dist(c, p) for c in route for p in pillar)

    assert length(plain_route) == pytest.approx(shortest) == pytest.approx(length(pushed_route))
    assert sum(u(a, b) for a, b in itertools.pairwise(plain_route)) > 1.0  # plain A* flies into the field
    assert sum(u(a, b) for a, b in itertools.pairwise(pushed_route)) == 0.0
    assert air(plain_route) == 1.0 and air(pushed_route) == pytest.approx(math.sqrt(2))
    assert len(pushed_route) == len(plain_route)  # as many rounds
    assert plain.min_clearance < 0.2 and pushed.min_clearance > 0.4


def test_a_winding_corridor_is_flown_as_plain_a_star_flies_it(tmp_path):
    """The field is a soft preference over the planner's weights, so it has no local minimum: from every cell
    of a one-cell-wide winding corridor (where every move is repelled) the navigator's own choice descends to
    the goal, and the verified model lands there along the only route."""
    world = parse_world(WINDING, "winding")
    plan = NavPlan(world)
    for c in obstacle_cells(~world.grid.occupied):
        here, seen = c, set()
        while here != plan.flight_goal:
            cost = plan.nav_costs(here, plan.flight_goal, frozenset(), frozenset(), False)
            action = min(cost, key=lambda e: (cost[e], str(e)))
            assert action.name == "move" and here not in seen, (c, here, action)
            seen.add(here)
            here = action.data[1]
    assert any(plan.static_field(c, n, frozenset()) > 0 for c, n in itertools.pairwise(plan.route))
    path = tmp_path / "winding.py"
    path.write_text(f'from nav_bthreads.program import navigation_program\nfrom nav_bthreads.worlds import '
                    f'parse_world\nEXPECT = "verified"\nSTRATEGY = "priority"\n\n\ndef model():\n    return '
                    f'navigation_program(parse_world("""{WINDING}""", "winding"))\n')
    r = check_model(path, {}, CheckOptions())
    assert r.verdict == "verified" and r.complete
    result = fly(load_mission(path, {}), MissionConfig(seed=0))
    assert result.outcome == "reached_goal" and result.min_clearance > 0


def test_the_stall_rule_counts_held_rounds():
    """`NavPlan.watch` in the trap, by hand: a round at a held cell that does not descend the cost-to-go adds
    2, any other round takes 1 off; 6 (three stall rounds) is a local minimum."""
    plan = NavPlan(load_world(WORLDS / "trap.world"), NavOptions(repulsion=10.0))  # as models/nav_trap.py
    goal, gap = plan.flight_goal, (5, 3)
    assert plan.stall_limit == 6 and gap in plan.held(goal, frozenset()) and (1, 1) not in plan.held(goal, frozenset())
    h = plan.distances(goal, frozenset())
    own = move(gap, (5, 4))  # through the gap, towards the goal
    assert h[(5, 4)] < h[gap]

    def run(rounds: str, cell=gap) -> list[int]:
        out, stall = [], 0
        for r in rounds:
            stall = plan.watch(stall, cell, goal, frozenset(), hover(cell) if r == "D" else own)
            out.append(stall)
        return out

    assert run("DDD") == [2, 4, 6]
    assert run("DPDPDPDPD") == [2, 1, 3, 2, 4, 3, 5, 4, 6]
    assert run("DPPDPPDPP") == [2, 1, 0] * 3
    assert run("DDD", cell=(1, 1)) == [0, 0, 0]  # nothing can hold the UAV there: not watched


def test_the_critical_radius_is_the_body_and_a_margin():
    assert NavOptions().critical_radius == pytest.approx(0.8)
    assert NavOptions(uav_radius=0.5, field_margin=0.25).critical_radius == pytest.approx(0.75)
    world = parse_world("world w\ncell_size 2.0\nmap\n#####\n#S.G#\n#####\n", "w")
    assert NavPlan(world).moving_radius == pytest.approx(0.8 + 0.25 / 2)  # a moving body's reserve, in cells
    with pytest.raises(ValueError, match="uav_radius"):
        NavOptions(uav_radius=-0.1)
