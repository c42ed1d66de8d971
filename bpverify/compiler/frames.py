"""Reading a suspended generator's frame: its slots (locals, cells, free variables, value stack) and position.

With the `_resume` extension (native.py) the frame is read in C; without it, through ctypes, on CPython
3.11-3.13, whose `_PyInterpreterFrame` keeps the slots in `localsplus` after eight pointers and `stacktop`.
"""

from __future__ import annotations

import ctypes
import inspect
import sys
import types
from typing import Any

from . import native

__all__ = ["STACK_SUPPORTED", "NULL", "slots", "slot_names", "position", "set_layout"]

STACK_SUPPORTED = sys.implementation.name == "cpython" and (3, 11) <= sys.version_info[:2] <= (3, 13)
_R = native.load()
NULL: Any = _R.NULL if _R is not None else object()  # an unbound local's slot
_STATES = {inspect.GEN_CREATED: -2, inspect.GEN_SUSPENDED: -1, inspect.GEN_RUNNING: 0, inspect.GEN_CLOSED: 1}


class _Frame(ctypes.Structure):
    _fields_ = [("ob_refcnt", ctypes.c_ssize_t), ("ob_type", ctypes.c_void_p),
                ("f_back", ctypes.c_void_p), ("f_frame", ctypes.c_void_p)]


def _slots_ctypes(gen: types.GeneratorType) -> tuple[int, int, tuple]:
    state = _STATES[inspect.getgeneratorstate(gen)]
    frame = gen.gi_frame
    if frame is None or state >= 0:
        return state, -1, ()
    iframe = _Frame.from_address(id(frame)).f_frame
    top = ctypes.c_int.from_address(iframe + 8 * ctypes.sizeof(ctypes.c_void_p)).value
    base = iframe + 9 * ctypes.sizeof(ctypes.c_void_p)
    out = []
    for k in range(top):
        p = ctypes.c_void_p.from_address(base + k * ctypes.sizeof(ctypes.c_void_p)).value
        out.append(ctypes.cast(p, ctypes.py_object).value if p else NULL)
    return state, frame.f_lasti // 2, tuple(out)


slots = _R.slots if _R is not None else _slots_ctypes
"""(frame state, last instruction in code units, slot values) of a generator: state -2 created, -1
suspended, 0 running, 1 or more finished (then no slots)."""


_NAMES: dict[types.CodeType, tuple[tuple[str, ...], tuple[str, ...], int]] = {}


def slot_names(code: types.CodeType) -> tuple[tuple[str, ...], tuple[str, ...], int]:
    """(slot names, kinds: "local" | "cell" | "free", number of named slots) of a code object's frame."""
    hit = _NAMES.get(code)
    if hit is None:
        cells = set(code.co_cellvars)
        names = list(code.co_varnames) + [c for c in code.co_cellvars if c not in code.co_varnames]
        kinds = ["cell" if n in cells else "local" for n in names] + ["free"] * len(code.co_freevars)
        names += list(code.co_freevars)
        hit = _NAMES[code] = (tuple(names), tuple(kinds), len(names))
    return hit


_POSITIONS: dict[types.CodeType, list] = {}


def position(code: types.CodeType, lasti: int) -> tuple[int, int]:
    """(line, column) of the instruction at `lasti` (code units): for a suspended generator, its yield."""
    table = _POSITIONS.get(code)
    if table is None:
        table = _POSITIONS[code] = list(code.co_positions())
    line, _, col, _ = table[lasti]
    return line or code.co_firstlineno, col or 0


class _SetObject(ctypes.Structure):
    _fields_ = [("ob_refcnt", ctypes.c_ssize_t), ("ob_type", ctypes.c_void_p), ("fill", ctypes.c_ssize_t),
                ("used", ctypes.c_ssize_t), ("mask", ctypes.c_ssize_t), ("table", ctypes.c_void_p),
                ("hash", ctypes.c_ssize_t), ("finger", ctypes.c_ssize_t)]


def _set_layout_ctypes(s: set | frozenset) -> tuple:
    """The same as `_resume.set_layout`, through ctypes (PySetObject is the same in 3.11-3.13)."""
    so = _SetObject.from_address(id(s))
    used, dummies = [], []
    entry = 2 * ctypes.sizeof(ctypes.c_void_p)
    for i in range(so.mask + 1):
        p = ctypes.c_void_p.from_address(so.table + i * entry).value
        if p is None:
            continue
        h = ctypes.c_ssize_t.from_address(so.table + i * entry + ctypes.sizeof(ctypes.c_void_p)).value
        (dummies if h == -1 else used).append(i)  # no element hashes to -1: CPython reserves it for dummies
    return so.mask, so.fill, so.finger, tuple(used), tuple(dummies)


set_layout = _R.set_layout if _R is not None else _set_layout_ctypes
"""(mask, fill, finger, slots of the elements in iteration order, dummy slots) of a set's hash table."""
