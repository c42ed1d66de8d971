"""`bpverify recheck DIR`: confirm certificates (``bpverify-certificate/1``, docs/CERTIFICATES.md) without searching.

Written apart from the engines (it imports none of them) and to be read: the semantics of docs/SEMANTICS.md
once more, over a whole set of states at a time.

- The model is loaded and compiled again (through the compile cache); its source key and its tables' hash
  must be the certificate's.
- ``closed-set``: the initial state is in the set; from every state of the set, every event the strategy
  selects leads into the set (so the set holds every reachable state); no state of the set violates a
  claimed property (fails, deadlocks, stops while hot); and for liveness each hot b-thread's ranking
  decreases along every transition between two of its hot states (so no cycle stays hot).
- ``invariant``: z3 proves Init ⇒ Inv, Inv ∧ T ⇒ Inv′ and Inv ⇒ ¬Bad for each claimed kind, and for each hot
  b-thread the same for the liveness-to-safety product (a copy saved at a hot state, kept while hot; back at
  the copy is Bad). Inv is the certificate's formula and "every bit-vector holds a state of its b-thread".

Any failure is a `Rejected` naming the model and what failed.
"""

from __future__ import annotations

import base64
import binascii
import io
import json
import math
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import z3

from .errors import BPError
from .models import compile_model, json_source, load_model
from .program import CompiledProgram

__all__ = ["Rejected", "Confirmed", "recheck_file"]

FORMAT = "bpverify-certificate/1"
CHUNK = 1 << 16  # states per array step
KINDS = {"deadlock": ("deadlock",), "safety": ("assertion",), "liveness": ("hot-cycle", "hot-terminal")}


class Rejected(BPError):
    """A certificate that does not confirm its claim."""


@dataclass(frozen=True)
class Confirmed:
    model: str
    name: str
    summary: str
    seconds: float


def _array(text: object, what: str) -> np.ndarray:
    try:
        return np.load(io.BytesIO(zlib.decompress(base64.b64decode(str(text), validate=True))), allow_pickle=False)
    except (ValueError, binascii.Error, zlib.error, OSError) as exc:
        raise Rejected(f"{what}: not an encoded array ({exc})") from None


def _field(doc: dict, key: str, kind: type | tuple) -> object:
    if not isinstance(doc, dict) or not isinstance(doc.get(key), kind):
        raise Rejected(f"field {key!r} is missing or malformed")
    return doc[key]


def recheck_file(path: Path) -> Confirmed:
    """Confirm one certificate file, or raise `Rejected`."""
    t0 = time.perf_counter()
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise Rejected(f"cannot read it as JSON ({exc})") from None
    if _field(doc, "format", str) != FORMAT:
        raise Rejected(f"format is {doc.get('format')!r}, not {FORMAT!r}")
    model = Path(_field(doc, "model", str))
    params, options = _field(doc, "params", dict), _field(doc, "compile", dict)
    try:
        if model.suffix == ".json":
            program, _, _ = load_model(model, params)
            source = json_source(model)
        else:
            compiled = compile_model(model, params, **options)
            program, source = compiled.program, compiled.source
    except (BPError, OSError, TypeError) as exc:  # TypeError: compile options it does not take
        raise Rejected(f"model: {exc}") from None
    if _field(doc, "source", str) != source:
        raise Rejected("source: the model, its parameters, compile options or bpverify changed since certification")
    if _field(doc, "tables", str) != program.fingerprint():
        raise Rejected("tables: the compiled tables' hash is not the certificate's")
    if _field(doc, "name", str) != program.name:
        raise Rejected(f"name: the program is {program.name!r}")
    engine = _field(doc, "engine", str)
    claimed = set(_field(doc, "properties", list))
    passes = _field(doc, "passes", list)
    if not passes or not claimed or claimed - set(KINDS):
        raise Rejected(f"properties: {sorted(claimed)} is not a non-empty subset of {sorted(KINDS)}")
    covered: set = set()
    done = []
    for k, p in enumerate(passes):
        strategy, props = _field(p, "strategy", str), set(_field(p, "properties", list))
        if strategy not in ("all", "priority") or not props or props - set(KINDS):
            raise Rejected(f"pass {k + 1}: strategy {strategy!r} or properties {sorted(props)} malformed")
        covered |= props
        kinds = {x for q in props for x in KINDS[q]}
        evidence = _field(p, "evidence", list)
        if sorted(_field(e, "kind", str) for e in evidence) != {"explicit": ["closed-set"], "symbolic": ["invariant"],
                                                                  "both": ["closed-set", "invariant"]}.get(engine):
            raise Rejected(f"pass {k + 1}: engine {engine!r} does not match its evidence")
        for e in evidence:
            where = f"pass {k + 1} ({strategy}, {e['kind']})"
            if e["kind"] == "closed-set":
                done.append(f"{_closed_set(program, strategy, kinds, e, where):,} states closed ({strategy})")
            else:
                _invariant(program, strategy, kinds, e, where)
                done.append(f"invariant ({strategy})")
    if covered != claimed:
        raise Rejected(f"properties: the passes cover {sorted(covered)}, the certificate claims {sorted(claimed)}")
    return Confirmed(str(model), program.name, f"{engine}: " + "; ".join(done) + f" [{', '.join(sorted(claimed))}]",
                     time.perf_counter() - t0)


# -- closed sets ---------------------------------------------------------------------------------------------
class _Semantics:
    """docs/SEMANTICS.md over arrays of product states (rows of local states)."""

    def __init__(self, program: CompiledProgram):
        self.p = program
        self.column = []  # per b-thread: global event -> local column (-1: not in its alphabet)
        for b in program.bthreads:
            col = np.full(program.n_events, -1, np.int64)
            col[b.events] = np.arange(len(b.events))
            self.column.append(col)
        self.failing = [np.array([f is not None for f in b.fail], bool) for b in program.bthreads]
        self.asks = []  # per b-thread: the events each local state requests, as (start of each state, events)
        for b in program.bthreads:
            s, j = np.nonzero(b.request)
            self.asks.append((np.searchsorted(s, np.arange(b.n_states + 1)), b.events[j].astype(np.int64)))

    def failed(self, rows: np.ndarray) -> np.ndarray:
        out = np.zeros(len(rows), bool)
        for i, f in enumerate(self.failing):
            out |= f[rows[:, i]]
        return out

    def requests(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every (row, event) such that some b-thread requests the event in the row, sorted, no repeats."""
        E = max(1, self.p.n_events)
        pairs = []
        for i, (start, events) in enumerate(self.asks):
            loc = rows[:, i]
            count = start[loc + 1] - start[loc]
            row = np.repeat(np.arange(len(rows)), count)  # row r once per event its b-thread i requests
            at = start[loc][row] + np.arange(len(row)) - np.repeat(np.cumsum(count) - count, count)
            pairs.append(row * E + events[at])
        code = np.sort(np.concatenate(pairs + [np.zeros(0, np.int64)]))
        code = code[np.concatenate([[True], code[1:] != code[:-1]])] if len(code) else code
        return code // E, code % E

    def blocked(self, rows: np.ndarray, r: np.ndarray, e: np.ndarray) -> np.ndarray:
        out = np.zeros(len(r), bool)
        for i, b in enumerate(self.p.bthreads):
            c = self.column[i][e]
            inside = c >= 0
            out[inside] |= b.block[rows[r[inside], i], c[inside]]
        return out

    def selected(self, rows: np.ndarray, strategy: str) -> tuple[np.ndarray, np.ndarray]:
        """The (row, event) pairs the strategy explores: enabled events (none in a failed row); under priority,
        enabled events some environment b-thread requests, plus the system event of least `math.fsum` cost
        (ties: least event, the least string)."""
        r, e = self.requests(rows)
        keep = ~self.blocked(rows, r, e) & ~self.failed(rows)[r]
        r, e = r[keep], e[keep]
        if strategy == "all":
            return r, e
        env = np.zeros(len(r), bool)
        for i, b in enumerate(self.p.bthreads):
            if b.env:
                c = self.column[i][e]
                inside = c >= 0
                env[inside] |= b.request[rows[r[inside], i], c[inside]]
        keep = env.copy()
        system = np.flatnonzero(~env)
        alone = np.bincount(r[system], minlength=len(rows))[r[system]] == 1
        keep[system[alone]] = True  # the only system event of its row
        for row in np.unique(r[system[~alone]]):
            cand = np.flatnonzero((r == row) & ~env)
            best = min(cand, key=lambda k: (self.cost(rows[row], int(e[k])), int(e[k])))
            keep[best] = True
        return r[keep], e[keep]

    def cost(self, row: np.ndarray, e: int) -> float:
        terms = []
        for i, b in enumerate(self.p.bthreads):
            c = self.column[i][e]
            if c >= 0 and b.cost is not None:
                terms.append(float(b.cost[row[i], c]))
        return math.fsum(terms)

    def step(self, rows: np.ndarray, r: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The successors: each b-thread that requests or waits for the event moves to its `next`."""
        out = rows[r].copy()
        for i, b in enumerate(self.p.bthreads):
            c = self.column[i][e]
            inside = np.flatnonzero(c >= 0)
            nxt = b.next[out[inside, i], c[inside]]
            moves = nxt >= 0
            out[inside[moves], i] = nxt[moves]
        return out


def _keys(rows: np.ndarray) -> np.ndarray:
    """Rows as byte strings whose order is the rows' lexicographic order."""
    return np.ascontiguousarray(rows.astype(">u4")).view(f"V{4 * max(1, rows.shape[1])}").ravel()


def _closed_set(program: CompiledProgram, strategy: str, kinds: set, e: dict, where: str) -> int:
    B = len(program.bthreads)
    rows = _array(e.get("rows"), f"{where}: rows")
    if rows.ndim != 2 or rows.shape[1] != B or not np.issubdtype(rows.dtype, np.integer) or \
            _field(e, "states", int) != len(rows):
        raise Rejected(f"{where}: rows are not (states={e.get('states')}, b-threads={B}) integers")
    rows = rows.astype(np.int64)
    sizes = np.array([b.n_states for b in program.bthreads], np.int64)
    if ((rows < 0) | (rows >= sizes)).any():
        raise Rejected(f"{where}: a row holds a local state out of range")
    keys = _keys(rows)
    order = np.argsort(keys, kind="stable")
    table = keys[order]
    if len(table) > 1 and (table[1:] == table[:-1]).any():
        raise Rejected(f"{where}: a state is listed twice")

    def member(q: np.ndarray) -> np.ndarray:
        pos = np.minimum(np.searchsorted(table, q), len(table) - 1)
        return table[pos] == q

    if not len(rows) or not member(_keys(np.array([[b.initial for b in program.bthreads]])))[0]:
        raise Rejected(f"{where}: the initial state is not in the set")
    sem = _Semantics(program)
    hot = {b.name: b.hot for b in program.bthreads if b.hot.any()}
    ranks = {}
    if "hot-cycle" in kinds:
        given = _field(e, "rankings", dict)
        if set(given) != set(hot):
            raise Rejected(f"{where}: rankings are for {sorted(given)}; the hot b-threads are {sorted(hot)}")
        for name, text in given.items():
            ranks[name] = _array(text, f"{where}: ranking of {name}")
            if ranks[name].shape != (len(rows),) or not np.issubdtype(ranks[name].dtype, np.integer):
                raise Rejected(f"{where}: the ranking of {name} is not one integer per state")
    index = {b.name: i for i, b in enumerate(program.bthreads)}
    for a in range(0, len(rows), CHUNK):
        chunk = rows[a:a + CHUNK]
        failed = sem.failed(chunk)
        if "assertion" in kinds and failed.any():
            raise Rejected(f"{where}: the set holds a failed state (row {a + int(np.argmax(failed))})")
        r, ev = sem.selected(chunk, strategy)
        stuck = ~failed
        stuck[r] = False
        if "deadlock" in kinds:
            asks = np.zeros(len(chunk), bool)
            asks[sem.requests(chunk)[0]] = True
            if (stuck & asks).any():
                raise Rejected(f"{where}: the set holds a deadlock (row {a + int(np.argmax(stuck & asks))})")
        if "hot-terminal" in kinds:
            for name, h in hot.items():
                if (stuck & h[chunk[:, index[name]]]).any():
                    raise Rejected(f"{where}: the set holds a state where {name} stops hot")
        succ = sem.step(chunk, r, ev)
        q = _keys(succ)
        pos = np.minimum(np.searchsorted(table, q), len(table) - 1)
        out = table[pos] != q
        if out.any():
            k = int(np.argmax(out))
            raise Rejected(f"{where}: not closed: row {a + int(r[k])} --{program.events[ev[k]]}--> a state outside "
                           "the set")
        if ranks:
            dst = order[pos]
            for name, rank in ranks.items():
                i = index[name]
                h = hot[name]
                both = h[chunk[r, i]] & h[succ[:, i]]
                bad = both & (rank[dst] >= rank[a + r])
                if bad.any():
                    k = int(np.argmax(bad))
                    raise Rejected(f"{where}: the ranking of {name} does not decrease on row {a + int(r[k])} "
                                   f"--{program.events[ev[k]]}-->")
    return len(rows)


# -- invariants ----------------------------------------------------------------------------------------------
class _Formulas:
    """docs/SEMANTICS.md in z3: state x (a bit-vector per b-thread), event ev, next state y."""

    def __init__(self, program: CompiledProgram, strategy: str):
        self.p = program
        bts = program.bthreads
        self.widths = [max(1, (b.n_states - 1).bit_length()) for b in bts]
        self.x = self.vars("x")
        self.y = self.vars("y")
        self.ev = z3.BitVec("ev", max(1, (program.n_events - 1).bit_length()))
        E = program.n_events
        self.failed = z3.Or([self.x[i] == s for i, b in enumerate(bts) for s, f in enumerate(b.fail) if f is not None]
                            + [False])
        self.hot = [z3.Or([self.x[i] == int(s) for s in np.flatnonzero(b.hot)] + [False]) for i, b in enumerate(bts)]
        req = [self._where(e, "request", lambda b: True) for e in range(E)]
        blk = [self._where(e, "block", lambda b: True) for e in range(E)]
        env = [self._where(e, "request", lambda b: b.env) for e in range(E)]
        self.enabled = [z3.And(z3.Not(self.failed), req[e], z3.Not(blk[e])) for e in range(E)]
        stuck = z3.And(z3.Not(self.failed), *[z3.Not(en) for en in self.enabled])
        self.bad = {"assertion": self.failed, "deadlock": z3.And(stuck, z3.Or(req + [False])),
                    "hot-terminal": z3.And(stuck, z3.Or(self.hot + [False]))}
        sel = self.enabled
        if strategy == "priority":
            cost = [z3.fpRealToFP(z3.RNE(), z3.Sum([z3.RealVal(0)] + [self._cost(i, e) for i in range(len(bts))]),
                                  z3.Float64()) for e in range(E)]
            system = [z3.And(self.enabled[e], z3.Not(env[e])) for e in range(E)]
            sel = [z3.Or(z3.And(self.enabled[e], env[e]),
                         z3.And(system[e], *[z3.Or(z3.Not(system[f]), z3.fpLT(cost[e], cost[f]) if f < e else
                                                   z3.fpLEQ(cost[e], cost[f])) for f in range(E) if f != e]))
                   for e in range(E)]
        self.init = z3.And([xi == b.initial for xi, b in zip(self.x, bts, strict=True)] + [True])
        self.domain = self.within(self.x)
        self.step = z3.And(z3.Or([z3.And(self.ev == e, sel[e]) for e in range(E)] + [False]),
                           *[self.y[i] == self._next(i) for i in range(len(bts))])

    def vars(self, tag: str) -> list:
        return [z3.BitVec(f"{tag}_{i}", w) for i, w in enumerate(self.widths)]

    def within(self, x: list) -> z3.BoolRef:
        """Every b-thread's bit-vector holds one of its states (what reachable states do)."""
        return z3.And([z3.ULE(xi, b.n_states - 1) for xi, b in zip(x, self.p.bthreads, strict=True)] + [True])

    def _where(self, e: int, table: str, which) -> z3.BoolRef:
        """Some b-thread (of `which`) has event e in `table` at its state."""
        out = []
        for i, b in enumerate(self.p.bthreads):
            j = np.flatnonzero(b.events == e)
            if len(j) and which(b):
                out += [self.x[i] == int(s) for s in np.flatnonzero(getattr(b, table)[:, j[0]])]
        return z3.Or(out + [False])

    def _cost(self, i: int, e: int) -> z3.ArithRef:
        b = self.p.bthreads[i]
        j = np.flatnonzero(b.events == e)
        out = z3.RealVal(0)
        if len(j) and b.cost is not None:
            for s in np.flatnonzero(b.cost[:, j[0]]):
                n, d = float(b.cost[s, j[0]]).as_integer_ratio()
                out = z3.If(self.x[i] == int(s), z3.Q(n, d), out)
        return out

    def _next(self, i: int) -> z3.BitVecRef:
        b = self.p.bthreads[i]
        out = self.x[i]
        for s, j in zip(*np.nonzero(b.next >= 0), strict=True):
            out = z3.If(z3.And(self.x[i] == int(s), self.ev == int(b.events[j])), z3.BitVecVal(int(b.next[s, j]),
                                                                                                self.widths[i]), out)
        return out


def _parse(text: object, names: dict, where: str) -> z3.BoolRef:
    try:
        got = z3.parse_smt2_string(f"(assert {text})", decls=names)
    except z3.Z3Exception as exc:
        raise Rejected(f"{where}: the invariant does not parse ({exc})") from None
    if len(got) != 1 or not z3.is_bool(got[0]):
        raise Rejected(f"{where}: the invariant is not one formula")
    return got[0]


def _valid(claim: z3.BoolRef, what: str, where: str) -> None:
    s = z3.Solver()
    s.add(z3.Not(claim))
    r = s.check()
    if r != z3.unsat:
        raise Rejected(f"{where}: {what} does not hold" + (f" (z3: {s.reason_unknown()})" if r == z3.unknown else ""))


def _invariant(program: CompiledProgram, strategy: str, kinds: set, e: dict, where: str) -> None:
    f = _Formulas(program, strategy)
    sub = list(zip(f.x, f.y, strict=True))
    names = {v.decl().name(): v for v in f.x}
    proven: set = set()
    for item in _field(e, "safe", list):
        ks = set(_field(item, "kinds", list))
        inv = z3.And(_parse(_field(item, "smt2", str), names, where), f.domain)
        _valid(z3.Implies(f.init, inv), "Init ⇒ Inv", where)
        _valid(z3.Implies(z3.And(inv, f.step), z3.substitute(inv, *sub)), "Inv ∧ T ⇒ Inv′", where)
        for k in ks:
            if k not in f.bad:
                raise Rejected(f"{where}: unknown kind {k!r}")
            _valid(z3.Implies(inv, z3.Not(f.bad[k])), f"Inv ⇒ no {k}", where)
        proven |= ks
    hot = {b.name: i for i, b in enumerate(program.bthreads) if b.hot.any()}
    if "hot-cycle" in kinds:
        c, c2, s, s2 = f.vars("c"), f.vars("c2"), z3.Bool("s"), z3.Bool("s2")
        names.update({v.decl().name(): v for v in c} | {"s": s})
        live = {_field(item, "bthread", str): item for item in _field(e, "no_hot_cycle", list)}
        if set(live) != set(hot):
            raise Rejected(f"{where}: hot-cycle invariants for {sorted(live)}, hot b-threads {sorted(hot)}")
        for name, i in hot.items():
            inv = z3.And(_parse(_field(live[name], "smt2", str), names, where), f.domain, f.within(c))
            same = z3.And([a == b for a, b in zip(c, f.x, strict=True)] + [True])
            keep = z3.And([a == b for a, b in zip(c2, c, strict=True)] + [True])
            save = z3.And([a == b for a, b in zip(c2, f.x, strict=True)] + [True])
            hot_y = z3.substitute(f.hot[i], *sub)
            step = z3.And(f.step, z3.Or(z3.And(s2 == s, keep), z3.And(z3.Not(s), s2, save, f.hot[i])),
                          z3.Implies(s2, hot_y))
            after = z3.substitute(inv, *sub, *zip(c, c2, strict=True), (s, s2))
            _valid(z3.Implies(z3.And(f.init, z3.Not(s), same), inv), f"Init ⇒ Inv ({name} hot cycle)", where)
            _valid(z3.Implies(z3.And(inv, step), after), f"Inv ∧ T ⇒ Inv′ ({name} hot cycle)", where)
            _valid(z3.Implies(inv, z3.Not(z3.And(s, same))), f"Inv ⇒ no hot cycle of {name}", where)
        proven.add("hot-cycle")
    missing = (kinds - {"hot-cycle"}) - proven
    if missing:
        raise Rejected(f"{where}: no invariant for {sorted(missing)}")
