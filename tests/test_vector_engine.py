"""The vector engine gives exactly the reference engine's results: counts, verdicts, traces, cycles, stops.

Cheap tests first: the conformance table, closed-form families, multi-word keys, limits; then the
hypothesis comparisons with the reference engine and the naive search; the two-process run last.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from helpers import CONFORMANCE, summary
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from programs import assert_like_naive, lts_docs, shuffled

from bpverify import native
from bpverify.explorer import ENGINES, Settings, StopReason, compiled, reference, vector, visited
from bpverify.kernel import Kernel
from bpverify.lts_json import program_from_json
from bpverify.models import load_model

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))
from philosophers import philosophers_json  # noqa: E402

EXPECTED = json.loads((CONFORMANCE / "expected.json").read_text())
CASES = [(name, exp) for name, e in EXPECTED.items() for exp in (e if isinstance(e, list) else [e])]
HYPOTHESIS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def outcome(ex) -> tuple:
    """Everything an exploration reports except timings and the memory estimate."""
    return (ex.states, ex.transitions, ex.stop, ex.depth, ex.strategy,
            tuple((v.kind, v.trace, v.message, v.bthread, v.cycle_start) for v in ex.violations))


KERNELS = (False, True) if compiled.load() else (False,)  # with a C compiler: both ways


def same_as_reference(program, s: Settings, processes: int = 1):
    """Run both engines (the vector engine with and without its compiled kernel), compare everything,
    re-check every counterexample with the kernel."""
    want = outcome(reference.explore(program, s))
    for fast in KERNELS if vector.COMPILED else (False,):
        vector.COMPILED, before = fast, vector.COMPILED
        try:
            got = vector.explore(program, s, processes=processes)
        finally:
            vector.COMPILED = before
        assert outcome(got) == want, f"compiled kernel: {fast}"
    kernel = Kernel(program)
    for v in got.violations:
        kernel.recheck(v, s.strategy)
    return got


def independent(n: int, hot: int | None = None, frozen: int = 0) -> dict:
    """n two-state b-threads flipping on their own events (2**n states), plus `frozen` two-state
    b-threads that never move; b-thread `hot` is hot in its second state."""
    events = [f"f{i:02}" for i in range(n)]
    threads = [{"name": f"bit{i}", "states": [{"request": [e], "next": {e: 1}},
                                              {"request": [e], "next": {e: 0}, "hot": i == hot}]}
               for i, e in enumerate(events)]
    still = [{}, {"wait_for": ["never"], "next": {"never": 0}}]
    threads += [{"name": f"still{k}", "initial": k % 2, "states": still} for k in range(frozen)]
    return {"format": "bpverify-lts/1", "name": f"independent-{n}", "events": events + ["never"],
            "bthreads": threads}


def test_registered():
    assert ENGINES["vector"] is vector.explore


@pytest.mark.parametrize("name,exp", CASES, ids=[f"{n}-{e['strategy']}" for n, e in CASES])
def test_conformance(name, exp):
    program, _, _ = load_model(CONFORMANCE / name, {})
    got = same_as_reference(program, Settings(strategy=exp["strategy"]))
    assert got.complete and got.engine == "vector"
    assert (got.states, got.transitions) == (exp["states"], exp["transitions"])
    assert sorted(v.kind for v in got.violations) == sorted(exp["kinds"])
    assert (not got.violations) == (exp["verdict"] == "verified")
    traces = {v.kind: [program.events[e] for e in v.trace] for v in got.violations}
    for kind, trace in exp.get("traces", {}).items():
        assert traces[kind] == trace
    if "cycle_start" in exp:
        v = next(v for v in got.violations if v.kind == "hot-cycle")
        assert (v.cycle_start, v.bthread) == (exp["cycle_start"], exp["bthread"])


@pytest.mark.parametrize("n", [1, 2, 5, 12])
def test_independent_bits(n):
    got = vector.explore(program_from_json(independent(n)), Settings())
    assert (got.states, got.transitions, got.violations, got.depth) == (2**n, n * 2**n, (), n)


@pytest.mark.parametrize("n", [3, 4, 6])
def test_philosophers(n):
    for hot in (False, True):
        got = same_as_reference(program_from_json(philosophers_json(n, hot)), Settings())
        assert got.states == 3**n - 1
        liveness = ["hot-cycle", "hot-terminal"] if hot else []
        assert [v.kind for v in got.violations] == ["deadlock"] + liveness


def test_multi_word_keys_small_reachable_part():
    """70 frozen two-state b-threads: the product exceeds 2**63, so keys take two words."""
    doc = independent(4, hot=3, frozen=70)
    bts = doc["bthreads"]
    doc["bthreads"] = bts[:2] + bts[4:40] + bts[2:4] + bts[40:]  # the moving ones in both key words
    program = program_from_json(doc)
    assert vector._Tables(program).width == 2
    got = same_as_reference(program, Settings())
    assert got.states == 16 and [v.kind for v in got.violations] == ["hot-cycle"]
    same_as_reference(program, Settings(strategy="priority"))


def test_multi_word_keys_limited_by_max_states():
    """70 independent bits (2**70 states) explored until max_states stops the search."""
    program = program_from_json(independent(70))
    assert vector._Tables(program).width == 2
    got = same_as_reference(program, Settings(max_states=3000))
    assert got.stop is StopReason.MAX_STATES and got.states == 1 + 70 + 70 * 69 // 2
    doc = independent(70)
    for i, t in enumerate(doc["bthreads"]):
        t["states"][i % 2]["cost"] = {f"f{i:02}": (i * 7 % 10) / 10}
    same_as_reference(program_from_json(doc), Settings(strategy="priority", max_states=300))


def test_max_states_is_level_atomic():
    program = program_from_json(independent(6))
    for limit in (0, 1, 7, 22, 63, 64):
        got = same_as_reference(program, Settings(max_states=limit))
        assert got.complete == (limit >= 64)


@pytest.mark.parametrize("fast", KERNELS)
def test_max_memory_gives_incomplete(monkeypatch, fast):
    monkeypatch.setattr(vector, "COMPILED", fast)
    program = program_from_json(philosophers_json(9))
    tiny = vector.explore(program, Settings(max_memory=1))
    assert tiny.stop is StopReason.MAX_MEMORY and not tiny.complete and tiny.transitions == 0
    full = vector.explore(program, Settings())
    some = vector.explore(program, Settings(max_memory=full.peak_bytes // 2))
    assert some.stop is StopReason.MAX_MEMORY and 1 < some.states < full.states
    assert some.peak_bytes <= full.peak_bytes // 2


def test_fail_fast_and_liveness_only():
    program = program_from_json(philosophers_json(4, hot=True))
    for props in (frozenset({"deadlock"}), frozenset({"liveness"}), frozenset({"safety", "liveness"})):
        same_as_reference(program, Settings(properties=props))
        same_as_reference(program, Settings(properties=props, fail_fast=True))


def test_priority_costs_tie_exactly():
    """0.1 + 0.2 + 0.3 is 0.6 under math.fsum but not in left-to-right floats: a tie, so `a` wins."""
    payers = [{"name": f"pay{k}", "states": [{"wait_for": ["a", "b"], "next": {"a": 0, "b": 0},
                                              "cost": {"a": c, "b": 0.6 if k == 0 else 0.0}}]}
              for k, c in enumerate((0.1, 0.2, 0.3))]
    chooser = {"name": "chooser",
               "states": [{"request": ["a", "b"], "next": {"a": 1, "b": 2}}, {}, {"fail": "took b"}]}
    doc = {"format": "bpverify-lts/1", "name": "tie", "events": ["a", "b"], "bthreads": [chooser] + payers}
    got = same_as_reference(program_from_json(doc), Settings(strategy="priority"))
    assert (got.states, got.violations) == (2, ())


@HYPOTHESIS
@given(lts_docs(max_threads=5, max_states=5), st.sampled_from(["all", "priority"]))
def test_random_programs_match_reference_and_naive_search(doc, strategy):
    program = program_from_json(doc)
    assert_like_naive(program, same_as_reference(program, Settings(strategy=strategy)), doc, strategy)


@HYPOTHESIS
@given(lts_docs(), st.integers(0, 2**16), st.sampled_from(["all", "priority"]), st.booleans(),
       st.sampled_from([None, 1, 2, 4, 9]), st.sampled_from(sorted(["deadlock", "safety", "liveness"])))
def test_random_programs_under_limits(doc, seed, strategy, fail_fast, max_states, prop):
    program = program_from_json(shuffled(doc, seed))
    for props in (frozenset({"deadlock", "safety", "liveness"}), frozenset({prop})):
        same_as_reference(program, Settings(strategy=strategy, properties=props, fail_fast=fail_fast,
                                            max_states=max_states))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lts_docs(max_threads=3), st.sampled_from(["all", "priority"]))
def test_random_programs_with_multi_word_keys(doc, strategy):
    """The same program padded with 64 frozen two-state b-threads (two key words) gives the same result."""
    padded = independent(0, frozen=64)
    padded["events"] = doc["events"] + ["never"]
    padded["bthreads"] = doc["bthreads"][:1] + padded["bthreads"] + doc["bthreads"][1:]
    a = vector.explore(program_from_json(doc), Settings(strategy=strategy))
    b = same_as_reference(program_from_json(padded), Settings(strategy=strategy))
    assert vector._Tables(program_from_json(padded)).width == 2
    assert (a.states, a.transitions, [v.kind for v in a.violations]) == \
        (b.states, b.transitions, [v.kind for v in b.violations])


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(lts_docs(max_threads=6, max_states=5), st.sampled_from(["all", "priority"]), st.booleans())
def test_random_programs_in_one_state_chunks(monkeypatch, doc, strategy, fork):
    """Every level split into one-state chunks (merged across chunks; forked when possible), visited runs
    merged geometrically however small."""
    monkeypatch.setattr(vector, "COMPILED", False)  # the arrays' own paths
    monkeypatch.setattr(visited, "SMALL_RUN", 1)
    monkeypatch.setattr(vector, "_CHUNK_BYTES", 1)
    monkeypatch.setattr(vector, "_MIN_CHUNK", 1)
    monkeypatch.setattr(vector, "_PARALLEL_MIN", 2)
    same_as_reference(program_from_json(doc), Settings(strategy=strategy),
                      processes=2 if fork and vector._can_fork() else 1)


@settings(max_examples=100, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(lts_docs(max_threads=5, max_states=5), st.sampled_from(["all", "priority"]))
def test_random_programs_with_division_keys_and_sorted_moves(monkeypatch, doc, strategy):
    """Mixed-radix keys (decoded by division) and moves looked up in sorted keys match the reference."""
    monkeypatch.setattr(vector, "COMPILED", False)  # the arrays' own paths
    monkeypatch.setattr(vector, "PACK_BITS", False)
    monkeypatch.setattr(vector, "DENSE_MOVES", -1)
    tables = vector._Tables(program_from_json(doc))
    assert not tables.packed and tables.slot_base is None
    same_as_reference(program_from_json(doc), Settings(strategy=strategy))


needs_kernel = pytest.mark.skipif(len(KERNELS) < 2, reason="the compiled kernel needs a C compiler")


@needs_kernel
@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(lts_docs(max_threads=5, max_states=5), st.integers(0, 8), st.integers(0, 40), st.integers(0, 30),
       st.booleans(), st.sampled_from([None, 3, 20]), st.sampled_from(["deadlock", "safety", "liveness"]),
       st.booleans())
def test_compiled_kernel_handing_levels_to_the_arrays(monkeypatch, doc, large, states, pause, fail_fast,
                                                      max_states, prop, chunks):
    """The compiled kernel returning every few transitions and handing the search to the arrays at any
    level or count, the arrays expanding with it (in one-state chunks shared with a forked child, when
    `chunks`), give the reference's results."""
    monkeypatch.setattr(vector, "LARGE_LEVEL", large)
    monkeypatch.setattr(vector, "KERNEL_STATES", states)
    monkeypatch.setattr(vector, "_PAUSE", pause)
    if chunks:
        monkeypatch.setattr(vector, "_CHUNK_BYTES", 1)
        monkeypatch.setattr(vector, "_MIN_CHUNK", 1)
        monkeypatch.setattr(vector, "_PARALLEL_MIN", 2)
    props = frozenset({prop, "deadlock", "safety"}) if prop != "liveness" else frozenset({"safety", "liveness"})
    same_as_reference(program_from_json(doc), Settings(properties=props, fail_fast=fail_fast,
                                                       max_states=max_states),
                      processes=2 if chunks and vector._can_fork() else 1)


@needs_kernel
@pytest.mark.skipif(not vector._can_fork(), reason="needs fork and two cores")
def test_compiled_expansion_of_large_levels_on_two_processes(monkeypatch):
    """Levels past LARGE_LEVEL expanded by the kernel in chunks, shared with a forked child: the same
    results as the arrays alone, on one process or two."""
    monkeypatch.setattr(vector, "LARGE_LEVEL", 100)
    monkeypatch.setattr(vector, "_CHUNK_BYTES", 1 << 16)
    monkeypatch.setattr(vector, "_PARALLEL_MIN", 2048)
    forks = []
    real_fork = vector.os.fork
    monkeypatch.setattr(vector.os, "fork", lambda: forks.append(1) or real_fork())
    program = program_from_json(philosophers_json(9))
    s = Settings(properties=frozenset({"deadlock", "safety"}))
    two = vector.explore(program, s, processes=2)
    assert forks and two.states == 3 ** 9 - 1
    assert outcome(vector.explore(program, s, processes=1)) == outcome(two)
    monkeypatch.setattr(vector, "COMPILED", False)
    assert outcome(vector.explore(program, s, processes=1)) == outcome(two)


@needs_kernel
def test_compiled_kernel_runs_small_levels(monkeypatch):
    """With the compiled kernel, small levels never reach the arrays, and the result is the arrays' own."""
    calls = []
    expand = vector._Run.expand
    monkeypatch.setattr(vector._Run, "expand", lambda self, *a: calls.append(1) or expand(self, *a))
    program = program_from_json(philosophers_json(8))
    got = vector.explore(program, Settings())
    assert not calls and got.states == 3 ** 8 - 1
    monkeypatch.setattr(vector, "COMPILED", False)
    assert outcome(vector.explore(program, Settings())) == outcome(got) and calls


def test_without_a_c_compiler_the_arrays_do_everything(monkeypatch, tmp_path):
    """No compiler and no built kernel: `load` gives None and the engine's results are unchanged."""
    program = program_from_json(philosophers_json(6))
    want = outcome(vector.explore(program, Settings()))
    monkeypatch.setattr(native, "user_folders", lambda: [tmp_path])
    monkeypatch.setattr(native.shutil, "which", lambda _name: None)
    compiled.load.cache_clear()
    try:
        assert compiled.load() is None
        assert outcome(vector.explore(program, Settings())) == want
    finally:
        compiled.load.cache_clear()


@needs_kernel
def test_the_kernel_builds_into_a_private_cache_only(monkeypatch, tmp_path):
    shared, own = tmp_path / "shared", tmp_path / "own"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)  # writable by others: never used
    monkeypatch.setattr(native, "user_folders", lambda: [shared, own])
    compiled.load.cache_clear()
    try:
        assert compiled.load() is not None
        assert not list(shared.iterdir()) and [p.suffix for p in own.iterdir()] == [".so"]
        assert own.stat().st_mode & 0o777 == 0o700
    finally:
        compiled.load.cache_clear()


@pytest.mark.skipif(not vector._can_fork(), reason="needs fork and two cores")
@pytest.mark.parametrize("strategy", ["all", "priority"])
def test_two_processes_give_identical_results(monkeypatch, strategy):
    """Small chunks and a low threshold, so that most levels are split between two processes."""
    monkeypatch.setattr(vector, "COMPILED", False)  # the arrays' own paths
    monkeypatch.setattr(vector, "_CHUNK_BYTES", 1 << 16)
    monkeypatch.setattr(vector, "_PARALLEL_MIN", 2048)
    forks = []
    real_fork = vector.os.fork
    monkeypatch.setattr(vector.os, "fork", lambda: forks.append(1) or real_fork())
    program = program_from_json(philosophers_json(9, hot=True))
    one = vector.explore(program, Settings(strategy=strategy), processes=1)
    assert not forks
    two = same_as_reference(program, Settings(strategy=strategy), processes=2)
    assert outcome(one) == outcome(two)
    assert forks or strategy == "priority"


def test_costs_of_single_state_bthreads_under_priority():
    """Regression: a one-state b-thread's costs were gathered with its local state as an array index."""
    doc = {"format": "bpverify-lts/1", "events": ["a", "b"], "bthreads": [
        {"name": "t1", "initial": 1, "states": [{}, {"request": ["a"], "next": {"a": 0}}]},
        {"name": "t2", "states": [{"request": ["b"], "next": {"b": 0}, "cost": {"b": 0.5}}]},
        {"name": "t3", "env": True, "states": [{"request": ["a", "b"], "next": {"a": 0, "b": 1}}, {}]}]}
    program = program_from_json(doc)
    assert summary(program, "vector", "priority") == summary(program, "reference", "priority")


@pytest.mark.skipif(not vector._can_fork(), reason="needs fork and two cores")
def test_a_failed_helper_process_changes_nothing(monkeypatch):
    """When the forked child cannot send its chunks back, the parent expands them itself."""
    monkeypatch.setattr(vector, "COMPILED", False)  # the arrays' own paths
    import pickle
    import types

    def broken(*_args, **_kwargs):
        raise MemoryError

    monkeypatch.setattr(vector, "_CHUNK_BYTES", 1 << 16)
    monkeypatch.setattr(vector, "_PARALLEL_MIN", 2048)
    here = []  # chunks this process expanded
    expand = vector._Run.expand
    monkeypatch.setattr(vector._Run, "expand", lambda self, *a: here.append(1) or expand(self, *a))
    program = program_from_json(philosophers_json(9))
    one = vector.explore(program, Settings(), processes=1)
    chunks = len(here)
    for _ in range(10):  # the child takes chunks from the back while the parent works: on a busy machine it
        here.clear()     # may get none in a run, which would make the check below empty
        assert outcome(vector.explore(program, Settings(), processes=2)) == outcome(one)
        if len(here) < chunks:  # the child did some
            break
    else:
        pytest.skip("the forked child never got a chunk in 10 runs: the machine is too busy")
    here.clear()
    monkeypatch.setattr(vector, "pickle", types.SimpleNamespace(dump=broken, loads=pickle.loads))
    assert outcome(vector.explore(program, Settings(), processes=2)) == outcome(one)
    assert len(here) == chunks  # the parent did the child's part again
