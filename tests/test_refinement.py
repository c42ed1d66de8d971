"""The z3 refinement proof: the defaults prove, broken parameters fail with counterexamples that replay."""

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from bpverify.errors import InvalidArgument
from bpverify.runtime.refinement import RefinementParams, format_refinement, prove_refinement
from bpverify.runtime.sensors import WindGusts
from bpverify.vehicles.pointmass import Vehicle, VehicleParams, move_time, tracking_error_bound

DEFAULT = RefinementParams.from_vehicle()


def failed(result):
    return [name for name, ok, _ in result.facts if not ok]


def test_default_parameters_prove():
    result = prove_refinement()
    assert result.ok and result.counterexample is None
    assert [name for name, _, _ in result.facts] == [
        "uav-in-swept-cells axis", "uav-in-swept-cells diagonal", "uav-in-swept-cells body-diagonal",
        "obstacle-one-cell-per-period", "obstacle-body-in-neighbour-cells",
        "move-feasible axis", "move-feasible diagonal", "move-feasible body-diagonal"]
    assert prove_refinement(replace(DEFAULT, dims=2)).ok
    text = format_refinement(result)
    assert text.splitlines()[0].endswith("PROVED") and text.count("[ok]") == 8


def test_defaults_come_from_the_vehicle():
    v = VehicleParams()
    assert DEFAULT.tracking_error == tracking_error_bound(v) and DEFAULT.uav_radius == v.radius
    assert (DEFAULT.max_speed, DEFAULT.max_accel, DEFAULT.control_period) == (v.plan_speed, v.plan_accel,
                                                                              v.control_period)


def test_too_long_control_period_lets_an_obstacle_cross_two_cells():
    p = replace(DEFAULT, control_period=4.0)  # 0.3 m/s for 4 s: 1.2 m, more than a cell
    result = prove_refinement(p)
    assert not result.ok
    assert failed(result) == ["obstacle-one-cell-per-period", "obstacle-body-in-neighbour-cells"]
    cex = result.counterexample
    assert cex["fact"] == "obstacle-one-cell-per-period"
    assert 0 <= cex["start"] < p.cell_size and abs(cex["displacement"]) <= p.obstacle_speed * p.control_period
    end_cell = math.floor((cex["start"] + cex["displacement"]) / p.cell_size)
    assert end_cell == cex["end_cell"] and abs(end_cell) == 2
    assert "cell 2" in format_refinement(result)


def test_too_large_radius_leaves_the_swept_cells():
    p = replace(DEFAULT, uav_radius=0.48)
    result = prove_refinement(p)
    assert failed(result) == ["uav-in-swept-cells axis", "uav-in-swept-cells diagonal",
                              "uav-in-swept-cells body-diagonal"]
    cex = result.counterexample
    # replay: the centre is within the tracking error of the segment, the point within the radius of the
    # centre, and the point outside the box of the move
    a = np.full(3, p.cell_size / 2)
    b = a + np.array(cex["move"]) * p.cell_size
    centre, point = np.array(cex["centre"]), np.array(cex["body_point"])
    s = cex["fraction"]
    assert np.linalg.norm(centre - (a + s * (b - a))) <= p.tracking_error + 1e-9
    assert np.linalg.norm(point - centre) <= p.uav_radius + 1e-9
    lo, hi = np.array(cex["cells_box"]).T
    assert np.any((point < lo) | (point > hi)) and cex["outside_by"] > 0
    assert 0 <= cex["time"] <= move_time(VehicleParams(), np.linalg.norm(b - a)) + 1e-9


def test_too_small_acceleration_makes_the_move_infeasible():
    p = replace(DEFAULT, max_accel=1.0)
    result = prove_refinement(p)
    assert failed(result) == ["move-feasible diagonal", "move-feasible body-diagonal"]
    cex = result.counterexample
    d = cex["distance"]
    assert d == pytest.approx(math.sqrt(2) * p.cell_size)
    least = 2 * math.sqrt(d / p.max_accel) if d <= p.max_speed**2 / p.max_accel \
        else d / p.max_speed + p.max_speed / p.max_accel
    assert cex["move_time"] == pytest.approx(least) and least > p.control_period


def test_the_facts_are_tight():
    c = DEFAULT.cell_size
    edge = replace(DEFAULT, uav_radius=c / 2 - DEFAULT.tracking_error - 1e-9)
    assert prove_refinement(edge).ok
    assert not prove_refinement(replace(edge, uav_radius=edge.uav_radius + 2e-9)).ok
    reach = replace(DEFAULT, obstacle_speed=(c - DEFAULT.obstacle_radius - 1e-9) / DEFAULT.control_period)
    assert prove_refinement(reach).ok
    assert failed(prove_refinement(replace(reach, obstacle_radius=DEFAULT.obstacle_radius + 2e-9))) == [
        "obstacle-body-in-neighbour-cells"]


def test_the_simulated_body_stays_in_the_swept_cells_of_every_26_neighbour_move():
    """Fact (a) in simulation: the vehicle's ball, in the declared max gusts, inside each move's box."""
    v = VehicleParams()
    steps = round(v.control_period / v.sim_dt)
    wind = WindGusts(v.max_gust, np.random.default_rng(11), time_constant=0.3, mean_interval=0.5)
    home = (5, 5, 5)
    vehicle = Vehicle(v, (np.array(home) + 0.5) * DEFAULT.cell_size, airborne=True)
    for move in itertools.product((-1, 0, 1), repeat=3):
        if not any(move):
            continue
        for a, b in ((home, np.add(home, move)), (np.add(home, move), home)):
            lo = np.minimum(a, b) * DEFAULT.cell_size + v.radius
            hi = (np.maximum(a, b) + 1) * DEFAULT.cell_size - v.radius
            for _ in range(steps):
                p = vehicle.step(v.sim_dt, (np.array(b) + 0.5) * DEFAULT.cell_size, wind.step(v.sim_dt))
                assert np.all(p >= lo) and np.all(p <= hi)


@pytest.mark.parametrize("kwargs, name", [
    (dict(cell_size=0), "cell_size"),
    (dict(uav_radius=-0.1), "uav_radius"),
    (dict(tracking_error=float("nan")), "tracking_error"),
    (dict(obstacle_speed=-1), "obstacle_speed"),
    (dict(dims=4), "dims"),
])
def test_invalid_params_name_the_parameter(kwargs, name):
    with pytest.raises(InvalidArgument, match=name):
        replace(DEFAULT, **kwargs)


def test_invalid_arguments_name_the_parameter():
    with pytest.raises(InvalidArgument, match="params"):
        prove_refinement("fast")
    with pytest.raises(InvalidArgument, match="vehicle"):
        RefinementParams.from_vehicle(vehicle="fast")
