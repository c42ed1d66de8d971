"""BPpy programs as they are: a module written with BPpy 1.0 (``@bppy.thread``, ``bppy.sync(request=,
waitFor=, block=, mustFinish=)``, ``BEvent``, ``EventSet``) becomes a bpverify `BProgram` whose b-threads
are the user's own generators (not BPpy's ``thread`` wrapper), compiled by bpverify's compiler.

- A ``BEvent(name, data)`` is the event ``Event(name, data's items sorted)``: ``BEvent("HOT")`` is ``HOT``,
  ``BEvent("T", {"i": 0})`` is ``T(('i',0))``. Events BPpy holds equal are one event; the generator is sent
  the first ``BEvent`` object seen for it, as BPpy sends it one equal to what was requested.
- ``waitFor`` and ``block`` take a ``BEvent``, a list of them or a BPpy ``EventSet`` (its predicate is asked
  about each alphabet event); ``request`` a ``BEvent`` or a list of them; ``mustFinish=True`` is a hot sync.
- ``priority`` and the BProgram's event selection strategy are not modelled: every enabled event is
  explored, which covers BPpy's strategies too. ``choice`` (a random draw) and b-threads added while the
  program runs are refused.

Which BProgram a module means (`entry`): its ``model(**params)`` when it defines one (parameters with
``-p``), else its one function without parameters that returns ``BProgram(...)``, else the
``BProgram(...)`` built under ``if __name__ == "__main__":`` (evaluated in the module, the block not run).
"""

from __future__ import annotations

import ast
import inspect
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from .bthreads import BProgram, BThreadSpec, Sync, sync
from .errors import InvalidArgument, ModelError
from .events import Event, EventSet, _item_str

__all__ = ["INSTALL", "entry", "from_bprogram", "is_bppy_program", "is_bppy_source"]

INSTALL = "a BPpy program: install BPpy to check it, pip install 'bpverify[bppy]'"

_EVENTS: dict[Any, Event] = {}  # BEvent -> Event, by BPpy's equality
_BEVENTS: dict[Event, Any] = {}  # Event -> the first BEvent seen for it (what the generator is sent)


def is_bppy_source(tree: ast.Module) -> bool:
    """Whether a module's source imports bppy and builds a ``BProgram``."""
    imports = any(isinstance(n, ast.Import) and any(a.name.split(".")[0] == "bppy" for a in n.names)
                  or isinstance(n, ast.ImportFrom) and (n.module or "").split(".")[0] == "bppy"
                  for n in ast.walk(tree))
    return imports and any(_is_bprogram_call(n) for n in ast.walk(tree))


def _is_bprogram_call(node: ast.AST) -> bool:
    f = node.func if isinstance(node, ast.Call) else None
    return isinstance(f, ast.Name) and f.id == "BProgram" or isinstance(f, ast.Attribute) and f.attr == "BProgram"


def _main_block(tree: ast.Module) -> list[ast.stmt]:
    for n in tree.body:
        t = n.test if isinstance(n, ast.If) else None
        if (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
                and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in t.comparators)):
            return n.body
    return []


def entry(module: Any, path: Path) -> tuple[Callable[[], Any], str] | None:
    """The zero-argument callable that builds a BPpy module's BProgram (no ``model``), and the program's name;
    None when the module holds no BProgram."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    if not is_bppy_source(tree):
        return None
    funcs = [n.name for n in tree.body if isinstance(n, ast.FunctionDef) and not n.args.args
             and not n.args.posonlyargs and not n.args.kwonlyargs
             and any(isinstance(r, ast.Return) and _is_bprogram_call(r.value) for r in ast.walk(n))]
    if len(funcs) > 1:
        raise ModelError(f"{path}: several functions return a BProgram ({', '.join(funcs)}); say which to check "
                         f"with, for example, def model(): return {funcs[0]}()")
    if funcs:
        return getattr(module, funcs[0]), f"{path.stem}.{funcs[0]}"
    calls = [n for stmt in _main_block(tree) for n in ast.walk(stmt) if _is_bprogram_call(n)]
    if not calls:
        return None
    code = compile(ast.Expression(calls[0]), str(path), "eval")

    def build() -> Any:
        try:
            return eval(code, vars(module))  # noqa: S307 - the user's own expression, in the user's module
        except NameError as exc:
            raise ModelError(f"{path}:{calls[0].lineno}: the BProgram under `if __name__ == \"__main__\":` uses "
                             f"{exc.name!r}, defined there: define model() returning the BProgram instead") from None

    return build, path.stem


def is_bppy_program(value: Any) -> bool:
    """Whether `value` is a ``bppy.BProgram`` (without importing bppy)."""
    return any(c.__name__ == "BProgram" and c.__module__.startswith("bppy.") for c in type(value).__mro__)


def from_bprogram(bprogram: Any, name: str) -> BProgram:
    """The bpverify program of a ``bppy.BProgram``: one b-thread per ``@bppy.thread`` generator in it."""
    from bppy.model import b_thread

    if bprogram.new_bt:
        raise ModelError(f"BProgram {name}: b-threads added with add_bthread are not modelled")
    specs: list[BThreadSpec] = []
    seen: dict[str, int] = {}
    for k, gen in enumerate(bprogram.bthreads or ()):
        code = getattr(gen, "gi_code", None)
        frame = getattr(gen, "gi_frame", None)
        if code is None or frame is None or code.co_filename != b_thread.__file__ or "func" not in frame.f_locals:
            raise ModelError(f"BProgram {name}: b-thread {k} ({gen!r}) was not made by a @bppy.thread function "
                             "(call the decorated function: bthreads=[f(), ...])")
        func, args = frame.f_locals["func"], tuple(frame.f_locals.get("args", ()))
        if not inspect.isgeneratorfunction(func):
            raise ModelError(f"BProgram {name}: b-thread {func.__qualname__} is not a generator function")
        label = func.__name__ if not args else f"{func.__name__}({','.join(map(_arg_str, args))})"
        seen[label] = seen.get(label, 0) + 1
        if seen[label] > 1:
            label += f"#{seen[label]}"
        specs.append(BThreadSpec(func, args, (), label, False, _ADAPTER))
    return BProgram(specs, name=name)


def _arg_str(v: Any) -> str:
    """An argument in a b-thread's name, BEvents written as their events."""
    if _is_bevent(v):
        return str(event_of(v))
    if isinstance(v, (list, tuple)):
        inner = ",".join(map(_arg_str, v))
        return f"[{inner}]" if isinstance(v, list) else f"({inner})"
    return _item_str(v)


def _is_bevent(v: Any) -> bool:
    return any(c.__name__ == "BEvent" and c.__module__ == "bppy.model.b_event" for c in type(v).__mro__)


def _is_event_set(v: Any) -> bool:
    return any(c.__name__ == "EventSet" and c.__module__ == "bppy.model.event_set" for c in type(v).__mro__)


def event_of(b: Any) -> Event:
    """The event of a BEvent (one per class of BEvents BPpy holds equal)."""
    try:
        e = _EVENTS.get(b)
    except TypeError:
        raise InvalidArgument(f"BEvent {b!r} is not hashable: its data's values must be hashable") from None
    if e is None:
        if not isinstance(b.name, str) or not b.name:
            raise InvalidArgument(f"{b!r}: a BEvent needs a non-empty name")
        items = tuple(sorted(dict(b.data).items(), key=lambda kv: repr(kv[0])))
        e = _EVENTS[b] = Event(b.name, items)
        _BEVENTS.setdefault(e, b)
    return e


def _member(bset: Any) -> Callable[[Event], bool]:
    def contains(e: Event) -> bool:
        return e in _BEVENTS and bset.__contains__(_BEVENTS[e])

    return contains


class _Adapter:
    """BPpy's sync statements to `Sync`, events back to BEvents (stateless: the tables above are global)."""

    def to_user(self, event: Event) -> Any:
        return _BEVENTS[event]

    def to_sync(self, y: Any) -> Sync:
        if type(y).__name__ == "choice" and type(y).__module__.startswith("bppy."):
            raise InvalidArgument("yielded a bppy choice (a random draw): bpverify checks b-threads that are "
                                  "functions of their events")
        if not isinstance(y, dict):
            raise InvalidArgument(f"yielded {y!r}; a BPpy b-thread yields bppy.sync(request=, waitFor=, block=)")
        return sync(request=self._events(y.get("request"), "request"),
                    wait_for=self._set(y.get("waitFor"), "waitFor"), block=self._set(y.get("block"), "block"),
                    hot=bool(y.get("mustFinish", False)))

    def _events(self, v: Any, what: str) -> list[Event]:
        if v is None:
            return []
        if _is_bevent(v):
            return [event_of(v)]
        if _is_event_set(v) or not isinstance(v, Iterable) or isinstance(v, (str, bytes, dict)):
            raise InvalidArgument(f"sync({what}=...) takes a BEvent or a list of BEvents, got {v!r}")
        out = []
        for x in v:
            if not _is_bevent(x):
                raise InvalidArgument(f"sync({what}=...) takes BEvents, got {x!r} (type={type(x).__name__})")
            out.append(event_of(x))
        return out

    def _set(self, v: Any, what: str) -> list[Event] | EventSet:
        if _is_event_set(v):
            return EventSet(_member(v), type(v).__name__)
        return self._events(v, what)


_ADAPTER = _Adapter()
