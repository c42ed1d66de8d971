"""The simulated vehicle: its tracking guarantee holds in simulation, phases, limits, invalid parameters."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bpverify.errors import InvalidArgument
from bpverify.runtime.sensors import WindGusts
from bpverify.vehicles import Phase, pointmass
from bpverify.vehicles.pointmass import Vehicle, VehicleParams, move_time, tracking_error_bound

P = VehicleParams()
BOUND = tracking_error_bound(P)
STEPS = round(P.control_period / P.sim_dt)
HEIGHT = P.takeoff_height
MOVES_2D = [d for d in itertools.product((-1, 0, 1), repeat=2) if any(d)]
MOVES_3D = [d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)]


def segment_distance(p, a, b):
    ab = b - a
    length2 = float(ab @ ab)
    s = 0.0 if length2 == 0 else min(max(float((p - a) @ ab) / length2, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + s * ab)))


def fly(cells, wind=None, cell=1.0, z=None):
    """Fly one cell per control period through `cells` (2D cells fly at the take-off height).

    Returns the largest distance from the current segment, the largest distance from the reference at
    the end of each period, the largest speed and acceleration, and the vehicle.
    """
    def centre(c):
        xyz = (np.array(c, dtype=float) + 0.5) * cell
        return xyz if len(c) == 3 else np.append(xyz, HEIGHT if z is None else z)

    vehicle = Vehicle(P, centre(cells[0]), airborne=True)
    worst_path = worst_end = top_speed = top_accel = 0.0
    for a, b in itertools.pairwise(cells):
        start, end = centre(a), centre(b)
        for _ in range(STEPS):
            gust = None if wind is None else wind.step(P.sim_dt)
            vehicle.step(P.sim_dt, end, gust)
            worst_path = max(worst_path, segment_distance(vehicle.position, start, end))
            top_speed = max(top_speed, float(np.linalg.norm(vehicle.velocity)))
            top_accel = max(top_accel, float(np.linalg.norm(vehicle.acceleration)))
        assert not vehicle.busy, "the reference must reach each cell within the control period"
        worst_end = max(worst_end, float(np.linalg.norm(vehicle.position - end)))
    return worst_path, worst_end, top_speed, top_accel, vehicle


def walk(moves, start):
    cells = [start]
    for m in moves:
        cells.append(tuple(c + d for c, d in zip(cells[-1], m, strict=True)))
    return cells


@settings(max_examples=25, deadline=None)
@given(st.lists(st.sampled_from(MOVES_2D), min_size=1, max_size=8), st.integers(0, 2**32 - 1))
def test_tracking_bound_holds_along_random_8_neighbour_paths_in_max_gusts(moves, seed):
    wind = WindGusts(P.max_gust, np.random.default_rng(seed), time_constant=0.3, mean_interval=0.5)
    worst_path, worst_end, top_speed, top_accel, _ = fly(walk(moves, (5, 5)), wind)
    assert worst_path <= BOUND
    assert worst_end <= BOUND  # settled at every reference by the end of its period
    assert top_speed <= P.max_speed
    assert top_accel <= P.max_accel + P.drag * P.max_gust + 1e-9


@settings(max_examples=10, deadline=None)
@given(st.lists(st.sampled_from(MOVES_3D), min_size=1, max_size=6), st.integers(0, 2**32 - 1))
def test_tracking_bound_holds_along_random_26_neighbour_paths_in_max_gusts(moves, seed):
    wind = WindGusts(P.max_gust, np.random.default_rng(seed), time_constant=0.3, mean_interval=0.5)
    worst_path, worst_end, top_speed, _, _ = fly(walk(moves, (5, 5, 5)), wind)
    assert max(worst_path, worst_end) <= BOUND
    assert top_speed <= P.max_speed


def test_every_26_neighbour_move_settles_within_a_control_period():
    for move in MOVES_3D:
        assert move_time(P, math.sqrt(sum(map(abs, move)))) < P.control_period
    worst_path, worst_end, *_ = fly([(0, 0, 0), (1, 1, 1), (0, 0, 0), (1, 0, 0), (1, 1, 0)])
    assert worst_path < 1e-3 and worst_end < 1e-3  # without wind only the profile's sampling is left


def test_bound_is_reached_by_the_worst_wind_and_never_exceeded():
    # the wind pushing with the sign of the error system's impulse response, aimed at step N
    w, dt, n = P.bandwidth, P.sim_dt, 300
    system = np.array([[1 - (w * dt) ** 2 / 2, dt - w * dt**2], [-w * w * dt, 1 - 2 * w * dt]])
    x, response = np.array([dt**2 / 2, dt]), []
    for _ in range(n):
        response.append(x[0])
        x = system @ x
    vehicle = Vehicle(P, (0.5, 0.5, HEIGHT), airborne=True)
    worst = 0.0
    for k in range(n):
        vehicle.step(dt, wind=(0.0, P.max_gust * np.sign(response[n - 1 - k]), 0.0))
        worst = max(worst, float(np.linalg.norm(vehicle.position - (0.5, 0.5, HEIGHT))))
    disturbance_part = BOUND - P.max_accel * dt**2 / 4 * 2 / (w * dt)  # the rest is the sampling allowance
    assert 0.99 * disturbance_part <= worst <= BOUND


def test_takeoff_flight_and_landing_phases():
    vehicle = Vehicle(P, (2.5, 3.5, 0.0))
    for _ in range(10):
        vehicle.step(P.sim_dt, reference=(9.0, 9.0, 9.0), wind=(5.0, 0.0, 0.0))
    assert vehicle.phase == Phase.GROUNDED and vehicle.position.tolist() == [2.5, 3.5, 0.0]
    vehicle.takeoff()
    phases = []
    while vehicle.phase != Phase.FLYING:
        vehicle.step(P.sim_dt, reference=(9.0, 9.0, 9.0))  # ignored until flying
        phases.append(vehicle.phase)
        assert len(phases) < 1000
    assert set(phases) == {Phase.TAKING_OFF, Phase.FLYING}
    assert len(phases) * P.sim_dt == pytest.approx(move_time(P, HEIGHT, P.climb_rate), abs=P.sim_dt)
    assert np.allclose(vehicle.position, (2.5, 3.5, HEIGHT), atol=1e-3)
    with pytest.raises(InvalidArgument, match="takeoff"):
        vehicle.takeoff()
    for _ in range(STEPS):
        vehicle.step(P.sim_dt, reference=(3.5, 3.5, HEIGHT))
    vehicle.land()
    with pytest.raises(InvalidArgument, match="land"):
        vehicle.land()
    while vehicle.phase == Phase.LANDING:
        vehicle.step(P.sim_dt)
    assert vehicle.phase == Phase.LANDED
    assert vehicle.position[2] == 0 and not vehicle.velocity.any()
    assert vehicle.position[:2] == pytest.approx((3.5, 3.5), abs=1e-6)
    assert vehicle.odometry == pytest.approx(2 * HEIGHT + 1.0, abs=0.01)
    vehicle.takeoff()  # a landed vehicle can fly again
    assert vehicle.phase == Phase.TAKING_OFF


def test_references_that_come_too_fast_are_queued_and_the_path_stays_on_the_segments():
    vehicle = Vehicle(P, (0.5, 0.5, HEIGHT), airborne=True)
    a, b, c = np.array([0.5, 0.5, HEIGHT]), np.array([1.5, 0.5, HEIGHT]), np.array([1.5, 1.5, HEIGHT])
    vehicle.step(P.sim_dt, b)
    vehicle.step(P.sim_dt, c)
    assert vehicle.busy and np.array_equal(vehicle.target, c)
    for _ in range(2 * STEPS):
        vehicle.step(P.sim_dt, c)
        p = vehicle.position
        assert min(segment_distance(p, a, b), segment_distance(p, b, c)) < 1e-3
    assert not vehicle.busy and np.allclose(vehicle.position, c, atol=1e-3)


def test_ground_contact_and_floor():
    vehicle = Vehicle(P, (0.5, 0.5, 0.0))
    vehicle.takeoff()
    for _ in range(20):  # a downward gust during the first metres of the climb
        vehicle.step(P.sim_dt, wind=(0.0, 0.0, -P.max_gust))
        assert vehicle.position[2] >= 0


def test_same_seed_same_flight():
    runs = [fly(walk([(1, 0), (1, 1), (0, 1)], (3, 3)), WindGusts(P.max_gust, np.random.default_rng(7)))[-1]
            for _ in range(2)]
    assert np.array_equal(runs[0].position, runs[1].position)
    assert runs[0].odometry == runs[1].odometry


def test_bound_is_documented_value_and_smaller_steps_keep_it_close():
    assert BOUND == pytest.approx(0.0525, abs=1e-4)  # 0.6 / w² (wind) + 6 * dt² / 4 * 2 / (w dt) (sampling)
    assert 0 < P.plan_accel < P.max_accel and 0 < P.plan_speed < P.max_speed
    assert tracking_error_bound(P, dt=P.sim_dt / 2) <= BOUND
    calm = VehicleParams(max_gust=0.0)
    assert P.plan_accel < calm.plan_accel < calm.max_accel  # calm air keeps only the sampling reserve
    sampling = calm.max_accel * calm.sim_dt**2 / 4 * 2 / (calm.bandwidth * calm.sim_dt)
    assert tracking_error_bound(calm) == pytest.approx(sampling, rel=1e-6)


@pytest.mark.parametrize("kwargs, name", [
    (dict(max_speed=0), "max_speed"),
    (dict(max_accel=-1), "max_accel"),
    (dict(radius=float("nan")), "radius"),
    (dict(sim_dt="fast"), "sim_dt"),
    (dict(control_period=0.01), "sim_dt"),
    (dict(bandwidth=40.0), "bandwidth"),
    (dict(drag=-0.1), "drag"),
    (dict(max_gust=20.0), "max_gust"),
])
def test_invalid_params_name_the_parameter(kwargs, name):
    with pytest.raises(InvalidArgument, match=name):
        VehicleParams(**kwargs)


@pytest.mark.parametrize("call, name", [
    (lambda v: v.step(0.0), "dt"),
    (lambda v: v.step(P.sim_dt * 2), "dt"),
    (lambda v: v.step(P.sim_dt, reference=(1.0, 2.0)), "reference"),
    (lambda v: v.step(P.sim_dt, wind=(0.0, float("inf"), 0.0)), "wind"),
    (lambda v: tracking_error_bound(P, dt=1.0), "dt"),
    (lambda v: move_time(P, -1.0), "distance"),
    (lambda v: Vehicle(P, (0.0, 0.0, 1.0)), "position"),
    (lambda v: Vehicle("fast"), "params"),
])
def test_invalid_calls_name_the_argument(call, name):
    with pytest.raises(InvalidArgument, match=name):
        call(Vehicle(P, (0.5, 0.5, 1.0), airborne=True))


@pytest.mark.parametrize("bandwidth,dt", [(4.0, 0.02), (3.0, 0.02), (8.0, 0.01), (2.5, 0.04)])
def test_estimate_gains_sum_the_settled_tail_as_the_loop_does(monkeypatch, bandwidth, dt):
    steps = 3000
    monkeypatch.setattr(pointmass, "_RESPONSE_STEPS", steps)
    a, b = pointmass.error_loop(bandwidth, dt)
    w = bandwidth

    def response(held):  # every step, one after another
        x, total = np.zeros(2), np.zeros(3)
        for k in range(steps):
            x = a @ x + b * (1.0 if held or k == 0 else 0.0)
            e = 1.0 if held else 0.0
            dev = np.abs(np.array([x[0], x[1], -(w**2) * (x[0] + e) - 2 * w * x[1]]) - (-e, 0.0, 0.0))
            total += dev
            if k > 10 and dev.max() < 1e-15:
                break
        return total * (1 + 1e-9)

    loop = (float(response(False)[0]), *(float(g) for g in response(True)[1:]))
    assert pointmass._estimate_gains.__wrapped__(bandwidth, dt) == loop
