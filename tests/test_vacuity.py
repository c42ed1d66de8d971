"""Vacuity (what the exploration never exercised) on a program built so that each item is known by hand, the
shipped navigation model, `--vacuity error`; and SARIF output pointing at the b-thread source lines."""

import json

from helpers import ROOT

from bpverify.check import CheckOptions, check_model
from bpverify.cli import main

# main: go, then requests `never` (blocked by blocker: a deadlock) while waiting for w (never requested);
# sleeper waits for z (never requested), so never reaches its hot state; guard's assertion is two events away
# (z, then go) and never one; blocker has one state (it cannot move, so it is not reported).
DOC = {"format": "bpverify-lts/1", "name": "vacuous", "events": ["go", "never", "w", "z"], "expect": ["deadlock"],
       "bthreads": [
           {"name": "main", "states": [{"request": ["go"], "next": {"go": 1}},
                                       {"request": ["never"], "wait_for": ["w"], "next": {"never": 1, "w": 2}}, {}]},
           {"name": "blocker", "states": [{"block": ["never"]}]},
           {"name": "sleeper", "states": [{"wait_for": ["z"], "next": {"z": 1}}, {"hot": True}]},
           {"name": "guard", "states": [{"wait_for": ["z"], "next": {"z": 1}}, {"wait_for": ["go"], "next": {"go": 2}},
                                        {"fail": "never armed"}]}]}


def test_each_kind_of_vacuity(tmp_path):
    model = tmp_path / "vacuous.json"
    model.write_text(json.dumps(DOC))
    r = check_model(model, {}, CheckOptions())
    assert r.passed and r.verdict == "violation"
    v = r.vacuity
    assert v["complete"] and v["count"] == 8
    assert v["events_never_selected"] == ["never"]
    assert v["waits_never_triggered"] == [{"bthread": "main", "event": "w"}, {"bthread": "sleeper", "event": "z"},
                                          {"bthread": "guard", "event": "z"}]
    assert [a["message"] for a in v["assertions_never_armed"]] == ["never armed"]
    assert [h["bthread"] for h in v["hot_states_never_entered"]] == ["sleeper"]
    assert v["bthreads_never_moved"] == ["sleeper", "guard"]
    assert main(["check", str(model)]) == 0
    assert main(["check", str(model), "--vacuity", "error"]) == 1
    out = json.loads(_run(["check", str(model), "--format", "json"]))["results"][0]
    assert out["vacuity"]["count"] == 8



def _run(argv: list[str]) -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        main(argv)
    return buf.getvalue()


def test_navigation_model_is_clean_but_for_the_collision_monitors_keep_clear_disarms():
    """Every item is a patrol's no_collision monitor: it waits only for the UAV actions that would meet the
    patrol's sweep, and keep_clear blocks every one, so none triggers it and its assertion is never armed
    (without keep_clear the same assertion fails: tests/test_navigation.py)."""
    r = check_model(ROOT / "models" / "nav_crossing.py", {}, CheckOptions())
    v = r.vacuity
    never = v["waits_never_triggered"]
    assert r.verdict == "verified" and v["complete"] and v["count"] == len(v["assertions_never_armed"]) + len(never)
    assert len(v["assertions_never_armed"]) == 16 and never
    monitors = {"no_collision(0)", "no_collision(1)"}
    assert {a["bthread"] for a in v["assertions_never_armed"]} == {w["bthread"] for w in never} == monitors
    assert {w["event"].split("(")[0] for w in never} <= {"move", "hover"}


def test_sarif_points_at_the_failing_assertion():
    log = json.loads(_run(["check", str(ROOT / "models" / "broken_battery.py"), "--format", "sarif"]))
    assert log["version"] == "2.1.0"
    (res,) = [r for r in log["runs"][0]["results"] if r["ruleId"] == "assertion"]
    assert res["level"] == "note"  # the model expects it
    loc = res["locations"][0]["physicalLocation"]
    path = ROOT / loc["artifactLocation"]["uri"] if not loc["artifactLocation"]["uri"].startswith("file:") else None
    line = (path or ROOT / "models" / "broken_battery.py").read_text().splitlines()[loc["region"]["startLine"] - 1]
    assert "assert_that" in line
    assert len(res["codeFlows"][0]["threadFlows"][0]["locations"]) == 6  # the trace's events
