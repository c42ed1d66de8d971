"""Small helpers shared by the tests: locating shared data and checking a program with one engine."""

from __future__ import annotations

from pathlib import Path

from bpverify.check import CheckOptions, check_program
from bpverify.explorer import PROPERTIES
from bpverify.lts_json import program_from_json

ROOT = Path(__file__).resolve().parent.parent
# ../shared is the authority; tests/data holds byte-identical copies (test_shared_copies) for checkouts
# that have no ../shared beside them.
SHARED = ROOT.parent / "shared"
DATA = Path(__file__).resolve().parent / "data"
CONFORMANCE = SHARED / "conformance" if (SHARED / "conformance").is_dir() else DATA / "conformance"
MOVINGAI = (SHARED / "benchmarks" / "movingai" if (SHARED / "benchmarks" / "movingai").is_dir()
            else DATA / "movingai")


def summary(program, engine: str = "reference", strategy: str | None = "all", **kw) -> dict:
    """Explore with one engine (every counterexample re-checked by the kernel) and summarise."""
    options = CheckOptions(strategy=strategy, engine=engine, properties=kw.pop("properties", frozenset(PROPERTIES)),
                           **kw)
    explorations, violations = check_program(program, options)
    ex = explorations[0]
    return {"states": ex.states, "transitions": ex.transitions, "complete": ex.complete,
            "kinds": sorted(v["kind"] for v in violations),
            "traces": {v["kind"]: v["trace"] for v in violations},
            "violations": violations}


def from_doc(doc: dict):
    return program_from_json(doc)
