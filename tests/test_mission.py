"""Flying missions: the crossing lands at its goal along a verified path, the log, operator commands, hidden
obstacles, and `bpverify run` (verified models only, safe parameters only, errors as one message)."""

import argparse
import json
import subprocess
import sys
import textwrap
from dataclasses import replace

import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.check import CheckOptions, check_model
from bpverify.kernel import Kernel
from bpverify.runtime import mission as mission_module
from bpverify.runtime.commands import add_commands
from bpverify.runtime.mission import MissionConfig, UnsafeParameters, fly, load_mission
from bpverify.runtime.monitor import record_verified
from bpverify.vehicles.pointmass import VehicleParams

CROSSING = ROOT / "models" / "nav_crossing.py"
FIELDS = {"outcome", "navigation_time", "sim_time", "wall_time", "odometry", "min_clearance", "replans", "bp_steps",
          "monitor_alarms"}


@pytest.fixture(scope="module")
def crossing():
    return load_mission(CROSSING, {})


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("mission") / "small_nav.py"
    path.write_text(SMALL_NAV_MODEL)
    return path


def events_of(log_path) -> list[dict]:
    return [json.loads(line) for line in log_path.read_text().splitlines()]


def test_the_crossing_lands_at_its_goal(crossing, tmp_path):
    result = fly(crossing, MissionConfig(seed=0), record=tmp_path / "flight.jsonl")
    assert result.outcome == "reached_goal" and result.sent_to == "goal"
    assert result.landed_at == crossing.plan.flight_goal and result.alarms == [] and result.collision is None
    assert 0 < result.min_clearance < 1 and result.odometry > 9 and result.bp_steps > 20
    assert 0 < result.navigation_time <= result.sim_time and result.wall_time < 10
    doc = result.to_json()
    assert FIELDS <= set(doc) and doc["outcome"] == "reached_goal" and doc["monitor_alarms"] == 0
    assert all(isinstance(doc[k], int | float) for k in FIELDS - {"outcome"})
    assert json.loads(json.dumps(doc)) == doc


def test_the_flight_follows_a_verified_path(crossing, tmp_path):
    """Replaying the logged events in the kernel: every one is selectable under the priority strategy."""
    log = tmp_path / "flight.jsonl"
    fly(crossing, MissionConfig(seed=3, gust=1.0, position_noise=0.05), record=log)
    lines = events_of(log)
    assert lines[0]["type"] == "start" and lines[0]["fingerprint"] == crossing.program.fingerprint()
    assert lines[-1]["type"] == "end" and lines[-1]["outcome"] == "reached_goal"
    steps = [x for x in lines if x["type"] == "step"]
    index = crossing.program.event_index()
    states = Kernel(crossing.program).replay(tuple(index[s["event"]] for s in steps), "priority")
    assert [list(s) for s in states[1:]] == [s["state"] for s in steps]
    assert [s["n"] for s in steps] == list(range(1, len(steps) + 1))
    assert {s["source"] for s in steps} == {"system", "world"}
    assert steps[-1]["event"] == "land((8,6))"
    for s in steps:
        assert len(s["pose"]) == 3 and len(s["truth"]) == 3 and len(s["obstacles"]) == 2
        assert {"k", "cell", "position"} == set(s["obstacles"][0])


def test_the_log_is_flushed_line_by_line(small, tmp_path):
    """A process killed mid-flight (no clean-up at all) leaves a log of whole, valid JSON lines."""
    log = tmp_path / "crash.jsonl"
    script = textwrap.dedent(f"""
        import os
        from bpverify.vehicles import simulated
        from bpverify.runtime.mission import fly, load_mission
        original, calls = simulated.SimVehicle.advance, [0]
        def advance(self, n):
            calls[0] += 1
            if calls[0] == 150:
                os._exit(3)
            return original(self, n)
        simulated.SimVehicle.advance = advance
        fly(load_mission({str(small)!r}, {{}}), record={str(log)!r})
    """)
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 3, done.stderr
    text = log.read_text()
    assert text.endswith("\n")
    lines = [json.loads(line) for line in text.splitlines()]
    assert lines[0]["type"] == "start" and len(lines) > 10
    assert all(x["type"] in ("step", "sample", "scan", "obstacles") for x in lines[1:])


def test_operator_commands(small):
    mission = load_mission(small, {"operator": True})
    hold = fly(mission, MissionConfig(operator=(("hold", 6.0),)))
    assert hold.outcome == "reached_goal"
    home = fly(mission, MissionConfig(operator=(("home", 6.0),)))
    assert (home.outcome, home.landing_site, home.sent_to) == ("landed", "home", "home") and home.replans == 1
    now = fly(mission, MissionConfig(operator=(("land", 6.0),)))
    assert now.outcome == "landed" and now.sent_to == "anywhere" and now.navigation_time < hold.navigation_time
    # a second command is more than the verified operator link allows: the monitor says so, and fails safe
    twice = fly(mission, MissionConfig(operator=(("hold", 4.0), ("home", 8.0))))
    assert twice.outcome == "failsafe" and twice.alarms[0].kind == "environment"
    assert "operator command 'home' is not allowed now" in twice.reason
    # a model without the operator link
    unlinked = fly(load_mission(small, {}), MissionConfig(operator=(("home", 6.0),)))
    assert unlinked.outcome == "failsafe" and "-p operator=true" in unlinked.reason


def test_a_hidden_obstacle_is_seen_and_flown_around(small, tmp_path):
    log = tmp_path / "hidden.jsonl"
    result = fly(load_mission(small, {"hidden": True}), MissionConfig(seed=1), record=log)
    assert result.outcome == "reached_goal" and result.replans >= 1
    seen = [x for x in events_of(log) if x["type"] == "step" and x["event"].startswith("seen")]
    assert [x["event"] for x in seen] == ["seen((3,1))"] and seen[0]["source"] == "world"


def test_unsafe_parameters_are_refused_with_a_counterexample(crossing):
    short = MissionConfig(vehicle=VehicleParams(control_period=1.0))
    with pytest.raises(UnsafeParameters) as info:
        fly(crossing, short)
    text = str(info.value)
    assert "NOT PROVED" in text and "[FAIL] move-feasible" in text and "counterexample (move-feasible" in text
    check = mission_module.preflight(crossing.plan, short)
    assert not check.ok and check.counterexample["fact"].startswith("move-feasible")
    rest = MissionConfig(reference="rest-to-rest")
    big = mission_module.preflight(crossing.plan, replace(rest, obstacle_radius=0.55))
    assert sorted(name for name, ok, _ in big.facts if not ok) == ["perception-margin(0)", "perception-margin(1)"]
    assert big.counterexample == {"fact": "perception-margin(0)", "radius": 0.55, "margin": 0.0, "reserved": 0.25}
    # flying through the cells, a landing may first brake from the pass speed (0.18 s): the 1.87 s descent below
    # 0.55 m bodies then ends after the round
    big = mission_module.preflight(crossing.plan, MissionConfig(obstacle_radius=0.55))
    assert sorted(name for name, ok, _ in big.facts if not ok) == ["landing-leaves-the-level", "perception-margin(0)",
                                                                    "perception-margin(1)"]
    noisy = mission_module.preflight(crossing.plan, replace(rest, position_noise=0.5))
    assert [name for name, ok, _ in noisy.facts if not ok][:1] == ["uav-in-swept-cells axis"]
    noisy = mission_module.preflight(crossing.plan, MissionConfig(position_noise=0.5))
    assert [name for name, ok, _ in noisy.facts if not ok][:1] == ["uav-in-swept-cells brake"]
    fat = mission_module.preflight(crossing.plan, MissionConfig(vehicle=replace(VehicleParams(), radius=0.48)))
    assert not fat.ok
    ok = mission_module.preflight(crossing.plan, rest)
    assert ok.ok and {name for name, _, _ in ok.facts} >= {"takeoff-fits", "landing-leaves-the-level",
                                                           "obstacle-in-swept-cells(0)", "obstacle-schedule(1)",
                                                           "move-feasible diagonal"}
    ok = mission_module.preflight(crossing.plan, MissionConfig())
    assert ok.ok and {name for name, _, _ in ok.facts} >= {"uav-in-swept-cells brake", "uav-in-swept-cells reverse",
                                                           "uav-in-swept-cells halt", "move-feasible reverse",
                                                           "landing-leaves-the-level"}


def test_the_world_keeps_its_speed_and_the_preflight_refuses_what_the_model_does_not_cover(crossing):
    """The crossing's patrols fly 0.2 m/s with 0.25 m bodies in 1 m cells: a period moves them 0.4 m. A 4 s
    period (0.8 m + 2 x 0.25 m > 1 m) lets a body leave the two cells the model gives it (z3's counterexample),
    and the schedule the model was compiled with (2 s rounds) is not the flight's; a faster world likewise."""
    slow = MissionConfig(vehicle=VehicleParams(control_period=4.0))
    check = mission_module.preflight(crossing.plan, slow)
    failed = sorted(name for name, ok, _ in check.facts if not ok)
    assert failed == ["obstacle-in-swept-cells(0)", "obstacle-in-swept-cells(1)", "obstacle-schedule(0)",
                      "obstacle-schedule(1)"]
    assert check.counterexample["fact"] == "obstacle-in-swept-cells(0)" and check.counterexample["outside_by"] > 0
    start, moved = check.counterexample["start"], check.counterexample["displacement"]
    assert 0.25 <= start < 1.25 and 0 <= moved <= 0.8 and start + moved + 0.25 > 2  # the claim, recomputed
    with pytest.raises(UnsafeParameters, match="beyond the next cell"):
        fly(crossing, slow)
    fast = mission_module.preflight(crossing.plan, MissionConfig(obstacle_speed=0.24))
    assert sorted(name for name, ok, _ in fast.facts if not ok) == ["obstacle-schedule(0)", "obstacle-schedule(1)"]
    assert mission_module.preflight(crossing.plan, MissionConfig(obstacle_speed=0.2)).ok


# -- bpverify run ----------------------------------------------------------------------------------------------
def run(*argv: str) -> int:
    parser = argparse.ArgumentParser(prog="bpverify")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["run", *argv])
    return args.func(args)


def test_run_refuses_an_unchecked_model_and_flies_a_verified_one(small, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("BPVERIFY_CACHE", str(tmp_path / "cache"))  # a record of checks of its own
    assert run(str(small)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bpverify check" in err and "--unverified" in err
    result = check_model(small, {}, CheckOptions())
    record_verified(load_mission(small, {}).program, result.to_json())  # what `bpverify check` does
    assert run(str(small), "--format", "json", "--seed", "4") == 0
    doc = json.loads(capsys.readouterr().out)
    assert FIELDS <= set(doc) and doc["outcome"] == "reached_goal"
    assert run(str(small), "-p", "hidden=true") == 2  # other parameters: other contents, not checked
    assert "never checked" in capsys.readouterr().err
    assert run(str(small), "-p", "hidden=true", "--unverified") == 0
    out = capsys.readouterr()
    assert "landed at the goal" in out.out and "without checking" in out.err


def test_run_errors_are_one_message_and_exit_2(small, tmp_path, capsys):
    cases = [([str(tmp_path / "missing.py")], "no such model file"),
             ([str(ROOT / "models" / "hot_cold.py")], "not a navigation model"),
             ([str(small), "-p", "nope=1"], "no parameter 'nope'"),
             ([str(small), "--control-period", "1.0"], "counterexample (move-feasible"),
             ([str(small), "--obstacle-radius", "0.6"], "obstacle-in-swept-cells"),
             ([str(small), "--deviate", "5@3"], "the world has 1 dynamic obstacles"),
             ([str(small), "--record", str(tmp_path / "no" / "dir" / "f.jsonl")], "cannot write the flight log")]
    for argv, message in cases:
        assert run(*argv, "--unverified") == 2, argv
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, (argv, err)


def test_run_text_and_record(small, tmp_path, capsys):
    log = tmp_path / "f.jsonl"
    assert run(str(small), "--unverified", "--record", str(log), "--gust", "1.5") == 0
    out = capsys.readouterr().out
    assert "landed at the goal (6,4)" in out and "min clearance" in out and "BP steps" in out
    assert events_of(log)[-1]["type"] == "end"
    assert run(str(small), "--unverified", "--deviate", "0@3:3,3") == 1
    out = capsys.readouterr().out
    assert "failsafe" in out and "alarm at t=" in out and "obstacle 0" in out


def test_run_plot(small, tmp_path):
    pytest.importorskip("matplotlib")
    png = tmp_path / "f.png"
    assert run(str(small), "--unverified", "--plot", str(png), "--deviate", "0@3:3,3") == 1
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_without_matplotlib_names_the_extra(small, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert run(str(small), "--unverified", "--plot", "x.png") == 2
    assert "pip install -e '.[plot]'" in capsys.readouterr().err
