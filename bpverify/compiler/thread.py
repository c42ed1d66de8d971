"""Exploring one b-thread's local states: every transition runs twice, on generators resumed or replayed.

Each local state (*node*) keeps the generator that first reached it, suspended and never resumed: its
*pristine* generator, so that its sync statement (and the EventSet predicates in it, which may close over
its locals) keeps seeing the state as it was at the yield. A transition on event e runs on a fresh
generator in the node's state: a copy of the pristine one (`_resume.clone`: O(frame size)) or, in replay
mode, a new generator driven along the node's prefix (O(depth)). It runs twice; two outcomes with
different true keys mean the b-thread is not a function of its events. Generators the compiler is done
with are marked finished without running their `finally` code.
"""

from __future__ import annotations

import gc
import itertools
import operator
import sys
import traceback
import types
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..bthreads import BThreadSpec, Sync
from ..errors import BPError, CompileError
from ..events import Event, EventSet
from ..limits import StepLimit, TimeLimit, Watchdog
from . import frames
from .constants import Constants, Guard, Nondeterminism
from .freeze import SCALAR_TYPES, Unfreezable, freeze
from .keys import CannotCopy, Copier, Keys, Unkeyable

__all__ = ["ThreadCompiler", "Shared", "CannotResume"]


_YOUNG_MAX = 1_000_000  # objects allocated (and kept) since the last collection
_ITERATOR_TYPES = tuple({type(iter(x)) for x in ([], (), range(1), "", {}, set(), b"")}
                        | {type(x) for x in ({}.keys().__iter__(), {}.values().__iter__(), {}.items().__iter__(),
                                             enumerate(()), zip(), reversed([]), map(abs, ()), filter(None, ()))}
                        | {itertools.count, itertools.cycle, itertools.repeat, itertools.chain, itertools.islice})


def _identity_only(v: Any) -> bool:
    """A function, method or iterator: the semantics refuse one created inside a b-thread as a local."""
    return isinstance(v, (types.FunctionType, types.MethodType, types.GeneratorType) + _ITERATOR_TYPES)


class _Found(BaseException):
    """The line that changed a watched value (`Audit._locate`)."""


class CannotResume(Exception):
    """This b-thread's state cannot be copied exactly: compile it by replaying instead."""


@dataclass
class Audit:
    """The watch over shared state: transitions so far, and those since it was last seen unchanged."""

    constants: Constants
    transitions: int = 0
    since: list = field(default_factory=list)  # (ThreadCompiler, node, event)

    def step(self, c: ThreadCompiler, k: int, e: Event) -> None:
        self.since.append((c, k, e))
        self.transitions += 1
        n = self.transitions
        if n & (n - 1) == 0 and n.bit_length() & 1:  # after 1, 4, 16, 64, ... transitions
            self.check()

    def check(self) -> None:
        """Refuse a change of what b-threads may only read, naming the b-thread and line that made it where it
        can be found again: each transition since the last check runs once more, on a copy, line by line."""
        hit = self.constants.changed()
        if hit is None:
            self.since.clear()
            return
        who, what = hit
        found = self._locate()
        if found is not None:
            culprit, where = found
        else:
            culprit = " or ".join(sorted({c.spec.name for c, _, _ in self.since})) or "?"
            files = " or ".join(sorted({c.code.co_filename for c, _, _ in self.since})) or "?"
            lines = " or ".join(str(n) for n in sorted({c.nodes[k].design[0][1] for c, k, _ in self.since})) or "?"
            where = f"{files}, in a step from the yield at line {lines}"
        raise CompileError(f"b-thread {culprit} ({where}): {what} changed while compiling (read by b-thread {who}): "
                           "globals, closure variables, defaults and arguments are shared by every instance and "
                           "must stay constant; keep the b-thread's state in its local variables (a memo table of "
                           "a pure function may be a bpverify.Memo)")

    def _locate(self) -> tuple[str, str] | None:
        """(b-thread, FILE:LINE) of the line that changes a watched value when a transition runs again."""
        constants = self.constants
        constants.rebase()
        last: list[str] = []

        def tracer(frame: Any, event: str, arg: Any) -> Any:
            if event in ("line", "return"):
                if last and constants.changed() is not None:
                    raise _Found(last[-1])
                last.append(f"{frame.f_code.co_filename}:{frame.f_lineno}")
            return tracer

        for c, k, e in self.since:
            gen = c._generator_at(k)
            sys.settrace(tracer)
            try:
                c._run(gen, e, k)
            except _Found as where:
                return c.spec.name, str(where)
            except CompileError:
                pass
            finally:
                sys.settrace(None)
            last.clear()
        return None


@dataclass
class Shared:
    """What a b-thread's compiler shares with the others of its compilation (its graveyard is its own)."""

    audit: Audit
    keys: Keys
    copier: Copier | None  # None: replay mode
    guard: Guard
    watchdog: Watchdog
    limit: int
    alphabet: set[Event] = field(default_factory=set)
    members: dict[Any, list] = field(default_factory=dict)  # EventSet key -> [events of `order` seen, members]
    member_keys: Keys = field(default_factory=lambda: Keys({}))  # keys of event sets apart from any frame
    progress: Callable[[str, int, int], None] | None = None
    order: list[Event] = field(default_factory=list)  # the alphabet in the order its events were found
    graveyard: list = field(default_factory=list)  # replay mode: generators left for after the compilation

    def close(self) -> None:
        """Done compiling: let go of the key encoders (`Keys.close`; several b-threads may share them)."""
        self.keys.close()
        self.member_keys.close()
        self.audit.constants.close()


@dataclass(slots=True)
class _Node:
    parent: int
    event: Event | None
    key: Any
    design: Any = None  # the reported key: yield positions and locals by value; ("done",) / ("fail", line, msg)
    sync: Sync | None = None
    fail: str | None = None
    gen: Any = None  # the pristine generator
    values: tuple = ()  # its frame's slots (never resumed, so they stay what they were at the yield)
    frame_key: tuple | None = None
    shared: bool | None = None  # whether its first copy shared every slot value: its clones then take `values`
    edges: dict[Event, int] = field(default_factory=dict)
    reacts: set[Event] = field(default_factory=set)


class ThreadCompiler:
    """The local states of one b-thread, found breadth-first over the alphabet known so far."""

    def __init__(self, spec: BThreadSpec, shared: Shared):
        self.spec = spec
        self.s = shared
        self.func = getattr(spec.func, "__wrapped__", spec.func)
        self.code = self.func.__code__
        self.where = f"{self.code.co_filename}:{self.code.co_firstlineno}"
        self.nodes: list[_Node] = []
        self.by_key: dict[Any, int] = {}
        self.pending: deque[tuple[int, Event]] = deque()
        self.requested: set[Event] = set()
        self.transitions = 0
        first = [self._start() for _ in range(2)]
        key = self._same_start(first)
        self._discard(first[1][0])
        self._add(first[0], -1, None, key)

    # -- running user code --------------------------------------------------------------------------------
    def _start(self) -> tuple:
        """A fresh generator, started: (generator, outcome)."""
        try:
            gen = self.spec.instantiate()
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - the user's code failed
            raise self._error(exc, "while starting") from None
        return gen, self._run(gen, None)

    def _run(self, gen: Any, event: Event | None, node: int | None = None) -> tuple:
        """Run one step of user code: ("sync", y), ("done",) or ("fail", line, message)."""
        dog, guard = self.s.watchdog, self.s.guard
        inner = gen.gi_yieldfrom
        while type(inner) is types.GeneratorType:
            inner = inner.gi_yieldfrom
        sent = event if inner is None or hasattr(inner, "send") else None  # `yield from [syncs]`: its next()
        adapter = self.spec.adapter
        if adapter is not None and sent is not None:
            sent = adapter.to_user(sent)
        dog.step_started = dog.ticks
        guard.on()
        try:
            y = gen.send(sent)
        except StopIteration:
            return ("done",)
        except AssertionError as exc:
            return ("fail", self._line_of(exc), str(exc) or "assertion failed")
        except Nondeterminism as exc:
            raise CompileError(f"b-thread {self.spec.name} ({self._user_line(exc)}) called {exc}, a source of "
                               "nondeterminism: a b-thread must be a function of its arguments and events") from None
        except StepLimit as exc:
            raise CompileError(f"b-thread {self.spec.name} ({self._user_line(exc)}) ran for more than "
                               f"{dog.step_seconds:g} s without yielding {self._when(node, event)}") from None
        except (TimeLimit, CompileError):
            raise
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - any error of user code, sys.exit() included
            raise self._error(exc, self._when(node, event)) from None
        finally:
            guard.off()
            dog.step_started = None
        if adapter is not None:
            try:
                y = adapter.to_sync(y)
            except BPError as exc:
                line = gen.gi_frame.f_lineno if gen.gi_frame else "?"
                raise CompileError(f"b-thread {self.spec.name} ({self.code.co_filename}:{line}): {exc}") from None
        if not isinstance(y, Sync):
            line = gen.gi_frame.f_lineno if gen.gi_frame else "?"
            raise CompileError(f"b-thread {self.spec.name} ({self.code.co_filename}:{line}) yielded {y!r}; "
                               "a b-thread yields only sync(request=..., wait_for=..., block=...)")
        return ("sync", y)

    def _when(self, node: int | None, event: Event | None) -> str:
        if node is None:
            return "at its start"
        return f"on events {[str(x) for x in self._prefix(node) + [event]]}"

    def _line_of(self, exc: BaseException) -> int:
        """The line of the b-thread's own source that the assertion came through."""
        line, tb = self.code.co_firstlineno, exc.__traceback__
        while tb is not None:
            if tb.tb_frame.f_code is self.code:
                line = tb.tb_lineno
            tb = tb.tb_next
        return line

    def _user_line(self, exc: BaseException) -> str:
        """FILE:LINE of the innermost frame of the b-thread's own file that `exc` came through."""
        tb = [fs for fs in traceback.extract_tb(exc.__traceback__) if fs.filename == self.code.co_filename]
        return f"{self.code.co_filename}:{tb[-1].lineno if tb else self.code.co_firstlineno}"

    def _error(self, exc: BaseException, when: str) -> CompileError:
        return CompileError(f"b-thread {self.spec.name} ({self._user_line(exc)}) raised "
                            f"{type(exc).__name__}: {exc} {when}")

    def _nondeterministic(self, k: int, event: Event | None) -> CompileError:
        prefix = [str(e) for e in self._prefix(k)] + ([str(event)] if event is not None else [])
        return CompileError(f"b-thread {self.spec.name} ({self.where}) behaves differently on the same events "
                            f"{prefix} (randomness, time or outside input?): a b-thread must be a function "
                            "of its arguments and the events it is given")

    # -- keys -----------------------------------------------------------------------------------------------
    def _key(self, gen: Any, outcome: tuple) -> Any:
        if outcome[0] != "sync":
            return outcome
        _, lasti, values = frames.slots(gen)
        try:
            return (lasti,) + self.s.keys.key(values + (outcome[1],))
        except Unkeyable as u:
            raise self._refusal(gen, values, outcome[1], u.what) from None
        except RecursionError:
            raise self._refusal(gen, values, outcome[1], "a value nested too deeply") from None

    def _refusal(self, gen: Any, values: tuple, y: Sync, what: str) -> CompileError:
        """A state that cannot be keyed, naming the variable (or the sync, or the hidden stack) that holds it."""
        line = gen.gi_frame.f_lineno if gen.gi_frame else self.code.co_firstlineno
        names, _, n = frames.slot_names(gen.gi_code)
        holder = "the value suspended on its stack (a loop or expression)"
        for name, v in [*zip(names, values[:n], strict=True), ("the sync it yields", y)]:
            try:
                self.s.keys.key((v,))
            except (Unkeyable, RecursionError):
                holder = name if name.startswith("the ") else f"local variable {name!r}"
                break
        return CompileError(f"b-thread {self.spec.name} ({self.code.co_filename}:{line}): {holder} holds {what}, "
                            "which cannot be written faithfully as a state")

    def _same_start(self, runs: list[tuple]) -> Any:
        """The true key the two starts agree on (`run` compares the two runs of each transition likewise)."""
        keys = [self._key(g, out) for g, out in runs]
        if keys[0] != keys[1]:
            raise CompileError(f"b-thread {self.spec.name} ({self.where}) starts differently on two runs (randomness, "
                               "time or outside input?): a b-thread must be a function of its arguments and the events "
                               "it is given")
        return keys[0]

    # -- nodes ------------------------------------------------------------------------------------------------
    def _add(self, run: tuple, parent: int, event: Event | None, key: Any = None) -> int:
        gen, out = run
        key = self._key(gen, out) if key is None else key
        k = self.by_key.get(key)
        if k is not None:
            self._discard(gen)
            return k
        if len(self.nodes) >= self.s.limit:
            raise CompileError(f"b-thread {self.spec.name} ({self.where}) has more than {self.s.limit} states; "
                               "raise the limit with --max-bthread-states, or abstract its locals")
        node = _Node(parent, event, key)
        k = len(self.nodes)
        if out[0] == "sync":
            node.sync, node.gen, node.values = out[1], gen, frames.slots(gen)[2]
            node.design = self._design(gen)
        else:
            self._discard(gen)
            node.design = out if out[0] == "done" else ("fail", out[1], out[2])
            node.fail = None if out[0] == "done" else out[2]
        self.by_key[key] = k
        self.nodes.append(node)
        if node.sync is not None:
            self.requested |= node.sync.request
            node.reacts |= node.sync.request
            self.pending.extend((k, e) for e in sorted(node.sync.request, key=str))
            self._follow(k, self.s.alphabet)
        return k

    def _design(self, gen: Any) -> tuple:
        """The reported key (docs/SEMANTICS.md): for each frame down the ``yield from`` chain, the yield's
        position and locals."""
        parts = []
        while gen is not None and type(gen).__name__ == "generator" and gen.gi_frame is not None:
            code = gen.gi_code
            _, lasti, values = frames.slots(gen)
            names, kinds, n = frames.slot_names(code)
            line, col = frames.position(code, lasti)
            local = []
            for name, kind, v in zip(names, kinds, values[:n], strict=True):
                if kind == "free" or v is frames.NULL:
                    continue
                if kind == "cell":
                    try:
                        v = v.cell_contents
                    except ValueError:
                        continue
                if type(v) in SCALAR_TYPES:
                    local.append((name, v))
                    continue
                if _identity_only(v) and id(v) not in self.s.audit.constants.names:
                    raise CompileError(
                        f"b-thread {self.spec.name} ({code.co_filename}:{line}): local variable {name!r} holds "
                        f"a {type(v).__name__} created inside the b-thread, which can only be compared by "
                        "identity; keep plain values in locals (numbers, strings, tuples, Events, frozen "
                        "dataclasses), or define functions outside the b-thread")
                try:
                    local.append((name, freeze(v, self.s.audit.constants.names)))
                except Unfreezable as u:
                    raise CompileError(
                        f"b-thread {self.spec.name} ({code.co_filename}:{line}): local variable {name!r} holds "
                        f"{u.what}, which can only be compared by identity; keep plain values in locals "
                        "(numbers, strings, tuples, Events, frozen dataclasses)") from None
            parts.append((code.co_filename, line, col, tuple(sorted(local))))
            gen = gen.gi_yieldfrom
        return tuple(parts)

    def _discard(self, gen: Any) -> None:
        """Let go of a generator without running `finally` code: its own, or that of the generators it
        holds on its stack (`yield from`, a `for` loop over a generator). Replaying, they wait till the end."""
        if self.s.copier is None:
            self.s.graveyard.append(gen)
        else:
            self.s.copier.r.discard(gen)

    def _path(self, k: int) -> list[int]:
        """The nodes from the initial one down to k, along the prefixes that first reached them."""
        out = []
        while k >= 0:
            out.append(k)
            k = self.nodes[k].parent
        return out[::-1]

    def _prefix(self, k: int | None) -> list[Event]:
        out = []
        while k is not None and k >= 0:
            n = self.nodes[k]
            if n.event is not None:
                out.append(n.event)
            k = n.parent
        return out[::-1]

    # -- transitions ------------------------------------------------------------------------------------------
    def _generator_at(self, k: int) -> Any:
        """A new generator in node k's state, the pristine one untouched."""
        node = self.nodes[k]
        copier = self.s.copier
        if copier is not None:
            if node.shared:
                return copier.r.clone(node.gen, node.values)
            try:
                values = copier.copy_slots(node.values)
                gen = copier.r.clone(node.gen, values)
            except CannotCopy as exc:
                raise CannotResume(str(exc)) from None
            if copier.generic and self._frame_key(gen) != self._node_frame_key(node):
                raise CannotResume("a value whose copy differs from the original")
            if node.shared is None:  # every value constant or deeply immutable (as the copier judged): it stays so
                node.shared = not copier.generic and all(map(operator.is_, values, node.values))
            return gen
        gen, out = self._start()
        path = self._path(k)
        for parent, child in zip(path, path[1:], strict=False):
            if out[0] != "sync":
                raise self._nondeterministic(k, None)
            out = self._run(gen, self.nodes[child].event, parent)
        if out[0] != "sync" or self._frame_key(gen) != self._node_frame_key(node):
            raise self._nondeterministic(k, None)
        return gen

    def _frame_key(self, gen: Any) -> tuple:
        _, lasti, values = frames.slots(gen)
        return (lasti,) + self.s.keys.key(values)

    def _node_frame_key(self, node: _Node) -> tuple:
        if node.frame_key is None:
            node.frame_key = self._frame_key(node.gen)
        return node.frame_key

    def _follow(self, k: int, events: set[Event]) -> None:
        """Queue the transitions of node k on the alphabet `events` it waits for."""
        n = self.nodes[k]
        for e in sorted(self.members(n.sync.wait_for, events, "wait_for", k) - n.reacts, key=str):
            n.reacts.add(e)
            self.pending.append((k, e))

    def react_to(self, events: set[Event]) -> None:
        """Newly known alphabet events: follow the states that wait for them."""
        for k, n in enumerate(self.nodes):
            if n.sync is not None:
                self._follow(k, events)

    def members(self, s: Any, events: set[Event], what: str, k: int) -> set[Event]:
        """The events of `events` (alphabet events) in `s`: a frozenset of Events, or an EventSet evaluated as at
        the yield. An EventSet's members are found once per value of the set (its key) and alphabet event."""
        if not isinstance(s, EventSet):
            return s & events
        cache_key = self.s.member_keys.key((s,))
        entry = self.s.members.get(cache_key)
        if entry is None:
            entry = self.s.members[cache_key] = [0, set()]
        order = self.s.order
        if entry[0] < len(order):
            guard = self.s.guard
            guard.on()
            try:
                for e in order[entry[0]:]:
                    if e in s:
                        entry[1].add(e)
            except Nondeterminism as exc:
                raise CompileError(f"b-thread {self.spec.name} ({self._user_line(exc)}): the {what} EventSet "
                                   f"{s.name} called {exc}, a source of nondeterminism") from None
            except Exception as exc:  # noqa: BLE001
                raise CompileError(f"b-thread {self.spec.name} ({self.where}, {self.label(k)}): the {what} "
                                   f"EventSet {s.name} raised {type(exc).__name__}: {exc} on event {e}") from None
            finally:
                guard.off()
            entry[0] = len(order)
        return entry[1] if events is self.s.alphabet else entry[1] & events

    def run(self) -> int:
        """Follow every pending transition (each on two fresh generators); how many there were."""
        s, nodes, pending = self.s, self.nodes, self.pending
        done = 0
        while pending:
            k, e = pending.popleft()
            node = nodes[k]
            if e in node.edges:
                continue
            gen = self._generator_at(k)
            out = self._run(gen, e, k)
            twin = self._generator_at(k)
            twin_out = self._run(twin, e, k)
            key = self._key(gen, out)
            if self._key(twin, twin_out) != key:
                raise self._nondeterministic(k, e)
            self._discard(twin)
            node.edges[e] = self._add((gen, out), k, e, key)
            self.transitions += 1
            done += 1
            s.audit.step(self, k, e)
            if self.transitions & 1023 == 0:
                if gc.get_count()[0] > _YOUNG_MAX:  # cyclic garbage of user code: the young generations only
                    gc.collect(1)
                s.watchdog.check()
                if s.progress is not None:
                    s.progress(self.spec.name, len(self.nodes), self.transitions)
        return done

    def verify_pristine(self) -> None:
        """Every pristine generator still has the state it was keyed by (nothing shared was changed)."""
        for n in self.nodes:
            if n.gen is not None and self._key(n.gen, ("sync", n.sync)) != n.key:
                raise CompileError(f"b-thread {self.spec.name} ({self.where}): a state changed after its yield "
                                   "(an EventSet predicate with side effects, or state shared between states)")

    def label(self, k: int) -> str:
        n = self.nodes[k]
        if n.sync is None:
            return "done" if n.fail is None else f"failed at line {n.design[1]}: {n.fail}"
        return f"line {n.design[0][1]}"

    def finish(self) -> None:
        """Let go of the pristine generators (without running their `finally` code)."""
        for n in self.nodes:
            if n.gen is not None:
                self._discard(n.gen)
                n.gen, n.values = None, ()
