"""The conformance programs (tests/data/conformance, or ../shared/conformance when present; see
helpers.py): every engine reproduces the pinned results exactly."""

import json

import pytest
from helpers import CONFORMANCE, summary

from bpverify.explorer import ENGINES
from bpverify.models import load_model

EXPECTED = json.loads((CONFORMANCE / "expected.json").read_text())
CASES = [(name, exp) for name, e in EXPECTED.items() for exp in (e if isinstance(e, list) else [e])]


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("name,exp", CASES, ids=[f"{n}-{e['strategy']}" for n, e in CASES])
def test_conformance(name, exp, engine):
    program, _, _ = load_model(CONFORMANCE / name, {})
    got = summary(program, engine, exp["strategy"])
    assert got["states"] == exp["states"]
    assert got["transitions"] == exp["transitions"]
    assert got["kinds"] == sorted(exp["kinds"])
    assert (not exp["kinds"]) == (exp["verdict"] == "verified")
    for kind, trace in exp.get("traces", {}).items():
        assert got["traces"][kind] == trace
    if "cycle_start" in exp:
        v = next(v for v in got["violations"] if v["kind"] == "hot-cycle")
        assert v["cycle_start"] == exp["cycle_start"] and v["bthread"] == exp["bthread"]
