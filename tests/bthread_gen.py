"""Hypothesis strategies for finite b-programs written as Python source text, and a loader for such text.

The generated b-threads exercise what state identity must get right: dict insertion and set iteration order,
1 / 1.0 / True, lists vs tuples, aliasing, objects with and without `__eq__` (and a dataclass attribute set
outside its fields), EventSets over locals (closures and the default-argument idiom) changed after the
yield, try/finally, helpers, `yield from` helpers and lists of syncs, bounded loops and assertions that fail
on some paths. Every loop is bounded, so every path ends: the programs suit the oracle in `unfold.py`.
Nothing shared is changed and nothing nondeterministic is called, so a correct compiler never refuses them.
"""

from __future__ import annotations

import hashlib
import importlib.util
import sys
import tempfile
from pathlib import Path

from hypothesis import strategies as st

__all__ = ["HEADER", "load_source", "programs"]

HEADER = '''"""A generated b-program."""
import dataclasses

from bpverify import BProgram, Event, EventSet, bthread, sync

A, B, X = Event("a"), Event("b"), Event("x", (1,))
CODE = {A: 1, B: 9, X: 17}  # collide in a small set: its iteration order shows the insertion order
NUM = {A: 1, B: 1.0, X: True}


@dataclasses.dataclass
class Pt:
    v: int


class Val:
    """Equal by value, unhashable."""

    def __init__(self, k):
        self.k = k

    def __eq__(self, other):
        return isinstance(other, Val) and self.k == other.k


class Plain:
    """Compared by identity: only passed in from outside, and only read."""

    def __init__(self, limit):
        self.limit = limit

    def __repr__(self):
        return f"Plain({self.limit})"


CFG = Plain(2)


def bump(n, e):
    return n + CODE[e]


def note(lst, e):
    lst.append(e.name)


def steps(k, req):
    got = []
    for _ in range(k):
        got.append((yield sync(request=req)))
    return got[-1]
'''

EVENTS = ("A", "B", "X")
PRELUDE = ["e = A", "n = 0", "x = 0", "d = {}", "s = set()", "fs = frozenset()", "lst = []", "q = []",
           "seq = ()", "p = None", "v = None", "flag = [False]"]
# Event sets over locals: closures (the local becomes a cell) and the default-argument idiom.
EVENT_SETS = ["EventSet(lambda ev: ev.name in d)", "EventSet(lambda ev, w=lst: ev.name in w)",
              "EventSet(lambda ev: CODE[ev] in s)", "EventSet(lambda ev: n > 1 and ev == B)",
              "EventSet(lambda ev, k=n: k > 0 and ev == A)", "EventSet(lambda ev, f=flag: f[0] and ev != A)",
              "EventSet(lambda ev: ev.name in lst)"]
UPDATES = ["d[e.name] = n", "d.pop(e.name, None)\nd[e.name] = len(d)", "s.add(CODE[e])", "s.discard(CODE[e])",
           "fs = frozenset(s)", "lst.append(e.name)", "note(lst, e)", "lst = lst + [e.name]", "n = bump(n, e)",
           "n += 1", "x = NUM[e]", "seq = [n] if e == A else (n,)", "q = lst if e == A else list(lst)",
           "q.append('z')", "p = Pt(n)", "p = Pt(n)\nif e == B:\n    p.extra = n", "v = Val(n)",
           "flag[0] = not flag[0]", "d = {**d, 'a': 1} if e == A else {'a': 1, **d}"]
FINALLY = ["flag[0] = not flag[0]", "lst.append('f')", "n += 1"]  # runs on leaving the try, never while suspended
OBSERVATIONS = ["next(iter(d), '') == 'a'", "type(x) is float", "repr(x) == 'True'", "isinstance(seq, list)",
                "len(lst) > 1", "lst[-1:] == ['b']", "next(iter(s), 0) == 9", "list(fs)[:1] == [9]",
                "hasattr(p, 'extra')", "n % 2 == 0", "n > 10", "getattr(v, 'k', 0) > 1", "cfg.limit > n", "flag[0]",
                "e == A", "e == B", "len(lst) == 1"]


@st.composite
def _events(draw, min_size: int = 0, max_size: int = 2) -> str:
    names = draw(st.lists(st.sampled_from(EVENTS), min_size=min_size, max_size=max_size, unique=True))
    return "[" + ", ".join(names) + "]"


@st.composite
def _sync(draw) -> str:
    args = [f"request={draw(_events(min_size=draw(st.sampled_from([0, 1, 1, 1]))))}"]
    for key in ("wait_for", "block"):
        kind = draw(st.sampled_from(["none", "none", "list", "set"]))
        if kind == "list":
            args.append(f"{key}={draw(_events(1, 1))}")
        elif kind == "set":
            args.append(f"{key}={draw(st.sampled_from(EVENT_SETS))}")
    if draw(st.integers(0, 7)) == 0:
        args.append("hot=True")
    if draw(st.integers(0, 7)) == 0:
        args.append("cost={A: 1.0, B: 0.5}")
    return f"sync({', '.join(args)})"


def _indent(lines: list[str]) -> list[str]:
    return ["    " + line for text in lines for line in text.split("\n")]


@st.composite
def _block(draw, budget: int, nesting: int = 0) -> tuple[list[str], int]:
    """Statements whose longest path yields at most `budget` times: (lines, yields on the longest path)."""
    lines: list[str] = []
    used = 0
    for _ in range(draw(st.integers(1, 4))):
        kinds = ["update", "update", "assert"]
        if used < budget:
            kinds += ["sync"] * 4 + ["yield_from", "repeats"]
            if nesting < 2:
                kinds += ["if", "for", "while", "try"]
        kind = draw(st.sampled_from(kinds))
        if kind == "update":
            lines.append(draw(st.sampled_from(UPDATES)))
        elif kind == "assert":
            lines.append(f"assert not ({draw(st.sampled_from(OBSERVATIONS))}), 'saw {len(lines)}'")
        elif kind == "sync":
            lines.append(f"e = yield {draw(_sync())}")
            used += 1
        elif kind == "yield_from":
            if draw(st.booleans()):
                k = draw(st.integers(1, min(2, budget - used)))
                lines.append(f"e = yield from steps({k}, {draw(_events(1, 2))})")
            else:
                k = draw(st.integers(1, min(2, budget - used)))
                items = [f"sync(request={draw(st.sampled_from(EVENTS))})" for _ in range(k)]
                shape = draw(st.sampled_from(["[{}]", "({},)"]))
                lines.append("yield from " + shape.format(", ".join(items)))
            used += k
        elif kind == "repeats":  # a hidden iterator over repeated values
            k = draw(st.integers(1, min(3, budget - used)))
            lines += [f"for ev in {tuple(draw(st.sampled_from(EVENTS)) for _ in range(k))}:".replace("'", ""),
                      "    e = yield sync(request=ev)"]
            used += k
        elif kind == "if":
            cond = draw(st.sampled_from(OBSERVATIONS))
            then, a = draw(_block(budget - used, nesting + 1))
            other, b = draw(_block(budget - used, nesting + 1))
            if draw(st.integers(0, 3)) == 0:
                then, a = then + ["return"], a
            lines += [f"if {cond}:", *_indent(then), "else:", *_indent(other)]
            used += max(a, b)
        elif kind in ("for", "while"):
            k = draw(st.integers(1, 2))
            body, a = draw(_block((budget - used) // k, nesting + 1))
            if kind == "for":
                lines += [f"for i{nesting} in range({k}):", *_indent(body)]
            else:
                c = f"c{nesting}"
                lines += [f"{c} = 0", f"while {c} < {k}:", *_indent(body + [f"{c} += 1"])]
            used += k * a
        else:
            body, a = draw(_block(budget - used, nesting + 1))
            lines += ["try:", *_indent(body), "finally:", *_indent([draw(st.sampled_from(FINALLY))])]
            used += a
    return lines, used


@st.composite
def programs(draw, max_threads: int = 3, budget: int = 5) -> str:
    """The source text of a finite b-program (a module defining `model()`), 1 to `max_threads` b-threads."""
    parts = [HEADER]
    calls = []
    for t in range(draw(st.integers(1, max_threads))):
        body, used = draw(_block(draw(st.integers(1, budget))))
        if not used:
            body.append(f"e = yield {draw(_sync())}")
        deco = "@bthread(env=True)" if draw(st.integers(0, 4)) == 0 else "@bthread"
        parts.append(f"\n\n{deco}\ndef t{t}(cfg):\n" + "\n".join(_indent(PRELUDE + body)) + "\n")
        calls.append(f"t{t}(CFG)")
    parts.append(f"\n\ndef model():\n    return BProgram([{', '.join(calls)}], name='generated')\n")
    return "".join(parts)


_DIR: list[Path] = []


def load_source(text: str, stem: str = "prog"):
    """Import `text` as a module from a real file (so yields have source positions and linecache works)."""
    if not _DIR:
        _DIR.append(Path(tempfile.mkdtemp(prefix="bthread_gen_")))
    name = f"{stem}_{hashlib.sha1(text.encode()).hexdigest()[:12]}"
    path = _DIR[0] / f"{name}.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
