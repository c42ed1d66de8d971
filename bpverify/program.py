"""`CompiledProgram`: the one structure that every engine, the kernel and the runtime read.

Events are indexed in the order of their strings, so comparing event indices compares event strings
(the order of the lexicographically least traces, docs/SEMANTICS.md). Each b-thread is a table over the events it
*touches* (its local alphabet, the dependency matrix of LTSmin): for its states, which of those events it
requests, waits for and blocks, where each requested or waited-for event leads, its costs, and per state
whether it is hot and, for fail states, the failure message.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .events import Event

__all__ = ["StateSpec", "BThreadTable", "CompiledProgram"]


@dataclass
class StateSpec:
    """One b-thread state while building a table: event indices are global (into the program's events)."""

    request: frozenset[int] = frozenset()
    wait_for: frozenset[int] = frozenset()
    block: frozenset[int] = frozenset()
    next: Mapping[int, int] = field(default_factory=dict)
    hot: bool = False
    fail: str | None = None
    cost: Mapping[int, float] = field(default_factory=dict)
    label: str = ""


@dataclass(frozen=True, eq=False)
class BThreadTable:
    """The LTS of one b-thread over its local alphabet `events` (sorted global event indices)."""

    name: str
    env: bool
    initial: int
    events: np.ndarray  # int32 (L,)
    request: np.ndarray  # bool (S, L)
    wait_for: np.ndarray  # bool (S, L)
    block: np.ndarray  # bool (S, L)
    next: np.ndarray  # int32 (S, L); -1 where the event is neither requested nor waited for
    hot: np.ndarray  # bool (S,)
    fail: tuple[str | None, ...]
    cost: np.ndarray | None  # float64 (S, L), or None when the b-thread gives no costs
    labels: tuple[str, ...]
    source: str = ""  # the file of the b-thread's function (the labels give lines in it); "" when not compiled

    @property
    def n_states(self) -> int:
        return len(self.fail)

    def state_spec(self, s: int) -> StateSpec:
        """State `s` with global event indices (for the kernel, the runtime and exports)."""
        ev = self.events
        req, wait, blk = self.request[s], self.wait_for[s], self.block[s]
        nxt = {int(ev[j]): int(self.next[s, j]) for j in np.flatnonzero(req | wait)}
        cost = {}
        if self.cost is not None:
            cost = {int(ev[j]): float(self.cost[s, j]) for j in np.flatnonzero(self.cost[s])}
        return StateSpec(frozenset(map(int, ev[req])), frozenset(map(int, ev[wait])),
                         frozenset(map(int, ev[blk])), nxt, bool(self.hot[s]), self.fail[s], cost,
                         self.labels[s])


@dataclass(frozen=True, eq=False)
class CompiledProgram:
    """A compiled b-program: its alphabet (sorted event strings) and one table per b-thread."""

    name: str
    events: tuple[str, ...]
    bthreads: tuple[BThreadTable, ...]
    event_objects: tuple[Event, ...] | None = None
    strategy: str | None = None
    compile_seconds: float = 0.0
    notes: tuple[str, ...] = ()  # what the model declares of itself that a report shows (BProgram.meta["notes"])

    @property
    def n_events(self) -> int:
        return len(self.events)

    def event_index(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.events)}

    @classmethod
    def build(cls, name: str, events: Sequence[str], bthreads: Sequence[tuple[str, bool, int, Sequence[StateSpec]]],
              event_objects: Sequence[Event] | None = None, strategy: str | None = None,
              compile_seconds: float = 0.0, sources: Sequence[str] | None = None,
              notes: Sequence[str] = ()) -> CompiledProgram:
        """Build from per-state specs whose event indices point into `events` (any order, no duplicates).

        The events are re-indexed in string order; b-threads are given as (name, env, initial, states), and
        `sources` are their functions' files.
        """
        order = sorted(range(len(events)), key=events.__getitem__)
        new = [0] * len(events)
        for j, i in enumerate(order):
            new[i] = j
        tables = [_table(bname, env, initial, states, new, sources[k] if sources else "")
                  for k, (bname, env, initial, states) in enumerate(bthreads)]
        objs = None if event_objects is None else tuple(event_objects[i] for i in order)
        return cls(name, tuple(events[i] for i in order), tuple(tables), objs, strategy, compile_seconds,
                   tuple(notes))

    def fingerprint(self) -> str:
        """A digest of the tables (names, events, transitions, labels that matter): identifies model contents."""
        h = hashlib.sha256()
        h.update(json.dumps([self.name, list(self.events), self.strategy]).encode())
        for b in self.bthreads:
            h.update(json.dumps([b.name, b.env, b.initial, list(b.fail)]).encode())
            for arr in (b.events, b.request, b.wait_for, b.block, b.next, b.hot):
                h.update(np.ascontiguousarray(arr).tobytes())
            if b.cost is not None:
                h.update(np.ascontiguousarray(b.cost).tobytes())
        return h.hexdigest()

    def total_states(self) -> int:
        return sum(b.n_states for b in self.bthreads)

    def state_offsets(self) -> np.ndarray:
        """Each b-thread's first global state: global state = offset + local state (engines, symmetry)."""
        return np.cumsum([0] + [b.n_states for b in self.bthreads[:-1]]).astype(np.int64)[:len(self.bthreads)]


_SETS = ("request", "wait_for", "block")


def _table(name: str, env: bool, initial: int, states: Sequence[StateSpec], new: list[int],
           source: str) -> BThreadTable:
    """One b-thread's table; `new[i]`: the index in string order of event i of the states' indices."""
    S = len(states)
    of = {k: [getattr(st, k) for st in states] for k in (*_SETS, "next", "cost")}
    touched = sorted(set().union(*of["request"], *of["wait_for"], *of["block"], *of["cost"]), key=new.__getitem__)
    column = {e: j for j, e in enumerate(touched)}
    L = len(touched)

    def fill(table: np.ndarray, k: str, values: Any) -> None:
        """Set the entries of every state's `k` events (in their iteration order) to `values`."""
        lengths = list(map(len, of[k]))
        n = sum(lengths)
        if n:
            cols = np.fromiter(map(column.__getitem__, itertools.chain.from_iterable(of[k])), np.intp, n)
            table[np.repeat(np.arange(S), lengths), cols] = values

    flags = []
    for k in _SETS:
        flags.append(np.zeros((S, L), bool))
        fill(flags[-1], k, True)
    nxt = np.full((S, L), -1, np.int32)
    fill(nxt, "next", np.fromiter(itertools.chain.from_iterable(m.values() for m in of["next"]), np.int32))
    cost = None
    if any(itertools.chain.from_iterable(m.values() for m in of["cost"])):  # as the table's own .any(), unread
        cost = np.zeros((S, L), np.float64)
        fill(cost, "cost", np.fromiter(itertools.chain.from_iterable(m.values() for m in of["cost"]), np.float64))
    return BThreadTable(name, bool(env), int(initial), np.array([new[e] for e in touched], np.int32), *flags, nxt,
                        np.fromiter((st.hot for st in states), bool, S), tuple(st.fail for st in states), cost,
                        tuple(st.label for st in states), source)
