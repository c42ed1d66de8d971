"""The conventional navigator (the experiment's baseline): the planner's route when nothing is in the way,
never an action the obstacle's body could reach, and the same world flown as the b-threads fly it."""

import heapq
import json
import math

import numpy as np
import pytest
from helpers import ROOT

from bpverify.runtime.conventional import ConventionalEngine
from bpverify.runtime.mission import MissionConfig, fly, load_plan
from nav_bthreads.events import move

CROSSING = ROOT / "models" / "nav_crossing.py"


def octile(occupied: np.ndarray, start: tuple, goal: tuple) -> float:
    """Shortest 8-connected path length without corner cutting (written here, apart from the planner)."""
    dist, heap = {start: 0.0}, [(0.0, start)]
    while heap:
        d, c = heapq.heappop(heap)
        if c == goal:
            return d
        if d > dist[c]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                n = (c[0] + dx, c[1] + dy)
                if (dx, dy) == (0, 0) or not (0 <= n[0] < occupied.shape[0] and 0 <= n[1] < occupied.shape[1]):
                    continue
                if occupied[n] or occupied[c[0] + dx, c[1]] or occupied[c[0], c[1] + dy]:
                    continue
                nd = d + math.hypot(dx, dy)
                if nd < dist.get(n, math.inf) - 1e-12:
                    dist[n] = nd
                    heapq.heappush(heap, (nd, n))
    return math.inf


def test_without_obstacles_it_flies_a_shortest_route(tmp_path):
    mission = load_plan(CROSSING, {"obstacles": False})
    plan = mission.plan
    result = fly(mission, MissionConfig(seed=1), record=tmp_path / "run.jsonl")
    assert result.outcome == "reached_goal"
    rows = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    moves = [r["event"] for r in rows if r["type"] == "step"]
    cells = [plan.flight_start] + [tuple(int(x) for x in e[e.rindex("(") + 1:-2].split(","))
                                   for e in moves if e.startswith("move")]
    length = sum(math.dist(a, b) for a, b in zip(cells, cells[1:], strict=False))
    assert length == pytest.approx(octile(plan.world.grid.occupied, plan.flight_start, plan.flight_goal))
    assert result.min_clearance > 0


def test_it_never_takes_an_action_the_body_could_reach():
    plan = load_plan(CROSSING, {}).plan
    nav = ConventionalEngine(plan)
    nav.step(nav.initial, nav.index("takeoff"))
    nav.cell = (3, 2)
    # a body at (4.5, 2.5) that may come 0.67 m within the period: cell (4, 2) holds it, and the boxes of
    # (4, 1), (4, 3) are 0.5 m from it: every move east is out; (2, *) is 1.5 m away: free
    nav.observe(0, np.array([4.5, 2.5, 1.5]), 0.67)
    chosen = nav.objects[nav.choose(nav._snapshot())]
    assert chosen not in {move((3, 2), (4, c)) for c in (1, 2, 3)}
    assert nav._room(frozenset({(4, 2)})) < 0 and nav._room(frozenset({(4, 3)})) == pytest.approx(0.5 - 0.67)
    assert nav._room(frozenset({(2, 2)})) == pytest.approx(1.5 - 0.67)
    # its own cell is within reach (0.5 m), so every action is unsafe: it leaves for the farthest cells
    assert nav._room(frozenset({(3, 2)})) == pytest.approx(0.5 - 0.67)
    assert chosen.name == "move" and chosen.data[1][0] == 2


def test_the_patrolled_crossing_is_flown_without_collision():
    result = fly(load_plan(CROSSING, {}), MissionConfig(seed=3, position_noise=0.1, gust=2.0))
    assert result.outcome == "reached_goal" and result.min_clearance > 0 and result.bp_steps > 10
