"""Hypothesis strategies for random b-programs in the bpverify-lts/1 format, and a naive search.

`naive_explore` is written apart from every engine and from the kernel: a plain breadth-first search over
dict states that computes, for each reachable state, *all* shortest traces' least element by comparing
whole traces. Tests compare engines against it.
"""

from __future__ import annotations

import math
import random

from hypothesis import strategies as st

EVENTS = ["a", "b", "c", "d", "e"]


@st.composite
def lts_docs(draw, max_threads: int = 4, max_states: int = 4, env: bool = True, costs: bool = True):
    """A random bpverify-lts/1 document (small enough for the naive search)."""
    n_events = draw(st.integers(1, len(EVENTS)))
    events = EVENTS[:n_events]
    threads = []
    for k in range(draw(st.integers(1, max_threads))):
        n = draw(st.integers(1, max_states))
        states = []
        for _ in range(n):
            fail = draw(st.sampled_from([None] * 6 + ["boom"]))
            if fail is not None:
                states.append({"fail": fail})
                continue
            req = draw(st.lists(st.sampled_from(events), max_size=2, unique=True))
            wait = draw(st.lists(st.sampled_from(events), max_size=2, unique=True))
            block = draw(st.lists(st.sampled_from(events), max_size=1, unique=True))
            nxt = {e: draw(st.integers(0, n - 1)) for e in sorted(set(req) | set(wait))}
            s = {"request": req, "wait_for": wait, "block": block, "next": nxt,
                 "hot": draw(st.booleans()) and draw(st.booleans())}
            if costs and req:
                s["cost"] = {e: draw(st.sampled_from([0.0, 0.5, 1.0, 2.0])) for e in req}
            states.append(s)
        threads.append({"name": f"t{k}", "initial": draw(st.integers(0, n - 1)),
                        "env": env and draw(st.booleans()) and draw(st.booleans()), "states": states})
    return {"format": "bpverify-lts/1", "name": "random", "events": events, "bthreads": threads}


def shuffled(doc: dict, seed: int) -> dict:
    """The same program with b-threads, events and JSON list orders permuted."""
    rng = random.Random(seed)
    events = doc["events"][:]
    rng.shuffle(events)
    threads = [dict(t) for t in doc["bthreads"]]
    rng.shuffle(threads)
    return {**doc, "events": events, "bthreads": threads}


def _spec(doc: dict, i: int, s: int) -> tuple:
    st_ = doc["bthreads"][i]["states"][s]
    return (set(st_.get("request", [])), set(st_.get("wait_for", [])), set(st_.get("block", [])),
            st_.get("next", {}), st_.get("hot", False), st_.get("fail"), st_.get("cost", {}))


def _moves(doc: dict, state: tuple, strategy: str):
    """(the (event, successor) pairs the strategy explores, or None in a failed state; the states' specs)."""
    ths = doc["bthreads"]
    specs = [_spec(doc, i, s) for i, s in enumerate(state)]
    if any(x[5] is not None for x in specs):
        return None, specs
    req = set().union(*(x[0] for x in specs))
    blk = set().union(*(x[2] for x in specs))
    en = req - blk
    if strategy == "priority" and en:
        env_req = set().union(*(x[0] for i, x in enumerate(specs) if ths[i].get("env", False)))
        system = en - env_req
        chosen = en & env_req
        if system:
            chosen.add(min(system, key=lambda e: (math.fsum(x[6].get(e, 0.0) for x in specs), e)))
        en = chosen
    out = []
    for e in sorted(en):
        out.append((e, tuple(x[3][e] if e in x[0] | x[1] else s for x, s in zip(specs, state, strict=True))))
    return out, specs


def naive_lasso_ok(doc: dict, trace: list[str], cycle_start: int, bthread: str, strategy: str = "all") -> bool:
    """Whether `trace` replays over the JSON, returns to the state at `cycle_start`, with `bthread` hot from there."""
    names = [t["name"] for t in doc["bthreads"]]
    state = tuple(t.get("initial", 0) for t in doc["bthreads"])
    states = [state]
    for e in trace:
        succ = dict(_moves(doc, state, strategy)[0] or [])
        if e not in succ:
            return False
        state = succ[e]
        states.append(state)
    i = names.index(bthread)
    return 0 <= cycle_start < len(trace) and states[cycle_start] == states[-1] and all(
        _spec(doc, i, st[i])[4] for st in states[cycle_start:])


def assert_like_naive(program, got, doc: dict, strategy: str) -> None:
    """`got` (an exploration of `program`, built from `doc`) has the naive search's counts, kinds and traces
    (hot cycles aside: which cycle is reported is the engine's choice)."""
    naive = naive_explore(doc, strategy)
    assert (got.states, got.transitions) == (naive["states"], naive["transitions"])
    assert sorted(v.kind for v in got.violations) == naive["kinds"]
    for v in got.violations:
        if v.kind != "hot-cycle":
            assert [program.events[e] for e in v.trace] == naive["traces"][v.kind]


def naive_explore(doc: dict, strategy: str = "all") -> dict:
    """States, transitions, violation kinds and least shortest traces, by brute force over the JSON."""
    ths = doc["bthreads"]

    def sp(i, s):
        return _spec(doc, i, s)

    def moves(state):
        return _moves(doc, state, strategy)

    init = tuple(t.get("initial", 0) for t in ths)
    best = {init: []}
    frontier = [init]
    transitions = 0
    edges = []
    while frontier:
        nxt = {}
        for s in frontier:
            m, _ = moves(s)
            for e, t in m or []:
                transitions += 1
                edges.append((s, e, t))
                cand = best[s] + [e]
                if t not in best and (t not in nxt or cand < nxt[t]):
                    nxt[t] = cand
        best.update(nxt)
        frontier = list(nxt)
    found = {}

    def offer(kind, st_, extra):
        tr = best[st_]
        if kind not in found or (len(tr), tr) < (len(found[kind][0]), found[kind][0]):
            found[kind] = (tr, extra)

    for s in best:
        m, specs = moves(s)
        if m is None:
            offer("assertion", s, None)
            continue
        if not m:
            if any(x[0] for x in specs):
                offer("deadlock", s, None)
            if any(x[4] for x in specs):
                offer("hot-terminal", s, None)
    # hot cycle: some b-thread hot along a cycle (a state reachable from itself inside the hot set)
    for i in range(len(ths)):
        hot = {s for s in best if sp(i, s[i])[4] and moves(s)[0] is not None}
        adj = {}
        for s, _e, t in edges:
            if s in hot and t in hot:
                adj.setdefault(s, set()).add(t)
        for s in hot:
            seen, stack = set(), list(adj.get(s, ()))
            while stack:
                u = stack.pop()
                if u == s:
                    found.setdefault("hot-cycle", (None, i))
                    break
                if u not in seen:
                    seen.add(u)
                    stack.extend(adj.get(u, ()))
    return {"states": len(best), "transitions": transitions,
            "kinds": sorted(found), "traces": {k: v[0] for k, v in found.items() if k != "hot-cycle"}}
