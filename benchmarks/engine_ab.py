"""Two versions of the vector engine, alternated in one process on the same programs (runs on a shared
machine vary by ±50 %; alternating them cancels most of it):

    git show HEAD~1:bpverify/explorer/vector.py > /tmp/old_vector.py
    python benchmarks/engine_ab.py /tmp/old_vector.py bpverify/explorer/vector.py p7,p8,crossing,tower

A case is pN (philosophers.py's JSON model with n = N), chainN (one b-thread counting to N: N levels of one
state, the engine's fixed cost per level) or a navigation model's short name (nav_NAME.py). Each engine's
tables are built before timing; the least and the median of the runs are printed, and B's least over A's.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from bpverify.explorer import Settings
from bpverify.lts_json import program_from_json
from bpverify.models import load_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
from philosophers import philosophers_json  # noqa: E402

MODELS = Path(__file__).resolve().parent.parent / "models"
SETTINGS = Settings("all", frozenset({"deadlock", "safety"}))


def chain(n: int) -> dict:
    return {"format": "bpverify-lts/1", "name": f"chain-{n}", "events": ["a"], "bthreads": [
        {"name": "count", "states": [{"request": ["a"], "next": {"a": (k + 1) % n}} for k in range(n)]}]}


def program(case: str):
    if case.startswith("chain"):
        return program_from_json(chain(int(case[5:])))
    if case[0] == "p" and case[1:].isdigit():
        return program_from_json(philosophers_json(int(case[1:])))
    return load_model(MODELS / f"nav_{case}.py", {})[0]


def engine(path: str, k: int):
    spec = importlib.util.spec_from_file_location(f"bpverify.explorer._ab{k}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("cases", nargs="?", default="chain500,p7,p8,crossing,tower")
    ap.add_argument("--seconds", type=float, default=5.0, help="time per case and engine (5)")
    args = ap.parse_args()
    engines = [engine(args.a, 0), engine(args.b, 1)]
    for case in args.cases.split(","):
        prog = program(case)
        tables = [e._Tables(prog) for e in engines]
        times: list[list[float]] = [[], []]
        while sum(times[0]) < args.seconds and len(times[0]) < 100:
            for k, e in enumerate(engines):
                if hasattr(e, "_TABLES"):  # versions that build their arrays inside explore time them too
                    e._TABLES[prog] = tables[k]
                t0 = time.perf_counter()
                ex = e.explore(prog, SETTINGS, 1)
                times[k].append(time.perf_counter() - t0)
        a, b = (min(t) for t in times)
        print(f"{case:10} {ex.states:>10,} states {ex.depth + 1:>5} levels   A {a * 1e3:9.2f} ms (median "
              f"{np.median(times[0]) * 1e3:.2f})   B {b * 1e3:9.2f} ms (median {np.median(times[1]) * 1e3:.2f})"
              f"   B/A {b / a:.2f}   B per level {b / (ex.depth + 1) * 1e6:.0f} us", flush=True)


if __name__ == "__main__":
    main()
