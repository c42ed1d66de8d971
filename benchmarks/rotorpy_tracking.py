"""The proof's inputs for a real airframe: how far RotorPy's stock quadrotors stray from the reference point.

For each airframe (RotorPy's Hummingbird and Crazyflie parameter sets), each kind of world the shipped models
fly (2D with 1 m cells: take-off to 1.5 m, moves along the axes and the diagonals; 3D with 1.5 m cells:
take-off to 2.25 m, moves along the axes, the face and the body diagonals, up and down), each reference profile
(plan speed and acceleration of the point mass's trapezoid, the one the missions fly) and each wind class, one
flight of the `RotorPyVehicle` port on a perfect estimate: the take-off, then every move of the world in every
sense, each followed by a 0.5 s hover. Winds: calm; a constant wind of the class's
speed from each of 8 directions (the 4 horizontal axes, up, down, two slanted); random gusts up to it
(`WindGusts`, 3 seeds). The true distance from the reference point is read at every RotorPy step (100 Hz)
during the climb and the flight; also the true speed and acceleration. A last column flies the calm flight
with 0.1 m GPS noise and reports the monitor's residual (the error less the loop's response to the estimate's
corrections), which the bound must cover too.

    PYTHONPATH=. nice python benchmarks/rotorpy_tracking.py --jobs 2 [--out docs/ROTORPY.md]

prints the markdown table and the `Sweep` rows to paste into `bpverify.vehicles.rotorpy.MEASURED`.
``--speed`` instead times RotorPy's step, the controller and the port, and a fixed-step RK4 of RotorPy's own
derivative (what a faster integrator would buy).
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import sys
import time
from dataclasses import replace

import numpy as np

from bpverify.runtime.estimator import PoseEstimator
from bpverify.runtime.sensors import WindGusts
from bpverify.vehicles import rotorpy as rp
from bpverify.vehicles.pointmass import VehicleParams
from bpverify.vehicles.port import Phase

GENTLE, BRISK = (1.8, 2.0), (2.3, 3.5)  # (plan_speed m/s, plan_accel m/s²): 2D and 3D moves in a period
WORLDS = {(2, 1.0): (GENTLE,), (3, 1.5): (BRISK,)}  # (dims, cell m): the profiles swept
WINDS = (0.0, 0.5, 1.0, 2.0)
_S = math.sqrt(0.5)
DIRECTIONS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (_S, 0, _S), (0, -_S, -_S))
MOVES = {2: ((1, 0, 0), (0, 1, 0), (-1, 0, 0), (0, -1, 0), (1, 1, 0), (-1, -1, 0), (1, -1, 0), (-1, 1, 0)),
         3: ((1, 0, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (1, 1, 0), (-1, 0, 1), (1, 1, 1), (-1, -1, -1),
             (1, -1, 1), (-1, 1, -1))}
START = (3.0, 3.0, 0.0)


def _unmeasured(dims: int, cell: float) -> tuple[rp.Sweep, ...]:
    """A placeholder sweep cell that covers any flight of the world (the sweep measures, it does not alarm)."""
    return (rp.Sweep(dims, cell, 99.0, 99.0, 99.0, 99.0, 99.0, 99.0),)


class _Steady:
    """A constant wind (m/s), with `WindGusts`' step()."""

    def __init__(self, velocity: np.ndarray):
        self.velocity = np.asarray(velocity, dtype=np.float64)

    def step(self, dt: float) -> np.ndarray:
        return self.velocity


def _params(plan_speed: float, plan_accel: float, wind: float) -> VehicleParams:
    """A `VehicleParams` whose reference profile is (plan_speed, plan_accel), declared for `wind`."""
    vp = VehicleParams(max_gust=wind)
    speed_reserve, accel_reserve = vp.max_speed - vp.plan_speed, vp.max_accel - vp.plan_accel
    return VehicleParams(max_speed=plan_speed + speed_reserve, max_accel=plan_accel + accel_reserve, max_gust=wind)


def fly(job: tuple) -> dict:
    """One sweep flight: (airframe, (dims, cell), profile, wind speed, wind kind, index)."""
    name, (dims, cell), (speed, accel), w, kind, i = job
    vp = replace(_params(speed, accel, w), takeoff_height=1.5 * cell)
    frame = rp.MEASURED[name]
    rp.MEASURED[name] = replace(frame, sweeps=_unmeasured(dims, cell))
    noise = 0.1 if kind == "noise" else 0.0
    est = PoseEstimator(noise, np.random.default_rng(i), dims=3)
    wind = None if kind in ("calm", "noise") else \
        _Steady(w * np.array(DIRECTIONS[i])) if kind == "steady" else WindGusts(w, np.random.default_rng(i))
    v = rp.RotorPyVehicle(vp, name, START, est, wind, cell, dims)
    worst = speed_top = accel_top = 0.0
    t0 = time.perf_counter()

    def run(until) -> None:
        nonlocal worst, speed_top, accel_top
        while not until():
            s = v.advance(1)
            if v.phase in (Phase.TAKING_OFF, Phase.FLYING):
                err = float(np.linalg.norm(s.truth[-1] - v.reference()))
                worst = max(worst, err)
            speed_top = max(speed_top, float(np.linalg.norm(s.velocity, axis=1).max()))
            accel_top = max(accel_top, float(np.linalg.norm(s.acceleration, axis=1).max()))

    v.takeoff()
    run(lambda: v.phase == Phase.FLYING)
    here = v.reference()
    for move in MOVES[dims]:
        here = here + cell * np.array(move, dtype=np.float64)
        v.goto(here)
        run(lambda: v.time > 0 and not v.busy and v._pending is None)
        run(lambda end=v.time + 0.5: v.time >= end - 1e-9)
    rp.MEASURED[name] = frame
    return {"airframe": name, "world": (dims, cell), "profile": (speed, accel), "wind": w, "kind": kind,
            "tracking": worst, "residual": v.worst_tracking, "speed": speed_top, "accel": accel_top, "sim": v.time,
            "wall": time.perf_counter() - t0}


def jobs() -> list[tuple]:
    out = []
    for name in rp.AIRFRAMES:
        for world, profiles in WORLDS.items():
            for p in profiles:
                out.append((name, world, p, 0.0, "calm", 0))
                out.append((name, world, p, 0.0, "noise", 0))
                for w in WINDS[1:]:
                    out += [(name, world, p, w, "steady", i) for i in range(len(DIRECTIONS))]
                    out += [(name, world, p, w, "gusts", i) for i in range(3)]
    return out


def table(rows: list[dict]) -> tuple[str, str]:
    """The markdown table, and the `Sweep` rows for `MEASURED` (the largest per cell; a cell's wind covers
    the calm flights and the slower winds' too: the bound at a wind is the largest at or below it)."""
    lines = ["| airframe | world | profile (m/s, m/s²) | wind up to (m/s) | flights | largest tracking error (m) | "
             "monitor residual, 0.1 m GPS noise (m) | bound with margin (m) | top speed (m/s) | top accel (m/s²) | "
             "sim s / wall s |", "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    code = []
    for name in rp.AIRFRAMES:
        margin = rp.MEASURED[name].margin
        for world, profiles in WORLDS.items():
            for profile in profiles:
                for w in WINDS:
                    rs = [r for r in rows if r["airframe"] == name and r["world"] == world and r["profile"] == profile
                          and r["wind"] <= w]
                    if not rs:
                        continue
                    track = max(r["tracking"] for r in rs)
                    resid = max(r["residual"] for r in rs if r["kind"] == "noise")
                    worst = max(track, resid)
                    speed, accel = max(r["speed"] for r in rs), max(r["accel"] for r in rs)
                    rate = sum(r["sim"] for r in rs) / sum(r["wall"] for r in rs)
                    lines.append(f"| {name} | {world[0]}D, {world[1]:g} m | {profile[0]:g}, {profile[1]:g} | {w:g} | "
                                 f"{len(rs)} | {track:.4f} | {resid:.4f} | {worst * margin:.4f} | {speed:.3f} | "
                                 f"{accel:.3f} | {rate:.1f}x |")
                    code.append(f"Sweep({world[0]}, {world[1]}, {profile[0]}, {profile[1]}, {w}, "
                                f"{math.ceil(worst * 1e4) / 1e4}, {math.ceil(speed * 1e3) / 1e3}, "
                                f"{math.ceil(accel * 1e3) / 1e3}),")
    return "\n".join(lines), "\n".join(code)


def speed(steps: int = 500) -> str:
    """Time one Hummingbird hover-and-move: RotorPy's step, the SE(3) controller, the whole port, and RotorPy's
    derivative under a fixed-step RK4 (one step of 10 ms, four derivative calls) instead of solve_ivp's RK45."""
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.hummingbird_params import quad_params
    from rotorpy.vehicles.multirotor import Multirotor

    hover = math.sqrt(quad_params["mass"] * 9.81 / (4 * quad_params["k_eta"]))
    state = {"x": np.zeros(3), "v": np.zeros(3), "q": np.array([0, 0, 0, 1.0]), "w": np.zeros(3),
             "wind": np.zeros(3), "rotor_speeds": np.full(4, hover)}
    mr, ctl = Multirotor(quad_params, state), SE3Control(quad_params)
    flat = {"x": np.array([1.0, 0, 0]), "x_dot": np.zeros(3), "x_ddot": np.zeros(3), "x_dddot": np.zeros(3),
            "x_ddddot": np.zeros(3), "yaw": 0.0, "yaw_dot": 0.0}
    dt, out = rp.PHYSICS_DT, []
    s, t0 = dict(state), time.perf_counter()
    for _ in range(steps):
        u = ctl.update(0.0, s, flat)
    out.append(("SE3Control.update", (time.perf_counter() - t0) / steps))
    s, t0 = dict(state), time.perf_counter()
    for _ in range(steps):
        s = mr.step(s, ctl.update(0.0, s, flat), dt)
    rk45 = (time.perf_counter() - t0) / steps
    out.append(("update + Multirotor.step (solve_ivp RK45)", rk45))
    x_rk45 = s["x"].copy()
    s, t0 = dict(state), time.perf_counter()
    for _ in range(steps):
        u = ctl.update(0.0, s, flat)
        cmd = np.clip(mr.get_cmd_motor_speeds(s, u), mr.rotor_speed_min, mr.rotor_speed_max)
        y = Multirotor._pack_state(s)
        k1 = mr._s_dot_fn(0, y, cmd)
        k2 = mr._s_dot_fn(0, y + dt / 2 * k1, cmd)
        k3 = mr._s_dot_fn(0, y + dt / 2 * k2, cmd)
        k4 = mr._s_dot_fn(0, y + dt * k3, cmd)
        s = Multirotor._unpack_state(y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
        s["q"] = s["q"] / np.linalg.norm(s["q"])
    rk4 = (time.perf_counter() - t0) / steps
    out.append(("update + fixed-step RK4 of Multirotor._s_dot_fn", rk4))
    vp = _params(*GENTLE, 0.0)
    rp.MEASURED["hummingbird"], frame = replace(rp.MEASURED["hummingbird"], sweeps=_unmeasured(2, 1.0)), \
        rp.MEASURED["hummingbird"]
    port = rp.RotorPyVehicle(vp, "hummingbird", START, PoseEstimator(0.0, np.random.default_rng(0)))
    rp.MEASURED["hummingbird"] = frame
    port.takeoff()
    t0 = time.perf_counter()
    port.advance(steps // port.substeps)
    out.append(("RotorPyVehicle.advance, per RotorPy step", (time.perf_counter() - t0) / steps))
    lines = ["| what | ms per 10 ms step | times real time |", "|---|---:|---:|"]
    lines += [f"| {what} | {sec * 1e3:.3f} | {dt / sec:.1f}x |" for what, sec in out]
    lines.append(f"\nRK4 vs RK45 after {steps} steps: position differs by "
                 f"{float(np.linalg.norm(s['x'] - x_rk45)):.2e} m")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", help="write the table (markdown) here too")
    ap.add_argument("--speed", action="store_true", help="time the step instead of sweeping")
    args = ap.parse_args(argv)
    rp.require_rotorpy()
    if args.speed:
        print(speed())
        return 0
    t0 = time.perf_counter()
    todo = jobs()
    with multiprocessing.get_context("fork").Pool(args.jobs) as pool:
        rows = list(pool.imap_unordered(fly, todo))
    text, code = table(rows)
    load = os.getloadavg()[0]
    text += (f"\n\n{len(rows)} flights, {sum(r['sim'] for r in rows):.0f} simulated s in "
             f"{time.perf_counter() - t0:.0f} s with {args.jobs} processes (load average {load:.1f} at the end).\n")
    print(text)
    print(code)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
