"""Dining philosophers as bpverify-lts/1 JSON, and a benchmark of the exploration engines on it.

Philosopher and fork b-threads, each philosopher taking its left fork, then its right one, then putting
them down: 3**n - 1 reachable states and one deadlock (everyone holds a left fork).

    python benchmarks/philosophers.py 8 10 12 13 [--engine vector] [--hot] [--reference-up-to 10]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

__all__ = ["philosophers_json", "measure"]


def philosophers_json(n: int, hot: bool = False) -> dict:
    """The model for `n` philosophers; with `hot`, a philosopher holding only its left fork is hot."""
    events = sorted(f"{verb}_{i}_{f}" for i in range(n) for verb in ("take", "put") for f in (i, (i + 1) % n))
    threads = []
    for i in range(n):
        left, right = i, (i + 1) % n
        steps = [f"take_{i}_{left}", f"take_{i}_{right}", f"put_{i}_{left}", f"put_{i}_{right}"]
        threads.append({"name": f"phil{i}", "states": [
            {"request": [e], "next": {e: (k + 1) % 4}, "hot": hot and k == 1} for k, e in enumerate(steps)]})
    for j in range(n):
        users = (j, (j - 1) % n)
        takes = [f"take_{u}_{j}" for u in users]
        held = [{"wait_for": [f"put_{u}_{j}"], "block": takes, "next": {f"put_{u}_{j}": 0}} for u in users]
        threads.append({"name": f"fork{j}", "states": [
            {"wait_for": takes, "next": {t: 1 + k for k, t in enumerate(takes)}}] + held})
    return {"format": "bpverify-lts/1", "name": f"philosophers-{n}", "events": events, "bthreads": threads}


def measure(n: int, engine: str, hot: bool = False, processes: int | None = None) -> dict:
    """Explore one instance in this process: states, transitions, seconds, peak estimate and peak RSS
    (of this process and of its largest child: the vector engine forks one for large levels)."""
    from bpverify.explorer import ENGINES, Settings
    from bpverify.lts_json import program_from_json

    program = program_from_json(philosophers_json(n, hot))
    t0, c0 = time.perf_counter(), time.process_time()
    extra = {"processes": processes} if engine == "vector" else {}
    ex = ENGINES[engine](program, Settings(), **extra)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    return {"n": n, "engine": engine, "states": ex.states, "transitions": ex.transitions,
            "kinds": [v.kind for v in ex.violations], "seconds": seconds, "states_per_s": ex.states / seconds,
            "peak_bytes": ex.peak_bytes, "bytes_per_state": ex.peak_bytes / ex.states, "peak_rss": rss,
            "child_rss": child, "cpu_seconds": cpu}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n", type=int, nargs="+")
    ap.add_argument("--engine", default="vector")
    ap.add_argument("--hot", action="store_true", help="make a philosopher holding one fork hot (liveness)")
    ap.add_argument("--reference-up-to", type=int, default=0, help="also run the reference engine to this n")
    ap.add_argument("--processes", type=int, default=None, help="vector engine: 1 or 2 (default: 2)")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.n[0], args.engine, args.hot, args.processes)))
        return
    print(f"{'engine':>9} {'n':>3} {'states':>11} {'seconds':>8} {'cpu s':>7} {'states/s':>10} "
          f"{'B/state':>8} {'peak RSS':>9} {'child RSS':>9}")
    for n in args.n:
        engines = [args.engine] + (["reference"] if n <= args.reference_up_to else [])
        for engine in engines:
            cmd = [sys.executable, __file__, str(n), "--engine", engine, "--one"]
            cmd += ["--hot"] if args.hot else []
            cmd += [f"--processes={args.processes}"] if args.processes else []
            r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
            print(f"{engine:>9} {n:>3} {r['states']:>11,} {r['seconds']:>8.2f} {r['cpu_seconds']:>7.2f} "
                  f"{r['states_per_s']:>10,.0f} {r['bytes_per_state']:>8.1f} {r['peak_rss'] / 2**20:>7.0f}MB "
                  f"{r['child_rss'] / 2**20:>7.0f}MB", flush=True)


if __name__ == "__main__":
    main()
