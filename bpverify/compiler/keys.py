"""Faithful keys of suspended b-threads, and copies of their state to resume them from.

A *true key* is a flat tuple that determines a suspended generator's future: every value is written with
its type (``1``, ``1.0`` and ``True`` differ, a list is not a tuple, floats by their bits), containers in
their order (dict insertion order; a set's hash-table layout, hence its iteration order now and after any
later operation), mutable objects once and then by reference (so two names for one list differ from two
equal lists, as pickle's memo does), objects with every attribute, functions with their closures, and
generators (loop iterators, ``yield from``) with their own frames. Objects reachable from what a b-thread
may only read (its globals, closure, defaults and arguments: `Externals`) are constants: they are written
by identity and never copied. A value that cannot be written faithfully raises `Unkeyable`.

`Copier` copies a frame's slots for `_resume.clone`: immutable values and constants are shared, the rest is
copied with aliasing kept; a value it can copy only through Python's generic ``__reduce_ex__`` protocol
is flagged, and the compiler then checks the copy's key against the original's.
"""

from __future__ import annotations

import copy
import dis
import enum
import functools
import inspect
import itertools
import struct
import types
from typing import Any

import numpy as np

from ..bthreads import Sync
from ..events import Event, EventSet
from . import frames, native

__all__ = ["Unkeyable", "CannotCopy", "Immutables", "Keys", "Copier", "frame_cells"]

(T_NONE, T_TRUE, T_FALSE, T_INT, T_FLOAT, T_STR, T_BYTES, T_TUPLE, T_LIST, T_DICT, T_SET, T_FROZENSET, T_REF,
 T_EXT, T_CONST, T_EVENT, T_EVENTSET, T_SYNC, T_CELL, T_EMPTY, T_FUNC, T_METHOD, T_BMETHOD, T_GEN, T_NULL,
 T_OBJ, T_REDUCE, T_ARRAY, T_NPSCALAR, T_COMPLEX, T_RANGE, T_INTERN, T_BYTEARRAY, T_EXC) = range(34)

_pack = struct.Struct("<d").pack
_CONST_TYPES = (type, types.ModuleType, types.CodeType, types.BuiltinFunctionType, types.MethodDescriptorType,
                types.WrapperDescriptorType, types.ClassMethodDescriptorType, types.GetSetDescriptorType,
                types.MemberDescriptorType, enum.Enum, type(Ellipsis), type(NotImplemented))
_ATOMIC = frozenset({int, float, bool, str, bytes, type(None), complex, range, Event, types.CodeType, type,
                     types.ModuleType, type(Ellipsis), type(NotImplemented)})
_SEQ_ITERATORS = frozenset(type(iter(x)) for x in ((), [], range(1)))  # rebuilt from their __reduce__
_INTERN_MIN = 4  # tuples and frozensets this long are interned by identity (their keys computed once)
_INTERN_MAX = 200_000


class Unkeyable(Exception):
    """A value whose state cannot be written faithfully (``what`` describes it)."""

    def __init__(self, what: str):
        super().__init__(what)
        self.what = what


class CannotCopy(Exception):
    """A value the copier cannot reproduce exactly: the b-thread is compiled by replaying instead."""


def _plain_class(cls: type) -> bool:
    """Instances are their ``__dict__`` and slots: no custom pickling, copying or builtin base but object."""
    return (cls.__reduce_ex__ is object.__reduce_ex__ and cls.__reduce__ is object.__reduce__
            and getattr(cls, "__getstate__", object.__getstate__) is object.__getstate__
            and not hasattr(cls, "__deepcopy__") and not hasattr(cls, "__setstate__")
            and all(b is object or b.__flags__ & (1 << 9) for b in cls.__mro__))  # Py_TPFLAGS_HEAPTYPE


_SLOTS: dict[type, tuple[str, ...] | None] = {}


def _slot_names(cls: type) -> tuple[str, ...] | None:
    """The slot names of a plain class (None when it is not plain)."""
    if cls in _SLOTS:
        return _SLOTS[cls]
    out: tuple[str, ...] | None = None
    if _plain_class(cls):
        names = []
        for c in cls.__mro__:
            s = c.__dict__.get("__slots__", ())
            names += [s] if isinstance(s, str) else [n for n in s if n not in ("__dict__", "__weakref__")]
        out = tuple(names)
    _SLOTS[cls] = out
    return out


_MISSING = object()
_CLOSED = (Sync, EventSet, types.FunctionType)  # keyed once and shared by copies when deeply immutable


class Immutables:
    """Which values are deeply immutable: tuples and frozensets of such, syncs, event sets, and functions
    whose defaults and closures hold such and none of the frame's own cells (`frame_cells`: ids), and whose
    cells no code rebinds (`rebindable`). Positive verdicts are kept by identity; the objects are kept alive
    with them. `rebound` finds a closure judged so whose cell was rebound all the same (its `cell_contents`
    set directly)."""

    def __init__(self, externals: dict[int, Any]):
        self.ext = externals
        self.known: dict[int, Any] = {}
        self.closures: dict[int, tuple[types.FunctionType, tuple]] = {}  # and their cells' contents then

    def check(self, v: Any, frame_cells: Any) -> bool:  # noqa: C901 - one dispatch on type
        t = type(v)
        if t in _ATOMIC or v is frames.NULL:
            return True
        i = id(v)
        if i in self.known or i in self.ext:
            return True
        if i in frame_cells:
            return False
        ck = self.check
        if t is tuple or t is frozenset:
            ok = all(ck(x, frame_cells) for x in v)
        elif t is Sync:
            cost = v.cost
            ok = (ck(v.request, frame_cells) and ck(v.wait_for, frame_cells) and ck(v.block, frame_cells)
                  and (set(map(type, cost)) | set(map(type, cost.values())) <= _ATOMIC  # sync()'s: at C speed
                       or all(ck(k, frame_cells) and ck(c, frame_cells) for k, c in cost.items())))
        elif t is EventSet:
            ok = ck(v.predicate, frame_cells)
        elif t is types.FunctionType:
            ok = not v.__dict__ and not v.__kwdefaults__ and ck(v.__defaults__, frame_cells) and all(
                id(c) not in frame_cells and ck(_cell_value(c), frame_cells) for c in v.__closure__ or ()) and (
                not v.__closure__ or not rebindable(v))
        else:
            return isinstance(v, _CONST_TYPES) and not (t is types.BuiltinFunctionType and _bound(v))
        if ok:
            if len(self.known) > _INTERN_MAX:
                self.known.clear()
            self.known[i] = v
            if t is types.FunctionType and v.__closure__:
                self.closures[i] = (v, tuple(map(_cell_value, v.__closure__)))
        return ok

    def rebound(self) -> types.FunctionType | None:
        """A closure judged immutable one of whose cells now holds another object, if any."""
        for fn, values in self.closures.values():
            if any(_cell_value(c) is not x for c, x in zip(fn.__closure__, values, strict=True)):
                return fn
        return None


def frame_cells(values: tuple, out: set[int] | None = None) -> set[int]:
    """The ids of the cells among a frame's slots and those of the generators on its stack."""
    out = set() if out is None else out
    for v in values:
        t = type(v)
        if t is types.CellType:
            out.add(id(v))
        elif t is types.GeneratorType:
            frame_cells(frames.slots(v)[2], out)
    return out


class Keys:
    """The true-key encoder of one compilation (`externals`: id -> object of the constant objects)."""

    def __init__(self, externals: dict[int, Any], immutables: Immutables | None = None):
        self.ext = externals
        self.ext_index = {i: k for k, i in enumerate(externals)}
        self.imm = immutables or Immutables(externals)
        self._interned: dict[int, tuple[Any, int]] = {}
        self._tokens: dict[tuple, int] = {}
        self._refs = 0
        self._cells: set[int] = set()
        r = native.load()
        self._frame_cells = frame_cells
        if r is not None:  # the C fast paths for common values; it hands the rest to _enc_slow
            _init_fast(r)
            self._enc = functools.partial(r.enc, self)
            self._enc_all = functools.partial(r.enc_all, self)
            self._frame_cells = r.frame_cells

    def close(self) -> None:
        """Done: drop the C fast path's functions bound to this encoder, so that it and its tables are freed by
        reference counting, not left to a garbage collection that would first traverse them all."""
        self.__dict__.pop("_enc", None)
        self.__dict__.pop("_enc_all", None)

    def key(self, values: tuple) -> tuple:
        """The true key of a sequence of values, written as one object graph (aliasing across them kept)."""
        out: list = []
        self._cells = self._frame_cells(values)
        self._enc_all(values, out, {})
        return tuple(out)

    def _enc_all(self, values: tuple, out: list, memo: dict[int, int]) -> None:
        for v in values:
            self._enc(v, out, memo)

    def _token(self, v: Any) -> int:
        """The interned key of a deeply immutable sync, event set or function, written on its own."""
        hit = self._interned.get(id(v))
        if hit is not None and hit[0] is v:
            return hit[1]
        sub: list = []
        self._enc_object(v, type(v), sub, {})
        token = self._tokens.setdefault(tuple(sub), len(self._tokens))
        if len(self._interned) > _INTERN_MAX:
            self._interned.clear()
        self._interned[id(v)] = (v, token)
        return token

    def _enc(self, v: Any, out: list, memo: dict[int, int]) -> None:  # noqa: C901 - one dispatch on type
        """Append v's key to `out` (memo: id -> index of the mutable objects written so far)."""
        t = type(v)
        if t is int:
            out += (T_INT, v)
        elif t is str:
            out += (T_STR, v)
        elif v is None:
            out.append(T_NONE)
        elif t is bool:
            out.append(T_TRUE if v else T_FALSE)
        elif t is tuple:
            if len(v) >= _INTERN_MIN:
                self._interned_or(v, out, memo, T_TUPLE)
            else:
                out += (T_TUPLE, len(v))
                for x in v:
                    self._enc(x, out, memo)
        elif t is Event:
            self._interned_or(v, out, memo, T_EVENT)
        elif t is float:
            out += (T_FLOAT, _pack(v))
        elif t is frozenset:
            if len(v) >= _INTERN_MIN:
                self._interned_or(v, out, memo, T_FROZENSET)
            else:
                out += (T_FROZENSET, frames.set_layout(v))
                for x in v:
                    self._enc(x, out, memo)
        elif t is frames.NULL.__class__ and v is frames.NULL:
            out.append(T_NULL)
        else:
            i = id(v)
            ref = memo.get(i)
            if ref is not None:
                self._refs += 1
                out += (T_REF, ref)
                return
            if i in self.ext:
                out += (T_EXT, self.ext_index[i])
                return
            if t in _CLOSED and self.imm.check(v, self._cells):
                out += (T_INTERN, self._token(v))
                return
            if t in _ATOMIC or isinstance(v, _CONST_TYPES) and not (t is types.BuiltinFunctionType
                                                                    and _bound(v)):
                if t is complex:
                    out += (T_COMPLEX, _pack(v.real), _pack(v.imag))
                elif t is range:
                    out += (T_RANGE, v.start, v.stop, v.step)
                elif t is bytes:
                    out += (T_BYTES, v)
                else:
                    out += (T_CONST, v)
                return
            memo[i] = len(memo)
            self._enc_object(v, t, out, memo)

    def _interned_or(self, v: tuple | frozenset | Event, out: list, memo: dict[int, int], tag: int) -> None:
        """Immutable containers and events: once their key is known to hold no mutable object, reuse it by
        identity."""
        hit = self._interned.get(id(v))
        if hit is not None and hit[0] is v:
            out += (T_INTERN, hit[1])
            return
        start, refs, size = len(out), self._refs, len(memo)
        if tag is T_EVENT:
            out += (T_EVENT, v.name)
            self._enc(v.data, out, memo)
        else:
            out += (T_TUPLE, len(v)) if tag is T_TUPLE else (T_FROZENSET, frames.set_layout(v))
            for x in v:
                self._enc(x, out, memo)
        if self._refs == refs and len(memo) == size:
            sub = tuple(out[start:])
            token = self._tokens.setdefault(sub, len(self._tokens))
            if len(self._interned) > _INTERN_MAX:
                self._interned.clear()
            self._interned[id(v)] = (v, token)
            del out[start:]
            out += (T_INTERN, token)

    def _enc_object(self, v: Any, t: type, out: list, memo: dict[int, int]) -> None:  # noqa: C901
        enc = self._enc
        if t is list:
            out += (T_LIST, len(v))
            for x in v:
                enc(x, out, memo)
        elif t is dict:
            out += (T_DICT, len(v))
            for k, x in v.items():
                enc(k, out, memo)
                enc(x, out, memo)
        elif t is set:
            out += (T_SET, frames.set_layout(v))
            for x in v:
                enc(x, out, memo)
        elif t is Sync:
            out += (T_SYNC, v.hot)
            for x in (v.request, v.wait_for, v.block):
                enc(x, out, memo)
            out.append(len(v.cost))
            self._enc_all(tuple(itertools.chain.from_iterable(v.cost.items())), out, memo)
        elif t is EventSet:
            out += (T_EVENTSET, v.name)
            enc(v.predicate, out, memo)
        elif t is types.CellType:
            out.append(T_CELL)
            try:
                contents = v.cell_contents
            except ValueError:
                out.append(T_EMPTY)
            else:
                enc(contents, out, memo)
        elif t is types.FunctionType:
            out += (T_FUNC, v.__code__, id(v.__globals__), v.__name__)
            for x in (v.__defaults__, v.__kwdefaults__, v.__closure__, v.__dict__ or None):
                enc(x, out, memo)
        elif t is types.MethodType:
            out.append(T_METHOD)
            enc(v.__func__, out, memo)
            enc(v.__self__, out, memo)
        elif t in (types.BuiltinFunctionType, types.MethodWrapperType):
            out += (T_BMETHOD, v.__name__)
            enc(v.__self__, out, memo)
        elif t is types.GeneratorType:
            state, lasti, values = frames.slots(v)
            out += (T_GEN, v.gi_code, state, lasti, len(values))
            for x in values:
                enc(x, out, memo)
        elif t is bytearray:
            out += (T_BYTEARRAY, bytes(v))
        elif t is np.ndarray:
            if v.base is not None:
                raise Unkeyable("a numpy array that is a view of another")
            out += (T_ARRAY, v.dtype.str, v.shape, v.flags.writeable, v.tobytes())
        elif isinstance(v, np.generic):
            out += (T_NPSCALAR, v.dtype.str, v.tobytes())
        elif isinstance(v, BaseException):
            out += (T_EXC, t)
            for x in (v.args, v.__dict__ or None, v.__cause__, v.__context__):
                enc(x, out, memo)
        else:
            names = _slot_names(t)
            if names is not None:
                self._enc_instance(v, t, names, out, memo)
                return
            try:
                rv = v.__reduce_ex__(4)
            except Exception as exc:  # noqa: BLE001 - whatever the object's pickling raises
                raise Unkeyable(f"a {t.__name__} object") from exc
            if isinstance(rv, str) or not isinstance(rv, tuple):
                out += (T_CONST, v)  # pickled by reference: a module-level singleton
                return
            rv = tuple(rv) + (None,) * (5 - len(rv))
            out += (T_REDUCE, t)
            for x in (rv[0], rv[1], rv[2], None if rv[3] is None else list(rv[3]),
                      None if rv[4] is None else list(rv[4])):
                enc(x, out, memo)


    def _enc_instance(self, v: Any, t: type, names: tuple[str, ...], out: list, memo: dict[int, int],
                      attributes: Any = None) -> None:
        """An instance of a plain class: its type, its ``__dict__`` in order (or `attributes`, the (name, value)
        pairs of it that count) and its slots."""
        if attributes is None:
            d = getattr(v, "__dict__", None)
            attributes = None if d is None else d.items()
        out += (T_OBJ, t, len(names), -1 if attributes is None else len(attributes))
        if attributes is not None:
            for k, x in attributes:
                self._enc(k, out, memo)
                self._enc(x, out, memo)
        for n in names:
            x = getattr(v, n, _MISSING)
            if x is _MISSING:
                out.append(T_EMPTY)
            else:
                self._enc(x, out, memo)


    _enc_slow = _enc  # what the C fast path hands back (this method, whatever `_enc` is bound to)


@functools.cache
def _init_fast(r: Any) -> None:
    tags = {k: v for k, v in globals().items() if k.startswith("T_")}
    r.enc_init({**tags, "INTERN_MIN": _INTERN_MIN, "INTERN_MAX": _INTERN_MAX}, Event, Sync, EventSet)


def _bound(v: Any) -> bool:
    """A builtin method bound to an object (``lst.append``), not a module's function (``len``)."""
    s = getattr(v, "__self__", None)
    return s is not None and not isinstance(s, types.ModuleType)


class _Memo(dict):
    """`copy.deepcopy`'s memo, where the constants (`ext`: id -> object) map to themselves."""

    __slots__ = ("ext",)  # set after construction: no Python-level __init__ for each copy

    def get(self, key, default=None):
        v = dict.get(self, key, _MISSING)
        if v is not _MISSING:
            return v
        return self.ext.get(key, default)


class Copier:
    """Copies of frame slots for resuming: the state a clone may change is its own; constants are shared.

    Deeply immutable values (tuples and frozensets of such, syncs, event sets, functions whose closures
    hold such and none of the frame's own cells) are shared too: a state's copy then holds the same objects,
    whose keys are computed once. Sharing something a b-thread could still change (a cell rebound through
    another closure) would make its states interfere; the compiler's last check of every state's key
    against its never-resumed generator turns that into an error, not a verdict."""

    def __init__(self, externals: dict[int, Any], native: Any, immutables: Immutables):
        self.ext = externals
        self.r = native
        self.imm = immutables
        self.generic = False  # whether the last copy went through `copy.deepcopy` for some value

    def copy_slots(self, values: tuple) -> tuple:
        self.generic = False
        memo = _Memo()
        memo.ext = self.ext
        pending: list = []
        if self.r.frame_cells(values):
            self._new_cells(values, memo, pending)
        try:
            out = self.r.copy_fast(self, values, memo, self.imm.known, self.ext)
            for c, nc in pending:
                try:
                    nc.cell_contents = self._copy(c.cell_contents, memo)
                except ValueError:
                    pass
        except RecursionError:
            raise CannotCopy("a value that contains itself") from None
        return out

    def _new_cells(self, values: tuple, memo: _Memo, pending: list) -> None:
        """New cells for the frame's cells and those of the generators on its stack, registered before any
        value is copied: a closure over one of them, wherever it is found, is rebuilt over the new cell."""
        for v in values:
            t = type(v)
            if t is types.CellType and id(v) not in memo and id(v) not in self.ext:
                nc = memo[id(v)] = types.CellType()
                pending.append((v, nc))
            elif t is types.GeneratorType:
                self._new_cells(frames.slots(v)[2], memo, pending)

    def _shareable(self, v: Any, memo: _Memo) -> bool:
        return self.imm.check(v, _Ids(memo))

    def _copy(self, v: Any, memo: _Memo) -> Any:  # noqa: C901 - one dispatch on type
        t = type(v)
        if t in _ATOMIC or v is frames.NULL:
            return v
        i = id(v)
        hit = dict.get(memo, i, _MISSING)
        if hit is not _MISSING:
            return hit
        if i in self.imm.known or i in self.ext:  # the memo's `get` would give a constant as itself too
            return v
        cp = self._copy
        if t is tuple:
            items = [cp(x, memo) for x in v]
            return v if all(a is b for a, b in zip(items, v, strict=True)) else tuple(items)
        if t is frozenset:
            if self._shareable(v, memo):
                return v
            raise CannotCopy("a frozenset of mutable objects")
        if isinstance(v, _CONST_TYPES) and not (t is types.BuiltinFunctionType and _bound(v)):
            return v
        if t in (Sync, EventSet, types.FunctionType) and self._shareable(v, memo):
            return v
        if t is list:
            new: Any = []
            memo[i] = new
            new.extend(cp(x, memo) for x in v)
        elif t is dict:
            new = memo[i] = {}
            for k, x in v.items():
                new[cp(k, memo)] = cp(x, memo)
        elif t is set:
            new = memo[i] = self.r.set_copy(v, tuple(cp(x, memo) for x in v))
        elif t is types.CellType:
            new = memo[i] = types.CellType()
            try:
                new.cell_contents = cp(v.cell_contents, memo)
            except ValueError:
                pass
        elif t is types.FunctionType:
            pending, cells = [], []
            for c in v.__closure__ or ():
                nc = memo.get(id(c), _MISSING)
                if nc is _MISSING:
                    nc = memo[id(c)] = types.CellType()
                    pending.append((c, nc))
                cells.append(nc)
            new = memo[i] = types.FunctionType(v.__code__, v.__globals__, v.__name__,
                                               cp(v.__defaults__, memo), tuple(cells) or None)
            for c, nc in pending:
                try:
                    nc.cell_contents = cp(c.cell_contents, memo)
                except ValueError:
                    pass
            new.__kwdefaults__ = cp(v.__kwdefaults__, memo)
            new.__qualname__ = v.__qualname__
            if v.__dict__:
                new.__dict__.update(cp(v.__dict__, memo))
        elif t is types.MethodType:
            new = memo[i] = types.MethodType(cp(v.__func__, memo), cp(v.__self__, memo))
        elif t in (types.BuiltinFunctionType, types.MethodWrapperType):
            new = memo[i] = getattr(cp(v.__self__, memo), v.__name__)
        elif t is types.GeneratorType:
            state, _, values = frames.slots(v)
            if state >= 0:
                return v  # finished: nothing left to change
            new = memo[i] = self.r.clone(v, tuple(cp(x, memo) for x in values))
        elif t in _SEQ_ITERATORS:  # a `for` loop over a tuple, list or range: (iter, (sequence,), index)
            fn, args, *state = v.__reduce__()
            new = memo[i] = fn(*cp(args, memo))
            if state:
                new.__setstate__(state[0])
        elif t is np.ndarray:
            new = memo[i] = v.copy(order="K")
        elif t is types.MappingProxyType:
            new = memo[i] = types.MappingProxyType(cp(dict(v), memo))
        elif t is Sync or t is EventSet or _slot_names(t) is not None:
            new = memo[i] = object.__new__(t)
            d = getattr(v, "__dict__", None)
            if d is not None:
                new.__dict__.update({k: cp(x, memo) for k, x in d.items()})
            for n in _slot_names(t) or ():
                x = getattr(v, n, _MISSING)
                if x is not _MISSING:
                    object.__setattr__(new, n, cp(x, memo))
        else:
            self.generic = True
            try:
                new = copy.deepcopy(v, memo)
            except Exception as exc:  # noqa: BLE001 - whatever the object's copying raises
                raise CannotCopy(f"a {t.__name__} object that copy.deepcopy cannot copy") from exc
        return new


class _Ids:
    """A copy's memo as the set of ids it has seen (frame cells first among them)."""

    __slots__ = ("memo",)

    def __init__(self, memo: _Memo):
        self.memo = memo

    def __contains__(self, i: int) -> bool:
        return dict.__contains__(self.memo, i)


def rebindable(fn: types.FunctionType) -> bool:
    """Whether code may rebind a cell of closure `fn` (``nonlocal``: STORE_DEREF or DELETE_DEREF of one of its
    free names): some code of its lexical family — the module-level function or class whose code holds
    `fn`'s, and everything nested in it — stores to a name `fn` reads from a cell. A closure whose family is
    not found among its module's functions and classes (made by exec, or at module level) may be."""
    stores = _family_stores(fn.__code__, fn.__globals__)
    return stores is None or not stores.isdisjoint(fn.__code__.co_freevars)


_FAMILIES: dict[int, tuple[dict[int, frozenset[str]], list, set[int]]] = {}  # id(globals) -> (id(code) -> stores,
# what keeps those ids alive, the ids of codes looked for and not found)


def _family_stores(code: types.CodeType, module: dict) -> frozenset[str] | None:
    """The names code of `code`'s lexical family rebinds through a cell, or None if the family is unknown."""
    entry = _FAMILIES.get(id(module))
    if entry is None or entry[1][0] is not module or id(code) not in entry[0] and id(code) not in entry[2]:
        found, keep = _families(module)  # anew for a code not seen yet (its function defined since)
        entry = _FAMILIES[id(module)] = (found, keep + [code], {id(code)} | (entry[2] if entry else set()))
    return entry[0].get(id(code))


def _families(module: dict) -> tuple[dict[int, frozenset[str]], list]:
    """Each code object reachable from the module's functions, classes and `__wrapped__` functions, mapped to
    the names its family rebinds through cells."""
    roots: list[types.CodeType] = []
    seen: set[int] = set()

    def visit(v: Any, depth: int = 0) -> None:
        if id(v) in seen or depth > 3:
            return
        seen.add(id(v))
        if isinstance(v, types.FunctionType):
            roots.append(v.__code__)
            visit(getattr(v, "__wrapped__", None), depth + 1)
        elif isinstance(v, staticmethod | classmethod):
            visit(v.__func__, depth + 1)
        elif isinstance(v, property):
            for f in (v.fget, v.fset, v.fdel):
                visit(f, depth + 1)
        elif isinstance(v, type) and v.__dict__.get("__module__") == module.get("__name__"):
            for x in list(v.__dict__.values()):
                visit(x, depth + 1)

    for v in list(module.values()):
        visit(v)
    out: dict[int, frozenset[str]] = {}
    keep: list = [module]
    for root in roots:
        tree, stack = [], [root]
        while stack:
            c = stack.pop()
            tree.append(c)
            stack.extend(x for x in c.co_consts if isinstance(x, types.CodeType))
        stores = frozenset().union(*map(_rebinds, tree))
        for c in tree:
            out[id(c)] = out.get(id(c), frozenset()) | stores
        keep.extend(tree)
    return out, keep


def _rebinds(code: types.CodeType) -> frozenset[str]:
    """The names `code` stores to or deletes through a cell after a closure of it may exist: its free names
    (``nonlocal``), and its own cell variables only if it is a generator or coroutine, whose frame may resume
    after a yield (a plain function's frame has ended before any b-thread's next yield)."""
    own = frozenset(code.co_freevars) | (frozenset(code.co_cellvars) if code.co_flags & _RESUMABLE else frozenset())
    return frozenset(i.argval for i in dis.get_instructions(code)
                     if i.opname in ("STORE_DEREF", "DELETE_DEREF") and i.argval in own)


_RESUMABLE = inspect.CO_GENERATOR | inspect.CO_COROUTINE | inspect.CO_ASYNC_GENERATOR | inspect.CO_ITERABLE_COROUTINE


def _cell_value(c: types.CellType) -> Any:
    try:
        return c.cell_contents
    except ValueError:
        return None
