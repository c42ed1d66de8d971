"""Compile Python b-threads to explicit LTSs (`CompiledProgram`), with docs/SEMANTICS.md's state identity.

Each b-thread is explored on its own, breadth-first, one local transition at a time (thread.py): a state
keeps its suspended generator, and each outgoing event runs on a copy of it (`_resume.clone`, native.py),
so a transition costs O(1) generator steps; where the copy cannot be made exactly the b-thread is replayed
from its start instead (O(depth) per transition), as it is everywhere without the C extension. Underneath,
states are identified by *true keys* (keys.py) that determine the future; the states reported are the
coarsest partition consistent with the future (partition.py). What b-threads may only read is watched
(constants.py): a change is refused, and so are calls of random, clocks and the like.

The alphabet is the least fixed point of requested events: when a b-thread requests a new event, every
b-thread's `wait_for` predicates are evaluated on it and the states it reaches are explored too.
"""

from __future__ import annotations

import dataclasses
import gc
import sys
import time
from collections.abc import Callable

from ..bthreads import BProgram
from ..errors import CompileError, CompileTimeout, InvalidArgument
from ..events import Event
from ..limits import STEP_SECONDS, TimeLimit, Watchdog
from ..program import CompiledProgram
from . import native
from .constants import Constants, Guard
from .frames import STACK_SUPPORTED
from .keys import Copier, Immutables, Keys
from .partition import refine, states
from .thread import Audit, CannotResume, Shared, ThreadCompiler

__all__ = ["compile_program", "refine", "DEFAULT_MAX_BTHREAD_STATES", "CompileReport"]

DEFAULT_MAX_BTHREAD_STATES = 200_000

Progress = Callable[[str, int, int], None]  # (b-thread, its local states so far, transitions so far)


class CompileReport(list):
    """One line per b-thread compiled by replaying rather than resuming, and why (shown with ``-v``)."""


def compile_program(program: BProgram, *, max_bthread_states: int = DEFAULT_MAX_BTHREAD_STATES,
                    strategy: str | None = None, resume: bool | None = None, deadline: float | None = None,
                    step_seconds: float = STEP_SECONDS, progress: Progress | None = None,
                    report: CompileReport | None = None) -> CompiledProgram:
    """Compile every b-thread of `program` to an LTS over the program's alphabet.

    `resume`: copy suspended generators (True), replay them (False), or copy where the C extension can be
    had (None). `deadline`: a `time.monotonic()` time; `step_seconds`: how long one step of a b-thread may
    run without yielding. Limits reached give `CompileError`.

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
                           f"generators' frames); this is {sys.implementation.name} {sys.version.split()[0]}; "
                           "export the model to JSON on a supported interpreter instead")
    if isinstance(max_bthread_states, bool) or not isinstance(max_bthread_states, int) or max_bthread_states < 1:
        raise InvalidArgument(f"max_bthread_states must be a positive int, got {max_bthread_states!r}")
    r = native.load() if resume is not False else None
    if resume and r is None:
        raise CompileError("resuming b-threads needs the _resume extension (CPython 3.11 and a C compiler)")
    t0 = time.perf_counter()
    collecting = gc.isenabled()
    gc.disable()  # full collections would traverse every state kept so far: ThreadCompiler.run collects young ones
    comps: list[ThreadCompiler] = []
    try:
        with Watchdog(deadline, step_seconds) as dog:
            comps, alphabet = _explore(program, max_bthread_states, r, dog, progress, report)
        events = sorted(alphabet, key=str)
        strings = [str(e) for e in events]
        for a, b in zip(events, events[1:], strict=False):
            if str(a) == str(b):
                raise CompileError(f"program {program.name}: two different events {a!r} and {b!r} are both "
                                   f"written {str(a)!r}; give them different names or data")
        index = {e: i for i, e in enumerate(events)}
        threads = [(spec.name, spec.env, *states(c, alphabet, index)) for spec, c in zip(program.bthreads, comps,
                                                                                        strict=True)]
        sources = [c.code.co_filename for c in comps]
        _finish(comps)
        comps = []  # the states' generators go now; the tables are built while collections stay off
        compiled = CompiledProgram.build(program.name, strings, threads, events, strategy, 0.0, sources,
                                         tuple(map(str, program.meta.get("notes", ()))))
        del threads  # the specs go before collections resume too (a first collection would traverse them)
    except TimeLimit:
        raise CompileTimeout(f"program {program.name}: stopped at the time limit while compiling") from None
    finally:
        _finish(comps)
        if collecting:
            gc.enable()
    return dataclasses.replace(compiled, compile_seconds=time.perf_counter() - t0)


def _explore(program: BProgram, limit: int, r, dog: Watchdog, progress: Progress | None,
             report: CompileReport | None) -> tuple[list[ThreadCompiler], set[Event]]:
    """Every b-thread's local states over the alphabet's fixed point; those that cannot resume replay."""
    constants = Constants(program.bthreads)
    audit = Audit(constants)
    immutables = Immutables(constants.objects)
    keys = Keys(constants.objects, immutables)
    guard = Guard()
    alphabet: set[Event] = set()
    order: list[Event] = []
    members: dict = {}
    member_keys = Keys(constants.objects)  # an event set's key on its own: its own verdicts on immutability
    comps: list[ThreadCompiler] = []
    try:
        for spec in program.bthreads:
            copier = Copier(constants.objects, r, immutables) if r is not None else None
            comps.append(ThreadCompiler(spec, Shared(audit, keys, copier, guard, dog, limit, alphabet, members,
                                                     member_keys, progress, order)))
        while True:
            for k, c in enumerate(comps):
                try:
                    c.run()
                except CannotResume as why:
                    if report is not None:
                        report.append(f"b-thread {c.spec.name}: replayed, not resumed: {why}")
                    c.finish()
                    audit.since = [step for step in audit.since if step[0] is not c]
                    shared = Shared(audit, keys, None, guard, dog, limit, alphabet, members, member_keys, progress,
                                    order)
                    comps[k] = c = ThreadCompiler(c.spec, shared)
                    c.run()
            new = set().union(*(c.requested for c in comps)) - alphabet
            if not new:
                break
            alphabet |= new
            order.extend(sorted(new, key=str))
            for c in comps:
                c.react_to(new)
        audit.check()
        for c in comps:
            c.verify_pristine()
        for imm in (immutables, member_keys.imm):
            fn = imm.rebound()
            if fn is not None:
                raise CompileError(f"{fn.__qualname__} ({fn.__code__.co_filename}:{fn.__code__.co_firstlineno}): "
                                   "a cell of this closure was rebound while compiling, though no code of it "
                                   "stores to it (its cell_contents set?): the states that shared it cannot be "
                                   "told apart")
    except BaseException:
        _finish(comps)  # compile_program's list is still empty
        raise
    return comps, alphabet


def _finish(comps: list[ThreadCompiler]) -> None:
    """Let go of every generator; replayed ones may run `finally` code now, which no longer matters."""
    old = sys.unraisablehook
    sys.unraisablehook = lambda u: None
    try:
        for c in comps:
            c.finish()
            c.s.graveyard.clear()
            c.s.close()
    finally:
        sys.unraisablehook = old
