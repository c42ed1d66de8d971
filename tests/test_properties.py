"""Random programs: the engines, the naive search of tests/programs.py and the JSON round trip agree."""

import json

from helpers import from_doc, summary
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from programs import lts_docs, naive_explore, shuffled

from bpverify.explorer import ENGINES
from bpverify.lts_json import program_from_json, program_to_json

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _core(s: dict) -> dict:
    return {k: s[k] for k in ("states", "transitions", "kinds")} | {
        "traces": {k: v for k, v in s["traces"].items() if k != "hot-cycle"}}


@SETTINGS
@given(lts_docs(), st.sampled_from(["all", "priority"]))
def test_engines_agree_with_naive_search(doc, strategy):
    expected = naive_explore(doc, strategy)
    program = from_doc(doc)
    for engine in ENGINES:
        assert _core(summary(program, engine, strategy)) == expected


@SETTINGS
@given(lts_docs(), st.integers(0, 2**16), st.sampled_from(["all", "priority"]))
def test_shuffled_order_changes_nothing(doc, seed, strategy):
    a = summary(from_doc(doc), "reference", strategy)
    b = summary(from_doc(shuffled(doc, seed)), "reference", strategy)
    assert _core(a) == _core(b)


@SETTINGS
@given(lts_docs(), st.sampled_from(["all", "priority"]))
def test_json_round_trip(doc, strategy):
    program = from_doc(doc)
    again = program_from_json(json.loads(json.dumps(program_to_json(program))))
    assert summary(program, "reference", strategy) == summary(again, "reference", strategy)
    assert program.fingerprint() == again.fingerprint()


@SETTINGS
@given(lts_docs(), st.integers(1, 6))
def test_max_states_is_incomplete_or_exact(doc, limit):
    full = summary(from_doc(doc), "reference")
    cut = summary(from_doc(doc), "reference", max_states=limit)
    if full["states"] <= limit:
        assert cut["complete"] and cut["states"] == full["states"]
    else:
        assert not cut["complete"] and cut["states"] <= limit


@SETTINGS
@given(lts_docs(), st.sampled_from(["all", "priority"]))
def test_reduction_keeps_verdicts_and_traces(doc, strategy):
    program = from_doc(doc)
    full = summary(program, "reference", strategy)
    reduced = summary(program, "reference", strategy, reduce=True)
    assert reduced["kinds"] == full["kinds"] and reduced["states"] <= full["states"]
    assert {k: v for k, v in reduced["traces"].items() if k != "hot-cycle"} == \
        {k: v for k, v in full["traces"].items() if k != "hot-cycle"}
