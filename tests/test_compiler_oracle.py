"""The compiler, in both modes, against the independent oracle of unfold.py on generated b-programs; and the
oracle itself against the pinned results of the conformance programs (helpers.CONFORMANCE)."""

import functools
import importlib.util
import json

import pytest
from bthread_gen import load_source, programs
from helpers import CONFORMANCE, MODES, summary
from hypothesis import HealthCheck, assume, given, settings
from programs import naive_explore
from unfold import TooBig, unfold_program

from bpverify.compiler import compile_program
from bpverify.errors import CompileError
from bpverify.explorer import ENGINES
from bpverify.lts_json import program_to_json

EXPECTED = json.loads((CONFORMANCE / "expected.json").read_text())
CASES = [(name, exp) for name, e in EXPECTED.items() if name.endswith(".py")
         for exp in (e if isinstance(e, list) else [e])]


def tables(doc: dict) -> dict:
    """What the oracle and the compiler must agree on: events and b-threads (state labels are free text)."""
    return {"events": doc["events"],
            "bthreads": [{"name": b["name"], "initial": b.get("initial", 0), "env": b.get("env", False),
                          "states": [{k: v for k, v in s.items() if k != "label"} for s in b["states"]]}
                         for b in doc["bthreads"]]}


def conformance_model(name: str):
    spec = importlib.util.spec_from_file_location(f"conformance_{name[:-3]}", CONFORMANCE / name)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.model()


@pytest.mark.parametrize("name,exp", CASES, ids=[f"{n}-{e['strategy']}" for n, e in CASES])
def test_oracle_reproduces_conformance(name, exp):
    doc, _ = unfold_program(conformance_model(name), depth=16)  # two of them loop forever: cut and check
    got = naive_explore(doc, exp["strategy"])
    assert (got["states"], got["transitions"], got["kinds"]) == (exp["states"], exp["transitions"],
                                                                  sorted(exp["kinds"]))
    for kind, trace in exp.get("traces", {}).items():
        if kind != "hot-cycle":  # the naive search finds hot cycles without a trace
            assert got["traces"][kind] == trace


@MODES
@pytest.mark.parametrize("name", sorted({n for n, _ in CASES}))
def test_compiler_matches_oracle_on_conformance(name, resume):
    doc, _ = unfold_program(conformance_model(name), depth=16)
    assert tables(program_to_json(compile_program(conformance_model(name), resume=resume))) == tables(doc)


@functools.cache
def oracle(text: str):
    """The module, the oracle's document and counts, and the naive exploration of that document."""
    module = load_source(text, "gen")
    try:
        doc, counts = unfold_program(module.model(), max_nodes=1500)
    except TooBig:
        return None
    return module, doc, counts, naive_explore(doc)


@MODES
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(text=programs())
def test_compiler_matches_oracle(text, resume):
    known = oracle(text)
    assume(known is not None)
    module, doc, counts, want = known
    compiled = compile_program(module.model(), resume=resume)
    got = program_to_json(compiled)
    assert tables(got) == tables(doc)
    assert {b["name"]: len(b["states"]) for b in got["bthreads"]} == counts
    for engine in sorted(ENGINES):
        s = summary(compiled, engine)
        assert (s["states"], s["transitions"], s["kinds"]) == (want["states"], want["transitions"], want["kinds"])
        assert s["traces"] == want["traces"]  # finite programs: no hot cycle


CLOSURE_HEAD = '''
from bpverify import BProgram, Event, bthread, sync

A, B, C = Event("A"), Event("B"), Event("C")
'''
CLOSURES = {  # a closure's cell that one branch rebinds (or not) and the other reads
    "nonlocal-sibling": '''
def pair():
    x = (0,)
    def get():
        return x
    def put(v):
        nonlocal x
        x = v
    return get, put
''',
}
_SIBLING = CLOSURES["nonlocal-sibling"]
CLOSURES["nonlocal-deleted-and-rebound"] = _SIBLING.replace("nonlocal x\n", "nonlocal x\n        del x\n")
CLOSURES["never-rebound"] = _SIBLING.replace("nonlocal x\n        x = v", "return v")
CLOSURE_BODY = '''

@bthread
def t():
    fns = pair()
    e = yield sync(request=[A, B])
    if e == A:
        fns[1]((1,))
    del e
    e2 = yield sync(request=C if fns[0]() == (1,) else B)
    assert e2 != B, "B twice"


def model():
    return BProgram([t()])
'''


@MODES
@pytest.mark.parametrize("case", sorted(CLOSURES))
def test_a_closure_cell_one_branch_rebinds_is_state_of_that_branch_only(case, resume):
    """Closures made by a helper share a cell; the A branch rebinds it through a sibling's ``nonlocal``, and
    the B branch reads it. Shared between the two states as if it were immutable, the B branch would see A's
    value (a false "verified": the table once sent B to the state that requests C). The oracle: the unfolded
    execution tree of fresh replays (its partition keeps functions by identity, so where nothing is rebound
    it keeps the two branches apart and only the verdicts can be compared)."""
    module = load_source(CLOSURE_HEAD + CLOSURES[case] + CLOSURE_BODY, f"closure_{case.replace('-', '_')}")
    doc, _ = unfold_program(module.model(), max_nodes=200)
    got = program_to_json(compile_program(module.model(), resume=resume))
    want = naive_explore(doc)
    assert naive_explore(got)["kinds"] == want["kinds"] == ["assertion"]
    assert naive_explore(got)["traces"]["assertion"] == want["traces"]["assertion"]
    if case != "never-rebound":
        assert tables(got) == tables(doc)


@MODES
def test_a_closure_cell_set_directly_while_compiling_is_refused(resume):
    """No code of the closure's family stores to its cell, so resuming shares it between states; a branch that
    sets the cell's `cell_contents` all the same is caught when the compile ends, naming the closure.
    Replaying, the two runs of a step key the closure differently (one judged it before the change): refused
    too, as nondeterministic. Either way no verdict is given."""
    text = CLOSURE_HEAD + CLOSURES["never-rebound"].replace("        return v\n", "        get.__closure__[0]"
                                                           ".cell_contents = v\n") + CLOSURE_BODY
    module = load_source(text, "closure_cell_contents")
    why = r"pair\.<locals>\.get .*a cell of this closure was rebound" if resume else r"behaves differently"
    with pytest.raises(CompileError, match=why):
        compile_program(module.model(), resume=resume)
