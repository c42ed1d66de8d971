"""Product exploration engines; each is a function ``explore(program, settings) -> Exploration``."""

from . import reference, vector
from .result import KINDS, PROPERTIES, Exploration, Settings, StopReason, Violation

ENGINES = {"reference": reference.explore, "vector": vector.explore}

__all__ = ["ENGINES", "KINDS", "PROPERTIES", "Exploration", "Settings", "StopReason", "Violation"]
