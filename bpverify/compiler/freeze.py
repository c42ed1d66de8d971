"""Freezing b-thread locals into hashable values: the *reported* state identity (docs/SEMANTICS.md).

The reported state identity compares locals *by value* after freezing (list → tuple, dict → sorted items,
set → frozenset, events by value). A value that can only be compared by identity cannot be frozen:
`Unfreezable` says which, and the compiler turns that into a refusal naming the variable.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import types
from typing import Any

import numpy as np

from ..bthreads import Sync
from ..events import Event, EventSet

__all__ = ["Unfreezable", "freeze"]

_SCALARS = (type(None), bool, int, float, complex, str, bytes, Event, range, type(Ellipsis))
SCALAR_TYPES = frozenset(_SCALARS)  # values that freeze to themselves
_ITERATORS = {
    "list_iterator", "tuple_iterator", "range_iterator", "longrange_iterator", "str_ascii_iterator",
    "str_iterator", "dict_keyiterator", "dict_valueiterator", "dict_itemiterator", "set_iterator",
    "list_reverseiterator", "enumerate", "zip", "reversed", "bytes_iterator", "count", "repeat",
}
_MEMO: dict[int, tuple[Any, Any]] = {}
_IMMUTABLE = (frozenset, Sync)  # deeply immutable in practice (a tuple may hold a list: not memoised)


class Unfreezable(Exception):
    """A value that can only be compared by identity (``what`` describes it)."""

    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


def freeze(value: Any, external: dict[int, str] | None = None, _depth: int = 0) -> Any:
    """A hashable value equal for equal inputs; objects listed in `external` (by id) freeze to their name.

    >>> freeze([1, {"b": 2, "a": {3}}])
    (1, ('dict', (('a', frozenset({3})), ('b', 2))))
    """
    if _depth > 50:
        raise Unfreezable("a value nested more than 50 levels deep")
    d = _depth + 1
    t = type(value)
    if t in SCALAR_TYPES or t is tuple and all(type(x) in SCALAR_TYPES for x in value):
        return value  # a tuple of scalars (a cell) freezes to itself
    if isinstance(value, _SCALARS):
        return value
    if isinstance(value, _IMMUTABLE):  # memoised by identity: b-threads carry the same big values along
        hit = _MEMO.get(id(value))
        if hit is not None and hit[0] is value:
            return hit[1]
        out = _freeze_immutable(value, external, d)
        if len(_MEMO) > 50_000:
            _MEMO.clear()
        _MEMO[id(value)] = (value, out)
        return out
    if isinstance(value, (tuple, list)):
        return tuple(freeze(x, external, d) for x in value)
    if isinstance(value, (set, frozenset)):
        return frozenset(freeze(x, external, d) for x in value)
    if isinstance(value, (dict, types.MappingProxyType)):
        items = [(freeze(k, external, d), freeze(v, external, d)) for k, v in value.items()]
        try:
            return ("dict", tuple(sorted(items)))
        except TypeError:
            return ("dict", frozenset(items))
    if isinstance(value, enum.Enum):
        return value
    if isinstance(value, EventSet):
        return ("EventSet", value.name, freeze(value.predicate, external, d))
    if isinstance(value, np.generic):
        return value.item()
    if external and id(value) in external:
        return ("external", external[id(value)])
    if isinstance(value, np.ndarray):
        return ("ndarray", value.dtype.str, value.shape, value.tobytes())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _freeze_fields(value, external, d)
    if isinstance(value, types.FunctionType):
        cells = tuple(freeze(c.cell_contents, external, d) for c in value.__closure__ or ())
        return ("function", value.__code__, freeze(value.__defaults__, external, d), cells)
    if isinstance(value, types.MethodType):
        return ("method", freeze(value.__func__, external, d), freeze(value.__self__, external, d))
    if isinstance(value, types.BuiltinFunctionType) and not isinstance(value.__self__, (types.ModuleType,
                                                                                        type(None))):
        return ("method", value.__name__, freeze(value.__self__, external, d))
    if isinstance(value, (types.BuiltinFunctionType, type, types.ModuleType, types.MethodDescriptorType,
                          types.WrapperDescriptorType, types.ClassMethodDescriptorType)):
        return value
    if isinstance(value, BaseException):
        return (type(value), freeze(value.args, external, d))
    if type(value).__name__ in _ITERATORS and hasattr(value, "__reduce__"):
        return (type(value).__name__, freeze(value.__reduce__()[1:], external, d))
    if type(value).__eq__ is not object.__eq__:
        if type(value).__hash__ is not None:
            return value
        return ("equal to", type(value), _equality_class(value))
    raise Unfreezable(f"a {type(value).__name__} object")


_CLASSES: dict[type, list[Any]] = {}  # per type, one representative of each value of unhashable objects seen


def _equality_class(value: Any) -> int:
    """The index of `value`'s class under its own ``__eq__`` among the unhashable values seen so far."""
    seen = _CLASSES.setdefault(type(value), [])
    for k, other in enumerate(seen):
        if value == other:
            return k
    seen.append(copy.deepcopy(value))  # a copy: the value itself may change later
    return len(seen) - 1


def _freeze_immutable(value: Any, external: dict[int, str] | None, d: int) -> Any:
    if isinstance(value, frozenset):
        return frozenset(freeze(x, external, d) for x in value)
    return _freeze_fields(value, external, d)


def _freeze_fields(value: Any, external: dict[int, str] | None, d: int) -> Any:
    """A dataclass instance by its type and its frozen fields."""
    return (type(value), tuple(freeze(getattr(value, f.name), external, d) for f in dataclasses.fields(value)))
