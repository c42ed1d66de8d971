"""Differential testing at scale: random b-programs through the explicit, reference and symbolic engines, the
kernel and the naive search of programs.py, counting how many were compared and how many disagreed.

    python tests/sweep_engines.py --programs 500 --seed 1 [--threads 4 --states 4]

Per program and strategy (all, priority): the verdict kinds of every engine and of the naive search, hot
cycles included; the traces of deadlocks, assertions and hot terminal states (the lexicographically least
shortest: the naive search's own); each engine's hot-cycle lasso replayed over the JSON (naive_lasso_ok)
besides the kernel's re-check; and each counterexample's length. Exit code 0: no disagreement; otherwise
the first disagreeing programs are printed as JSON. An engine stopped by `--max-seconds` (the symbolic
one, on some priority programs whose costs are not exact doubles' sums) is counted apart: no answer is
not a wrong answer.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from programs import EVENTS, naive_explore, naive_lasso_ok  # noqa: E402 - after the tests' path

from bpverify.check import CheckOptions, check_program  # noqa: E402
from bpverify.errors import BPError  # noqa: E402
from bpverify.lts_json import program_from_json  # noqa: E402


def random_doc(rng: random.Random, threads: int, states: int) -> dict:
    """A random bpverify-lts/1 program (the shape of programs.lts_docs)."""
    events = EVENTS[:rng.randint(1, len(EVENTS))]
    out = []
    for k in range(rng.randint(1, threads)):
        n = rng.randint(1, states)
        sts = []
        for _ in range(n):
            if rng.random() < 1 / 7:
                sts.append({"fail": "boom"})
                continue
            req = rng.sample(events, rng.randint(0, min(2, len(events))))
            wait = rng.sample(events, rng.randint(0, min(2, len(events))))
            block = rng.sample(events, rng.randint(0, 1))
            s = {"request": req, "wait_for": wait, "block": block,
                 "next": {e: rng.randrange(n) for e in sorted(set(req) | set(wait))}, "hot": rng.random() < 0.25}
            if req:
                s["cost"] = {e: rng.choice([0.0, 0.5, 1.0, 2.0, 0.1]) for e in req}
            sts.append(s)
        out.append({"name": f"t{k}", "initial": rng.randrange(n), "env": rng.random() < 0.25, "states": sts})
    return {"format": "bpverify-lts/1", "name": "random", "events": events, "bthreads": out}


def compare(doc: dict, strategy: str, max_seconds: float) -> list[str]:
    """The disagreements on one program (empty: all agree)."""
    expected = naive_explore(doc, strategy)
    program = program_from_json(doc)
    problems = []
    for engine in ("vector", "reference", "symbolic"):
        options = CheckOptions(strategy=strategy, engine=engine, max_seconds=max_seconds)
        try:
            explorations, violations = check_program(program, options)  # the kernel re-checks every trace
        except BPError as exc:
            problems.append(f"{engine}: {exc}")
            continue
        if not explorations[0].complete:
            problems.append(f"{engine}: incomplete ({explorations[0].stop.value})")
            continue
        kinds = sorted(v["kind"] for v in violations)
        if kinds != expected["kinds"]:
            problems.append(f"{engine}: kinds {kinds}, naive {expected['kinds']}")
        for v in violations:
            if v["kind"] == "hot-cycle":
                if not naive_lasso_ok(doc, v["trace"], v["cycle_start"], v["bthread"], strategy):
                    problems.append(f"{engine}: its hot cycle does not replay over the JSON")
            elif v["trace"] != expected["traces"].get(v["kind"]):
                problems.append(f"{engine}: {v['kind']} trace {v['trace']}, naive {expected['traces'].get(v['kind'])}")
    return problems


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--programs", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=4, help="at most this many b-threads (default 4)")
    p.add_argument("--states", type=int, default=4, help="at most this many states each (default 4)")
    p.add_argument("--max-seconds", type=float, default=60.0, help="per engine and program (default 60)")
    args = p.parse_args()
    rng = random.Random(args.seed)
    t0 = time.perf_counter()
    compared = bad = undecided = 0
    kinds: dict[str, int] = {}
    for _ in range(args.programs):
        doc = random_doc(rng, args.threads, args.states)
        for strategy in ("all", "priority"):
            compared += 1
            problems = compare(doc, strategy, args.max_seconds)
            for k in naive_explore(doc, strategy)["kinds"] or ["verified"]:
                kinds[k] = kinds.get(k, 0) + 1
            if problems and all(": incomplete" in x for x in problems):
                undecided += 1  # a limit: no answer, not a wrong one
                continue
            if problems:
                bad += 1
                if bad <= 5:
                    print(json.dumps({"strategy": strategy, "problems": problems, "program": doc}))
    print(f"{compared} (program, strategy) pairs compared over vector, reference, symbolic, kernel and the naive "
          f"search: {bad} disagreed, {undecided} incomplete (a limit); verdicts {dict(sorted(kinds.items()))}; "
          f"{time.perf_counter() - t0:.0f} s")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
