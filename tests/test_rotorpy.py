"""The RotorPy vehicle: RotorPy's quadrotor and SE(3) controller behind the vehicle port, its measured tracking
bound in the preflight, and the monitor failing safe when a flight leaves it.

Oracles: RotorPy's own `Multirotor.step` and `SE3Control` replayed on the port's state, the closed-form total
variation of a second-order step response, the geometry of a cell (a body of radius r tracking within e stays
in its cell iff r + e <= c / 2), and physical invariants of the logged truth (Δx ≈ v Δt)."""

from __future__ import annotations

import json
import math
import sys
from dataclasses import replace

import numpy as np
import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.cli import main
from bpverify.errors import BPError, ModelError
from bpverify.runtime.estimator import PoseEstimator
from bpverify.runtime.mission import MissionConfig, fly, load_mission, preflight
from bpverify.vehicles import rotorpy as rp
from bpverify.vehicles.envelope import envelope
from bpverify.vehicles.factory import vehicle_params
from bpverify.vehicles.pointmass import VehicleParams, tracking_error_bound
from bpverify.vehicles.port import Phase


def test_missing_rotorpy_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "rotorpy", None)  # import rotorpy... raises ImportError
    monkeypatch.setitem(sys.modules, "rotorpy.vehicles.multirotor", None)
    with pytest.raises(BPError, match=r"'rotorpy' extra: pip install 'bpverify\[rotorpy\]'"):
        rp.require_rotorpy()


def test_the_point_envelope_is_the_point_mass_proof():
    vp = VehicleParams()
    env = envelope("point", vp)
    assert (env.tracking_error, env.max_speed, env.max_accel, env.facts) == (tracking_error_bound(vp), 3.0, 6.0, ())


def test_the_estimate_gain_is_the_step_response_total_variation():
    """e'' + kd e' + kp e = -kp o: for a unit step of o the response overshoots by M = exp(-pi z / sqrt(1 - z²))
    and each swing shrinks by M, so its total variation is 1 + 2M / (1 - M); overdamped, it is 1."""
    kp, kd = 6.5, 4.0
    z = kd / (2 * math.sqrt(kp))
    m = math.exp(-math.pi * z / math.sqrt(1 - z * z))
    assert rp._estimate_gain(kp, kd, 1e-3) == pytest.approx(1 + 2 * m / (1 - m), rel=1e-3)
    assert rp._estimate_gain(15.0, 9.0, 1e-3) == pytest.approx(1.0, abs=1e-6)


def test_outside_the_sweep_the_preflight_refuses():
    crossing = load_mission(ROOT / "models" / "nav_crossing.py")
    rated = vehicle_params("rotorpy", "hummingbird", 2)
    assert preflight(crossing.plan, MissionConfig(vehicle=rated, vehicle_model="rotorpy")).ok
    facts = {name: ok for name, ok, _ in preflight(
        crossing.plan, MissionConfig(vehicle=replace(rated, max_gust=2.5, max_accel=4.0),
                                     vehicle_model="rotorpy")).facts}
    assert facts["tracking-bound-measured"] is False
    small = preflight(crossing.plan, MissionConfig(vehicle=replace(rated, radius=0.2), vehicle_model="rotorpy"))
    assert dict((n, ok) for n, ok, _ in small.facts)["airframe-in-radius"] is False and not small.ok


def test_the_measured_bound_enters_the_z3_proof():
    """The axis move's swept box is the cell row: a body of radius r within e of the axis stays in it iff
    r + e <= c / 2 (c = 1 m). Around that radius the proof flips, for the measured Hummingbird bound."""
    crossing = load_mission(ROOT / "models" / "nav_crossing.py")
    rated = vehicle_params("rotorpy", "hummingbird", 2)
    e = envelope("rotorpy", rated, "hummingbird", 1.0, 2).tracking_error

    def axis(radius: float) -> bool:
        p = preflight(crossing.plan, MissionConfig(vehicle=replace(rated, radius=radius), vehicle_model="rotorpy"))
        return dict((n, ok) for n, ok, _ in p.facts)["uav-in-swept-cells axis"]

    assert axis(0.5 - e - 0.005) and not axis(0.5 - e + 0.005)


@pytest.fixture(scope="module")
def rotorpy():
    return pytest.importorskip("rotorpy")


def test_the_port_steps_rotorpy_itself(rotorpy):
    """One step of the port, replayed with RotorPy's own controller and multirotor from the port's state:
    the same next state (the controller sees the estimate, the truth's velocity and attitude)."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    vp = vehicle_params("rotorpy", "hummingbird", 2)
    est = PoseEstimator(0.0, np.random.default_rng(0), dims=2)
    est.error = np.array([0.03, -0.02, 0.0])
    port = rp.RotorPyVehicle(vp, "hummingbird", (1.5, 1.5, 0.0), est)
    port.takeoff()
    port.advance(30)
    assert port.phase in (Phase.TAKING_OFF, Phase.FLYING)
    before, t = port.state, port.time
    r, v_r = port._reference.at(t)
    _, v_next = port._reference.at(t + rp.PHYSICS_DT)
    flat = {"x": r, "x_dot": v_r, "x_ddot": (v_next - v_r) / rp.PHYSICS_DT, "x_dddot": np.zeros(3),
            "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0}
    gap = est.error - port._offset  # the port eases the estimate's correction in first
    slew = vp.estimate_slew * rp.PHYSICS_DT
    offset = port._offset + (gap if np.linalg.norm(gap) <= slew else gap * slew / np.linalg.norm(gap))
    seen = dict(before, x=before["x"] + offset)
    control = SE3Control(quad_params).update(t, seen, flat)
    mine = Multirotor(quad_params, before, aero=True, enable_ground=True).step(dict(before, wind=np.zeros(3)),
                                                                               control, rp.PHYSICS_DT)
    samples = port.advance(1)  # sim_dt 0.02: two RotorPy steps; the first is the replayed one
    assert len(samples.t) == 2 and samples.t[0] == pytest.approx(t + rp.PHYSICS_DT)
    assert np.allclose(samples.truth[0], mine["x"], atol=1e-12)
    assert np.allclose(samples.velocity[0], mine["v"], atol=1e-12)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = tmp_path_factory.mktemp("rotorpy") / "nav_small.py"
    path.write_text(SMALL_NAV_MODEL)
    return path


def test_bpverify_run_flies_rotorpy_and_logs_its_state(rotorpy, tiny, tmp_path, capsys):
    assert main(["check", str(tiny)]) == 0
    capsys.readouterr()
    log = tmp_path / "flight.jsonl"
    code = main(["run", str(tiny), "--vehicle", "rotorpy", "--position-noise", "0.05", "--gust", "0.5",
                 "--record", str(log), "--format", "json"])
    doc = json.loads(capsys.readouterr().out)
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert code == 0 and doc["outcome"] == "reached_goal" and doc["collision"] is None
    start, samples = rows[0], [r for r in rows if r["type"] == "sample"]
    assert start["vehicle"] == "rotorpy" and start["airframe"] == "hummingbird" and start["sample_dt"] == 0.01
    t = np.array([r["t"] for r in samples])
    x = np.array([r["truth"] for r in samples])
    v = np.array([r["velocity"] for r in samples])
    assert np.allclose(np.diff(t), 0.01, atol=1e-6) and len(samples) >= 100 * doc["sim_time"] * 0.99  # 100 Hz
    # the truth integrates the logged velocity (trapezoid rule; log rounding 1e-4 m)
    assert np.abs(np.diff(x, axis=0) - (v[1:] + v[:-1]) / 2 * 0.01).max() < 2e-3
    speed = np.linalg.norm(v, axis=1).max()
    assert speed == pytest.approx(doc["top_speed"], abs=1e-3) and doc["top_speed"] <= start["max_speed"]
    assert doc["top_accel"] <= start["max_accel"] and x[-1][2] == pytest.approx(0.0, abs=1e-3)
    assert abs(x[-1][0] - 6.5) < 0.3 and abs(x[-1][1] - 4.5) < 0.3  # down in the goal cell (6, 4)


def test_beyond_its_wind_the_monitor_fails_safe(rotorpy, tiny):
    mission = load_mission(tiny)
    rated = vehicle_params("rotorpy", "hummingbird", 2)
    result = fly(mission, MissionConfig(seed=3, vehicle=rated, vehicle_model="rotorpy", gust=6.0))
    assert result.outcome == "failsafe" and result.collision is None
    assert [a.kind for a in result.alarms][:1] == ["tracking"]


def test_a_bad_vehicle_is_a_clear_error(tiny, capsys):
    assert main(["run", str(tiny), "--max-accel", "0.1", "--unverified"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bpverify run: ") and "max_accel=0.1" in err and "Traceback" not in err
    with pytest.raises(SystemExit) as exc:
        main(["run", str(tiny), "--vehicle", "jet"])
    assert exc.value.code == 2


def test_experiment_threads_the_vehicle_through(tiny, monkeypatch):
    """``experiment --vehicle rotorpy`` flies each scenario with the RotorPy airframe rated for its world."""
    from bpverify.runtime import mission

    seen = {}

    def stub(m, config, *args, **kw):
        seen["config"] = config
        raise ModelError("stub: nothing flown")

    monkeypatch.setattr(mission, "fly", stub)
    assert main(["experiment", str(tiny), "--vehicle", "rotorpy", "--airframe", "crazyflie", "--runs", "1",
                 "--jobs", "1"]) == 2
    config = seen["config"]
    assert (config.vehicle_model, config.airframe) == ("rotorpy", "crazyflie")
    assert config.vehicle == vehicle_params("rotorpy", "crazyflie", 2) and config.vehicle.radius == 0.1
