"""The fail-safe that avoids (bpverify.runtime.failsafe): reversing or finishing a climb, holding clear of an
intruder, choosing a landing cell the model proves free.

Oracles: the intruder's true path computed here from the deviation's definition (straight to the target
cell's centre at its speed), checked against the logged true trajectory at every integration step; a
brute-force loop over each candidate's samples for the intruder's speed-bounded reach; the patrol's schedule
stepped here round by round for the cells the model lets it sweep; the vehicle's declared limits."""

import json
import math

import numpy as np
import pytest
from helpers import ROOT

from bpverify.runtime import mission as flight
from bpverify.runtime.failsafe import Body, Situation, plan_failsafe
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from bpverify.vehicles import Phase
from bpverify.vehicles.pointmass import Vehicle, VehicleParams

TAKEOFF_MODEL = '''"""A take-off beside a lane patrolled fast (2 m cells, 0.7 m/s)."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = """
world takeoff
cell_size 2.0
map
#######
#.....#
#S...G#
#.....#
#######
patrol 1,1 5,1 speed=0.7
"""


def model():
    return navigation_program(parse_world(WORLD, "takeoff"), NavOptions(), name="nav-takeoff")
'''
SLOW = VehicleParams(climb_rate=1.0, land_rate=0.3)  # a slow climb and descent: the preflight still holds


@pytest.fixture(scope="module")
def takeoff(tmp_path_factory):
    path = tmp_path_factory.mktemp("takeoff") / "takeoff.py"
    path.write_text(TAKEOFF_MODEL)
    return load_mission(path)


def rows(log):
    return [json.loads(line) for line in log.read_text().splitlines()]


def intruder_path(mission, k: int, at: float, target, ts: np.ndarray, altitude: float) -> np.ndarray:
    """Where obstacle k truly is at `ts` after it leaves its route at `at` for `target` (computed here: its
    route position at `at`, then straight to the target's centre at its speed)."""
    from bpverify.runtime.obstacles import MovingObstacle

    kind, cells, speed = mission.plan.obstacle_motion()[k]
    c = mission.plan.world.grid.cell_size
    route = MovingObstacle(cells, speed=speed, radius=0.12, cell_size=c, cyclic=len(cells) > 1, altitude=altitude)
    origin = route.position(at)
    goal = np.append((np.asarray(target, dtype=float) + 0.5) * c, altitude)[:3]
    gap = goal - origin
    dist = float(np.linalg.norm(gap))
    out = np.array([route.position(t) for t in ts])
    after = ts >= at
    out[after] = origin + np.outer(np.minimum(speed * (ts[after] - at), dist) / max(dist, 1e-12), gap)
    return out


def test_an_obstacle_diverted_into_the_climb_collided_with_the_old_failsafe_and_now_stays_clear(takeoff, tmp_path,
                                                                                                monkeypatch):
    """Obstacle 0 patrols the lane beside the start and is diverted at take-off into the UAV's cell. The alarm
    comes during the climb. The old fail-safe (finish the climb, land where it is) met the intruder; the new
    one keeps clear of it, and the true bodies never meet (the intruder's path computed here)."""
    config = MissionConfig(seed=0, vehicle=SLOW, deviations=((0, 0.0, None),))
    chosen = {}
    real = flight.plan_failsafe

    def old(situation, *args, **kw):
        best, considered = real(situation, *args, **kw)
        chosen["situation"], chosen["best"] = situation, best
        return next(m for m in considered if m.name == "climb-then-land"), considered

    monkeypatch.setattr(flight, "plan_failsafe", old)
    before = fly(takeoff, config)
    assert chosen["situation"].phase == "taking_off"  # the alarm came during the climb
    assert before.outcome == "collision" and before.collision["with"] == "obstacle 0"
    monkeypatch.setattr(flight, "plan_failsafe", real)
    log = tmp_path / "takeoff.jsonl"
    after = fly(takeoff, config, record=log)
    assert after.outcome == "failsafe" and after.collision is None and after.min_clearance > 0
    row = next(r for r in rows(log) if r["type"] == "failsafe")
    assert row["failsafe"]["proof"] == "model" and row["failsafe"]["margin"] > 0
    assert row["failsafe"]["manoeuvre"] == chosen["best"].name != "climb-then-land"
    samples = [r for r in rows(log) if r["type"] == "sample"]
    ts = np.array([r["t"] for r in samples])
    truth = np.array([r["truth"] for r in samples])
    ob = intruder_path(takeoff, 0, 0.0, takeoff.plan.flight_start, ts, SLOW.takeoff_height)
    air = truth[:, 2] > 0
    assert (np.linalg.norm(truth[air] - ob[air], axis=1) > SLOW.radius + 0.12).all()


def brute_margin(m, body: Body, t0: float, tube: float, dims: int, altitude: float) -> float:
    """The least gap between a candidate's tube and the body's reach, one sample at a time."""
    best = math.inf
    for t, p, s in zip(m.times, m.points, m.slack, strict=True):
        grow = body.reach + body.speed * max(t - t0, 0.0)
        if dims == 3:
            gap = max(math.dist(p, body.centre) - grow, 0.0)
        else:
            across = max(math.dist(p[:2], body.centre[:2]) - (grow - body.reach), 0.0)
            gap = max(math.hypot(across, p[2] - altitude) - body.reach, 0.0)
        best = min(best, gap - tube - s)
    return best


def test_in_flight_the_failsafe_holds_clear_of_the_intruder(tmp_path, monkeypatch):
    """nav_crossing, obstacle 0 diverted at 6 s towards the UAV: of the manoeuvres the model proves clear of
    the other patrol, the one chosen keeps farthest from the intruder's reach (checked by brute force), and
    the true vehicle stays outside that reach until it touches down."""
    mission = load_mission(ROOT / "models" / "nav_crossing.py")
    seen = {}
    real = flight.plan_failsafe

    def spy(situation, *args, **kw):
        seen["situation"] = situation
        seen["best"], seen["considered"] = real(situation, *args, **kw)
        return seen["best"], seen["considered"]

    monkeypatch.setattr(flight, "plan_failsafe", spy)
    log = tmp_path / "hold.jsonl"
    r = fly(mission, MissionConfig(seed=1, deviations=((0, 6.0, None),)), record=log)
    assert r.outcome == "failsafe" and r.collision is None
    s, best, considered = seen["situation"], seen["best"], seen["considered"]
    intruder = next(b for b in s.bodies if not b.modelled)
    assert intruder.k == 0 and all(b.modelled for b in s.bodies if b.k != 0)
    alt = mission.plan.world.grid
    margins = {id(m): brute_margin(m, intruder, s.t0, s.tube, alt.dims, 1.5) for m in considered}
    for m in considered:
        assert m.margin == pytest.approx(margins[id(m)], abs=1e-9)
    proved = [m for m in considered if m.model_clear and margins[id(m)] > 0]
    assert best.proof == "model" and margins[id(best)] == max(margins[id(m)] for m in proved)
    stay = [m for m in considered if m.name == "land"]
    assert not stay or margins[id(best)] >= margins[id(stay[0])]
    # the truth, sampled at every integration step, never entered the intruder's reach ball before touchdown
    samples = [x for x in rows(log) if x["type"] == "sample" and x["t"] >= s.t0]
    ts = np.array([x["t"] for x in samples])
    truth = np.array([x["truth"] for x in samples])
    air = truth[:, 2] > 0
    grow = intruder.reach + intruder.speed * (ts[air] - s.t0)
    across = np.maximum(np.linalg.norm(truth[air, :2] - intruder.centre[:2], axis=1) - (grow - intruder.reach), 0)
    assert (np.hypot(across, truth[air, 2] - 1.5) - intruder.reach > MissionConfig().vehicle.radius).all()


def schedule_cells(plan, k: int, pos: int, rounds: int) -> list[set]:
    """The cells patrol k may sweep in each of the next `rounds` rounds from schedule position `pos`, stepped
    here: its cell and the next different cell of its schedule, and the cells between them."""
    cells = plan.obstacle_routes()[k][1]
    out = []
    for i in range(rounds):
        p = (pos + i) % len(cells)
        here = cells[p]
        later = [cells[(p + j) % len(cells)] for j in range(1, len(cells) + 1)]
        nxt = next((c for c in later if c != here), here)
        out.append({(x, y) for x in range(min(here[0], nxt[0]), max(here[0], nxt[0]) + 1)
                    for y in range(min(here[1], nxt[1]), max(here[1], nxt[1]) + 1)})
    return out


def test_the_landing_cell_is_one_the_model_proves_free():
    """Hovering at (3,3) between nav_crossing's lanes with patrol 1 about to sweep it: every candidate the
    planner calls model-clear keeps its tube out of the patrol's cells in each round it flies (the schedule
    stepped here), lands on a free cell inside the map, and the one chosen is such a candidate."""
    mission = load_mission(ROOT / "models" / "nav_crossing.py")
    plan, vp = mission.plan, MissionConfig().vehicle
    world = flight.NavWorld(plan, vp.takeoff_height)
    cell = (3, 3)
    routes = plan.obstacle_routes()[1][1]
    pos = next(i for i, c in enumerate(routes) if c == (4, 4))  # patrol 1 beside the UAV, coming its way
    rounds = 4
    here = world.centre(cell)
    s = Situation(t0=20.0, truth=here, velocity=np.zeros(3), phase="flying", busy=False, target=here,
                  target_end=20.0, cell=cell, previous=cell, tube=vp.radius + 0.16,
                  bodies=[Body(1, world.centre((4, 4)), 0.17, 0.2, True, steps=10, position=pos)])
    best, considered = plan_failsafe(s, plan, vp, world.centre, world.altitude)
    swept = schedule_cells(plan, 1, pos, rounds + 2)
    grid = plan.world.grid
    for m in considered:
        assert not grid.occupied[m.land_cell] and grid.in_bounds(m.land_cell)
        low = np.abs(m.points[:, 2] - world.altitude) < s.tube + plan.options.body_radius + m.slack
        hits = False
        for t, p, sl in zip(m.times[low], m.points[low], m.slack[low], strict=True):
            cells = swept[int(math.floor(t / vp.control_period + 1e-9)) - 10]
            for c in cells:
                lo = np.array(c) * grid.cell_size
                gap = np.maximum(np.maximum(lo - p[:2], p[:2] - (lo + grid.cell_size)), 0.0)
                hits |= float(np.linalg.norm(gap)) < s.tube + sl
        assert m.model_clear == (not hits), m.name
    assert best.model_clear and best.proof == "model"
    assert any(not m.model_clear for m in considered)  # landing beside the lane would not be


@pytest.mark.parametrize("at", [0.3, 0.9])
def test_halt_reverses_a_climb_within_the_limits(at):
    """`Vehicle.halt` during the climb: the reference brakes to rest at plan_accel (where halt says), the
    true vehicle keeps its speed and acceleration limits at every step, and lands back below."""
    vp = VehicleParams()
    v = Vehicle(vp, (0.5, 0.5, 0.0))
    v.takeoff()
    for _ in range(round(at / vp.sim_dt)):
        v.step(vp.sim_dt)
    assert v.phase == Phase.TAKING_OFF
    stop = v.halt()
    assert v.phase == Phase.FLYING and 0 < stop[2] < vp.takeoff_height
    top = 0.0
    while v.busy:
        v.step(vp.sim_dt)
        top = max(top, float(v.position[2]))
        assert np.linalg.norm(v.velocity) <= vp.max_speed and np.linalg.norm(v.acceleration) <= vp.max_accel + 1e-9
    assert np.allclose(v.reference, stop) and top <= stop[2] + 0.06
    v.land()
    while v.phase != Phase.LANDED:
        v.step(vp.sim_dt)
        assert np.linalg.norm(v.acceleration) <= vp.max_accel + 1e-9
    assert np.allclose(v.position[:2], (0.5, 0.5), atol=0.06)


def test_a_climb_the_intruder_threatens_low_is_reversed(takeoff, tmp_path):
    """A slower climb (0.9 m/s): at the alarm the UAV is still low, and going back down the column it came up
    keeps farther from the intruder than any way through the flight level. It halts, descends, and lands at
    the start without reaching the take-off height."""
    vp = VehicleParams(climb_rate=0.9)
    log = tmp_path / "reverse.jsonl"
    r = fly(takeoff, MissionConfig(seed=0, vehicle=vp, deviations=((0, 0.0, None),)), record=log)
    row = next(x for x in rows(log) if x["type"] == "failsafe")["failsafe"]
    assert (row["manoeuvre"], row["halt"], row["proof"]) == ("reverse-climb", True, "model")
    assert r.outcome == "failsafe" and r.collision is None and r.min_clearance > 0
    assert r.trajectory[:, 2].max() < vp.takeoff_height - 0.2
    start = takeoff.plan.world.grid.cell_size * (np.array(takeoff.plan.flight_start) + 0.5)
    assert np.allclose(r.trajectory[-1, :2], start, atol=0.2) and r.trajectory[-1, 2] == 0.0
    assert r.top_speed <= vp.max_speed and r.top_accel <= vp.max_accel + 1e-9


def test_rotorpy_halts_a_climb_within_its_envelope():
    """RotorPy's port: halted during the climb it brakes and hovers where `halt` says (within its measured
    tracking bound), its true speed and acceleration within its measured envelope, then lands back."""
    pytest.importorskip("rotorpy")
    from bpverify.runtime.estimator import PoseEstimator
    from bpverify.vehicles.factory import vehicle_params
    from bpverify.vehicles.rotorpy import RotorPyVehicle

    vp = vehicle_params("rotorpy", "hummingbird", 2)
    port = RotorPyVehicle(vp, "hummingbird", (1.5, 1.5, 0.0), PoseEstimator(0.0, np.random.default_rng(0), dims=2))
    port.takeoff()
    port.advance(25)
    stop = port.halt()
    assert port.phase == Phase.FLYING and 0 < stop[2] < vp.takeoff_height
    env = port.envelope
    runs = [port.advance(5) for _ in range(60)]
    assert not port.busy and np.linalg.norm(port.truth() - stop) <= port.bound
    port.land()
    while port.phase != Phase.LANDED:
        runs.append(port.advance(5))
    speed = max(float(np.linalg.norm(s.velocity, axis=1).max()) for s in runs)
    accel = max(float(np.linalg.norm(s.acceleration, axis=1).max()) for s in runs)
    assert speed <= env.max_speed and accel <= env.max_accel
    assert np.allclose(port.truth()[:2], (1.5, 1.5), atol=port.bound)


@pytest.mark.parametrize("name, k, at, halts", [
    ("nav_trap", 0, 7.0, True),       # the alarm mid-move: it halts (from the continuous move) and flies back
    ("nav_crossing", 0, 6.0, False),  # mid-move: it finishes the move, brakes past the cell centre, lands there
    ("nav_crossing", 0, 3.0, False),  # between moves: it escapes
])
def test_the_failsafe_flown_on_the_continuous_reference_stays_clear_and_in_its_tube(name, k, at, halts, tmp_path,
                                                                                      monkeypatch):
    """With the continuous reference (the default), an obstacle diverted at `at`: the fail-safe flies what it
    sampled. The oracle: the truth, at every integration step from the alarm to touchdown, within the proved
    tracking error plus the sample's slack of the chosen manoeuvre's reference at that time (the samples
    either side of it); no collision, the true bodies apart, and the vehicle within its limits."""
    mission = load_mission(ROOT / "models" / f"{name}.py")
    seen = {}
    real = flight.plan_failsafe

    def spy(situation, *args, **kw):
        seen["situation"] = situation
        seen["best"], considered = real(situation, *args, **kw)
        return seen["best"], considered

    monkeypatch.setattr(flight, "plan_failsafe", spy)
    log = tmp_path / "continuous.jsonl"
    config = MissionConfig(seed=int(at), deviations=((k, at, None),))
    assert config.reference == "continuous"
    r = fly(mission, config, record=log)
    header = rows(log)[0]
    assert header["reference"] == "continuous" and header["pass_speed"] > 0
    assert r.outcome == "failsafe" and r.collision is None and r.min_clearance > 0
    s, m = seen["situation"], seen["best"]
    assert m.halt == halts and any(e == "failsafe halt" for _, e, _ in r.references) == halts
    assert s.reference is not None and s.ahead is not None  # the point mass exposes its reference
    track = s.tube - config.vehicle.radius
    pre = m.checked_from
    samples = [x for x in rows(log) if x["type"] == "sample" and x["t"] >= s.t0 and x["truth"][2] > 0]
    ts, truth = np.array([x["t"] for x in samples]), np.array([x["truth"] for x in samples])
    assert len(ts) > 100 and np.allclose(np.diff(ts), config.vehicle.sim_dt)  # every integration step
    worst = -math.inf
    for t, x in zip(ts, truth, strict=True):
        near = [np.linalg.norm(m.points[:pre] - x, axis=1) - m.slack[:pre]] if pre and t <= m.times[pre - 1] else []
        tt = m.times[pre:]
        j = int(np.searchsorted(tt, t))
        pick = np.abs(tt - t) <= config.vehicle.sim_dt / 2 + 1e-9
        pick[max(j - 1, 0):j + 1] = True
        near.append(np.linalg.norm(m.points[pre:][pick] - x, axis=1) - m.slack[pre:][pick])
        worst = max(worst, float(np.concatenate(near).min()) - track)
    assert worst <= 0, f"the truth left the sampled manoeuvre's tube by {worst:.3f} m"
    if halts:  # where halt() said the reference rests is in the sampled manoeuvre (it brakes to there)
        stop = np.array(next(p for _, e, p in r.references if e == "failsafe halt"))
        assert np.linalg.norm(m.points[pre:] - stop, axis=1).min() <= 1e-4  # the log rounds to 0.1 mm
    assert r.top_speed <= config.vehicle.max_speed and r.top_accel <= config.vehicle.max_accel + 1e-9
