"""The vectorised engine: level-synchronous breadth-first search over packed product states, with numpy.

It follows the rules of `reference.py` exactly (levels in rank order, classification before expansion,
level-atomic limits, the same hot-cycle choice), so both give identical results.

- A product state is a key of W int64 words over runs of b-threads: bit fields where they take no more
  words than mixed-radix codes, else mixed-radix codes (W = 1 while the product of the state counts
  stays below 2**63).
- A level is expanded in chunks, every step one array operation over all b-threads: decode the (states x
  b-threads) local states, gather and OR the bitmask columns of requests and blocks into enabled words
  (the priority strategy filters them), list the explored (state, event) pairs, and compute each pair's
  successor as its key plus the deltas of the event's mover slots (the b-threads that can change state
  on it, LTSmin's dependency matrix) at the movers' local states.
- Candidates are de-duplicated by sorting; each new state keeps its least (parent rank, event), and the
  next level is ordered by those pairs, i.e. by least shortest trace. A level's new keys are merged into
  sorted runs as chunks arrive (`_Level`); visited keys live in a few sorted runs (`visited.SortedRuns`);
  each level keeps one link per state (parent rank * n_events + event), from which traces are rebuilt.
- Liveness: transitions whose both ends are hot for some b-thread are recorded as arrays and searched by
  `liveness.find_hot_cycle` (strongly connected components per b-thread).
- Memory: the engine's own arrays are estimated before each step; past `Settings.max_memory` (default:
  60% of MemAvailable) it stops with `StopReason.MAX_MEMORY`. `Exploration.peak_bytes` is that estimate.
- Large levels are shared with one forked child process (see `_expand_level`).
- The compiled kernel (`compiled.py`, `kernel.c`; one-word keys, strategy all, no symmetry or hot
  cycles): it runs whole levels while they stay under `LARGE_LEVEL` states (the arrays pay ~65 µs of
  numpy calls per level however small), then expands the chunks of the arrays' levels, handing back
  their successors sorted and de-duplicated. Its results are the arrays' own (tested).
"""

from __future__ import annotations

import ctypes
import functools
import math
import mmap
import multiprocessing
import os
import pickle
import sys
import time
import weakref
from dataclasses import dataclass, field

import numpy as np

from ..errors import BPError
from ..program import CompiledProgram
from . import compiled
from .liveness import HotEdges, find_hot_cycle
from .result import Exploration, Settings, StopReason, Violation
from .visited import SortedRuns, argsort_keys, merge_sorted, new_groups, records

__all__ = ["explore", "tables", "available_memory", "DEFAULT_MEMORY_FRACTION"]

DEFAULT_MEMORY_FRACTION = 0.6
_CODE_LIMIT = 1 << 63
_EPS = 2.0 ** -52
_ONE = np.uint64(1)
_NO_KEY = np.iinfo(np.int64).max
_CHUNK_BYTES = 16 << 20  # working set of one chunk
_MIN_CHUNK = 1024  # states
_PARALLEL_MIN = 1 << 16  # levels at least this large are expanded by two processes
_TERMINAL = frozenset({"deadlock", "hot-terminal"})
_UNGUARDED = 16 << 20  # the default memory budget is read from the system once this much is in use


def available_memory() -> int:
    """MemAvailable from /proc/meminfo in bytes (4 GiB when it cannot be read)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 4 << 30


class _Tables:
    """The program as flat arrays over all b-threads: key layout, per-state masks, mover slots."""

    def __init__(self, program: CompiledProgram):
        bts = program.bthreads
        self.names = [b.name for b in bts]
        self.sizes = [b.n_states for b in bts]
        self.n_events = E = program.n_events
        self.event_words = EW = max(1, (E + 63) // 64)
        # Key layout: bit fields (decoded by shift and mask) where they take no more words than mixed radix
        # codes (decoded by division); a one-state b-thread is decoded as word 0 // 1 % 1 = 0.
        fields = _layout(self.sizes, [1 << (s - 1).bit_length() for s in self.sizes])
        codes = _layout(self.sizes, self.sizes)
        self.packed = PACK_BITS and max(fields[0], default=0) == max(codes[0], default=0)
        word, radix = fields if self.packed else codes
        self.width = max(word, default=0) + 1
        self.word = np.array(word, np.int64)
        self.radix = np.array(radix, np.int64)
        self.size = np.array(self.sizes, np.int64)
        self.shift = np.array([r.bit_length() - 1 for r in radix], np.int64)
        self.mask = np.array([(1 << (s - 1).bit_length()) - 1 for s in self.sizes], np.int64)
        self.offset = program.state_offsets()
        self.initial = np.zeros((1, self.width), np.int64)
        for i, b in enumerate(bts):
            self.initial[0, word[i]] += b.initial * radix[i]

        self.req = _Columns(bts, [b.request for b in bts], EW)
        self.blk = _Columns(bts, [b.block for b in bts], EW)
        self.env = _Columns(bts, [b.request if b.env else None for b in bts], EW)
        self.fail_of = np.concatenate([[f is not None for f in b.fail] for b in bts]).astype(bool)
        self.failers = np.array([i for i, b in enumerate(bts) if any(f is not None for f in b.fail)], np.int64)
        self.messages = [b.fail for b in bts]
        self.hot_of = np.concatenate([np.asarray(b.hot, bool) for b in bts])
        self.hot_ids = np.array([i for i, b in enumerate(bts) if np.any(b.hot)], np.int64)
        self.hot_words = max(1, (len(self.hot_ids) + 63) // 64)

        # Per event, its mover slots: the b-threads that can change state on it. A slot's delta over its
        # b-thread's local states (what the key word gains) is kept densely while that is small, otherwise
        # as the sorted keys (global state * E + event) of the state-changing transitions.
        movers: list[dict[int, np.ndarray]] = [{} for _ in range(E)]
        self.costers: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(E)]
        self.finite_costs = True
        for i, b in enumerate(bts):
            nxt = b.next.astype(np.int64)
            delta = np.where(nxt >= 0, (nxt - np.arange(b.n_states)[:, None]) * radix[i], 0).T.copy()
            for j in np.flatnonzero(delta.any(axis=1)):
                movers[int(b.events[j])][i] = delta[j]
            if b.cost is not None:
                cost = np.ascontiguousarray(b.cost.T, np.float64)
                for j in np.flatnonzero(cost.any(axis=1)):
                    self.costers[int(b.events[j])].append((i, cost[j]))
                    self.finite_costs &= bool(np.isfinite(cost[j]).all())
        slots = [(g, i, d) for g, m in enumerate(movers) for i, d in sorted(m.items())]
        self.n_movers = np.array([len(m) for m in movers] or [0], np.int64)
        self.mover_ptr = np.cumsum(self.n_movers) - self.n_movers
        self.slot_bthread = np.array([i for _, i, _ in slots], np.int64)
        self.slot_word = self.word[self.slot_bthread]
        if sum(len(d) for *_, d in slots) <= DENSE_MOVES:
            self.slot_base = np.cumsum([0] + [len(d) for *_, d in slots[:-1]]).astype(np.int64)[:len(slots)]
            self.slot_delta = np.concatenate([d for *_, d in slots] + [np.zeros(0, np.int64)])
        else:
            self.slot_base = None
            self.slot_key = self.offset[self.slot_bthread] * E + np.array([g for g, *_ in slots], np.int64)
            key = np.concatenate([(self.offset[i] + np.flatnonzero(d)) * E + g for g, i, d in slots]
                                 + [np.zeros(0, np.int64)])
            order = np.argsort(key)
            self.move_key = np.append(key[order], _NO_KEY)  # a sentinel: searchsorted may land on it
            self.move_delta = np.append(np.concatenate([d[d != 0] for *_, d in slots]
                                                       + [np.zeros(0, np.int64)])[order], 0)
        self.n_costers = np.array([len(c) for c in self.costers] or [0], np.int64)
        self.event_dtype = np.uint8 if E <= 256 else np.uint16 if E <= 65536 else np.int32

    def locals(self, keys: np.ndarray) -> np.ndarray:
        """(n, B) the local state of every b-thread in each key."""
        x = keys[:, :1] if self.width == 1 else keys[:, self.word]
        return x >> self.shift & self.mask if self.packed else x // self.radix % self.size

    def hot_bits(self, locs: np.ndarray) -> np.ndarray:
        """(hot_words, n) uint64: bit k set where b-thread hot_ids[k] is hot."""
        hot = self.hot_of[locs[:, self.hot_ids] + self.offset[self.hot_ids]]
        octets = np.zeros((len(locs), 8 * self.hot_words), np.uint8)
        packed = np.packbits(hot, axis=1, bitorder="little")
        octets[:, :packed.shape[1]] = packed
        return np.ascontiguousarray(octets.view(np.uint64).T)


class _Columns:
    """One bitmask table (requests, blocks or environment requests) as its non-zero (b-thread, word)
    columns over each b-thread's local states, sorted by word."""

    def __init__(self, bts, tables: list, event_words: int):
        cols = []
        for i, (b, table) in enumerate(zip(bts, tables, strict=True)):
            if table is None:
                continue
            g = np.asarray(b.events, np.int64)
            if not len(g):
                continue
            bit = np.where(table, _ONE << (g & 63).astype(np.uint64), np.uint64(0))  # (S, L); events sorted
            first = np.flatnonzero(np.diff(g >> 6, prepend=-1))
            masks = np.bitwise_or.reduceat(bit, first, axis=1).T.copy()
            cols += [(int(g[f] >> 6), i, m) for f, m in zip(first, masks, strict=True) if m.any()]
        cols.sort(key=lambda c: c[:2])
        self.event_words = event_words
        self.bthread = np.array([i for _, i, _ in cols], np.int64)
        self.base = np.cumsum([0] + [len(v) for *_, v in cols[:-1]]).astype(np.int64)[:len(cols)]
        self.values = np.concatenate([v for *_, v in cols] + [np.zeros(0, np.uint64)])
        self.word_of = words = np.array([k for k, *_ in cols], np.int64)
        first = np.flatnonzero(np.diff(words, prepend=-1)) if len(cols) else np.zeros(0, np.int64)
        self.starts, self.words = first, words[first]
        self.dense = np.array_equal(self.words, np.arange(event_words))

    def masks(self, locs: np.ndarray) -> np.ndarray:
        """(n, event_words) uint64: the OR of the columns' masks in each row of local states."""
        if not len(self.bthread):
            return np.zeros((len(locs), self.event_words), np.uint64)
        v = self.values[locs[:, self.bthread] + self.base]
        if len(self.starts) == 1:
            red = np.bitwise_or.reduce(v, axis=1, keepdims=True)
        else:
            red = np.bitwise_or.reduceat(v, self.starts, axis=1)
        if self.dense:
            return red
        out = np.zeros((len(locs), self.event_words), np.uint64)
        out[:, self.words] = red
        return out


class _Orbits:
    """Canonical keys under a symmetry group (`bpverify.symmetry`): each state's least key in its orbit."""

    def __init__(self, tb: _Tables, group):
        self.tables, self.group = tb, group
        bt = np.repeat(np.arange(len(tb.sizes)), tb.sizes)  # the b-thread of each global state
        img = group.states
        code = (img - tb.offset[bt[img]]) * tb.radix[bt[img]]  # what a mapped state adds to its key word
        word = tb.word[bt[img]]
        self.add = np.stack([np.where(word == w, code, 0) for w in range(tb.width)], axis=1)  # (G, W, S)
        self.bthread_of = bt

    def canonical(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The least key of each key's orbit, and the element that maps the key there."""
        tb = self.tables
        at = tb.locals(keys) + tb.offset
        best, which = keys.copy(), np.zeros(len(keys), np.int64)
        for g in range(1, len(self.group)):
            k = self.add[g][:, at].sum(axis=2).T  # (n, W)
            less, same = np.zeros(len(keys), bool), np.ones(len(keys), bool)
            for w in range(tb.width):
                less |= same & (k[:, w] < best[:, w])
                same &= k[:, w] == best[:, w]
            best[less] = k[less]
            which[less] = g
        return best, which

    def replay(self, run: _Run, events: tuple[int, ...]) -> tuple[tuple[int, ...], np.ndarray]:
        """The real trace behind the orbit trace `events`, and the element h that maps the real state it
        reaches onto the orbit's key (as a map of global states)."""
        key, g = self.canonical(self.tables.initial)
        h_states, h_events = self.group.states[g[0]], self.group.events[g[0]]
        real = []
        for e in events:
            real.append(int(np.flatnonzero(h_events == e)[0]))
            succ = run.successors(key, self.tables.locals(key), np.zeros(1, np.int64), np.array([e]))
            key, g = self.canonical(succ)
            h_states, h_events = self.group.states[g[0]][h_states], self.group.events[g[0]][h_events]
        return tuple(real), h_states

    def real_local(self, h_states: np.ndarray, i: int, local: int) -> tuple[int, int]:
        """The real (b-thread, local state) that h maps to b-thread i's `local`."""
        x = int(np.flatnonzero(h_states == self.tables.offset[i] + local)[0])
        j = int(self.bthread_of[x])
        return j, x - int(self.tables.offset[j])


def _least(keys: np.ndarray, order: np.ndarray):
    """The distinct keys (sorted), each one's least order, and the sorting permutation and group heads."""
    perm = argsort_keys(keys)
    sk = keys[perm]
    groups = new_groups(sk)
    starts = groups.nonzero()[0]
    return sk[starts], np.minimum.reduceat(order[perm], starts), perm, groups


def _layout(sizes: list[int], spans: list[int]) -> tuple[list[int], list[int]]:
    """Each b-thread's key word and radix when b-thread i takes `spans[i]` codes (one-state: none)."""
    word, radix, w, prod = [], [], 0, 1
    for s, span in zip(sizes, spans, strict=True):
        if s == 1:
            word.append(0)
            radix.append(1)
            continue
        if prod * span >= _CODE_LIMIT:
            w, prod = w + 1, 1
        word.append(w)
        radix.append(prod)
        prod *= span
    return word, radix


def _bits(words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The set bits of (C, W) event words as (state, event) pairs in (state, event) order."""
    octets = words.astype("<u8", copy=False).view(np.uint8)
    if words.shape[1] == 1:  # one word: unpack the octets that can hold events (1, 2, 4 or 8)
        nb = 1 << ((int(words.max()).bit_length() + 7 >> 3) - 1).bit_length() if len(words) else 1
        return _nonzero(np.unpackbits(octets[:, :nb], axis=1, bitorder="little"))
    pw, kw = _nonzero(words)
    r, b = _nonzero(np.unpackbits(octets.reshape(-1, 8)[pw * words.shape[1] + kw], axis=1, bitorder="little"))
    return pw[r], kw[r] * 64 + b


def _nonzero(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """np.nonzero of a 2-D array, through its flat index (several times faster)."""
    flat = (a.view(bool) if a.dtype == np.uint8 else a).ravel().nonzero()[0]
    w = a.shape[1]
    if w & (w - 1) == 0:
        return flat >> (w.bit_length() - 1), flat & (w - 1)
    return np.divmod(flat, w)


def _by_event(e: np.ndarray, n_events: int):
    """(event, positions) for each event present in `e`, positions ascending."""
    small = e.astype(np.int16) if n_events < (1 << 15) else e
    order = np.argsort(small, kind="stable")
    counts = np.bincount(e, minlength=n_events)
    ends = np.cumsum(counts)
    for ev in np.flatnonzero(counts):
        yield int(ev), order[ends[ev] - counts[ev]:ends[ev]]


@dataclass
class _Chunk:
    """What expanding one slice of a level gives (positions are the level's ranks)."""

    start: int = 0
    fail_at: int = -1
    deadlock_at: int = -1
    hot_at: int = -1
    hot_bthread: int = -1
    transitions: int = 0
    generated: bool = False
    new_keys: np.ndarray | None = None  # sorted, not visited before this level
    new_order: np.ndarray | None = None  # (parent rank) * n_events + event, least per key
    edges: tuple | None = None  # (src, event, dst index or -1 when new, hot bits, the new dsts' keys)

    @property
    def violated(self) -> bool:
        return self.fail_at >= 0 or self.deadlock_at >= 0 or self.hot_at >= 0


@dataclass
class _Level:
    """A level's chunks gathered as they come: their findings, their new keys merged into sorted runs
    (each key with its least order; sizes fall geometrically, so merging costs O(n log chunks) and holds
    about twice the level's new keys), and their hot edges."""

    chunks: list = field(default_factory=list)  # _Chunk without arrays
    runs: list = field(default_factory=list)  # (keys, order)
    edges: list = field(default_factory=list)
    transitions: int = 0
    nbytes: int = 0

    def add(self, ch: _Chunk) -> None:
        if ch.edges is not None:
            self.edges.append(ch.edges)
            self.nbytes += sum(x.nbytes for x in ch.edges)
        if ch.new_keys is not None and len(ch.new_keys):
            self._push(ch.new_keys, ch.new_order)
        ch.new_keys = ch.new_order = ch.edges = None
        self.chunks.append(ch)
        self.transitions += ch.transitions

    def absorb(self, other: _Level) -> None:
        """Add what another process gathered."""
        self.chunks += other.chunks
        self.edges += other.edges
        self.transitions += other.transitions
        self.nbytes += sum(x.nbytes for e in other.edges for x in e)
        for keys, order in other.runs:
            self._push(keys, order)

    def _push(self, keys: np.ndarray, order: np.ndarray) -> None:
        self.runs.append((keys, order))
        self.nbytes += keys.nbytes + order.nbytes
        while len(self.runs) >= 2 and len(self.runs[-2][0]) <= 2 * len(self.runs[-1][0]):
            self._merge_last_two()

    def _merge_last_two(self) -> None:
        (kb, ob), (ka, oa) = self.runs.pop(), self.runs.pop()
        self.nbytes -= ka.nbytes + oa.nbytes + kb.nbytes + ob.nbytes
        keys, order = merge_sorted(ka, kb, oa, ob)
        self.runs.append((keys, order))
        self.nbytes += keys.nbytes + order.nbytes

    def new_states(self, width: int) -> tuple[np.ndarray, np.ndarray]:
        """The level's new keys, sorted, and each one's least order (the runs are taken over)."""
        while len(self.runs) >= 2:
            self._merge_last_two()
        keys, order = self.runs.pop() if self.runs else (np.zeros((0, width), np.int64), np.zeros(0, np.int64))
        self.nbytes = 0
        return keys, order


@dataclass
class _Run:
    """The mutable state of one exploration."""

    tables: _Tables
    settings: Settings
    visited: SortedRuns
    edges: HotEdges | None
    budget: int | None  # None: DEFAULT_MEMORY_FRACTION of MemAvailable, read once 16 MB are in use
    t0: float = field(default_factory=time.perf_counter)
    frontier: np.ndarray | None = None
    links: list = field(default_factory=list)  # per level: parent rank * n_events + event, in rank order
    link_bytes: int = 0
    offsets: list = field(default_factory=list)
    found: dict = field(default_factory=dict)
    peak: int = 0
    generate: bool = True  # whether this level's successors are still wanted
    processes: int = 1
    orbits: _Orbits | None = None
    states: int = 0
    transitions: int = 0
    depth: int = 0
    table_bytes: int = 0  # the compiled kernel's hash table
    native: compiled.Search | None = None  # the compiled kernel, where it applies
    degree: float = 1.0  # transitions per state in the last level

    def persistent(self) -> int:
        return (self.visited.nbytes + self.link_bytes + self.table_bytes
                + self.frontier.nbytes + (self.edges.nbytes if self.edges is not None else 0))

    def fits(self, extra: int) -> bool:
        """Whether `extra` more bytes fit in the budget; records the peak of what was allowed."""
        need = self.persistent() + extra
        if need > _UNGUARDED:
            _map_large_arrays()
            if self.budget is None:
                self.budget = int(DEFAULT_MEMORY_FRACTION * available_memory())
        if self.budget is not None and need > self.budget:
            return False
        self.peak = max(self.peak, need)
        return True

    def room(self, per_state: int) -> int:
        """How many more states of `per_state` bytes the budget allows."""
        if self.budget is None:
            self.budget = int(DEFAULT_MEMORY_FRACTION * available_memory())
        return max(0, self.budget - self.persistent()) // per_state

    def trace(self, level: int, rank: int) -> tuple[int, ...]:
        out, E = [], max(1, self.tables.n_events)
        for d in range(level, 0, -1):
            rank, ev = divmod(int(self.links[d][rank]), E)
            out.append(ev)
        return tuple(reversed(out))

    # -- expansion of one chunk -------------------------------------------------------------------------

    def expand(self, a: int, b: int, want: frozenset, generate: bool) -> _Chunk:
        if self.native is not None:
            return self.native_expand(a, b, want, generate)
        tb, out = self.tables, _Chunk(a)
        keys = self.frontier[a:b]
        C = b - a
        locs = tb.locals(keys)
        req = tb.req.masks(locs)
        enabled = req & ~tb.blk.masks(locs)
        failed = None
        if len(tb.failers):
            failed = tb.fail_of[locs[:, tb.failers] + tb.offset[tb.failers]].any(axis=1)
            if failed.any():
                enabled[failed] = 0
                if "assertion" in want:
                    out.fail_at = int(np.argmax(failed))
            else:
                failed = None
        if self.settings.strategy == "priority":
            enabled = self.priority(enabled, locs, C)
        if not want.isdisjoint(_TERMINAL):
            done = enabled.any(axis=1)
            if failed is not None:
                done |= failed
            stuck = (~done).nonzero()[0]
            if "deadlock" in want and len(stuck):
                asks = req[stuck].any(axis=1)
                if asks.any():
                    out.deadlock_at = int(stuck[np.argmax(asks)])
            if "hot-terminal" in want and len(tb.hot_ids) and len(stuck):
                hot = tb.hot_bits(locs[stuck]).any(axis=0)
                if hot.any():
                    out.hot_at = q = int(stuck[np.argmax(hot)])
                    out.hot_bthread = next(int(i) for i in tb.hot_ids if tb.hot_of[tb.offset[i] + locs[q, i]])
        del req
        p, e = _bits(enabled)
        out.transitions = len(p)
        if not generate:
            return out
        if not self.fits(len(p) * (40 + 24 * tb.width)):
            return out
        succ = self.successors(keys, locs, p, e)
        out.generated = True
        if succ is None:
            return out
        order = (p + a) * max(1, tb.n_events) + e
        if self.orbits is not None:  # distinct successors not visited already (fewer to map), then the
            uniq, order, _, _ = _least(succ, order)  # least keys of their orbits
            keep = ~self.visited.lookup(uniq)[0]
            succ, order = self.orbits.canonical(uniq[keep])[0], order[keep]
        uniq, order, perm, groups = _least(succ, order)
        seen, index = self.visited.lookup(uniq)
        fresh = ~seen
        out.new_keys, out.new_order = uniq[fresh], order[fresh]
        if self.edges is not None:
            inv = np.empty(len(perm), np.int64)
            inv[perm] = np.cumsum(groups) - 1
            src_bits = tb.hot_bits(locs)
            dst_bits = tb.hot_bits(tb.locals(uniq))
            bits = np.take(src_bits, p, axis=1) & np.take(dst_bits, inv, axis=1)
            keep = np.flatnonzero(bits.any(axis=0))
            u = inv[keep]
            dst = np.where(seen[u], index[u], -1)
            out.edges = (self.offsets[-1] + a + p[keep], e[keep].astype(tb.event_dtype), dst, bits[:, keep],
                         uniq[u[~seen[u]]])
        return out

    def native_expand(self, a: int, b: int, want: frozenset, generate: bool) -> _Chunk:
        """`expand` by the compiled kernel: the successors come sorted and de-duplicated."""
        out = _Chunk(a)
        generate = generate and self.fits(int((b - a) * 64 * self.degree))  # the successors and a copy
        if not self.native.expand(self.frontier[a:b], a, _want_bits(want), generate):
            return out
        out.transitions = self.native.s.transitions
        fail, deadlock, hot = self.native.found()  # each: level, rank, b-thread, key
        out.fail_at, out.deadlock_at, out.hot_at, out.hot_bthread = fail[1], deadlock[1], hot[1], hot[2]
        if generate:
            out.generated = True
            keys, order = self.native.successors()
            fresh = ~self.visited.lookup(keys)[0]
            out.new_keys, out.new_order = keys[fresh], order[fresh]
        return out

    def successors(self, keys: np.ndarray, locs: np.ndarray, p: np.ndarray, e: np.ndarray):
        """The successors of the (chunk position, event) pairs (None for no pairs): the key plus, for each
        mover slot of the pair's event, the slot's delta at its b-thread's state."""
        tb = self.tables
        if not len(p):
            return None
        succ = keys.take(p, axis=0)
        cnt = tb.n_movers[e]
        ends = cnt.cumsum()
        total = int(ends[-1])
        if not total:
            return succ
        first = ends - cnt
        slot = (tb.mover_ptr[e] - first).repeat(cnt)  # the (pair, mover slot) entries, pair-major
        slot += np.arange(total)
        at = (p * locs.shape[1]).repeat(cnt)
        at += tb.slot_bthread[slot]
        loc = locs.ravel().take(at)
        if tb.slot_base is not None:
            loc += tb.slot_base[slot]
            d = tb.slot_delta.take(loc)
        else:
            loc *= tb.n_events
            loc += tb.slot_key[slot]
            pos = tb.move_key.searchsorted(loc)
            d = np.where(tb.move_key[pos] == loc, tb.move_delta[pos], 0)
        if tb.width == 1:  # sum each pair's entries
            moved = cnt > 0
            if moved.all():
                succ[:, 0] += np.add.reduceat(d, first)
            else:
                succ[moved, 0] += np.add.reduceat(d, first[moved])
        else:  # sum each (pair, key word) run of entries: slots are ordered by b-thread, hence by word
            word = tb.slot_word[slot]
            run = np.ones(total, bool)
            run[1:] = word[1:] != word[:-1]
            run[first[cnt > 0]] = True
            head = run.nonzero()[0]
            succ[np.repeat(np.arange(len(p)), cnt)[head], word[head]] += np.add.reduceat(d, head)
        return succ

    def priority(self, enabled: np.ndarray, locs: np.ndarray, C: int) -> np.ndarray:
        """The explored events: enabled environment events plus the enabled system event of least cost."""
        tb = self.tables
        env = tb.env.masks(locs)
        chosen = enabled & env
        p, e = _bits(enabled & ~env)
        if not len(p):
            return chosen
        best = np.full(C, -1, np.int64)
        many = np.bincount(p, minlength=C)[p] >= 2
        best[p[~many]] = e[~many]
        if many.any():
            pm, em = p[many], e[many]
            cost, tol = self.costs(locs, pm, em)
            heads = new_groups(pm[:, None])
            starts = np.flatnonzero(heads)
            gid = np.cumsum(heads) - 1
            low = np.minimum.reduceat(cost, starts)
            at_min = np.flatnonzero(cost == low[gid])
            at_min = at_min[new_groups(gid[at_min][:, None])]
            pick = np.full(len(starts), -1, np.int64)
            pick[gid[at_min]] = at_min
            unsure = np.zeros(len(starts), bool)
            bad = ~np.isfinite(cost)
            unsure[gid[bad]] = True
            unsure |= pick < 0
            if tol is not None:
                pk = pick[gid]
                tb_ = tol[pk] + tol
                close = (tb_ > 0) & ~(np.abs(cost - cost[pk]) > tb_) & (np.arange(len(cost)) != pk)
                unsure[gid[close]] = True
            ok = np.flatnonzero(~unsure)
            best[pm[starts[ok]]] = em[pick[ok]]
            ends = np.append(starts[1:], len(pm))
            for g in np.flatnonzero(unsure):
                q = int(pm[starts[g]])
                cands = [int(x) for x in em[starts[g]:ends[g]]]
                best[q] = min(cands, key=lambda ev: (self.exact_cost(locs, q, ev), ev))
        st = np.flatnonzero(best >= 0)
        be = best[st]
        chosen[st, be >> 6] |= _ONE << (be & 63).astype(np.uint64)
        return chosen

    def costs(self, locs: np.ndarray, p: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Approximate total costs of (state, event) pairs, and error bounds (None when they are exact)."""
        tb = self.tables
        cost = np.zeros(len(p))
        exact = tb.finite_costs and tb.n_costers.max() <= 2
        absum = None if exact else np.zeros(len(p))
        for ev, pos in _by_event(e, tb.n_events):
            ps = p[pos]
            acc = np.zeros(len(pos))
            for i, c in tb.costers[ev]:
                v = c[locs[ps, i]]
                acc += v
                if absum is not None:
                    absum[pos] += np.abs(v)
            cost[pos] = acc
        if absum is None:
            return cost, None
        k = tb.n_costers[e]
        return cost, np.where(k >= 3, k * _EPS * absum, 0.0)

    def exact_cost(self, locs: np.ndarray, q: int, ev: int) -> float:
        return math.fsum(float(c[locs[q, i]]) for i, c in self.tables.costers[ev])


PACK_BITS = True  # key fields as bit fields where they take no more words (tests switch it off)
DENSE_MOVES = 1 << 20  # mover slot deltas are kept densely up to this many entries (8 MB)
COMPILED = True  # small levels run in the compiled kernel where it can be built (tests switch it off)
LARGE_LEVEL = 1 << 16  # the compiled kernel hands a level larger than this to the arrays (and both cores)
KERNEL_STATES = 1 << 22  # or once it has visited more states than this (a hash table of 40-60 MB)
_PAUSE = 1 << 20  # transitions between the compiled kernel's returns (progress, time limit)


_TABLES: weakref.WeakKeyDictionary[CompiledProgram, _Tables] = weakref.WeakKeyDictionary()


def tables(program: CompiledProgram) -> _Tables:
    """The engine's arrays for `program`, built on first use (linear in the program's tables: crossing
    8 ms, the Berlin crop 0.5 s) and kept while the program lives."""
    tb = _TABLES.get(program)
    if tb is None:
        tb = _TABLES[program] = _Tables(program)
    return tb


def explore(program: CompiledProgram, settings: Settings, processes: int | None = None) -> Exploration:
    """Explore the product of `program` breadth-first under `settings`, vectorised.

    `processes` (1 or 2; None: 2 where the machine has two cores and can fork) expand large levels; the
    result does not depend on it, nor on whether small levels ran in the compiled kernel.
    """
    tb = tables(program)
    kinds = settings.kinds()
    live = bool(kinds & {"hot-cycle", "hot-terminal"}) and len(tb.hot_ids) > 0
    cycles = "hot-cycle" in kinds and live
    run = _Run(tb, settings, SortedRuns(tb.width, cycles), HotEdges(tb.hot_words) if cycles else None,
               settings.max_memory)
    run.processes = processes if processes is not None else (2 if _can_fork() else 1)
    if settings.symmetry is not None:
        if cycles or settings.strategy != "all":
            raise BPError("symmetry reduction checks deadlock, safety and hot terminal states under strategy "
                          "all: hot cycles and the priority strategy's ties are not invariant under it")
        run.orbits = _Orbits(tb, settings.symmetry)
    run.frontier = tb.initial if run.orbits is None else run.orbits.canonical(tb.initial)[0]
    run.links.append(np.zeros(1, np.uint32))
    run.offsets.append(0)
    run.states = 1
    lib = None
    if COMPILED and tb.width == 1 and settings.strategy == "all" and run.orbits is None and not cycles:
        lib = compiled.load()
    try:
        if lib is not None:
            run.native = compiled.Search(lib, tb, int(run.frontier[0, 0]))
            stop = _compiled_levels(run, kinds)
        else:
            run.visited.add(run.frontier.copy(), np.zeros(1, np.int64))
            stop = None
        run.peak = max(run.peak, run.persistent())
        if stop is None:
            stop = _array_levels(run, kinds)
        reached = _reached(run) if settings.keep_states else None
    finally:
        if run.native is not None:
            run.native.close()

    if cycles and not (settings.fail_fast and run.found):
        hit = find_hot_cycle(run.edges, tb.hot_ids, run.visited.size)
        if hit is not None:
            state, bt, cycle = hit
            level = int(np.searchsorted(run.offsets, state, side="right")) - 1
            prefix = run.trace(level, state - run.offsets[level])
            run.found["hot-cycle"] = Violation("hot-cycle", prefix + tuple(cycle),
                                               "a b-thread can stay hot forever", tb.names[bt], len(prefix))
            if settings.fail_fast and stop is StopReason.COMPLETE:
                stop = StopReason.FAIL_FAST
    violations = tuple(run.found[k] for k in ("deadlock", "assertion", "hot-cycle", "hot-terminal")
                       if k in run.found)
    return Exploration(run.states, run.transitions, violations, stop, time.perf_counter() - run.t0,
                       settings.strategy, settings.properties, run.depth, "vector", run.peak, reached)


def _reached(run: _Run) -> np.ndarray:
    """The local states of every visited key, (states, b-threads), in the smallest unsigned dtype."""
    tb = run.tables
    if run.visited.size or run.native is None:
        keys = np.concatenate(run.visited.runs) if run.visited.runs else np.zeros((0, tb.width), np.int64)
    else:  # the compiled kernel kept every key
        keys = run.native.keys().reshape(-1, 1)
    top = max(tb.sizes, default=1)
    out = np.empty((len(keys), len(tb.sizes)), np.uint8 if top <= 256 else np.uint16 if top <= 65536 else np.int64)
    step = 1 << 18
    for a in range(0, len(keys), step):
        out[a:a + step] = tb.locals(keys[a:a + step])
    return out


def _array_levels(run: _Run, kinds: frozenset) -> StopReason:
    """Explore level by level with the arrays from `run.frontier` (visited already) to the end."""
    tb, settings = run.tables, run.settings
    E = max(1, tb.n_events)
    while len(run.frontier):
        level = len(run.links) - 1
        n = len(run.frontier)
        per_state = 64 + 8 * len(tb.sizes) + 48 * tb.event_words + (40 + 24 * tb.width) * run.degree
        size = int(max(_MIN_CHUNK, min(_CHUNK_BYTES, (run.budget or _CHUNK_BYTES << 4) >> 4) // per_state))
        parts = -(-n // size)
        bounds = [(0, n)] if parts == 1 else [(n * k // parts, n * (k + 1) // parts) for k in range(parts)]
        want = kinds.difference(run.found)
        run.generate = True
        new = _expand_level(run, bounds, want)
        _classify(run, new.chunks, level)
        if settings.fail_fast and run.found:
            return StopReason.FAIL_FAST
        if settings.max_seconds is not None and time.perf_counter() - run.t0 > settings.max_seconds:
            return StopReason.MAX_SECONDS
        if not run.generate:
            return StopReason.MAX_MEMORY
        keys, order = new.new_states(tb.width)
        if settings.max_states is not None and run.states + len(keys) > settings.max_states:
            return StopReason.MAX_STATES
        link_dtype = _link_dtype(n * E)
        commit = len(keys) * (16 * tb.width + run.visited.bytes_per_key() + 24) \
            + run.visited.merge_bytes(len(keys))
        if not run.fits(commit):
            return StopReason.MAX_MEMORY
        run.transitions += new.transitions
        run.degree = max(1.0, new.transitions / n)
        rank = order.argsort()
        offset = run.offsets[-1] + n
        index = None
        if run.edges is not None:
            index = np.empty(len(keys), np.int64)
            index[rank] = offset + np.arange(len(keys))
            for src, ev, dst, bits, fresh in new.edges:
                dst[dst < 0] = index[records(keys).searchsorted(records(fresh))]
                run.edges.add(src, ev, dst, bits)
        del new
        run.frontier = keys[rank]
        run.links.append(order[rank].astype(link_dtype))
        run.link_bytes += run.links[-1].nbytes
        del order
        run.states += len(keys)
        run.visited.add(keys, index)
        del keys
        run.offsets.append(offset)
        if len(run.frontier):
            run.depth += 1
        run.fits(0)
        if settings.progress:
            settings.progress(run.states, run.transitions, run.depth, time.perf_counter() - run.t0)
    return StopReason.COMPLETE


def _link_dtype(top: int) -> type:
    """The dtype of a level's links (parent rank * E + event) when they stay below `top`."""
    return np.uint32 if top < (1 << 32) else np.int64


_KINDS = ("assertion", "deadlock", "hot-terminal")  # the rows of the compiled kernel's findings


def _want_bits(kinds: frozenset) -> int:
    return sum(1 << k for k, kind in enumerate(_KINDS) if kind in kinds)


def _compiled_levels(run: _Run, kinds: frozenset) -> StopReason | None:
    """Explore from the initial state with the compiled kernel while levels stay small: the stop reason,
    or None when the arrays go on (`run.frontier` and `run.visited` then hold where it stands)."""
    tb, settings = run.tables, run.settings
    E = max(1, tb.n_events)
    search = run.native
    max_states = -1 if settings.max_states is None else settings.max_states
    while True:
        want = _want_bits(kinds.difference(run.found))
        level = len(run.links) - 1
        status = search.levels(want, settings.fail_fast, max_states,
                               run.states + run.room(compiled.BYTES_PER_STATE), LARGE_LEVEL, _PAUSE,
                               KERNEL_STATES)
        links, at = search.links(), 0
        for m in search.sizes():
            parent = len(run.links[-1])
            run.links.append(links[at:at + m].astype(_link_dtype(parent * E)))
            run.link_bytes += run.links[-1].nbytes
            run.offsets.append(run.offsets[-1] + parent)
            at += m
            if m:
                run.depth += 1
        del links
        run.transitions += search.s.transitions
        run.states = search.s.count
        run.table_bytes = search.table_bytes()
        run.frontier = search.frontier().reshape(-1, 1)
        for k, (lv, r, bthread, key) in enumerate(search.found()):
            if lv >= 0:
                _record(run, _KINDS[k], level + lv, r, np.array([key], np.int64),
                        bthread if bthread >= 0 else None)
        if status == compiled.FAIL_FAST:
            return StopReason.FAIL_FAST
        if status == compiled.MAX_STATES:
            return StopReason.MAX_STATES
        if status in (compiled.MAX_MEMORY, compiled.NO_MEMORY) or not run.fits(0):
            return StopReason.MAX_MEMORY
        if settings.progress:
            settings.progress(run.states, run.transitions, run.depth, time.perf_counter() - run.t0)
        if status == compiled.COMPLETE:
            return StopReason.COMPLETE
        if settings.max_seconds is not None and time.perf_counter() - run.t0 > settings.max_seconds:
            return StopReason.MAX_SECONDS
        if status == compiled.HANDOFF:
            run.visited.add(search.keys().reshape(-1, 1))
            search.drop_levels()
            run.table_bytes = 0
            return None


def _expand_level(run: _Run, bounds: list[tuple[int, int]], want: frozenset) -> _Level:
    """Expand one level chunk by chunk; a large level is shared with a forked child.

    `run.generate` turns False when a chunk's successors did not fit in the memory budget, or (fail fast) a
    violation was found: later chunks then only classify. With two processes the parent takes chunks
    from the front and the child from the back until they meet (so a busy second core costs little); the
    child sees the parent's arrays copy-on-write and sends what it gathered back pickled. Chunks do not
    depend on where they were computed: the results are a single process's.
    """
    level = _Level()

    def add(ch: _Chunk) -> None:
        level.add(ch)
        if not ch.generated or not run.fits(level.nbytes):
            run.generate = False
        if run.settings.fail_fast and ch.violated:
            run.generate = False

    n = bounds[-1][1]
    if len(bounds) < 2 or n < _PARALLEL_MIN or run.processes < 2:
        for a, b in bounds:
            add(run.expand(a, b, want, run.generate))
        return level
    counter = np.frombuffer(mmap.mmap(-1, 16), np.int64)  # shared: [next from the front, end of the front]
    counter[:] = (0, len(bounds))
    lock = multiprocessing.get_context("fork").Lock()

    def claim(front: bool) -> int | None:
        with lock:
            lo, hi = int(counter[0]), int(counter[1])
            if lo >= hi:
                return None
            counter[0 if front else 1] = lo + 1 if front else hi - 1
            return lo if front else hi - 1

    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: expand chunks from the back, send them, leave without cleanup
        code = 1
        try:
            os.close(rfd)
            theirs = _Level()
            while (k := claim(False)) is not None:
                theirs.add(run.expand(*bounds[k], want, True))
            with os.fdopen(wfd, "wb") as f:
                pickle.dump(theirs, f, protocol=5)
            code = 0
        finally:
            os._exit(code)
    os.close(wfd)
    try:
        while (k := claim(True)) is not None:
            add(run.expand(*bounds[k], want, run.generate))
        with os.fdopen(rfd, "rb") as f:
            data = f.read()
    finally:
        _, status = os.waitpid(pid, 0)
    if status == 0:
        theirs = pickle.loads(data)
        del data
        level.absorb(theirs)
        if not run.fits(level.nbytes):
            run.generate = False
        if run.settings.fail_fast and any(ch.violated for ch in theirs.chunks):
            run.generate = False
    else:  # the child failed (e.g. out of memory): do its chunks here
        done = {ch.start for ch in level.chunks}
        for a, b in bounds:
            if a not in done:
                add(run.expand(a, b, want, run.generate))
    return level


@functools.cache
def _map_large_arrays() -> None:
    """Have glibc allocate blocks of 8 MB or more with mmap, so freeing them returns them to the system.
    Its default raises that threshold after each free, which kept freed level arrays in the heap (about
    70 MB of philosophers n = 15's peak, at no cost in speed)."""
    try:
        ctypes.CDLL("libc.so.6").mallopt(-3, 8 << 20)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):  # not glibc
        pass


def _can_fork() -> bool:
    return hasattr(os, "fork") and sys.platform.startswith("linux") and len(os.sched_getaffinity(0)) >= 2


def _classify(run: _Run, chunks: list[_Chunk], level: int) -> None:
    """Record the level's first failed, deadlocked and hot terminal states (rank order) not found before."""
    for ch in sorted(chunks, key=lambda c: c.start):
        for kind, at in (("assertion", ch.fail_at), ("deadlock", ch.deadlock_at), ("hot-terminal", ch.hot_at)):
            if at >= 0 and kind not in run.found:
                r = ch.start + at
                _record(run, kind, level, r, run.frontier[r], ch.hot_bthread if kind == "hot-terminal" else None)


_MESSAGES = {"deadlock": "no requested event is enabled",
             "hot-terminal": "the program stops while a b-thread is hot"}


def _record(run: _Run, kind: str, level: int, r: int, key: np.ndarray, bthread: int | None = None) -> None:
    """Record a violation at the state of rank `r` in `level`, whose key is `key` (for an assertion, the
    b-thread that failed is found from it; for a hot terminal state, `bthread` is the hot one)."""
    tb = run.tables
    message, local = _MESSAGES.get(kind, ""), 0
    if kind == "assertion":
        loc = tb.locals(key[None])[0]
        bthread = next(int(i) for i in tb.failers if tb.fail_of[tb.offset[i] + loc[i]])
    if bthread is not None:
        local = int(tb.locals(key[None])[0, bthread])
    trace = run.trace(level, r)
    if run.orbits is not None:  # the real trace, and the real b-thread that fails or stays hot
        trace, h = run.orbits.replay(run, trace)
        if bthread is not None:
            bthread, local = run.orbits.real_local(h, bthread, local)
    if kind == "assertion":
        message = tb.messages[bthread][local]
    run.found[kind] = Violation(kind, trace, message, None if bthread is None else tb.names[bthread])
