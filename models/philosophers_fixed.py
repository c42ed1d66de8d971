"""Dining philosophers where the last philosopher takes its right fork first: 3**n states, no deadlock."""

from dining import table

from bpverify import BProgram

EXPECT = "verified"


def model(n: int = 5) -> BProgram:
    return table(n, fixed=True)
