"""The conventional navigator: the same navigation as one control loop in plain Python, no b-threads.

It is the experiment's ``conventional`` arm — what a careful engineer writes without behavioral
programming or model checking. It calls the planner of the b-threads with the same parameters
(`NavPlan.action_costs`: f = g + h with the static field in the step costs and the cost-to-go, or with
`NavOptions.timing` the same space-time cost-to-go of the patrols' schedules, for the round it counts), adds the
same potential field of the dynamic obstacles (`NavPlan.field_costs` of every obstacle where it was last seen),
watches for local minima with the same stall rule (`NavPlan.watch`) and replans with the same
`NavPlan.trap_cells`, returns home on the same battery threshold, and learns the hidden obstacles the lidar
reports. Instead of the model's schedules it keeps clear of where each obstacle could be: it sees each
obstacle's position at the end of a round (from the same perception as the b-threads) and never takes an
action that sweeps a cell the obstacle's body could reach within the next control period at its speed
(`observe`); it lands only at its target (or on its last unit of battery). When every action is unsafe it
takes the one that keeps farthest from the obstacles.

`ConventionalEngine` presents it to the mission loop through the interface the loop drives a compiled
program's `Engine` by (choose, step, index); `ConventionalMonitor` accepts every world event, since there
is no model whose assumptions the world could leave.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nav_bthreads.events import BATTERY_LOW, TAKEOFF, land, replan, swept
from nav_bthreads.plan import DETOUR_LAND_COST

from ..events import Event
from .monitor import Alarm
from .obstacles import cells_gap

__all__ = ["ConventionalEngine", "ConventionalMonitor"]


class ConventionalEngine:
    """The conventional navigator's loop, stepped by the mission one event at a time.

    Parameters
    ----------
    plan : nav_bthreads.plan.NavPlan
        The mission's plan: the world, the planner's tables and the options (field, stall rule, battery).
    """

    strategy = "conventional"
    env_ids: tuple[int, ...] = ()

    def __init__(self, plan: Any):
        self.plan = plan
        self.objects: list[Event] = []
        self._ids: dict[str, int] = {}
        self.cell = plan.flight_start
        self.target = plan.flight_goal
        self.known: frozenset = frozenset()
        self.trap: frozenset = frozenset()
        self.flying = False
        self.battery = plan.battery
        self.sent_home = False
        self.stall = 0  # the stall count of `NavPlan.watch`
        self.seen_at: dict[int, tuple] = {}  # obstacle k: its last reported cell (for the field)
        self.bodies: dict[int, tuple[np.ndarray, float]] = {}  # obstacle k: where it was seen, how far it reaches
        self.hold = 0
        self.rounds = 0  # UAV actions taken: the index of the round the next one is in (take-off is round 0)
        self.initial = self._snapshot()

    # -- the engine interface the mission loop drives ----------------------------------------------------
    def index(self, event: str | Event) -> int:
        """The id of `event` (its string or the event), registered on first sight."""
        text = str(event)
        i = self._ids.get(text)
        if i is None:
            i = self._ids[text] = len(self.objects)
            self.objects.append(event if isinstance(event, Event) else Event(text))
        return i

    def choose(self, state: tuple) -> int | None:
        """The next system event: a replan or the return home when due, else the safest cheapest action."""
        if not self.flying:
            return self.index(TAKEOFF)
        if self.stall >= self.plan.stall_limit:
            return self.index(replan(self.cell))
        if self.battery <= self.plan.low_threshold and not self.sent_home:
            return self.index(BATTERY_LOW)
        return self.index(self._action())

    def step(self, state: tuple, e: int) -> tuple:
        """Take event `e` (the loop's choice, or a world event) into the navigator's state."""
        ev = self.objects[e]
        plan = self.plan
        if ev == TAKEOFF:
            self.flying, self.rounds = True, 1
        elif ev.name in ("move", "hover"):
            self.rounds += 1
            if plan.replanning and not self.trap and not self.hold and self.target is not None:
                self.stall = plan.watch(self.stall, self.cell, self.target, self.known, ev)
            if ev.name == "move":
                self.cell = tuple(ev.data[1])
            self.hold = max(0, self.hold - 1)
            self.battery -= 1
        elif ev.name == "replan":
            self.trap, self.stall = plan.trap_cells(self.cell, self.target, self.known), 0
        elif ev == BATTERY_LOW:
            self.sent_home, self.target, self.stall = True, plan.flight_home, 0
        elif ev.name == "seen":
            self.known, self.stall = self.known | {tuple(ev.data[0])}, 0
        elif ev.name == "obstacle":
            self.seen_at[ev.data[0]] = tuple(ev.data[1])
        elif ev.name == "operator":
            cmd = ev.data[0]
            if cmd == "hold":
                self.hold = plan.options.hold_rounds
            elif cmd == "home" and self.target is not None:
                self.target = plan.flight_home
            elif cmd == "land":
                self.target = None
            self.stall = 0
        return self._snapshot()

    def observe(self, k: int, position: np.ndarray, reach: float) -> None:
        """Obstacle k was seen at `position` (m); within the next period its body may come `reach` (m) from it."""
        self.bodies[k] = (np.asarray(position, dtype=np.float64), float(reach))

    def failed(self, state: tuple) -> None:
        return None

    def attribution(self, state: tuple) -> dict:
        return {}

    def allowed_env(self, state: tuple) -> int:
        return 0

    def requested(self, state: tuple) -> int:
        return 1

    def describe(self, state: tuple, limit: int = 4) -> str:
        return f"the conventional navigator at {self.cell}"

    def labels(self, state: tuple, which: tuple[int, ...] | None = None) -> dict[str, str]:
        return {}

    # -- the navigation ------------------------------------------------------------------------------
    def _action(self) -> Event:
        plan = self.plan
        if self.battery <= 1:  # the last unit: land where it is, as the battery b-thread forces
            return land(self.cell)
        cost = plan.action_costs(self.cell, self.target, self.known, self.trap, self.hold > 0, self.rounds)
        for o in self.seen_at.values() if plan.options.avoidance else ():  # the field U of each obstacle
            for ev, u in plan.field_costs(o).items():
                if ev in cost:
                    cost[ev] += u
        flyable = [ev for ev in cost if ev.name != "land" or cost[ev] < DETOUR_LAND_COST]  # lands at its target
        room = {ev: self._room(swept(ev, plan.flight_start)) for ev in flyable}
        safe = [ev for ev in flyable if room[ev] > 0]
        if not safe:  # every action may meet an obstacle: the one that keeps farthest, then ends farthest
            return max(flyable, key=lambda ev: (room[ev], self._room(frozenset({tuple(ev.data[-1])})), -cost[ev],
                                                str(ev)))
        return min(safe, key=lambda ev: (cost[ev], str(ev)))

    def _room(self, cells: frozenset) -> float:
        """How far (m) `cells` stay beyond what any obstacle's body could reach within the next period (<= 0:
        it could enter one of them)."""
        size = self.plan.world.grid.cell_size
        return min((cells_gap(c, p, size) - reach for p, reach in self.bodies.values() for c in cells),
                   default=math.inf)

    def _snapshot(self) -> tuple:
        """The state as logs and alarms show it (JSON-friendly)."""
        return (list(self.cell), None if self.target is None else list(self.target), self.battery,
                sorted(list(c) for c in self.known), self.stall)


class ConventionalMonitor:
    """No model, so nothing for the world to leave: every world event is accepted."""

    def __init__(self) -> None:
        self.alarms: list[Alarm] = []

    def check(self, state: tuple, ev: Event, t: float) -> None:
        return None

