"""Compile Python b-threads to explicit LTSs (`CompiledProgram`), exactly as DESIGN.md's state identity says.

Each b-thread is compiled in isolation by *replaying event prefixes*: a fresh generator is driven along a
prefix, shortest prefixes first. A generator suspended at a yield is identified by its bytecode offset, its
frozen locals and its frozen hidden stack (loop iterators): its *true state*, which fixes its future. The
states of DESIGN.md are then the coarsest partition of the true states that refines "same source position
of the yield and same frozen locals" and is consistent with the future (same evaluated sync statement, and
one successor class per event): hidden state splits states only where it changes the future.

The alphabet is the least fixed point of requested events: when a b-thread requests a new event, every
b-thread's `wait_for` predicates are evaluated on it and the states it reaches are explored too.
"""

from __future__ import annotations

import sys
import time
import traceback
from collections import deque
from collections.abc import Iterable
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from .bthreads import BProgram, BThreadSpec, Sync
from .errors import CompileError
from .events import Event, EventSet
from .freeze import STACK_SUPPORTED, Unfreezable, frame_stack, freeze
from .program import CompiledProgram, StateSpec

__all__ = ["compile_program", "DEFAULT_MAX_BTHREAD_STATES"]

DEFAULT_MAX_BTHREAD_STATES = 200_000


@dataclass
class _Node:
    """A true state of one b-thread, reached first by `prefix`."""

    prefix: tuple[Event, ...]
    true_key: Any
    key: Any  # position + frozen locals, ("done",) or ("fail", line, message)
    sync: Sync | None = None
    fail: str | None = None
    label: str = ""
    shown: dict[str, str] = field(default_factory=dict)  # locals, for the state's label
    edges: dict[Event, int] = field(default_factory=dict)
    reacts: set[Event] = field(default_factory=set)
    replayed: bool = False  # whether a replay of `prefix` has been compared with `true_key`


class _ThreadCompiler:
    def __init__(self, spec: BThreadSpec, limit: int, alphabet: set[Event]):
        self.spec = spec
        self.limit = limit
        self.alphabet = alphabet  # shared by all b-threads; grows as b-threads request new events
        self.func = getattr(spec.func, "__wrapped__", spec.func)
        self.code = self.func.__code__
        self.where = f"{self.code.co_filename}:{self.code.co_firstlineno}"
        self.nodes: list[_Node] = []
        self.by_true: dict[Any, int] = {}
        self.pending: deque[tuple[int, Event]] = deque()
        self.waiting: dict[int, int] = {}  # node -> pending events not yet followed
        self.pool: dict[int, list] = {}  # node -> live generators suspended in that true state
        self.expansions = 0
        self.requested: set[Event] = set()
        self.external = self._external_objects()
        self.snapshot = self._snapshot()
        self._add(self._outcome(()), ())

    # -- what the b-thread may read but must not change --------------------------------------------
    def _read_globals(self) -> dict[str, Any]:
        names: set[str] = set()
        stack = [self.code]
        while stack:
            c = stack.pop()
            names.update(c.co_names)
            stack.extend(k for k in c.co_consts if hasattr(k, "co_names"))
        g = self.func.__globals__
        return {n: g[n] for n in sorted(names) if n in g}

    def _constants(self) -> dict[str, Any]:
        out = {f"global {k}": v for k, v in self._read_globals().items()}
        for name, cell in zip(self.code.co_freevars, self.func.__closure__ or (), strict=False):
            try:
                out[f"closure variable {name}"] = cell.cell_contents
            except ValueError:
                pass
        for k, v in enumerate(self.spec.args):
            out[f"argument {k}"] = v
        for k, v in self.spec.kwargs:
            out[f"argument {k}"] = v
        return out

    def _external_objects(self) -> dict[int, str]:
        return {id(v): name for name, v in self._constants().items()}

    def _snapshot(self) -> dict[str, Any]:
        snap = {}
        for name, v in self._constants().items():
            if isinstance(v, type(sys)) or callable(v) and not hasattr(v, "__dict__"):
                continue
            try:
                snap[name] = (id(v), freeze(v))
            except Unfreezable:
                snap[name] = (id(v), None)
        return snap

    def check_constants(self) -> None:
        now = self._snapshot()
        for name, before in self.snapshot.items():
            if now.get(name) != before:
                raise CompileError(
                    f"b-thread {self.spec.name} ({self.where}): {name} changed while the b-thread ran: "
                    "globals and closure variables are shared by every instance and must stay constant; "
                    "keep the b-thread's state in its local variables")

    # -- replaying ----------------------------------------------------------------------------------
    def _outcome(self, prefix: tuple[Event, ...]):
        """Drive a fresh generator along `prefix`: ('sync', gen, sync), ('done',) or ('fail', line, msg)."""
        try:
            gen = self.spec.instantiate()
        except Exception as exc:  # noqa: BLE001 - any error of user code is reported with its line
            raise self._error(exc, "while starting") from None
        step = 0
        try:
            y = next(gen)
            for step, e in enumerate(prefix, 1):  # noqa: B007 - `step` is read after the loop
                self._check_yield(gen, y)
                y = gen.send(e)
            self._check_yield(gen, y)
            return ("sync", gen, y)
        except StopIteration:
            if step < len(prefix):
                raise self._nondeterministic(prefix[:step]) from None
            return ("done",)
        except AssertionError as exc:
            if step < len(prefix):
                raise self._nondeterministic(prefix[:step]) from None
            return ("fail", self._line_of(exc), str(exc) or "assertion failed")
        except CompileError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self._error(exc, f"after events {[str(e) for e in prefix[:step]]}") from None

    def _check_yield(self, gen, y) -> None:
        if not isinstance(y, Sync):
            line = gen.gi_frame.f_lineno if gen.gi_frame else "?"
            raise CompileError(
                f"b-thread {self.spec.name} ({self.code.co_filename}:{line}) yielded {y!r}; "
                "a b-thread yields only sync(request=..., wait_for=..., block=...)")

    def _line_of(self, exc: BaseException) -> int:
        """The line of the b-thread's own source that the assertion came through."""
        line, tb = self.code.co_firstlineno, exc.__traceback__
        while tb is not None:
            if tb.tb_frame.f_code is self.code:
                line = tb.tb_lineno
            tb = tb.tb_next
        return line

    def _error(self, exc: BaseException, when: str) -> CompileError:
        tb = [fs for fs in traceback.extract_tb(exc.__traceback__) if fs.filename == self.code.co_filename]
        line = tb[-1].lineno if tb else self.code.co_firstlineno
        return CompileError(f"b-thread {self.spec.name} ({self.code.co_filename}:{line}) raised "
                            f"{type(exc).__name__}: {exc} {when}")

    def _nondeterministic(self, prefix) -> CompileError:
        return CompileError(
            f"b-thread {self.spec.name} ({self.where}) behaves differently on the same events "
            f"{[str(e) for e in prefix]} (randomness, time or outside input?): a b-thread must be a "
            "function of its arguments and the events it is given")

    def _keys(self, gen) -> tuple[Any, Any, str]:
        """(true key, DESIGN key, the yield's line) of a suspended generator."""
        frame = gen.gi_frame
        code = frame.f_code
        lasti = frame.f_lasti
        line, _, col, _ = _positions(code)[lasti // 2]
        local_vals = {}
        for name, v in frame.f_locals.items():
            try:
                local_vals[name] = freeze(v, self.external)
            except Unfreezable as u:
                raise CompileError(
                    f"b-thread {self.spec.name} ({code.co_filename}:{line}): local variable {name!r} holds "
                    f"{u.what}, which can only be compared by identity; keep plain values in locals "
                    "(numbers, strings, tuples, Events, frozen dataclasses)") from None
        frozen_locals = tuple(sorted(local_vals.items()))
        stack = []
        for v in frame_stack(frame):
            inner = getattr(gen, "gi_yieldfrom", None)
            if inner is not None and v is inner and hasattr(v, "gi_frame") and v.gi_frame is not None:
                stack.append(self._keys(v)[0])
                continue
            try:
                stack.append(freeze(v, self.external))
            except Unfreezable as u:
                raise CompileError(
                    f"b-thread {self.spec.name} ({code.co_filename}:{line}): the loop or expression "
                    f"suspended at this yield holds {u.what} (for example `for x in <generator>`), which "
                    "can only be compared by identity; iterate over a list, tuple or range") from None
        inner_key = None
        if getattr(gen, "gi_yieldfrom", None) is not None and gen.gi_yieldfrom.gi_frame is not None:
            inner_key = self._keys(gen.gi_yieldfrom)[1]
        key = (code.co_filename, line, col, frozen_locals, inner_key)
        true_key = (code, lasti, frozen_locals, tuple(stack))
        return true_key, key, f"line {line}"

    # -- exploring ------------------------------------------------------------------------------------
    def _add(self, outcome, prefix) -> int:
        if outcome[0] == "sync":
            _, gen, y = outcome
            true_key, key, label = self._keys(gen)
        elif outcome[0] == "done":
            true_key = key = ("done",)
            y, label = None, "done"
        else:
            true_key = key = ("fail", outcome[1], outcome[2])
            y, label = None, f"failed at line {outcome[1]}: {outcome[2]}"
        shown: dict[str, str] = {}
        if true_key in self.by_true:
            k = self.by_true[true_key]
            if y is not None and not _same_sync(y, self.nodes[k].sync):
                raise self._nondeterministic(prefix)
            return k
        if len(self.nodes) >= self.limit:
            raise CompileError(f"b-thread {self.spec.name} ({self.where}) has more than {self.limit} states; "
                               "raise the limit with --max-bthread-states, or abstract its locals")
        if outcome[0] == "sync":  # a new state: its locals, for its label
            shown = {name: _short(v) for name, v in outcome[1].gi_frame.f_locals.items()}
        n = _Node(prefix, true_key, key, y, None if outcome[0] != "fail" else outcome[2], label, shown)
        self.by_true[true_key] = len(self.nodes)
        self.nodes.append(n)
        if y is not None:
            self.requested |= y.request
            n.reacts |= y.request
            self._follow(len(self.nodes) - 1, self.alphabet)
            for e in sorted(y.request):
                self._queue(len(self.nodes) - 1, e)
        return len(self.nodes) - 1

    def _queue(self, k: int, e: Event) -> None:
        self.pending.append((k, e))
        self.waiting[k] = self.waiting.get(k, 0) + 1

    def _park(self, k: int, gen) -> None:
        """Keep a live generator that arrived in true state `k`: it can follow one of k's events unreplayed.

        Not for generators with cell variables: a predicate in the sync statement stored for `k` may close
        over them, and running the generator on would change what that predicate says."""
        if _has_cells(gen):
            return
        pool = self.pool.setdefault(k, [])
        if len(pool) < self.waiting.get(k, 0):
            pool.append(gen)

    def _generator_at(self, k: int):
        """A live generator in true state `k`: a parked one, or a fresh replay of k's prefix (checked)."""
        node = self.nodes[k]
        pool = self.pool.get(k)
        if pool and node.replayed:
            return pool.pop()
        again = self._outcome(node.prefix)
        if (again[0] != "sync" or not _same_sync(again[2], node.sync)
                or not node.replayed and self._keys(again[1])[0] != node.true_key):
            raise self._nondeterministic(node.prefix)
        node.replayed = True
        return again[1]

    def _follow(self, k: int, events: Iterable[Event]) -> None:
        """Queue the transitions of node `k` on the alphabet `events` it waits for."""
        n = self.nodes[k]
        for e in sorted(self._members(n.sync.wait_for, events, "wait_for", n) - n.reacts):
            n.reacts.add(e)
            self._queue(k, e)

    def react_to(self, events: Iterable[Event]) -> None:
        """Newly known alphabet events: follow the states that wait for them."""
        events = set(events)
        for k, n in enumerate(self.nodes):
            if n.sync is not None:
                self._follow(k, events)

    def _members(self, s, events: Iterable[Event], what: str, n: _Node) -> set[Event]:
        """The events of `events` in `s` (a frozenset of Events or an EventSet predicate)."""
        if not isinstance(s, EventSet):
            return s & set(events)
        out = set()
        for e in events:
            try:
                if e in s:
                    out.add(e)
            except Exception as exc:  # noqa: BLE001
                raise CompileError(f"b-thread {self.spec.name} ({self.where}, {n.label}): the {what} "
                                   f"EventSet {s.name} raised {type(exc).__name__}: {exc} on event {e}") from None
        return out

    def run(self) -> None:
        while self.pending:
            k, e = self.pending.popleft()
            self.waiting[k] -= 1
            node = self.nodes[k]
            if e in node.edges:
                continue
            gen = self._generator_at(k)
            if not self.waiting[k]:
                self.pool.pop(k, None)
            prefix = node.prefix + (e,)
            try:
                y = gen.send(e)
                self._check_yield(gen, y)
                outcome = ("sync", gen, y)
            except StopIteration:
                outcome = ("done",)
            except AssertionError as exc:
                outcome = ("fail", self._line_of(exc), str(exc) or "assertion failed")
            except CompileError:
                raise
            except Exception as exc:  # noqa: BLE001
                raise self._error(exc, f"on events {[str(x) for x in prefix]}") from None
            node.edges[e] = child = self._add(outcome, prefix)
            if outcome[0] == "sync":
                self._park(child, gen)
            self.expansions += 1
            if self.expansions & (self.expansions - 1) == 0:  # after 1, 2, 4, 8, ... expansions
                self.check_constants()
        self.check_constants()

    # -- the partition --------------------------------------------------------------------------------
    def states(self, alphabet: list[Event], index: dict[Event, int]) -> tuple[int, list[StateSpec]]:
        """(initial, states) of the coarsest consistent partition, numbered breadth-first."""
        labels = []
        for n in self.nodes:
            if n.sync is None:
                labels.append((n.key,))
                continue
            s = n.sync
            req = frozenset(index[e] for e in s.request)
            wait = frozenset(index[e] for e in n.reacts) - req
            block = frozenset(index[e] for e in self._members(s.block, alphabet, "block", n))
            cost = frozenset((index[e], c) for e, c in s.cost.items() if e in index and c != 0.0)
            labels.append((n.key, req, wait, block, s.hot, cost))
        block_of = refine(labels, [sorted((index[e], t) for e, t in n.edges.items()) for n in self.nodes])
        # number the classes breadth-first from the initial state, events in string order
        order = {block_of[0]: 0}
        queue = deque([0])
        rep = [0]
        while queue:
            k = queue.popleft()
            for _, t in sorted((index[e], t) for e, t in self.nodes[k].edges.items()):
                if block_of[t] not in order:
                    order[block_of[t]] = len(order)
                    rep.append(t)
                    queue.append(t)
        specs = []
        varying = self._varying_locals()
        for k in rep:
            n, lab = self.nodes[k], labels[k]
            shown = ", ".join(f"{v}={n.shown[v]}" for v in varying if v in n.shown)
            text = n.label + (f" ({shown})" if shown else "")
            if n.sync is None:
                specs.append(StateSpec(fail=n.fail, label=text))
                continue
            _, req, wait, block, hot, cost = lab
            nxt = {index[e]: order[block_of[t]] for e, t in n.edges.items()}
            specs.append(StateSpec(req, wait, block, nxt, hot, None, dict(cost), text))
        return 0, specs

    def _varying_locals(self) -> list[str]:
        """Locals whose value differs between states: the ones worth showing in a state's label."""
        values: dict[str, set[str]] = {}
        for n in self.nodes:
            if n.sync is not None:
                for name, v in n.shown.items():
                    values.setdefault(name, set()).add(v)
        live = [n for n in self.nodes if n.sync is not None]
        return [name for name, vs in values.items()
                if len(vs) > 1 or any(name not in n.shown for n in live)]


def _has_cells(gen) -> bool:
    while gen is not None:
        if gen.gi_code.co_cellvars:
            return True
        gen = getattr(gen, "gi_yieldfrom", None)
    return False


def _same_sync(a: Sync, b: Sync) -> bool:
    """Whether two yields of one state agree (EventSet predicates are compared when the states are)."""
    return (a.request == b.request and a.hot == b.hot and a.cost == b.cost
            and (isinstance(a.wait_for, EventSet) or a.wait_for == b.wait_for)
            and (isinstance(a.block, EventSet) or a.block == b.block))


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


_POSITIONS: dict = {}


def _positions(code) -> list:
    if code not in _POSITIONS:
        _POSITIONS[code] = list(code.co_positions())
    return _POSITIONS[code]


def _short(v: Any) -> str:
    s = repr(v)
    return s if len(s) <= 40 else s[:37] + "..."


@contextmanager
def _quiet_generator_finalizers():
    """Discarded replay generators may run `finally` code when collected; their noise is not the user's."""
    old = sys.unraisablehook
    sys.unraisablehook = lambda u: None
    try:
        yield
    finally:
        sys.unraisablehook = old


def compile_program(program: BProgram, *, max_bthread_states: int = DEFAULT_MAX_BTHREAD_STATES,
                    strategy: str | None = None) -> CompiledProgram:
    """Compile every b-thread of `program` to an LTS over the program's alphabet.

    >>> from bpverify import BProgram, Event, bthread, sync
    >>> @bthread
    ... def ab():
    ...     yield sync(request=Event("A"))
    ...     yield sync(request=Event("B"))
    >>> p = compile_program(BProgram([ab()], name="ab"))
    >>> p.events, p.bthreads[0].n_states
    (('A', 'B'), 3)
    """
    if not STACK_SUPPORTED:
        raise CompileError("compiling Python b-threads needs CPython 3.11-3.13 (it reads suspended "
                           f"generators' stacks); this is {sys.implementation.name} {sys.version.split()[0]}; "
                           "export the model to JSON on a supported interpreter instead")
    t0 = time.perf_counter()
    with _quiet_generator_finalizers():
        alphabet: set[Event] = set()
        comps = [_ThreadCompiler(spec, max_bthread_states, alphabet) for spec in program.bthreads]
        while True:
            for c in comps:
                c.run()
            new = set().union(*(c.requested for c in comps)) - alphabet
            if not new:
                break
            alphabet |= new
            for c in comps:
                c.react_to(new)
        events = sorted(alphabet, key=str)
        strings = [str(e) for e in events]
        for a, b in zip(events, events[1:], strict=False):
            if str(a) == str(b):
                raise CompileError(f"program {program.name}: two different events {a!r} and {b!r} are both "
                                   f"written {str(a)!r}; give them different names or data")
        index = {e: i for i, e in enumerate(events)}
        threads = []
        for spec, c in zip(program.bthreads, comps, strict=True):
            initial, states = c.states(events, index)
            threads.append((spec.name, spec.env, initial, states))
    return CompiledProgram.build(program.name, strings, threads, events, strategy,
                                 time.perf_counter() - t0)

