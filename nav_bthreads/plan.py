"""`NavPlan`: one navigation mission's parameters and the tables its b-threads read.

The path-planning b-thread's costs are the seed's f(n) = g(n) + h(n): for a move c → n, the step cost
plus the planner's exact cost-to-go h from n to the target (a Dijkstra search backwards from the target
over the *known* map, which A* with the admissible octile heuristic agrees with). With `NavOptions.timing`
the cost-to-go is over space and time instead (`NavPlan.space_time`): the patrols' schedules fix where
each one is in every round, so a backward pass over the rounds gives V(t, n), the least cost from cell n
at round t to landing at the target, and a move costs g + V(t + 1, n). Tables are computed once per
(target, known obstacles, trap) and shared by every replay of the compiler.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from bpverify import Event, EventSet, Memo, Sync, sync
from bpverify.errors import InvalidArgument

from .events import (
    BATTERY_LOW,
    COMMANDS,
    HOVERS,
    MOVES,
    TAKEOFF,
    TICK,
    box,
    hover,
    land,
    move,
    operator,
    seen,
    steps_of,
)
from .planner import astar, neighbors
from .worlds import Grid, World, moves

__all__ = ["ENDINGS", "NavOptions", "NavPlan"]

Cell = tuple[int, ...]

HOVER_COST = 1.5  # hovering costs more than a straight move: waiting is a last resort
DETOUR_LAND_COST = 1000.0  # landing away from the target: only when nothing else is enabled
HOLD_MOVE_COST = 100.0  # moving while holding: only when hovering is blocked
WAIT_COST = 1.0  # space-time planner: a round of hovering costs what a straight move does (a round of flight)
LATE_COST = 500.0  # space-time planner: not landed at the target by the horizon (below DETOUR_LAND_COST)
ROAM_COST = 100.0  # space-time planner: an action sweeping a roamer's region (any way around is cheaper)


ENDINGS = {  # the endings a mission may accept besides landing at the goal (`NavOptions.accept`)
    "home-on-battery": "landing at home once the battery sent the UAV home",
    "home-on-operator": "landing at home once the operator ordered it home",
    "anywhere-on-operator": "landing anywhere once the operator ordered \"land now\"",
}


@dataclass(frozen=True)
class NavOptions:
    """What a navigation model contains and its parameters (the ablations of the seed's Table 1 too)."""

    obstacles: bool = True  # dynamic obstacles (patrols and roamers of the world)
    safety: bool = True  # the b-threads that keep the UAV out of cells obstacles may occupy
    avoidance: bool = True  # the potential-field costs U(n)
    operator: bool = False  # operator commands (hold, return home, land now) at any moment
    hidden: tuple[Cell, ...] = ()  # static obstacles unknown until the lidar sees them
    lidar_range: int = 1  # cells (Chebyshev) within which the lidar sees a hidden obstacle
    battery: int | None = None  # rounds of flight; None: enough for the mission plus the way home
    battery_margin: int = 6  # rounds kept, beyond the longest way home, when the return starts
    replan: bool = True  # detect local minima of the field and replan around them (one replan; timing subsumes it)
    timing: bool = False  # plan over space and time: the patrols' schedules in the cost-to-go (`NavPlan.space_time`)
    stall_rounds: int = 3  # deflected rounds in a row that count as a local minimum (`NavPlan.watch`)
    accept: tuple[str, ...] = ()  # endings besides landing at the goal the mission accepts (`ENDINGS`)
    hold_rounds: int = 2  # rounds a "hold" command hovers
    influence: float = 2.5  # potential field: radius of influence rho, in cells
    uav_radius: float = 0.3  # potential field: the UAV body's radius, in cells (r = uav_radius + field_margin)
    field_margin: float = 0.5  # cells added to the body: an obstacle cell's half-width (D is to its centre)
    repulsion: float = 4.0  # eta in U = eta * (1/d - 1/rho)^2
    lookahead: int = 2  # rounds of obstacle motion the keep-clear b-threads stay out of (1 or 2)
    period: float = 2.0  # s: the control period the patrols' schedules are computed for (the preflight holds it)
    body_radius: float = 0.25  # m reserved for an obstacle's body and the perception's error (the schedules' radius)
    min_height: int = 1  # 3D worlds: lowest flight level outside take-off and landing
    fence: tuple[Cell, Cell] | None = None  # geofence: the lowest and highest corner of the allowed box
    corridor: int | None = None  # fly only within this Chebyshev distance of the global A* route; None: anywhere
    battery_slack: int | None = None  # rounds beyond the way to the goal and home; None: twice the way to the goal
    battery_bug: bool = False  # planted bug: the landing reserve rule off by one

    def __post_init__(self):
        unknown = sorted(set(self.accept) - set(ENDINGS))
        if unknown:
            raise ValueError(f"NavOptions.accept: unknown ending(s) {', '.join(unknown)}; the endings are "
                             f"{', '.join(ENDINGS)}")
        if self.timing and self.operator:
            raise ValueError("NavOptions.timing plans over space and time for the goal and the way home: it does "
                             "not combine with operator commands")
        if self.uav_radius < 0 or self.field_margin < 0:
            raise ValueError(f"NavOptions: uav_radius={self.uav_radius!r} and field_margin={self.field_margin!r} "
                             f"must be >= 0 (cells)")

    @property
    def critical_radius(self) -> float:
        """r in the critical angle sin(xi) = r / D of a static obstacle: the UAV body's radius plus the field's
        margin, in cells (a moving one adds the radius reserved for its body: `NavPlan.moving_radius`)."""
        return self.uav_radius + self.field_margin


@dataclass(eq=False)
class NavPlan:
    """A world and options, with the planner's tables (compiled b-threads read them, never change them)."""

    world: World
    options: NavOptions = field(default_factory=NavOptions)

    def __post_init__(self):
        self._dist = Memo()  # memo tables of pure functions: the compiler does not watch them (bpverify.Memo)
        self._syncs = Memo()
        self._views = Memo()
        self._steps = Memo()
        self._timing = Memo()
        if self.world.grid.dims == 3:
            self.flight_start = self.world.start[:2] + (max(self.world.start[2], self.options.min_height),)
        else:
            self.flight_start = self.world.start
        self.corridor  # noqa: B018 -- plan the global route now: the planner's grid cache fills before compiling
        # the routes as the model sees them, made now: b-threads that keep them share them as the plan's constants
        patrols = zip(self.world.patrols, self.world.speeds, strict=False)  # the roamers' speeds follow
        self._routes = tuple([("patrol", self.schedule(r, v)) for r, v in patrols] +
                             [("roam", r) for r in self.world.roamers]) if self.options.obstacles else ()

    # -- the map ------------------------------------------------------------------------------------
    @cached_property
    def hidden(self) -> frozenset[Cell]:
        return frozenset(map(tuple, self.options.hidden))

    def flyable(self, c: Cell) -> bool:
        """Inside the map, the geofence and the route corridor, and (3D) at or above the minimum flight height."""
        g = self.world.grid
        return (g.in_bounds(c) and self.in_fence(c) and self.in_corridor(c)
                and (g.dims == 2 or c[2] >= self.options.min_height))

    @cached_property
    def route(self) -> tuple[Cell, ...]:
        """The global A* route from the start to the goal over the whole map as known at take-off."""
        path = astar(self._view(self.hidden), self.flight_start, self.flight_goal)
        if path is None:
            raise InvalidArgument(f"no route from {self.flight_start} to {self.flight_goal} in {self.world.grid.name}")
        return path.cells

    @cached_property
    def corridor(self) -> frozenset[Cell] | None:
        """The cells within Chebyshev distance `NavOptions.corridor` of `route` (None: no corridor)."""
        w = self.options.corridor
        if w is None:
            return None
        cells = frozenset(n for c in self.route for n in self._near(c, w) if self.world.grid.in_bounds(n))
        if self.flight_home not in cells:
            raise InvalidArgument(f"home {self.flight_home} lies outside the corridor of width {w}")
        return cells

    def in_corridor(self, c: Cell) -> bool:
        return self.corridor is None or c in self.corridor

    def steps(self, c: Cell, known: frozenset[Cell], trap: frozenset[Cell]) -> tuple[tuple[Cell, float], ...]:
        """Legal moves from c on the known map: hidden obstacles not in `known` look free, `trap` blocked."""
        key = (c, known, trap & self._trap_reach(c))  # only trap cells next to c change c's moves
        hit = self._steps.get(key)
        if hit is None:
            hit = self._steps[key] = tuple((n, cost) for n, cost in neighbors(self._view(self.hidden - known), c, trap)
                                           if self.flyable(n))
        return hit

    def edges(self, c: Cell, known: frozenset[Cell], trap: frozenset[Cell]
              ) -> tuple[tuple[Cell, float, float, float], ...]:
        """The legal moves from c (`steps`) with the planner's weights: (n, step, step + U(c -> n), step + U(n -> c)),
        U the static field of the obstacles the UAV knows (`static_field`; none without `avoidance`)."""
        key = ("edges", c, known, trap & self._trap_reach(c))
        hit = self._steps.get(key)
        if hit is None:
            if self.options.avoidance:
                hit = tuple((n, step, step + self.static_field(c, n, known), step + self.static_field(n, c, known))
                            for n, step in self.steps(c, known, trap))
            else:
                hit = tuple((n, step, step, step) for n, step in self.steps(c, known, trap))
            self._steps[key] = hit
        return hit

    def _trap_reach(self, c: Cell) -> frozenset[Cell]:
        """The cells whose blocking can change the moves from c: c and its neighbours."""
        return self.around(c)

    def _view(self, unknown: frozenset[Cell]) -> Grid:
        """The grid as the UAV knows it: the `unknown` occupied cells look free."""
        if not unknown:
            return self.world.grid
        if unknown not in self._views:
            occ = self.world.grid.occupied.copy()
            for u in unknown:
                occ[u] = False
            self._views[unknown] = Grid(occ, self.world.grid.cell_size, self.world.grid.name)
        return self._views[unknown]

    def distances(self, target: Cell, known: frozenset[Cell], trap: frozenset[Cell] = frozenset()) -> dict:
        """Exact cost-to-go to `target` over the known map: the least sum of the weights step + U of the moves
        there (`edges`; a backward Dijkstra, each move n -> c weighed from n)."""
        return self._dijkstra(target, known, trap, 3)

    def reach_costs(self, source: Cell, known: frozenset[Cell]) -> dict:
        """The least cost from `source` to every cell over the known map (`distances` the other way round)."""
        return self._dijkstra(source, known, frozenset(), 2)

    def _dijkstra(self, root: Cell, known: frozenset[Cell], trap: frozenset[Cell], weight: int) -> dict:
        """Dijkstra from `root` over the legal moves, each weighed by its `edges` entry at index `weight`: 3
        (the move into the popped cell) gives costs to `root`, 2 (the move out of it) costs from it."""
        key = (root, known, trap, weight)
        if key not in self._dist:
            dist = {root: 0.0}
            heap = [(0.0, root)]
            while heap:
                d, c = heapq.heappop(heap)
                if d > dist[c]:
                    continue
                for edge in self.edges(c, known, trap):
                    n, nd = edge[0], d + edge[weight]
                    if nd < dist.get(n, math.inf) - 1e-12:
                        dist[n] = nd
                        heapq.heappush(heap, (nd, n))
            self._dist[key] = dist
        return self._dist[key]

    def trap_cells(self, cell: Cell, target: Cell | None, known: frozenset[Cell]) -> frozenset[Cell]:
        """The cells a local minimum at `cell` blocks for the replan: every cell of a least-cost route from
        `cell` to `target` within the field's reach (Chebyshev ``ceil(influence)``), the target excepted."""
        if target is None:
            return frozenset()
        to_target, from_cell = self.distances(target, known), self.reach_costs(cell, known)
        here, reach = to_target.get(cell, math.inf), math.ceil(self.options.influence)
        return frozenset(n for n in self._near(cell, reach)
                         if n not in (cell, target) and n in to_target and n in from_cell
                         and abs(from_cell[n] + to_target[n] - here) < 1e-9)

    @cached_property
    def rounds_home(self) -> int:
        """The most moves the way home can take from any cell the UAV can reach (all hidden cells known)."""
        return self._hops(self.world.home if self.world.grid.dims == 2 else self.flight_home, self.hidden)

    @cached_property
    def flight_home(self) -> Cell:
        h = self.world.home
        return h if len(h) == 2 else h[:2] + (max(h[2], self.options.min_height),)

    @cached_property
    def flight_goal(self) -> Cell:
        g = self.world.goal
        return g if len(g) == 2 else g[:2] + (max(g[2], self.options.min_height),)

    def _hops(self, target: Cell, known: frozenset[Cell]) -> int:
        """Moves on the longest least-cost route to `target` over the map known as `known` (`distances`)."""
        dist = self.distances(target, known)
        hops = {}
        for c in sorted(dist, key=dist.get):
            best = [hops[n] + 1 for n, _, out, _ in self.edges(c, known, frozenset())
                    if n in hops and abs(dist[n] + out - dist[c]) < 1e-9]
            hops[c] = min(best) if best else 0
        return max(hops.values())

    @cached_property
    def battery(self) -> int:
        if self.options.battery is not None:
            return self.options.battery
        way = self._hops(self.flight_goal, frozenset()) + 1
        slack = 2 * way if self.options.battery_slack is None else self.options.battery_slack
        return way + slack + self.low_threshold

    @cached_property
    def low_threshold(self) -> int:
        """Rounds left when the battery b-thread sends the UAV home: the way home plus a margin."""
        return self.rounds_home + self.options.battery_margin

    # -- the navigation b-thread's sync statements --------------------------------------------------
    def nav_sync(self, cell: Cell, target: Cell | None, known: frozenset[Cell], trap: frozenset[Cell],
                 holding: bool) -> Sync:
        """What the navigator requests at `cell`: every action of `nav_costs`, with those costs; it waits
        for `nav_waits`."""
        key = (cell, target, known, trap, holding)
        s = self._syncs.get(key)
        if s is None:
            cost = self.nav_costs(cell, target, known, trap, holding)
            s = self._syncs[key] = sync(request=list(cost), wait_for=self.nav_waits, cost=cost)
        return s

    def action_costs(self, cell: Cell, target: Cell | None, known: frozenset[Cell], trap: frozenset[Cell],
                     holding: bool, round_: int) -> dict[Event, float]:
        """The planner's cost of every UAV action at `cell` in round `round_` (take-off is round 0): the
        navigator's `nav_costs`, plus — with the space-time planner (`timing`) — `timing_costs`. The
        b-threads' costs add up to these (with the potential field's), and the conventional navigator uses them."""
        cost = self.nav_costs(cell, target, known, trap, holding)
        if self.timing:
            extra = self.timing_costs(round_, target, known)
            cost = {ev: c + extra.get(ev, 0.0) for ev, c in cost.items()}
        return cost

    def nav_costs(self, cell: Cell, target: Cell | None, known: frozenset[Cell], trap: frozenset[Cell],
                  holding: bool) -> dict[Event, float]:
        """The navigator's cost of every UAV action at `cell`: a move c -> n costs step(c, n) + U(c -> n) + h(n)
        (U the static field, `static_field`; h the cost-to-go over those weights, `distances`); hovering
        HOVER_COST + h(c); landing at the target 0, anywhere else DETOUR_LAND_COST (a fail-safe). `target`
        None means "land now"; `trap` cells are blocked (a replan out of a local minimum). With the space-time
        planner (`timing`) moves and hovers cost 0 here: their costs are `timing_costs`."""
        cost: dict[Event, float] = {}
        if target is None:
            h = {cell: 0.0}
        else:
            h = self.distances(target, known, trap - {cell})
            if cell not in h:  # the trap cuts the UAV off the target: plan without it
                h = self.distances(target, known)
        here, timed = h.get(cell, math.inf), self.timing
        for n, _, out, _ in self.edges(cell, known, trap - {cell}):
            if n in h:
                cost[move(cell, n)] = 0.0 if timed else (HOLD_MOVE_COST if holding or target is None else 0.0) + \
                    out + h[n]
        base = 0.0 if math.isinf(here) or timed else here
        cost[hover(cell)] = (0.0 if holding or timed else HOVER_COST) + base
        cost[land(cell)] = 0.0 if target is None or cell == target and not holding else DETOUR_LAND_COST
        return cost

    # -- local minima of the field ---------------------------------------------------------------------
    @cached_property
    def replanning(self) -> bool:
        """Whether the navigator watches for local minima and replans out of them: `NavOptions.replan`, unless
        the space-time planner plans (`timing` subsumes it: the patrols' fields and blocks are in its
        cost-to-go, so waiting for a patrol is planned, and the action taken minimises that cost-to-go)."""
        return self.options.replan and not self.timing

    @cached_property
    def drones(self) -> tuple[int, ...]:
        """The dynamic obstacles that can hold the UAV for good: hovering drones (patrols whose schedule has one
        cell). A patrol that flies a route moves on, and with it its field and its blocks, so waiting for it
        ends by its schedule; a roamer moves as the environment chooses (every walk is checked)."""
        return tuple(k for k, (kind, cells) in enumerate(self._routes) if kind == "patrol" and len(set(cells)) == 1)

    def held(self, target: Cell, known: frozenset[Cell]) -> frozenset[Cell]:
        """The cells where a hovering drone holds the UAV: where the action the priority strategy takes — the
        least of the navigator's costs plus the drones' fields, among the actions their keep-clear b-threads do
        not block (ties to the smallest event string) — does not descend the cost-to-go to `target` (a hover,
        or a move to a cell no nearer). Only cells whose actions a drone repels or blocks can be held; the
        static field is in the planner's own costs, so it holds the UAV nowhere."""
        key = ("held", target, known)
        hit = self._syncs.get(key)
        if hit is None:
            extra: dict[Event, float] = {}
            blocked: set[Event] = set()
            for k in self.drones:
                for ev, u in (self.field_costs(self._routes[k][1][0]) if self.options.avoidance else {}).items():
                    extra[ev] = extra.get(ev, 0.0) + u
                blocked |= self.blocked_by(k, 0) if self.options.safety else frozenset()
            h = self.distances(target, known)
            out = set()
            drones = {self._routes[k][1][0] for k in self.drones}
            for c in {ev.data[0] for ev in (*extra, *blocked) if ev.name in ("move", "hover")} & h.keys() - drones:
                cost = self.nav_costs(c, target, known, frozenset(), False)
                taken = min(((v + extra.get(ev, 0.0), str(ev), ev) for ev, v in cost.items() if ev not in blocked),
                            default=None)
                if taken is not None and not self._descends(c, taken[2], h):
                    out.add(c)
            hit = self._syncs[key] = frozenset(out)
        return hit

    def _descends(self, cell: Cell, action: Event, h: dict) -> bool:
        """Whether `action` at `cell` ends the mission at its target or moves to a cell nearer to it by `h`."""
        if action.name == "land":
            return h.get(cell) == 0.0
        return action.name == "move" and h.get(action.data[1], math.inf) < h[cell] - 1e-9

    def watch(self, stall: int, cell: Cell, target: Cell, known: frozenset[Cell], action: Event) -> int:
        """The stall count after the UAV took `action` (a move or hover) at `cell`: 2 more when a drone held it
        there (`held`) and it did not descend the cost-to-go, else 1 less, down to 0. `stall_limit` is a local
        minimum: `stall_rounds` held rounds in a row, or more with other rounds between, each worth half one."""
        if cell in self.held(target, known) and not self._descends(cell, action, self.distances(target, known)):
            return stall + 2
        return max(0, stall - 1)

    @cached_property
    def stall_limit(self) -> int:
        """The stall count (`watch`) at which the navigator replans."""
        return 2 * self.options.stall_rounds

    # -- the space-time planner ------------------------------------------------------------------------
    @cached_property
    def timing(self) -> bool:
        """Whether the space-time planner plans: `NavOptions.timing`, with dynamic obstacles and the avoidance
        b-threads in the model (without them the planner is the seed's g + h alone, as its ablations ask)."""
        return self.options.timing and self.options.avoidance and bool(self._routes)

    def horizon(self, target: Cell) -> int:
        """The first round in which the UAV can no longer land at `target`: at the goal, the round the battery
        sends it home; at home, the round its battery is empty."""
        return self.battery - (self.low_threshold if target == self.flight_goal else 0)

    def timing_costs(self, round_: int, target: Cell, known: frozenset[Cell]) -> dict[Event, float]:
        """The space-time cost of every move and hover on the known map in round `round_`: its own cost (a
        move's weight step + U of the static field, a hover WAIT_COST, ROAM_COST more if it sweeps a roamer's
        region) plus the cost-to-go
        V(round_ + 1, n) from the cell n it ends in (`space_time`; from the horizon on, the horizon's)."""
        key = ("costs", round_, target, known)
        hit = self._timing.get(key)
        if hit is None:
            events, _, end, own, values = self.space_time(target, known)
            row = values[min(round_ + 1, len(values) - 1)]
            hit = self._timing[key] = dict(zip(events, (own + row[end]).tolist(), strict=True))
        return hit

    def timing_sync(self, round_: int, target: Cell, known: frozenset[Cell]) -> Sync:
        """The space-time planner b-thread's wait for the next round, the target and the lidar, with the
        round's `timing_costs`."""
        key = ("sync", round_, target, known)
        hit = self._timing.get(key)
        if hit is None:
            hit = self._timing[key] = sync(wait_for=(TICK, BATTERY_LOW, *(seen(c) for c in sorted(self.hidden))),
                                           cost=self.timing_costs(round_, target, known))
        return hit

    def space_time(self, target: Cell, known: frozenset[Cell]) -> tuple:
        """The space-time cost-to-go to landing at `target` over the known map, by a backward pass over the
        rounds: (events, start cell index, end cell index, own cost per event, V) with V[t, i] the least cost
        from cell i (of the cells that reach `target`, sorted) at the start of round t.

        In round t every patrol k is at position t mod len(schedule k), so the actions its keep-clear b-thread
        blocks (`blocked_by`) and its potential field (`field_costs`) are known: V(t, c) is the least, over the
        actions from c not blocked in round t, of own cost (the static field's included, `edges`) + U + V(t + 1,
        end), or 0 for landing at `target`.
        It is at most LATE_COST + h(c), which is also its value at the horizon (`horizon`): reaching the
        target in time is worth any wait or detour, but a cell without a way in time still has a cost-to-go.
        Roamers move nondeterministically: their fields are not planned, and their regions cost ROAM_COST."""
        key = ("table", target, known)
        hit = self._timing.get(key)
        if hit is not None:
            return hit
        h = self.distances(target, known)
        cells = sorted(h)
        index = {c: i for i, c in enumerate(cells)}
        roam = self._roam_actions
        events, start, end, own = [], [], [], []
        for c in cells:
            for n, out in [*((n, out) for n, _, out, _ in self.edges(c, known, frozenset()) if n in index), (c, None)]:
                ev = move(c, n) if out is not None else hover(c)
                events.append(ev)
                start.append(index[c])
                end.append(index[n])
                own.append((WAIT_COST if out is None else out) + (ROAM_COST if ev.data in roam else 0.0))
        where = {ev.data: i for i, ev in enumerate(events)}  # by data: a move's has two cells, a hover's one
        start_a, end_a, own_a = np.array(start), np.array(end), np.array(own)
        cap = LATE_COST + np.array([h[c] for c in cells])
        terms = {}  # (patrol, position): (indices it blocks, indices of its field, the field's values)
        for k, (kind, schedule) in enumerate(self._routes):
            for pos in range(len(schedule)) if kind == "patrol" else ():
                blocked = self.blocked_by(k, pos) if self.options.safety else ()
                hits = [(i, u) for ev, u in self.field_costs(schedule[pos]).items()  # timing has the field on
                        if (i := where.get(ev.data)) is not None]
                stops = [i for ev in blocked if (i := where.get(ev.data)) is not None]
                terms[k, pos] = (np.array(stops, dtype=np.intp), np.array([i for i, _ in hits], dtype=np.intp),
                                 np.array([u for _, u in hits]))
        horizon = max(1, self.horizon(target))
        values = np.empty((horizon + 1, len(cells)))
        values[horizon] = cap
        for t in range(horizon - 1, -1, -1):
            q = own_a + values[t + 1][end_a]
            for k, (kind, schedule) in enumerate(self._routes):
                if kind == "patrol":
                    _, at, u = terms[k, t % len(schedule)]
                    q[at] += u
            for k, (kind, schedule) in enumerate(self._routes):
                if kind == "patrol":
                    q[terms[k, t % len(schedule)][0]] = math.inf
            best = cap.copy()
            best[index[target]] = 0.0
            np.minimum.at(best, start_a, q)
            values[t] = best
        hit = self._timing[key] = (tuple(events), start_a, end_a, own_a, values)
        return hit

    @cached_property
    def _roam_actions(self) -> frozenset[tuple]:
        """The data of the moves and hovers that sweep a cell of some roamer's region: all its keep-clear
        b-thread may block."""
        return frozenset(ev.data for k, (kind, _) in enumerate(self._routes) if kind == "roam"
                         for ev in self.moves_touching(self.zone(k)))

    @cached_property
    def nav_waits(self) -> tuple[Event, ...]:
        """Events the navigator reacts to besides its own requests."""
        out = [BATTERY_LOW] + [seen(c) for c in sorted(self.hidden)]
        if self.options.operator:
            out += [operator(c) for c in COMMANDS]
        return tuple(out)

    # -- obstacles -------------------------------------------------------------------------------------
    def obstacle_routes(self) -> list[tuple[str, tuple[Cell, ...]]]:
        """("patrol" | "roam", cells) per dynamic obstacle, in obstacle-index order, as the model sees them: a
        patrol's *schedule*, the cell it is reported in at the end of each round of one cycle (`schedule`)."""
        return list(self._routes)

    def schedule(self, route: tuple[Cell, ...], speed: float) -> tuple[Cell, ...]:
        """The cells a patrol flying its cyclic `route` at `speed` (m/s) is reported in at the end of each round
        of `NavOptions.period`, over one cycle of (route position, round) — as `settled_cell` reports a body
        of `NavOptions.body_radius` — a cell repeated where it stays a round. Its world keeps its speed: a
        period, radius or speed that differs at run time is refused by the preflight."""
        from bpverify.runtime.obstacles import MovingObstacle, settled_cell

        c, period = self.world.grid.cell_size, self.options.period
        body = MovingObstacle(route, speed=speed, radius=self.options.body_radius, cell_size=c, cyclic=len(route) > 1)
        lap = body.lap_time
        rounds = next((n for n in range(1, 100_001) if abs(n * period / lap - round(n * period / lap)) < 1e-9), None)
        if rounds is None:
            raise ValueError(f"patrol {route[0]}..: {speed} m/s over a {lap * speed:g} m route never repeats its "
                             f"phase within 100,000 periods of {period} s: use a speed that makes a lap a whole "
                             f"number of periods' worth")
        cells, here = [], route[0]
        for n in range(1, rounds + 1):
            here = settled_cell(here, body.position(n * period), body.radius, c)
            cells.append(here)
        return tuple(cells[-1:] + cells[:-1])  # from the start: the cycle ends where it began

    def next_position(self, k: int, pos: int) -> int:
        """The schedule index of patrol k a round after `pos`."""
        return (pos + 1) % len(self._routes[k][1])

    def obstacle_sweep(self, k: int, pos: int) -> frozenset[Cell]:
        """The cells patrol k's body may sweep in the round that starts at schedule position `pos`: its cell
        and the next different cell of its schedule (where a stay round may already take its front)."""
        key = ("sweep", k, pos)
        if key not in self._syncs:
            cells = self.obstacle_routes()[k][1]
            here = cells[pos]
            nxt = next((cells[(pos + i) % len(cells)] for i in range(1, len(cells) + 1)
                        if cells[(pos + i) % len(cells)] != here), here)
            self._syncs[key] = box(here, nxt)
        return self._syncs[key]

    def sweep_watch(self, k: int, pos: int) -> Sync:
        """Patrol k's collision monitor's wait in the round that starts at schedule position `pos`: the UAV
        actions that sweep a cell of its sweep (`obstacle_sweep`), and the round's tick."""
        key = ("watch", k, pos)
        if key not in self._syncs:
            cells = self.obstacle_sweep(k, pos)
            events = set(self.moves_touching(cells)) | ({TAKEOFF} if self.flight_start in cells else set())
            self._syncs[key] = sync(wait_for=sorted(events, key=str) + [TICK])
        return self._syncs[key]

    def obstacle_motion(self) -> list[tuple[str, tuple[Cell, ...], float]]:
        """("patrol" | "roam", the world's cells, speed in m/s) per dynamic obstacle: what the simulator flies."""
        if not self.options.obstacles:
            return []
        kinds = [("patrol", r) for r in self.world.patrols] + [("roam", r) for r in self.world.roamers]
        return [(kind, cells, speed) for (kind, cells), speed in zip(kinds, self.world.speeds, strict=True)]

    def roam_steps(self, region: tuple[Cell, ...], c: Cell) -> tuple[Cell, ...]:
        """Where a roaming obstacle in `region` can be after one step from c (staying included)."""
        inside = set(region)
        return tuple(sorted({c} | {n for n, _ in neighbors(self.world.grid, c) if n in inside}))

    def threat(self, here: Cell, nexts: tuple[Cell, ...]) -> frozenset[Cell]:
        """Cells an obstacle sweeps in a round that starts at `here` and ends at one of `nexts`."""
        return frozenset().union(*(box(here, n) for n in nexts))

    def moves_touching(self, cells: frozenset[Cell]) -> frozenset[Event]:
        """The UAV actions whose swept cells meet `cells` (moves, hovers; landing leaves the level)."""
        return frozenset().union(*map(self._touching, cells))

    def _touching(self, t: Cell) -> frozenset[Event]:
        """The UAV actions whose swept cells hold `t`."""
        key = ("touching", t)
        hit = self._syncs.get(key)
        if hit is None:
            out = {hover(t)}
            for c in filter(self.world.grid.passable, self._near(t, 1)):
                for n, _ in self.steps(c, frozenset(), frozenset()):
                    if all(a <= x <= b or b <= x <= a for x, a, b in zip(t, c, n, strict=True)):  # t in box(c, n)
                        out.add(move(c, n))
            hit = self._syncs[key] = frozenset(out)
        return hit

    def zone(self, k: int) -> frozenset[Cell]:
        """Every cell obstacle k can sweep in some round."""
        key = ("zone", k)
        if key not in self._syncs:
            kind, cells = self.obstacle_routes()[k]
            positions = range(len(cells)) if kind == "patrol" else cells
            self._syncs[key] = frozenset().union(*(self._threat_of(k, p) for p in positions))
        return self._syncs[key]

    def _threat_of(self, k: int, pos) -> frozenset[Cell]:
        """The cells obstacle k may sweep in the round that starts at `pos`."""
        kind, cells = self.obstacle_routes()[k]
        if kind == "patrol":
            return self.obstacle_sweep(k, pos)
        return self.threat(pos, self.roam_steps(cells, pos))

    def _next_positions(self, k: int, pos) -> tuple:
        kind, cells = self.obstacle_routes()[k]
        return ((pos + 1) % len(cells),) if kind == "patrol" else self.roam_steps(cells, pos)

    def blocked_by(self, k: int, pos) -> frozenset[Event]:
        """The UAV actions obstacle k's keep-clear b-thread blocks when the obstacle is at `pos` (a patrol's
        route index, a roamer's cell): those sweeping a cell the obstacle may sweep this round, and — with
        ``lookahead`` 2 — those ending in a cell it may sweep in the next round, so that the UAV is never
        where the obstacle can arrive before it can leave."""
        key = ("blocked", k, pos)
        if key not in self._syncs:
            threat = self._threat_of(k, pos)
            events = set(self.moves_touching(threat))
            if self.flight_start in threat:
                events.add(TAKEOFF)
            if self.options.lookahead >= 2:
                later = frozenset().union(*(self._threat_of(k, p) for p in self._next_positions(k, pos)))
                events |= self.actions_ending_in(later)
                if self.flight_start in later:
                    events.add(TAKEOFF)
            self._syncs[key] = frozenset(events)
        return self._syncs[key]

    def keep_clear_sync(self, k: int, pos) -> Sync:
        """Obstacle k's keep-clear b-thread at `pos`: it waits for the obstacle's step and blocks `blocked_by`."""
        key = ("keep", k, pos)
        if key not in self._syncs:
            self._syncs[key] = sync(wait_for=steps_of(k), block=self.blocked_by(k, pos))
        return self._syncs[key]

    def field_sync(self, k: int, o: Cell) -> Sync:
        """Obstacle k's potential-field b-thread with the obstacle at `o`: the costs `field_costs(o)`."""
        key = ("field-sync", k, o)
        if key not in self._syncs:
            self._syncs[key] = sync(wait_for=steps_of(k), cost=self.field_costs(o))
        return self._syncs[key]

    def actions_ending_in(self, cells: frozenset[Cell]) -> frozenset[Event]:
        """Moves into, and hovers at, any of `cells`."""
        out = set()
        for t in cells:
            out.add(hover(t))
            for c, _ in self.steps(t, frozenset(), frozenset()):
                out.add(move(c, t))
        return frozenset(out)

    @property
    def moving_radius(self) -> float:
        """r in the critical angle of a moving obstacle, in cells: `NavOptions.critical_radius` plus the radius
        reserved for the obstacle's body and the perception's error (`NavOptions.body_radius`, m)."""
        return self.options.critical_radius + self.options.body_radius / self.world.grid.cell_size

    def field_costs(self, o: Cell) -> dict[Event, float]:
        """The potential field U of a dynamic obstacle at `o`, on the UAV actions it affects: a move c -> n
        repelled by `o` (`field_kernel` with r = `moving_radius`) costs U; hovering at c within rho of `o` costs
        eta * (1/|o - c| - 1/rho)^2.
        """
        key = ("field", o)
        if key in self._syncs:
            return self._syncs[key]
        rho, eta, r = self.options.influence, self.options.repulsion, self.moving_radius
        out: dict[Event, float] = {}
        for c in (c for c in self._near(o, math.ceil(rho)) if self.world.grid.passable(c) and self.flyable(c)):
            delta = tuple(a - b for a, b in zip(o, c, strict=True))
            dist = math.hypot(*delta)
            if dist == 0 or dist >= rho:
                continue
            out[hover(c)] = eta * (1.0 / dist - 1.0 / rho) ** 2
            for n, _ in self.steps(c, frozenset(), frozenset()):
                if u := self.field_kernel(tuple(b - a for a, b in zip(c, n, strict=True)), r).get(delta):
                    out[move(c, n)] = u
        self._syncs[key] = out
        return out

    def field_kernel(self, d: Cell, r: float) -> dict[Cell, float]:
        """The field on a move by the offset `d`: U(c -> c + d) of an obstacle at c + delta, for every offset
        delta that repels the move (the rest give 0).

        An obstacle repels the move when the UAV at c is within the radius of influence rho of it (D = |delta|
        < rho), it lies inside the move's critical angle — the cone around d of half-angle xi with sin(xi) =
        r / D (`r`: the UAV's body radius plus a margin, `NavOptions.critical_radius` or `moving_radius`; xi =
        90 degrees once D <= r) — and the move ends within rho of it: U = eta * (1/|delta - d| - 1/rho)^2 (a
        distance below 0.25 counts as 0.25). The field is the seed's with D and d measured between cell centres,
        so it is a function of the offsets alone.
        """
        key = ("kernel", d, r)
        hit = self._syncs.get(key)
        if hit is None:
            opts = self.options
            rho, eta, step = opts.influence, opts.repulsion, math.hypot(*d)
            hit = {}
            for delta in self._near(tuple(0 for _ in d), math.ceil(rho)):
                dist, gap = math.hypot(*delta), math.dist(delta, d)
                if dist == 0 or dist >= rho or gap >= rho:
                    continue
                cos = sum(x * y for x, y in zip(d, delta, strict=True)) / (step * dist)
                if math.acos(max(-1.0, min(1.0, cos))) <= math.asin(min(1.0, r / dist)) + 1e-9:
                    hit[delta] = eta * (1.0 / max(gap, 0.25) - 1.0 / rho) ** 2
            self._syncs[key] = hit
        return hit

    def static_field(self, c: Cell, n: Cell, known: frozenset[Cell]) -> float:
        """The static field U(c -> n) on the move c -> n. The static obstacles the UAV knows — every occupied
        cell of the map but the hidden ones, and the hidden ones in `known` (the lidar found them) — are one
        obstacle, which repels as its nearest point does (Khatib's field): U is the largest `field_kernel`
        value of its cells, the one nearest n of those that repel the move. The walls' part is computed once
        per cell (`_wall_field`)."""
        d = tuple(b - a for a, b in zip(c, n, strict=True))
        u = float(self._wall_field[d][c])
        push = self.field_kernel(d, self.options.critical_radius)
        for h in known:
            u = max(u, push.get(tuple(a - b for a, b in zip(h, c, strict=True)), 0.0))
        return u

    @cached_property
    def _wall_field(self) -> dict[Cell, np.ndarray]:
        """Per move offset d, the field of the walls (the occupied cells but the hidden ones) on the move by d
        from every cell: the largest kernel value `field_kernel(d)` over the walls at its offsets."""
        grid = self.world.grid
        walls = grid.occupied.copy()
        for h in self.hidden:
            walls[h] = False
        pad = math.ceil(self.options.influence)
        padded = np.pad(walls, pad).astype(np.float64)
        out = {}
        for m in moves(grid.dims):
            field_d = np.zeros(grid.shape)
            for delta, u in self.field_kernel(m.delta, self.options.critical_radius).items():
                np.maximum(field_d, u * padded[tuple(slice(pad + x, pad + x + size)
                                                     for x, size in zip(delta, grid.shape, strict=True))], out=field_d)
            out[m.delta] = field_d
        return out

    def _near(self, t: Cell, r: int) -> list[Cell]:
        """Every coordinate within Chebyshev distance r of `t` (`t` included), inside the grid or not."""
        out = [()]
        for x in t:
            out = [c + (x + d,) for c in out for d in range(-r, r + 1)]
        return out

    def battery_sync(self, reserve: bool):
        """The battery's wait for the next tick; on the reserve it blocks every move and hover."""
        key = ("battery", reserve)
        if key not in self._syncs:
            self._syncs[key] = sync(wait_for=TICK, block=MOVES | HOVERS if reserve else ())
        return self._syncs[key]

    def actions_touching_zone(self, k: int) -> frozenset[Event]:
        """The UAV actions (take-off, moves, hovers, and landings in the zone) that sweep a cell of obstacle
        k's zone: the ones its collision monitor has to look at."""
        key = ("near", k)
        if key not in self._syncs:
            zone = self.zone(k)
            out = set(self.moves_touching(zone)) | {land(c) for c in zone}
            if self.flight_start in zone:
                out.add(TAKEOFF)
            self._syncs[key] = frozenset(out)
        return self._syncs[key]

    def in_fence(self, c: Cell) -> bool:
        fence = self.options.fence
        return fence is None or all(lo <= x <= hi for x, lo, hi in zip(c, fence[0], fence[1], strict=True))

    def departures(self, c: Cell) -> EventSet:
        """The UAV's moves out of `c` and its landing at `c`: what can follow at `c` (the navigator moves and
        lands only from its own cell)."""
        key = ("departures", c)
        if key not in self._syncs:
            self._syncs[key] = EventSet(lambda e: e.name in ("land", "move") and e.data[0] == c,
                                        f"departures-{c}")
        return self._syncs[key]

    def due_sightings(self, cell: Cell, found: frozenset[Cell]) -> list[Cell]:
        """Hidden obstacles not yet reported within lidar range of `cell` that the lidar can see from there:
        not walled off by the static cells between (every cell of their box but the two ends blocked, as a
        diagonal neighbour behind two blocked corners is)."""
        r = self.options.lidar_range
        occupied = self.world.grid.occupied
        return [h for h in sorted(self.hidden - found) if max(abs(a - b) for a, b in zip(h, cell, strict=True)) <= r
                and (len(between := box(cell, h) - {cell, h}) == 0 or not all(occupied[c] for c in between))]

    def around(self, t: Cell) -> frozenset[Cell]:
        """The cells within one step of `t` (Chebyshev distance 1), `t` included."""
        key = ("around", t)
        if key not in self._syncs:
            self._syncs[key] = frozenset(self._near(t, 1))
        return self._syncs[key]

