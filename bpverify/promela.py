"""`bpverify export MODEL --to promela`: the product as one Promela process, for SPIN.

Each b-thread's state is one global variable; each event is one guarded ``d_step`` that fires when some
b-thread requests the event, none blocks it and none has failed, and moves every b-thread that requests
or waits for it. Only the loop head is a stored state, so SPIN's state count is the product's (checked by
benchmarks/peers.py). Fail states have no successors; run ``pan -E -A`` to count the whole space (the
verdicts are bpverify's job).
"""

from __future__ import annotations

from .program import CompiledProgram

__all__ = ["program_to_promela"]


def _any(var: str, states: list[int]) -> str:
    return "(" + " || ".join(f"{var} == {s}" for s in states) + ")" if states else "false"


def program_to_promela(program: CompiledProgram) -> str:
    """Promela source whose reachable states are exactly the product's."""
    lines = [f"/* {program.name}: exported by bpverify (one variable per b-thread, one d_step per event) */"]
    names = []
    for i, b in enumerate(program.bthreads):
        kind = "byte" if b.n_states <= 255 else "short" if b.n_states <= 32767 else "int"
        names.append(f"s{i}")
        lines.append(f"{kind} s{i} = {b.initial};  /* {b.name} */")
    failing = [f"s{i} == {s}" for i, b in enumerate(program.bthreads) for s, f in enumerate(b.fail) if f is not None]
    alive = "!(" + " || ".join(failing) + ")" if failing else "true"
    lines += ["", "active proctype product() {", "  do"]
    for e, ev in enumerate(program.events):
        req, blk, moves = [], [], []
        for i, b in enumerate(program.bthreads):
            cols = [j for j, g in enumerate(b.events) if g == e]
            if not cols:
                continue
            j = cols[0]
            if b.request[:, j].any():
                req.append(_any(f"s{i}", [int(s) for s in b.request[:, j].nonzero()[0]]))
            if b.block[:, j].any():
                blk.append(_any(f"s{i}", [int(s) for s in b.block[:, j].nonzero()[0]]))
            steps = [(int(s), int(b.next[s, j])) for s in (b.request[:, j] | b.wait_for[:, j]).nonzero()[0]
                     if int(b.next[s, j]) != int(s)]
            if steps:  # a conditional expression, not an if: a d_step takes at most 2048 jumps
                expr = f"s{i}"
                for s, t in reversed(steps):
                    expr = f"(s{i} == {s} -> {t} : {expr})"
                moves.append(f"s{i} = {expr}")
        if not req:
            continue
        guard = f"({' || '.join(req)}) && {alive}" + (f" && !({' || '.join(blk)})" if blk else "")
        body = "; ".join(moves) if moves else "skip"
        lines.append(f"  :: d_step {{ {guard} -> {body} }}  /* {ev} */")
    lines += ["  od", "}"]
    return "\n".join(lines)
