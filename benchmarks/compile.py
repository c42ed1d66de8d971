"""The b-thread compiler's speed: a counter b-thread at growing sizes, and every shipped model of models/.

A counter (`k = 0; while k < n: yield sync(request=A); k += 1`, n + 1 states, n local transitions) is
compiled with the default compiler (resume: each transition runs on a copy of the state's suspended
generator) at each size, and with replay (`resume=False`, O(depth) per transition, so quadratic) at small
sizes only. Targets: time(16,000)/time(4,000) <= 5 (linear is 4), 200,000 states in <= 10 s.

Each Python model of models/ is compiled in a fresh process per run, as a `check` does: loaded as
`bpverify.models.load_bprogram(path, {})` does (its default parameters), then `compile_program(bprogram,
strategy=...)` timed directly, never through the compile cache (the planner's tables the model fills
lazily, and the first allocations of a process, are in the time); a `CompileReport` counts the b-threads
that fell back to replay. Targets: nav_crossing <= 0.3 s, nav_berlin (the 32 x 32 crop) <= 2 s, <= 30 us
per local transition. Times are the best of --runs runs (replay runs once); the machine's load is printed
first, as other work on it slows every row.

    python benchmarks/compile.py [--sizes 1000 4000 16000 64000 200000] [--replay-sizes 250 500 1000] [--runs 3]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from bpverify import BProgram, Event, bthread, sync
from bpverify.compiler import CompileReport, compile_program, native
from bpverify.models import find_models, load_bprogram

MODELS = Path(__file__).resolve().parent.parent / "models"
A = Event("A")
MODEL_SECONDS = {"nav_crossing": 0.3, "nav_berlin": 2.0}  # targets, seconds
US_PER_TRANSITION = 30.0
REPLAY_MAX = 4_000


@bthread
def counter(n: int):
    k = 0
    while k < n:
        yield sync(request=A)
        k += 1


def timed(make, runs: int, **options) -> tuple[float, object]:
    """The best of `runs` compilations of `make()`: (seconds, the last compiled program)."""
    best, program = float("inf"), None
    for _ in range(runs):
        bprogram = make()
        gc.collect()
        t0 = time.perf_counter()
        program = compile_program(bprogram, **options)
        best = min(best, time.perf_counter() - t0)
    return best, program


def shape(program) -> tuple[int, int]:
    """(local states, local transitions) summed over the b-threads."""
    return (sum(b.n_states for b in program.bthreads), sum(int((b.next >= 0).sum()) for b in program.bthreads))


def verdict(ok: bool) -> str:
    return "ok" if ok else "**missed**"


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def counters(sizes: list[int], replay_sizes: list[int], runs: int) -> None:
    print("| counter n | mode | seconds | states | µs / transition |\n|---:|---|---:|---:|---:|")
    seconds: dict[int, float] = {}
    for mode, ns, resume, k in (("resume (default)", sizes, None, runs), ("replay", replay_sizes, False, 1)):
        for n in ns:
            log(f"counter n={n:,} {mode} ...")
            s, program = timed(lambda n=n: BProgram([counter(n)], name=f"counter-{n}"), k,
                               max_bthread_states=n + 2, resume=resume)
            states, transitions = shape(program)
            if resume is None:
                seconds[n] = s
            print(f"| {n:,} | {mode} | {s:.3f} | {states:,} | {1e6 * s / transitions:.1f} |", flush=True)
    print()
    if 4_000 in seconds and 16_000 in seconds:
        ratio = seconds[16_000] / seconds[4_000]
        print(f"- time(16,000) / time(4,000) = {ratio:.2f} (target ≤ 5): {verdict(ratio <= 5)}")
    if 200_000 in seconds:
        print(f"- 200,000 states in {seconds[200_000]:.2f} s (target ≤ 10 s): {verdict(seconds[200_000] <= 10)}")
    print()


def one(path: Path) -> None:
    """Compile one model in this (fresh) process; print seconds, states, transitions, replay fallbacks."""
    bprogram, decl, _ = load_bprogram(path, {})
    report = CompileReport()
    s, program = timed(lambda: bprogram, 1, strategy=decl.strategy, report=report)
    print(json.dumps({"seconds": s, "shape": shape(program), "replayed": list(report)}))


def models(runs: int) -> None:
    print("| model | seconds | local states | local transitions | µs / transition | replayed b-threads | target |")
    print("|---|---:|---:|---:|---:|---:|---|")
    for path in find_models([str(MODELS)]):
        if path.suffix != ".py":
            continue
        log(f"model {path.stem} ...")
        rows = [json.loads(subprocess.run([sys.executable, __file__, "--one", str(path)], check=True,
                                          capture_output=True, text=True).stdout) for _ in range(runs)]
        s = min(r["seconds"] for r in rows)
        states, transitions = rows[0]["shape"]
        us = 1e6 * s / transitions if transitions else 0.0
        targets = [f"≤ {US_PER_TRANSITION:g} µs: {verdict(us <= US_PER_TRANSITION)}"]
        if path.stem in MODEL_SECONDS:
            limit = MODEL_SECONDS[path.stem]
            targets.insert(0, f"≤ {limit:g} s: {verdict(s <= limit)}")
        replayed = rows[0]["replayed"]
        print(f"| {path.stem} | {s:.3f} | {states:,} | {transitions:,} | {us:.1f} | {len(replayed)} | "
              f"{'; '.join(targets)} |", flush=True)
        for line in replayed:
            log(f"  {line}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[1_000, 4_000, 16_000, 64_000, 200_000],
                    help="counter sizes for the default (resume) compiler")
    ap.add_argument("--replay-sizes", type=int, nargs="*", default=[250, 500, 1_000],
                    help=f"counter sizes for replay (resume=False), at most {REPLAY_MAX:,}; 4,000 takes minutes")
    ap.add_argument("--runs", type=int, default=3, help="best of this many runs (default 3)")
    ap.add_argument("--no-models", action="store_true", help="only the counter")
    ap.add_argument("--one", type=Path, help=argparse.SUPPRESS)  # one model, in a fresh process
    args = ap.parse_args()
    if args.one is not None:
        one(args.one)
        return
    if any(n > REPLAY_MAX for n in args.replay_sizes):
        ap.error(f"--replay-sizes: replay is quadratic, keep n ≤ {REPLAY_MAX:,}")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"# bpverify compiler benchmark\n\n- nproc {cpus}, load average {load} (1, 5, 15 min)\n"
          f"- Python {platform.python_version()} ({platform.python_implementation()}), {platform.machine()}\n"
          f"- _resume extension: {'loaded' if native.load() is not None else 'NOT available (default replays)'}\n"
          f"- best of {args.runs} runs (replay: 1)\n")
    counters(args.sizes, args.replay_sizes, args.runs)
    if not args.no_models:
        models(args.runs)
    print(f"\nload average at the end: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
