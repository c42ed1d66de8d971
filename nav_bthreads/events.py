"""The event vocabulary of the navigation models, shared by the b-threads, the runtime and the docs.

System events (the UAV's b-threads choose them): ``takeoff``, ``move(c, n)`` (fly from cell c to the
neighbouring cell n), ``hover(c)``, ``land(c)``, ``tick`` (the end of the UAV's part of a round),
``battery_low``, ``replan(c)``.
Environment events (the world produces them): ``obstacle(k, c)`` (dynamic obstacle k is now in cell c),
``seen(c)`` (the lidar found the static obstacle in cell c), ``operator(cmd)`` with cmd one of
``hold``, ``home``, ``land``.

Every UAV action (take-off, move, hover, land) takes one control period: a *round* is one UAV action, a
``tick``, then one step of every dynamic obstacle. Clocked b-threads (battery, obstacles) wait for the
single ``tick`` rather than for thousands of UAV actions, which keeps them cheap to compile.
"""

from __future__ import annotations

from bpverify import Event, EventSet, Memo

__all__ = ["TAKEOFF", "TICK", "BATTERY_LOW", "COMMANDS", "UAV_ACTIONS", "MOVES", "HOVERS", "LANDINGS", "OBSTACLE_STEPS",
           "move", "hover", "land", "obstacle", "seen", "operator", "replan", "swept", "box", "steps_of"]

Cell = tuple[int, ...]

TAKEOFF = Event("takeoff")
TICK = Event("tick")
BATTERY_LOW = Event("battery_low")
COMMANDS = ("hold", "home", "land")


_ACTIONS = Memo()  # one Event object per UAV action: the compiler's tables find them without comparing
_MEMO_MAX = 200_000  # entries a module-level memo keeps (an experiment's worker meets many worlds)


def _action(name: str, data: tuple) -> Event:
    if not all(type(c) is tuple and all(type(x) is int for x in c) for c in data):  # True, 1.0, 1 differ
        return Event(name, data)
    key = (name, data)
    hit = _ACTIONS.get(key)
    if hit is None:
        if len(_ACTIONS) > _MEMO_MAX:
            _ACTIONS.clear()
        hit = _ACTIONS[key] = Event(name, data)
    return hit


def move(c: Cell, n: Cell) -> Event:
    return _action("move", (c, n))


def hover(c: Cell) -> Event:
    return _action("hover", (c,))


def land(c: Cell) -> Event:
    return _action("land", (c,))


def obstacle(k: int, c: Cell) -> Event:
    return Event("obstacle", (k, c))


def seen(c: Cell) -> Event:
    return Event("seen", (c,))


def operator(cmd: str) -> Event:
    return Event("operator", (cmd,))


def replan(c: Cell) -> Event:
    return Event("replan", (c,))


UAV_ACTIONS = EventSet(lambda e: e.name in ("takeoff", "move", "hover", "land"), "uav-actions")
MOVES = EventSet(lambda e: e.name == "move", "moves")
HOVERS = EventSet(lambda e: e.name == "hover", "hovers")
LANDINGS = EventSet(lambda e: e.name == "land", "landings")
OBSTACLE_STEPS = EventSet(lambda e: e.name == "obstacle", "obstacle-steps")


_BOXES, _STEPS = Memo(), Memo()


def steps_of(k: int) -> EventSet:
    """The steps of dynamic obstacle k."""
    hit = _STEPS.get(k)
    if hit is None:
        hit = _STEPS[k] = EventSet(lambda e: e.name == "obstacle" and e.data[0] == k, f"obstacle-{k}-steps")
    return hit


def box(a: Cell, b: Cell) -> frozenset[Cell]:
    """The cells of the axis-aligned bounding box of a step from a to b (what a body moving between their
    centres sweeps, by the refinement proof)."""
    hit = _BOXES.get((a, b))
    if hit is None:
        if len(_BOXES) > _MEMO_MAX:
            _BOXES.clear()
        out = [()]
        for x, y in zip(a, b, strict=True):
            out = [c + (v,) for c in out for v in range(min(x, y), max(x, y) + 1)]
        hit = _BOXES[a, b] = frozenset(out)
    return hit


def swept(e: Event, start: Cell) -> frozenset[Cell]:
    """The cells a UAV action occupies during its round at flight level (none once it lands)."""
    if e.name == "move":
        return box(*e.data)
    if e.name == "hover":
        return frozenset(e.data)
    if e.name == "takeoff":
        return frozenset((start,))
    return frozenset()
