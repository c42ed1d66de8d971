"""Graphs of a compiled program for `bpverify export --to dot|graphml`: each b-thread's LTS, or the reachable
product (small ones), with a counterexample's steps highlighted.

Node and edge attributes are plain strings, numbers and booleans (what GraphML can hold). Every edge has
``event`` and ``highlight``; b-thread edges also ``request`` (requested, not only waited for). Nodes have
``label``, ``initial``, ``hot``, ``fail`` ("" when none) and ``highlight``; b-thread nodes ``bthread`` and
``request``/``wait_for``/``block`` (event strings joined by ", "), product nodes ``state`` (the local
states), ``deadlock`` and ``terminal``.
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import networkx as nx
import numpy as np

from .errors import BPError, ModelError
from .kernel import Kernel
from .program import CompiledProgram

__all__ = ["bthread_graph", "product_graph", "read_trace", "to_dot", "to_graphml"]


def bthread_graph(program: CompiledProgram, trace: Sequence[str] = ()) -> nx.MultiDiGraph:
    """Every b-thread's LTS, one component each (node ``"i:s"``: b-thread i, local state s), the local steps
    of `trace` (event strings from the initial state) highlighted."""
    g = nx.MultiDiGraph(name=program.name)
    ev = program.events
    for i, b in enumerate(program.bthreads):
        for s in range(b.n_states):
            g.add_node(f"{i}:{s}", bthread=b.name, label=f"{s}: {b.labels[s]}" if b.labels[s] else str(s),
                       initial=s == b.initial, hot=bool(b.hot[s]), fail=b.fail[s] or "", highlight=False,
                       **{k: ", ".join(ev[e] for e in b.events[getattr(b, k)[s]]) for k in
                          ("request", "wait_for", "block")})
            for j in np.flatnonzero(b.request[s] | b.wait_for[s]):
                g.add_edge(f"{i}:{s}", f"{i}:{int(b.next[s, j])}", key=ev[b.events[j]], event=ev[b.events[j]],
                           request=bool(b.request[s, j]), highlight=False)
    if trace:
        states = _replay(program, trace)
        for i in range(len(program.bthreads)):
            g.nodes[f"{i}:{states[0][i]}"]["highlight"] = True
        for before, e, after in zip(states, trace, states[1:], strict=False):
            for i, (s, t) in enumerate(zip(before, after, strict=True)):
                if g.has_edge(f"{i}:{s}", f"{i}:{t}", key=e):
                    g.edges[f"{i}:{s}", f"{i}:{t}", e]["highlight"] = True
                    g.nodes[f"{i}:{t}"]["highlight"] = True
    return g


def product_graph(program: CompiledProgram, max_states: int, trace: Sequence[str] = ()) -> nx.MultiDiGraph:
    """The reachable product under strategy ``all`` (nodes ``"s0"``, ``"s1"``, ... in breadth-first order), by
    the kernel's rules; `trace`'s path highlighted. More than `max_states` states is an error."""
    k = Kernel(program)
    names = [b.name for b in program.bthreads]
    init = k.initial()
    index = {init: 0}
    queue = deque([init])
    g = nx.MultiDiGraph(name=program.name)
    while queue:
        state = queue.popleft()
        failed = k.failed(state)
        g.add_node(f"s{index[state]}", label=f"s{index[state]}", state=json.dumps(list(state)),
                   initial=state == init, deadlock=k.is_deadlock(state), terminal=k.is_terminal(state),
                   fail="" if failed is None else f"{names[failed[0]]}: {failed[1]}",
                   hot=", ".join(names[i] for i in k.hot(state)), highlight=False)
        for e in sorted(k.enabled(state)):
            nxt = k.step(state, e)
            if nxt not in index:
                if len(index) >= max_states:
                    raise BPError(f"the product of {program.name} has more than {max_states:,} states: export "
                                  "the b-threads (without --product), or raise --max-states")
                index[nxt] = len(index)
                queue.append(nxt)
            g.add_edge(f"s{index[state]}", f"s{index[nxt]}", key=program.events[e], event=program.events[e],
                       highlight=False)
    if trace:
        path = [f"s{index[s]}" for s in _replay(program, trace)]
        for n in path:
            g.nodes[n]["highlight"] = True
        for a, e, b in zip(path, trace, path[1:], strict=False):
            g.edges[a, b, e]["highlight"] = True
    return g


def _replay(program: CompiledProgram, trace: Sequence[str]) -> list[tuple[int, ...]]:
    """The product states along `trace` (each step enabled), or an error naming the first bad step."""
    idx = program.event_index()
    missing = [e for e in trace if e not in idx]
    if missing:
        raise BPError(f"--trace: event {missing[0]!r} is not an event of {program.name}: the report is of "
                      "another model, or of other parameters")
    try:
        return Kernel(program).replay(tuple(idx[e] for e in trace), "all")
    except BPError as exc:
        raise BPError(f"--trace: {exc} in {program.name}: the report is of another model or parameters") from None


def read_trace(report: Path, model: Path, violation: str) -> list[str]:
    """The trace of one violation in a ``bpverify check --format json`` report: of the result for `model`
    (or its only result), the violation numbered `violation` (from 0) or the first of that kind."""
    try:
        doc = json.loads(report.read_text(encoding="utf-8"))
        results = doc["results"]
    except OSError as exc:
        raise ModelError(f"--trace {report}: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError):
        raise ModelError(f"--trace {report}: not a report of `bpverify check --format json`") from None
    mine = [r for r in results if isinstance(r, dict) and Path(str(r.get("model"))).resolve() == model.resolve()]
    if len(mine) != 1:
        mine = results if len(results) == 1 else []
    if not mine:
        raise ModelError(f"--trace {report}: no result for {model} among its {len(results)} results")
    found = mine[0].get("violations") or []
    if violation.isdigit():
        pick = found[int(violation)] if int(violation) < len(found) else None
    else:
        pick = next((v for v in found if v.get("kind") == violation), None)
    if pick is None:
        kinds = ", ".join(f"{n}: {v.get('kind')}" for n, v in enumerate(found)) or "none"
        raise ModelError(f"--trace {report}: no violation {violation!r} for {model} (its violations: {kinds})")
    return [str(e) for e in pick.get("trace", [])]


def _quote(value: object) -> str:
    return '"' + str(value).replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _node_style(a: dict) -> str:
    style = [f"label={_quote(a['label'])}"]
    if a.get("initial"):
        style.append("shape=doublecircle")
    if a.get("fail") or a.get("deadlock"):
        style += ["style=filled", 'fillcolor="#f4cccc"']
    elif a.get("hot"):
        style += ["style=filled", 'fillcolor="#fce5cd"']
    if a.get("highlight"):
        style += ["color=red", "penwidth=2"]
    return ", ".join(style)


def _edge_style(a: dict) -> str:
    style = [f"label={_quote(a['event'])}"]
    if a.get("request") is False:
        style.append("style=dashed")  # waited for, not requested
    if a.get("highlight"):
        style += ["color=red", "penwidth=2"]
    return ", ".join(style)


def to_dot(g: nx.MultiDiGraph) -> str:
    """Graphviz text: one cluster per b-thread for `bthread_graph`, a flat graph for `product_graph`."""
    lines = [f"digraph {_quote(g.graph.get('name', 'bpverify'))} {{", "  node [shape=circle];"]
    groups: dict[str, list] = {}
    for n, a in g.nodes(data=True):
        groups.setdefault(a.get("bthread", ""), []).append((n, a))
    for k, (name, nodes) in enumerate(groups.items()):
        pad = "  "
        if name:
            lines += [f"  subgraph {_quote(f'cluster_{k}')} {{", f"    label={_quote(name)};"]
            pad = "    "
        lines += [f"{pad}{_quote(n)} [{_node_style(a)}];" for n, a in nodes]
        if name:
            lines.append("  }")
    lines += [f"  {_quote(u)} -> {_quote(v)} [{_edge_style(a)}];" for u, v, a in g.edges(data=True)]
    lines.append("}")
    return "\n".join(lines)


def to_graphml(g: nx.MultiDiGraph) -> str:
    """GraphML text (networkx's writer)."""
    return "\n".join(nx.generate_graphml(g))
