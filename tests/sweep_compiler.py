"""A long run of the compiler-against-oracle property of test_compiler_oracle.py, beyond the suite's 120 examples.

    python tests/sweep_compiler.py --examples 1500 --seed 12345

Every generated b-program is compiled resuming and replaying, and compared with the unfolding oracle
(unfold.py) and, over every engine, with a naive search of the oracle's document. Exit code 0: no
disagreement; otherwise hypothesis prints the smallest program that disagrees.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import test_compiler_oracle  # noqa: E402
from bthread_gen import programs  # noqa: E402 - after the path of the tests' helpers
from hypothesis import HealthCheck, given, seed, settings  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--examples", type=int, default=1000, help="generated programs (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="hypothesis seed (default 0)")
    args = p.parse_args()
    check = test_compiler_oracle.test_compiler_matches_oracle.hypothesis.inner_test

    @seed(args.seed)
    @settings(max_examples=args.examples, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
    @given(text=programs())
    def sweep(text: str) -> None:
        for resume in (True, False):
            check(text=text, resume=resume)

    sweep()
    print(f"{args.examples} generated programs: the compiler agrees with the oracle in both modes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
