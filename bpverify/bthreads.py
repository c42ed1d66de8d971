"""The authoring API: `sync` statements, `@bthread` specs, `BProgram`, `assert_that`."""

from __future__ import annotations

import functools
import inspect
import weakref
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .errors import InvalidArgument
from .events import Event, EventSet, _item_str

__all__ = ["Sync", "sync", "bthread", "BThreadSpec", "BProgram", "assert_that", "Memo"]


def _events(value: Any, arg: str) -> frozenset[Event]:
    if value is None:
        return frozenset()
    if isinstance(value, Event):
        return frozenset((value,))
    if isinstance(value, EventSet):
        raise InvalidArgument(
            f"sync({arg}=...) got an EventSet ({value!r}); a request must name its events: "
            "pass an Event or a list of Events (EventSets are for wait_for and block)"
        )
    if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
        raise InvalidArgument(f"sync({arg}=...) expects an Event or an iterable of Events, got {value!r}")
    out = frozenset(value)
    for e in out:
        if not isinstance(e, Event):
            raise InvalidArgument(
                f"sync({arg}=...) expects Events, got {e!r} (type={type(e).__name__}); wrap it as Event(...)"
            )
    return out


def _event_set(value: Any, arg: str) -> frozenset[Event] | EventSet:
    if isinstance(value, EventSet):
        return value
    return _events(value, arg)


@dataclass(frozen=True)
class Sync:
    """What a b-thread yields: its requested, waited-for and blocked events, hotness and event costs
    (read-only: `sync()` gives one object for equal statements whose costs name the same Event objects)."""

    request: frozenset[Event]
    wait_for: frozenset[Event] | EventSet
    block: frozenset[Event] | EventSet
    hot: bool = False
    cost: Mapping[Event, float] = field(default_factory=dict)


def sync(request: Any = None, wait_for: Any = None, block: Any = None, hot: bool = False,
         cost: Mapping[Event, float] | None = None) -> Sync:
    """A synchronisation point: ``yield sync(...)`` suspends the b-thread and returns the selected event.

    >>> s = sync(request=Event("A"), block=[Event("B")], hot=True)
    >>> sorted(map(str, s.request)), s.hot
    (['A'], True)
    """
    if not isinstance(hot, bool):
        raise InvalidArgument(f"sync(hot=...) expects a bool, got hot={hot!r}")
    costs: dict[Event, float] = {}
    if cost is not None:
        if not isinstance(cost, Mapping):
            raise InvalidArgument(f"sync(cost=...) expects a mapping from Event to number, got {cost!r}")
        if set(map(type, cost)) <= _EVENT and set(map(type, cost.values())) <= _FLOAT:  # checked at C speed
            costs = dict(cost)
        else:
            for e, c in cost.items():
                if not isinstance(e, Event) or isinstance(c, bool) or not isinstance(c, (int, float)):
                    raise InvalidArgument(f"sync(cost=...) maps Events to numbers, got {e!r}: {c!r}")
                costs[e] = float(c)
    req, wait, blk = _events(request, "request"), _event_set(wait_for, "wait_for"), _event_set(block, "block")
    key = (req, wait, blk, hot, tuple(map(id, costs)), tuple(costs.values()))  # the costs' events by identity:
    # the sync they are interned with keeps them alive, and equal events given as other objects only miss
    ref = _SYNCS.get(key)
    s = None if ref is None else ref()
    if s is None:
        s = Sync(req, wait, blk, hot, MappingProxyType(costs))
        _SYNCS[key] = weakref.ref(s, functools.partial(_forget, _SYNCS, key))
    return s


def _forget(syncs: dict, key: tuple, ref: weakref.ref) -> None:
    """A sync statement no one holds any more: let go of its entry (unless a new one took its place)."""
    if syncs.get(key) is ref:
        syncs.pop(key, None)


_EVENT, _FLOAT = frozenset({Event}), frozenset({float})
_SYNCS: dict[tuple, weakref.ref] = {}  # equal sync statements are one object while one is in use (the compiler
# keys each object once), by weak reference: a statement no one holds is let go (a WeakValueDictionary's
# Python-level get and set cost more than the rest of sync())


@dataclass(frozen=True)
class BThreadSpec:
    """A b-thread to instantiate: its generator function, arguments, name and environment flag.

    `adapter`, for b-threads written for another library (bpverify.from_bppy), translates what the
    generator yields into a `Sync` (``adapter.to_sync(y)``) and each selected event into what it is sent
    (``adapter.to_user(event)``); the state is still the generator's own."""

    func: Callable[..., Any]
    args: tuple
    kwargs: tuple[tuple[str, Any], ...]
    name: str
    env: bool = False
    adapter: Any = field(default=None, compare=False)

    def instantiate(self):
        """A fresh generator of this b-thread."""
        return self.func(*self.args, **dict(self.kwargs))


def bthread(func: Callable | None = None, *, name: str | None = None, env: bool = False):
    """Mark a generator function as a b-thread; calling it gives a `BThreadSpec`.

    Use as ``@bthread``, ``@bthread(env=True)`` or ``@bthread(name="...")``.
    """

    def wrap(f: Callable) -> Callable[..., BThreadSpec]:
        if inspect.isasyncgenfunction(f) or inspect.iscoroutinefunction(f):
            raise InvalidArgument(f"@bthread expects a generator function, but {f.__qualname__} is an `async def`; "
                                  "write it as a plain `def` that yields sync(...)")
        if not inspect.isgeneratorfunction(f):
            raise InvalidArgument(
                f"@bthread expects a generator function, but {f.__qualname__} has no yield; "
                "write `yield sync(...)` at each synchronisation point"
            )

        def make(*args: Any, **kwargs: Any) -> BThreadSpec:
            try:
                inspect.signature(f).bind(*args, **kwargs)
            except TypeError as exc:
                raise InvalidArgument(f"b-thread {f.__qualname__}: {exc}") from None
            items = list(args) + list(kwargs.values())
            label = name or (f.__name__ if not items else f"{f.__name__}({','.join(map(_item_str, items))})")
            return BThreadSpec(f, tuple(args), tuple(kwargs.items()), label, env)

        make.__wrapped__ = f
        make.__name__ = f.__name__
        make.__qualname__ = f.__qualname__
        make.__doc__ = f.__doc__
        return make

    if func is not None:
        return wrap(func)
    return wrap


class BProgram:
    """A set of b-thread specs run in lock-step."""

    def __init__(self, bthreads: Iterable[BThreadSpec], name: str = "bprogram", meta: dict | None = None):
        self.bthreads = list(bthreads)
        self.name = name
        self.meta = dict(meta or {})  # what the runtime needs beyond the tables (e.g. the world); "notes":
        # sentences a check report shows with the verdict (what the model assumes or accepts)
        seen: set[str] = set()
        for b in self.bthreads:
            if not isinstance(b, BThreadSpec):
                raise InvalidArgument(
                    f"BProgram expects b-thread specs (call the @bthread function), got {b!r}"
                )
            if b.name in seen:
                raise InvalidArgument(
                    f"BProgram {name!r}: two b-threads are named {b.name!r}; give one @bthread(name=...)"
                )
            seen.add(b.name)

    def __repr__(self) -> str:
        return f"BProgram({self.name!r}, {len(self.bthreads)} b-threads)"


def assert_that(condition: Any, message: str = "assertion failed") -> None:
    """Fail the calling b-thread (a safety violation) with `message` unless `condition` holds."""
    if not condition:
        raise AssertionError(message)


class Memo(dict):
    """A dict for memoising pure functions of their keys: what a b-thread reads through it may be computed
    lazily during compilation. The compiler does not watch its contents (all other state that b-threads
    share must stay constant); only store results that depend on nothing but the key."""
