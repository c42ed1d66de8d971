"""bpverify against SPIN on the same state spaces: `python benchmarks/spin.py 8 10 12 13 14`.

Each model is dining philosophers (tests/families.py: philosopher and fork b-threads, left fork first,
3**n - 1 states). SPIN gets `bpverify export --to promela` of the same program, compiled with
`gcc -O2 -DSAFETY -DNOREDUCE` and run as `pan -E -A` (full search), with the hash table and the depth
bound sized to the state space; the script checks that SPIN stores as many states as bpverify explores
(deadlock and safety search, one process). SPIN comes from Debian's `spin` package, installed if missing.
"""

from __future__ import annotations

import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from families import philosophers  # noqa: E402

from bpverify.explorer import Settings, vector  # noqa: E402
from bpverify.explorer.result import PROPERTIES  # noqa: E402
from bpverify.lts_json import program_from_json  # noqa: E402
from bpverify.promela import program_to_promela  # noqa: E402


def ensure_spin() -> str:
    if shutil.which("spin") is None:
        subprocess.run(["apt-get", "install", "-y", "-q", "spin", "gcc"], check=True, capture_output=True)
    return shutil.which("spin")


def run_spin(program, work: Path, expected: int) -> dict:
    """Compile and run pan; the hash table and depth bound are sized to the state space (SPIN's best case)."""
    (work / "m.pml").write_text(program_to_promela(program))
    subprocess.run(["spin", "-a", "m.pml"], cwd=work, check=True, capture_output=True)
    subprocess.run(["gcc", "-O2", "-DSAFETY", "-DNOREDUCE", "-DMEMLIM=16000", "-o", "pan", "pan.c"], cwd=work,
                   check=True, capture_output=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    t0 = time.perf_counter()
    args = ["./pan", "-E", "-A", f"-w{max(10, expected.bit_length() + 1)}", f"-m{2 * expected + 1000}"]
    out = subprocess.run(args, cwd=work, check=True, capture_output=True, text=True).stdout
    seconds = time.perf_counter() - t0
    rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    states = int(re.search(r"(\d+) states, stored", out).group(1))
    return {"states": states, "seconds": seconds, "rss_mb": max(rss, before) / 1024}


def main(ns: list[int]) -> None:
    ensure_spin()
    print(f"{'n':>3} {'states':>11} {'bpverify s':>10} {'states/s':>10} {'SPIN s':>8} {'states/s':>10} "
          f"{'SPIN RSS':>9} {'speed-up':>8}")
    for n in ns:
        program = program_from_json(philosophers(n))
        settings = Settings("all", frozenset(PROPERTIES) - {"liveness"})
        t0 = time.perf_counter()
        ours = vector.explore(program, settings)
        mine = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as d:
            spin = run_spin(program, Path(d), ours.states)
        assert spin["states"] == ours.states, (spin["states"], ours.states)
        print(f"{n:>3} {ours.states:>11,} {mine:>10.2f} {ours.states / mine:>10,.0f} {spin['seconds']:>8.2f} "
              f"{spin['states'] / spin['seconds']:>10,.0f} {spin['rss_mb']:>8.0f}M {spin['seconds'] / mine:>7.1f}x")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [8, 10, 12])
