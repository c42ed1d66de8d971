"""The symbolic (z3) engine against the naive search of tests/programs.py, the conformance programs, and the
explicit engine (`--engine both`); its limits give incomplete, never verified."""

import json

import pytest
from helpers import CONFORMANCE, ROOT, from_doc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from programs import lts_docs, naive_explore, naive_lasso_ok

import bpverify.check
from bpverify.check import CheckOptions, check_model, check_program
from bpverify.explorer import PROPERTIES, Exploration, StopReason
from bpverify.models import load_model

EXPECTED = json.loads((CONFORMANCE / "expected.json").read_text())
CASES = [(name, exp) for name, e in EXPECTED.items() for exp in (e if isinstance(e, list) else [e])]


def _symbolic(program, strategy, **kw):
    options = CheckOptions(strategy=strategy, engine="symbolic", properties=frozenset(PROPERTIES), **kw)
    explorations, violations = check_program(program, options)  # counterexamples re-checked by the kernel
    return explorations[0], violations


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lts_docs(max_threads=3, max_states=3), st.sampled_from(["all", "priority"]))
def test_symbolic_agrees_with_naive_search(doc, strategy):
    """Kinds (hot cycles included), least shortest traces; a hot cycle's lasso replays over the JSON."""
    expected = naive_explore(doc, strategy)
    ex, violations = _symbolic(from_doc(doc), strategy)
    assert ex.complete
    assert sorted(v["kind"] for v in violations) == expected["kinds"]
    for v in violations:
        if v["kind"] == "hot-cycle":
            assert naive_lasso_ok(doc, v["trace"], v["cycle_start"], v["bthread"], strategy)
        else:
            assert v["trace"] == expected["traces"][v["kind"]]


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lts_docs(max_threads=3, max_states=3), st.sampled_from(["all", "priority"]))
def test_both_engines_agree(doc, strategy):
    options = CheckOptions(strategy=strategy, engine="both")
    check_program(from_doc(doc), options)  # raises on a disagreement


@pytest.mark.parametrize("name,exp", CASES, ids=[f"{n}-{e['strategy']}" for n, e in CASES])
def test_conformance(name, exp):
    program, _, _ = load_model(CONFORMANCE / name, {})
    ex, violations = _symbolic(program, exp["strategy"])
    assert ex.states is None and ex.complete
    assert sorted(v["kind"] for v in violations) == sorted(exp["kinds"])
    got = {v["kind"]: v["trace"] for v in violations}
    for kind, trace in exp.get("traces", {}).items():
        assert got[kind] == trace


def test_time_limit_is_incomplete_never_verified():
    r = check_model(ROOT / "models" / "tictactoe.py", {}, CheckOptions(engine="symbolic", max_seconds=1.0))
    assert r.verdict == "incomplete" and not r.complete and not r.passed
    assert r.seconds < 5


def test_a_disagreement_is_an_internal_error(monkeypatch):
    def wrong(program, settings):  # claims verified where the explicit engine finds a deadlock
        return Exploration(None, None, (), StopReason.COMPLETE, 0.0, settings.strategy, settings.properties,
                           engine="symbolic")

    monkeypatch.setitem(bpverify.check.SYMBOLIC, "symbolic", wrong)
    r = check_model(ROOT / "models" / "philosophers.py", {"n": 3}, CheckOptions(engine="both"))
    assert r.verdict == "error" and "disagree" in r.message


def test_shipped_counterexamples_match_the_explicit_engine():
    for name in ("broken_battery.py", "broken_orbit.py", "broken_early_landing.py", "philosophers.py"):
        r = check_model(ROOT / "models" / name, {"n": 3} if name == "philosophers.py" else {},
                        CheckOptions(engine="both", max_seconds=60))
        assert r.verdict == "violation" and r.passed, (name, r.message)
