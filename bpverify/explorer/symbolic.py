"""The symbolic engine: the product in z3, one bit-vector per b-thread, and no state enumerated.

- `Encoding` writes docs/SEMANTICS.md as terms over a state (one bit-vector per b-thread holding its local
  state) and an event (one bit-vector holding an event index): requested, blocked, enabled, the
  strategies' selectable events (priority: environment events, plus the system event whose total cost,
  rounded as `math.fsum` rounds it, is least, ties to the least index), the step, the bad states.
- Proofs by Spacer (constrained Horn clauses): for each terminal kind (deadlock, assertion, hot terminal),
  ``Reach(init)``, ``Reach(x) ∧ T(x, e, x') ⇒ Reach(x')``, ``Reach(x) ∧ Bad(x) ⇒ false``; satisfiable means
  safe, and Spacer's interpretation of ``Reach`` is the inductive invariant kept as evidence. Hot cycles
  by liveness-to-safety, per hot b-thread: a copy of the state saved at some hot state, kept while the
  b-thread stays hot; returning to the copy is the bad state (`l2s`).
- Counterexamples by bounded model checking, once Spacer says a bad state is reachable: the least depth at
  which it is, then the least event at each step in turn, which is the lexicographically least shortest
  trace, the explicit engines' own; hot cycles as shortest lassos (which one is the engine's choice).
- Limits: every z3 call gets the time left of `Settings.max_seconds`; z3's unknown ends the pass as
  `StopReason.MAX_SECONDS` (or `UNDECIDED` when time was left: incomplete either way), never as verified.
"""

from __future__ import annotations

import time
from fractions import Fraction

import numpy as np
import z3

from ..errors import BPError
from ..kernel import Kernel
from ..program import CompiledProgram
from .result import Exploration, Settings, StopReason, Violation

__all__ = ["Encoding", "explore", "TERMINAL_KINDS"]

TERMINAL_KINDS = ("deadlock", "assertion", "hot-terminal")
_MESSAGES = {"deadlock": "no requested event is enabled",
             "hot-terminal": "the program stops while a b-thread is hot",
             "hot-cycle": "a b-thread can stay hot forever"}


class _Unknown(Exception):
    """z3 answered unknown; its argument: whether the time limit had passed."""


def _in_set(x: z3.BitVecRef, states: np.ndarray, n: int) -> z3.BoolRef:
    """x is one of the sorted local `states` (of n), as ranges of consecutive states."""
    if len(states) == 0:
        return z3.BoolVal(False)
    if len(states) == n:
        return z3.BoolVal(True)
    cuts = np.flatnonzero(np.diff(states) != 1) + 1
    parts = []
    for run in np.split(states, cuts):
        lo, hi = int(run[0]), int(run[-1])
        parts.append(x == lo if lo == hi else z3.And(z3.ULE(lo, x), z3.ULE(x, hi)))
    return z3.Or(parts) if len(parts) > 1 else parts[0]


def _rational(c: float) -> z3.RatNumRef:
    n, d = c.as_integer_ratio()
    return z3.Q(n, d)


class Encoding:
    """A compiled program's semantics under one strategy, as z3 terms over state and event variables."""

    def __init__(self, program: CompiledProgram, strategy: str):
        self.program, self.strategy = program, strategy
        bts = program.bthreads
        self.widths = [max(1, (b.n_states - 1).bit_length()) for b in bts]
        self.event_width = max(1, (program.n_events - 1).bit_length())
        self.x = self.state("x")
        self.ev = z3.BitVec("ev", self.event_width)
        self.y = self.state("y")
        x = self.x
        E = program.n_events
        req: list[list] = [[] for _ in range(E)]
        blk: list[list] = [[] for _ in range(E)]
        env: list[list] = [[] for _ in range(E)]
        for i, b in enumerate(bts):
            for j, g in enumerate(map(int, b.events)):
                if b.request[:, j].any():
                    req[g].append(_in_set(x[i], np.flatnonzero(b.request[:, j]), b.n_states))
                    if b.env:
                        env[g].append(req[g][-1])
                if b.block[:, j].any():
                    blk[g].append(_in_set(x[i], np.flatnonzero(b.block[:, j]), b.n_states))
        self.failed = z3.Or([_in_set(x[i], np.flatnonzero([f is not None for f in b.fail]), b.n_states)
                             for i, b in enumerate(bts)] + [z3.BoolVal(False)])
        self.requested = [z3.Or(r) if r else z3.BoolVal(False) for r in req]
        self.env_requested = [z3.Or(r) if r else z3.BoolVal(False) for r in env]
        self.enabled = [z3.And(z3.Not(self.failed), self.requested[e], z3.Not(z3.Or(blk[e])) if blk[e] else True)
                        for e in range(E)]
        self.hot = [_in_set(x[i], np.flatnonzero(b.hot), b.n_states) for i, b in enumerate(bts)]
        stuck = z3.And(z3.Not(self.failed), z3.Not(z3.Or(self.enabled + [z3.BoolVal(False)])))
        self.bad = {"assertion": self.failed,
                    "deadlock": z3.And(stuck, z3.Or(self.requested + [z3.BoolVal(False)])),
                    "hot-terminal": z3.And(stuck, z3.Or(self.hot + [z3.BoolVal(False)]))}
        self.selectable = self.enabled if strategy == "all" else self._priority()
        self.init = z3.And([xi == b.initial for xi, b in zip(x, bts, strict=True)] + [z3.BoolVal(True)])
        self.step = z3.And(z3.Or([z3.And(self.ev == e, self.selectable[e]) for e in range(E)] + [z3.BoolVal(False)]),
                           *[yi == self._next(i) for i, yi in enumerate(self.y)])

    def state(self, tag: str) -> list[z3.BitVecRef]:
        return [z3.BitVec(f"{tag}_{i}", w) for i, w in enumerate(self.widths)]

    def _next(self, i: int) -> z3.BitVecRef:
        """b-thread i's next local state on `ev`: the table's successor where it requests or waits for `ev`."""
        b, xi = self.program.bthreads[i], self.x[i]
        out = xi
        for j, g in enumerate(map(int, b.events)):
            nxt = b.next[:, j]
            moves = np.flatnonzero((nxt >= 0) & (nxt != np.arange(b.n_states)))
            if not len(moves):
                continue
            f = xi
            for t in np.unique(nxt[moves]):
                f = z3.If(_in_set(xi, moves[nxt[moves] == t], b.n_states), z3.BitVecVal(int(t), self.widths[i]), f)
            out = z3.If(self.ev == g, f, out)
        return out

    def _priority(self) -> list[z3.BoolRef]:
        """Selectable under priority: an enabled environment event, or the enabled system event of least total
        cost (`math.fsum` of the b-threads' costs: the exact sum rounded to a double), ties to the least index."""
        E, bts = self.program.n_events, self.program.bthreads
        terms: list[list] = [[] for _ in range(E)]
        exact = True  # every total cost is a double exactly: compare the exact sums
        bound, denominators = 0, 1
        for i, b in enumerate(bts):
            if b.cost is None:
                continue
            if not np.isfinite(b.cost).all():
                raise BPError(f"the symbolic engine takes finite costs only (b-thread {b.name})")
            bound += float(np.abs(b.cost).max())
            for j, g in enumerate(map(int, b.events)):
                col = b.cost[:, j]
                if not col.any():
                    continue
                term = z3.RealVal(0)
                for c in np.unique(col[col != 0]):
                    denominators = max(denominators, Fraction(float(c)).denominator)
                    term = z3.If(_in_set(self.x[i], np.flatnonzero(col == c), b.n_states), _rational(float(c)), term)
                terms[int(g)].append(term)
        exact = bound * denominators < 2 ** 53
        cost = []
        for e in range(E):
            total = z3.Sum(terms[e]) if terms[e] else z3.RealVal(0)
            cost.append(total if exact else z3.fpRealToFP(z3.RNE(), total, z3.Float64()))
        less = (lambda a, b: a < b) if exact else z3.fpLT
        leq = (lambda a, b: a <= b) if exact else z3.fpLEQ
        system = [z3.And(self.enabled[e], z3.Not(self.env_requested[e])) for e in range(E)]
        candidates = [e for e in range(E) if not z3.is_false(z3.simplify(system[e]))]
        out = []
        for e in range(E):
            if e not in candidates:
                out.append(z3.And(self.enabled[e], self.env_requested[e]))
                continue
            beats = [z3.Or(z3.Not(system[f]), leq(cost[e], cost[f]) if e < f else less(cost[e], cost[f]))
                     for f in candidates if f != e]
            out.append(z3.Or(z3.And(self.enabled[e], self.env_requested[e]), z3.And(system[e], *beats)))
        return out

    def at(self, term: z3.ExprRef, x: list, ev: z3.ExprRef | None = None, y: list | None = None) -> z3.ExprRef:
        """`term` over other variables: state x (and event ev, next state y)."""
        pairs = list(zip(self.x, x, strict=True))
        if ev is not None:
            pairs.append((self.ev, ev))
        if y is not None:
            pairs += list(zip(self.y, y, strict=True))
        return z3.substitute(term, *pairs)


class _Clock:
    """The time left of the pass, as z3 timeouts."""

    def __init__(self, seconds: float | None):
        self.end = None if seconds is None else time.monotonic() + seconds

    def expired(self) -> bool:
        return self.end is not None and time.monotonic() >= self.end - 0.05

    def arm(self, solver: z3.Solver | z3.Fixedpoint) -> None:
        if self.end is not None:
            left = self.end - time.monotonic()
            if left <= 0:
                raise _Unknown(True)
            solver.set("timeout", max(1, int(left * 1000)))

    def check(self, solver: z3.Solver, *assumptions: z3.BoolRef) -> bool:
        self.arm(solver)
        r = solver.check(*assumptions)
        if r == z3.unknown:
            raise _Unknown(self.expired())
        return r == z3.sat


def spacer(enc: Encoding, bad: z3.BoolRef, clock: _Clock) -> z3.ExprRef | None:
    """An inductive invariant over `enc.x` excluding `bad` (a term over enc.x), or None when a bad state is
    reachable."""
    reach = z3.Function("reach", *[z3.BitVecSort(w) for w in enc.widths], z3.BoolSort())
    return _horn(reach, enc.x, enc.init, enc.step, enc.ev, enc.y, bad, clock)


def _horn(reach: z3.FuncDeclRef, x: list, init: z3.BoolRef, step: z3.BoolRef, ev: z3.ExprRef, y: list,
          bad: z3.BoolRef, clock: _Clock) -> z3.ExprRef | None:
    """Spacer on the clauses of `reach`: its cover, an inductive invariant (quantifier-free: a quantified one,
    which the rechecker could not decide, counts as unknown), or None when `bad` is reachable."""
    if z3.is_false(z3.simplify(bad)):
        return z3.BoolVal(True)
    fp = z3.Fixedpoint()
    fp.set(engine="spacer")
    for option in ("xform.slice", "xform.inline_linear", "xform.inline_eager"):  # keep `reach` as it is
        fp.set(option, False)
    err = z3.Bool("err")
    fp.register_relation(reach, err.decl())
    fp.declare_var(*x, ev, *y)
    fp.rule(reach(*x), init)
    fp.rule(reach(*y), [reach(*x), step])
    fp.rule(err, [reach(*x), bad])
    clock.arm(fp)
    try:
        r = fp.query(err)
    except z3.Z3Exception:  # "canceled": its timeout
        raise _Unknown(clock.expired()) from None
    if r == z3.unknown:
        raise _Unknown(clock.expired())
    if r == z3.sat:
        return None
    inv = z3.substitute_vars(fp.get_cover_delta(-1, reach), *x)
    if _quantified(inv):
        raise _Unknown(False)
    return inv


def _quantified(term: z3.ExprRef) -> bool:
    seen, todo = set(), [term]
    while todo:
        t = todo.pop()
        if t.get_id() in seen:
            continue
        seen.add(t.get_id())
        if z3.is_quantifier(t):
            return True
        todo.extend(t.children())
    return False


def l2s(enc: Encoding, i: int) -> tuple[list, z3.BoolRef, z3.BoolRef, list, z3.BoolRef, z3.BoolRef]:
    """Liveness-to-safety for b-thread i: state (x, saved copy c, flag s); (vars, init, step, next vars, bad,
    next-state term) over enc.x/enc.y, c, s, c', s'. Saving copies a hot state as the step leaves it;
    while saved, every state is hot for i; a saved run back at its copy is a hot cycle."""
    c, c2 = enc.state("c"), enc.state("c2")
    s, s2 = z3.Bool("s"), z3.Bool("s2")
    hot_next = enc.at(enc.hot[i], enc.y)
    same = z3.And([a == b for a, b in zip(c2, c, strict=True)] + [z3.BoolVal(True)])
    save = z3.And([a == b for a, b in zip(c2, enc.x, strict=True)] + [z3.BoolVal(True)])
    step = z3.And(enc.step, z3.Or(z3.And(s2 == s, same), z3.And(z3.Not(s), s2, save, enc.hot[i])),
                  z3.Implies(s2, hot_next))
    init = z3.And(enc.init, z3.Not(s), *[a == b for a, b in zip(c, enc.x, strict=True)])
    back = z3.And(s, *[a == b for a, b in zip(c, enc.x, strict=True)])
    return enc.x + c + [s], init, step, enc.y + c2 + [s2], back, hot_next


def prove_no_hot_cycle(enc: Encoding, i: int, clock: _Clock) -> z3.ExprRef | None:
    """An inductive invariant of the liveness-to-safety product for b-thread i (over x, c, s), or None when b-thread
    i can stay hot forever."""
    xs, init, step, ys, back, _ = l2s(enc, i)
    reach = z3.Function("reach", *[v.sort() for v in xs], z3.BoolSort())
    return _horn(reach, xs, init, step, enc.ev, ys, back, clock)


class _Unrolling:
    """Bounded model checking: an incremental solver over the path x_0 -e_0-> x_1 ... (terms from `Encoding`)."""

    def __init__(self, enc: Encoding, clock: _Clock):
        self.enc, self.clock = enc, clock
        self.solver = z3.Solver()
        self.xs = [enc.state("x0")]
        self.evs: list[z3.BitVecRef] = []
        self.solver.add(enc.at(enc.init, self.xs[0]))

    def extend(self) -> None:
        k = len(self.evs)
        ev, nxt = z3.BitVec(f"ev{k}", self.enc.event_width), self.enc.state(f"x{k + 1}")
        self.solver.add(self.enc.at(self.enc.step, self.xs[-1], ev, nxt))
        self.evs.append(ev)
        self.xs.append(nxt)

    def least_trace(self, goal: z3.BoolRef) -> tuple[int, ...]:
        """The least events, step by step, of the paths of the current length that satisfy `goal` (sat)."""
        fixed: list[z3.BoolRef] = []
        out = []
        for ev in self.evs:
            lo, hi = 0, self.enc.program.n_events - 1  # the least value is in [lo, hi]
            while lo < hi:
                mid = (lo + hi) // 2
                if self.clock.check(self.solver, goal, *fixed, z3.ULE(ev, mid)):
                    hi = mid
                else:
                    lo = mid + 1
            fixed.append(ev == lo)
            out.append(lo)
        return tuple(out)


def explore(program: CompiledProgram, settings: Settings) -> Exploration:
    """Check `program` under `settings` symbolically: proofs (invariants) or counterexamples, states not counted."""
    t0 = time.perf_counter()
    if settings.symmetry is not None:
        raise BPError("--symmetry: symmetry reduction is built into the vector engine")
    clock = _Clock(settings.max_seconds)
    enc = Encoding(program, settings.strategy)
    kinds = settings.kinds()
    kernel = Kernel(program)
    found: dict[str, Violation] = {}
    invariants: list[tuple] = []  # ("safe", kinds, term) or ("no-hot-cycle", b-thread index, term)
    stop, depth = StopReason.COMPLETE, 0
    try:
        reachable = []
        for kind in TERMINAL_KINDS:
            if kind in kinds:
                inv = spacer(enc, enc.bad[kind], clock)
                if inv is None:
                    reachable.append(kind)
                else:
                    invariants.append(("safe", (kind,), inv))
        bmc = _Unrolling(enc, clock)
        while reachable:
            hits = [k for k in reachable if clock.check(bmc.solver, enc.at(enc.bad[k], bmc.xs[-1]))]
            for kind in hits:
                trace = bmc.least_trace(enc.at(enc.bad[kind], bmc.xs[-1]))
                found[kind] = _violation(kernel, kind, trace, settings.strategy)
                reachable.remove(kind)
            if hits and settings.fail_fast:
                stop = StopReason.FAIL_FAST
                break
            if reachable:
                bmc.extend()
        depth = len(bmc.evs)
        hot = [i for i, b in enumerate(program.bthreads) if b.hot.any()]
        if "hot-cycle" in kinds and hot and not (settings.fail_fast and found):
            cyclic = []
            for i in hot:
                inv = prove_no_hot_cycle(enc, i, clock)
                if inv is None:
                    cyclic.append(i)
                else:
                    invariants.append(("no-hot-cycle", i, inv))
            if cyclic:
                found["hot-cycle"] = _lasso(enc, cyclic, clock, kernel, settings.strategy)
                if settings.fail_fast:
                    stop = StopReason.FAIL_FAST
    except _Unknown as exc:
        stop = StopReason.MAX_SECONDS if exc.args[0] else StopReason.UNDECIDED
    violations = tuple(found[k] for k in ("deadlock", "assertion", "hot-cycle", "hot-terminal") if k in found)
    return Exploration(None, None, violations, stop, time.perf_counter() - t0, settings.strategy,
                       settings.properties, depth, "symbolic", invariants=tuple(invariants))


def _violation(kernel: Kernel, kind: str, trace: tuple[int, ...], strategy: str) -> Violation:
    """The violation at the end of `trace`, named as the explicit engines name it (first failed / hot b-thread)."""
    last = kernel.replay(trace, strategy)[-1]
    if kind == "assertion":
        i, message = kernel.failed(last)
        return Violation(kind, trace, message, kernel.names[i])
    bthread = kernel.names[kernel.hot(last)[0]] if kind == "hot-terminal" else None
    return Violation(kind, trace, _MESSAGES[kind], bthread)


def _lasso(enc: Encoding, cyclic: list[int], clock: _Clock, kernel: Kernel, strategy: str) -> Violation:
    """A shortest lasso along which one of the `cyclic` b-threads stays hot: prefix, then a cycle back."""
    bmc = _Unrolling(enc, clock)
    while True:
        bmc.extend()
        k = len(bmc.evs)
        xs = bmc.xs
        options = []
        for j in range(k):
            same = z3.And([a == b for a, b in zip(xs[j], xs[k], strict=True)] + [z3.BoolVal(True)])
            for i in cyclic:
                options.append((j, i, z3.And(same, *[enc.at(enc.hot[i], xs[m]) for m in range(j, k + 1)])))
        goal = z3.Or([o for *_, o in options])
        if clock.check(bmc.solver, goal):
            trace = bmc.least_trace(goal)
            states = kernel.replay(trace, strategy)
            for j, i, _ in options:
                if states[j] == states[k] and all(kernel.spec(i, st[i]).hot for st in states[j:]):
                    return Violation("hot-cycle", trace, _MESSAGES["hot-cycle"], kernel.names[i], j)
            raise BPError("the symbolic engine's lasso does not replay (a bug in bpverify)")
