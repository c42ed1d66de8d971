"""Printing check results: text for people, JSON for programs, JUnit XML for CI."""

from __future__ import annotations

import json
from xml.sax.saxutils import escape, quoteattr

from . import __version__
from .check import CheckResult
from .kernel import Kernel

__all__ = ["format_text", "format_json", "format_junit", "last_state"]


def _status(r: CheckResult) -> str:
    if r.expected is None:
        return "" if r.verdict in ("verified", "error", "incomplete") else " (FAILED)"
    return " (as expected)" if r.expected else " (NOT as expected: FAILED)"


def last_state(r: CheckResult, v: dict) -> list[dict]:
    """Who failed, requested, blocked or is hot in the last state of a counterexample: for each such b-thread
    ``{"bthread", "state", "failed", "requests", "blocks", "blocks_more", "hot"}``. `blocks` lists the blocked
    events that some b-thread requests there, or else the first five blocked; `blocks_more` how many are not
    listed."""
    program = r.program
    if program is None:
        return []
    k = Kernel(program)
    idx = program.event_index()
    state = k.initial()
    for e in v["trace"]:
        state = k.step(state, idx[e])
    ev = program.events
    req = k.requested(state)
    out = []
    for i, s in enumerate(state):
        sp = k.spec(i, s)
        shown = sorted(sp.block & req) or sorted(sp.block)[:5]
        if sp.fail is not None or sp.request or sp.block or sp.hot:
            out.append({"bthread": program.bthreads[i].name, "state": sp.label or str(s), "failed": sp.fail,
                        "requests": [ev[e] for e in sorted(sp.request)], "blocks": [ev[e] for e in shown],
                        "blocks_more": len(sp.block) - len(shown), "hot": sp.hot})
    return out


def _last_step(r: CheckResult, v: dict) -> list[str]:
    lines = []
    for b in last_state(r, v):
        parts = [f"failed: {b['failed']}"] if b["failed"] is not None else []
        if b["requests"]:
            parts.append("requests " + ", ".join(b["requests"]))
        if b["blocks"]:
            more = f" (+{b['blocks_more']} more)" if b["blocks_more"] else ""
            parts.append("blocks " + ", ".join(b["blocks"]) + more)
        if b["hot"]:
            parts.append("hot")
        lines.append(f"      {b['bthread']} [{b['state']}]: " + "; ".join(parts))
    return lines


def _found(v: dict) -> str:
    n = len(v["trace"])
    return f"{v['kind']} in the initial state" if not n else f"{v['kind']} in {n} event{'s' if n > 1 else ''}"


def _vacuity_lines(r: CheckResult) -> list[str]:
    """-v: each thing the exploration never exercised."""
    v = r.vacuity or {}
    out = [f"    event never selected: {e}" for e in v.get("events_never_selected", [])]
    out += [f"    wait never triggered: {w['bthread']} waits for {w['event']}"
            for w in v.get("waits_never_triggered", [])]
    out += [f"    assertion never armed: {a['bthread']} ({a['message']})"
            for a in v.get("assertions_never_armed", [])]
    out += [f"    hot state never entered: {h['bthread']} [{h['state']}]"
            for h in v.get("hot_states_never_entered", [])]
    out += [f"    b-thread never left its initial state: {b}" for b in v.get("bthreads_never_moved", [])]
    return out


def format_text(results: list[CheckResult], detail: bool = False) -> str:
    """One line per model, then what needs reading: limits, warnings, notes, counterexamples — except for
    models that failed as expected (one line), unless `detail`, which also lists what the exploration never
    exercised."""
    out = []
    for r in results:
        head = f"{r.model}"
        if r.name:
            head += f" [{r.name}]"
        if r.params:
            head += " " + " ".join(f"{k}={json.dumps(v)}" for k, v in r.params.items())
        if r.verdict == "error":
            out.append(f"{head}: error{_status(r)}\n    {r.message}")
            continue
        counts = "states not counted (symbolic engine)" if r.states is None else \
            f"{r.states:,} states, {r.transitions:,} transitions"
        reduction = next((p["reduction"] for p in r.passes if p.get("reduction")), None)
        if reduction:
            counts += {"bisimulation": " (bisimulation-reduced b-threads)", "symmetry": " (orbits under the symmetry)",
                       "bisimulation+symmetry": " (orbits of the bisimulation-reduced product)"}[reduction]
        brief = r.expected is True and not detail
        found = "; " + ", ".join(_found(v) for v in r.violations) if brief and r.violations else ""
        vac = r.vacuity["count"] if r.vacuity else 0
        never = f", {vac} never exercised{' (FAILED: --vacuity error)' if r.vacuity_error else ''}" if vac else ""
        out.append(f"{head}: {r.verdict}{'' if r.complete else ' (incomplete)'}{_status(r)} — {counts}, "
                   f"compile {r.compile_seconds:.2f} s, total {r.seconds:.2f} s{never}{found}")
        if vac and detail:
            out.extend(_vacuity_lines(r))
        if not r.complete:
            out.append(f"    {r.message}")
        out.extend(f"  warning: {w}" for w in r.warnings)
        out.extend(f"  note: {n}" for n in (r.program.notes if r.program is not None else ()))
        for v in () if brief else r.violations:
            who = f" by {v['bthread']}" if v["bthread"] else ""
            out.append(f"  {v['kind']}{who}: {v['message']} ({len(v['trace'])} events, "
                       f"strategy {v['strategy']})")
            for n, e in enumerate(v["trace"]):
                mark = "   <- cycle starts here" if v["cycle_start"] == n else ""
                out.append(f"    {n + 1:4d}. {e}{mark}")
            if not v["trace"]:
                out.append("          (the initial state)")
            out.append("    at the last state:")
            out.extend(_last_step(r, v))
    passed = sum(r.passed for r in results)
    out.append(f"{passed} of {len(results)} models passed")
    return "\n".join(out)


def format_json(results: list[CheckResult]) -> str:
    """``{"tool", "version", "results"}``, each violation with its `last_state`."""
    out = []
    for r in results:
        doc = r.to_json()
        doc["violations"] = [{**v, "last_state": last_state(r, v)} for v in r.violations]
        out.append(doc)
    return json.dumps({"tool": "bpverify", "version": __version__, "results": out}, indent=1)


def format_junit(results: list[CheckResult]) -> str:
    failures = sum(1 for r in results if not r.passed and r.verdict not in ("error", "incomplete"))
    errors = sum(1 for r in results if r.verdict in ("error", "incomplete"))
    total = sum(r.seconds for r in results)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuite name="bpverify" tests="{len(results)}" failures="{failures}" errors="{errors}" '
             f'time="{total:.3f}">']
    for r in results:
        name = r.name or r.model
        lines.append(f'  <testcase classname={quoteattr(r.model)} name={quoteattr(name)} time="{r.seconds:.3f}">')
        detail = format_text([r], detail=True).rsplit("\n", 1)[0]
        if r.verdict in ("error", "incomplete"):
            lines.append(f'    <error message={quoteattr(r.message)}>{escape(detail)}</error>')
        elif not r.passed:
            lines.append(f'    <failure message={quoteattr(r.verdict + ": " + r.message)}>{escape(detail)}</failure>')
        else:
            lines.append(f"    <system-out>{escape(detail)}</system-out>")
        lines.append("  </testcase>")
    lines.append("</testsuite>")
    return "\n".join(lines)
