"""The Ray engine (`--engine ray`) on dining philosophers: workers, throughput, exchange volume, memory.

    python benchmarks/distributed.py 12 13 14 [--workers 1 2] [--hot] [--address auto] [--json FILE]

For each n and each worker count: a fresh private local Ray instance with that many CPUs (or the cluster at
`--address`, whose every node must have bpverify's dependencies), the exploration timed around
`distributed.explore` (deadlock and safety; with `--hot` liveness too), and the vector engine in this process
for comparison (one process: its two-process level sharing off). The counts, verdicts and traces must be
the vector engine's (asserted). Memory is each worker's peak RSS (VmHWM, read from /proc on this machine)
minus its RSS before the exploration, per state ("B/state"; it includes the object store's shared pages each
worker touched), and, sampled every 20 ms, the peak of the workers' private memory ("private", RssAnon, per
state) and of the shared memory in use ("shm", the object store's parts in flight); CPU is each worker's
user + system time over the exploration (/proc), which a loaded machine does not inflate as it does wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from philosophers import philosophers_json  # noqa: E402

__all__ = ["measure"]


def _rss(pid: int, field: str) -> int:
    """VmRSS or VmHWM of a process on this machine, in bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise ValueError(field)


def _cpu(pid: int) -> float:
    """User + system CPU seconds of a process on this machine."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Sampler(threading.Thread):
    """Peaks, sampled every 20 ms, of the workers' private memory (the sum of their RssAnon) and of the
    shared memory in use (/dev/shm, where Ray's object store keeps the parts in flight)."""

    def __init__(self, pids: list[int]):
        super().__init__(daemon=True)
        self.pids, self.private, self.shared = pids, 0, 0
        self.base = self._shm()
        self.halt = threading.Event()

    @staticmethod
    def _shm() -> int:
        st = os.statvfs("/dev/shm")
        return (st.f_blocks - st.f_bfree) * st.f_frsize

    def run(self) -> None:
        while not self.halt.wait(0.02):
            self.private = max(self.private, sum(_rss(p, "RssAnon") for p in self.pids))
            self.shared = max(self.shared, self._shm() - self.base)


def measure(n: int, workers: int, hot: bool = False, address: str | None = None) -> dict:
    """One exploration on `workers` Ray workers and the same in the vector engine: a row of figures."""
    import ray

    from bpverify.explorer import Settings, distributed, vector
    from bpverify.lts_json import program_from_json

    program = program_from_json(philosophers_json(n, hot))
    settings = Settings() if hot else Settings(properties=frozenset({"deadlock", "safety"}))
    t0 = time.perf_counter()
    distributed.connect(address, workers)
    start = time.perf_counter() - t0
    try:
        actors = distributed._POOL.actors
        pids = ray.get([a.__ray_call__.remote(lambda self: os.getpid()) for a in actors])
        local = all(Path(f"/proc/{p}").exists() for p in pids)
        before = [_rss(p, "VmRSS") for p in pids] if local else []
        cpu0 = [_cpu(p) for p in pids] if local else []
        sampler = _Sampler(pids if local else [])
        private0 = sum(_rss(p, "RssAnon") for p in sampler.pids)
        sampler.start()
        levels: list[dict] = []
        t0 = time.perf_counter()
        ex = distributed.explore(program, settings, levels=levels)
        seconds = time.perf_counter() - t0
        sampler.halt.set()
        sampler.join()
        peak = [_rss(p, "VmHWM") - b for p, b in zip(pids, before, strict=True)] if local else []
        cpu = [_cpu(p) - c for p, c in zip(pids, cpu0, strict=True)] if local else []
    finally:
        distributed.shutdown()
    t0 = time.perf_counter()
    ref = vector.explore(program, settings, processes=1)
    vector_seconds = time.perf_counter() - t0
    same = (ex.states, ex.transitions, [(v.kind, v.trace) for v in ex.violations]) == \
        (ref.states, ref.transitions, [(v.kind, v.trace) for v in ref.violations])
    assert same, f"n={n}, {workers} workers: the Ray engine disagrees with the vector engine"
    sent = [lv["sent"] for lv in levels]
    return {"n": n, "workers": workers, "states": ex.states, "transitions": ex.transitions, "levels": len(levels),
            "ray_start_seconds": round(start, 2), "seconds": round(seconds, 3),
            "states_per_second": round(ex.states / seconds), "per_worker": round(ex.states / seconds / workers),
            "sent_bytes": sum(sent), "sent_max_level": max(sent, default=0),
            "sent_per_transition": round(sum(sent) / max(1, ex.transitions), 2),
            "worker_peak_bytes": peak, "private_peak_bytes": sampler.private - private0,
            "private_bytes_per_state": round((sampler.private - private0) / ex.states, 1) if local else None,
            "shared_peak_bytes": sampler.shared, "bytes_per_state": round(sum(peak) / ex.states, 1) if peak else None,
            "engine_estimate_bytes": ex.peak_bytes, "worker_cpu_seconds": [round(c, 2) for c in cpu],
            "states_per_worker_cpu_second": round(ex.states / max(cpu)) if cpu else None,
            "vector_seconds": round(vector_seconds, 3),
            "seconds_per_level": round(seconds / max(1, len(levels)), 4)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("n", nargs="+", type=int)
    p.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    p.add_argument("--hot", action="store_true", help="hot philosophers: liveness (the hot sub-graph) too")
    p.add_argument("--address", default=None)
    p.add_argument("--json", default=None, help="also write the rows to this file")
    args = p.parse_args(argv)
    rows = []
    head = (f"{'n':>3} {'W':>2} {'states':>11} {'levels':>6} {'s':>7} {'states/s':>10} {'/worker':>9} "
            f"{'sent MB':>8} {'max/level':>9} {'B/trans':>7} {'B/state':>7} {'private':>7} {'shm MB':>6} "
            f"{'s/level':>7} {'vector s':>8} {'worker CPU s':>12}")
    print(head)
    for n in args.n:
        for w in args.workers:
            r = measure(n, w, args.hot, args.address)
            rows.append(r)
            print(f"{n:>3} {w:>2} {r['states']:>11,} {r['levels']:>6} {r['seconds']:>7.2f} "
                  f"{r['states_per_second']:>10,} {r['per_worker']:>9,} {r['sent_bytes'] / 1e6:>8.1f} "
                  f"{r['sent_max_level'] / 1e6:>8.1f}M {r['sent_per_transition']:>7} "
                  f"{r['bytes_per_state'] if r['bytes_per_state'] is not None else '-':>7} "
                  f"{r['private_bytes_per_state'] if r['private_bytes_per_state'] is not None else '-':>7} "
                  f"{r['shared_peak_bytes'] / 1e6:>6.0f} "
                  f"{r['seconds_per_level']:>7} {r['vector_seconds']:>8.2f} "
                  f"{'+'.join(map(str, r['worker_cpu_seconds'])):>12}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
