"""The compiled kernel of the vector engine: whole levels in one numba call while they are small.

The array search pays some 65 µs of numpy calls per level however small the level is, which is most of
the time on models of a few thousand states or of many thin levels. This kernel runs such levels as
plain loops compiled by numba (the optional `fast` extra), and `vector.explore` hands the search back to
the arrays once a level grows past `vector.LARGE_LEVEL` states.

Ranks need no sorting here: a level's states are expanded in rank order and each state's enabled events
in index order, so the first time a successor key is met is by its least (parent rank, event), which is
its least shortest trace, and new states are numbered in the order they are first met. The visited set
is an open-addressing hash table of keys (one int64 word; -1 marks an empty slot) kept at most half full.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["levels", "COMPLETE", "HANDOFF", "PAUSE", "FAIL_FAST", "MAX_STATES", "MAX_MEMORY", "EMPTY_TABLE",
           "BYTES_PER_STATE"]

# Why a call returned.
COMPLETE, HANDOFF, PAUSE, FAIL_FAST, MAX_STATES, MAX_MEMORY = range(6)
# Property flags in `want`, and rows of `found`.
ASSERTION, DEADLOCK, HOT_TERMINAL = range(3)
EMPTY_TABLE = 1 << 12  # initial hash table slots
BYTES_PER_STATE = 64  # at most: 32 in the table (a quarter to half full), 16 of links, 16 of next level

_DE_BRUIJN = 0x03F79D71B4CB0A89
BIT_INDEX = np.zeros(64, np.int64)  # the index of a set bit x from (x * _DE_BRUIJN) >> 58
for _t in range(64):
    BIT_INDEX[((1 << _t) * _DE_BRUIJN % (1 << 64)) >> 58] = _t
_MIX = np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15 as int64: Fibonacci hashing
_jit = numba.njit(cache=True, nogil=True)  # compiled on first use, then loaded from numba's disk cache


@_jit
def _insert(table, bits, key):
    """Put `key` in the table; True when it was not there."""
    mask = len(table) - 1
    i = ((key * _MIX) >> (64 - bits)) & mask
    while True:
        k = table[i]
        if k == key:
            return False
        if k < 0:
            table[i] = key
            return True
        i = (i + 1) & mask


@_jit
def levels(shift, mask, radix, size, packed, offset,
            rq_bthread, rq_base, rq_word, rq_value, bk_bthread, bk_base, bk_word, bk_value,
            fail_of, failers, hot_of, hot_ids,
            n_movers, mover_ptr, slot_bthread, dense, slot_base, slot_delta, slot_key, move_key, move_delta,
            n_events, event_words, bit_index,
            table, count, frontier, want, fail_fast, max_states, room, large, pause, max_count):
    """Expand levels from `frontier` (visited already, in rank order) until one of the stop conditions.

    Returns (table, count, status, frontier, links, sizes, transitions, found): the table and its count
    of committed states; why it returned; the last committed level's keys; the links (parent rank *
    E + event) of the committed levels, one after the other, and their sizes; the transitions of the
    levels whose successors were committed; and per property (rows ASSERTION, DEADLOCK, HOT_TERMINAL)
    the level (0: the given frontier), rank, b-thread and key of its first violation (-1: none).

    A level is committed unless fail fast found a violation in it (FAIL_FAST), or it would pass
    `max_states` (-1: none; MAX_STATES) or `room` states in all (MAX_MEMORY). The call returns once a
    committed level is empty (COMPLETE) or larger than `large`, or the table holds more than `max_count`
    (HANDOFF), or `pause` transitions were committed (PAUSE).
    """
    B = len(shift)
    E = max(1, n_events)
    bits = 0
    while (1 << bits) < len(table):
        bits += 1
    if count == 0:
        for key in frontier:
            if _insert(table, bits, key):
                count += 1
    loc = np.zeros(B, np.int64)
    req = np.zeros(event_words, np.int64)
    blk = np.zeros(event_words, np.int64)
    found = np.full((3, 4), -1, np.int64)
    links = np.zeros(max(16, len(frontier)), np.int64)
    n_links = 0
    sizes = np.zeros(16, np.int64)
    n_sizes = 0
    transitions = 0
    level = 0
    while True:
        n = len(frontier)
        nxt = np.zeros(max(16, n), np.int64)
        nxt_link = np.zeros(max(16, n), np.int64)
        m = 0
        level_transitions = 0
        generate = True
        violated = False
        for r in range(n):
            key = frontier[r]
            for b in range(B):
                loc[b] = (key >> shift[b]) & mask[b] if packed else key // radix[b] % size[b]
            failed = False
            for f in failers:
                if fail_of[offset[f] + loc[f]]:
                    failed = True
                    break
            if failed and want & (1 << ASSERTION) and found[ASSERTION, 0] < 0:
                found[ASSERTION, 0], found[ASSERTION, 1], found[ASSERTION, 3] = level, r, key
                violated = True
            for w in range(event_words):
                req[w] = 0
                blk[w] = 0
            for c in range(len(rq_bthread)):
                req[rq_word[c]] |= rq_value[rq_base[c] + loc[rq_bthread[c]]]
            any_req = False
            any_enabled = False
            for w in range(event_words):
                any_req |= req[w] != 0
            if not failed:
                for c in range(len(bk_bthread)):
                    blk[bk_word[c]] |= bk_value[bk_base[c] + loc[bk_bthread[c]]]
                for w in range(event_words):
                    req[w] &= ~blk[w]
                    any_enabled |= req[w] != 0
            if not failed and not any_enabled:
                if any_req and want & (1 << DEADLOCK) and found[DEADLOCK, 0] < 0:
                    found[DEADLOCK, 0], found[DEADLOCK, 1], found[DEADLOCK, 3] = level, r, key
                    violated = True
                if want & (1 << HOT_TERMINAL) and found[HOT_TERMINAL, 0] < 0:
                    for h in hot_ids:
                        if hot_of[offset[h] + loc[h]]:
                            found[HOT_TERMINAL, 0], found[HOT_TERMINAL, 1] = level, r
                            found[HOT_TERMINAL, 2], found[HOT_TERMINAL, 3] = h, key
                            violated = True
                            break
            if violated and fail_fast:
                generate = False
            if not any_enabled:
                continue
            if generate:  # room for every event (growing here, not per transition, keeps the loop below fast)
                while 2 * (count + m + n_events) > len(table):
                    table, bits = _grown(table, bits)
                if m + n_events > len(nxt):
                    nxt = _longer(nxt, m + n_events)
                    nxt_link = _longer(nxt_link, m + n_events)
            for w in range(event_words):
                x = req[w]
                while x != 0:
                    low = x & -x
                    x ^= low
                    level_transitions += 1
                    if not generate:
                        continue
                    e = w * 64 + bit_index[((low * 0x03F79D71B4CB0A89) >> 58) & 63]
                    s = key
                    for k in range(mover_ptr[e], mover_ptr[e] + n_movers[e]):
                        b = slot_bthread[k]
                        if dense:
                            s += slot_delta[slot_base[k] + loc[b]]
                        else:
                            q = loc[b] * n_events + slot_key[k]
                            p = np.searchsorted(move_key, q)
                            if move_key[p] == q:
                                s += move_delta[p]
                    if _insert(table, bits, s):
                        nxt[m] = s
                        nxt_link[m] = r * E + e
                        m += 1
        if violated and fail_fast:
            return table, count, FAIL_FAST, frontier, links[:n_links], sizes[:n_sizes], transitions, found
        if max_states >= 0 and count + m > max_states:
            return table, count, MAX_STATES, frontier, links[:n_links], sizes[:n_sizes], transitions, found
        if count + m > room:
            return table, count, MAX_MEMORY, frontier, links[:n_links], sizes[:n_sizes], transitions, found
        for k in range(3):  # a property found in this level is not looked for again
            if found[k, 0] >= 0:
                want &= ~(1 << k)
        if n_links + m > len(links):
            links = _longer(links, n_links + m)
        links[n_links:n_links + m] = nxt_link[:m]
        n_links += m
        if n_sizes == len(sizes):
            sizes = _longer(sizes, n_sizes + 1)
        sizes[n_sizes] = m
        n_sizes += 1
        count += m
        transitions += level_transitions
        frontier = nxt[:m].copy()
        level += 1
        status = -1
        if m == 0:
            status = COMPLETE
        elif m > large or count > max_count:
            status = HANDOFF
        elif transitions >= pause:
            status = PAUSE
        if status >= 0:
            return table, count, status, frontier, links[:n_links], sizes[:n_sizes], transitions, found


@_jit
def _grown(table, bits):
    """The table with twice the slots, its keys put in again."""
    bigger = np.full(2 * len(table), -1, np.int64)
    for key in table:
        if key >= 0:
            _insert(bigger, bits + 1, key)
    return bigger, bits + 1


@_jit
def _longer(a, need):
    """`a` copied into an array of at least `need` and twice its length."""
    out = np.zeros(max(need, 2 * len(a)), a.dtype)
    out[:len(a)] = a
    return out
