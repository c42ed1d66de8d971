"""The Python compiler: state identity, the alphabet fixed point, and every refusal of docs/COMPILER.md.

PYTEST_DONT_REWRITE: the b-threads below use plain `assert`, whose messages must stay as written.
"""

import itertools
import random

import pytest
from helpers import NEEDS_RESUME, summary

from bpverify import All, BProgram, CompileError, Event, EventSet, InvalidArgument, bthread, sync
from bpverify.compiler import compile_program
from bpverify.lts_json import program_from_json, program_to_json

A, B, C = Event("A"), Event("B"), Event("C")


def compiled(*bts, **kw):
    return compile_program(BProgram(list(bts), name="t"), **kw)


def test_event_strings():
    assert str(Event("uav", (0, 0))) == "uav(0,0)"
    assert str(Event("say", ("hi",))) == "say('hi')"
    assert str(Event("p", ((1, 2), "x"))) == "p((1,2),'x')"
    assert Event("a", (1,)) == Event("a", (1,)) and hash(Event("a", (1,))) == hash(Event("a", (1,)))
    with pytest.raises(InvalidArgument):
        Event("a", ([1],))


def test_names_of_bthreads():
    @bthread
    def stick(i):
        yield sync(request=A)

    @bthread(name="custom")
    def other():
        yield sync(request=A)

    assert stick(1).name == "stick(1)" and other().name == "custom"


def test_boundary_errors():
    with pytest.raises(InvalidArgument, match="EventSet"):
        sync(request=All)
    with pytest.raises(InvalidArgument, match="generator function"):
        @bthread
        def not_a_generator():
            return 1
    with pytest.raises(InvalidArgument, match="Events"):
        sync(request=["A"])


def test_dead_local_splits_but_del_does_not():
    @bthread
    def stale():
        while True:
            e = yield sync(request=[A, B])
            yield sync(request=C)
            if e == B:
                pass

    @bthread
    def clean():
        while True:
            e = yield sync(request=[A, B])
            yield sync(request=C)
            del e

    assert compiled(stale()).bthreads[0].n_states == 5  # (first yield: e unset, A, B) + second yield x2
    assert compiled(clean()).bthreads[0].n_states == 3


def test_yield_from_helpers():
    def step(e):
        yield sync(request=e)

    @bthread
    def composed():
        yield from step(A)
        yield from step(B)

    p = compiled(composed())
    assert p.bthreads[0].n_states == 3 and summary(p)["states"] == 3


def test_alphabet_fixed_point_through_event_sets():
    @bthread
    def chain():
        yield sync(request=A)

    @bthread
    def reactor():
        yield sync(wait_for=EventSet(lambda e: e.name == "A"))
        yield sync(request=B)

    @bthread
    def late():
        yield sync(wait_for=EventSet(lambda e: e.name == "B"))
        yield sync(request=C)

    p = compiled(chain(), reactor(), late())
    assert p.events == ("A", "B", "C")
    assert summary(p)["states"] == 4


def test_fail_states_by_line_and_message():
    @bthread
    def failing():
        e = yield sync(request=[A, B, C])
        assert e == A, "not A"

    b = compiled(failing()).bthreads[0]
    assert sorted(f for f in b.fail if f) == ["not A"]  # B and C reach one fail state
    assert b.n_states == 3


def _refusal(match, *bts):
    with pytest.raises(CompileError, match=match):
        compiled(*bts)


def test_refuses_identity_only_locals():
    @bthread
    def holds_object():
        token = object()
        yield sync(request=A)
        del token

    _refusal("local variable 'token'.*identity", holds_object())


def test_generator_iteration_is_hidden_state():
    def gen():
        yield A
        yield A

    @bthread
    def loops():
        for e in gen():
            yield sync(request=e)

    b = compiled(loops()).bthreads[0]  # e = A at both yields: the helper generator's position splits them
    assert b.n_states == 3 and b.fail == (None, None, None)


SHARED_LOG = []


def test_refuses_shared_mutable_state():
    @bthread
    def logger():
        while True:
            SHARED_LOG.append((yield sync(request=A)))

    _refusal("global SHARED_LOG changed", logger())


def test_refuses_randomness():
    @bthread
    def coin():
        for _ in range(40):  # every replay flips again: a difference shows up at once
            yield sync(request=A if random.random() < 0.5 else B)

    _refusal(r"b-thread coin \(.*test_compiler.py:\d+\) called Random.random, a source of nondeterminism", coin())


TICKETS = itertools.count()


def test_refuses_a_bthread_that_behaves_differently():
    @bthread
    def ticket():
        number = next(TICKETS)  # every run draws another number
        yield sync(request=Event("ticket", (number,)))

    _refusal("differently", ticket())


def test_refuses_over_state_limit():
    @bthread
    def counter():
        k = 0
        while True:
            yield sync(request=A)
            k += 1

    with pytest.raises(CompileError, match="more than 50 states"):
        compiled(counter(), max_bthread_states=50)


def test_errors_name_bthread_and_line():
    @bthread
    def divide():
        yield sync(request=A)
        1 / 0  # noqa: B018

    with pytest.raises(CompileError, match=r"divide .*test_compiler.py:\d+\) raised ZeroDivisionError"):
        compiled(divide())

    @bthread
    def yields_number():
        yield 42

    _refusal("yielded 42", yields_number())

    @bthread
    def bad_set():
        yield sync(request=A)
        yield sync(wait_for=EventSet(lambda e: e.data[5], "broken"))

    _refusal("wait_for EventSet broken raised IndexError.* on event A", bad_set())


def test_two_events_with_one_string():
    @bthread
    def confusing():
        yield sync(request=[Event("x", ("1",)), Event("x", (1,))])

    assert str(Event("x", ("1",))) != str(Event("x", (1,)))
    p = compiled(confusing())
    assert len(p.events) == 2

    class Weird:
        def __eq__(self, other):
            return isinstance(other, Weird)

        def __hash__(self):
            return 1

        def __repr__(self):
            return "1"

    @bthread
    def clash():
        yield sync(request=[Event("x", (Weird(),)), Event("x", (1,))])

    _refusal("both written 'x\\(1\\)'", clash())


def test_for_over_repeats_is_refined_not_refused():
    @bthread
    def script():
        for e in [A, B, A, B]:
            yield sync(request=e)

    assert compiled(script()).bthreads[0].n_states == 5


def test_predicates_closing_over_locals_keep_their_state():
    @bthread
    def window():
        limit = 1
        yield sync(wait_for=EventSet(lambda e: e.name == "tick" and e.data[0] < limit), request=Event("tick", (0,)))
        limit = 3
        yield sync(wait_for=EventSet(lambda e: e.name == "tick" and e.data[0] < limit))

    @bthread
    def clock():
        for k in range(1, 3):
            yield sync(request=Event("tick", (k,)))

    p = compiled(window(), clock())
    assert summary(p)["states"] == summary(program_from_json(program_to_json(p)))["states"]
    assert p.bthreads[0].n_states == 3


CLOSED = []


@NEEDS_RESUME
def test_no_finally_runs_in_helpers_while_compiling():
    def forever():
        try:
            while True:
                yield sync(request=A)
        finally:
            CLOSED.append("closed")  # would be a change of a global, refused, had the compiler closed a copy

    @bthread
    def delegating():
        yield from forever()

    assert compiled(delegating(), resume=True).bthreads[0].n_states == 1
    assert CLOSED == []  # copies are let go without running their finally code, the helper's included
    assert compiled(delegating(), resume=False).bthreads[0].n_states == 1  # replayed copies close at the end


TALLY = {"n": 0}


def _count():
    TALLY["n"] += 1


@NEEDS_RESUME
def test_a_change_of_shared_state_names_the_line_that_made_it():
    @bthread
    def counting():
        for _ in range(3):
            yield sync(request=A)
            _count()

    line = _count.__code__.co_firstlineno + 1
    for resume in (True, False):
        with pytest.raises(CompileError, match=rf"b-thread counting \(.*test_compiler.py:{line}\): global TALLY "
                                               r"\(read by _count\) changed"):
            compiled(counting(), resume=resume)


@NEEDS_RESUME
def test_without_a_c_compiler_the_compiler_replays(monkeypatch, tmp_path):
    """No compiler and no built extension: `load` gives None, the compiler replays, the tables are the same."""
    from bpverify import native as build
    from bpverify.compiler import native
    from bpverify.lts_json import program_to_json

    @bthread
    def two_counters():
        seen = {"a": 0}
        for _ in range(3):
            e = yield sync(request=[A, B])
            seen[e.name.lower()] = seen.get(e.name.lower(), 0) + 1
        assert seen.get("b", 0) < 3, "three Bs"

    want = program_to_json(compiled(two_counters(), resume=True))
    monkeypatch.setattr(build, "user_folders", lambda: [tmp_path])
    monkeypatch.setattr(build.shutil, "which", lambda _name: None)
    native.load.cache_clear()
    try:
        assert native.load() is None
        with pytest.raises(CompileError, match="needs the _resume extension"):
            compiled(two_counters(), resume=True)
        assert program_to_json(compiled(two_counters())) == want
    finally:
        native.load.cache_clear()


class _Tag:
    """Hashable by value, yet a plain object a copy has to rebuild."""

    def __init__(self, n):
        self.n = n

    def __eq__(self, other):
        return isinstance(other, _Tag) and other.n == self.n

    def __hash__(self):
        return hash(self.n)


@NEEDS_RESUME
def test_a_bthread_that_cannot_be_copied_exactly_is_replayed():
    from bpverify.compiler import CompileReport
    from bpverify.lts_json import program_to_json

    @bthread
    def tagged():
        tags = frozenset({_Tag(1), _Tag(2)})  # a frozenset of objects with attributes: not copied, replayed
        for k in range(3):
            e = yield sync(request=[A, B])
            tags = tags | {_Tag(10 + k)} if e == A else tags
        assert len(tags) < 5, "three As"

    report = CompileReport()
    resumed = compiled(tagged(), report=report)
    assert [line for line in report if "tagged: replayed, not resumed: a frozenset of mutable objects" in line]
    assert program_to_json(resumed) == program_to_json(compiled(tagged(), resume=False))
    assert summary(resumed)["kinds"] == ["assertion"]


@NEEDS_RESUME
def test_a_value_that_cannot_be_keyed_is_refused_naming_the_variable():
    import numpy as np

    @bthread
    def viewer():
        grid = np.zeros(4)
        window = grid[1:3]  # a view: writing through it changes grid, which a key by value would miss
        yield sync(request=A)
        window[0] = 1.0

    for resume in (True, False):
        with pytest.raises(CompileError, match=r"b-thread viewer \(.*test_compiler.py:\d+\): local variable "
                                               r"'window' holds a numpy array that is a view of another"):
            compiled(viewer(), resume=resume)


def _outside(e):
    return e == A


def test_functions_and_iterators_made_inside_are_refused_as_locals():
    @bthread
    def closure_local():
        n = 0

        def bump():
            nonlocal n
            n += 1
            return n

        while bump() < 3:
            yield sync(request=A)

    @bthread
    def iterator_local():
        it = iter([A, B])
        yield sync(request=next(it))
        yield sync(request=next(it))

    @bthread
    def function_from_outside():
        test = _outside  # a module-level function: a constant, not state
        e = yield sync(request=[A, B])
        assert test(e) or e == B

    _refusal(r"closure_local .*local variable 'bump' holds a function created inside the b-thread", closure_local())
    _refusal(r"iterator_local .*local variable 'it' holds a list_iterator created inside", iterator_local())
    assert compiled(function_from_outside()).bthreads[0].n_states == 2  # the yield, and done


def test_the_ctypes_frame_and_set_readers_agree_with_the_extension():
    """Without the C extension the compiler reads frames and set tables through ctypes: the same values."""
    from bpverify.compiler import frames, native

    r = native.load()
    if r is None:
        pytest.skip("the _resume extension cannot be built here")

    def gen(xs):
        total = 0
        for x in xs:
            total += yield x
        return total

    g = gen([1, 2, 3])
    next(g)
    g.send(5)
    state, lasti, values = r.slots(g)
    assert state == -1 and frames._slots_ctypes(g) == (state, lasti, values)
    assert values[:3] == ([1, 2, 3], 5, 2) and type(values[3]).__name__ == "list_iterator"  # locals, the loop
    for s in ({1, 2, 3}, set(range(50)) - set(range(0, 50, 3)), frozenset("abc"), set()):
        assert frames._set_layout_ctypes(s) == r.set_layout(s)
