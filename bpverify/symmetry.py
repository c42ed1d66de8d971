"""Symmetry reduction (`bpverify check --symmetry`): explore one state of each orbit of a declared group.

A model module may define ``symmetry(**params)``, called with the parameters of ``model``, returning
generators: each maps b-thread names and event strings to b-thread names and event strings (a dict, or a
function of the string; what a dict leaves out maps to itself). `group_of` checks that each generator is an
automorphism of the compiled program: a permutation of the b-threads and of the events, with per b-thread
a bijection of its states (forced from the initial states, since σ(next(s, e)) = next(σ(s), ε(e))) under
which requests, waits, blocks, hotness, failing, costs and the environment flag agree. It then closes the
generators into the group.

The vector engine keys every state by the least key of its orbit. Deadlocks, failed assertions and hot
terminal states are invariant under the group, so those verdicts are the full product's; counts are
orbits; each reported trace is a real one (translated back through the group as the engine replays it),
shortest, but not always the lexicographically least. Hot cycles and the priority strategy (whose ties
are broken by event order, which the group does not keep) are not supported.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .errors import ModelError
from .program import CompiledProgram

__all__ = ["Group", "group_of", "MAX_GROUP"]

MAX_GROUP = 5040  # elements (7!)

Generator = Mapping[str, str] | Callable[[str], str]


@dataclass(frozen=True, eq=False)
class Group:
    """The elements as arrays, the identity first: where each global state goes (global state = the
    b-thread's offset + its local state; the b-thread's image is the one that state belongs to) and where
    each event goes."""

    states: np.ndarray  # (G, total states) int64
    events: np.ndarray  # (G, E) int64

    def __len__(self) -> int:
        return len(self.states)


def group_of(program: CompiledProgram, generators: Sequence[Generator], where: str = "symmetry()") -> Group:
    """The group the generators span, after checking that each is an automorphism of `program`."""
    offset = program.state_offsets()
    gens = [_automorphism(program, g, offset, f"{where}: generator {k}") for k, g in enumerate(generators)]
    ident = (np.arange(program.total_states()), np.arange(program.n_events))
    seen = {_digest(ident): ident}
    todo = [ident]
    while todo:
        h = todo.pop()
        for g in gens:
            e = tuple(a[b] for a, b in zip(g, h, strict=True))  # g after h
            d = _digest(e)
            if d not in seen:
                if len(seen) >= MAX_GROUP:
                    raise ModelError(f"{where}: the generators span more than {MAX_GROUP} elements")
                seen[d] = e
                todo.append(e)
    elems = list(seen.values())
    return Group(*(np.stack([x[k] for x in elems]).astype(np.int64) for k in range(2)))


def _digest(elem: tuple[np.ndarray, ...]) -> bytes:
    return elem[0].tobytes() + elem[1].tobytes()


def _automorphism(program: CompiledProgram, gen: Generator, offset: np.ndarray, where: str):
    image = gen if callable(gen) else (lambda s: gen.get(s, s))
    bts = program.bthreads
    names = {b.name: i for i, b in enumerate(bts)}
    index = program.event_index()
    pi = _bijection([b.name for b in bts], names, image, f"{where}: b-thread")
    eps = _bijection(list(program.events), index, image, f"{where}: event")
    states = np.empty(program.total_states(), np.int64)
    for i, b in enumerate(bts):
        c = bts[pi[i]]
        fail = f"{where} is not a symmetry: b-thread {b.name} -> {c.name}"
        if b.env != c.env or b.n_states != c.n_states or len(b.events) != len(c.events):
            raise ModelError(f"{fail}: their tables differ in size or environment flag")
        col = {int(g): j for j, g in enumerate(c.events)}
        jmap = np.array([col.get(int(eps[g]), -1) for g in b.events], np.int64)
        if (jmap < 0).any():
            bad = program.events[int(b.events[int(np.argmax(jmap < 0))])]
            raise ModelError(f"{fail}: {c.name} does not touch the image of {bad}")
        bc = np.zeros(b.request.shape) if b.cost is None else b.cost
        cc = np.zeros(c.request.shape) if c.cost is None else c.cost
        sigma = {b.initial: c.initial}
        todo = [b.initial]
        while todo:
            s = todo.pop()
            t = sigma[s]
            same = all(np.array_equal(x[s], y[t][jmap]) for x, y in
                       ((b.request, c.request), (b.wait_for, c.wait_for), (b.block, c.block), (bc, cc)))
            if not same or b.hot[s] != c.hot[t] or (b.fail[s] is None) != (c.fail[t] is None):
                raise ModelError(f"{fail}: state {s} ({b.labels[s] or 'no label'}) and its image {t} differ")
            for j in np.flatnonzero(b.next[s] >= 0):
                s2, t2 = int(b.next[s, j]), int(c.next[t, jmap[j]])
                if s2 not in sigma:
                    sigma[s2] = t2
                    todo.append(s2)
                elif sigma[s2] != t2:
                    raise ModelError(f"{fail}: state {s2} would map to two states")
        if len(set(sigma.values())) != len(sigma):
            raise ModelError(f"{fail}: two of its states map to one")
        # states its table cannot reach occur in no product state: pair them up in order
        rest = sorted(set(range(c.n_states)) - set(sigma.values()))
        sigma.update(zip(sorted(set(range(b.n_states)) - set(sigma)), rest, strict=True))
        local = np.array([sigma[s] for s in range(b.n_states)], np.int64)
        states[offset[i]:offset[i] + b.n_states] = offset[pi[i]] + local
    return states, eps


def _bijection(items: list[str], index: dict[str, int], image: Callable[[str], str], what: str) -> np.ndarray:
    out = []
    for x in items:
        y = image(x)
        if y not in index:
            raise ModelError(f"{what} {x} maps to {y!r}, which is not one")
        out.append(index[y])
    if len(set(out)) != len(out):
        raise ModelError(f"{what}s: the mapping is not one-to-one")
    return np.array(out, np.int64)
