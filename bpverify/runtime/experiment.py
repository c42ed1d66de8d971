"""``bpverify experiment``: many seeded missions per arm, the seed paper's with/without-BP comparison.

Arms are parameter sets of one navigation model: ``bp`` is the model as verified (checked in process
before anything flies), ``baseline`` the same model without the safety and avoidance b-threads (``-p
safety=false -p avoidance=false``: the planner's g + h alone, the seed's "without b-threads"), flown
unverified. Every run of an arm uses seed ``seed + i``, which draws the wind gusts, the sensor noise and
dropout and the roamers' moves; both arms fly the same seeds. Results stream to ``runs.jsonl`` (flushed per
run) when an output folder is given.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from bpverify.errors import BPError, ModelError

if TYPE_CHECKING:  # the simulator loads only when a mission flies
    from .mission import Mission, MissionConfig


__all__ = ["BASELINE", "FAULTS", "Arm", "ArmSummary", "check_arm", "run_experiment", "summarise"]

FAULTS = {  # the fault settings of the fault tests: moderate is what a mission must still complete
    "none": {},
    "moderate": {"lidar_dropout": 0.1, "position_noise": 0.1, "gust": 2.0},
    "strong": {"lidar_dropout": 0.3, "position_noise": 0.15, "gust": 2.0},
}
BASELINE = {"safety": False, "avoidance": False}


@dataclass(frozen=True)
class Arm:
    """One arm: a name and the model parameters it flies."""

    name: str
    params: dict


@dataclass(frozen=True)
class ArmSummary:
    """The per-arm figures of `bpverify experiment` (docs/SEMANTICS.md). Navigation time and odometry are
    means over the runs that reached the goal (None if none did); ``landed`` counts landings elsewhere;
    simulated time and CPU share are means over all runs."""

    name: str
    runs: int
    reached_goal: int
    landed: int
    collisions: int
    failsafe: int
    timeouts: int
    mean_navigation_time: float | None
    mean_odometry: float | None
    mean_sim_time: float | None
    mean_cpu_percent: float | None

    def to_json(self) -> dict:
        def r(x):
            return None if x is None else round(x, 4)

        return {"name": self.name, "runs": self.runs, "reached_goal": self.reached_goal, "landed": self.landed,
                "collisions": self.collisions,
                "failsafe": self.failsafe, "timeouts": self.timeouts,
                "mean_navigation_time": r(self.mean_navigation_time), "mean_odometry": r(self.mean_odometry),
                "mean_sim_time": r(self.mean_sim_time), "mean_cpu_percent": r(self.mean_cpu_percent)}


def _mean(xs: list[float]) -> float | None:
    return math.fsum(xs) / len(xs) if xs else None


def summarise(name: str, rows: list[dict]) -> ArmSummary:
    """The summary of one arm's run rows (``{"outcome", "navigation_time", "odometry", "sim_time",
    "cpu_percent", ...}``)."""
    goal = [r for r in rows if r["outcome"] == "reached_goal"]
    count = {o: sum(r["outcome"] == o for r in rows)
             for o in ("reached_goal", "landed", "collision", "failsafe", "timeout")}
    return ArmSummary(name, len(rows), count["reached_goal"], count["landed"], count["collision"], count["failsafe"],
                      count["timeout"], _mean([r["navigation_time"] for r in goal if r["navigation_time"] is not None]),
                      _mean([r["odometry"] for r in goal]), _mean([r["sim_time"] for r in rows]),
                      _mean([r["cpu_percent"] for r in rows]))


_MISSIONS: dict[str, Mission] = {}  # the arms' compiled missions, shared with forked workers


def _fly_one(task: tuple[str, int, MissionConfig]) -> dict:
    from .mission import fly

    arm, seed, config = task
    wall, cpu = time.perf_counter(), time.process_time()
    result = fly(_MISSIONS[arm], replace(config, seed=seed))
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"arm": arm, "seed": seed, **result.to_json(),
            "cpu_percent": 100.0 * cpu / wall if wall > 0 else 0.0}


def run_experiment(model: str | os.PathLike, arms: list[Arm], runs: int, seed: int = 0, jobs: int = 1,
                   config: MissionConfig | None = None, out: Path | None = None,
                   progress: bool = False) -> list[ArmSummary]:
    """Fly `runs` missions per arm (seeds ``seed .. seed + runs - 1``) on `jobs` processes.

    Raises `BPError` (`ModelError` for a model or parameters that do not load) before anything flies.
    With `out`, each run's row is appended to ``out/runs.jsonl`` as it finishes.
    """
    from .mission import MissionConfig, load_mission

    if runs < 1 or jobs < 1:
        raise ModelError(f"experiment: --runs and --jobs must be at least 1, got runs={runs}, jobs={jobs}")
    config = config or MissionConfig()
    _MISSIONS.clear()
    for arm in arms:
        _MISSIONS[arm.name] = load_mission(model, arm.params)
    tasks = [(arm.name, seed + i, config) for arm in arms for i in range(runs)]
    rows: dict[str, list[dict]] = {arm.name: [] for arm in arms}
    log = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        log = (out / "runs.jsonl").open("w", encoding="utf-8")
    pool = multiprocessing.get_context("fork").Pool(jobs) if jobs > 1 else None
    try:
        results = pool.imap_unordered(_fly_one, tasks, chunksize=4) if pool else map(_fly_one, tasks)
        for done, row in enumerate(results, 1):
            rows[row["arm"]].append(row)
            if log:
                log.write(json.dumps(row) + "\n")
                log.flush()
            if progress:
                print(f"\rexperiment: {done}/{len(tasks)} missions", end="", file=sys.stderr, flush=True)
    finally:
        if pool:
            pool.terminate()
        if log:
            log.close()
        if progress:
            print(file=sys.stderr)
    for arm_rows in rows.values():
        arm_rows.sort(key=lambda r: r["seed"])
    return [summarise(arm.name, rows[arm.name]) for arm in arms]


def check_arm(model: str | os.PathLike, arm: Arm) -> None:
    """Verify an arm's model in process (recording the result like ``bpverify check``); `BPError` unless
    it is verified."""
    from bpverify.check import CheckOptions, check_model

    from .monitor import record_verified

    result = check_model(Path(model), arm.params, CheckOptions())
    if result.program is None:
        raise ModelError(result.message)
    record_verified(result.program, result.to_json())
    if result.verdict != "verified" or not result.complete:
        raise BPError(f"{model}: the {arm.name} arm is not verified ({result.verdict}"
                      f"{': ' + result.message if result.message else ''}); it will not fly")
