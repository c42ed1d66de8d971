"""The core explorer: breadth-first search over the product, one Python tuple per state.

It is the readable reference for the vectorised engine (`vector.py`): both follow the same rules.

- Levels are expanded in *rank order* (each state's lexicographically least shortest trace), events in
  index order (= string order), so the first discovery of a state gives its least shortest trace.
- A level's states are classified (fail, deadlock, hot terminal) when the level is complete; with
  ``fail_fast`` the search stops after the first level that holds a violation.
- A hot cycle is reported at the earliest-discovered state that lies on a cycle of some b-thread's hot
  sub-graph (ties: the first such b-thread), closed by the least shortest cycle back to it.
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np

from ..program import CompiledProgram
from .result import Exploration, Settings, StopReason, Violation

__all__ = ["explore"]


class _Tables:
    """Per b-thread, per state: bitmasks over the global alphabet and successor maps."""

    def __init__(self, program: CompiledProgram):
        self.n = len(program.bthreads)
        self.req, self.wait, self.block, self.next, self.hot, self.fail, self.cost = [], [], [], [], [], [], []
        self.touch: list[list[int]] = [[] for _ in range(program.n_events)]
        self.env = [b.env for b in program.bthreads]
        for i, b in enumerate(program.bthreads):
            specs = [b.state_spec(s) for s in range(b.n_states)]
            self.req.append([sum(1 << e for e in sp.request) for sp in specs])
            self.wait.append([sum(1 << e for e in sp.wait_for) for sp in specs])
            self.block.append([sum(1 << e for e in sp.block) for sp in specs])
            self.next.append([dict(sp.next) for sp in specs])
            self.hot.append([sp.hot for sp in specs])
            self.fail.append([sp.fail for sp in specs])
            self.cost.append([dict(sp.cost) for sp in specs])
            for e in b.events:
                self.touch[int(e)].append(i)
        self.events = program.events

    def failed(self, st):
        for i, s in enumerate(st):
            if self.fail[i][s] is not None:
                return i
        return None

    def successors(self, st, strategy):
        """The (event, successor) pairs explored from `st` (not failed), events in index order."""
        req = blk = env_req = 0
        for i, s in enumerate(st):
            req |= self.req[i][s]
            blk |= self.block[i][s]
            if self.env[i]:
                env_req |= self.req[i][s]
        enabled = req & ~blk
        if strategy == "priority" and enabled & ~env_req:
            system = enabled & ~env_req
            best = min(_bits(system), key=lambda e: (math.fsum(self.cost[i][s].get(e, 0.0)
                                                                for i, s in enumerate(st)), self.events[e]))
            enabled = (enabled & env_req) | (1 << best)
        out = []
        for e in _bits(enabled):
            nxt = list(st)
            for i in self.touch[e]:
                s = st[i]
                if (self.req[i][s] | self.wait[i][s]) >> e & 1:
                    nxt[i] = self.next[i][s][e]
            out.append((e, tuple(nxt)))
        return out, req


def _bits(mask: int):
    while mask:
        low = mask & -mask
        yield low.bit_length() - 1
        mask ^= low


def explore(program: CompiledProgram, settings: Settings) -> Exploration:
    """Explore the product of `program` breadth-first under `settings`."""
    t0 = time.perf_counter()
    tb = _Tables(program)
    kinds = settings.kinds()
    live = bool(kinds & {"hot-cycle", "hot-terminal"}) and any(any(h) for h in tb.hot)
    init = tuple(b.initial for b in program.bthreads)
    parent: dict[tuple, tuple | None] = {init: None}  # state -> (parent state, event)
    order = [init]
    edges: list[tuple[int, int, int]] = []  # (src index, event, dst state) for liveness
    found: dict[str, Violation] = {}
    level = [init]
    transitions = depth = 0
    stop = StopReason.COMPLETE
    index = {init: 0}

    def trace(st):
        out = []
        while parent[st] is not None:
            st, e = parent[st]
            out.append(e)
        return tuple(reversed(out))

    while level:
        expansions = []
        for st in level:
            f = tb.failed(st)
            if f is not None:
                if "assertion" in kinds and "assertion" not in found:
                    found["assertion"] = Violation("assertion", trace(st), tb.fail[f][st[f]],
                                                   program.bthreads[f].name)
                continue
            succ, req = tb.successors(st, settings.strategy)
            expansions.append((st, succ))
            if succ:
                continue
            if req and "deadlock" in kinds and "deadlock" not in found:
                found["deadlock"] = Violation("deadlock", trace(st), "no requested event is enabled")
            hot = [i for i, s in enumerate(st) if tb.hot[i][s]]
            if hot and "hot-terminal" in kinds and "hot-terminal" not in found:
                found["hot-terminal"] = Violation("hot-terminal", trace(st),
                                                  "the program stops while a b-thread is hot",
                                                  program.bthreads[hot[0]].name)
        if settings.fail_fast and found:
            stop = StopReason.FAIL_FAST
            break
        if settings.max_seconds is not None and time.perf_counter() - t0 > settings.max_seconds:
            stop = StopReason.MAX_SECONDS
            break
        new: dict[tuple, tuple] = {}
        level_edges = []
        for st, succ in expansions:
            for e, t in succ:
                if t not in parent and t not in new:
                    new[t] = (st, e)
                if live:
                    level_edges.append((st, e, t))
        if settings.max_states is not None and len(parent) + len(new) > settings.max_states:
            stop = StopReason.MAX_STATES
            break
        transitions += sum(len(s) for _, s in expansions)
        for t, pe in new.items():
            parent[t] = pe
            index[t] = len(order)
            order.append(t)
        edges.extend((index[s], e, index[t]) for s, e, t in level_edges)
        level = list(new)
        if level:
            depth += 1
        if settings.progress:
            settings.progress(len(parent), transitions, depth, time.perf_counter() - t0)

    if "hot-cycle" in kinds and live and not (settings.fail_fast and found):
        v = _hot_cycle(program, tb, order, edges, trace)
        if v is not None:
            found["hot-cycle"] = v
            if settings.fail_fast and stop is StopReason.COMPLETE:
                stop = StopReason.FAIL_FAST
    violations = tuple(found[k] for k in ("deadlock", "assertion", "hot-cycle", "hot-terminal") if k in found)
    reached = np.array(list(parent), np.int64).reshape(len(parent), tb.n) if settings.keep_states else None
    return Exploration(len(parent), transitions, violations, stop, time.perf_counter() - t0,
                       settings.strategy, settings.properties, depth, "reference", reached=reached)


def _hot_cycle(program, tb, order, edges, trace):
    import networkx as nx  # imported when a liveness search needs it

    best = None
    for i in range(tb.n):
        hot = [k for k, st in enumerate(order) if tb.hot[i][st[i]]]
        if not hot:
            continue
        hs = set(hot)
        g = nx.DiGraph()
        g.add_nodes_from(hot)
        for u, e, v in edges:
            if u in hs and v in hs:
                if g.has_edge(u, v):
                    g[u][v]["events"].append(e)
                else:
                    g.add_edge(u, v, events=[e])
        for comp in nx.strongly_connected_components(g):
            if len(comp) > 1 or any(g.has_edge(u, u) for u in comp):
                v = min(comp)
                if best is None or v < best[0]:
                    best = (v, i, comp, g)
    if best is None:
        return None
    v, i, comp, g = best
    # least shortest cycle v -> v inside the component, events in index order
    succ = {u: sorted((e, w) for w in g.successors(u) if w in comp for e in g[u][w]["events"]) for u in comp}
    prev: dict[int, tuple[int, int]] = {}
    queue = deque([v])
    seen = {v}
    end = None
    while queue and end is None:
        u = queue.popleft()
        for e, w in succ[u]:
            if w == v:
                end = (u, e)
                break
            if w not in seen:
                seen.add(w)
                prev[w] = (u, e)
                queue.append(w)
    u, e = end
    cyc = [e]
    while u != v:
        u, e = prev[u]
        cyc.append(e)
    prefix = trace(order[v])
    return Violation("hot-cycle", prefix + tuple(reversed(cyc)), "a b-thread can stay hot forever",
                     program.bthreads[i].name, len(prefix))
