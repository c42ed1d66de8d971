"""The vector engine's compiled kernel (`kernel.c`), through ctypes.

The array search pays some 65 µs of numpy calls per level however small the level is, which is most of
the time on models of a few thousand states or of many thin levels. `kernel.c` runs such levels in one
call (`Search.levels`); `vector.explore` hands the search to the arrays once a level passes
`vector.LARGE_LEVEL` states, and their chunks are expanded by the kernel too (`Search.expand`).

The kernel is built on first use with the system's C compiler (`$CC`, else cc, gcc or clang: the same
one SPIN needs) into `$XDG_CACHE_HOME/bpverify` (else ~/.cache/bpverify, else a temporary directory; only
a folder no one else can write), named by a hash of its source: about 0.3 s once per machine, then a
millisecond per process to load. Without a compiler, or off POSIX, `load()` gives None and the arrays do
everything.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..native import built, compile_c

if TYPE_CHECKING:
    from .vector import _Tables

__all__ = ["load", "Search", "COMPLETE", "HANDOFF", "PAUSE", "FAIL_FAST", "MAX_STATES", "MAX_MEMORY",
           "NO_MEMORY", "BYTES_PER_STATE"]

# Why bp_levels returned (kernel.c).
COMPLETE, HANDOFF, PAUSE, FAIL_FAST, MAX_STATES, MAX_MEMORY, NO_MEMORY = range(7)
BYTES_PER_STATE = 64  # at most: 32 for the hash table while it grows (15 after), 16 of links, 16 of next level

_SOURCE = Path(__file__).with_name("kernel.c")
_P, _I = ctypes.c_void_p, ctypes.c_int64


class _Struct(ctypes.Structure):
    """kernel.c's bp_search, field for field."""

    _fields_ = [(name, _I) for name in ("n_bthreads", "n_events", "event_words", "packed", "dense")] + [
        (name, _P) for name in ("shift", "mask", "radix", "size", "offset")] + [
        ("n_req", _I), ("req_bthread", _P), ("req_base", _P), ("req_word", _P), ("req_value", _P),
        ("n_blk", _I), ("blk_bthread", _P), ("blk_base", _P), ("blk_word", _P), ("blk_value", _P),
        ("fail_of", _P), ("n_failers", _I), ("failers", _P), ("hot_of", _P), ("n_hot", _I), ("hot_ids", _P)] + [
        (name, _P) for name in ("n_movers", "mover_ptr", "slot_bthread", "slot_base", "slot_delta", "slot_key",
                                "move_key", "move_delta")] + [
        ("n_move_keys", _I), ("table", _P), ("slots", _I), ("count", _I), ("frontier", _P), ("n_frontier", _I),
        ("links", _P), ("n_links", _I), ("cap_links", _I), ("sizes", _P), ("n_sizes", _I), ("cap_sizes", _I),
        ("transitions", _I), ("found", _I * 12), ("out_keys", _P), ("out_order", _P), ("n_out", _I),
        ("cap_out", _I), ("loc", _P), ("req", _P), ("blk", _P), ("tmp_keys", _P), ("tmp_order", _P),
        ("cap_tmp", _I)]


@functools.cache
def load() -> ctypes.CDLL | None:
    """The compiled kernel, built on first use; None where no C compiler can build it."""
    tag = hashlib.sha256(_SOURCE.read_bytes() + sys.platform.encode()).hexdigest()[:16]
    return built(f"kernel-{tag}.so", lambda path: compile_c(_SOURCE, path, ["-std=gnu99"]), _open)


def _open(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.bp_struct_size.restype = _I
    if lib.bp_struct_size() != ctypes.sizeof(_Struct):
        raise RuntimeError(f"{path}: its bp_search does not match compiled._Struct")
    lib.bp_start.argtypes = [ctypes.POINTER(_Struct), _I]
    lib.bp_levels.argtypes = [ctypes.POINTER(_Struct)] + [_I] * 7
    lib.bp_expand.argtypes = [ctypes.POINTER(_Struct), _P] + [_I] * 4
    for name in ("bp_free", "bp_drop_levels", "bp_drop_successors"):
        getattr(lib, name).argtypes = [ctypes.POINTER(_Struct)]
        getattr(lib, name).restype = None
    return lib


class Search:
    """One search in the kernel over a program's tables (`vector._Tables`, one-word keys)."""

    def __init__(self, lib: ctypes.CDLL, tb: _Tables, initial: int):
        self.lib = lib
        c = np.ascontiguousarray
        dense = tb.slot_base is not None
        none = np.zeros(1, np.int64)
        keep = {  # the arrays the struct points into, kept alive with it
            "shift": tb.shift, "mask": tb.mask, "radix": tb.radix, "size": tb.size, "offset": tb.offset,
            "req_bthread": tb.req.bthread, "req_base": tb.req.base, "req_word": tb.req.word_of,
            "req_value": tb.req.values, "blk_bthread": tb.blk.bthread, "blk_base": tb.blk.base,
            "blk_word": tb.blk.word_of, "blk_value": tb.blk.values,
            "fail_of": tb.fail_of.astype(np.uint8), "failers": tb.failers, "hot_of": tb.hot_of.astype(np.uint8),
            "hot_ids": tb.hot_ids, "n_movers": tb.n_movers, "mover_ptr": tb.mover_ptr,
            "slot_bthread": tb.slot_bthread,
            "slot_base": tb.slot_base if dense else none, "slot_delta": tb.slot_delta if dense else none,
            "slot_key": none if dense else tb.slot_key, "move_key": none if dense else tb.move_key,
            "move_delta": none if dense else tb.move_delta}
        self._keep = {k: c(v) for k, v in keep.items()}
        s = self.s = _Struct(n_bthreads=len(tb.sizes), n_events=tb.n_events, event_words=tb.event_words,
                             packed=int(tb.packed), dense=int(dense), n_req=len(tb.req.bthread),
                             n_blk=len(tb.blk.bthread), n_failers=len(tb.failers), n_hot=len(tb.hot_ids),
                             n_move_keys=0 if dense else len(tb.move_key))
        for name, a in self._keep.items():
            setattr(s, name, a.ctypes.data)
        if not lib.bp_start(ctypes.byref(s), initial):
            raise MemoryError("the compiled kernel could not allocate its first table")

    def levels(self, want: int, fail_fast: bool, max_states: int, room: int, large: int, pause: int,
               max_count: int) -> int:
        """Run bp_levels (see kernel.c): why it returned."""
        return self.lib.bp_levels(ctypes.byref(self.s), want, int(fail_fast), max_states, room, large, pause,
                                  max_count)

    def expand(self, keys: np.ndarray, base: int, want: int, generate: bool) -> bool:
        """Run bp_expand on the one-word keys of ranks base..: False when memory ran out."""
        keys = np.ascontiguousarray(keys[:, 0])
        return bool(self.lib.bp_expand(ctypes.byref(self.s), keys.ctypes.data, len(keys), base, want,
                                       int(generate)))

    def successors(self) -> tuple[np.ndarray, np.ndarray]:
        """bp_expand's distinct successors, sorted (as (n, 1) keys), and each one's least order; its
        buffers are freed."""
        n = self.s.n_out
        out = self._array(self.s.out_keys, n).reshape(-1, 1), self._array(self.s.out_order, n)
        self.lib.bp_drop_successors(ctypes.byref(self.s))
        return out

    def drop_levels(self) -> None:
        """Free the hash table and the levels' buffers once the arrays go on."""
        self.lib.bp_drop_levels(ctypes.byref(self.s))

    def _array(self, pointer: int, n: int) -> np.ndarray:
        """A copy of n int64 at `pointer`."""
        if not n:
            return np.zeros(0, np.int64)
        return np.ctypeslib.as_array(ctypes.cast(pointer, ctypes.POINTER(_I)), (n,)).copy()

    def frontier(self) -> np.ndarray:
        return self._array(self.s.frontier, self.s.n_frontier)

    def links(self) -> np.ndarray:
        return self._array(self.s.links, self.s.n_links)

    def sizes(self) -> list[int]:
        return self._array(self.s.sizes, self.s.n_sizes).tolist()

    def found(self) -> list[list[int]]:
        """Per property (assertion, deadlock, hot terminal): level, rank, b-thread, key (-1: none)."""
        f = list(self.s.found)
        return [f[4 * k:4 * k + 4] for k in range(3)]

    def keys(self) -> np.ndarray:
        """The visited keys, sorted (one copy of them, the table itself is read in place)."""
        table = np.ctypeslib.as_array(ctypes.cast(self.s.table, ctypes.POINTER(_I)), (self.s.slots,))
        keys = table[table >= 0]
        keys.sort()
        return keys

    def table_bytes(self) -> int:
        return 8 * self.s.slots

    def close(self) -> None:
        self.lib.bp_free(ctypes.byref(self.s))
