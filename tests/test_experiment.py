"""`bpverify experiment`: scenarios drawn from the seed alone, checked before bp flies, the same rows for any
--jobs, statistics against scipy-free closed forms, the files it writes, and errors exit 2."""

import csv
import json
import math

import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.cli import main
from bpverify.runtime.experiment import (
    SCENARIO_MODEL,
    mean_interval,
    run_experiment,
    scenario_params,
    strip_timing,
    summarise,
    wilson,
)
from bpverify.runtime.mission import MissionConfig
from nav_bthreads.planner import astar
from nav_bthreads.scenarios import make_scenario

CROSSING = ROOT / "models" / "nav_crossing.py"
SMALL = {"dims": 2, "size": 10, "movers": 1}


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """Four small 2D scenarios of the default model, both arms, two processes, written to a folder."""
    out = tmp_path_factory.mktemp("experiment") / "out"
    rows, summary = run_experiment(SCENARIO_MODEL, 4, seed=11, jobs=2, config=MissionConfig(position_noise=0.1),
                                   out=out, params=SMALL)
    return rows, summary, out


def test_scenarios_come_from_the_seed_alone_and_cross_the_optimal_route():
    drawn = [scenario_params(SCENARIO_MODEL, {}, 7, i) for i in range(6)]
    assert drawn == [scenario_params(SCENARIO_MODEL, {}, 7, i) for i in range(6)]
    assert drawn != [scenario_params(SCENARIO_MODEL, {}, 8, i) for i in range(6)]
    for p in drawn:
        s = make_scenario(**{k: p[k] for k in ("seed", "source", "dims", "size", "density", "movers", "roamers",
                                               "hidden")})
        grid = s.world.grid
        assert len(s.world.patrols) == p["movers"]
        # every patrol's line meets the optimal route of the map as the UAV knows it (hidden cells free)
        known = grid.occupied.copy()
        for c in s.hidden:
            known[c] = False
        route = set(astar(grid.__class__(known, 1.0), s.world.start, s.world.goal).cells)
        assert all(route & set(patrol) for patrol in s.world.patrols)
        assert all(c in route for c in s.hidden) and all(grid.occupied[c] for c in s.hidden)
        assert math.dist(s.world.start, s.world.goal) >= grid.shape[0] / 2


def test_rows_are_the_same_for_one_process_and_two(small_run):
    rows, _, _ = small_run
    one, _ = run_experiment(SCENARIO_MODEL, 4, seed=11, jobs=1, config=MissionConfig(position_noise=0.1),
                            params=SMALL)
    assert strip_timing(one) == strip_timing(rows)


def test_bp_flies_only_what_passed_its_check_and_counts_every_scenario(small_run):
    rows, summary, out = small_run
    bp = [r for r in rows if r["arm"] == "bp"]
    assert [r["scenario_index"] for r in bp] == [0, 1, 2, 3]
    for r in bp:
        assert r["check_seconds"] > 0
        if r["verdict"] != "verified":
            assert r["outcome"] == "unverified"
        elif r["outcome"] == "unverified":  # verified, but its preflight refused the vehicle and world
            assert "refusing to fly" in r["reason"]
        if r["verdict"] != "verified":  # its counterexample is kept
            saved = json.loads((out / "counterexamples" / f"scenario-{r['scenario_index']}.json").read_text())
            assert saved["verdict"] == r["verdict"] and saved["violations"]
    arm = next(a for a in summary["arms"] if a["name"] == "bp")
    assert arm["runs"] == 4 and sum(arm[k] for k in ("reached_goal", "landed", "collisions", "failsafe",
                                                      "timeouts", "unverified")) == 4
    conv = [r for r in rows if r["arm"] == "conventional"]
    assert all(r["verdict"] is None and r["outcome"] != "unverified" for r in conv)
    # both arms fly the same scenario with the same flight seed
    assert [(r["scenario"], r["seed"]) for r in conv] == [(r["scenario"], r["seed"]) for r in bp]


def test_the_files_hold_every_row(small_run):
    rows, _, out = small_run
    streamed = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert streamed == json.loads(json.dumps(rows))
    with (out / "runs.csv").open() as f:
        table = list(csv.DictReader(f))
    assert [(t["arm"], int(t["scenario_index"]), t["outcome"]) for t in table] == \
        [(r["arm"], r["scenario_index"], r["outcome"]) for r in rows]


def test_path_ratio_is_odometry_over_the_optimal_path(small_run):
    rows, _, _ = small_run
    for r in rows:
        if r["outcome"] == "reached_goal" and len(r["scenario"]["shape"]) == 2:
            best = r["scenario"]["optimal_length"] + 2 * 1.5  # the route, the climb and the descent
            assert r["path_ratio"] == pytest.approx(r["odometry"] / best, abs=1e-5)
            assert r["path_ratio"] >= 1 - 0.05  # the true path can cut the cell centres' corners a little


def test_wilson_interval_against_its_closed_form():
    # 8 of 10: centre (p + z^2/2n) / (1 + z^2/n), half-width z sqrt(p(1-p)/n + z^2/4n^2) / (1 + z^2/n)
    z, p = 1.959963984540054, 0.8
    centre = (p + z * z / 20) / (1 + z * z / 10)
    half = z * math.sqrt(p * (1 - p) / 10 + z * z / 400) / (1 + z * z / 10)
    assert wilson(8, 10) == pytest.approx((centre - half, centre + half))
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0 and wilson(0, 0) is None


def test_mean_interval_of_a_known_sample():
    # 1, 2, 3, 4, 5: mean 3, sd sqrt(2.5), t(0.975, 4) = 2.7764451051977987
    got = mean_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    half = 2.7764451051977987 * math.sqrt(2.5) / math.sqrt(5)
    assert got["mean"] == 3.0 and got["sd"] == pytest.approx(math.sqrt(2.5), abs=1e-6)
    assert got["ci95"] == pytest.approx([3 - half, 3 + half], abs=1e-5)
    assert mean_interval([]) is None and mean_interval([2.0])["ci95"] is None


def test_fisher_and_mann_whitney_against_hand_computed_values():
    def row(arm, outcome, t=None):
        return {"arm": arm, "outcome": outcome, "navigation_time": t, "odometry": t, "scenario": {}}

    rows = [row("bp", "reached_goal", 10.0 + i) for i in range(3)] + [row("bp", "collision")] + \
        [row("conventional", "reached_goal", 20.0 + i) for i in range(3)] + [row("conventional", "unverified")]
    tests = summarise(rows)["tests"]
    # 3/4 against 3/4: the table is symmetric, Fisher's two-sided p is 1
    assert tests["fisher_goal"]["p"] == pytest.approx(1.0)
    # every bp time below every conventional one: U = 0; exact two-sided p = 2 / C(6, 3) = 0.1
    assert tests["mannwhitney_navigation_time"]["u"] == 0.0
    assert tests["mannwhitney_navigation_time"]["p"] == pytest.approx(0.1)


def test_cli_writes_the_report_and_exits_by_the_bp_arm(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["experiment", str(CROSSING), "--runs", "1", "--jobs", "1", "--table1", "-o", str(out),
                 "--format", "json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    names = [a["name"] for a in report["arms"]]
    assert names == ["bp", "conventional", "nav, no obstacles", "no nav+obstacles", "no nav, no obstacles",
                     "nav+obstacles"]
    bp = report["arms"][0]
    assert (bp["runs"], bp["reached_goal"], bp["collisions"]) == (1, 1, 0)
    assert report["scenarios"]["count"] == 1 and report["scenarios"]["verified"] == 1
    assert set(report["tests"]) >= {"fisher_goal"}
    md = (out / "report.md").read_text()
    assert "## Table 1: feasibility" in md and "## Table 2" in md and "| reached the goal | 1/1" in md
    assert json.loads((out / "experiment.json").read_text())["arms"] == report["arms"]
    assert report["perception"] == "truth" and "truth perception" in md  # the default: an idealised perception


def test_cli_flies_both_arms_on_the_lidar_when_asked(tmp_path, capsys, monkeypatch):
    """`--perception lidar` reaches every arm's flights (the configuration `run_experiment` is given) and the
    report says so."""
    import bpverify.runtime.commands as commands

    seen = []
    real = commands.run_experiment

    def spy(model, runs, seed, jobs, config, *args, **kwargs):
        seen.append(config.perception)
        return real(model, runs, seed, jobs, config, *args, **kwargs)

    monkeypatch.setattr(commands, "run_experiment", spy)
    code = main(["experiment", str(CROSSING), "--runs", "1", "--jobs", "1", "--perception", "lidar",
                 "--format", "json"])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and seen == ["lidar"] and report["perception"] == "lidar"
    assert report["arms"][0]["runs"] == 1 and report["arms"][0]["collisions"] == 0


@pytest.mark.parametrize("argv, message", [
    (["--runs", "0"], "--runs and --jobs must be at least 1"),
    (["-p", "nonsense=1"], "nonsense"),
])
def test_bad_input_exits_2(argv, message, capsys):
    assert main(["experiment", str(CROSSING), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bpverify experiment: ") and message in err


def test_a_model_that_is_not_navigation_is_an_error(tmp_path, capsys):
    (tmp_path / "small.py").write_text(SMALL_NAV_MODEL)
    assert main(["experiment", str(ROOT / "models" / "two_taps.py"), "--runs", "1", "--jobs", "1"]) == 2
    assert "not a navigation model" in capsys.readouterr().err


def test_a_worker_that_dies_is_an_error_not_a_hang(tmp_path, capsys):
    """A scenario that kills its worker process (as the kernel's out-of-memory killer does) ends the experiment
    with exit 2 and a message; the parent, which also loads the model, is not killed."""
    (tmp_path / "dying.py").write_text(SMALL_NAV_MODEL.replace(
        "def model(", "import multiprocessing, os\n\n\ndef model(", 1).replace(
        '    text = WORLD if hidden', '    if multiprocessing.current_process().name != "MainProcess":\n'
        '        os._exit(3)\n    text = WORLD if hidden', 1))
    code = main(["experiment", str(tmp_path / "dying.py"), "--runs", "2", "--jobs", "2", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and "a worker process died" in err and "runs.jsonl" in err
