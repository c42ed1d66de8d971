"""The trusted kernel: the semantics of docs/SEMANTICS.md, written to be read, and a re-check of every
piece of evidence.

Nothing here is fast or clever. Engines produce counterexamples; `Kernel.recheck` replays each one against
the rules below and raises `KernelError` if it does not reach the violation it claims.
"""

from __future__ import annotations

import math
from functools import cached_property

from .errors import KernelError
from .explorer.result import Violation
from .program import CompiledProgram, StateSpec

__all__ = ["Kernel"]

State = tuple[int, ...]


class Kernel:
    """The semantics of a compiled program, one product state at a time."""

    def __init__(self, program: CompiledProgram):
        self.program = program
        self.names = [b.name for b in program.bthreads]
        self.env = [b.env for b in program.bthreads]

    @cached_property
    def _specs(self) -> list[list[StateSpec]]:
        return [[b.state_spec(s) for s in range(b.n_states)] for b in self.program.bthreads]

    def spec(self, i: int, s: int) -> StateSpec:
        return self._specs[i][s]

    def initial(self) -> State:
        return tuple(b.initial for b in self.program.bthreads)

    def requested(self, state: State) -> set[int]:
        return set().union(*(self.spec(i, s).request for i, s in enumerate(state)))

    def blocked(self, state: State) -> set[int]:
        return set().union(*(self.spec(i, s).block for i, s in enumerate(state)))

    def enabled(self, state: State) -> set[int]:
        """Requested by some b-thread and blocked by none; nothing is enabled in a failed state."""
        if self.failed(state) is not None:
            return set()
        return self.requested(state) - self.blocked(state)

    def total_cost(self, state: State, e: int) -> float:
        return math.fsum(self.spec(i, s).cost.get(e, 0.0) for i, s in enumerate(state))

    def selectable(self, state: State, strategy: str) -> set[int]:
        """The events a strategy explores: all enabled ones, or env events plus the cheapest system event."""
        enabled = self.enabled(state)
        if strategy == "all" or not enabled:
            return enabled
        env_events = set().union(*(self.spec(i, s).request for i, s in enumerate(state) if self.env[i]))
        chosen = enabled & env_events
        system = enabled - env_events
        if system:
            events = self.program.events
            chosen.add(min(system, key=lambda e: (self.total_cost(state, e), events[e])))
        return chosen

    def step(self, state: State, e: int) -> State:
        """Every b-thread that requests or waits for `e` moves; the others stay."""
        out = []
        for i, s in enumerate(state):
            sp = self.spec(i, s)
            out.append(sp.next[e] if e in sp.request or e in sp.wait_for else s)
        return tuple(out)

    def failed(self, state: State) -> tuple[int, str] | None:
        for i, s in enumerate(state):
            msg = self.spec(i, s).fail
            if msg is not None:
                return i, msg
        return None

    def is_deadlock(self, state: State) -> bool:
        return self.failed(state) is None and bool(self.requested(state)) and not self.enabled(state)

    def is_terminal(self, state: State) -> bool:
        return self.failed(state) is None and not self.requested(state)

    def hot(self, state: State) -> list[int]:
        return [i for i, s in enumerate(state) if self.spec(i, s).hot]

    def replay(self, trace: tuple[int, ...], strategy: str) -> list[State]:
        """The states visited by `trace`; every step must be selectable under `strategy`."""
        states = [self.initial()]
        for k, e in enumerate(trace):
            if e not in self.selectable(states[-1], strategy):
                ev = self.program.events[e] if 0 <= e < self.program.n_events else e
                raise KernelError(f"step {k + 1} of the trace: event {ev} is not selectable "
                                  f"under strategy {strategy!r}")
            states.append(self.step(states[-1], e))
        return states

    def recheck(self, v: Violation, strategy: str) -> None:
        """Raise KernelError unless replaying `v.trace` reaches the violation `v` claims."""
        states = self.replay(v.trace, strategy)
        last = states[-1]
        where = f"{v.kind} counterexample of {self.program.name!r}"
        if v.kind == "deadlock":
            if not self.is_deadlock(last):
                raise KernelError(f"{where}: the last state is not a deadlock")
        elif v.kind == "assertion":
            f = self.failed(last)
            if f is None or self.names[f[0]] != v.bthread or f[1] != v.message:
                raise KernelError(f"{where}: the last state is not a failure of {v.bthread}: {v.message}")
        elif v.kind == "hot-terminal":
            if not (self.is_terminal(last) or self.is_deadlock(last)):
                raise KernelError(f"{where}: the last state is neither terminal nor a deadlock")
            if v.bthread not in [self.names[i] for i in self.hot(last)]:
                raise KernelError(f"{where}: {v.bthread} is not hot in the last state")
        elif v.kind == "hot-cycle":
            c = v.cycle_start
            if c is None or not 0 <= c < len(v.trace) or states[c] != last:
                raise KernelError(f"{where}: the trace does not return to the state at cycle_start={c}")
            if v.bthread not in self.names:
                raise KernelError(f"{where}: no b-thread named {v.bthread!r}")
            i = self.names.index(v.bthread)
            if not all(self.spec(i, st[i]).hot for st in states[c:]):
                raise KernelError(f"{where}: {v.bthread} is not hot throughout the cycle")
        else:
            raise KernelError(f"unknown violation kind {v.kind!r}")
