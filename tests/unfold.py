"""An independent oracle: the semantics of docs/SEMANTICS.md applied to the unfolded execution tree of a b-program.

Written apart from bpverify's compiler and freeze code. Every node of a b-thread's tree is an event prefix,
and its outcome is found by driving a brand-new generator along the prefix (no generator is ever resumed
past the node it was made for, and none is closed while the oracle runs, so no `finally` runs early). A node
is suspended at a `Sync`, done, or failed. EventSets are evaluated on the alphabet right at the yield. The
alphabet is the least fixed point (unfold with the events known so far, add what is requested, repeat). The
reported states are the classes of the coarsest partition of the tree that refines the by-value label (yield
positions and frozen locals, docs/SEMANTICS.md) and is consistent with the future (Moore refinement),
numbered breadth-first with events in string order.

`unfold_program(program)` needs a finite program (`OracleError` beyond a node budget). With `depth=D` the
trees are cut at depth D and each b-thread is assumed to have at most D // 2 states (exact for small cyclic
b-threads, checked as far as the cut allows).
"""

from __future__ import annotations

import gc
import inspect
import math
import struct
import sys
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from bpverify import BProgram, Event, EventSet, Sync

__all__ = ["OracleError", "TooBig", "freeze", "unfold_program"]

MAX_NODES = 20_000
MAX_DEPTH = 64


class OracleError(Exception):
    """The program is outside what the oracle handles (too big, nondeterministic, or it raised)."""


class TooBig(OracleError):
    """The trees need more nodes than the budget (or are deeper than the cut allows)."""


# -- freezing by value ---------------------------------------------------------------------------------------
class _Tagged:
    """A frozen value that equals only frozen values of its own tag (events, NaNs, objects)."""

    __slots__ = ("tag", "value")

    def __init__(self, tag: str, value: Any):
        self.tag, self.value = tag, value

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, _Tagged) or other.tag != self.tag:
            return False
        if self.tag == "id":
            return self.value is other.value
        return bool(self.value == other.value)

    def __hash__(self) -> int:
        if self.tag == "id":
            return id(self.value)
        if self.tag == "eq":  # by the class's own __eq__, hashable or not
            return hash(type(self.value).__qualname__)
        return hash((self.tag, self.value))

    def __repr__(self) -> str:
        return f"<{self.tag} {self.value!r}>"


def _order(x: Any) -> tuple:
    """A total order on frozen dict keys that equal keys share (numbers by value)."""
    if isinstance(x, (int, float)):
        return (0, x)
    if isinstance(x, (str, bytes)):
        return (1, type(x).__name__, x)
    if isinstance(x, tuple):
        return (2, tuple(map(_order, x)))
    return (3, type(x).__qualname__, repr(x))


def freeze(v: Any) -> Any:
    """The by-value form of `v` (state identity): list → tuple, dict → sorted items, set → frozenset, events
    by string, floats by value with a NaN equal to a NaN of the same bits, objects by their class's `__eq__`
    or else by identity."""
    if isinstance(v, float) and math.isnan(v):
        return _Tagged("nan", struct.pack("<d", v))
    if v is None or isinstance(v, (bool, int, float, complex, str, bytes, range)):
        return v
    if isinstance(v, Event):
        return _Tagged("event", str(v))
    if isinstance(v, (list, tuple)):
        return tuple(map(freeze, v))
    if isinstance(v, dict):
        return tuple(sorted(((freeze(k), freeze(x)) for k, x in v.items()), key=lambda kv: _order(kv[0])))
    if isinstance(v, (set, frozenset)):
        return frozenset(map(freeze, v))
    if type(v).__eq__ is not object.__eq__:
        return _Tagged("eq", v)
    return _Tagged("id", v)


# -- one node: a fresh replay ------------------------------------------------------------------------------
@dataclass
class _Node:
    depth: int
    label: tuple
    events: dict[str, Event] = field(default_factory=dict)  # the events it moves on
    sync: dict | None = None  # the evaluated sync statement (strings), None when done or failed
    fail: str | None = None
    children: list[tuple[str, int]] = field(default_factory=list)


def _key(gen) -> tuple:
    """Positions (file, line, column) and frozen locals of every frame down the `yield from` chain."""
    chain = []
    while inspect.isgenerator(gen) and gen.gi_frame is not None:
        frame = gen.gi_frame
        code = frame.f_code
        line, _, col, _ = list(code.co_positions())[frame.f_lasti // 2]
        local = sorted(((n, freeze(v)) for n, v in frame.f_locals.items() if n not in code.co_freevars),
                       key=lambda nv: nv[0])
        chain.append((code.co_filename, line, col, tuple(local)))
        gen = gen.gi_yieldfrom
    return tuple(chain)


def _members(spec, what: str, s: Any, alphabet: dict[str, Event]) -> frozenset[str]:
    if not isinstance(s, EventSet):
        names = {str(e) for e in s}
        return frozenset(n for n in alphabet if n in names)
    out = set()
    for n, e in alphabet.items():
        try:
            if e in s:
                out.add(n)
        except Exception as exc:  # noqa: BLE001 - the program's error, reported as the oracle's
            raise OracleError(f"{spec.name}: {what} EventSet {s.name} raised {exc!r} on {n}") from None
    return frozenset(out)


def _sent(gen, e: Event) -> Event | None:
    """What to send for `e`: None when the innermost `yield from` delegates to a plain iterator (a list of
    syncs), which cannot receive a value; the event otherwise."""
    while inspect.isgenerator(gen) and gen.gi_yieldfrom is not None:
        gen = gen.gi_yieldfrom
    return e if inspect.isgenerator(gen) or hasattr(gen, "send") else None


def _replay(spec, prefix: tuple[Event, ...], alphabet: dict[str, Event], keep: list) -> tuple:
    """('sync', key, y, evaluated) | ('done',) | ('fail', line, message) of a fresh generator after `prefix`."""
    code = getattr(spec.func, "__wrapped__", spec.func).__code__
    gen = spec.instantiate()
    keep.append(gen)
    step = 0
    try:
        y = next(gen)
        for step, e in enumerate(prefix, 1):  # noqa: B007 - read after the loop
            y = gen.send(_sent(gen, e))
    except StopIteration:
        if step < len(prefix):
            raise OracleError(f"{spec.name}: returned early replaying {list(map(str, prefix))}") from None
        return ("done",)
    except AssertionError as exc:
        if step < len(prefix):
            raise OracleError(f"{spec.name}: failed early replaying {list(map(str, prefix))}") from None
        line, tb = code.co_firstlineno, exc.__traceback__
        while tb is not None:
            if tb.tb_frame.f_code is code:
                line = tb.tb_lineno
            tb = tb.tb_next
        return ("fail", line, str(exc) or "assertion failed")
    except Exception as exc:  # noqa: BLE001
        raise OracleError(f"{spec.name}: raised {exc!r} after {list(map(str, prefix))}") from None
    if not isinstance(y, Sync):
        raise OracleError(f"{spec.name}: yielded {y!r}")
    key = _key(gen)  # before anything else runs
    evaluated = {"request": frozenset(map(str, y.request)),
                 "wait_for": _members(spec, "wait_for", y.wait_for, alphabet),
                 "block": _members(spec, "block", y.block, alphabet), "hot": y.hot,
                 "cost": {str(e): c for e, c in y.cost.items() if c != 0 and str(e) in alphabet}}
    return ("sync", key, y, evaluated)


def _unfold(spec, alphabet: dict[str, Event], depth: int, keep: list, budget: list[int]) -> list[_Node]:
    """The execution tree, nodes in breadth-first order (events in string order); cut below `depth`."""
    nodes: list[_Node] = []
    queue: deque[tuple[tuple[Event, ...], int | None, str | None]] = deque([((), None, None)])
    while queue:
        prefix, parent, via = queue.popleft()
        budget[0] -= 1
        if budget[0] < 0:
            raise TooBig("more tree nodes than the budget: the program is too big (or infinite)")
        out = _replay(spec, prefix, alphabet, keep)
        if out[0] == "sync":
            _, key, y, ev = out
            label = (key, ev["request"], ev["wait_for"], ev["block"], ev["hot"], frozenset(ev["cost"].items()))
            node = _Node(len(prefix), label, sync=ev)
            node.events = {str(e): e for e in y.request}
            for n in ev["wait_for"]:
                node.events.setdefault(n, alphabet[n])
        else:
            node = _Node(len(prefix), out, fail=out[2] if out[0] == "fail" else None)
        if parent is not None:
            nodes[parent].children.append((via, len(nodes)))
        nodes.append(node)
        if len(prefix) < depth:
            for n in sorted(node.events):
                queue.append((prefix + (node.events[n],), len(nodes) - 1, n))
    return nodes


def _quotient(nodes: list[_Node], rounds: int) -> tuple[list[int], list[int]]:
    """Moore refinement for `rounds` rounds (class per node, -1 where the cut leaves it unknown), and the
    representative node of each class in breadth-first order."""
    ids: dict[Any, int] = {}
    known = [ids.setdefault(n.label, len(ids)) for n in nodes]
    for _ in range(rounds):
        ids = {}
        known = [ids.setdefault((known[k], tuple((e, known[c]) for e, c in n.children)), len(ids))
                 if known[k] >= 0 and len(n.children) == len(n.events) and all(known[c] >= 0 for _, c in n.children)
                 else -1 for k, n in enumerate(nodes)]
    order: dict[int, int] = {}
    reps = []
    for k, b in enumerate(known):
        if b >= 0 and b not in order:
            order[b] = len(order)
            reps.append(k)
    for k in reps:
        if any(known[c] < 0 for _, c in nodes[k].children) or len(nodes[k].children) != len(nodes[k].events):
            raise OracleError("the cut is too shallow for this b-thread: raise depth")
    return [order.get(b, -1) for b in known], reps


def _state(node: _Node, cls: list[int]) -> dict:
    if node.sync is None:
        return {} if node.fail is None else {"fail": node.fail}
    s = node.sync
    st: dict[str, Any] = {}
    for key, names in (("request", s["request"]), ("wait_for", s["wait_for"] - s["request"]),
                       ("block", s["block"])):
        if names:
            st[key] = sorted(names)
    if node.children:
        st["next"] = {e: cls[c] for e, c in sorted(node.children)}
    if s["hot"]:
        st["hot"] = True
    if s["cost"]:
        st["cost"] = dict(sorted(s["cost"].items()))
    return st


def unfold_program(program: BProgram, depth: int | None = None,
                   max_nodes: int = MAX_NODES) -> tuple[dict, dict[str, int]]:
    """The `bpverify-lts/1` document of `program`'s quotient, and the number of states per b-thread name.

    Raises `OracleError` for a program that is too big, infinite (without `depth`) or not deterministic."""
    keep: list = []  # every replayed generator stays alive (unresumed, unclosed) until the end
    old_hook = sys.unraisablehook
    try:
        alphabet: dict[str, Event] = {}
        while True:
            budget = [max_nodes]
            trees = [_unfold(spec, alphabet, MAX_DEPTH if depth is None else depth, keep, budget)
                     for spec in program.bthreads]
            requested: dict[str, Event] = {}
            for nodes in trees:
                for n in nodes:
                    for name in (n.sync or {}).get("request", ()):
                        e = n.events[name]
                        if requested.setdefault(name, e) != e:
                            raise OracleError(f"two different events are written {name!r}")
            if not set(alphabet) <= set(requested):
                raise OracleError("the alphabet shrank: the program is not deterministic")
            if set(requested) == set(alphabet):
                break
            alphabet = requested
        threads = []
        for spec, nodes in zip(program.bthreads, trees, strict=True):
            height = max(n.depth for n in nodes)
            if depth is None and any(n.events and n.depth == MAX_DEPTH for n in nodes):
                raise TooBig(f"{spec.name}: deeper than {MAX_DEPTH}: pass depth= for a cyclic b-thread")
            cls, reps = _quotient(nodes, height if depth is None else depth // 2)
            threads.append({"name": spec.name, "initial": 0, "env": spec.env,
                            "states": [_state(nodes[k], cls) for k in reps]})
        doc = {"format": "bpverify-lts/1", "name": program.name, "events": sorted(alphabet), "bthreads": threads}
        return doc, {t["name"]: len(t["states"]) for t in threads}
    finally:
        sys.unraisablehook = lambda u: None  # dropping suspended replays may run their `finally` noisily
        keep.clear()
        gc.collect()
        sys.unraisablehook = old_hook
