"""The navigation models: the seed's Table 1 ablations, a planted bug, the operator link, 3D worlds."""

import pytest
from helpers import ROOT

from bpverify.check import CheckOptions, check_model

CROSSING = ROOT / "models" / "nav_crossing.py"


def check(path, **params):
    return check_model(path, params, CheckOptions())


@pytest.mark.parametrize("bthreads", [True, False])
@pytest.mark.parametrize("obstacles", [True, False])
def test_table_1_ablations(bthreads, obstacles):
    r = check(CROSSING, obstacles=obstacles, safety=bthreads, avoidance=bthreads)
    if obstacles and not bthreads:
        collision = next(v for v in r.violations if v["kind"] == "assertion")
        assert collision["bthread"].startswith("no_collision") and "collided" in collision["message"]
        assert collision["strategy"] == "all"
    else:
        assert r.verdict == "verified" and r.complete, r.message


def test_planted_battery_bug_is_caught():
    r = check(CROSSING, battery_bug=True)
    assert [(v["kind"], v["message"]) for v in r.violations] == [("assertion", "the battery is empty in flight")]


def test_operator_commands_are_obeyed_safely():
    r = check(CROSSING, operator=True)
    assert r.verdict == "verified" and r.states > check(CROSSING).states


def test_3d_world_with_height_layers():
    r = check(ROOT / "models" / "nav_tower.py")
    assert r.verdict == "verified" and r.expected
    assert any(b.name == "min_height" for b in r.program.bthreads)


def test_liveness_is_checked_under_the_runtime_strategy():
    r = check(CROSSING)
    assert [(p["strategy"], p["properties"]) for p in r.passes] == [("all", ["deadlock", "safety"]),
                                                                   ("priority", ["liveness"])]
