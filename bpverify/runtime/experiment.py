"""``bpverify experiment``: the seed paper's Table 2 (and Table 1), on seeded random scenarios.

A run is one scenario flown by one arm. Scenario ``i`` of an experiment with seed ``s`` is drawn from
``(s, i)`` alone (`scenario_params`): with the default model (models/nav_scenario.py) a random world
(`nav_bthreads.scenarios`), with any other navigation model its own world under the given parameters.
The flight's own seed (wind, sensor noise and dropout, roamers' walks) is ``s + i``, the same for every
arm. Each scenario is verified before the ``bp`` arm flies it (the model checked in process under the
runtime's priority strategy: deadlock, safety and liveness; check time is reported apart); a scenario that
fails its check is not flown by ``bp`` — its row's outcome is ``unverified`` and its counterexample is
saved — and counts against ``bp``'s successes, which are over all scenarios.

Arms: ``bp``, the verified b-threads; ``conventional``, the same navigation as one plain-Python loop
(`bpverify.runtime.conventional`), flown unchecked. With `table1`, the seed's 2 x 2 feasibility table:
with / without the navigation b-threads that keep clear and avoid (``safety``, ``avoidance``) x with /
without the moving obstacles, each flown unchecked. Rows are the same for any number of jobs and for Ray.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bpverify.errors import BPError, ModelError

if TYPE_CHECKING:  # the simulator loads only when a mission flies
    from .mission import MissionConfig


__all__ = ["ARMS", "FAULTS", "OUTCOMES", "SCENARIO_MODEL", "TABLE1", "mean_interval", "run_experiment",
           "scenario_params", "scenario_summary", "strip_timing", "summarise", "wilson", "write_csv"]

SCENARIO_MODEL = Path(__file__).resolve().parents[2] / "models" / "nav_scenario.py"
FAULTS = {  # the fault settings of the fault tests: moderate is what a mission must still complete
    "none": {},
    "moderate": {"lidar_dropout": 0.1, "position_noise": 0.1, "gust": 2.0},
    "strong": {"lidar_dropout": 0.3, "position_noise": 0.15, "gust": 2.0},
}
ARMS = ("bp", "conventional")
TABLE1 = {  # arm: the model parameters that make it (the seed's Table 1)
    "nav+obstacles": {},
    "nav, no obstacles": {"obstacles": False},
    "no nav+obstacles": {"safety": False, "avoidance": False},
    "no nav, no obstacles": {"safety": False, "avoidance": False, "obstacles": False},
}
_SAMPLES = 12  # scenarios whose rows carry their trajectory and map for the plot
OUTCOMES = ("reached_goal", "landed", "collision", "failsafe", "timeout", "unverified")


def scenario_params(model: Path, params: dict, seed: int, i: int) -> dict:
    """The model parameters of scenario `i`: for the scenario model, drawn from ``(seed, i)`` (a mix of
    Moving AI crops and generated maps, 3D one time in five, 1-4 patrols, sometimes a roamer or a hidden
    obstacle; the user's `params` override); for any other model, `params` as given."""
    if model.resolve() != SCENARIO_MODEL:
        return dict(params)
    from nav_bthreads.scenarios import make_scenario

    for attempt in range(100):
        rng = np.random.default_rng([seed, i, attempt])
        dims = 3 if rng.random() < 0.2 else 2
        drawn = {"seed": int(rng.integers(2**31)), "source": "random" if dims == 3 or rng.random() < 0.5
                 else "movingai", "dims": dims, "size": 8 if dims == 3 else 12,
                 "density": 0.15 if dims == 3 else 0.2, "movers": int(rng.integers(1, 3 if dims == 3 else 5)),
                 "roamers": int(rng.random() < 0.2), "hidden": int(rng.random() < 0.3)}
        drawn.update(params)
        try:  # the arguments in the order models/nav_scenario.py passes them: one draw serves both
            make_scenario(*(drawn[k] for k in ("seed", "source", "dims", "size", "density", "movers", "roamers",
                                               "hidden")))
        except BPError:
            continue
        return drawn
    raise ModelError(f"experiment: scenario {i} of seed {seed}: no parameters give a valid scenario")


def _describe(mission: Any, model: Path, params: dict) -> dict:
    """A run row's ``scenario`` object: the parameters and the world flown."""
    from nav_bthreads.planner import astar

    plan = mission.plan
    w = plan.world
    best = astar(w.grid, plan.flight_start, plan.flight_goal)
    return {"model": str(model), "params": params, "map": w.grid.name, "shape": list(w.grid.shape),
            "start": list(w.start), "goal": list(w.goal), "patrols": len(w.patrols), "roamers": len(w.roamers),
            "speeds": [round(v, 6) for v in w.speeds], "hidden": [list(c) for c in sorted(plan.hidden)],
            "optimal_length": None if best is None else round(best.length * w.grid.cell_size, 6)}


def _run_scenario(task: tuple) -> list[dict]:
    """Check scenario `i` and fly it with every arm: its rows, in arm order."""
    from bpverify.check import CheckOptions, check_model

    from ..vehicles.factory import vehicle_params
    from .mission import Mission, UnsafeParameters, fly, load_mission, load_plan

    model, i, seed, user, arms, config, out = task
    params = scenario_params(model, user, seed, i)
    if config.vehicle_model != "point":  # an airframe's rating depends on the world's dimension
        dims = load_plan(model, params).plan.world.grid.dims
        config = replace(config, vehicle=vehicle_params(config.vehicle_model, config.airframe, dims))
    rows = []
    for arm in arms:
        arm_params = {**params, **TABLE1.get(arm, {})}
        row: dict = {"arm": arm, "scenario_index": i, "seed": config.seed, "verdict": None, "check_seconds": None}
        wall = time.perf_counter()
        if arm == "bp":
            result = check_model(model, arm_params, CheckOptions(strategy="priority"))
            row["verdict"], row["check_seconds"] = result.verdict, round(time.perf_counter() - wall, 6)
            if result.verdict != "verified" or not result.complete:
                row.update(outcome="unverified", reason=result.message or result.verdict)
                if out is not None:
                    (out / "counterexamples").mkdir(parents=True, exist_ok=True)
                    (out / "counterexamples" / f"scenario-{i}.json").write_text(
                        json.dumps(result.to_json(), indent=1) + "\n", encoding="utf-8")
                mission = load_plan(model, arm_params)
                row["scenario"] = _describe(mission, model, arm_params)
                rows.append(row)
                continue
            # the plan the check compiled, its tables made
            plan = result.bprogram.meta.get("plan") if result.bprogram is not None else None
            mission = load_mission(model, arm_params) if plan is None else \
                Mission(str(model), result.program, plan, result.params)
        elif arm == "conventional":  # its own plan: its navigation logic makes its tables, as it would alone
            mission = load_plan(model, arm_params)
        else:
            mission = load_mission(model, arm_params)
        row["scenario"] = _describe(mission, model, arm_params)
        try:
            flown = fly(mission, config)
        except UnsafeParameters as exc:  # the preflight refuses the vehicle, period and world: not flown
            row.update(outcome="unverified", reason=str(exc).splitlines()[0])
            rows.append(row)
            continue
        got = flown.to_json()
        row.update({k: got[k] for k in ("outcome", "reason", "navigation_time", "sim_time", "wall_time", "odometry",
                                        "min_clearance", "replans", "logic_seconds", "top_speed", "top_accel")})
        row["alarms"] = got["monitor_alarms"]
        if i < _SAMPLES:  # the trajectory plot's samples: the true path and the map, in cells
            c = mission.plan.world.grid.cell_size
            occ = mission.plan.world.grid.occupied
            row["trajectory"] = np.round(flown.trajectory[::5, :2] / c, 2).tolist()
            row["occupied"] = np.argwhere(occ if occ.ndim == 2 else occ.any(axis=2)).tolist()
        best = row["scenario"]["optimal_length"]
        row["path_ratio"] = (round(flown.odometry / _optimal_odometry(mission, best, config), 6)
                             if best and flown.outcome == "reached_goal" else None)
        rows.append(row)
    return rows


def _optimal_odometry(mission: Any, length: float, config: MissionConfig) -> float:
    """The least true path of a mission: the optimal route, the climb to its start and the descent at its goal."""
    from .mission import vehicle_for

    plan = mission.plan
    climb = vehicle_for(plan, config.vehicle).takeoff_height
    if plan.world.grid.dims == 2:
        return length + 2 * climb
    return length + climb + (plan.flight_goal[2] + 0.5) * plan.world.grid.cell_size


_RAY_TASK: Any = None


def _ray_rows(tasks: list[tuple], address: str | None):
    """The scenarios' rows from Ray tasks, in scenario order."""
    global _RAY_TASK
    from bpverify.explorer import distributed

    distributed.connect(address, None, shards=False)
    import ray

    if _RAY_TASK is None:
        _RAY_TASK = ray.remote(_run_scenario)
    refs = [_RAY_TASK.remote(t) for t in tasks]
    for ref in refs:
        yield ray.get(ref)


def run_experiment(model: str | os.PathLike, runs: int, seed: int = 0, jobs: int = 1,
                   config: MissionConfig | None = None, out: Path | None = None, params: dict | None = None,
                   arms: tuple[str, ...] = ARMS, progress: bool = False, engine: str = "local",
                   address: str | None = None) -> tuple[list[dict], dict]:
    """Check and fly `runs` scenarios with every arm on `jobs` processes (or Ray tasks with ``engine="ray"``):
    (every row in scenario and arm order, the summary of `summarise`). With `out`, rows stream to
    ``out/runs.jsonl`` as each scenario ends (flushed), and ``runs.csv`` follows. Raises `BPError`
    (`ModelError` for a model or parameters that do not load) before anything flies."""
    from .mission import MissionConfig, load_plan

    if runs < 1 or jobs < 1:
        raise ModelError(f"experiment: --runs and --jobs must be at least 1, got runs={runs}, jobs={jobs}")
    model = Path(model)
    params = dict(params or {})
    config = config or MissionConfig()
    load_plan(model, scenario_params(model, params, seed, 0))  # a model that does not load fails here, once
    tasks = [(model, i, seed, params, arms, replace(config, seed=seed + i), out) for i in range(runs)]
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    log = (out / "runs.jsonl").open("w", encoding="utf-8") if out is not None else None
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork")) \
        if jobs > 1 and engine == "local" else None
    rows: list[dict] = []
    start = time.perf_counter()
    done = 0
    try:
        if engine == "ray":
            results = _ray_rows(tasks, address)
        else:
            results = pool.map(_run_scenario, tasks) if pool else map(_run_scenario, tasks)
        for scenario_rows in results:
            done += 1
            rows += scenario_rows
            if log:
                for row in scenario_rows:
                    log.write(json.dumps(row) + "\n")
                log.flush()
            if progress:
                _progress(done, runs, time.perf_counter() - start, rows)
    except BrokenProcessPool:
        kept = f"; the rows of the first {done} are in {out / 'runs.jsonl'}" if log else ""
        raise BPError(f"experiment: a worker process died (killed, out of memory?) while scenario {done} or a "
                      f"later one ran{kept}") from None
    finally:
        if pool:
            pool.shutdown(wait=False, cancel_futures=True)
        if log:
            log.close()
        if progress:
            print(file=sys.stderr)
    if out is not None:
        write_csv(rows, out / "runs.csv")
    return rows, summarise(rows, arms)


def _progress(done: int, total: int, seconds: float, rows: list[dict]) -> None:
    width = 30
    filled = width * done // total
    bp = [r for r in rows if r["arm"] == "bp"]
    goal = sum(r["outcome"] == "reached_goal" for r in bp)
    eta = seconds / done * (total - done)
    print(f"\rexperiment [{'#' * filled}{'.' * (width - filled)}] {done}/{total} scenarios, bp at the goal "
          f"{goal}/{len(bp)}, {seconds:.0f} s, ~{eta:.0f} s left", end="", file=sys.stderr, flush=True)


_CSV = ("arm", "scenario_index", "seed", "outcome", "verdict", "check_seconds", "navigation_time", "sim_time",
        "wall_time", "logic_seconds", "odometry", "path_ratio", "min_clearance", "replans", "alarms")


def write_csv(rows: list[dict], path: Path) -> None:
    """The rows as CSV, one line per run (the scenario's map, patrols and optimal length added)."""
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow([*_CSV, "map", "patrols", "roamers", "hidden", "optimal_length"])
        for r in rows:
            s = r["scenario"]
            w.writerow([r.get(k) for k in _CSV] + [s["map"], s["patrols"], s["roamers"], len(s["hidden"]),
                                                   s["optimal_length"]])


def scenario_summary(rows: list[dict]) -> dict:
    """What the scenarios were: how many, by map source and dimension, their obstacles, how many verified."""
    seen = {}
    for r in rows:
        seen.setdefault(r["scenario_index"], r)
    scen = [r["scenario"] for r in seen.values()]
    sources: dict[str, int] = {}
    dims: dict[str, int] = {}
    for s in scen:
        src = s["params"].get("source", s["map"])
        sources[src] = sources.get(src, 0) + 1
        d = str(len(s["shape"]))
        dims[d] = dims.get(d, 0) + 1
    return {"count": len(scen), "sources": sources, "dims": dims, "patrols": sum(s["patrols"] for s in scen),
            "roamers": sum(s["roamers"] for s in scen), "hidden": sum(len(s["hidden"]) for s in scen),
            "verified": sum(r["verdict"] == "verified" for r in rows if r["arm"] == "bp")}


# -- statistics ---------------------------------------------------------------------------------------------
def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float] | None:
    """The Wilson score 95 % interval of a proportion k / n (None for n = 0)."""
    if n == 0:
        return None
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def mean_interval(xs: list[float]) -> dict | None:
    """Mean, standard deviation and the t 95 % interval of the mean (None for no values)."""
    from scipy import stats

    if not xs:
        return None
    a = np.asarray(xs, dtype=np.float64)
    m = float(a.mean())
    if len(a) < 2:
        return {"n": 1, "mean": round(m, 6), "sd": None, "ci95": None}
    sd = float(a.std(ddof=1))
    half = float(stats.t.ppf(0.975, len(a) - 1)) * sd / math.sqrt(len(a))
    return {"n": len(a), "mean": round(m, 6), "sd": round(sd, 6), "ci95": [round(m - half, 6), round(m + half, 6)]}


def summarise(rows: list[dict], arms: tuple[str, ...] = ARMS) -> dict:
    """Per arm: outcome counts (Wilson intervals for reaching the goal and for collisions) and metric
    means with t intervals (navigation time, odometry and path ratio over the runs that reached the goal;
    the rest over the runs flown); between ``bp`` and ``conventional``: Fisher's exact test on reaching
    the goal (over all scenarios) and Mann-Whitney U on navigation time and odometry."""
    from scipy import stats

    out: dict = {"arms": [], "tests": {}}
    by_arm = {a: [r for r in rows if r["arm"] == a] for a in arms}
    for a, rs in by_arm.items():
        n = len(rs)
        count = {o: sum(r["outcome"] == o for r in rs) for o in OUTCOMES}
        goal = [r for r in rs if r["outcome"] == "reached_goal"]
        flown = [r for r in rs if r["outcome"] != "unverified"]

        def values(key, among):
            return [r[key] for r in among if r.get(key) is not None]

        arm = {"name": a, "runs": n, **{o if o != "collision" else "collisions": count[o] for o in OUTCOMES},
               "timeouts": count["timeout"], "goal_ci95": wilson(count["reached_goal"], n),
               "collision_ci95": wilson(count["collision"], n)}
        del arm["timeout"]
        for key, among in (("navigation_time", goal), ("odometry", goal), ("path_ratio", goal),
                           ("sim_time", flown), ("wall_time", flown), ("logic_seconds", flown),
                           ("min_clearance", flown), ("replans", flown), ("alarms", flown), ("check_seconds", rs)):
            arm[key] = mean_interval(values(key, among))
        arm["mean_navigation_time"] = arm["navigation_time"]["mean"] if arm["navigation_time"] else None
        arm["mean_odometry"] = arm["odometry"]["mean"] if arm["odometry"] else None
        out["arms"].append(arm)
    if "bp" in by_arm and "conventional" in by_arm and by_arm["bp"] and by_arm["conventional"]:
        b, c = by_arm["bp"], by_arm["conventional"]
        kb, kc = (sum(r["outcome"] == "reached_goal" for r in x) for x in (b, c))
        odds, p = stats.fisher_exact([[kb, len(b) - kb], [kc, len(c) - kc]])
        out["tests"]["fisher_goal"] = {"bp": [kb, len(b)], "conventional": [kc, len(c)],
                                       "odds_ratio": None if not math.isfinite(odds) else round(float(odds), 6),
                                       "p": round(float(p), 6)}
        for key in ("navigation_time", "odometry"):
            xb = [r[key] for r in b if r["outcome"] == "reached_goal" and r.get(key) is not None]
            xc = [r[key] for r in c if r["outcome"] == "reached_goal" and r.get(key) is not None]
            if xb and xc:
                u, p = stats.mannwhitneyu(xb, xc, alternative="two-sided")
                out["tests"][f"mannwhitney_{key}"] = {"u": float(u), "p": round(float(p), 6), "n": [len(xb), len(xc)]}
    return out


def strip_timing(rows: list[dict]) -> list[dict]:
    """The rows without what depends on the machine (wall and CPU times): what any --jobs must reproduce."""
    return [{k: v for k, v in r.items() if k not in ("wall_time", "logic_seconds", "check_seconds")} for r in rows]
