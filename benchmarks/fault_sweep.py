"""The honest-flight fault sweep: thousands of simulated missions under faults, and what the true vehicle did.

Every shipped navigation model flies, with its defaults, under each fault class:

- ``gps-jump`` — 0.1 m position noise, 30 % lidar dropout, 2 m/s gusts and a GPS jump of 0.1-1.5 m
  (6 sizes, random direction and time within the flight);
- ``deviation`` — the same noise, dropout and gusts, and one obstacle diverted towards the UAV's cell at
  every whole second of the flight (every obstacle in turn);
- ``calm`` — the noise, dropout and gusts alone;
- ``lidar`` — the same, with the dynamic obstacles seen through lidar tracks instead of the ground truth
  (``perception="lidar"``): dropout, noise and occlusion matter. A world the preflight refuses for it (the
  perception's error does not fit the body the model reserves) counts as ``refused``.

For each mission the true state is read at every integration step (`MissionResult.top_speed`,
``top_accel``), the clearance between the bodies is measured on the truth, and a collision is the bodies
meeting. ``tracking unnoticed`` counts missions whose true position, sampled at every check (10 Hz), strayed
from where the reference may be further than the preflight's tracking error before any alarm: rest to rest, the
segment between its last two references; with the continuous reference (the default), the box of those two
references grown on every axis by the braking distance from the pass speed, w²/2a (tests/test_flow.py checks
that the reference stays in it); after a fail-safe's halt, the box of the interrupted move's references and
the halt's point, grown (or, rest to rest, the segment from where that move started). The table (markdown)
is what docs/FAULTS.md shows; ``--jobs`` spreads the missions over processes.

``--vehicle rotorpy`` flies RotorPy's quadrotor (``--airframe``) with its airframe's rating
(`bpverify.runtime.commands.vehicle_params`), in gusts up to the gust it is rated for instead of 2 m/s;
``--deviation-step`` diverts the obstacles every that many seconds instead of every second; ``--faults`` flies
only the classes named.

    PYTHONPATH=. python benchmarks/fault_sweep.py [--seeds 8] [--jobs 2] [--reference rest-to-rest] [--out FILE]
    PYTHONPATH=. python benchmarks/fault_sweep.py --vehicle rotorpy --seeds 2 --deviation-step 2 --jobs 2
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from bpverify.runtime.estimator import estimation_allowance
from bpverify.runtime.mission import (
    MissionConfig,
    MissionResult,
    UnsafeParameters,
    fly,
    load_mission,
    preflight,
    vehicle_for,
)
from bpverify.runtime.refinement import flow_axis_limits
from bpverify.vehicles.envelope import AIRFRAMES, VEHICLE_MODELS, envelope
from bpverify.vehicles.factory import vehicle_params

ROOT = Path(__file__).resolve().parent.parent
MODELS = ["nav_crossing", "nav_trap", "nav_tower", "nav_berlin"]
BASE = dict(position_noise=0.1, lidar_dropout=0.3, gust=2.0)
JUMPS = (0.1, 0.3, 0.5, 0.8, 1.0, 1.5)
FAULTS = ("calm", "lidar", "gps-jump", "deviation")


def vehicle(name: str, model: str, airframe: str, reference: str = "continuous") -> dict:
    """The MissionConfig keywords of the vehicle and the weather for model file `name`: the point mass in the
    base faults, or a RotorPy airframe with its rating, in gusts up to the gust it is rated for; `reference`
    the reference it flies (RotorPy flies rest to rest whatever it is)."""
    mission = load_mission(ROOT / "models" / f"{name}.py")
    vp = vehicle_params(model, airframe, mission.plan.world.grid.dims)
    return dict(BASE, vehicle=vp, vehicle_model=model, airframe=airframe, reference=reference,
                gust=BASE["gust"] if model == "point" else vp.max_gust)


def missions(seeds: int, model: str = "point", airframe: str = "hummingbird", step: int = 1,
             reference: str = "continuous", coverage: list[str] | None = None,
             models: list[str] = MODELS) -> list[tuple[str, str, dict]]:
    """(model, fault class, MissionConfig keywords) of every mission of the sweep, flying `reference`;
    `coverage` gets a line per model saying when its deviations happen against its calm flight's take-off and
    landing; `models`, the shipped models flown."""
    out = []
    for name in models:
        mission = load_mission(ROOT / "models" / f"{name}.py")
        base = vehicle(name, model, airframe, reference)
        calm = fly(mission, MissionConfig(seed=0, **base))
        span = max(1, int(calm.sim_time))
        obstacles = len(mission.plan.obstacle_routes())
        for seed in range(seeds):
            out.append((name, "calm", dict(seed=seed, **base)))
            out.append((name, "lidar", dict(seed=seed, perception="lidar", **base)))
            rng = np.random.default_rng([seed, len(name)])
            for size in JUMPS:
                angle = float(rng.uniform(0, 2 * math.pi))
                at = float(rng.uniform(1.0, span))
                out.append((name, "gps-jump", dict(seed=seed, gps_jump=(at, (size * math.cos(angle),
                                                                            size * math.sin(angle))), **base)))
        # every obstacle diverted at every whole second of the flight, from the take-off to past the touchdown
        seconds = range(0, math.ceil(calm.sim_time) + 1, step)
        for k in range(obstacles):
            for at in seconds:
                out.append((name, "deviation", dict(seed=at, deviations=((k, float(at), None),), **base)))
        if coverage is not None:
            climb = round(next(t for t, e, _ in calm.references if e != "takeoff"), 6)
            land = round(next(t for t, e, _ in calm.references if e.startswith("land")), 6)
            coverage.append(f"{name}: {obstacles} obstacles x {len(seconds)} times {seconds[0]}-{seconds[-1]} s, "
                            f"{sum(t < climb for t in seconds)} in the calm flight's take-off round (0-{climb:.1f} s), "
                            f"{sum(land <= t <= calm.sim_time for t in seconds)} in its landing ({land:.1f}-"
                            f"{calm.sim_time:.1f} s)")
    return out


def off_reference(r: MissionResult, grow: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The sampled times of flight after the first reference and the true position's distance (m) from the
    segment between the two references it flew between then (the first starts on the ground below), or with
    `grow` (m) from their box grown by that much on every axis (the continuous reference's region). A
    fail-safe's halt brakes the reference from where it is in the move it interrupts to where `halt()` said it
    rests: rest to rest along that move's segment, so the segment starts where that move did; continuous, from
    somewhere in that move's grown box along a straight line, so the box of the move's two references and the
    halt's point, grown, holds it."""
    events = [e for _, e, _ in r.references]
    times = np.array([t for t, _, _ in r.references])
    points = [np.array(p, dtype=np.float64) for _, _, p in r.references]
    points.insert(0, points[0] * (1, 1, 0))
    keep = r.times >= times[0] if len(times) else np.zeros(len(r.times), dtype=bool)
    ts, out = r.times[keep], []
    for t, x in zip(ts, r.trajectory[keep], strict=True):
        i = int(np.searchsorted(times, t, side="right"))  # points[i] is the reference commanded last
        halted = events[i - 1] == "failsafe halt"
        a, b = points[i - 2 if halted else i - 1], points[i]
        if grow is not None:
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            if halted:  # the interrupted move's box (a to the reference it flew to) and the halt's point
                lo, hi = np.minimum(lo, points[i - 1]), np.maximum(hi, points[i - 1])
            out.append(float(np.linalg.norm(np.maximum(lo - grow - x, 0.0) + np.maximum(x - hi - grow, 0.0))))
            continue
        ab = b - a
        u = 0.0 if not ab.any() else min(1.0, max(0.0, float((x - a) @ ab) / float(ab @ ab)))
        out.append(float(np.linalg.norm(x - a - u * ab)))
    return ts, np.array(out)


def _fly(job: tuple[str, str, dict]) -> dict:
    name, fault, kw = job
    mission = load_mission(ROOT / "models" / f"{name}.py")
    config = MissionConfig(**kw)
    try:
        r = fly(mission, config)
    except UnsafeParameters:
        return {"model": name, "fault": fault, "outcome": "refused", "collision": False, "speed": 0.0,
                "accel": 0.0, "clearance": None, "sim": 0.0, "wall": 0.0, "over": False, "unnoticed": False,
                "off": 0.0}
    grid = mission.plan.world.grid
    env = envelope(config.vehicle_model, vehicle_for(mission.plan, config.vehicle), config.airframe,
                   grid.cell_size, grid.dims)
    proof = env.tracking_error + env.estimate_gain * estimation_allowance(config.position_noise, grid.dims)
    rp = preflight(mission.plan, config).params
    grow = None if rp.pass_speed is None else rp.pass_speed ** 2 / (2 * flow_axis_limits(rp)[0])
    ts, off = off_reference(r, grow)
    first_alarm = min((a.time for a in r.alarms), default=math.inf)
    over = ts[off > proof + 1e-9]
    return {"model": name, "fault": fault, "outcome": r.outcome, "collision": r.collision is not None,
            "speed": r.top_speed, "accel": r.top_accel, "clearance": r.min_clearance, "sim": r.sim_time,
            "wall": r.wall_time, "over": r.top_speed > env.max_speed or r.top_accel > env.max_accel,
            "unnoticed": bool(len(over)) and float(over[0]) < first_alarm - 1e-9,
            "off": float(off.max()) if len(off) else 0.0}


def table(rows: list[dict]) -> str:
    """The markdown table: per model and fault class."""
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for r in rows:
        groups[(r["model"], r["fault"])].append(r)
    lines = ["| model | faults | missions | reached goal | fail-safe | other | collisions | limits exceeded | "
             "tracking unnoticed | top true speed (m/s) | top true accel (m/s²) | largest off reference (m) | "
             "min clearance (m) | sim s / wall s |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for (model, fault), rs in sorted(groups.items()):
        goal = sum(r["outcome"] == "reached_goal" for r in rs)
        safe = sum(r["outcome"] == "failsafe" for r in rs)
        clear = [r["clearance"] for r in rs if r["clearance"] is not None]
        if not clear:  # every mission refused by the preflight
            lines.append(f"| {model} | {fault} | {len(rs)} | refused by the preflight | | | 0 | 0 | 0 | | | | | |")
            continue
        rate = sum(r["sim"] for r in rs) / max(sum(r["wall"] for r in rs), 1e-9)
        lines.append(f"| {model} | {fault} | {len(rs)} | {goal} | {safe} | {len(rs) - goal - safe} | "
                     f"{sum(r['collision'] for r in rs)} | {sum(r['over'] for r in rs)} | "
                     f"{sum(r['unnoticed'] for r in rs)} | "
                     f"{max(r['speed'] for r in rs):.3f} | {max(r['accel'] for r in rs):.3f} | "
                     f"{max(r['off'] for r in rs):.3f} | {min(clear):.3f} | {rate:.0f}x |")
    total = len(rows)
    lines.append(f"| **all** | | **{total}** | {sum(r['outcome'] == 'reached_goal' for r in rows)} | "
                 f"{sum(r['outcome'] == 'failsafe' for r in rows)} | | **{sum(r['collision'] for r in rows)}** | "
                 f"**{sum(r['over'] for r in rows)}** | **{sum(r['unnoticed'] for r in rows)}** | "
                 f"{max(r['speed'] for r in rows):.3f} | {max(r['accel'] for r in rows):.3f} | "
                 f"{max(r['off'] for r in rows):.3f} | "
                 f"{min(r['clearance'] for r in rows if r['clearance'] is not None):.3f} | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=8, help="seeds per model for the calm and GPS-jump classes")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, help="write the table (markdown) here too")
    ap.add_argument("--vehicle", choices=VEHICLE_MODELS, default="point", help="what flies (default point)")
    ap.add_argument("--airframe", choices=AIRFRAMES, default="hummingbird", help="RotorPy's parameter set")
    ap.add_argument("--deviation-step", type=int, default=1, metavar="S",
                    help="divert the obstacles every S seconds of the flight (default 1)")
    ap.add_argument("--reference", choices=["continuous", "rest-to-rest"], default="continuous",
                    help="the reference the point mass flies (default continuous)")
    ap.add_argument("--faults", nargs="+", choices=FAULTS, default=FAULTS,
                    help="the fault classes to fly (default all)")
    ap.add_argument("--models", nargs="+", choices=MODELS, default=MODELS, help="the models to fly (default all)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    coverage: list[str] = []
    jobs = [j for j in missions(args.seeds, args.vehicle, args.airframe, args.deviation_step, args.reference,
                                coverage, args.models) if j[1] in args.faults]
    with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
        rows = []
        for n, row in enumerate(pool.imap_unordered(_fly, jobs, chunksize=8 if args.vehicle == "point" else 1), 1):
            rows.append(row)
            if n % 50 == 0 or (args.vehicle != "point" and n % 10 == 0):
                print(f"{n}/{len(jobs)} missions, {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    load = os.getloadavg()[0]
    text = table(rows) + (f"\n\n{len(rows)} missions in {time.perf_counter() - t0:.0f} s with {args.jobs} processes "
                          f"(load average {load:.1f} at the end).\n\nDeviations: " + "; ".join(coverage) + ".\n")
    print(text)
    if args.out:
        args.out.write_text(text)
    return 1 if any(r["collision"] or r["over"] or r["unnoticed"] for r in rows) else 0


if __name__ == "__main__":
    sys.exit(main())
