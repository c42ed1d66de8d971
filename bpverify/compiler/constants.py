"""What b-threads may read but must not change, and the sources of nondeterminism they must not reach.

`Constants` collects, for every b-thread, its *roots*: the globals its code (and nested code) names, its
closure variables, defaults and arguments; then everything reachable from them: containers, instance
attributes, and through the helpers it can call (user-defined functions' globals, closures and defaults,
user-defined classes' attributes, user modules' attributes that some code names). Library code (the
standard library, site-packages, bpverify) is not followed. Every reachable object is a constant of the
compilation (`Keys` writes it by identity, `Copier` never copies it), and `changed()` compares a by-value
snapshot of every watched value with the one taken before compiling: any difference is a refusal.

Two memoisation idioms are allowed to change: a `functools.cached_property` filling in its attribute,
and a `bpverify.Memo` (a dict for memoising pure functions, whose contents are not watched).

`Guard` refuses calls of random, secrets, uuid, os.urandom, clocks and `id` while user code runs: in C
(`_resume.guard`) where the extension is built, else with `sys.setprofile`.
"""

from __future__ import annotations

import datetime
import functools
import os
import random
import sys
import threading
import time
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..bthreads import BThreadSpec, Memo, Sync
from ..cache import library_dirs
from ..errors import CompileError
from ..events import EventSet
from . import frames, native
from .keys import T_CONST, T_FROZENSET, T_REF, T_TUPLE, Keys, Unkeyable

__all__ = ["Constants", "Guard", "Nondeterminism"]

_LIBRARY = (*library_dirs(), os.path.join(str(Path(__file__).resolve().parents[1]), ""))  # bpverify's own too


@functools.cache
def _user_file(filename: str | None) -> bool:
    if not filename:
        return False
    try:
        path = os.path.realpath(filename)
    except OSError:
        return False
    return not path.startswith(_LIBRARY) and not filename.startswith("<")


def _user_module(name: str | None) -> bool:
    m = sys.modules.get(name or "")
    return m is not None and _user_file(getattr(m, "__file__", None))


_CODE_NAMES: dict[int, tuple[types.CodeType, tuple[str, ...]]] = {}


def _code_names(code: types.CodeType) -> tuple[str, ...]:
    """The names that `code` and the code nested in it read (sorted), kept by the code object's identity."""
    hit = _CODE_NAMES.get(id(code))
    if hit is not None and hit[0] is code:
        return hit[1]
    names: set[str] = set()
    stack = [code]
    while stack:
        c = stack.pop()
        names.update(c.co_names)
        stack.extend(k for k in c.co_consts if isinstance(k, types.CodeType))
    if len(_CODE_NAMES) > 20_000:  # code objects are immutable; models loaded again bring new ones
        _CODE_NAMES.clear()
    _CODE_NAMES[id(code)] = (code, tuple(sorted(names)))
    return _CODE_NAMES[id(code)][1]


@functools.cache
def _cached_properties(cls: type) -> frozenset[str]:
    return frozenset(n for c in cls.__mro__ for n, v in vars(c).items() if isinstance(v, functools.cached_property))


class _SnapshotKeys(Keys):
    """Keys by value, where memo tables do not count, and a cached property counts from when it is computed: it
    may fill in, but what it holds must not change after."""

    def __init__(self, externals: dict[int, Any]):
        super().__init__(externals)
        self.lazy: dict[tuple[int, str], tuple] = {}  # (object id, cached property) -> its value's first key

    def key(self, values: tuple) -> tuple:
        """A snapshot, with no verdict kept by identity from the last one: an object found immutable then (a
        function without attributes, say) may have been changed since."""
        self._interned.clear()
        self.imm.known.clear()
        return super().key(values)

    def _enc(self, v: Any, out: list, memo: dict[int, int]) -> None:
        """As `Keys._enc`, but syncs, event sets, functions and long tuples and frozensets written out in full:
        interning them by identity only costs, as a snapshot keeps no verdict of immutability from the last."""
        t = type(v)
        if t is tuple or t is frozenset:
            out += (T_TUPLE, len(v)) if t is tuple else (T_FROZENSET, frames.set_layout(v))
            for x in v:
                self._enc(x, out, memo)
        elif t in _WRITTEN_OUT:
            ref = memo.get(id(v))
            if ref is not None:
                self._refs += 1
                out += (T_REF, ref)
            else:
                memo[id(v)] = len(memo)
                self._enc_object(v, t, out, memo)
        else:
            super()._enc(v, out, memo)

    _enc_slow = _enc  # what the C fast path hands back

    def _enc_object(self, v: Any, t: type, out: list, memo: dict[int, int]) -> None:
        if isinstance(v, Memo):
            out += (T_CONST, "memo")
        elif isinstance(v, _BY_IDENTITY):
            out += (T_CONST, id(v))
        else:
            super()._enc_object(v, t, out, memo)

    def _enc_instance(self, v: Any, t: type, names: tuple[str, ...], out: list, memo: dict[int, int]) -> None:
        lazy = _cached_properties(t)
        d = getattr(v, "__dict__", None)
        if not lazy or d is None:
            super()._enc_instance(v, t, names, out, memo)
            return
        super()._enc_instance(v, t, names, out, memo, [(k, x) for k, x in d.items() if k not in lazy])
        for k in sorted(lazy & d.keys()):  # a computed cached property: its first value's key, or "changed"
            sub: list = []
            try:
                self._enc(d[k], sub, {})
            except (Unkeyable, RecursionError):
                continue  # a value that cannot be written: watched no further than its property's name
            if self.lazy.setdefault((id(v), k), tuple(sub)) != tuple(sub):
                out += (T_CONST, ("changed", k))


_WRITTEN_OUT = (Sync, EventSet, types.FunctionType)  # what `Keys` interns once it finds them deeply immutable
_BY_IDENTITY = (functools.cached_property, property, classmethod, staticmethod, types.MappingProxyType,
                type(threading.Lock()), type(threading.RLock()), np.ufunc)  # descriptors and library internals


_ABSENT = ("<absent>",)


class Constants:
    """The constants of one compilation: what each b-thread reads, everything reachable, and a snapshot.

    A watched *binding* is re-read at every check (a global, a closure cell, a class's or a module's
    attribute), so rebinding it counts as a change as much as mutating what it holds."""

    def __init__(self, specs: list[BThreadSpec]):
        self.objects: dict[int, Any] = {}
        self.watch: list[tuple[str, str, Callable[[], Any]]] = []  # (b-thread, what, read the value)
        self._watched: set[tuple] = set()
        self._names: set[str] = set()
        self._modules: dict[int, tuple[str, types.ModuleType, set[str]]] = {}
        self._spaces: dict[int, tuple[str, str, dict]] = {}  # namespaces read: (b-thread, what, the dict)
        self._lenient: set[int] = set()  # watches of library attributes: one not written by value goes by identity
        self._where: dict[str, str] = {}  # b-thread -> FILE:LINE of its function
        for spec in specs:
            self._roots(spec)
        done = 0
        while done < len(self.watch):
            done = self._grow(done)
            for owner, module, watched in self._modules.values():
                space = module.__dict__
                self._spaces.setdefault(id(space), (owner, f"module {module.__name__}", space))
                library = not _user_file(getattr(module, "__file__", None))
                for name in sorted(self._names - watched):
                    if name in space:
                        watched.add(name)
                        if library:
                            self._lenient.add(len(self.watch))
                        self._watch((id(space), name), owner, f"global {name} of module {module.__name__}",
                                    functools.partial(space.get, name, _ABSENT))
        names = frozenset(self._names)  # a name some code reads, bound later (a new global or attribute), counts
        for owner, what, space in self._spaces.values():
            self._watch(("names", id(space)), owner, f"the names bound in {what}",
                        functools.partial(_bound, space, names))
        self.names = {i: f"constant {k}" for k, i in enumerate(self.objects)}  # for the reported keys (freeze.py)
        self._keys = _SnapshotKeys({})
        self.baseline = [self._encode(read) for _, _, read in self.watch]
        for k, ((who, what, _), before) in enumerate(zip(self.watch, self.baseline, strict=True)):
            if isinstance(before, str) and k not in self._lenient:
                raise CompileError(
                    f"b-thread {who} ({self._where.get(who, '?')}): {what} holds {before.split(': ', 1)[1]}, whose "
                    "changes cannot be watched; share only values bpverify can compare (numbers, strings, tuples, "
                    "lists, dicts, frozen dataclasses, numpy arrays), and keep lazily computed tables in a "
                    "bpverify.Memo or a functools.cached_property")

    def _roots(self, spec: BThreadSpec) -> None:
        func = getattr(spec.func, "__wrapped__", spec.func)
        code = func.__code__
        self._where.setdefault(spec.name, f"{code.co_filename}:{code.co_firstlineno}")
        self._globals_of(spec.name, func, "")
        for name, cell in zip(code.co_freevars, func.__closure__ or (), strict=False):
            self.objects[id(cell)] = cell  # the frame's free variables: shared by every copy
            self._watch(("cell", id(cell)), spec.name, f"closure variable {name}", functools.partial(_contents, cell))
        for k, v in enumerate(func.__defaults__ or ()):
            self._watch(("value", id(v)), spec.name, f"default {k}", functools.partial(_value, v))
        for k, v in (func.__kwdefaults__ or {}).items():
            self._watch(("value", id(v)), spec.name, f"default of {k}", functools.partial(_value, v))
        params = code.co_varnames[:code.co_argcount + code.co_kwonlyargcount]
        for k, v in enumerate(spec.args):
            self._watch(("value", id(v)), spec.name, f"argument {params[k] if k < len(params) else k}",
                        functools.partial(_value, v))
        for k, v in spec.kwargs:
            self._watch(("value", id(v)), spec.name, f"argument {k}", functools.partial(_value, v))

    def _watch(self, key: tuple, owner: str, what: str, read: Callable[[], Any]) -> None:
        """Watch a binding or value once, however many b-threads read it (the first is named)."""
        if key not in self._watched:
            self._watched.add(key)
            self.watch.append((owner, what, read))

    def _globals_of(self, owner: str, func: types.FunctionType, reader: str) -> None:
        names = _code_names(func.__code__)
        self._names.update(names)
        g = func.__globals__
        self._spaces.setdefault(id(g), (owner, f"the globals of {g.get('__file__') or g.get('__name__', '?')}", g))
        for name in names:
            if name in g and (id(g), name) not in self._watched:  # (what `_watch` checks, before building its args)
                self._watch((id(g), name), owner, f"global {name}{reader}", functools.partial(g.get, name, _ABSENT))

    def _grow(self, start: int) -> int:
        """Register every object reachable from the watched values from `start` on; watch what helpers read."""
        k = start
        while k < len(self.watch):
            owner, _, read = self.watch[k]
            k += 1
            stack = [read()]
            while stack:
                v = stack.pop()
                if type(v) in (int, float, bool, str, bytes, type(None)) or id(v) in self.objects:
                    continue
                self.objects[id(v)] = v
                stack.extend(self._children(v, owner))
        return k

    def _children(self, v: Any, owner: str) -> list:  # noqa: C901 - one dispatch on type
        if isinstance(v, Memo):
            return []
        if isinstance(v, (tuple, list, set, frozenset)):
            return list(v)
        if isinstance(v, dict):
            return [x for kv in v.items() for x in kv]
        if isinstance(v, types.CellType):
            return [_contents(v)]
        if isinstance(v, types.FunctionType):
            if _user_file(v.__code__.co_filename):
                self._globals_of(owner, v, f" (read by {v.__qualname__})")
            return (list(v.__closure__ or ()) + list(v.__defaults__ or ())
                    + list((v.__kwdefaults__ or {}).values()) + list(v.__dict__.values()))
        if isinstance(v, types.MethodType):
            return [v.__func__, v.__self__]
        if isinstance(v, type):
            if not _user_module(v.__module__):
                return []
            self._watch(("class", id(v)), owner, f"class {v.__qualname__}", functools.partial(_class_attributes, v))
            return list(_class_attributes(v).values())
        if isinstance(v, types.ModuleType):  # library modules too: their attributes that some code names
            self._modules.setdefault(id(v), (owner, v, set()))
            return []
        out = [type(v)]
        d = getattr(v, "__dict__", None)
        if isinstance(d, dict):
            out += list(d.values())
        for c in type(v).__mro__:
            for n in c.__dict__.get("__slots__", ()):
                if isinstance(n, str) and hasattr(v, n):
                    out.append(getattr(v, n))
        return out

    def _encode(self, read: Callable[[], Any]) -> tuple | str:
        """The watched value's snapshot; for one that cannot be written by value, its identity and why."""
        v = read()
        try:
            return self._keys.key((v,))
        except (Unkeyable, RecursionError) as exc:
            return f"unwatchable {id(v)}: {exc or 'a value nested too deeply'}"

    def changed(self) -> tuple[str, str] | None:
        """(b-thread, what) of the first watched value that differs from the snapshot; None when none does."""
        for (who, what, read), before in zip(self.watch, self.baseline, strict=True):
            if self._encode(read) != before:
                return who, what
        return None

    def close(self) -> None:
        """Done compiling: let go of the snapshots' encoder (`Keys.close`)."""
        self._keys.close()

    def rebase(self) -> None:
        """Take the snapshot anew (to find where a change that was seen happens again)."""
        self.baseline = [self._encode(read) for _, _, read in self.watch]


def _contents(cell: types.CellType) -> Any:
    try:
        return cell.cell_contents
    except ValueError:
        return _ABSENT


def _value(v: Any) -> Any:
    return v


def _bound(space: dict, names: frozenset[str]) -> tuple[str, ...]:
    """Which of `names` are bound in the namespace `space` (to anything but a module: importing a submodule
    binds it in its package, as a lazy package does on first use)."""
    return tuple(sorted(n for n in names & space.keys() if not isinstance(space[n], types.ModuleType)))


_CLASS_CACHES = ("__dict__", "__weakref__", "__doc__", "__slotnames__")  # __slotnames__: copyreg's cache


def _class_attributes(cls: type) -> dict:
    return {k: x for k, x in vars(cls).items() if k not in _CLASS_CACHES}


class Nondeterminism(Exception):
    """A b-thread called a source of nondeterminism (the message names the call)."""


def _sources() -> list[Any]:
    rng = random.Random()
    base = super(random.Random, rng)
    funcs = [base.random, base.getrandbits, base.seed, base.getstate, base.setstate, os.urandom, id]
    funcs += [getattr(time, n) for n in ("time", "time_ns", "monotonic", "monotonic_ns", "perf_counter",
                                         "perf_counter_ns", "process_time", "process_time_ns", "thread_time",
                                         "thread_time_ns", "clock_gettime", "clock_gettime_ns", "localtime",
                                         "gmtime", "ctime", "asctime", "strftime") if hasattr(time, n)]
    funcs += [datetime.datetime.now, datetime.datetime.utcnow, datetime.datetime.today, datetime.date.today]
    if hasattr(os, "getrandom"):
        funcs.append(os.getrandom)
    return funcs


class Guard:
    """While entered, a call of a source of nondeterminism raises `Nondeterminism`."""

    def __init__(self) -> None:
        self.r = native.load()
        if self.r is not None:
            _install(self.r)
            self.on = functools.partial(self.r.guard, True)
            self.off = functools.partial(self.r.guard, False)
        else:
            self.names = {(_owner(f), f.__name__) for f in _sources()}
            self.on = functools.partial(sys.setprofile, self._profile)
            self.off = functools.partial(sys.setprofile, None)

    def _profile(self, frame: Any, event: str, arg: Any) -> None:
        if (event == "c_call" and (_owner(arg), getattr(arg, "__name__", "")) in self.names
                and _refused_from(frame.f_code.co_filename)):
            sys.setprofile(None)
            raise Nondeterminism(f"{_owner(arg)}.{arg.__name__}")


_WRAPPERS = frozenset({"random.py", "secrets.py", "uuid.py", "tempfile.py"})  # library code that draws for its caller


@functools.cache
def _refused_from(filename: str) -> bool:
    """Whether a call of a source of nondeterminism from `filename` is refused: from user code, or from the
    library modules that wrap those sources; not from library code that merely runs meanwhile (a test
    runner's garbage-collection hook, say)."""
    return _user_file(filename) or os.path.basename(filename) in _WRAPPERS


@functools.cache
def _install(r: Any) -> None:
    r.guard_install(tuple(_sources()), Nondeterminism, _refused_from)


def _owner(f: Any) -> str:
    s = getattr(f, "__self__", None)
    if isinstance(s, types.ModuleType) or s is None:
        return getattr(s, "__name__", "builtins")
    return type(s).__name__ if not isinstance(s, type) else s.__name__
