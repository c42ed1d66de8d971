"""The Ray engine (`--engine ray`) gives exactly the vector engine's results: counts, verdicts, traces,
cycles and stops, on the conformance programs, the shipped models and random programs (some also against
the naive search of programs.py, written apart from every engine).

One local Ray instance with two workers serves the whole module (about 5-8 s to start and stop here);
without Ray installed (the `distributed` extra) the module is skipped, except the test of the message
that says so.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from helpers import CONFORMANCE, ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from programs import assert_like_naive, lts_docs, shuffled

from bpverify.check import CheckOptions, passes_for
from bpverify.cli import main
from bpverify.errors import BPError
from bpverify.explorer import Settings, StopReason, distributed, vector
from bpverify.kernel import Kernel
from bpverify.lts_json import program_from_json
from bpverify.models import find_models, load_model

try:
    import ray  # noqa: F401
except ImportError:
    HAVE_RAY = False
else:
    HAVE_RAY = True
needs_ray = pytest.mark.skipif(not HAVE_RAY, reason="Ray is not installed (pip install 'bpverify[distributed]')")
sys.path.insert(0, str(ROOT / "benchmarks"))
from philosophers import philosophers_json  # noqa: E402

EXPECTED = json.loads((CONFORMANCE / "expected.json").read_text())
CASES = [(name, exp) for name, e in EXPECTED.items() for exp in (e if isinstance(e, list) else [e])]
# The shipped models whose every pass explores in a few seconds here (nav_crossing, nav_trap, nav_berlin and
# nav_scenario take 2-10 s each on Ray, one level at a time: docs/DISTRIBUTED.md has them).
MODELS = [p for p in find_models([str(ROOT / "models")])
          if p.stem not in ("nav_crossing", "nav_trap", "nav_berlin", "nav_scenario")]
RANDOM = settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def cluster():
    """Two workers on a private local Ray instance, stopped after the module."""
    started = distributed.connect(None, 2)
    yield
    if started:
        distributed.shutdown()


def outcome(ex) -> tuple:
    """Everything an exploration reports except timings and the memory estimate."""
    return (ex.states, ex.transitions, ex.stop, ex.depth, ex.strategy,
            tuple((v.kind, v.trace, v.message, v.bthread, v.cycle_start) for v in ex.violations))


def same_as_vector(program, s: Settings):
    """Both engines' outcomes, compared; every counterexample re-checked by the kernel."""
    got = distributed.explore(program, s)
    assert got.engine == "ray"
    assert outcome(got) == outcome(vector.explore(program, s))
    kernel = Kernel(program)
    for v in got.violations:
        kernel.recheck(v, s.strategy)
    return got


def test_without_ray_one_clear_line(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails
    with pytest.raises(BPError, match=r"needs Ray, which is not installed: pip install 'bpverify\[distributed\]'"):
        distributed.explore(program_from_json(EXPECTED_DOC), Settings())
    assert main(["check", str(CONFORMANCE / "finished.py"), "--engine", "ray"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bpverify[distributed]" in err


EXPECTED_DOC = {"format": "bpverify-lts/1", "name": "one", "events": ["a"],
                "bthreads": [{"name": "t", "states": [{"request": ["a"], "next": {"a": 0}}]}]}


@pytest.mark.parametrize("argv,says", [
    (["--address", "auto"], "--address needs --engine ray"),
    (["--workers", "2"], "--workers needs --engine ray"),
    (["--engine", "ray", "--address", "127.0.0.1:1"], "nothing answers at 127.0.0.1:1"),
])
@needs_ray
def test_bad_cluster_options(capsys, argv, says):
    assert main(["check", str(CONFORMANCE / "finished.py"), *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err


def test_owners_spread_keys():
    keys = np.arange(10_000, dtype=np.int64).reshape(-1, 1)
    counts = np.bincount(distributed.owners(keys, 3), minlength=3)
    assert counts.sum() == 10_000 and counts.min() > 3000
    wide = np.stack([keys[:, 0] % 7, keys[:, 0] // 7], axis=1)
    assert np.array_equal(distributed.owners(wide, 2), distributed.owners(wide.copy(), 2))


@needs_ray
@pytest.mark.parametrize("name,exp", CASES, ids=[f"{n}-{e['strategy']}" for n, e in CASES])
def test_conformance(cluster, name, exp):
    program, _, _ = load_model(CONFORMANCE / name, {})
    got = same_as_vector(program, Settings(strategy=exp["strategy"]))
    assert got.complete and (got.states, got.transitions) == (exp["states"], exp["transitions"])
    assert sorted(v.kind for v in got.violations) == sorted(exp["kinds"])
    traces = {v.kind: [program.events[e] for e in v.trace] for v in got.violations}
    for kind, trace in exp.get("traces", {}).items():
        assert traces[kind] == trace


@needs_ray
@pytest.mark.parametrize("path", MODELS, ids=[p.stem for p in MODELS])
def test_shipped_models(cluster, path):
    program, _, _ = load_model(path, {})
    for strategy, props in passes_for(program, CheckOptions()):
        same_as_vector(program, Settings(strategy, props))


@needs_ray
def test_limits_and_properties(cluster):
    program = program_from_json(philosophers_json(4, True))  # a deadlock, a hot cycle, a hot terminal state
    for limit in (1, 7, 60, 79, 80):  # 80 states
        got = same_as_vector(program, Settings(max_states=limit))
        assert got.complete == (limit == 80) and got.states <= limit
    for props in (frozenset({"deadlock"}), frozenset({"liveness"}), frozenset({"safety", "liveness"})):
        same_as_vector(program, Settings(properties=props, fail_fast=True))
    tiny = distributed.explore(program, Settings(max_memory=1))
    assert tiny.stop is StopReason.MAX_MEMORY and tiny.transitions == 0
    with pytest.raises(BPError, match="symmetry"):
        distributed.explore(program, Settings(symmetry=object()))


@needs_ray
def test_time_limit_inside_a_level(cluster):
    """Out of time before the first level's results: incomplete, and the busy workers are replaced."""
    program = program_from_json(philosophers_json(9))
    got = distributed.explore(program, Settings(max_seconds=0.0))
    assert got.stop is StopReason.MAX_SECONDS and got.states == 1 and not got.complete
    same_as_vector(program, Settings(properties=frozenset({"deadlock"})))
    assert distributed.workers() == 2


@needs_ray
def test_multi_word_keys(cluster):
    """70 independent bits: two key words, stopped by max_states; with costs under priority."""
    events = [f"f{i:02}" for i in range(70)]
    doc = {"format": "bpverify-lts/1", "name": "bits", "events": events, "bthreads": [
        {"name": f"bit{i}", "states": [{"request": [e], "next": {e: 1}, "cost": {e: (i * 7 % 10) / 10}},
                                       {"request": [e], "next": {e: 0}, "hot": i == 3}]}
        for i, e in enumerate(events)]}
    program = program_from_json(doc)
    assert vector.tables(program).width == 2
    got = same_as_vector(program, Settings(max_states=3000))
    assert got.stop is StopReason.MAX_STATES and got.states == 1 + 70 + 70 * 69 // 2
    same_as_vector(program, Settings(strategy="priority", max_states=300))


@needs_ray
@RANDOM
@given(lts_docs(max_threads=5, max_states=5), st.sampled_from(["all", "priority"]))
def test_random_programs_match_vector_and_naive_search(cluster, doc, strategy):
    program = program_from_json(doc)
    assert_like_naive(program, same_as_vector(program, Settings(strategy=strategy)), doc, strategy)


@needs_ray
@RANDOM
@given(lts_docs(), st.integers(0, 2**16), st.sampled_from(["all", "priority"]), st.booleans(),
       st.sampled_from([None, 1, 2, 4, 9]), st.sampled_from(["deadlock", "safety", "liveness"]))
def test_random_programs_under_limits(cluster, doc, seed, strategy, fail_fast, max_states, prop):
    program = program_from_json(shuffled(doc, seed))
    same_as_vector(program, Settings(strategy=strategy, properties=frozenset({prop}), fail_fast=fail_fast,
                                     max_states=max_states))


@needs_ray
def test_cli_json_matches_vector(cluster, capsys):
    """`bpverify check --engine ray` prints the vector engine's results (an initialised Ray stays up)."""
    models = [str(CONFORMANCE / "deadlock_and_fail.py"), str(CONFORMANCE / "hot_self_loop.py")]
    runs = []
    for engine in ("vector", "ray"):
        code = main(["check", *models, "--format", "json", "--engine", engine])
        runs.append((code, json.loads(capsys.readouterr().out)["results"]))
    keep = ("verdict", "complete", "states", "transitions", "violations")
    assert [(c, [{k: r[k] for k in keep} for r in rs]) for c, rs in runs][0] == \
        [(c, [{k: r[k] for k in keep} for r in rs]) for c, rs in runs][1]
    assert runs[1][1][0]["passes"][0]["engine"] == "ray"
    assert distributed.workers() == 2


@needs_ray
def test_experiment_on_ray_tasks_gives_the_local_rows(cluster):
    """`bpverify experiment --engine ray`: the scenarios as Ray tasks, the same rows as one local process."""
    from bpverify.runtime.experiment import SCENARIO_MODEL, run_experiment, strip_timing
    from bpverify.runtime.mission import MissionConfig

    small = {"dims": 2, "size": 10, "movers": 1}
    rows = [run_experiment(SCENARIO_MODEL, 3, seed=4, jobs=1, config=MissionConfig(position_noise=0.1),
                           params=small, engine=engine)[0] for engine in ("local", "ray")]
    assert strip_timing(rows[0]) == strip_timing(rows[1]) and len(rows[0]) == 6
