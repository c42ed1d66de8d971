"""Hot cycles from transition arrays: strongly connected components of each b-thread's hot sub-graph.

The rule is the reference engine's: the earliest-discovered state (least global index) that lies on a
cycle of some b-thread's hot sub-graph (ties: the first b-thread), closed by the lexicographically least
shortest cycle back to it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["HotEdges", "find_hot_cycle"]


class HotEdges:
    """Transitions whose both ends are hot for some b-thread: (src, event, dst) and a bit per hot b-thread."""

    def __init__(self, hot_words: int):
        self.hot_words = hot_words
        self.parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        self.nbytes = 0

    def add(self, src: np.ndarray, event: np.ndarray, dst: np.ndarray, bits: np.ndarray) -> None:
        """Add transitions (global state indices; stored as uint32 while they fit)."""
        if not len(src):
            return
        if max(int(src.max()), int(dst.max())) < (1 << 32):
            src, dst = src.astype(np.uint32), dst.astype(np.uint32)
        self.parts.append((src, event, dst, bits))
        self.nbytes += src.nbytes + event.nbytes + dst.nbytes + bits.nbytes

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self.parts:
            z = np.zeros(0, np.int64)
            return z, z, z, np.zeros((self.hot_words, 0), np.uint64)
        src, ev, dst, bits = zip(*self.parts, strict=True)
        self.parts, self.nbytes = [], 0
        return np.concatenate(src), np.concatenate(ev), np.concatenate(dst), np.concatenate(bits, axis=1)


def find_hot_cycle(edges: HotEdges, hot_ids: list[int], n_states: int) -> tuple[int, int, list[int]] | None:
    """(state, b-thread, cycle events) per the rule above, or None; `hot_ids[k]` is the b-thread of bit k.

    Consumes `edges`.
    """
    src, ev, dst, bits = edges.arrays()
    mark = np.zeros(n_states, bool)
    mark[src] = True
    mark[dst] = True
    nodes = np.flatnonzero(mark)  # global indices of the nodes, ascending: node order is discovery order
    n = len(nodes)
    label = np.cumsum(mark, dtype=np.int32 if n < (1 << 31) else np.int64) - 1
    del mark
    src, dst = label[src], label[dst]
    del label
    from scipy.sparse import csr_matrix  # imported when a liveness search needs it (~40 MB, 0.2 s)
    from scipy.sparse.csgraph import connected_components

    octets = bits.view(np.uint8).reshape(bits.shape[0], -1, 8)
    best = None
    for k, bt in enumerate(hot_ids):
        sel = np.flatnonzero(octets[k >> 6, :, (k & 63) >> 3] & np.uint8(1 << (k & 7)))
        if not len(sel):
            continue
        si, di = src[sel], dst[sel]
        graph = csr_matrix((np.ones(len(si)), (si, di)), shape=(n, n))
        _, labels = connected_components(graph, directed=True, connection="strong")
        del graph
        cyclic = np.bincount(labels) > 1
        cyclic[labels[si[si == di]]] = True
        first = int(np.argmax(cyclic[labels]))
        if cyclic[labels[first]] and (best is None or first < best[0]):
            inside = (labels[si] == labels[first]) & (labels[di] == labels[first])
            best = (first, bt, si[inside], ev[sel[inside]].astype(np.int64), di[inside])
    if best is None:
        return None
    v, bt, si, e, di = best
    return int(nodes[v]), bt, _least_cycle(v, si, e, di, n)


def _least_cycle(v: int, si: np.ndarray, e: np.ndarray, di: np.ndarray, n: int) -> list[int]:
    """The lexicographically least shortest cycle v -> v (event list), by level-synchronous BFS."""
    order = np.lexsort((e, si))
    si, e, di = si[order], e[order], di[order]
    indptr = np.searchsorted(si, np.arange(n + 1))
    prev_node = np.full(n, -1, np.int64)
    prev_event = np.full(n, -1, np.int64)
    seen = np.zeros(n, bool)
    seen[v] = True
    frontier = np.array([v], np.int64)
    while True:
        starts, lens = indptr[frontier], indptr[frontier + 1] - indptr[frontier]
        total = int(lens.sum())
        idx = np.repeat(starts - np.cumsum(lens) + lens, lens) + np.arange(total)
        back = np.flatnonzero(di[idx] == v)
        if len(back):
            u, last = int(si[idx[back[0]]]), int(e[idx[back[0]]])
            break
        tgt = di[idx]
        fresh = np.flatnonzero(~seen[tgt])
        _, first = np.unique(tgt[fresh], return_index=True)
        pos = idx[fresh[np.sort(first)]]
        frontier = di[pos]
        prev_node[frontier] = si[pos]
        prev_event[frontier] = e[pos]
        seen[frontier] = True
    cycle = [last]
    while u != v:
        cycle.append(int(prev_event[u]))
        u = int(prev_node[u])
    return cycle[::-1]
