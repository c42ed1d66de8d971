"""The BP execution engine: a `CompiledProgram`'s tables, stepped one event at a time.

The engine reads only the tables the explorer explored (the Python generators never run again), so a
flight follows a path of the verified state graph. A product state is a tuple of local states. Per
b-thread state the constructor precomputes Python int bitmasks over the alphabet (requested, blocked;
a fail state blocks everything, so nothing is enabled in a failed state), the successor of each event the
state requests or waits for, and its non-zero costs; per event, the b-threads that can move on it and the
b-threads that give it a cost (once per program, shared by its engines). One select-and-step then costs
a few microseconds.

Strategies: ``"priority"`` is exactly the explorer's rule (docs/SEMANTICS.md): the system event taken is the
enabled event no environment b-thread requests whose total cost (``math.fsum`` over the b-threads) is
least, ties to the smallest event string; ``"random"`` takes a uniformly random enabled system event
from a seeded generator. Environment events are not chosen by the engine at run time: they come from the
world (through the monitor) and are stepped like any other event.

>>> from bpverify import BProgram, Event, bthread, sync
>>> from bpverify.compiler import compile_program
>>> A, B = Event("A"), Event("B")
>>> @bthread
... def pick():
...     yield sync(request=[A, B], cost={A: 2.0, B: 1.0})
>>> engine = Engine(compile_program(BProgram([pick()], name="pick")))
>>> s = engine.initial
>>> engine.program.events[engine.choose(s)]
'B'
>>> engine.step(s, engine.choose(s)) != s
True
"""

from __future__ import annotations

import math
import random
import weakref
from collections.abc import Iterator

import numpy as np

from bpverify.errors import InvalidArgument

from ..events import Event
from ..program import CompiledProgram

__all__ = ["STRATEGIES", "Engine", "State", "bits"]

State = tuple[int, ...]
STRATEGIES = ("priority", "random")


def bits(mask: int) -> Iterator[int]:
    """The indices of the set bits of `mask`, in increasing order."""
    while mask:
        low = mask & -mask
        yield low.bit_length() - 1
        mask ^= low


def _masks(rows: np.ndarray, events: np.ndarray, n_events: int) -> list[int]:
    """One int bitmask over the global alphabet per row of a (S, L) bool table over local `events`."""
    full = np.zeros((rows.shape[0], n_events), dtype=bool)
    full[:, events] = rows
    packed = np.packbits(full, axis=1, bitorder="little")
    return [int.from_bytes(r.tobytes(), "little") for r in packed]


def _rows(where: np.ndarray, events: np.ndarray, values: np.ndarray) -> list[dict]:
    """Per row s of a (S, L) table: {global event: values[s, j]} over the columns j where `where[s, j]`."""
    out: list[dict] = [{} for _ in range(len(where))]
    rows, cols = np.nonzero(where)
    for s, e, v in zip(rows.tolist(), events[cols].tolist(), values[rows, cols].tolist(), strict=True):
        out[s][e] = v
    return out


class _Tables:
    """The precomputed tables of one program, shared by every engine that runs it."""

    def __init__(self, program: CompiledProgram, env_ids: tuple[int, ...]):
        n = program.n_events
        everything = (1 << n) - 1
        self.req: list[list[int]] = []
        self.block: list[list[int]] = []
        self.next: list[list[dict[int, int]]] = []
        cost: list[list[dict[int, float]] | None] = []
        touch: list[list[int]] = [[] for _ in range(n)]
        costers: list[list[int]] = [[] for _ in range(n)]
        for i, b in enumerate(program.bthreads):
            ev = b.events.astype(np.int64)
            self.req.append(_masks(b.request, ev, n))
            block = _masks(b.block, ev, n)
            self.block.append([everything if f is not None else m for m, f in zip(block, b.fail, strict=True)])
            moves = b.request | b.wait_for
            self.next.append(_rows(moves, ev, b.next))
            for j in np.flatnonzero(moves.any(axis=0)):
                touch[int(ev[j])].append(i)
            if b.cost is None:
                cost.append(None)
            else:
                cost.append(_rows(b.cost != 0, ev, b.cost))
                for j in np.flatnonzero(b.cost.any(axis=0)):
                    costers[int(ev[j])].append(i)
        self.touch = [tuple(t) for t in touch]
        self.costers = [tuple((i, cost[i]) for i in c) for c in costers]
        self.cost_rows = [(i, t) for i, t in enumerate(cost) if t is not None]
        self.env_req = [self.req[i] for i in env_ids]
        self.rows = list(zip(self.req, self.block, strict=True))
        self.env_rows = list(zip(self.env_req, env_ids, strict=True))
        self.index = program.event_index()


_TABLES: weakref.WeakKeyDictionary[CompiledProgram, _Tables] = weakref.WeakKeyDictionary()


class Engine:
    """Enabled events, the strategy's choice and the successor of a product state of `program`.

    Parameters
    ----------
    program : CompiledProgram
    strategy : str
        ``"priority"`` (the explorer's rule) or ``"random"``.
    seed : int, optional
        Seed of the ``"random"`` strategy.
    """

    def __init__(self, program: CompiledProgram, strategy: str = "priority", seed: int | None = None):
        if not isinstance(program, CompiledProgram):
            raise InvalidArgument(f"Engine needs a CompiledProgram, got program={program!r}")
        if strategy not in STRATEGIES:
            raise InvalidArgument(f"strategy must be one of {STRATEGIES}, got strategy={strategy!r}")
        self.program = program
        self.strategy = strategy
        self._rng = random.Random(seed)
        self.initial: State = tuple(b.initial for b in program.bthreads)
        self.env_ids = tuple(i for i, b in enumerate(program.bthreads) if b.env)
        tables = _TABLES.get(program)
        if tables is None:
            tables = _TABLES[program] = _Tables(program, self.env_ids)
        self._req, self._block, self._next = tables.req, tables.block, tables.next
        self._touch, self._costers, self._cost_rows = tables.touch, tables.costers, tables.cost_rows
        self._env_req, self._rows, self._env_rows = tables.env_req, tables.rows, tables.env_rows
        self._index = tables.index

    # -- the semantics ---------------------------------------------------------------------------------
    def index(self, event: str | Event) -> int | None:
        """The index of `event` (or of the event whose string it is), None if it is not in the alphabet."""
        return self._index.get(str(event))

    def enabled(self, state: State) -> int:
        """The enabled events as a bitmask: requested by some b-thread, blocked by none (none if failed)."""
        req = blk = 0
        for (r, b), s in zip(self._rows, state, strict=True):
            req |= r[s]
            blk |= b[s]
        return req & ~blk

    def env_requested(self, state: State) -> int:
        """The events some environment b-thread requests in `state`, as a bitmask."""
        out = 0
        for r, i in zip(self._env_req, self.env_ids, strict=True):
            out |= r[state[i]]
        return out

    def allowed_env(self, state: State) -> int:
        """What the environment model lets the world do in `state`: enabled environment events (bitmask)."""
        return self.enabled(state) & self.env_requested(state)

    def total_cost(self, state: State, e: int) -> float:
        """The priority strategy's cost of event `e`: the fsum of every b-thread's cost for it."""
        return math.fsum(c[state[i]].get(e, 0.0) for i, c in self._costers[e])

    def _cheapest(self, state: State, system: int) -> int:
        tables = [t[state[i]] for i, t in self._cost_rows]
        best, best_cost = -1, math.inf
        while system:
            low = system & -system
            system ^= low
            e = low.bit_length() - 1
            terms = [d[e] for d in tables if e in d]
            c = (terms[0] if len(terms) == 1 else math.fsum(terms)) if terms else 0.0
            if best < 0 or c < best_cost:
                best, best_cost = e, c
        return best

    def choose(self, state: State, exclude: int = 0) -> int | None:
        """The system event the strategy takes in `state` (None when no system event is enabled), among those
        not in the bitmask `exclude`."""
        req = blk = 0
        for (r, b), s in zip(self._rows, state, strict=False):
            req |= r[s]
            blk |= b[s]
        for r, i in self._env_rows:
            blk |= r[state[i]]
        system = req & ~blk & ~exclude
        if not system:
            return None
        if self.strategy == "priority":
            return self._cheapest(state, system)
        return self._rng.choice(list(bits(system)))

    def selectable(self, state: State) -> int:
        """What the explorer explores from `state` under this strategy, as a bitmask: for ``"priority"``
        the enabled environment events and the cheapest enabled system event; for ``"random"`` every
        enabled event."""
        enabled = self.enabled(state)
        if self.strategy == "random":
            return enabled
        env = enabled & self.env_requested(state)
        system = enabled & ~env
        return env | (1 << self._cheapest(state, system)) if system else env

    def step(self, state: State, e: int) -> State:
        """The successor on `e`: every b-thread that requests or waits for `e` moves, the others stay."""
        new = list(state)
        nxt = self._next
        for i in self._touch[e]:
            t = nxt[i][state[i]].get(e)
            if t is not None:
                new[i] = t
        return tuple(new)

    # -- reading a state -------------------------------------------------------------------------------
    def requested(self, state: State) -> int:
        """Every requested event (enabled or not), as a bitmask."""
        out = 0
        for r, s in zip(self._req, state, strict=True):
            out |= r[s]
        return out

    def failed(self, state: State) -> tuple[str, str] | None:
        """(b-thread name, message) of the first failed b-thread, or None."""
        for b, s in zip(self.program.bthreads, state, strict=True):
            if b.fail[s] is not None:
                return b.name, b.fail[s]
        return None

    def describe(self, state: State, limit: int = 4) -> str:
        """Who requests and who blocks the requested events in `state`: for messages."""
        ev = self.program.events
        req = self.requested(state)
        parts = []
        for i, (b, s) in enumerate(zip(self.program.bthreads, state, strict=True)):
            mine = list(bits(self._req[i][s]))
            blocked = list(bits(self._block[i][s] & req)) if b.fail[s] is None else []
            if b.fail[s] is not None:
                parts.append(f"{b.name} failed: {b.fail[s]}")
            if mine:
                parts.append(f"{b.name} requests {_few(ev, mine, limit)}")
            if blocked:
                parts.append(f"{b.name} blocks {_few(ev, blocked, limit)}")
        return "; ".join(parts) or "nothing is requested"

    def attribution(self, state: State) -> dict[str, dict[str, list[str]]]:
        """Who requests and who blocks each requested event in `state`, by event string:
        ``{"e": {"requested_by": [b-thread names], "blocked_by": [b-thread names]}}``."""
        ev, bts = self.program.events, self.program.bthreads
        req = self.requested(state)
        out: dict[str, dict[str, list[str]]] = {ev[e]: {"requested_by": [], "blocked_by": []} for e in bits(req)}
        for i, (b, s) in enumerate(zip(bts, state, strict=True)):
            for e in bits(self._req[i][s]):
                out[ev[e]]["requested_by"].append(b.name)
            for e in bits(self._block[i][s] & req):
                out[ev[e]]["blocked_by"].append(b.name)
        return out

    def labels(self, state: State, which: tuple[int, ...] | None = None) -> dict[str, str]:
        """The state labels of the b-threads `which` (default all), by b-thread name."""
        ids = range(len(state)) if which is None else which
        bts = self.program.bthreads
        return {bts[i].name: bts[i].labels[state[i]] or str(state[i]) for i in ids}


def _few(events: tuple[str, ...], ids: list[int], limit: int) -> str:
    shown = ", ".join(events[e] for e in ids[:limit])
    return shown + (f" (+{len(ids) - limit} more)" if len(ids) > limit else "")
