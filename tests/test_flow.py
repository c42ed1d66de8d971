"""The continuous reference (`Vehicle.fly_through`): flown through the cells without stopping, inside the cells each
move sweeps, within the limits, and proved so (or refused) by the preflight.

The oracles are independent of the proof: the swept cells are the bounding box of the two cells' boxes, read off
the cell indices; the reference and the true vehicle are sampled at every (1 ms or 20 ms) step and checked
against that box with the tracking bound and the body's radius; the braking distance is the closed form
v²/2a; the limits are the vehicle's declared ones.
"""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from bpverify.errors import InvalidArgument
from bpverify.runtime import mission as mission_module
from bpverify.runtime.mission import MissionConfig, UnsafeParameters, fly, load_mission
from bpverify.runtime.refinement import (
    RefinementParams,
    default_pass_speed,
    flow_axis_limits,
    prove_refinement,
)
from bpverify.runtime.sensors import WindGusts
from bpverify.vehicles import Phase
from bpverify.vehicles.pointmass import Vehicle, VehicleParams, flow_limits, flow_profile, tracking_error_bound

P = VehicleParams()
BOUND = tracking_error_bound(P)
STEPS = round(P.control_period / P.sim_dt)
FINE = 20  # reference samples per integration step: 1 ms


def centre(cell, size):
    xyz = (np.array(cell, dtype=float) + 0.5) * size
    return xyz if len(cell) == 3 else np.append(xyz, P.takeoff_height)


def swept_box(a, b, size):
    """The cells move a -> b sweeps, as the bounding box of their boxes (z unbounded in 2D)."""
    lo = np.minimum(np.array(a), np.array(b)) * size
    hi = (np.maximum(np.array(a), np.array(b)) + 1) * size
    if len(a) == 2:
        lo, hi = np.append(lo, -np.inf), np.append(hi, np.inf)
    return lo, hi


def outside(point, reach, box):
    """How far the ball of radius `reach` at `point` reaches out of `box` (<= 0: inside)."""
    lo, hi = box
    return float(max((lo - (point - reach)).max(), ((point + reach) - hi).max()))


def exits(cells, speed, target=None):
    """The mission's exit velocities for a walk: `speed` along each axis moved (`_Flight._exit`), at rest after a
    hover and into `target` when the move reverses no axis."""
    out, last = [], np.zeros(3)
    for a, b in itertools.pairwise(cells):
        step = np.zeros(3)
        step[:len(a)] = np.sign(np.subtract(b, a))
        v = np.zeros(3) if not step.any() or (b == target and not np.any(step * last < 0)) else speed * step
        out.append(v)
        last = v
    return out


def fly_walk(cells, size=1.0, speed=None, wind=None, target=None, tail=True, fine=False):
    """Fly the walk `cells` one move per period with the continuous reference and sample it: the largest excess
    of the reference (grown by the tracking bound and the radius) and of the true body over the move's swept
    cells, the reference's largest speed and acceleration, the truth's, and the vehicle. With `tail`, one more
    period with no move after the last (the vehicle brakes) is checked against the last cell. Asserts that each
    move ends at its cell centre with the period and that the reference stays within the box of the move's two
    centres grown by the braking distance w²/2a."""
    axes = len(cells[0])
    rp = RefinementParams.from_vehicle(P, cell_size=size, dims=axes)
    w = default_pass_speed(rp) if speed is None else speed
    vehicle = Vehicle(P, centre(cells[0], size), airborne=True, axes=axes)
    dt = P.sim_dt / FINE if fine else P.sim_dt
    n = STEPS * (FINE if fine else 1)
    accel, _ = flow_limits(P, axes)
    grow = w * w / (2 * accel)  # closed-form braking distance from the pass speed
    worst_ref = worst_body = ref_speed = ref_accel = speed_top = accel_top = worst_hull = 0.0
    moves = list(itertools.pairwise(cells)) + ([(cells[-1], cells[-1])] if tail else [])
    velocities = exits(cells, w, target) + ([None] if tail else [])
    last_v = np.zeros(3)
    for (a, b), v in zip(moves, velocities, strict=True):
        if v is not None:
            vehicle.fly_through(centre(b, size), v)
        box = swept_box(a, b, size)
        hull = np.minimum(centre(a, size), centre(b, size)) - grow, np.maximum(centre(a, size), centre(b, size)) + grow
        for _ in range(n):
            vehicle.step(dt, wind=None if wind is None else wind.step(dt))
            ref, ref_v = vehicle._reference(vehicle.time)
            worst_ref = max(worst_ref, outside(ref, BOUND + P.radius, box))
            worst_hull = max(worst_hull, outside(ref, 0.0, hull))
            worst_body = max(worst_body, outside(vehicle.position, P.radius, box))
            ref_speed = max(ref_speed, float(np.linalg.norm(ref_v)))
            ref_accel = max(ref_accel, float(np.linalg.norm(ref_v - last_v)) / dt)
            last_v = ref_v
            speed_top = max(speed_top, float(np.linalg.norm(vehicle.velocity)))
            accel_top = max(accel_top, float(np.linalg.norm(vehicle.acceleration)))
        if v is not None:
            assert not vehicle.busy, "each move ends with its control period"
            assert np.allclose(vehicle.reference, centre(b, size), atol=1e-9), "at the cell centre at the boundary"
    # the reference stays in the box of its two cell centres grown by the braking distance (fault_sweep's region)
    assert worst_hull <= 1e-9
    return worst_ref, worst_body, ref_speed, ref_accel, speed_top, accel_top, vehicle


STRAIGHT = [(x, 3) for x in range(2, 9)]
DIAGONAL = [(2 + k, 2 + k) for k in range(6)]
TURNS = [(2, 3), (3, 3), (4, 3), (4, 4), (4, 5), (5, 6), (6, 6), (6, 5), (5, 4), (5, 4), (4, 4)]
REVERSALS = [(3, 3), (4, 3), (5, 3), (4, 3), (3, 3), (4, 4), (3, 3), (3, 4)]
STACKED = [(2, 2, 2), (3, 2, 2), (4, 2, 2), (4, 3, 2), (5, 4, 3), (4, 3, 2), (4, 3, 3), (4, 3, 3), (3, 3, 3)]


@pytest.mark.parametrize("cells, size", [(STRAIGHT, 1.0), (DIAGONAL, 1.0), (TURNS, 1.0), (REVERSALS, 1.0),
                                         (STACKED, 1.5)], ids=["straight", "diagonal", "turns", "reversals", "3d"])
def test_the_reference_sampled_every_millisecond_stays_in_the_swept_cells_within_the_limits(cells, size):
    worst_ref, _, ref_speed, ref_accel, *_ = fly_walk(cells, size, fine=True)
    assert worst_ref <= 1e-9  # the reference, grown by the tracking bound and the radius, never leaves
    assert ref_speed <= P.plan_speed + 1e-9 and ref_accel <= P.plan_accel + 1e-6


def test_a_straight_run_cruises_through_the_cell_centres_at_cell_per_period():
    vehicle = Vehicle(P, centre(STRAIGHT[0], 1.0), airborne=True, axes=2)
    cruise = 1.0 / P.control_period
    speeds = []
    for k, b in enumerate(STRAIGHT[1:]):
        vehicle.fly_through(centre(b, 1.0), (cruise, 0.0, 0.0))
        for _ in range(STEPS):
            vehicle.step(P.sim_dt)
            if k:  # after the first move, the run flies at constant speed
                speeds.append(float(np.linalg.norm(vehicle._reference(vehicle.time)[1])))
    assert np.allclose(speeds, cruise, atol=1e-9)
    assert default_pass_speed(RefinementParams.from_vehicle(P, dims=2)) == cruise


def test_stopping_after_a_run_brakes_within_the_closed_form_distance():
    w = default_pass_speed(RefinementParams.from_vehicle(P, dims=2))
    accel, _ = flow_limits(P, 2)
    for run in ([(2, 3), (3, 3), (4, 3)], [(2, 2), (3, 3), (4, 4)]):
        vehicle = Vehicle(P, centre(run[0], 1.0), airborne=True, axes=2)
        for v, b in zip(exits(run, w), run[1:], strict=True):
            vehicle.fly_through(centre(b, 1.0), v)
            for _ in range(STEPS):
                vehicle.step(P.sim_dt)
        end = centre(run[-1], 1.0)
        far = 0.0
        for _ in range(STEPS * FINE):  # no move follows: the reference brakes
            vehicle.step(P.sim_dt / FINE)
            far = max(far, float(np.abs(vehicle.reference - end).max()))
        assert far == pytest.approx(w * w / (2 * accel), abs=1e-9)
        assert np.allclose(vehicle.rest, vehicle.reference) and np.abs(vehicle.rest - end).max() == pytest.approx(far)


@pytest.mark.parametrize("seed", range(6))
def test_the_true_body_stays_in_the_swept_cells_of_random_walks_in_max_gusts(seed):
    rng = np.random.default_rng(seed)
    dims = 2 if seed % 2 == 0 else 3
    size = 1.0 if dims == 2 else 1.5
    cells = [(13,) * dims]  # 12 moves stay above the ground
    for _ in range(12):
        step = rng.integers(-1, 2, dims) if rng.random() < 0.8 else np.zeros(dims, dtype=int)
        cells.append(tuple(int(c + d) for c, d in zip(cells[-1], step, strict=True)))
    wind = WindGusts(P.max_gust, np.random.default_rng(seed + 100), time_constant=0.3, mean_interval=0.5)
    target = cells[-1] if seed % 3 == 0 else None
    worst_ref, worst_body, _, _, top_speed, top_accel, _ = fly_walk(cells, size, wind=wind, target=target)
    assert worst_ref <= 1e-9 and worst_body <= 1e-9
    assert top_speed <= P.max_speed and top_accel <= P.max_accel + 1e-9


def test_the_vehicle_flies_the_profile_z3_finds():
    rp = replace(RefinementParams.from_vehicle(P, dims=2), pass_speed=0.5)
    proof = prove_refinement(rp)
    assert proof.ok
    accel, speed = flow_axis_limits(rp)
    assert (accel, speed) == flow_limits(P, 2)
    coasts = {name.removeprefix("move-feasible "): float(detail.split("coasts at ")[1].split(" m/s")[0])
              for name, _, detail in proof.facts if name.startswith("move-feasible")}
    cases = {"start-rest": (0, 1, 0), "run-rest": (0.5, 1, 0), "start": (0, 1, 0.5), "run": (0.5, 1, 0.5),
             "reverse": (-0.5, 1, 0.5), "halt": (0.5, 0, 0)}
    assert set(coasts) == set(cases)
    for name, (u, d, x) in cases.items():
        coast, _, _ = flow_profile(u, d, x, P.control_period, accel, speed)
        assert coast == pytest.approx(coasts[name], rel=1e-3, abs=1e-4), name


def test_a_pass_speed_too_fast_to_brake_in_the_cell_is_refused_with_a_counterexample_that_flies_out():
    crossing = load_mission("models/nav_crossing.py")
    fast = MissionConfig(pass_speed=1.2)
    with pytest.raises(UnsafeParameters) as info:
        fly(crossing, fast)
    assert "[FAIL] uav-in-swept-cells brake" in str(info.value) and "counterexample (uav-in-swept-cells brake)" \
        in str(info.value)
    check = mission_module.preflight(crossing.plan, fast)
    cex = check.counterexample
    assert cex["fact"] == "uav-in-swept-cells brake" and cex["pass_speed"] == 1.2
    accel, _ = flow_limits(P, 2)
    assert cex["braking_distance"] == pytest.approx(1.2 ** 2 / (2 * accel))
    # the counterexample is real: flown, a run at 1.2 m/s that stops takes the reference (grown by the bound and
    # the radius) out of the last cell by what closed-form braking says
    worst_ref, *_ = fly_walk([(2, 3), (3, 3), (4, 3)], speed=1.2, fine=True)
    assert worst_ref == pytest.approx(1.2 ** 2 / (2 * accel) + BOUND + P.radius - 0.5, abs=1e-6)
    assert worst_ref > 0
    failed = {name for name, ok, _ in check.facts if not ok}
    assert failed == {"uav-in-swept-cells brake", "uav-in-swept-cells halt", "uav-in-swept-cells reverse"}


def test_a_reversal_that_does_not_fit_the_period_is_refused_and_the_default_pass_speed_slows_for_it():
    """1.25 s periods: passing the centres at the cruise speed 0.8 m/s, a reversal brakes (0.8 / a s), then flies
    back 1 m plus the braking distance to leave at 0.8 m/s: by closed form longer than the period. The default
    pass speed is the largest that fits (rounded down to 1 mm/s), and z3 proves it."""
    quick = replace(P, control_period=1.25)
    rp = RefinementParams.from_vehicle(quick, dims=2, obstacle_speed=0.0)
    assert prove_refinement(rp).ok  # rest to rest flies
    accel, speed = flow_limits(P, 2)

    def reversal_time(w):  # brake, then the fastest profile over 1 m + w²/2a from rest to w (below the speed limit)
        back = 1.0 + w * w / (2 * accel)
        peak = math.sqrt((2 * accel * back + w * w) / 2)
        assert peak <= speed
        return w / accel + (2 * peak - w) / accel

    cruise = replace(rp, pass_speed=0.8)
    assert reversal_time(0.8) > 1.25
    refused = prove_refinement(cruise)
    assert not refused.ok and refused.counterexample["fact"] == "move-feasible reverse"
    assert {name for name, ok, _ in refused.facts if not ok} == {"move-feasible reverse"}
    w = default_pass_speed(rp)
    assert prove_refinement(replace(rp, pass_speed=w)).ok
    assert reversal_time(w) <= 1.25 < reversal_time(w + 0.002)


@pytest.mark.parametrize("model", ["models/nav_crossing.py", "models/nav_tower.py"])
def test_the_shipped_models_fly_continuous_by_default_and_land_at_the_goal(model, tmp_path):
    mission = load_mission(model)
    assert MissionConfig().reference == "continuous"
    log = tmp_path / "flight.jsonl"
    flown = fly(mission, MissionConfig(), record=log)
    rest = fly(mission, MissionConfig(reference="rest-to-rest"))
    assert flown.outcome == rest.outcome == "reached_goal" and not flown.alarms
    assert flown.navigation_time == pytest.approx(rest.navigation_time)  # one action per period either way
    assert flown.top_speed <= P.max_speed and flown.top_accel <= P.max_accel
    start = log.read_text().splitlines()[0]
    assert '"reference":"continuous"' in start and '"pass_speed":' in start
    check = mission_module.preflight(mission.plan, MissionConfig())
    assert check.ok and "uav-in-swept-cells brake" in {name for name, _, _ in check.facts}
    assert any(note.startswith("continuous reference") for note in check.notes)


def test_rotorpy_falls_back_to_rest_to_rest_and_refuses_a_velocity():
    crossing = load_mission("models/nav_crossing.py")
    check = mission_module.preflight(crossing.plan, MissionConfig(vehicle_model="rotorpy"))
    assert "uav-in-swept-cells brake" not in {name for name, _, _ in check.facts}
    assert any("rest-to-rest reference" in note and "rest-to-rest moves only" in note for note in check.notes)
    pytest.importorskip("rotorpy")
    from bpverify.runtime.estimator import PoseEstimator
    from bpverify.vehicles import rotorpy

    port = rotorpy.RotorPyVehicle(P, "hummingbird", (0.5, 0.5, 0.0), PoseEstimator(0.0, np.random.default_rng(0)),
                                  None, 1.0, 2)
    with pytest.raises(InvalidArgument, match="rest to rest only"):
        port.goto(np.zeros(3), np.zeros(3))


def test_invalid_continuous_calls_name_the_argument():
    vehicle = Vehicle(P, (0.5, 0.5, 0.0), axes=2)
    with pytest.raises(InvalidArgument, match="needs the vehicle flying"):
        vehicle.fly_through((1.5, 0.5, 1.5), (0.5, 0.0, 0.0))
    flying = Vehicle(P, (0.5, 0.5, 1.5), airborne=True, axes=2)
    with pytest.raises(InvalidArgument, match="moves 3 axes"):
        flying.fly_through((1.5, 1.5, 2.5), (0.5, 0.5, 0.5))
    with pytest.raises(InvalidArgument, match="no profile covers"):
        flow_profile(0.0, 10.0, 0.0, 2.0, 2.0, 1.5)
    with pytest.raises(InvalidArgument, match="axes must be"):
        flow_limits(P, 4)
    with pytest.raises(InvalidArgument, match="reference must be one of"):
        MissionConfig(reference="hop")
    with pytest.raises(InvalidArgument, match="pass_speed"):
        MissionConfig(pass_speed=-1.0)
    with pytest.raises(InvalidArgument, match="pass_speed"):
        replace(RefinementParams.from_vehicle(P, dims=2), pass_speed=math.nan)
    assert flying.phase == Phase.FLYING


def _fly_and_halt(walk, halt_after):
    """Fly `walk` continuously (one `fly_through` a period, nothing after the last) at 1 ms steps and call
    `halt` `halt_after` seconds after the last move started; then fly on 0.6 s. Returns the reference sampled
    at every 1 ms step (position only: `Vehicle.reference`), its times, the index of the halt, what `halt`
    returned, the truth's speeds and accelerations, its distance from the reference, the vehicle, and whether
    it was busy and where it would have come to rest just before the halt."""
    rp = RefinementParams.from_vehicle(P, dims=2)
    w = default_pass_speed(rp)
    vehicle = Vehicle(P, centre(walk[0], 1.0), airborne=True, axes=2)
    dt = P.sim_dt / FINE
    refs, times, speeds, accels, gaps = [vehicle.reference], [vehicle.time], [], [], []

    def step():
        vehicle.step(dt)
        refs.append(vehicle.reference)
        times.append(vehicle.time)
        speeds.append(float(np.linalg.norm(vehicle.velocity)))
        accels.append(float(np.linalg.norm(vehicle.acceleration)))
        gaps.append(float(np.linalg.norm(vehicle.position - vehicle.reference)))

    moves = exits(walk, w)
    for k, (v, b) in enumerate(zip(moves, walk[1:], strict=True)):
        vehicle.fly_through(centre(b, 1.0), v)
        for _ in range(STEPS * FINE if k < len(moves) - 1 else round(halt_after / dt)):
            step()
    at = len(refs) - 1
    before = (vehicle.busy, vehicle.rest)
    stop = vehicle.halt()
    for _ in range(round(0.6 / dt)):
        step()
    return np.array(refs), np.array(times), at, stop, speeds, accels, gaps, vehicle, before


@pytest.mark.parametrize("walk, after, where", [
    ([(2, 3), (3, 3), (4, 3), (4, 4)], 0.8, "flow"),           # a turn, in the middle of its move
    ([(3, 3), (4, 3), (5, 3), (4, 3)], 0.3, "flow"),           # a reversal, while it ramps back
    ([(2, 2), (3, 3), (4, 4)], 0.5 * STEPS * P.sim_dt, "flow"),  # a diagonal run
    ([(2, 3), (3, 3), (4, 3)], STEPS * P.sim_dt + 0.06, "tail"),  # after the last move: in its braking tail
], ids=["turn", "reversal", "diagonal", "braking-tail"])
def test_halt_brakes_a_continuous_move_from_where_the_reference_is_within_the_limits(walk, after, where):
    """`Vehicle.halt` in the middle of a `_Flow` move or in its braking tail. The oracle is the reference sampled
    every millisecond (its position only) and the truth at the same steps: the reference's velocity at the halt
    by finite differences, the closed-form stop p + v|v|/2a at ``plan_accel``; after the halt the reference runs
    straight to that point, its speed and acceleration (finite differences, across the halt too) within
    ``plan_speed`` and ``plan_accel``, rests where `halt` said, and the true vehicle keeps its limits and stays
    within the tracking bound of the reference."""
    refs, times, at, stop, speeds, accels, gaps, vehicle, (busy, rest) = _fly_and_halt(walk, after)
    dt = np.diff(times)
    vel = np.diff(refs, axis=0) / dt[:, None]  # vel[i]: over (times[i], times[i + 1])
    assert busy == (where == "flow")  # in the move, or past its end (no move follows: it brakes)
    if where == "tail":
        end = centre(walk[-1], 1.0)
        assert not np.allclose(vel[at - 1], 0.0) and refs[at][0] > end[0] + 1e-3  # braking beyond the centre
        # along the line at plan_accel it stops short of the tail's own rest (per axis at plan_accel / sqrt 2)
        assert end[0] < refs[at][0] < stop[0] < rest[0] and np.allclose(stop[1:], end[1:])
    v0 = vel[at - 1] + (vel[at - 1] - vel[at - 2]) / 2  # the velocity at the halt, extrapolated half a step
    speed = float(np.linalg.norm(v0))
    assert speed > 0.1
    expected = refs[at] + v0 * speed / (2 * P.plan_accel)
    assert np.allclose(stop, expected, atol=2e-4), (stop, expected)
    # after the halt: straight from where the reference was to the stop, then at rest there
    after_halt = refs[at:]
    line = (stop - refs[at]) / np.linalg.norm(stop - refs[at])
    off_line = after_halt - refs[at] - np.outer((after_halt - refs[at]) @ line, line)
    assert np.abs(off_line).max() <= 1e-9
    assert np.allclose(after_halt[-1], stop, atol=1e-12) and np.allclose(vehicle.rest, stop)
    rests = np.flatnonzero(np.linalg.norm(after_halt - stop, axis=1) <= 1e-12)[0]
    assert times[at + rests] - times[at] == pytest.approx(speed / P.plan_accel, abs=2e-3)
    # the limits, by finite differences over the whole flight (the halt included: the velocity is continuous)
    assert np.linalg.norm(vel, axis=1).max() <= P.plan_speed + 1e-9
    acc = np.linalg.norm(np.diff(vel, axis=0), axis=1) / dt[1:]
    assert acc.max() <= P.plan_accel + 1e-6
    assert max(speeds) <= P.max_speed and max(accels) <= P.max_accel + 1e-9
    assert max(gaps) <= BOUND
    assert not vehicle.busy and vehicle.phase == Phase.FLYING


def test_a_second_halt_while_braking_keeps_the_stop():
    """Halting again while a halt brakes (a `_Brake` segment) brakes on from where the reference is, along
    the same line at the same rate: the same stop."""
    vehicle = Vehicle(P, centre((2, 3), 1.0), airborne=True, axes=2)
    w = default_pass_speed(RefinementParams.from_vehicle(P, dims=2))
    vehicle.fly_through(centre((3, 3), 1.0), (w, 0.0, 0.0))
    for _ in range(STEPS // 2):
        vehicle.step(P.sim_dt)
    first = vehicle.halt()
    vehicle.step(P.sim_dt)
    assert vehicle.busy
    second = vehicle.halt()
    assert np.allclose(first, second, atol=1e-12)
    while vehicle.busy:
        vehicle.step(P.sim_dt)
    assert np.allclose(vehicle.reference, first, atol=1e-12)
