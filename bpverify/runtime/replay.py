"""``bpverify replay MODEL --trace REPORT.json``: a checker counterexample, flown or printed.

A navigation model's counterexample is flown in the simulator (`fly_trace`): the trace gives every event,
the system's (instead of the engine's choice) and the world's (instead of what the simulated world
reports), in the trace's order. A UAV action is commanded and flown for its control period, as ``run``
flies it; the events after it are stepped at the end of that period. The dynamic obstacles' bodies fly at
their speeds: a patrol along its route (its schedule is the trace's, `obstacle-schedule`), a roamer towards
the cell the trace reports it in at the end of each round. Where the body is not in the cell the trace
reports (the model lets an obstacle move faster than it flies), the log has a ``notice``. The continuous
monitors keep watching, and a failed b-thread (the trace's assertion) is an alarm: after the move that failed
is flown, the vehicle fails safe. The flight then ends as the counterexample does: a collision if the bodies
met, a fail-safe on the failed assertion or the deadlock after the trace, a landing for a hot terminal state,
``timeout`` when the trace ends in a state that goes on (a hot cycle's).

Any other model's counterexample is printed step by step (`trace_text`): each event with who requested it
and who blocked what (`Engine.attribution` of the state before), then every b-thread's state label.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bpverify.errors import BPError, ModelError

from ..graphs import read_trace
from ..models import compile_model, load_model, parse_params
from ..program import CompiledProgram
from .engine import Engine, State, bits
from .mission import Mission, MissionConfig, MissionResult, UnsafeParameters, _Flight, format_preflight, preflight
from .obstacles import along, arcs
from .world import UAV_ACTIONS, fmt_cell

__all__ = ["ReplayError", "add_command", "fly_trace", "replay_command", "trace_text"]


class ReplayError(BPError):
    """The trace cannot be replayed on this model."""


def _states(program: CompiledProgram, trace: Sequence[str], report: str) -> tuple[Engine, list[State]]:
    """The engine and the product states along `trace`, each event enabled; `ReplayError` naming the report."""
    engine = Engine(program)
    states = [engine.initial]
    for n, text in enumerate(trace, 1):
        e = engine.index(text)
        if e is None or not engine.enabled(states[-1]) >> e & 1:
            why = "is not an event of" if e is None else "is not enabled there in"
            raise ReplayError(f"--trace {report}: step {n}, {text}, {why} {program.name}: the report is of another "
                              "model or of other parameters")
        states.append(engine.step(states[-1], e))
    return engine, states


def trace_text(program: CompiledProgram, trace: Sequence[str], report: str = "the report") -> str:
    """The counterexample step by step: the event, who requested it and who blocked what in the state before,
    then every b-thread's state label after it."""
    engine, states = _states(program, trace, report)
    names = [b.name for b in program.bthreads]

    def labels(state: State) -> list[str]:
        return [f"    {n}: {label}" for n, label in engine.labels(state).items()]

    out = [f"{program.name}: {len(trace)} events", "  the initial state:", *labels(states[0])]
    for n, (text, before, after) in enumerate(zip(trace, states, states[1:], strict=False), 1):
        who = engine.attribution(before)
        req = who.get(text, {}).get("requested_by", [])
        out.append(f"  {n}. {text} — requested by {', '.join(req) or 'nobody'}")
        blocked = [f"{e} by {', '.join(w['blocked_by'])}" for e, w in who.items() if w["blocked_by"]]
        if blocked:
            out.append(f"     blocked: {'; '.join(blocked)}")
        out.extend(labels(after))
    last = states[-1]
    failed = engine.failed(last)
    if failed is not None:
        out.append(f"  at the end: {failed[0]} failed: {failed[1]}")
    elif not engine.enabled(last):
        hot = [names[i] for i, b in enumerate(program.bthreads) if b.hot[last[i]]]
        out.append(f"  at the end: nothing is enabled ({engine.describe(last)})" +
                   (f"; hot: {', '.join(hot)}" if hot else ""))
    return "\n".join(out)


class _Driven:
    """A roamer's body driven by the trace: from each `deviate` on, at its speed from where it is then through
    the centres of the cells `via` to the centre of the cell given, along straight lines."""

    def __init__(self, body):
        self.body, self.radius, self.speed = body, body.radius, body.speed
        self.legs: list[tuple[float, np.ndarray, np.ndarray]] = []  # (start, the points it flies through, arcs)

    def deviate(self, t: float, towards: Sequence[int], via: Sequence[Sequence[int]] = ()) -> None:
        points = np.array([self.position(t)] + [self.body._centre(c) for c in (*via, towards)])
        self.legs.append((t, points, arcs(points)))

    def position(self, t: float) -> np.ndarray:
        leg = next((g for g in reversed(self.legs) if g[0] <= t), None)
        if leg is None:
            return self.body.position(t)
        t0, points, arc = leg
        return along(points, arc, self.speed * (t - t0))


class _TraceFlight(_Flight):
    """`mission._Flight` with its events from a trace instead of the engine and the simulated world."""

    def __init__(self, mission: Mission, config: MissionConfig, trace: Sequence[str]):
        super().__init__(mission, config, None)
        self.trace = list(trace)
        for tr in self.tracks:
            if tr.kind == "roam":
                tr.body = _Driven(tr.body)

    def _drive(self, i: int) -> None:
        """Send each roamer towards the cell the trace reports it in at the end of the round of trace[i]."""
        t = self.port.time
        for text in self.trace[i + 1:]:
            ev = self.objects[self.engine.index(text)]
            if ev.name in UAV_ACTIONS:
                break
            if ev.name == "obstacle" and self.tracks[ev.data[0]].kind == "roam":
                self.tracks[ev.data[0]].deviate(t, tuple(ev.data[1]), straight=True)

    def _fly(self) -> tuple[str, str]:
        env = set(bits(self.engine.env_requested(self.state)))
        for i, text in enumerate(self.trace):
            e = self.engine.index(text)
            ev = self.objects[e]
            env = set(bits(self.engine.env_requested(self.state)))
            if e in env:  # the world's event, as the trace says
                if ev.name == "obstacle":
                    tr = self.tracks[ev.data[0]]
                    body = tr.settled(tr.position(self.port.time))
                    if body != tuple(ev.data[1]):
                        self._notice("trace", f"obstacle {tr.k}'s body is in {fmt_cell(body)}, the trace reports it "
                                              f"in {fmt_cell(ev.data[1])}")
                    tr.report(tuple(ev.data[1]))
                if not self._world_event(ev, self.port.time):
                    break
                continue
            self._step(e, ev, "system")
            if ev.name not in UAV_ACTIONS:
                self._other_system_event(ev)
                continue
            self._command(ev)
            if ev.name == "land":
                return self._land(ev)
            self._drive(i)
            if self._run(self.steps_per_period, watch=self.alarm is None):  # a failed move is flown too
                return "collision", self._collision_reason()
            if self.alarm is not None:
                break
        else:
            if self.engine.enabled(self.state):
                return "timeout", f"the counterexample's {len(self.trace)} events end here, in a state that goes on"
            self._stuck()
        return self._failsafe()

    def _notice(self, kind: str, message: str) -> None:
        t = self.port.time
        self.notices.append((t, kind, message))
        if self.log:
            self.log.write({"type": "notice", "t": round(t, 6), "kind": kind, "message": message})


def fly_trace(mission: Mission, trace: Sequence[str], config: MissionConfig | None = None,
              record: str | os.PathLike | None = None) -> MissionResult:
    """Fly the counterexample `trace` (event strings from the initial state) of `mission`'s model.

    Raises `ReplayError` when the trace is not one of the model's runs and `UnsafeParameters` when the
    refinement to the flight is not proved (as `fly`).
    """
    from .mission import FlightLog

    config = config or MissionConfig()
    _states(mission.program, trace, "the report")
    check = preflight(mission.plan, config)
    if not check.ok:
        raise UnsafeParameters(f"{mission.path}: refusing to fly, the model is not proved to refine the flight "
                               f"for these parameters\n{format_preflight(check)}")
    flight = _TraceFlight(mission, config, trace)
    flight.log = FlightLog(record) if record is not None else None
    try:
        return flight.run()
    finally:
        if flight.log is not None:
            flight.log.close()


def add_command(subparsers) -> None:
    """Register ``replay`` on the `subparsers` of ``bpverify``'s argument parser."""
    r = subparsers.add_parser(
        "replay", help="fly a counterexample of `bpverify check --format json` (navigation models) or print it "
                       "step by step",
        description="Replay a counterexample of REPORT.json (`bpverify check MODEL --format json`). A navigation "
                    "model's is flown in the simulator, every event the trace's, and DIR gets flight.jsonl (the "
                    "log), flight.html (`bpverify view`) and flight.png (with the 'plot' extra). Any other model's "
                    "is printed step by step with each b-thread's state and who requested and blocked each event. "
                    "Exit code: 0 replayed, 2 an error (a missing file, a report without that counterexample, a "
                    "trace of another model).")
    r.add_argument("model", help="the model the report is of")
    r.add_argument("--trace", required=True, metavar="REPORT.json", help="a `bpverify check --format json` report")
    r.add_argument("--violation", default="0", metavar="N|KIND",
                   help="which of the report's violations: its index from 0 (default 0) or the first of a kind")
    r.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter, as a JSON literal (repeatable): the report's")
    r.add_argument("-o", "--output", default="replay", metavar="DIR",
                   help="navigation models: the folder to write the flight into (default: replay)")
    r.add_argument("--seed", type=int, default=0, help="seeds the sensors and wind (default 0)")
    r.set_defaults(func=replay_command)


def replay_command(args: argparse.Namespace) -> int:
    """``bpverify replay``: 0 replayed, 2 an error (one line, no traceback)."""
    from nav_bthreads.plan import NavPlan

    from .commands import format_run_text

    path = Path(args.model)
    try:
        if not path.is_file():
            raise ModelError(f"{path}: no such model file")
        params = parse_params(args.param)
        trace = read_trace(Path(args.trace), path, args.violation)
        if path.suffix == ".py":
            model = compile_model(path, params)
            program, plan, used = model.program, model.bprogram.meta.get("plan"), model.used
        else:
            (program, _, used), plan = load_model(path, params), None
        if not isinstance(plan, NavPlan):
            print(trace_text(program, trace, args.trace))
            return 0
        out = Path(args.output)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ReplayError(f"-o {out}: {exc.strerror}") from None
        result = fly_trace(Mission(str(path), program, plan, used), trace, MissionConfig(seed=args.seed),
                           record=out / "flight.jsonl")
        from .view import write_view

        written = [out / "flight.jsonl", write_view(out / "flight.jsonl", out / "flight.html")]
        try:
            from .plot import plot_mission

            plot_mission(result, out / "flight.png")
            written.append(out / "flight.png")
        except BPError as exc:  # no matplotlib: the rest stands
            print(f"bpverify replay: no plot: {exc}", file=sys.stderr)
    except (BPError, OSError) as exc:
        text = str(exc) if isinstance(exc, BPError) else f"{exc.filename or ''}: {exc.strerror}"
        print(f"bpverify replay: {text}", file=sys.stderr)
        return 2
    print(format_run_text(result, program.name))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0
