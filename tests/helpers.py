"""Small helpers shared by the tests: locating shared data and checking a program with one engine."""

from __future__ import annotations

from pathlib import Path

import pytest

from bpverify.check import CheckOptions, check_program
from bpverify.compiler import native
from bpverify.explorer import PROPERTIES
from bpverify.lts_json import program_from_json

ROOT = Path(__file__).resolve().parent.parent
# The conformance programs and the Moving AI data live in tests/data. Developers may also have ../shared beside
# the checkout, the folder these were copied from: when it is there it is used (it is the authority, and
# test_shared_copies checks the copies are byte-identical); a plain clone uses tests/data.
SHARED = ROOT.parent / "shared"
DATA = Path(__file__).resolve().parent / "data"
CONFORMANCE = SHARED / "conformance" if (SHARED / "conformance").is_dir() else DATA / "conformance"
MOVINGAI = (SHARED / "benchmarks" / "movingai" if (SHARED / "benchmarks" / "movingai").is_dir()
            else DATA / "movingai")


# A small navigation model (one patrol; optionally a hidden wall and the operator link) for runtime tests.
SMALL_NAV_MODEL = '''"""A small navigation world: a patrol, a hidden wall, optionally the operator link."""
from nav_bthreads.plan import NavOptions
from nav_bthreads.program import navigation_program
from nav_bthreads.worlds import parse_world

EXPECT = "verified"
STRATEGY = "priority"
WORLD = """
world small
map
########
#S.#...#
#......#
#..#...#
#.....G#
########
patrol 1,2 6,2
"""


def model(operator: bool = False, hidden: bool = False):
    text = WORLD if hidden else WORLD.replace("#S.#...#", "#S.....#")
    accept = ("home-on-operator", "anywhere-on-operator") if operator else ()
    options = NavOptions(operator=operator, hidden=((3, 1),) if hidden else (), accept=accept)
    return navigation_program(parse_world(text, "small"), options, name="nav-small")
'''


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


NEEDS_RESUME = pytest.mark.skipif(native.load() is None, reason="the _resume extension cannot be built here "
                                  "(no C compiler, or not CPython 3.11): the compiler replays")
# Both compile modes: resuming copies of suspended generators (where the extension can be had), and replaying.
MODES = pytest.mark.parametrize("resume", [pytest.param(True, marks=NEEDS_RESUME), False], ids=["resume", "replay"])


def field_by_definition(obstacles, c: tuple, n: tuple, r: float = 0.8, rho: float = 2.5, eta: float = 4.0) -> float:
    """The static field U(c -> n) written from its definition, for the `obstacles` (cells): an obstacle o repels
    the move when the UAV at c is within rho of it, the angle between n - c and o - c is at most the critical
    angle asin(min(1, r / |o - c|)), and n is within rho of it; the obstacles repel as their nearest such cell,
    eta * (1/|o - n| - 1/rho)^2. (r = 0.8: NavOptions' body radius 0.3 plus its margin 0.5, half a cell.)"""
    import math

    best = 0.0
    d = [b - a for a, b in zip(c, n, strict=True)]
    for o in obstacles:
        to_o = [b - a for a, b in zip(c, o, strict=True)]
        dist, gap = math.hypot(*to_o), math.dist(o, n)
        if not (0 < dist < rho and gap < rho):
            continue
        cos = sum(x * y for x, y in zip(d, to_o, strict=True)) / (math.hypot(*d) * dist)
        if math.acos(max(-1.0, min(1.0, cos))) <= math.asin(min(1.0, r / dist)) + 1e-9:
            best = max(best, eta * (1 / gap - 1 / rho) ** 2)
    return best
