"""`bpverify replay`: a checker counterexample flown (navigation models) or printed. Oracles: the report's trace
and violation (the flight's events are the trace's, its ending the violation's), the report's last state."""

import json

import pytest
from helpers import ROOT

from bpverify.cli import main

# A drone hovers on the straight way to the goal; without the safety b-threads the UAV flies into it.
HOVER_MODEL = '''"""A drone hovers on the way to the goal."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = """
world hover
map
#######
#S...G#
#.....#
#######
{obstacle}
"""


def model(safety: bool = True, roam: bool = False):
    world = WORLD.format(obstacle="roam 3,2 3,1 2,2 2,1" if roam else "patrol 3,1")
    return navigation_program(parse_world(world, "hover"), NavOptions(safety=safety, avoidance=safety),
                              name="nav-hover")
'''


def check_json(capsys, *args) -> dict:
    main(["check", *args, "--format", "json"])
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    (d / "hover.py").write_text(HOVER_MODEL, encoding="utf-8")
    return d


def flown(capsys, d, *params) -> tuple[dict, list[dict], str]:
    """Check hover.py with `params`, replay its first violation into d/out: (the violation, the log, stdout)."""
    model = str(d / "hover.py")
    p = [x for q in params for x in ("-p", q)]
    report = check_json(capsys, model, *p)
    (d / "report.json").write_text(json.dumps(report))
    assert main(["replay", model, *p, "--trace", str(d / "report.json"), "-o", str(d / "out")]) == 0
    out = capsys.readouterr().out
    rows = [json.loads(line) for line in (d / "out" / "flight.jsonl").read_text().splitlines()]
    return report["results"][0]["violations"][0], rows, out


def test_a_collision_counterexample_ends_in_a_collision(hover, capsys):
    violation, rows, out = flown(capsys, hover, "safety=false")
    assert violation["kind"] == "assertion" and violation["bthread"] == "no_collision(0)"
    steps = [r["event"] for r in rows if r["type"] == "step"]
    end = rows[-1]
    assert end["type"] == "end" and end["outcome"] == "collision" and end["collision"]["with"] == "obstacle 0"
    assert steps == violation["trace"][:len(steps)]  # the trace's events, up to the physical collision
    last_move = max(r["t"] for r in rows if r["type"] == "step" and r["event"].startswith("move"))
    assert last_move <= end["collision"]["time"]
    assert "collision" in out and (hover / "out" / "flight.html").stat().st_size > 10_000
    assert (hover / "out" / "flight.png").stat().st_size > 1000


def test_a_roamer_is_driven_into_the_cells_the_trace_reports(hover, capsys):
    """Every world step of the roamer: its body is in the cell reported or the one before (it flies at its speed)."""
    violation, rows, _ = flown(capsys, hover, "safety=false", "roam=true")
    steps = [r for r in rows if r["type"] == "step"]
    assert [r["event"] for r in steps] == violation["trace"][:len(steps)]
    before = tuple(steps[0]["obstacles"][0]["cell"])  # where it starts
    moved = False
    for r in steps:
        if r["event"].startswith("obstacle(0,"):
            cell = tuple(json.loads(r["event"][len("obstacle(0,"):-1].replace("(", "[").replace(")", "]")))
            x, y = r["obstacles"][0]["position"][:2]
            assert min(before[0], cell[0]) - 0.01 <= x <= max(before[0], cell[0]) + 1.01
            assert min(before[1], cell[1]) - 0.01 <= y <= max(before[1], cell[1]) + 1.01
            moved |= cell != before
            before = cell
    assert moved  # the trace moves it, so the body must have flown


def test_other_models_print_each_step_with_every_bthread(tmp_path, capsys):
    model = str(ROOT / "models" / "broken_battery.py")
    report = check_json(capsys, model)
    v = report["results"][0]["violations"][0]
    (tmp_path / "r.json").write_text(json.dumps(report))
    assert main(["replay", model, "--trace", str(tmp_path / "r.json")]) == 0
    lines = capsys.readouterr().out.splitlines()
    numbered = [line.strip().split(" — ")[0] for line in lines if line[:4].strip()[:1].isdigit()]
    assert numbered == [f"{n}. {e}" for n, e in enumerate(v["trace"], 1)]
    assert lines[-4] == f"  {len(v['trace'])}. {v['trace'][-1]} — requested by route(5)"
    tail = lines[-3:-1]  # every b-thread after the last step: the report's last state among them
    assert all(f"    {b['bthread']}: {b['state']}" in tail for b in v["last_state"]) and v["last_state"]
    assert lines[-1] == "  at the end: battery(4) failed: moved on an empty battery"


def test_a_deadlock_prints_who_blocks(tmp_path, capsys):
    model = str(ROOT / "models" / "broken_clearance.py")
    (tmp_path / "r.json").write_text(json.dumps(check_json(capsys, model)))
    assert main(["replay", model, "--trace", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "0 events" in out and "no_takeoff_before_clearance blocks takeoff" in out


@pytest.mark.parametrize("case", ["no model", "no report", "not a report", "no such violation", "another model"])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, case):
    model = ROOT / "models" / "broken_battery.py"
    report = tmp_path / "r.json"
    report.write_text(json.dumps(check_json(capsys, str(model))))
    args, names = [str(model), "--trace", str(report)], str(report)
    if case == "no model":
        args[0], names = str(tmp_path / "missing.py"), str(tmp_path / "missing.py")
    elif case == "no report":
        args[2] = names = str(tmp_path / "missing.json")
    elif case == "not a report":
        (tmp_path / "x.json").write_text('{"type": "start"}')
        args[2] = names = str(tmp_path / "x.json")
    elif case == "no such violation":
        args += ["--violation", "deadlock"]
    else:
        args[0] = str(ROOT / "models" / "broken_clearance.py")
    assert main(["replay", *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and names in err and "Traceback" not in err
