"""The runtime engine against the trusted kernel, the conformance monitor, and the verified-model record."""

import json
import random
import statistics
import time

import pytest
from helpers import CONFORMANCE, SMALL_NAV_MODEL, from_doc
from hypothesis import given, settings
from programs import lts_docs

from bpverify import BProgram, Event, assert_that, bthread, sync
from bpverify.check import CheckOptions, check_model
from bpverify.compiler import compile_program
from bpverify.errors import InvalidArgument
from bpverify.kernel import Kernel
from bpverify.models import load_model
from bpverify.runtime.engine import Engine, bits
from bpverify.runtime.mission import load_mission
from bpverify.runtime.monitor import Alarm, Monitor, UnverifiedModel, record_verified, require_verified, verified_record

CONFORMANCE_MODELS = sorted(p for p in CONFORMANCE.iterdir() if p.suffix == ".py" or p.name.endswith("fields.json"))


@pytest.fixture(scope="module")
def small_nav(tmp_path_factory):
    path = tmp_path_factory.mktemp("runtime") / "small_nav.py"
    path.write_text(SMALL_NAV_MODEL)
    return path


def assert_matches_kernel(program, runs: int, length: int, seed: int) -> int:
    """Random runs (mostly the runtime's choices and the world's events, sometimes any enabled event): in every
    state the engine's selectable set, choice and successors are the kernel's."""
    engine, kernel, rng = Engine(program), Kernel(program), random.Random(seed)
    checked = 0
    for _ in range(runs):
        state = engine.initial
        for _ in range(length):
            want = kernel.selectable(state, "priority")
            assert set(bits(engine.selectable(state))) == want
            assert set(bits(engine.enabled(state))) == kernel.enabled(state)
            choice = engine.choose(state)
            env = set(bits(engine.env_requested(state)))
            system = kernel.enabled(state) - env
            assert (choice is None) == (not system)
            if choice is not None:
                assert choice in want and choice not in env
            checked += 1
            enabled = sorted(kernel.enabled(state))
            if not enabled:
                break
            env_enabled = sorted(set(enabled) & env)
            if env_enabled and rng.random() < 0.7:
                e = rng.choice(env_enabled)  # the world acts
            elif choice is not None and rng.random() < 0.9:
                e = choice  # the runtime's pick
            else:
                e = rng.choice(enabled)  # anything the explorer explores under "all"
            nxt = engine.step(state, e)
            assert nxt == kernel.step(state, e)
            state = nxt
    return checked


@pytest.mark.parametrize("path", CONFORMANCE_MODELS, ids=[p.name for p in CONFORMANCE_MODELS])
def test_priority_choice_is_the_kernels_on_conformance_models(path):
    program, _, _ = load_model(path, {})
    assert assert_matches_kernel(program, runs=20, length=30, seed=1) > 0


def test_priority_choice_is_the_kernels_on_a_navigation_model(small_nav):
    program = load_mission(small_nav, {}).program
    assert assert_matches_kernel(program, runs=20, length=80, seed=2) > 200


@settings(max_examples=150, deadline=None)
@given(lts_docs())
def test_priority_choice_is_the_kernels_on_random_programs(doc):
    program = from_doc(doc)
    engine, kernel = Engine(program), Kernel(program)
    seen, todo = {engine.initial}, [engine.initial]
    while todo:  # every reachable state
        state = todo.pop()
        assert set(bits(engine.selectable(state))) == kernel.selectable(state, "priority")
        for e in kernel.enabled(state):
            nxt = engine.step(state, e)
            assert nxt == kernel.step(state, e)
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)


def test_costs_add_up_with_fsum_and_ties_go_to_the_smallest_event_string():
    a, b, c = Event("a"), Event("b"), Event("c")

    @bthread
    def chooser():
        yield sync(request=[a, b, c], cost={a: 1e16, b: 0.5, c: 0.5})

    @bthread
    def adder():
        yield sync(wait_for=[a, b, c], cost={a: 1.0})

    @bthread
    def third():
        yield sync(wait_for=[a, b, c], cost={a: -1e16})

    program = compile_program(BProgram([chooser(), adder(), third()], name="fsum"))
    engine, kernel = Engine(program), Kernel(program)
    s = engine.initial
    # a costs fsum(1e16, 1, -1e16) = 1 (left-to-right float addition would say 0): b and c tie at 0.5, b wins
    assert engine.total_cost(s, 0) == kernel.total_cost(s, 0) == 1.0
    assert program.events[engine.choose(s)] == "b"
    assert set(bits(engine.selectable(s))) == kernel.selectable(s, "priority")


def test_attribution_names_who_requests_and_who_blocks_each_requested_event():
    x, y, z = Event("x"), Event("y"), Event("z")

    @bthread
    def asker():
        yield sync(request=[x, y])
        yield sync(request=[z])

    @bthread
    def guard():
        yield sync(request=[y], block=[x, z])
        yield sync(wait_for=[z])

    @bthread
    def watcher():
        yield sync(wait_for=[x, y], block=[x])

    program = compile_program(BProgram([asker(), guard(), watcher()], name="who"))
    engine = Engine(program)
    s = engine.initial
    # written out by hand from the three b-threads above
    assert engine.attribution(s) == {"x": {"requested_by": ["asker"], "blocked_by": ["guard", "watcher"]},
                                     "y": {"requested_by": ["asker", "guard"], "blocked_by": []}}
    s = engine.step(s, program.events.index("y"))
    assert engine.attribution(s) == {"z": {"requested_by": ["asker"], "blocked_by": []}}


def test_random_strategy_takes_enabled_system_events_reproducibly(small_nav):
    program = load_mission(small_nav, {}).program
    kernel = Kernel(program)

    def run(seed):
        engine, trace = Engine(program, "random", seed), []
        state = engine.initial
        for _ in range(60):
            e = engine.choose(state)
            if e is None:
                env = sorted(bits(engine.allowed_env(state)))
                if not env:
                    break
                e = env[0]
            else:
                assert e in kernel.enabled(state) - set(bits(engine.env_requested(state)))
            assert set(bits(engine.selectable(state))) == kernel.enabled(state)
            trace.append(e)
            state = engine.step(state, e)
        return trace

    assert run(3) == run(3)
    assert len({tuple(run(s)) for s in range(6)}) > 1


def test_nothing_is_enabled_in_a_failed_state():
    x = Event("x")

    @bthread
    def fails():
        yield sync(request=x)
        assert_that(False, "boom")

    @bthread
    def other():
        while True:
            yield sync(request=Event("y"))

    program = compile_program(BProgram([fails(), other()], name="fail"))
    engine = Engine(program)
    state = engine.step(engine.initial, program.event_index()["x"])
    assert engine.failed(state) == ("fails", "boom")
    assert engine.enabled(state) == 0 and engine.choose(state) is None and engine.selectable(state) == 0
    assert "fails failed: boom" in engine.describe(state)


def test_engine_refuses_bad_arguments():
    with pytest.raises(InvalidArgument, match="strategy"):
        Engine(compile_program(BProgram([], name="empty")), strategy="greedy")
    with pytest.raises(InvalidArgument, match="CompiledProgram"):
        Engine("model.py")


def test_one_step_is_fast(small_nav):
    """select + advance, median over a flight-like run (measured ~8 us; generous bound for loaded CI)."""
    program = load_mission(small_nav, {}).program
    engine = Engine(program)
    state, times = engine.initial, []
    for _ in range(400):
        t0 = time.perf_counter()
        e = engine.choose(state)
        if e is not None:
            state = engine.step(state, e)
            times.append(time.perf_counter() - t0)
        env = sorted(bits(engine.allowed_env(state)))
        if env:
            state = engine.step(state, env[0])
        elif e is None:
            state = engine.initial
    assert statistics.median(times) < 100e-6


# -- the monitor ---------------------------------------------------------------------------------------------
def test_monitor_accepts_what_the_model_allows_and_names_what_broke(small_nav):
    program = load_mission(small_nav, {}).program
    engine = Engine(program)
    monitor = Monitor(engine)
    state = engine.step(engine.initial, engine.choose(engine.initial))  # takeoff
    state = engine.step(state, engine.choose(state))  # the round's tick
    # the patrol starts at the centre of (1,2) flying +x at 0.2 m/s; its 0.25 m body leaves (1,2) once the
    # centre passes x = 2.25 m, at 3.75 s: at the end of the first 2 s round it is still reported in (1,2)
    assert monitor.check(state, Event("obstacle", (0, (1, 2)))) is None
    assert monitor.check(state, Event("obstacle", (0, (2, 2)))) is not None
    alarm = monitor.check(state, Event("obstacle", (0, (1, 3))), time=2.0)
    assert isinstance(alarm, Alarm) and alarm.kind == "environment" and alarm.time == 2.0
    assert alarm.event == "obstacle(0,(1,3))" and alarm.state == state
    assert "obstacle(0,(1,2))" in alarm.message
    assert alarm.assumption.startswith("patrol(0) [")
    # an event outside the alphabet, and an event the model has no b-thread for
    assert monitor.check(state, "obstacle(0,(9,9))") is not None
    unknown = monitor.check(state, Event("operator", ("home",)))
    assert "no environment b-thread" in unknown.assumption
    assert monitor.check(state, "hover((1,1))") is not None  # system events are not the world's to report
    assert len(monitor.alarms) == 5


def test_navigation_alarm_sentences(small_nav):
    from bpverify.runtime.world import describe_event

    engine = Engine(load_mission(small_nav, {}).program)
    monitor = Monitor(engine, describe_event)
    state = engine.step(engine.initial, engine.choose(engine.initial))  # takeoff
    state = engine.step(state, engine.choose(state))  # the round's tick
    alarm = monitor.check(state, Event("obstacle", (0, (1, 3))))
    assert alarm.message == "obstacle 0 reported in (1,3), the model allows only (1,2)"
    alarm = monitor.check(state, Event("operator", ("home",)))
    assert "operator command 'home' is not allowed now" in alarm.message and "-p operator=true" in alarm.message


# -- the record of verified models -------------------------------------------------------------------------
def test_verified_record_round_trip_and_refusals(tmp_path, small_nav):
    record = tmp_path / ".bpverify" / "verified.json"
    program = load_mission(small_nav, {}).program
    with pytest.raises(UnverifiedModel, match="no check of this model is recorded"):
        require_verified(program, small_nav, record)
    result = check_model(small_nav, {}, CheckOptions())
    assert result.verdict == "verified"
    entry = record_verified(program, result.to_json(), record)
    assert entry["passed"] and entry["verdict"] == "verified" and entry["model"] == str(small_nav)
    assert entry["properties"] == ["deadlock", "liveness", "safety"]
    assert verified_record(program, record) == entry == require_verified(program, small_nav, record)
    data = json.loads(record.read_text())
    assert list(data) == [program.fingerprint()] and set(entry) >= {"model", "params", "verdict", "passed",
                                                                     "checked_at"}
    # other contents of the same model file: refused, naming the check that was made
    other = load_mission(small_nav, {"operator": True}).program
    with pytest.raises(UnverifiedModel, match="never checked"):
        require_verified(other, small_nav, record)
    # a failing (or partial) re-check withdraws the pass
    record_verified(program, {**result.to_json(), "verdict": "violation"}, record)
    with pytest.raises(UnverifiedModel, match="gave verdict 'violation'"):
        require_verified(program, small_nav, record)
    partial = {**result.to_json(), "passes": [{"strategy": "all", "properties": ["deadlock"]}]}
    record_verified(program, partial, record)
    with pytest.raises(UnverifiedModel, match="did not cover liveness, safety"):
        require_verified(program, small_nav, record)
    record.write_text("{not json")
    with pytest.raises(UnverifiedModel, match="not valid JSON"):
        verified_record(program, record)
    record_verified(program, result.to_json(), record)  # an unreadable record is replaced
    assert require_verified(program, small_nav, record)["passed"]
    with pytest.raises(InvalidArgument, match="result_json"):
        record_verified(program, {"model": "x"}, record)
