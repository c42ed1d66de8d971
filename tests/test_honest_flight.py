"""Honest flight: the truth follows the dynamics, the estimate is apart, the log holds the truth at the physics
rate, and "verified" means landing at the goal.

Oracles: the vehicle's declared limits (a true step can move no further than max_speed * dt), the path length
summed independently from the logged samples, and hand-built worlds whose liveness verdict is known."""

import json
import math

import numpy as np
import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.check import CheckOptions, check_model
from bpverify.cli import main
from bpverify.runtime.mission import MissionConfig, fly, load_mission

CROSSING = ROOT / "models" / "nav_crossing.py"
FAULTS = dict(position_noise=0.1, lidar_dropout=0.3, gust=2.0)


@pytest.fixture(scope="module")
def crossing():
    return load_mission(CROSSING, {})


def samples(log):
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    return rows[0], [r for r in rows if r["type"] == "sample"]


@pytest.mark.parametrize("jump", [0.3, 0.8, 1.5])
def test_a_gps_jump_moves_the_estimate_never_the_vehicle(crossing, tmp_path, jump):
    log = tmp_path / "flight.jsonl"
    result = fly(crossing, MissionConfig(seed=2, gps_jump=(6.0, (jump, 0.0)), **FAULTS), record=log)
    start, rows = samples(log)
    assert result.collision is None and result.outcome in ("reached_goal", "failsafe")
    dt, vmax, amax = start["sim_dt"], start["max_speed"], start["max_accel"]
    t = np.array([r["t"] for r in rows])
    truth = np.array([r["truth"] for r in rows])
    estimate = np.array([r["estimate"] for r in rows])
    velocity = np.array([r["velocity"] for r in rows])
    assert np.all(np.diff(t) <= 1 / 20 + 1e-9) and len(rows) >= 20 * result.sim_time * 0.99  # >= 20 Hz
    steps = np.linalg.norm(np.diff(truth, axis=0), axis=1)
    assert steps.max() <= vmax * dt + 2e-4  # no teleport: within the speed limit (log rounding 1e-4)
    assert np.linalg.norm(velocity, axis=1).max() <= vmax + 1e-4
    assert result.top_speed <= vmax and result.top_accel <= amax + 1e-9
    gap = np.linalg.norm(estimate - truth, axis=1)
    assert gap.max() > 0.01  # the estimate is apart from the truth
    moved = np.linalg.norm(np.diff(estimate - truth, axis=0), axis=1)
    assert moved.max() <= 0.2 * dt + 2e-4  # corrections reach the estimate at no more than estimate_slew
    # odometry is the true path length (summed here from the logged truth)
    assert result.odometry == pytest.approx(float(steps.sum()), abs=0.01 * result.odometry + 0.05)


def test_the_start_row_carries_the_vehicle_limits(crossing, tmp_path):
    log = tmp_path / "calm.jsonl"
    fly(crossing, MissionConfig(seed=0), record=log)
    start, rows = samples(log)
    assert (start["max_speed"], start["max_accel"]) == (3.0, 6.0) and rows
    assert set(rows[0]) == {"type", "t", "truth", "velocity", "estimate"}


NO_BATTERY = SMALL_NAV_MODEL.replace("def model(operator: bool = False, hidden: bool = False):",
                                     "def model(operator: bool = False, hidden: bool = False, accept: bool = False):")
NO_BATTERY = NO_BATTERY.replace("accept = (\"home-on-operator\", \"anywhere-on-operator\") if operator else ()",
                                "accept = (\"home-on-battery\",) if accept else ()")
NO_BATTERY = NO_BATTERY.replace("accept=accept)", "accept=accept, battery=9, battery_margin=1)")


def test_verified_means_the_goal_unless_another_ending_is_declared(tmp_path):
    """A battery too small for the goal: the UAV goes home. Without a declared ending that is a liveness
    violation (hot-terminal by the mission); declaring ``home-on-battery`` makes it verified, and says so."""
    path = tmp_path / "short_battery.py"
    path.write_text(NO_BATTERY)
    strict = check_model(path, {}, CheckOptions())
    assert strict.verdict == "violation" and {v["kind"] for v in strict.violations} == {"hot-terminal"}
    assert strict.violations[0]["bthread"] == "mission" and "battery_low" in strict.violations[0]["trace"]
    lenient = check_model(path, {"accept": True}, CheckOptions())
    assert lenient.verdict == "verified"
    assert any("home once the battery" in n for n in lenient.to_json()["notes"])


def test_run_exits_non_zero_when_the_mission_ends_elsewhere(tmp_path, capsys):
    path = tmp_path / "short_battery.py"
    path.write_text(NO_BATTERY)
    assert main(["check", str(path), "-p", "accept=true"]) == 0 and main(["check", str(CROSSING)]) == 0
    capsys.readouterr()
    code = main(["run", str(path), "-p", "accept=true", "--format", "json"])
    doc = json.loads(capsys.readouterr().out)
    assert (doc["outcome"], doc["landing_site"], doc["accepted"], code) == ("landed", "home", True, 0)
    code = main(["run", str(CROSSING), "--strategy", "random", "--seed", "0", "--format", "json"])
    doc = json.loads(capsys.readouterr().out)
    assert doc["outcome"] != "reached_goal" and not doc["accepted"] and code == 1
    assert math.isfinite(doc["top_speed"])


def test_a_sample_of_the_fault_sweep_never_collides_and_keeps_the_limits(crossing):
    """benchmarks/fault_sweep.py's classes on nav_crossing, a seeded sample: GPS jumps of 0.1-1.5 m, obstacles
    diverted towards the UAV, with 0.1 m noise, 30 % dropout and 2 m/s gusts. The bodies never meet, and the
    true vehicle keeps its declared speed and acceleration at every integration step."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    from fault_sweep import BASE, JUMPS

    limits = MissionConfig().vehicle
    configs = [MissionConfig(seed=s, gps_jump=(2.0 + 3 * s, (size, -size / 2)), **BASE)
               for s, size in enumerate(JUMPS)]
    configs += [MissionConfig(seed=at, deviations=((k, float(at), None),), **BASE)
                for k in (0, 1) for at in range(0, 24, 4)]
    results = [fly(crossing, c) for c in configs]
    assert all(r.collision is None and r.min_clearance > 0 for r in results)
    assert all(r.top_speed <= limits.max_speed and r.top_accel <= limits.max_accel for r in results)
    assert all(r.outcome in ("reached_goal", "failsafe") for r in results)
    assert sum(r.outcome == "failsafe" for r in results[len(JUMPS):]) >= 6  # most deviations are caught


def test_the_failsafe_never_descends_onto_a_structure():
    """nav_tower: obstacle 0 diverted at 5.5 s trips the track monitor while the UAV flies at level 2 over
    the tower (levels 0 and 1 occupied below it). The fail-safe first flies, at its level, to the nearest
    cell with nothing below, then lands there (it used to land onto the tower)."""
    tower = load_mission(ROOT / "models" / "nav_tower.py", {})
    r = fly(tower, MissionConfig(seed=1, deviations=((0, 5.5, None),), **FAULTS))
    assert r.outcome == "failsafe" and r.collision is None
    moves = [ref for _, ev, ref in r.references if ev == "failsafe move"]
    grid = tower.plan.world.grid
    x, y, _ = (int(v // grid.cell_size) for v in r.trajectory[-1])
    assert moves and not grid.occupied[x, y, :].any()  # it landed beside the tower, not on it
