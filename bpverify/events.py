"""Events (hashable, compared by value) and event sets (predicates over events)."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

from .errors import InvalidArgument

__all__ = ["Event", "EventSet", "All", "Nothing", "as_event_set"]


def _item_str(item: Any) -> str:
    if isinstance(item, tuple):
        inner = ",".join(_item_str(x) for x in item)
        return f"({inner},)" if len(item) == 1 else f"({inner})"
    return repr(item)


class Event:
    """An event: a name and a tuple of hashable data, compared by value.

    >>> str(Event("uav", (0, 0))), str(Event("say", ("hi",))), str(Event("A"))
    ('uav(0,0)', "say('hi')", 'A')
    """

    __slots__ = ("name", "data", "_hash", "_str")

    def __init__(self, name: str, data: Any = ()):
        if not isinstance(name, str) or not name:
            raise InvalidArgument(f"Event name must be a non-empty str, got name={name!r}")
        if isinstance(data, list):
            data = tuple(data)
        elif not isinstance(data, tuple):
            data = (data,)
        try:
            h = hash((name, data))
        except TypeError as exc:
            raise InvalidArgument(
                f"Event data must be hashable, got data={data!r} for event {name!r}: use tuples, not lists"
            ) from exc
        _set_name(self, name)
        _set_data(self, data)
        _set_hash(self, h)  # the string is written on first use (most events made by b-threads are not printed)

    def __setattr__(self, key, value):
        raise AttributeError("Event is immutable")

    def __eq__(self, other: object) -> bool:
        """Equal names, data and strings: ``Event("x", (1,))`` and ``Event("x", (True,))`` are two events."""
        if self is other:
            return True
        return (isinstance(other, Event) and self._hash == other._hash and self.name == other.name
                and self.data == other.data and str(self) == str(other))

    def __hash__(self) -> int:
        return self._hash

    def __str__(self) -> str:
        try:
            return self._str
        except AttributeError:
            s = self.name if not self.data else f"{self.name}({','.join(map(_item_str, self.data))})"
            _set_str(self, s)
            return s

    def __repr__(self) -> str:
        return f"Event({self.name!r}, {self.data!r})" if self.data else f"Event({self.name!r})"

    def __lt__(self, other: Event) -> bool:
        return str(self) < str(other)

    def __reduce__(self):
        return (Event, (self.name, self.data))


_set_name, _set_data, _set_hash, _set_str = (Event.__dict__[k].__set__ for k in ("name", "data", "_hash", "_str"))


class EventSet:
    """A set of events given by a predicate; supports ``|``, ``&``, ``-`` and ``~``.

    >>> moves = EventSet(lambda e: e.name == "move", name="moves")
    >>> Event("move", (1, 2)) in moves, Event("land") in moves, Event("land") in ~moves
    (True, False, True)
    """

    __slots__ = ("predicate", "name")

    def __init__(self, predicate: Callable[[Event], bool], name: str | None = None):
        if not callable(predicate):
            raise InvalidArgument(f"EventSet takes a predicate (a callable), got {predicate!r}")
        self.predicate = predicate
        self.name = name or getattr(predicate, "__name__", "EventSet")

    def __contains__(self, event: Event) -> bool:
        return bool(self.predicate(event))

    def __or__(self, other: Any) -> EventSet:
        b = as_event_set(other)
        return EventSet(lambda e: e in self or e in b, f"({self.name} | {b.name})")

    def __and__(self, other: Any) -> EventSet:
        b = as_event_set(other)
        return EventSet(lambda e: e in self and e in b, f"({self.name} & {b.name})")

    def __sub__(self, other: Any) -> EventSet:
        b = as_event_set(other)
        return EventSet(lambda e: e in self and e not in b, f"({self.name} - {b.name})")

    def __invert__(self) -> EventSet:
        return EventSet(lambda e: e not in self, f"~{self.name}")

    def __repr__(self) -> str:
        return f"EventSet({self.name})"


All = EventSet(lambda e: True, "All")
Nothing = EventSet(lambda e: False, "Nothing")


def as_event_set(value: Any) -> EventSet:
    """An EventSet for an Event, an iterable of Events, or an EventSet."""
    if isinstance(value, EventSet):
        return value
    if isinstance(value, Event):
        return EventSet(lambda e: e == value, str(value))
    if isinstance(value, Iterable):
        events = frozenset(value)
        return EventSet(lambda e: e in events, "{" + ",".join(sorted(map(str, events))) + "}")
    raise InvalidArgument(f"expected an Event, an iterable of Events or an EventSet, got {value!r}")
