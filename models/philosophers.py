"""Dining philosophers with philosopher and fork b-threads; every philosopher takes its left fork first.

3**n - 1 states and one deadlock: everyone holds a left fork. Philosophers are not hot here: this model is
about deadlock (see philosophers_hungry.py for starvation). philosophers_fixed.py breaks the symmetry."""

from dining import table, turn_table

from bpverify import BProgram

EXPECT = ["deadlock"]


def model(n: int = 5) -> BProgram:
    return table(n, fixed=False)


def symmetry(n: int = 5) -> list:
    """`bpverify check --symmetry`: the table turns (n rotations; 3**n - 1 states in about 3**n / n orbits)."""
    return [turn_table(n)]
