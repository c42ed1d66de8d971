"""`bpverify experiment`: both arms fly the same seeds; the JSON of docs/SEMANTICS.md; rows streamed; errors exit 2."""

import json

import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.cli import main
from bpverify.runtime.experiment import Arm, run_experiment, summarise
from bpverify.runtime.mission import MissionConfig

CROSSING = ROOT / "models" / "nav_crossing.py"
ARM_KEYS = {"name", "runs", "reached_goal", "landed", "collisions", "failsafe", "timeouts", "mean_navigation_time",
            "mean_odometry", "mean_sim_time", "mean_cpu_percent"}


def test_the_verified_arm_lands_and_the_baseline_collides(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = main(["experiment", str(CROSSING), "--runs", "3", "--jobs", "2", "--seed", "5",
                 "-o", "out", "--format", "json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    bp, baseline = report["arms"]
    assert {bp["name"], baseline["name"]} == {"bp", "baseline"} and set(bp) == ARM_KEYS
    assert (bp["runs"], bp["reached_goal"], bp["collisions"]) == (3, 3, 0)
    assert bp["mean_navigation_time"] > 20 and bp["mean_odometry"] > 10 and 0 < bp["mean_cpu_percent"] <= 100.5
    assert baseline["reached_goal"] == 0 and baseline["collisions"] + baseline["failsafe"] == 3
    assert baseline["mean_navigation_time"] is None
    rows = [json.loads(line) for line in (tmp_path / "out" / "runs.jsonl").read_text().splitlines()]
    assert sorted((r["arm"], r["seed"]) for r in rows) == sorted((a, s) for a in ("bp", "baseline") for s in (5, 6, 7))
    assert json.loads((tmp_path / "out" / "experiment.json").read_text())["arms"] == report["arms"]


def test_one_process_and_two_agree():
    arms = [Arm("bp", {})]
    one, two = (run_experiment(CROSSING, arms, 2, 0, jobs, MissionConfig(position_noise=0.1)) for jobs in (1, 2))
    strip = [{k: v for k, v in s.to_json().items() if k != "mean_cpu_percent"} for s in (one[0], two[0])]
    assert strip[0] == strip[1]


def test_summary_means_landed_runs_only():
    rows = [{"outcome": "reached_goal", "navigation_time": 10.0, "odometry": 5.0, "sim_time": 10.0,
             "cpu_percent": 50.0},
            {"outcome": "collision", "navigation_time": None, "odometry": 1.0, "sim_time": 2.0, "cpu_percent": 70.0}]
    s = summarise("bp", rows)
    assert (s.reached_goal, s.collisions, s.mean_navigation_time, s.mean_odometry, s.mean_sim_time,
            s.mean_cpu_percent) == (1, 1, 10.0, 5.0, 6.0, 60.0)


@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs and --jobs must be at least 1"),
    (["-p", "nonsense=1"], "nonsense"),
    (["-p", "battery_bug=true"], "the bp arm is not verified (violation"),
])
def test_bad_input_exits_2(argv, message, capsys):
    assert main(["experiment", str(CROSSING), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bpverify experiment: ") and message in err


def test_a_model_without_the_ablation_parameters_is_an_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "small.py").write_text(SMALL_NAV_MODEL)
    assert main(["experiment", "small.py", "--runs", "1", "--jobs", "1"]) == 2
    assert "safety" in capsys.readouterr().err
