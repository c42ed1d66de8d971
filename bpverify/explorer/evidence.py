"""What an exploration's reached states show, in one pass over them: every transition the strategy explores
from them, the hot b-threads' rankings (certificates of no hot cycle) and what was never exercised
(vacuity, docs/CERTIFICATES.md).

The pass reuses the vector engine's arrays (`vector.tables`): it is engine code. What it produces is
checked elsewhere: rankings by `bpverify.recheck`, which does not import this module.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from ..program import CompiledProgram
from . import vector
from .result import Settings
from .visited import argsort_keys, records

__all__ = ["Facts", "transitions", "rankings", "facts", "vacuity", "source_line"]

CHUNK = 1 << 16


def _keys(tb: vector._Tables, locs: np.ndarray) -> np.ndarray:
    """The vector engine's keys of rows of local states."""
    keys = np.zeros((len(locs), tb.width), np.int64)
    for i in range(locs.shape[1]):
        keys[:, tb.word[i]] += locs[:, i].astype(np.int64) * tb.radix[i]
    return keys


def _enabled_pairs(program: CompiledProgram, locs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The enabled (row, event) pairs of rows of local states, sorted, computed from the sparse requests
    (many events, few requested per state: cheaper than the engine's bitmask words)."""
    rows, evs = [], []
    for i, b in enumerate(program.bthreads):
        per = b.request.sum(axis=1)
        if not per.any():
            continue
        s, j = np.nonzero(b.request)
        ptr = np.concatenate([[0], np.cumsum(per)])
        loc = locs[:, i]
        cnt = per[loc]
        first = np.repeat(ptr[loc] - np.cumsum(cnt) + cnt, cnt) + np.arange(int(cnt.sum()))
        rows.append(np.repeat(np.arange(len(locs)), cnt))
        evs.append(b.events[j[first]].astype(np.int64))
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    E = max(1, program.n_events)
    code = np.concatenate(rows) * E + np.concatenate(evs)
    code.sort()
    code = code[np.concatenate([[True], code[1:] != code[:-1]])] if len(code) else code
    row, ev = np.divmod(code, E)
    ok = np.ones(len(row), bool)
    for i, b in enumerate(program.bthreads):
        if not b.block.any() and not any(f is not None for f in b.fail):
            continue
        loc = locs[row, i]
        if any(f is not None for f in b.fail):
            ok &= np.array([f is None for f in b.fail])[loc]
        if b.block.any():
            col = np.full(E, -1, np.int64)
            col[b.events] = np.arange(len(b.events))
            c = col[ev]
            hit = c >= 0
            ok[hit] &= ~b.block[loc[hit], c[hit]]
    return row[ok], ev[ok]


def transitions(program: CompiledProgram, reached: np.ndarray, strategy: str,
                targets: bool = True) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray | None]]:
    """(source row, event, target row) of every transition the strategy explores from the rows of `reached`
    (target -1 where it is not among them; None without `targets`), chunk by chunk."""
    tb = vector.tables(program)
    run = vector._Run(tb, Settings(strategy), None, None, None)
    if targets:
        keys = _keys(tb, reached)
        order = argsort_keys(keys)
        table = records(keys[order])
    for a in range(0, len(reached), CHUNK):
        locs = reached[a:a + CHUNK].astype(np.int64)
        if strategy == "priority":
            enabled = tb.req.masks(locs) & ~tb.blk.masks(locs)
            if len(tb.failers):
                enabled[tb.fail_of[locs[:, tb.failers] + tb.offset[tb.failers]].any(axis=1)] = 0
            p, e = vector._bits(run.priority(enabled, locs, len(locs)))
        else:
            p, e = _enabled_pairs(program, locs)
        if not len(p):
            continue
        if not targets:
            yield a + p, e.astype(np.int64), None
            continue
        succ = records(run.successors(keys[a:a + CHUNK], locs, p, e))
        pos = np.minimum(table.searchsorted(succ), max(0, len(table) - 1))
        dst = np.where(table[pos] == succ, order[pos], -1)
        yield a + p, e.astype(np.int64), dst


def rankings(program: CompiledProgram, reached: np.ndarray, strategy: str) -> dict[int, np.ndarray]:
    """Per b-thread with hot states: each row's rank (its longest hot path's length; 0 where not hot), which
    every hot-to-hot transition decreases. Raises ValueError when some b-thread has a hot cycle."""
    hot = {i: b.hot[reached[:, i]] for i, b in enumerate(program.bthreads) if b.hot.any()}
    edges: dict[int, list] = {i: [] for i in hot}
    for src, _, dst in transitions(program, reached, strategy):
        ok = dst >= 0
        for i, h in hot.items():
            keep = ok & h[src] & h[np.maximum(dst, 0)]
            edges[i].append((src[keep], dst[keep]))
    out = {}
    for i, h in hot.items():
        src = np.concatenate([s for s, _ in edges[i]] + [np.zeros(0, np.int64)])
        dst = np.concatenate([d for _, d in edges[i]] + [np.zeros(0, np.int64)])
        rank = np.zeros(len(reached), np.int64)
        done = ~h.copy()
        alive = np.ones(len(src), bool)
        level = 0
        while not done.all():  # peel the rows with no hot successor left, level by level
            busy = np.zeros(len(reached), bool)
            busy[src[alive]] = True
            peel = ~done & ~busy
            if not peel.any():
                raise ValueError(f"b-thread {program.bthreads[i].name} has a hot cycle")
            rank[peel] = level
            done |= peel
            alive &= ~peel[dst]
            level += 1
        out[i] = rank
    return out


@dataclass
class Facts:
    """What passes exercised, as sets of indices (merged over the passes of one check)."""

    requested: set = field(default_factory=set)  # events requested in a reached state
    selected: set = field(default_factory=set)  # events explored
    waiting: set = field(default_factory=set)  # (b-thread, event) waited for in a reached state
    triggered: set = field(default_factory=set)  # (b-thread, event) explored while it was waited for
    armed: set = field(default_factory=set)  # (b-thread, fail state) one event away from a reached state
    entered: set = field(default_factory=set)  # (b-thread, hot state) reached
    moved: set = field(default_factory=set)  # b-threads that left their initial state
    complete: bool = True

    def merge(self, other: Facts) -> None:
        for name in ("requested", "selected", "waiting", "triggered", "armed", "entered", "moved"):
            getattr(self, name).update(getattr(other, name))
        self.complete &= other.complete


def facts(program: CompiledProgram, reached: np.ndarray, strategy: str, complete: bool) -> Facts:
    """What the exploration that reached `reached` exercised (`complete`: it explored everything)."""
    out = Facts(complete=complete)
    E = program.n_events
    selected = np.zeros(E, bool)
    triggered = [np.zeros((b.n_states, len(b.events)), bool) for b in program.bthreads]
    column = []
    for b in program.bthreads:
        col = np.full(E, -1, np.int64)
        col[b.events] = np.arange(len(b.events))
        column.append(col)
    for src, e, _ in transitions(program, reached, strategy, targets=False):
        selected[e] = True
        for i, b in enumerate(program.bthreads):
            if not b.wait_for.any():
                continue
            c = column[i][e]
            s = reached[src[c >= 0], i]
            c = c[c >= 0]
            w = b.wait_for[s, c]
            triggered[i][s[w], c[w]] = True
    out.selected = set(map(int, np.flatnonzero(selected)))
    for i, b in enumerate(program.bthreads):
        present = np.zeros(b.n_states, bool)
        present[reached[:, i]] = True
        out.requested |= set(map(int, b.events[b.request[present].any(axis=0)]))
        waits = b.wait_for & present[:, None]
        out.waiting |= {(i, int(b.events[j])) for j in np.flatnonzero(waits.any(axis=0))}
        out.triggered |= {(i, int(b.events[j])) for j in np.flatnonzero(triggered[i].any(axis=0))}
        nxt = b.next[present]
        out.armed |= {(i, int(f)) for f in np.unique(nxt[nxt >= 0]) if b.fail[f] is not None}
        out.entered |= {(i, int(s)) for s in np.flatnonzero(present & b.hot)}
        if (present & (np.arange(b.n_states) != b.initial)).any():
            out.moved.add(i)
    return out


def source_line(label: str) -> int | None:
    """The source line in a compiled state's label ("line 12 (...)", "failed at line 30: ...")."""
    m = re.search(r"\bline (\d+)", label)
    return int(m.group(1)) if m else None


def vacuity(program: CompiledProgram, f: Facts) -> dict:
    """The JSON `vacuity` object: what the exploration never exercised (docs/CERTIFICATES.md)."""
    ev, bts = program.events, program.bthreads
    unarmed, cold = [], []
    for i, b in enumerate(bts):
        for s in range(b.n_states):
            if b.fail[s] is not None and (i, s) not in f.armed:
                unarmed.append({"bthread": b.name, "message": b.fail[s], "line": source_line(b.labels[s])})
            if b.hot[s] and (i, s) not in f.entered:
                cold.append({"bthread": b.name, "state": b.labels[s] or str(s), "line": source_line(b.labels[s])})
    can_move = [bool(((b.next >= 0) & (b.next != b.initial))[b.initial].any()) for b in bts]
    out = {"complete": f.complete,
           "events_never_selected": [ev[e] for e in sorted(f.requested - f.selected)],
           "waits_never_triggered": [{"bthread": bts[i].name, "event": ev[e]}
                                     for i, e in sorted(f.waiting - f.triggered)],
           "assertions_never_armed": unarmed,
           "hot_states_never_entered": cold,
           "bthreads_never_moved": [b.name for i, b in enumerate(bts) if can_move[i] and i not in f.moved]}
    out["count"] = sum(len(v) for k, v in out.items() if isinstance(v, list))
    return out
