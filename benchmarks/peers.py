"""bpverify, BPpy 1.0.4 and SPIN 6.5.2 on the same models, in one run: `python benchmarks/peers.py [CASE ...]`.

A case is a model file of models/ with its sizes: philosophers=4-15 (philosophers.py, 3**n - 1 states,
a deadlock), fixed=4-12 (philosophers_fixed.py, 3**n states), bpjs=2-6 (bpjs_philosophers.py, BPjs's 10,
35, 118, 392, 1297 states), crossing, tower, berlin=25,28,32 (nav_berlin.py's crop size; its patrols need
25 or more). The sizes shown are the defaults; no case runs all of them (about 11 minutes on 2 cores).
The closed-form counts are checked, and each peer must count exactly bpverify's states.

Every tool explores the same CompiledProgram (`bpverify.models.load_model`) for deadlock and safety under
every event selection (strategy "all": no liveness, no reduction), in a fresh process per tool and case:

- bpverify: `vector.explore(program, Settings("all", {deadlock, safety}))`, timed around that call; the
  compiler's seconds, the engine's lowering of the program to arrays (`vector.tables`) and the loading of
  its compiled kernel (`compiled.load`) are reported apart.
- BPpy: each b-thread table becomes a BPpy b-thread, a generator whose only locals are its index and its
  table state, yielding `sync(request=..., waitFor=..., block=...)` of `BEvent`s (a fail state blocks
  every event, as bpverify's have no successors). `DFSBProgram(generator, event_list=events).run()`
  explores it and its states are `len(visited)`. BPpy first explores each b-thread alone (`DFSBThread.run`,
  its counterpart of compiling: reported as its compile seconds), then the product (its seconds).
- SPIN: `program_to_promela(program)`, `spin -a`, `gcc -O2 -DSAFETY -DNOREDUCE -DMEMLIM=16000` (its
  compile seconds), then `pan -E -A` (full search, timed) with the hash table (-w) and the depth bound (-m)
  sized to the state space.

Each tool's timed exploration (bpverify's `explore`, BPpy's `DFSBProgram.run` less its first phase, a
pan run) is repeated, up to 5 runs while they take at most `--repeat-seconds` (10) in all, and the
fastest run counts: a single run of a few milliseconds varies by ±50 % on a shared machine.
BPpy runs under a time limit and an address-space cap, SPIN's translation and compilation under a time
limit (pan runs to the end); once a peer went over a limit, it is skipped on the cases with more states.
Memory is the peak RSS while exploring: for bpverify and BPpy the VmHWM of their process, reset just
before the timed call (the interpreter, numpy and the tables count, the compiler's passing peak does not;
bpverify's forked helper, which shares the parent's arrays copy-on-write, is not added), for pan its
maxrss from GNU time. The ratios are bpverify's states/s over the peer's ("speed", higher is better) and
bpverify's memory per state over the peer's ("mem", lower is better).

    python benchmarks/peers.py philosophers=4-9 bpjs crossing berlin=25 --bppy-seconds 60 --json out/peers.json
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import math
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from bpverify.explorer import Settings, compiled, vector
from bpverify.models import load_model
from bpverify.program import BThreadTable, CompiledProgram
from bpverify.promela import program_to_promela

MODELS = Path(__file__).resolve().parent.parent / "models"
PROPERTIES = frozenset({"deadlock", "safety"})


@dataclass(frozen=True)
class Family:
    file: str
    param: str | None  # the model's size parameter
    sizes: tuple[Any, ...]
    expected: Callable[[Any], int | None] = lambda size: None  # the closed-form state count, where known


FAMILIES = {
    "philosophers": Family("philosophers.py", "n", tuple(range(4, 16)), lambda n: 3**n - 1),
    "fixed": Family("philosophers_fixed.py", "n", tuple(range(4, 13)), lambda n: 3**n),
    "bpjs": Family("bpjs_philosophers.py", "n", tuple(range(2, 7)), {2: 10, 3: 35, 4: 118, 5: 392, 6: 1297}.get),
    "crossing": Family("nav_crossing.py", None, (None,)),
    "tower": Family("nav_tower.py", None, (None,)),
    "berlin": Family("nav_berlin.py", "size", (25, 28, 32)),
}


def _reset_peak() -> None:
    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")  # resets VmHWM to the current RSS


def _peak_mb(field: str = "VmHWM") -> float:
    status = Path("/proc/self/status").read_text()
    return int(re.search(rf"{field}:\s+(\d+) kB", status).group(1)) / 1024


def _best_of(run: Callable[[], float], budget: float) -> tuple[float, int]:
    """The least of the seconds `run()` reports over up to REPEATS runs, while their total stays within
    `budget` seconds (the first always counts), and how many runs that was."""
    times = [run()]
    while len(times) < REPEATS and sum(times) + min(times) <= budget:
        times.append(run())
    return min(times), len(times)


REPEATS = 5


def run_bpverify(program: CompiledProgram, processes: int | None, budget: float) -> dict:
    """Explore with bpverify's vector engine, timed and measured around the call only."""
    t0 = time.perf_counter()
    vector.tables(program)  # the engine's arrays: counted with the compiler, as is
    compiled.load()  # loading its compiled kernel (built once per machine, like pan)
    lowered = time.perf_counter() - t0
    _reset_peak()
    base = _peak_mb("VmRSS")
    found = []

    first = []  # the peak RSS of the first exploration (later ones start amid the first's freed heap)

    def once() -> float:
        t0 = time.perf_counter()
        found[:] = [vector.explore(program, Settings("all", PROPERTIES), processes)]
        took = time.perf_counter() - t0
        first[:] = first or [_peak_mb()]
        return took

    seconds, runs = _best_of(once, budget)
    ex = found[0]
    if not ex.complete:
        raise RuntimeError(f"{program.name}: bpverify stopped early: {ex.stop.value}")
    return {"states": ex.states, "transitions": ex.transitions, "violations": [v.kind for v in ex.violations],
            "compile_seconds": program.compile_seconds + lowered, "seconds": seconds, "runs": runs,
            "rss_mb": _peak_mb(), "base_mb": base, "first_rss_mb": first[0], "engine_bytes": ex.peak_bytes}


class _Table(NamedTuple):
    initial: int
    syncs: list[Callable[[], Any]]  # per state: a new BPpy sync statement
    next: list[dict]  # per state: BEvent -> next state


_TABLES: list[_Table] = []  # the b-threads BPpy runs, read by _bppy_bthread


def _bppy_bthread(i: int):
    """B-thread `i` of `_TABLES` as a BPpy generator: BPpy tells states apart by the sync statement and the
    generator's locals, which are `i` (fixed) and the table state `s`."""
    s = _TABLES[i].initial
    while True:
        s = _TABLES[i].next[s][(yield _TABLES[i].syncs[s]())]


def _bppy_table(b: BThreadTable, events: list, sync: type) -> _Table:
    syncs, nexts = [], []
    for s in range(b.n_states):
        spec = b.state_spec(s)
        parts = {"block": events} if spec.fail is not None else \
            {k: [events[e] for e in sorted(v)] for k, v in
             (("request", spec.request), ("waitFor", spec.wait_for), ("block", spec.block)) if v}
        syncs.append(functools.partial(sync, **parts))
        nexts.append({events[e]: t for e, t in spec.next.items()})
    return _Table(b.initial, syncs, nexts)


def run_bppy(program: CompiledProgram, seconds: float, memory_gb: float, budget: float) -> dict:
    """Explore `program` with BPpy's DFSBProgram, within `seconds` and an address space of `memory_gb`."""
    import bppy
    from bppy.utils import dfs

    events = [bppy.BEvent(e) for e in program.events]
    _TABLES[:] = [_bppy_table(b, events, bppy.sync) for b in program.bthreads]
    bthread = bppy.thread(_bppy_bthread)
    strategy = bppy.SimpleEventSelectionStrategy()

    def generator():
        return bppy.BProgram(bthreads=[bthread(i) for i in range(len(_TABLES))], event_selection_strategy=strategy)

    alone = [0.0]  # seconds in BPpy's first phase, each b-thread explored alone
    explore_alone = dfs.DFSBThread.run

    def timed(self, *args, **kwargs):
        t = time.perf_counter()
        try:
            return explore_alone(self, *args, **kwargs)
        finally:
            alone[0] += time.perf_counter() - t

    def expire(*_):
        raise TimeoutError

    dfs.DFSBThread.run = timed
    cap = int(memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    signal.signal(signal.SIGALRM, expire)
    _reset_peak()
    found, phase = [], []

    def once() -> float:
        alone[0] = 0.0
        t0 = time.perf_counter()
        found[:] = [len(dfs.DFSBProgram(generator, event_list=events).run()[1])]
        phase.append(alone[0])
        return time.perf_counter() - t0 - alone[0]

    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        took, runs = _best_of(once, budget)
    except TimeoutError:
        return {"limit": f"> {seconds:g} s", "over": True}
    except MemoryError:
        return {"limit": f"> {memory_gb:g} GB", "over": True}
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
    return {"states": found[0], "compile_seconds": min(phase), "seconds": took, "runs": runs,
            "rss_mb": _peak_mb()}


def ensure_spin() -> None:
    """Install Debian's spin, gcc and GNU time where missing."""
    missing = [pkg for pkg, exe in (("spin", "spin"), ("gcc", "gcc"), ("time", "/usr/bin/time"))
               if shutil.which(exe) is None]
    if missing:
        subprocess.run(["apt-get", "install", "-y", "-q", *missing], check=True, capture_output=True)


def _run(cmd: list[str], timeout: float | None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `cmd` in its own session; past `timeout` its whole process group is killed (gcc's cc1 too)."""
    with subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          start_new_session=True) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def run_spin(pml: Path, expected: int, seconds: float, budget: float) -> dict:
    """Translate and compile `pml` within `seconds`, then run pan to the end; the hash table and the depth
    bound are sized to `expected` states (SPIN's best case)."""
    work = pml.parent
    t0 = time.perf_counter()
    try:
        gen = _run(["spin", "-a", pml.name], seconds, work)
        if gen.returncode:
            errors = [line for line in (gen.stdout + gen.stderr).splitlines() if "rror" in line]
            return {"limit": "spin -a failed", "error": (errors or [gen.stdout[-300:]])[0]}
        cc = _run(["gcc", "-O2", "-DSAFETY", "-DNOREDUCE", "-DMEMLIM=16000", "-o", "pan", "pan.c"],
                  seconds - (time.perf_counter() - t0), work)
    except subprocess.TimeoutExpired:
        return {"limit": f"> {seconds:g} s to compile", "over": True}
    if cc.returncode:
        raise RuntimeError(f"gcc failed on SPIN's pan.c: {cc.stderr[-300:]}")
    compiled = time.perf_counter() - t0
    args = ["./pan", "-E", "-A", f"-w{max(10, expected.bit_length() + 1)}", f"-m{2 * expected + 1000}"]
    done = []

    def once() -> float:
        t0 = time.perf_counter()
        done[:] = [subprocess.run(["/usr/bin/time", "-f", "%M", *args], cwd=work, check=True, capture_output=True,
                                  text=True)]
        return time.perf_counter() - t0

    took, runs = _best_of(once, budget)
    run = done[0]
    states = int(re.search(r"(\d+) states, stored", run.stdout).group(1))
    return {"states": states, "compile_seconds": compiled, "seconds": took, "runs": runs,
            "rss_mb": int(run.stderr.split()[-1]) / 1024}


def _worker(job: dict) -> dict:
    program = load_model(MODELS / job["file"], job["params"])[0]
    if job["tool"] == "bppy":
        return run_bppy(program, job["seconds"], job["memory_gb"], job["budget"])
    out = run_bpverify(program, job["processes"], job["budget"])
    if job["pml"] and out["states"] <= job["pml_up_to"]:
        Path(job["pml"]).write_text(program_to_promela(program))
    return out


def _in_child(job: dict, timeout: float | None = None) -> dict:
    try:
        done = _run([sys.executable, __file__, "--worker", json.dumps(job)], timeout)
    except subprocess.TimeoutExpired:
        return {"limit": f"> {job['seconds']:g} s", "over": True}
    if done.returncode:
        return {"limit": f"failed ({done.returncode})", "error": done.stderr.strip()[-300:], "over": True}
    return json.loads(done.stdout)


def _sizes(text: str) -> tuple[int, ...]:
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    return tuple(out)


def _cases(specs: list[str], ap: argparse.ArgumentParser) -> list[tuple[str, Family, Any]]:
    out = []
    for spec in specs or list(FAMILIES):
        name, _, sizes = spec.partition("=")
        family = FAMILIES.get(name)
        if family is None or (sizes and family.param is None):
            ap.error(f"unknown case {spec!r}: one of {', '.join(FAMILIES)}, sizes only for "
                     + ", ".join(n for n, f in FAMILIES.items() if f.param))
        out += [(name, family, size) for size in (_sizes(sizes) if sizes else family.sizes)]
    return out


_HEADER = (f"{'':28}" + "".join(f"  {f' {t} ':-^34}" for t in ("bpverify", "BPpy", "SPIN"))
           + "".join(f"  {f' vs {t} ':-^13}" for t in ("SPIN", "BPpy")) + f"\n{'model':<17} {'states':>10}"
           + f"  {'compile':>7} {'s':>7} {'states/s':>11} {'MB':>6}" * 3 + f"  {'speed':>7} {'mem':>5}" * 2)


def _tool(r: dict | None) -> str:
    if r is None:
        return f"  {'-':>7} {'-':>7} {'-':>11} {'-':>6}"
    if "limit" in r:
        return f"  {r['limit']:>34}"
    return (f"  {r['compile_seconds']:>7.2f} {r['seconds']:>7.2f} {r['states'] / r['seconds']:>11,.0f} "
            f"{r['rss_mb']:>6.0f}")


def _vs(ours: dict, peer: dict | None) -> str:
    if peer is None or "limit" in peer:
        return f"  {'-':>7} {'-':>5}"
    speed = peer["seconds"] / ours["seconds"]  # the states are the same
    return f"  {f'{speed:,.{1 if speed < 100 else 0}f}x':>7} {ours['rss_mb'] / peer['rss_mb']:>5.2f}"


def main() -> None:
    if sys.argv[1:2] == ["--worker"]:
        print(json.dumps(_worker(json.loads(sys.argv[2]))))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", help=f"NAME or NAME=SIZES (4-9 or 25,28), NAME one of {', '.join(FAMILIES)}")
    ap.add_argument("--no-bppy", action="store_true", help="do not run BPpy")
    ap.add_argument("--no-spin", action="store_true", help="do not run SPIN")
    ap.add_argument("--bppy-seconds", type=float, default=120.0, help="BPpy's time limit per case (120)")
    ap.add_argument("--bppy-memory", type=float, default=8.0, help="BPpy's address-space cap in GB (8)")
    ap.add_argument("--spin-seconds", type=float, default=120.0,
                    help="time limit on SPIN's spin -a and gcc per case (120); pan itself runs to the end")
    ap.add_argument("--processes", type=int, choices=(1, 2), help="bpverify's processes (default: its own)")
    ap.add_argument("--repeat-seconds", type=float, default=10.0,
                    help=f"each tool's exploration is repeated (up to {REPEATS} runs) while its runs take at most "
                         "this long in all, and the fastest run counts (10)")
    ap.add_argument("--json", type=Path, help="also write every row to this file as JSON")
    args = ap.parse_args()
    cases = _cases(args.cases, ap)
    if not args.no_spin:
        ensure_spin()
    over = {"bppy": math.inf, "spin": math.inf}  # the fewest states on which a peer went over a limit
    skipped = {"limit": "skipped"}
    rows = []
    print(_HEADER, flush=True)
    for name, family, size in cases:
        params = {} if family.param is None else {family.param: size}
        job = {"file": family.file, "params": params, "processes": args.processes, "seconds": args.bppy_seconds,
               "memory_gb": args.bppy_memory, "budget": args.repeat_seconds}
        with tempfile.TemporaryDirectory() as work:
            pml = Path(work) / "model.pml"
            ours = _in_child({**job, "tool": "bpverify", "pml": None if args.no_spin else str(pml),
                              "pml_up_to": over["spin"]})
            if "states" not in ours:
                raise SystemExit(f"{name} {params}: bpverify failed: {ours.get('error')}")
            states = ours["states"]
            bppy = None if args.no_bppy else skipped if states > over["bppy"] else \
                _in_child({**job, "tool": "bppy"}, timeout=args.bppy_seconds + 600)
            spin = None if args.no_spin else skipped if states > over["spin"] else \
                run_spin(pml, states, args.spin_seconds, args.repeat_seconds)
        known = family.expected(size)
        want = states if known is None else known
        for tool, r in (("bpverify", ours), ("bppy", bppy), ("spin", spin)):
            if r is not None and r.get("states", want) != want:
                raise SystemExit(f"{name} {params}: {tool} counts {r['states']:,} states, expected {want:,}")
            if r is not None and r.get("over"):
                over[tool] = min(over[tool], states)
        label = name if family.param is None else f"{name} {family.param}={size}"
        print(f"{label:<17} {states:>10,}" + _tool(ours) + _tool(bppy) + _tool(spin) + _vs(ours, spin)
              + _vs(ours, bppy), flush=True)
        rows.append({"model": family.file, "label": label, "params": params, "states": states, "bpverify": ours,
                     "bppy": bppy, "spin": spin})
        if args.json:
            args.json.write_text(json.dumps({"properties": sorted(PROPERTIES), "strategy": "all",
                                             "limits": {k: v for k, v in vars(args).items() if k != "json"},
                                             "rows": rows}, indent=1, default=str))
    for note in sorted({f"{r[t]['limit']}: {r[t]['error']}" for r in rows for t in ("bppy", "spin")
                        if r[t] and "error" in r[t]}):
        print("note:", note)
    _print_memory(rows)


def _print_memory(rows: list[dict]) -> None:
    """bpverify's memory per state beyond what its process held before exploring (the interpreter, numpy,
    the program), measured (the first exploration's peak RSS less that base, as in a check, which explores
    once) and as the engine's own estimate, against SPIN's peak RSS per state (its own base included, as
    the issue's 290 bytes at n = 15 count it)."""
    print(f"\n{'memory per state':<17} {'states':>10} {'base MB':>8} {'peak MB':>8} {'B/state':>8} {'engine':>7}"
          f" {'SPIN':>7} {'ratio':>6} {'engine':>7}")
    for r in rows:
        ours, spin, n = r["bpverify"], r["spin"], r["states"]
        measured = (ours["first_rss_mb"] - ours["base_mb"]) * 2**20 / n
        engine = ours["engine_bytes"] / n
        line = (f"{r['label']:<17} {n:>10,} {ours['base_mb']:>8.0f} {ours['first_rss_mb']:>8.0f} {measured:>8.1f}"
                f" {engine:>7.1f}")
        if spin and "rss_mb" in spin:
            theirs = spin["rss_mb"] * 2**20 / n
            line += f" {theirs:>7.0f} {measured / theirs:>6.2f} {engine / theirs:>7.2f}"
        print(line)



if __name__ == "__main__":
    main()
