"""Lidar perception against the ground truth: detections, misses, latency, region soundness and outcomes.

Each shipped navigation model with moving obstacles flies with ``perception="lidar"`` under the defaults
(no noise, no dropout) and under the fault sweep's calm faults (0.1 m GPS noise, 30 % lidar dropout, 2 m/s
gusts), over seeds. At every tracking scan a body counts as *visible* when at least 3 rays of a noise-free,
dropout-free scan from the true position hit it first, and as *detected* when the tracker updated its track
from that scan. A detection's *latency* is how long the body had been visible and undetected before it
(0 when seen at once). *unsound* counts scans after which a body's true centre was outside the region the
tracker keeps for it (`ObstacleTracker.regions`): it must be 0. A flight the preflight refuses counts as
``refused``.

    PYTHONPATH=. python benchmarks/lidar_truth.py [--seeds 4] [--jobs 2] [--models nav_crossing nav_trap]
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

import bpverify.runtime.mission as mission
from bpverify.runtime.mission import MissionConfig, UnsafeParameters, fly, load_mission

ROOT = Path(__file__).resolve().parent.parent
MODELS = ("nav_crossing", "nav_trap", "nav_tower", "nav_berlin")
FAULTS = {"defaults": {}, "calm": dict(position_noise=0.1, lidar_dropout=0.3, gust=2.0)}


class _Watch:
    """Wraps `_Flight._perceive`: visibility from the truth, detections from the tracker."""

    def __init__(self):
        self.visible = self.detected = 0
        self.latencies: list[float] = []
        self.since: dict[int, float] = {}  # body -> first visible, undetected scan's time

    def __call__(self, flight, perceive):
        perceive(flight)
        if flight.tracker is None:
            return
        t = flight.port.time
        centres, radii = flight._bodies(t)
        truth = flight.port.truth()
        occ, cell = flight.world.occupied, flight.world.cell_size
        every = flight.scanner.cast(truth, occ, cell, centres, radii)
        for k, track in enumerate(flight.tracker.tracks):
            others = [j for j in range(len(centres)) if j != k]
            without = flight.scanner.cast(truth, occ, cell, centres[others], radii[others]) if others else \
                flight.scanner.cast(truth, occ, cell)
            seen = track.seen == t
            if int((every < without - 1e-9).sum()) >= 3:
                self.visible += 1
                self.detected += seen
                if not seen:
                    self.since.setdefault(k, t)
            if seen:
                if k in self.since or int((every < without - 1e-9).sum()) >= 3:
                    self.latencies.append(t - self.since.pop(k, t))


def _fly(job: tuple[str, str, int]) -> dict:
    name, fault, seed = job
    watch = _Watch()
    original = mission._Flight._perceive
    mission._Flight._perceive = lambda self: watch(self, original)
    wall = time.perf_counter()
    try:
        r = fly(load_mission(ROOT / "models" / f"{name}.py"), MissionConfig(seed=seed, perception="lidar",
                                                                          **FAULTS[fault]))
    except UnsafeParameters:
        return {"model": name, "fault": fault, "outcome": "refused"}
    finally:
        mission._Flight._perceive = original
    return {"model": name, "fault": fault, "outcome": r.outcome, "collision": r.collision is not None,
            "visible": watch.visible, "detected": watch.detected, "latencies": watch.latencies,
            "unsound": r.perception["unsound"] if r.perception else 0, "max_error": r.perception["max_error"],
            "reason": r.reason if r.outcome != "reached_goal" else "", "sim": r.sim_time,
            "wall": time.perf_counter() - wall}


def table(rows: list[dict]) -> str:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["model"], r["fault"])].append(r)
    out = ["| model | faults | flights | goal | fail-safe | refused | collisions | visible body-scans | detected | "
           "missed | latency max (s) | latency mean (s) | unsound | largest fit error (m) | sim s / wall s |",
           "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for (model, fault), rs in sorted(groups.items()):
        flown = [r for r in rs if r["outcome"] != "refused"]
        lat = [x for r in flown for x in r["latencies"]]
        vis, det = sum(r["visible"] for r in flown), sum(r["detected"] for r in flown)
        speed = sum(r["sim"] for r in flown) / max(sum(r["wall"] for r in flown), 1e-9) if flown else 0.0
        out.append(f"| {model} | {fault} | {len(rs)} | {sum(r['outcome'] == 'reached_goal' for r in rs)} | "
                   f"{sum(r['outcome'] == 'failsafe' for r in rs)} | {len(rs) - len(flown)} | "
                   f"{sum(r['collision'] for r in flown)} | {vis} | {det} | {vis - det} | "
                   f"{max(lat, default=0.0):.1f} | {float(np.mean(lat)) if lat else 0.0:.2f} | "
                   f"{sum(r['unsound'] for r in flown)} | {max((r['max_error'] for r in flown), default=0.0):.3f} | "
                   f"{speed:.1f}x |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=MODELS)
    args = ap.parse_args(argv)
    jobs = [(m, f, s) for m in args.models for f in FAULTS for s in range(args.seeds)]
    start = time.perf_counter()
    with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
        rows = pool.map(_fly, jobs, chunksize=1)
    print(table(rows))
    for r in rows:
        if r.get("reason"):
            print(f"- {r['model']} {r['fault']}: {r['outcome']}: {r['reason'][:220]}")
    print(f"{len(rows)} flights in {time.perf_counter() - start:.0f} s wall with {args.jobs} processes")
    bad = sum(r.get("collision", False) for r in rows) + sum(r.get("unsound", 0) for r in rows)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
