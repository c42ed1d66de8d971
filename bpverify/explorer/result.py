"""What an exploration takes (`Settings`) and returns (`Exploration`, `Violation`), frozen as it leaves."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

__all__ = ["KINDS", "PROPERTIES", "Settings", "StopReason", "Violation", "Exploration"]

KINDS = ("deadlock", "assertion", "hot-cycle", "hot-terminal")
PROPERTIES = {"deadlock": ("deadlock",), "safety": ("assertion",), "liveness": ("hot-cycle", "hot-terminal")}


@dataclass(frozen=True)
class Settings:
    """Options of one exploration: the strategy, the properties checked and the limits."""

    strategy: str = "all"
    properties: frozenset[str] = frozenset(PROPERTIES)
    max_states: int | None = None
    max_seconds: float | None = None
    max_memory: int | None = None  # bytes
    fail_fast: bool = False
    progress: Callable[[int, int, int, float], None] | None = field(default=None, compare=False)
    symmetry: Any = field(default=None, compare=False)  # a symmetry.Group: explore one state per orbit
    keep_states: bool = False  # return the reached states (`Exploration.reached`): certificates, vacuity

    def kinds(self) -> frozenset[str]:
        return frozenset(k for p in self.properties for k in PROPERTIES[p])


class StopReason(Enum):
    """Why an exploration ended; each carries its explanation."""

    COMPLETE = "explored the whole reachable state space"
    FAIL_FAST = "stopped at the first violation (--fail-fast)"
    MAX_STATES = "stopped at max_states: the state space is larger"
    MAX_SECONDS = "stopped at max_seconds: time ran out"
    MAX_MEMORY = "stopped at max_memory: the visited set would not fit"
    UNDECIDED = "stopped: z3 answered unknown, or gave an invariant with quantifiers (symbolic engine)"


@dataclass(frozen=True)
class Violation:
    """One violation: its kind, a trace of event indices from the initial state, and who failed."""

    kind: str
    trace: tuple[int, ...]
    message: str = ""
    bthread: str | None = None
    cycle_start: int | None = None


@dataclass(frozen=True)
class Exploration:
    """The result of one exploration of a compiled program.

    `states` and `transitions` are None where an engine does not count them (the symbolic engine). With
    `Settings.keep_states`, an explicit engine returns `reached`: the (states, b-threads) local states of
    every state it reached (rows in no particular order). A symbolic proof returns `invariants` (see
    `symbolic.explore`)."""

    states: int | None
    transitions: int | None
    violations: tuple[Violation, ...]
    stop: StopReason
    seconds: float
    strategy: str
    properties: frozenset[str]
    depth: int = 0
    engine: str = ""
    peak_bytes: int = 0
    reached: Any = field(default=None, compare=False, repr=False)  # np.ndarray (n, B) or None
    invariants: tuple = field(default=(), compare=False, repr=False)

    @property
    def complete(self) -> bool:
        return self.stop is StopReason.COMPLETE
