"""Faults: the vehicle never collides; it completes the mission or fails safe, and the log says why."""

import json

import pytest
from helpers import ROOT

from bpverify.runtime.mission import MissionConfig, fly, load_mission

CROSSING = ROOT / "models" / "nav_crossing.py"
HIDDEN_WORLD = '''"""A patrol, a roaming bird and a wall the map does not show."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = """
world hidden
map
########
#S.#...#
#......#
#..#...#
#.....G#
########
patrol 1,2 6,2
roam 4,3..5,4
"""


def model():
    return navigation_program(parse_world(WORLD, "hidden"), NavOptions(hidden=((3, 1),)), name="nav-hidden")
'''
MODERATE = dict(lidar_dropout=0.1, position_noise=0.1, gust=2.0)


@pytest.fixture(scope="module")
def crossing():
    return load_mission(CROSSING, {})


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    path = tmp_path_factory.mktemp("faults") / "hidden_nav.py"
    path.write_text(HIDDEN_WORLD)
    return load_mission(path, {})


def log_of(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_moderate_faults_still_land_at_the_goal(crossing, hidden):
    """10 % lidar dropout, 0.1 m position noise, 2 m/s gusts: at least 95 % of 40 missions land at the goal."""
    results = [fly(crossing, MissionConfig(seed=seed, **MODERATE)) for seed in range(40)]
    assert sum(r.outcome == "landed" and r.landing_site == "goal" for r in results) >= 0.95 * len(results)
    # with a hidden wall and a roaming bird by the goal: where the mission logic sent it (home once the battery
    # ran low waiting for the bird)
    results += [fly(hidden, MissionConfig(seed=seed, lidar_noise=0.05, **MODERATE)) for seed in range(6)]
    assert sum(r.outcome == "landed" and r.landing_site == r.sent_to for r in results) >= 0.95 * len(results)
    assert min(r.min_clearance for r in results) > 0 and not [r for r in results if r.collision]


@pytest.mark.parametrize("dropout", [0.5, 0.95])
def test_lidar_dropout_and_noise(hidden, dropout, tmp_path):
    log = tmp_path / "lidar.jsonl"
    results = [fly(hidden, MissionConfig(seed=seed, lidar_dropout=dropout, lidar_noise=0.1), record=log)
               for seed in range(4)]
    for r in results:
        assert r.outcome in ("landed", "failsafe") and r.collision is None
        if r.outcome == "failsafe":  # the lidar never saw the wall the model says it sees
            assert r.alarms[0].kind == "waiting" and "seen((3,1))" in r.reason


@pytest.mark.parametrize("k, at, target", [(0, 3.0, (3, 3)), (1, 8.0, (5, 3)), (1, 8.0, None), (0, 12.0, None),
                                           (1, 2.0, (8, 6)), (0, 9.0, (8, 1))])
def test_an_obstacle_leaving_its_route_raises_an_alarm_and_fails_safe(crossing, k, at, target, tmp_path):
    log = tmp_path / "deviate.jsonl"
    result = fly(crossing, MissionConfig(seed=1, deviations=((k, at, target),)), record=log)
    assert result.outcome == "failsafe" and result.collision is None
    alarm = result.alarms[0]
    assert alarm.kind in ("obstacle-track", "environment") and f"obstacle {k}" in alarm.message
    assert alarm.time >= at
    lines = log_of(log)
    kinds = [x["type"] for x in lines]
    assert "alarm" in kinds and kinds.index("alarm") < kinds.index("failsafe") < len(kinds) - 1
    assert lines[-1]["outcome"] == "failsafe" and lines[-1]["alarms"][0]["message"] == alarm.message
    # after the alarm the engine stops: no BP step is logged after it
    assert "step" not in kinds[kinds.index("alarm"):]


def test_gusts_beyond_the_declared_envelope_are_caught_not_collided(crossing):
    results = [fly(crossing, MissionConfig(seed=seed, gust=4.0)) for seed in range(6)]
    assert all(r.collision is None for r in results)
    assert any(r.outcome == "failsafe" for r in results)
    for r in results:
        if r.outcome == "failsafe":
            assert r.alarms[0].kind == "tracking" and "exceeds the proved bound" in r.alarms[0].message


def test_gusts_within_the_envelope_never_raise_the_tracking_alarm(crossing):
    results = [fly(crossing, MissionConfig(seed=seed, gust=2.0)) for seed in range(8)]
    assert all(r.outcome == "landed" and not r.alarms for r in results)


@pytest.mark.parametrize("jump", [(10.0, (1.5, 0.0)), (6.0, (0.0, -0.4)), (14.0, (3.0, 3.0, 0.5))])
def test_gps_jumps_are_detected_and_fail_safe(crossing, jump, tmp_path):
    log = tmp_path / "gps.jsonl"
    result = fly(crossing, MissionConfig(seed=2, position_noise=0.05, gps_jump=jump), record=log)
    assert result.outcome == "failsafe" and result.collision is None
    assert result.alarms[0].kind == "gps" and "GPS jump" in result.alarms[0].message
    assert jump[0] <= result.alarms[0].time < jump[0] + 1.0
    assert any(x["type"] == "alarm" and x["kind"] == "gps" for x in log_of(log))


def test_any_strategy_is_safe(crossing, hidden):
    """Safety was verified for every strategy: seeded random choices never collide (liveness may suffer)."""
    for mission in (crossing, hidden):
        for seed in range(6):
            result = fly(mission, MissionConfig(seed=seed, strategy="random", **MODERATE))
            assert result.collision is None and result.outcome in ("landed", "failsafe", "timeout")
