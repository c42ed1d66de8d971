"""`--reduce`: minimise each b-thread's LTS (bisimulation over its labels) before the product.

Two states of one b-thread are merged when they request, wait for and block the same events, are equally
hot, fail alike, give the same costs and move to merged states on every event. The product of the minimised
tables is bisimilar to the original one with the same labels, so every verdict and every reported trace
stays the same; only the state counts shrink (reported with the reduction named).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .compiler import refine
from .program import BThreadTable, CompiledProgram

__all__ = ["minimise", "minimise_program"]


def minimise(b: BThreadTable) -> BThreadTable:
    """The quotient of one b-thread's table by its coarsest bisimulation, numbered breadth-first."""
    cost = b.cost if b.cost is not None else np.zeros(b.request.shape)
    labels = [(b.request[s].tobytes(), b.wait_for[s].tobytes(), b.block[s].tobytes(), bool(b.hot[s]), b.fail[s],
               cost[s].tobytes()) for s in range(b.n_states)]
    edges = [[(int(j), int(b.next[s, j])) for j in np.flatnonzero(b.next[s] >= 0)] for s in range(b.n_states)]
    block = refine(labels, edges)
    order = {block[b.initial]: 0}
    rep = [b.initial]
    queue = [b.initial]
    while queue:
        s = queue.pop(0)
        for _, t in edges[s]:
            if block[t] not in order:
                order[block[t]] = len(order)
                rep.append(t)
                queue.append(t)
    idx = np.array(rep)
    nxt = b.next[idx].copy()
    moved = nxt >= 0
    nxt[moved] = [order[block[t]] for t in nxt[moved]]
    return replace(b, initial=0, request=b.request[idx], wait_for=b.wait_for[idx], block=b.block[idx], next=nxt,
                   hot=b.hot[idx], fail=tuple(b.fail[s] for s in rep),
                   cost=None if b.cost is None else b.cost[idx], labels=tuple(b.labels[s] for s in rep))


def minimise_program(program: CompiledProgram) -> CompiledProgram:
    return replace(program, bthreads=tuple(minimise(b) for b in program.bthreads))
