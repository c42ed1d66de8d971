"""Hand-made programs for corners the generated ones may miss: a `with` block, an `except` handler and a
loop over a helper generator held across yields, loops over a tuple, a list and a range, nested `yield
from`, sets after deletions, aliased lists, objects with slots and numpy arrays mutated between yields.
Each is compared, in both compile modes, with the unfolding oracle (unfold.py), and its violation found.

PYTEST_DONT_REWRITE: the b-threads use plain `assert`, whose messages must stay as written.
"""

import re

import numpy as np
import pytest
from helpers import MODES, summary
from unfold import unfold_program

from bpverify import BProgram, Event, InvalidArgument, bthread, sync
from bpverify.compiler import CompileReport, compile_program
from bpverify.lts_json import program_to_json

A, B, C = Event("A"), Event("B"), Event("C")


class Box:
    def __init__(self):
        self.entered = 0
        self.log = []

    def __enter__(self):
        self.entered += 1
        return self

    def __exit__(self, *exc):
        self.log.append("exit")
        return False

    def __eq__(self, other):
        return isinstance(other, Box) and (self.entered, self.log) == (other.entered, other.log)


@bthread
def with_across_yield():
    box = Box()
    with box as b:
        e = yield sync(request=[A, B])
        b.log.append(e.name)
        yield sync(request=C)
    assert box.log != ["A", "exit"], "A then exit"


@bthread
def except_across_yield():
    try:
        raise ValueError("x")
    except ValueError as err:
        e = yield sync(request=[A, B])
        msg = str(err) + e.name
    assert msg != "xB", "B inside the handler"


@bthread
def set_deletions():
    s = set(range(20))
    for k in range(5, 20):
        s.discard(k)
    e = yield sync(request=[A, B])
    s.add(8 if e == A else 6)
    order = list(s)
    yield sync(request=Event("order", (tuple(order),)))


class Slot:
    __slots__ = ("v",)

    def __init__(self, v):
        self.v = v

    def __eq__(self, other):
        return isinstance(other, Slot) and other.v == self.v


@bthread
def slots_mutated():
    s = Slot(0)
    for _ in range(3):
        e = yield sync(request=[A, B])
        s.v += 1 if e == A else 2
    assert s.v != 5, "five"


@bthread
def array_mutated():
    a = np.zeros(2)
    for _ in range(2):
        e = yield sync(request=[A, B])
        a[0 if e == A else 1] += 1
    assert not (a[0] == 1 and a[1] == 1), "one each"


def inner2():
    e = yield sync(request=[A, B])
    return e.name


def inner1():
    x = yield from inner2()
    y = yield from inner2()
    return x + y


@bthread
def nested_yield_from():
    s = yield from inner1()
    assert s != "BA", "B then A"


def ticks():
    yield 1
    yield 1
    yield 2


@bthread
def for_over_generator():
    total = 0
    for t in ticks():
        e = yield sync(request=[A, B] if t == 1 else [C])
        total += t if e != B else 0
    assert total != 3, "three"


@bthread
def lists_aliasing():
    a = [0]
    b = a if True else None
    c = [0]
    e = yield sync(request=[A, B])
    (b if e == A else c).append(1)
    assert len(a) == 1, "through the alias"


@bthread
def for_over_sequences():
    seen = []
    for x in (1, 2):
        for y in [A, B]:
            for s in (sync(request=[y, C]), sync(request=[y, C], cost={y: 1.0})):  # syncs deepcopy cannot copy
                e = yield s
                seen.append((x, s.cost == {}, e == C))
    assert seen[:2] != [(1, True, True), (1, False, True)], "C twice first"


PROGRAMS = {"with_across_yield": (with_across_yield, "A then exit"),
            "except_across_yield": (except_across_yield, "B inside the handler"),
            "set_deletions": (set_deletions, None),
            "slots_mutated": (slots_mutated, "five"),
            "array_mutated": (array_mutated, "one each"),
            "nested_yield_from": (nested_yield_from, "B then A"),
            "for_over_generator": (for_over_generator, "three"),
            "lists_aliasing": (lists_aliasing, "through the alias"),
            "for_over_sequences": (for_over_sequences, "C twice first")}


def _tables(doc: dict) -> list:
    return [[{k: v for k, v in s.items() if k != "label"} for s in b["states"]] for b in doc["bthreads"]]


@MODES
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_corner_matches_the_oracle(name, resume):
    make, message = PROGRAMS[name]
    program = BProgram([make()], name=name)
    doc, _ = unfold_program(BProgram([make()], name=name))
    compiled = compile_program(program, resume=resume)
    assert _tables(program_to_json(compiled)) == _tables(doc)
    failures = [v["message"] for v in summary(compiled)["violations"] if v["kind"] == "assertion"]
    assert failures == ([message] if message else [])


def test_loops_over_sequences_resume():
    """A loop over a tuple, list or range held across a yield is copied, not replayed."""
    report = CompileReport()
    compile_program(BProgram([for_over_sequences()], name="loops"), resume=True, report=report)
    assert report == []


@pytest.mark.parametrize("source, says", [
    ("def t():\n    return 1", "has no yield"),
    ("async def t():\n    yield 1", "is an `async def`"),
    ("async def t():\n    return 1", "is an `async def`"),
])
def test_bthread_refuses_what_is_not_a_generator_function(source, says):
    scope: dict = {}
    exec(source, scope)  # noqa: S102 - the function under test
    with pytest.raises(InvalidArgument, match=re.escape(says)):
        bthread(scope["t"])
