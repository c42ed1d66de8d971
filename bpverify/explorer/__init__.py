"""Product exploration engines; each is a function ``explore(program, settings) -> Exploration``.

`ENGINES` are the explicit engines (they count states and can return the states they reached); `SYMBOLIC`
is the z3 engine (`symbolic.py`, imported when first used).
"""

from . import reference, vector
from .result import KINDS, PROPERTIES, Exploration, Settings, StopReason, Violation

ENGINES = {"reference": reference.explore, "vector": vector.explore}


def symbolic_explore(program, settings: Settings) -> Exploration:
    """`symbolic.explore` (z3 is imported on first use)."""
    from .symbolic import explore

    return explore(program, settings)


SYMBOLIC = {"symbolic": symbolic_explore}

__all__ = ["ENGINES", "SYMBOLIC", "KINDS", "PROPERTIES", "Exploration", "Settings", "StopReason", "Violation"]
