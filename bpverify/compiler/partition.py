"""From explored local states to the reported states: the coarsest partition consistent with the future.

The classes start from "same reported key (yield positions and locals by value) and same evaluated sync
statement" and are refined (Moore) until states of one class move to one class on every event; hidden
state thus splits states only where it changes the future. Classes are numbered breadth-first from the
initial state, events in string order.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from ..bthreads import Sync
from ..events import Event
from ..program import StateSpec
from .thread import ThreadCompiler

__all__ = ["refine", "states"]


def refine(labels: list, edges: list[list[tuple[int, int]]]) -> list[int]:
    """Moore refinement: the coarsest partition finer than `labels` where equal blocks have equal successors."""
    ids: dict[Any, int] = {}
    block = [ids.setdefault(lab, len(ids)) for lab in labels]
    while True:
        ids = {}
        new = [ids.setdefault((block[k], tuple((e, block[t]) for e, t in edges[k])), len(ids))
               for k in range(len(labels))]
        if len(ids) == len(set(block)):
            return new
        block = new


def states(c: ThreadCompiler, alphabet: set[Event], index: dict[Event, int]) -> tuple[int, list[StateSpec]]:
    """(initial, states) of b-thread `c`'s coarsest consistent partition, numbered breadth-first."""
    labels = []
    evaluated: dict[int, tuple] = {}  # id of a sync statement -> its evaluation (states share interned syncs)
    costs: dict[int, dict[int, float]] = {}  # id of a sync statement -> its costs (read only, shared by its states)
    for k, n in enumerate(c.nodes):
        if n.sync is None:
            labels.append((n.design,))
            continue
        s = n.sync
        sync = evaluated.get(id(s))
        if sync is None:  # what it requests, waits for (its reactions, less its requests), blocks; hot; costs
            req = frozenset(map(index.__getitem__, s.request))
            cost = costs[id(s)] = _costs(s, index)
            sync = evaluated[id(s)] = (
                req, frozenset(map(index.__getitem__, n.reacts)) - req,
                frozenset(map(index.__getitem__, c.members(s.block, alphabet, "block", k))), s.hot,
                frozenset(cost.items()))
        labels.append((n.design, *sync))
    edges = [sorted((index[e], t) for e, t in n.edges.items()) for n in c.nodes]
    block_of = refine(labels, edges)
    order = {block_of[0]: 0}
    queue = deque([0])
    rep = [0]
    while queue:
        k = queue.popleft()
        for _, t in edges[k]:
            if block_of[t] not in order:
                order[block_of[t]] = len(order)
                rep.append(t)
                queue.append(t)
    frozen = [dict(c.nodes[k].design[0][3]) if c.nodes[k].sync is not None else {} for k in rep]
    varying = _varying(frozen, [c.nodes[k].sync is not None for k in rep])
    shown: dict[int, str] = {}  # id of a frozen value -> its `_short` (the designs keep the values alive)
    specs = []
    for k, loc in zip(rep, frozen, strict=True):
        n, lab = c.nodes[k], labels[k]
        text = c.label(k)
        detail = ", ".join(f"{v}={_shown(loc[v], shown)}" for v in varying if v in loc)
        text += f" ({detail})" if detail else ""
        if n.sync is None:
            specs.append(StateSpec(fail=n.fail, label=text))
            continue
        _, req, wait, block, hot, _ = lab
        nxt = {e: order[block_of[t]] for e, t in edges[k]}
        specs.append(StateSpec(req, wait, block, nxt, hot, None, costs[id(n.sync)], text))
    return 0, specs


def _costs(s: Sync, index: dict[Event, int]) -> dict[int, float]:
    """A sync's nonzero costs on events of the alphabet, by event index."""
    cost = dict(zip(map(index.get, s.cost), s.cost.values(), strict=True))
    cost.pop(None, None)
    if 0.0 in cost.values():
        cost = {e: v for e, v in cost.items() if v != 0.0}
    return cost


def _varying(shown: list[dict[str, Any]], live: list[bool]) -> list[str]:
    """Locals (of the outermost frame, frozen) whose value differs between states: the ones worth showing in
    a state's label."""
    values: dict[str, set[Any]] = {}
    for loc in shown:
        for name, v in loc.items():
            values.setdefault(name, set()).add(v)
    return [name for name, vs in values.items()
            if len(vs) > 1 or any(name not in loc for loc, on in zip(shown, live, strict=True) if on)]


_PLAIN = frozenset({int, float, bool, type(None)})


def _shown(v: Any, shown: dict[int, str]) -> str:
    """`_short(v)`, kept by id in `shown` for values other than numbers (states share big frozen values)."""
    if type(v) in _PLAIN:
        return _short(v)
    s = shown.get(id(v))
    if s is None:
        s = shown[id(v)] = _short(v)
    return s


def _short(v: Any, width: int = 40) -> str:
    """`repr(v)` cut to `width` characters, without writing out large containers first."""
    if type(v) in _PLAIN or type(v) is tuple and len(v) <= 8 and all(type(x) in _PLAIN for x in v):
        s = repr(v)  # short already (a number, a cell)
    else:
        out: list[str] = []
        _write(v, out, width + 1)
        s = "".join(out)
    return s if len(s) <= width else s[:width - 3] + "..."


def _write(v: Any, out: list[str], left: int) -> int:
    """Append v's repr to `out` until `left` characters are written; the characters left."""
    if left <= 0:
        return left
    if type(v) in (tuple, list, frozenset, set) and v:
        opener, closer = {tuple: "()", list: "[]", frozenset: ("frozenset({", "})"), set: "{}"}[type(v)]
        out.append(opener)
        left -= len(opener)
        for k, x in enumerate(v):
            if left <= 0:
                return left
            if k:
                out.append(", ")
                left -= 2
            left = _write(x, out, left)
        if type(v) is tuple and len(v) == 1:
            out.append(",")
        out.append(closer)
        return left - len(closer)
    s = repr(v)
    out.append(s[:left])
    return left - len(s)
