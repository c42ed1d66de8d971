"""Packed state keys for the vector engine: sorting, de-duplication and the visited store.

A key is one row of an ``(n, W)`` int64 array (W words, each a non-negative mixed-radix code); keys are
ordered lexicographically by word. With W = 1 every operation works on the flat column.
"""

from __future__ import annotations

import numpy as np

__all__ = ["argsort_keys", "new_groups", "merge_sorted", "records", "SortedRuns"]

SMALL_RUN = 1 << 15  # runs smaller than this are merged with every newer run (an insert costs little)


def _flat(keys: np.ndarray) -> np.ndarray | None:
    return keys[:, 0] if keys.shape[1] == 1 else None


def records(keys: np.ndarray) -> np.ndarray:
    """A 1-D view whose order is the lexicographic order of the rows: the flat column (W = 1) or
    structured records (for searchsorted and insert)."""
    w = keys.shape[1]
    if w == 1:
        return np.ascontiguousarray(keys).reshape(-1)
    dtype = np.dtype([(f"w{k}", "<i8") for k in range(w)])
    return np.ascontiguousarray(keys).view(dtype).reshape(-1)


def argsort_keys(keys: np.ndarray) -> np.ndarray:
    """A permutation that sorts the rows of `keys` (not stable)."""
    flat = _flat(keys)
    if flat is not None:
        return flat.argsort()
    return np.lexsort(keys.T[::-1])


def new_groups(sorted_keys: np.ndarray) -> np.ndarray:
    """Bool mask over sorted rows: True where a row differs from the one before it (the first is True)."""
    n = len(sorted_keys)
    out = np.empty(n, bool)
    if n:
        out[0] = True
        flat = _flat(sorted_keys)
        if flat is not None:
            np.not_equal(flat[1:], flat[:-1], out=out[1:])
        else:
            np.any(sorted_keys[1:] != sorted_keys[:-1], axis=1, out=out[1:])
    return out


def merge_sorted(a: np.ndarray, b: np.ndarray, va: np.ndarray | None = None, vb: np.ndarray | None = None,
                 disjoint: bool = False):
    """Merge two sorted runs of distinct keys (and their values): (keys, values or None). A key in both
    runs (unless they are `disjoint`) is kept once, with the lesser value. May change `va`."""
    ra, rb = records(a), records(b)  # rows as scalars: merge along one dimension
    at = ra.searchsorted(rb)
    if len(ra) and not disjoint:
        dup = ra[np.minimum(at, len(ra) - 1)] == rb
        if dup.any():
            if va is not None:
                va[at[dup]] = np.minimum(va[at[dup]], vb[dup])
            keep = ~dup
            at, rb, vb = at[keep], rb[keep], None if vb is None else vb[keep]
    at += np.arange(len(at))  # where b's rows go
    rest = np.ones(len(ra) + len(rb), bool)
    rest[at] = False
    out = []
    for x, y in ((ra, rb), (va, vb)):
        if x is not None:
            z = np.empty(len(rest), x.dtype)
            z[at] = y
            z[rest] = x
            out.append(z)
    return out[0].view(np.int64).reshape(-1, a.shape[1]), out[1] if len(out) > 1 else None


class SortedRuns:
    """The visited set: a few sorted runs of keys, merged geometrically; optionally each key's index."""

    def __init__(self, width: int, with_index: bool):
        self.width = width
        self.with_index = with_index
        self.runs: list[np.ndarray] = []
        self.index: list[np.ndarray] = []
        self.size = 0
        self.nbytes = 0  # merges keep it

    def bytes_per_key(self) -> int:
        return 8 * self.width + (8 if self.with_index else 0)

    def _mergeable(self, sizes: list[int]) -> bool:
        """Merge the last two runs while the older is small or at most twice the newer (sizes fall
        geometrically)."""
        return len(sizes) >= 2 and (sizes[-2] <= 2 * sizes[-1] or sizes[-2] < SMALL_RUN)

    def merge_bytes(self, n_new: int) -> int:
        """The largest transient the merges after adding `n_new` keys may need."""
        sizes = [len(r) for r in self.runs] + [n_new]
        peak = 0
        while self._mergeable(sizes):
            in_place = self.width == 1 and not self.with_index and sizes[-2] >= SMALL_RUN  # see _merge_last_two
            sizes[-2:] = [sizes[-2] + sizes[-1]]
            if not in_place:
                peak = max(peak, sizes[-1])
        return 2 * peak * self.bytes_per_key()

    def add(self, keys: np.ndarray, index: np.ndarray | None = None) -> None:
        """Add distinct sorted keys that are not present yet (with their indices when the store keeps them).

        The store takes `keys` over: it may later grow the array in place.
        """
        if not len(keys):
            return
        self.runs.append(keys)
        if self.with_index:
            self.index.append(index)
        self.size += len(keys)
        self.nbytes += keys.nbytes + (index.nbytes if self.with_index else 0)
        while self._mergeable([len(r) for r in self.runs]):
            self._merge_last_two()

    def _merge_last_two(self) -> None:
        b, a = self.runs.pop(), self.runs.pop()
        if self.width == 1 and not self.with_index and len(a) >= SMALL_RUN:
            # grow the older run in place (realloc: no second copy of it) and sort the whole
            na = len(a)
            if a.base is not None or not a.flags.owndata:
                a = a.copy()
            a.resize((na + len(b), 1), refcheck=False)
            a[na:] = b
            del b
            a[:, 0].sort()
            self.runs.append(a)
            return
        ib, ia = (self.index.pop(), self.index.pop()) if self.with_index else (None, None)
        keys, index = merge_sorted(a, b, ia, ib, disjoint=True)
        self.runs.append(keys)
        if self.with_index:
            self.index.append(index)

    def lookup(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """For sorted `keys`: which are present, and (with indices) their index, -1 where absent."""
        index = np.full(len(keys), -1, np.int64) if self.with_index else None
        q = records(keys)
        found = None
        for k, run in enumerate(self.runs):
            r = records(run)
            pos = r.searchsorted(q)
            np.minimum(pos, len(r) - 1, out=pos)
            hit = r[pos] == q
            found = hit if found is None else found | hit
            if index is not None:
                index[hit] = self.index[k][pos[hit]]
        return (np.zeros(len(keys), bool) if found is None else found), index
