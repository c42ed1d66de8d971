"""Faults: the vehicle never collides; it completes the mission or fails safe, and the log says why."""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import ROOT

from bpverify.runtime.estimator import PoseEstimator, ScanMatcher, estimation_allowance
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from bpverify.runtime.sensors import Lidar
from bpverify.runtime.world import NavWorld

CROSSING = ROOT / "models" / "nav_crossing.py"
HIDDEN_WORLD = '''"""A patrol, a roaming bird and a wall the map does not show. The bird may sit on the goal for as
long as it likes, so the model accepts a return home on a low battery."""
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
    options = NavOptions(hidden=((3, 1),), accept=("home-on-battery",))
    return navigation_program(parse_world(WORLD, "hidden"), options, name="nav-hidden")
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
    assert sum(r.outcome == "reached_goal" for r in results) >= 0.95 * len(results)
    # with a hidden wall and a roaming bird by the goal: where the mission logic sent it (home once the battery
    # ran low waiting for the bird)
    results += [fly(hidden, MissionConfig(seed=seed, lidar_noise=0.05, **MODERATE)) for seed in range(6)]
    assert sum(r.outcome == "reached_goal" or r.accepted for r in results) >= 0.95 * len(results)
    assert min(r.min_clearance for r in results) > 0 and not [r for r in results if r.collision]


@pytest.mark.parametrize("dropout", [0.5, 0.95])
def test_lidar_dropout_and_noise(hidden, dropout, tmp_path):
    log = tmp_path / "lidar.jsonl"
    results = [fly(hidden, MissionConfig(seed=seed, lidar_dropout=dropout, lidar_noise=0.1), record=log)
               for seed in range(4)]
    for r in results:
        assert (r.outcome == "reached_goal" or r.accepted or r.outcome == "failsafe") and r.collision is None
        if r.outcome == "failsafe":  # the lidar never saw the wall the model says it sees
            assert r.alarms[0].kind == "waiting" and "seen((3,1))" in r.reason


@pytest.mark.parametrize("k, at, target", [(0, 3.0, (3, 3)), (1, 8.0, (5, 3)), (1, 8.0, None), (0, 6.0, None),
                                           (1, 2.0, (8, 6)), (0, 9.0, (3, 1))])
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
    assert all(r.outcome == "reached_goal" and not r.alarms for r in results)


JUMPS = [(10.0, (1.5, 0.0)), (6.0, (0.0, -0.4)), (14.0, (3.0, 3.0, 0.5))]


@pytest.mark.parametrize("jump", JUMPS)
def test_gps_jumps_are_detected_and_the_lidar_stands_in(crossing, jump, tmp_path):
    """A jump the GPS gates or the lidar catch: the GPS is ignored, the exact lidar's fixes on the map keep the
    estimate within the allowance, and the mission goes on to the goal; the log says why."""
    log = tmp_path / "gps.jsonl"
    result = fly(crossing, MissionConfig(seed=2, position_noise=0.05, gps_jump=jump), record=log)
    assert result.outcome == "reached_goal" and result.collision is None
    assert result.alarms == [] and len(result.notices) == 1
    t, kind, message = result.notices[0]
    assert kind == "gps" and "GPS jump" in message and "the estimate follows the lidar's fixes" in message
    assert jump[0] <= t < jump[0] + 1.0
    notices = [x for x in log_of(log) if x["type"] == "notice"]
    assert [(x["kind"], x["message"]) for x in notices] == [("gps", message)]
    assert log_of(log)[-1]["notices"][0]["message"] == message


@pytest.mark.parametrize("jump", JUMPS)
def test_gps_jumps_fail_safe_when_the_lidar_cannot_stand_in(crossing, jump, tmp_path):
    """With 0.1 m range noise the lidar fixes the position less precisely than the 0.05 m GPS's blend: the
    vehicle fails safe, on the lidar-corrected estimate."""
    log = tmp_path / "gps.jsonl"
    result = fly(crossing, MissionConfig(seed=2, position_noise=0.05, lidar_noise=0.1, gps_jump=jump), record=log)
    assert result.outcome == "failsafe" and result.collision is None and result.min_clearance > 0
    alarm = result.alarms[0]
    assert alarm.kind == "gps" and "GPS jump" in alarm.message and "the lidar cannot stand in" in alarm.message
    assert jump[0] <= alarm.time < jump[0] + 1.0
    kinds = [x["type"] for x in log_of(log)]
    assert kinds.index("alarm") < kinds.index("failsafe") and log_of(log)[kinds.index("alarm")]["kind"] == "gps"


@pytest.mark.parametrize("size", [0.15, 0.2, 0.3])
def test_small_gps_jumps_are_caught_by_the_lidar_before_they_matter(crossing, size, tmp_path):
    """Jumps below the GPS gates, which the slow blend used to carry into the estimate (and into a wall): the
    lidar catches them as the error passes the estimation allowance (the logged poses never exceed it by more
    than the gate's millimetre and the log's rounding)."""
    for seed, (dx, dy) in enumerate([(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-0.6, 0.8)]):
        log = tmp_path / f"jump{seed}.jsonl"
        jump = (4.0 + 3 * seed, (size * dx, size * dy))
        result = fly(crossing, MissionConfig(seed=seed, position_noise=0.1, gps_jump=jump), record=log)
        assert result.outcome in ("reached_goal", "failsafe") and result.collision is None and result.min_clearance > 0
        records = [(t, m) for t, k, m in result.notices if k == "gps"] + \
            [(a.time, a.message) for a in result.alarms if a.kind == "gps"]
        assert records and "lidar" in records[0][1] and records[0][0] >= jump[0]
        steps = [x for x in log_of(log) if x["type"] == "step"]
        error = max(abs(p - q) for x in steps for p, q in zip(x["pose"][:2], x["truth"][:2], strict=True))
        assert error <= estimation_allowance(0.1, 2) + 0.002


def test_no_false_alarm_from_the_lidar_under_moderate_faults(crossing):
    """10 % dropout, 0.1 m range noise, 0.1 m position noise, 2 m/s gusts: the lidar never doubts the GPS."""
    results = [fly(crossing, MissionConfig(seed=seed, lidar_noise=0.1, **MODERATE)) for seed in range(20)]
    assert all(r.outcome == "reached_goal" for r in results)
    assert not [r for r in results if r.alarms or r.notices]


def scan_world(rows: list[str], hidden: tuple = ()) -> NavWorld:
    """A `NavWorld` of a map drawn as rows of ``#`` and ``.`` (row j is y = j), cell size 1 m, flown at 1.5 m;
    the `hidden` cells among the blocked ones are not on the map."""
    occupied = np.array([[ch == "#" for ch in row] for row in rows]).T
    grid = SimpleNamespace(dims=2, cell_size=1.0, shape=occupied.shape, occupied=occupied)
    return NavWorld(SimpleNamespace(world=SimpleNamespace(grid=grid), hidden=hidden), 1.5)


def test_scan_matching_finds_the_offset_through_occlusion_dropout_and_noise():
    world = scan_world(["##########", "#........#", "#...##...#", "#........#", "#........#", "##########"])
    truth, error = np.array([2.3, 1.6, 1.5]), np.array([0.07, -0.04, 0.0])
    bird = ([[3.2, 3.3, 1.5]], [0.3])  # a dynamic obstacle between the UAV and the wall
    exact = Lidar(180, 10.0, dropout=0.3)
    ranges = exact.scan(truth, world.occupied, 1.0, *bird, rng=np.random.default_rng(0))
    fix = ScanMatcher(world, exact).match(truth + error, ranges)
    assert fix.offset == pytest.approx(error[:2], abs=1e-9) and np.all(fix.rays >= 8)
    noisy = Lidar(180, 10.0, noise_std=0.1, dropout=0.1)
    matcher = ScanMatcher(world, noisy)
    rng = np.random.default_rng(1)
    z = [(f.offset - error[:2]) / f.std for f in (matcher.match(truth + error, noisy.scan(truth, world.occupied,
                                                  1.0, *bird, rng=rng)) for _ in range(50))]
    assert np.abs(z).max() < 5 and 0.6 < np.std(z) < 1.4  # honest standard errors


def test_without_mapped_structure_in_range_the_lidar_cannot_stand_in():
    """An open field: no lidar fix; a GPS jump then fails safe (the lidar has nothing to check against)."""
    world = scan_world(["." * 30] * 30)
    lidar = Lidar(180, 10.0)
    matcher = ScanMatcher(world, lidar)
    fix = matcher.match(np.array([15.5, 15.5, 1.5]), lidar.scan((15.5, 15.5, 1.5), world.occupied, 1.0))
    assert np.isnan(fix.offset).all() and not fix.rays.any()
    estimator = PoseEstimator(0.05, np.random.default_rng(0), jump=(1.0, (1.0, 0.0)), dims=2,
                              locate=lambda t, truth, estimate: matcher.match(
                                  estimate, lidar.scan(truth, world.occupied, 1.0)))
    reports = [estimator.update(0.1 * i, np.array([15.5, 15.5, 1.5])) for i in range(20)]
    assert reports[:10] == [None] * 10
    message, fatal = reports[10]
    assert fatal and "GPS jump" in message and "sees too little mapped structure across x" in message


# Scenario 115 of `bpverify experiment --seed 0` around its false GPS alarm: a street below a block (y = 10,
# 11), a wall far to the left, and a hidden obstacle at (6, 9) beside the UAV flying down x = 5.5. Rays hitting
# the hidden cell's left face land near the block's lower face, which they were matched with before: a y
# offset of up to 0.28 m with no GPS fault.
BESIDE_HIDDEN = ["............", "............", "#...........", "#...........", "#...........", "............",
                 "............", "............", "............", "......#.....", "......####..", "......####.."]


def beside_hidden(charted: bool, jump=None):
    """The scenario-115 geometry with 10 % dropout and 0.1 m GPS noise: its map fix ``fix(truth, estimate)``
    (the hidden cell on the matcher's map when `charted`) and an estimator checked by it (with the GPS `jump`)."""
    world = scan_world(BESIDE_HIDDEN, hidden=((6, 9),))
    lidar = Lidar(180, 10.0, dropout=0.1)
    matcher = ScanMatcher(world, lidar)
    if charted:
        matcher.chart([(6, 9)])
    rng = np.random.default_rng(3)

    def fix(truth, estimate):
        return matcher.match(estimate, lidar.scan(truth, world.occupied, 1.0, rng=rng))

    estimator = PoseEstimator(0.1, np.random.default_rng(0), jump=jump, dims=2,
                              locate=lambda t, truth, estimate: fix(truth, estimate))
    return fix, estimator


def down_the_street(t: float) -> np.ndarray:
    """Where the UAV is at `t` (s): from (5.507, 10.5) down to where scenario 115 raised its alarm, (5.507,
    8.997), at 0.5 m/s, then hovering."""
    return np.array([5.507, max(10.5 - 0.5 * t, 8.997), 1.5])


@pytest.mark.parametrize("charted", [False, True], ids=["unseen", "found"])
def test_a_hidden_obstacle_beside_the_uav_is_no_gps_jump(charted):
    """No GPS fault: whether or not the lidar has found the hidden obstacle yet, its faces never pass for the
    map's, so no fix is off the truth and nothing is reported (the oracle: the truth the scans are taken at)."""
    fix, estimator = beside_hidden(charted)
    rng = np.random.default_rng(5)
    for y in np.arange(10.5, 8.45, -0.05):
        truth, error = np.array([5.5, y, 1.5]), np.append(rng.normal(0.0, 0.03, 2), 0.0)
        found = fix(truth, truth + error)
        known = np.isfinite(found.offset)
        assert np.all(np.abs(found.offset[known] - error[:2][known]) <= 5 * found.std[known] + 1e-6), y
    assert [estimator.update(0.1 * i, down_the_street(0.1 * i)) for i in range(300)] == [None] * 300


@pytest.mark.parametrize("charted", [False, True], ids=["unseen", "found"])
@pytest.mark.parametrize("jump", [(0.0, 0.5), (0.5, 0.0), (0.15, 0.0)], ids=["across", "along", "small"])
def test_a_gps_jump_beside_a_hidden_obstacle_is_still_caught(charted, jump):
    """The same flight with a GPS jump at 2 s: 0.5 m across or along the street, found within a second (by the
    GPS gates); 0.15 m along it, below those gates, found by the lidar's fix on the wall or the hidden cell."""
    _, estimator = beside_hidden(charted, jump=(2.0, jump))
    reports = [(0.1 * i, estimator.update(0.1 * i, down_the_street(0.1 * i))) for i in range(60)]
    t, (message, _) = next((t, r) for t, r in reports if r is not None)
    assert 2.0 <= t < (3.0 if max(jump) == 0.5 else 4.0) and "GPS jump" in message
    assert max(jump) == 0.5 or message.startswith("the lidar's fix on the map")


# Scenario 237 (seed 0) around its false GPS alarm: an 8 x 8 x 3 world, the levels z = 0, 1, 2 from the
# bottom up (row j of a level is y = j), a hidden obstacle at (4, 6, 2). The UAV descends from level 2 to
# level 1 at (3.48, 7.0): a planar scan truly at z = 2.003, read from an estimate at 1.997, hit the hidden
# cell's side and was matched with a face of level 1's block (4, 5, 1), 0.28 m off.
LEVELS_237 = [[".###....", "#.#####.", "..##..#.", "..#.....", "#.#...#.", "....##..", "..##.#..", "##..#..#"],
              [".###....", "...####.", "..##..#.", "..#.....", "..#...#.", "....#...", "..#..#..", ".#..#..#"],
              ["........", "........", "........", "........", "........", "........", "....#...", "........"]]


def test_a_scan_at_a_levels_floor_is_matched_with_the_faces_of_both_levels():
    """Scans taken around the floor of level 2 (and amid level 1), read from estimates up to 0.05 m off in
    height: no fix off the truth, whether or not the lidar has found the hidden obstacle (the oracle: the truth
    and the error)."""
    occupied = np.array([[[ch == "#" for ch in row] for row in level] for level in LEVELS_237]).transpose(2, 1, 0)
    grid = SimpleNamespace(dims=3, cell_size=1.0, shape=occupied.shape, occupied=occupied)
    world = NavWorld(SimpleNamespace(world=SimpleNamespace(grid=grid), hidden=((4, 6, 2),)), 1.5)
    lidar = Lidar(180, 10.0, dropout=0.1)
    rng = np.random.default_rng(6)
    for charted in (False, True):
        matcher = ScanMatcher(world, lidar, height_error=estimation_allowance(0.1, 3))
        if charted:
            matcher.chart([(4, 6, 2)])
        fixes = 0
        for y in np.arange(6.9, 7.31, 0.05):
            for z in (1.5, 1.95, 1.997, 2.003, 2.05):
                truth = np.array([3.484, y, z])
                error = np.append(rng.normal(0.0, 0.03, 2), rng.uniform(-0.05, 0.05))
                found = matcher.match(truth + error, lidar.scan(truth, occupied, 1.0, rng=rng))
                known = np.isfinite(found.offset)
                fixes += known.sum()
                assert np.all(np.abs(found.offset[known] - error[:2][known]) <= 5 * found.std[known] + 1e-6), (y, z)
        assert fixes > 0


def test_any_strategy_is_safe(crossing, hidden):
    """Safety was verified for every strategy: seeded random choices never collide (liveness may suffer)."""
    for mission in (crossing, hidden):
        for seed in range(6):
            result = fly(mission, MissionConfig(seed=seed, strategy="random", **MODERATE))
            assert result.collision is None and result.outcome in ("reached_goal", "landed", "failsafe", "timeout")


@pytest.mark.parametrize("name", ["nav_trap", "nav_crossing", "nav_tower"])
def test_a_diverted_obstacle_flies_around_walls_never_through_them(name):
    """Every obstacle diverted, at every second of its first 20, towards every free cell of the map: its body
    never overlaps a static cell (the oracle: the distance to the map's boxes, sampled every 0.05 s) and it
    ends at the cell's centre when a way there exists."""
    from bpverify.runtime.world import ObstacleTrack

    mission = load_mission(ROOT / "models" / f"{name}.py", {})
    plan = mission.plan
    world = NavWorld(plan, 1.5)
    free = [tuple(int(x) for x in c) for c in np.argwhere(~world.occupied)]
    rng = np.random.default_rng(0)
    for k, (kind, cells, speed) in enumerate(plan.obstacle_motion()):
        for at in range(0, 20, 3 if world.dims == 3 else 1):
            for target in [free[i] for i in rng.choice(len(free), 4, replace=False)]:
                tr = ObstacleTrack(k, kind, cells, world, 0.12, speed, 80.0, np.random.default_rng(k))
                tr.deviate(float(at), target)
                ts = np.arange(at, at + 120.0, 0.05)
                pos = tr.positions(ts)
                assert world.static_clearance(pos).min() >= 0.12 - 1e-9, (k, at, target)
                assert np.allclose(pos[-1], world.centre(target)), (k, at, target)
