"""`bpverify check --format sarif`: results as SARIF 2.1.0, for code scanning in CI.

Each counterexample is one result located at the b-thread source lines taking part in its last state (the
b-thread that failed or stays hot first; for a deadlock, those that request and those that block), with a
code flow of its events, each at a line of a b-thread that requested it. Errors and incomplete checks are
results on the model file; what was never exercised (vacuity) gives warnings. A violation the model expects
is a note, not an error.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from . import __version__
from .check import CheckResult
from .explorer.evidence import source_line
from .kernel import Kernel

__all__ = ["format_sarif"]

SCHEMA = "https://json.schemastore.org/sarif-2.1.0.json"
RULES = {"deadlock": "A reachable state where something is requested and nothing is enabled",
         "assertion": "A b-thread fails an assertion",
         "hot-cycle": "A b-thread can stay hot forever",
         "hot-terminal": "The program stops while a b-thread is hot",
         "error": "The model could not be checked",
         "incomplete": "A limit ended the check before it was complete",
         "vacuity": "Something the exploration never exercised"}


def _uri(path: str) -> str:
    p = Path(path)
    try:
        return p.resolve().relative_to(Path.cwd()).as_posix()
    except ValueError:
        return p.resolve().as_uri()


def _location(path: str, line: int | None, text: str | None = None) -> dict:
    loc: dict = {"physicalLocation": {"artifactLocation": {"uri": _uri(path)},
                                      "region": {"startLine": max(1, line or 1)}}}
    if text:
        loc["message"] = {"text": text}
    return loc


def _where(r: CheckResult, i: int, s: int) -> tuple[str, int | None]:
    """The file and line of b-thread i's state s (the model file when the b-thread has no source)."""
    b = r.program.bthreads[i]
    if b.source and os.path.exists(b.source):
        return b.source, source_line(b.labels[s])
    return r.model, None


def _violation(r: CheckResult, v: dict) -> dict:
    program = r.program
    k = Kernel(program)
    idx = program.event_index()
    trace = [idx[e] for e in v["trace"]]
    states = [k.initial()]
    for e in trace:
        states.append(k.step(states[-1], e))
    last = states[-1]
    names = [b.name for b in program.bthreads]
    requested = k.requested(last)
    parts = []  # (b-thread, what it does in the last state)
    for i, s in enumerate(last):
        sp = k.spec(i, s)
        if sp.fail is not None:
            parts.append((i, f"{names[i]} failed: {sp.fail}"))
        elif v["kind"] in ("hot-cycle", "hot-terminal") and names[i] == v["bthread"]:
            parts.append((i, f"{names[i]} is hot here"))
        elif v["kind"] == "deadlock" and (sp.request or sp.block & requested):
            parts.append((i, f"{names[i]} requests {', '.join(program.events[e] for e in sorted(sp.request))}"
                          if sp.request else f"{names[i]} blocks "
                          + ", ".join(program.events[e] for e in sorted(sp.block & requested))))
    first = next((p for p in parts if names[p[0]] == v["bthread"]), parts[0] if parts else None)
    locations = [_location(*_where(r, first[0], last[first[0]]), first[1])] if first else [_location(r.model, None)]
    related = [{"id": n, **_location(*_where(r, i, last[i]), text)} for n, (i, text) in enumerate(parts)]
    flow = []
    for step, e in enumerate(trace):
        who = next((i for i, s in enumerate(states[step]) if e in k.spec(i, s).request), None)
        at = _where(r, who, states[step][who]) if who is not None else (r.model, None)
        mark = " (the cycle starts here)" if v["cycle_start"] == step else ""
        flow.append({"location": _location(*at, f"{step + 1}. {program.events[e]}"
                                           + (f" requested by {names[who]}" if who is not None else "") + mark)})
    level = "note" if r.expected else "error"
    out = {"ruleId": v["kind"], "level": level,
           "message": {"text": f"{r.name}: {v['kind']}" + (f" by {v['bthread']}" if v["bthread"] else "")
                       + f": {v['message']} ({len(trace)} events, strategy {v['strategy']})"},
           "locations": locations, "relatedLocations": related}
    if flow:
        out["codeFlows"] = [{"threadFlows": [{"locations": flow}]}]
    return out


def _vacuity(r: CheckResult) -> list[dict]:
    vac = r.vacuity or {}
    out = []
    lines = {b.name: b for b in r.program.bthreads} if r.program is not None else {}

    def warn(text: str, bthread: str | None = None, line: int | None = None) -> None:
        b = lines.get(bthread)
        path = b.source if b is not None and b.source and os.path.exists(b.source) else r.model
        out.append({"ruleId": "vacuity", "level": "warning", "message": {"text": f"{r.name}: {text}"},
                    "locations": [_location(path, line if path != r.model else None)]})

    for e in vac.get("events_never_selected", []):
        warn(f"event {e} is requested but never selected")
    for w in vac.get("waits_never_triggered", []):
        warn(f"{w['bthread']} waits for {w['event']}, which never happens while it waits", w["bthread"])
    for a in vac.get("assertions_never_armed", []):
        warn(f"{a['bthread']}'s assertion ({a['message']}) is never one event away", a["bthread"], a["line"])
    for h in vac.get("hot_states_never_entered", []):
        warn(f"{h['bthread']} never enters its hot state {h['state']}", h["bthread"], h["line"])
    for b in vac.get("bthreads_never_moved", []):
        warn(f"{b} never leaves its initial state", b)
    return out


def format_sarif(results: list[CheckResult]) -> str:
    """One SARIF log with one run of bpverify over `results`."""
    out = []
    for r in results:
        if r.verdict in ("error", "incomplete"):
            out.append({"ruleId": r.verdict, "level": "error", "message": {"text": f"{r.model}: {r.message}"},
                        "locations": [_location(r.model, None)]})
        if r.program is not None:
            out += [_violation(r, v) for v in r.violations]
            out += _vacuity(r)
    rules = [{"id": k, "shortDescription": {"text": t}} for k, t in RULES.items()]
    log = {"$schema": SCHEMA, "version": "2.1.0",
           "runs": [{"tool": {"driver": {"name": "bpverify", "version": __version__, "rules": rules}}, "results": out}]}
    return json.dumps(log, indent=1)
