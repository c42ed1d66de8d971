"""Time limits that hold inside user code: `--max-seconds` through import, compile and exploration, and the
rule that a b-thread step (from one yield to the next) may not run for more than `STEP_SECONDS`.

`Watchdog` arms a 0.1 s interval timer (SIGALRM, in the main thread) whose handler raises `TimeLimit` or
`StepLimit` wherever Python is running, user code included (a `while True: pass` too). The handler counts
timer ticks rather than reading a clock, so that the compiler's guard against clock reads in user code does
not refuse it. Elsewhere, or where signals are not available, `Watchdog.check()` between steps is what
holds the limits.
"""

from __future__ import annotations

import signal
import threading
import time
from types import TracebackType

__all__ = ["STEP_SECONDS", "TimeLimit", "StepLimit", "Watchdog", "deadline_after"]

STEP_SECONDS = 5.0
_TICK = 0.1


class TimeLimit(BaseException):
    """The deadline passed (a BaseException: user code's ``except Exception`` does not swallow it)."""


class StepLimit(BaseException):
    """A b-thread ran for more than the step limit without yielding."""


def deadline_after(seconds: float | None) -> float | None:
    """The `time.monotonic()` deadline `seconds` from now (None: no deadline)."""
    return None if seconds is None else time.monotonic() + seconds


class Watchdog:
    """A deadline and a per-step limit, enforced by a timer signal while the watchdog is entered.

    Nested use is fine: an inner watchdog keeps the earlier of the two deadlines and restores the outer one.
    """

    _active: Watchdog | None = None

    def __init__(self, deadline: float | None = None, step_seconds: float = STEP_SECONDS):
        self.deadline = deadline
        self.step_seconds = step_seconds
        self.step_started: int | None = None  # the tick a step of user code started at (set by the compiler)
        self.ticks = 0
        self._deadline_ticks: float | None = None
        self._outer: Watchdog | None = None
        self._old_handler = None

    def __enter__(self) -> Watchdog:
        outer = Watchdog._active
        if outer is not None and outer.deadline is not None:
            self.deadline = outer.deadline if self.deadline is None else min(self.deadline, outer.deadline)
        self._outer = outer
        if self.deadline is not None:
            self._deadline_ticks = (self.deadline - time.monotonic()) / _TICK
        Watchdog._active = self
        if outer is None and threading.current_thread() is threading.main_thread() and hasattr(signal, "setitimer"):
            self._old_handler = signal.signal(signal.SIGALRM, _on_alarm)
            signal.setitimer(signal.ITIMER_REAL, _TICK, _TICK)
        return self

    def __exit__(self, kind: type | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        Watchdog._active = self._outer
        if self._old_handler is not None:
            signal.setitimer(signal.ITIMER_REAL, 0, 0)
            signal.signal(signal.SIGALRM, self._old_handler)

    def check(self) -> None:
        """Raise `TimeLimit` if the deadline has passed (between steps of user code)."""
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise TimeLimit()

    def _tick(self) -> None:
        self.ticks += 1
        if self._deadline_ticks is not None and self.ticks > self._deadline_ticks:
            raise TimeLimit()
        if self.step_started is not None and (self.ticks - self.step_started) * _TICK > self.step_seconds:
            self.step_started = None
            raise StepLimit()


def _on_alarm(signum: int, frame: object) -> None:
    dog = Watchdog._active
    while dog is not None:
        dog._tick()
        dog = dog._outer
