"""`resume.c`, built on first use: cloning suspended generators, exact set copies, the nondeterminism guard.

Like the explorer's kernel it is built with the system's C compiler (`$CC`, else cc, gcc or clang) against
this interpreter's own headers into a private cache folder, named by a hash of the source and of the
interpreter: about 0.3 s once, then a millisecond per process. It needs CPython 3.11 (it reads and writes
the interpreter's generator frames). A self-test checks every copy it makes against the original before it
is used; where it cannot be built or fails the test, `load()` gives None and the compiler replays instead.
"""

from __future__ import annotations

import copy
import functools
import hashlib
import importlib.machinery
import importlib.util
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

from ..native import built, compile_c

__all__ = ["load", "SUPPORTED"]

_SOURCE = Path(__file__).with_name("resume.c")
SUPPORTED = sys.implementation.name == "cpython" and sys.version_info[:2] == (3, 11)


@functools.cache
def load() -> ModuleType | None:
    """The `_resume` extension module, built on first use; None where it cannot be had."""
    if not SUPPORTED:
        return None
    tag = hashlib.sha256(_SOURCE.read_bytes() + sys.version.encode() + sys.platform.encode()).hexdigest()[:16]
    include = sysconfig.get_paths()["include"]
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    module = built(f"resume-{tag}{suffix}", lambda path: compile_c(_SOURCE, path, [f"-I{include}"]), _import)
    return module if module is not None and _self_test(module) else None


def _import(path: Path) -> ModuleType:
    loader = importlib.machinery.ExtensionFileLoader("_resume", str(path))
    spec = importlib.util.spec_from_file_location("_resume", path, loader=loader)
    if spec is None:
        raise ImportError(f"cannot load {path}")
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


def _self_test(r: ModuleType) -> bool:
    """Clones of a suspended generator (a loop iterator, a list, a `yield from`) behave as the original."""

    def inner(log):
        x = yield "inner"
        log.append(x)
        return x

    def outer(n):
        log = []
        for k in range(n):
            got = yield from inner(log)
            log.append((k, got))
        return log

    a = outer(3)
    next(a)
    a.send("a")
    _, _, slots = r.slots(a)
    log = list(slots[1])
    sub = slots[-1]
    sub_copy = r.clone(sub, tuple(log if v is slots[1] else v for v in r.slots(sub)[2]))
    it = copy.copy(slots[-2])  # the loop's range iterator
    b = r.clone(a, slots[:1] + (log,) + slots[2:-2] + (it, sub_copy))
    out = []
    for g in (a, b):
        try:
            while True:
                g.send("x")
        except StopIteration as stop:
            out.append(stop.value)
    s = set(range(40))
    for k in range(0, 40, 3):
        s.discard(k)
    t = r.set_copy(s, tuple(s))
    s.add(100)
    t.add(100)
    return out[0] == out[1] == ["a", (0, "a"), "x", (1, "x"), "x", (2, "x")] and list(s) == list(t)
