"""One model, checked: load, compile, explore (one pass per strategy), re-check the evidence, judge."""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .compiler import CompileReport
from .errors import BPError, CompileTimeout, KernelError
from .explorer import ENGINES, PROPERTIES, SYMBOLIC, Exploration, Settings
from .explorer.certificate import certificate as make_certificate
from .explorer.evidence import Facts, facts, vacuity
from .kernel import Kernel
from .limits import TimeLimit, Watchdog, deadline_after
from .models import _user_line, compile_model, json_source, load_model
from .program import CompiledProgram
from .reduce import minimise_program
from .symmetry import group_of

__all__ = ["CheckOptions", "CheckResult", "ENGINE_CHOICES", "check_model", "check_program", "engine_for",
           "passes_for", "run_passes"]

# --engine: each choice and the engines it runs; with more than one, they must agree (a disagreement is an
# internal error, never a verdict). A new engine in explorer.ENGINES is a choice of its own.
ENGINE_CHOICES = {**{name: (name,) for name in ENGINES}, "explicit": ("vector",), **{n: (n,) for n in SYMBOLIC},
                  "both": ("vector", "symbolic"), "ray": ("ray",)}


@dataclass(frozen=True)
class CheckOptions:
    """Everything `bpverify check` can be told, in one settings object."""

    strategy: str | None = None  # None: the model's declared STRATEGY decides
    properties: frozenset[str] = frozenset(PROPERTIES)
    max_states: int | None = None
    max_seconds: float | None = None
    max_memory: int | None = None
    fail_fast: bool = False
    engine: str = "explicit"  # a key of ENGINE_CHOICES
    max_bthread_states: int | None = None
    reduce: bool = False  # minimise each b-thread (bisimulation) before the product
    symmetry: bool = False  # explore one state per orbit of the model's declared symmetry
    progress: Any = field(default=None, compare=False)
    max_step_seconds: float | None = None  # None: the compiler's STEP_SECONDS
    compile_progress: Any = field(default=None, compare=False)  # (b-thread, local states, transitions)
    report: bool = False  # collect the compile report (b-threads replayed rather than resumed)
    address: str | None = None  # engine "ray": the cluster (None: a local Ray instance)
    workers: int | None = None  # engine "ray": how many workers (None: one per CPU of the cluster)
    vacuity: str = "warn"  # "error": anything never exercised fails the check
    certify: bool = False  # keep the evidence of a verified check (CheckResult.certificate)


@dataclass(frozen=True)
class CheckResult:
    """The frozen result of checking one model (the JSON result object of docs/SEMANTICS.md, plus details)."""

    model: str
    name: str | None
    params: dict
    verdict: str
    complete: bool
    states: int | None
    transitions: int | None
    seconds: float
    expected: bool | None
    message: str
    violations: tuple[dict, ...] = ()
    compile_seconds: float = 0.0
    passes: tuple[dict, ...] = ()
    warnings: tuple[str, ...] = ()
    program: CompiledProgram | None = field(default=None, compare=False, repr=False)
    compile_report: tuple[str, ...] = ()  # with CheckOptions.report; empty when the tables were cached
    cached: bool = False  # the tables came from the compile cache
    vacuity: dict | None = None  # what the exploration never exercised (explorer.evidence.vacuity)
    vacuity_error: bool = False  # --vacuity error and something was never exercised
    certificate: dict | None = field(default=None, compare=False, repr=False)  # with CheckOptions.certify
    bprogram: Any = field(default=None, compare=False, repr=False)  # a Python model's b-program (its plan flies)

    @property
    def passed(self) -> bool:
        if self.verdict in ("error", "incomplete") or self.vacuity_error:
            return False
        return self.expected if self.expected is not None else self.verdict == "verified"

    def to_json(self) -> dict:
        return {"model": self.model, "name": self.name, "params": self.params, "verdict": self.verdict,
                "complete": self.complete, "states": self.states, "transitions": self.transitions,
                "seconds": round(self.seconds, 6), "expected": self.expected, "message": self.message,
                "violations": list(self.violations), "compile_seconds": round(self.compile_seconds, 6),
                "passes": list(self.passes), "warnings": list(self.warnings), "vacuity": self.vacuity,
                "notes": [] if self.program is None else list(self.program.notes)}


def passes_for(program: CompiledProgram, options: CheckOptions) -> list[tuple[str, frozenset[str]]]:
    """(strategy, properties) per exploration: a declared priority strategy checks liveness apart."""
    props = options.properties
    strategy = options.strategy
    if strategy is None and program.strategy == "priority":
        out = []
        if props - {"liveness"}:
            out.append(("all", props - {"liveness"}))
        if "liveness" in props:
            out.append(("priority", frozenset({"liveness"})))
        return out
    return [(strategy or "all", props)]


def engine_for(name: str, options: CheckOptions) -> Callable[[CompiledProgram, Settings], Exploration]:
    """The exploration function of engine `name`: one of `ENGINES` or `SYMBOLIC`, or the Ray engine on
    `options.address` with `options.workers`."""
    if name == "ray":
        from .explorer import distributed

        return functools.partial(distributed.explore, address=options.address, n_workers=options.workers)
    return {**ENGINES, **SYMBOLIC}[name]


def check_program(program: CompiledProgram, options: CheckOptions,
                  symmetry: tuple = ()) -> tuple[list[Exploration], list[dict]]:
    """Explore `program` pass by pass; every counterexample is re-checked by the kernel before it is returned.
    With several engines (``--engine both``) the first one's explorations are returned.

    With `options.symmetry`, `symmetry` holds the model's generators (see `bpverify.symmetry`)."""
    runs, violations = run_passes(program, options, symmetry)
    return [r[0] for r in runs], violations


def run_passes(program: CompiledProgram, options: CheckOptions,
               symmetry: tuple = ()) -> tuple[list[list[Exploration]], list[dict]]:
    """`check_program` with every engine's exploration of each pass (they agreed)."""
    if options.engine not in ENGINE_CHOICES:
        raise BPError(f"--engine {options.engine!r}: choose from {sorted(ENGINE_CHOICES)}")
    names = ENGINE_CHOICES[options.engine]
    if options.reduce:
        program = minimise_program(program)
    group = None
    if options.symmetry:
        if not symmetry:
            raise BPError("--symmetry: the model declares no symmetry(**params)")
        if names != ("vector",):
            raise BPError("--symmetry: symmetry reduction is built into the vector engine")
        group = group_of(program, symmetry)
    kernel = Kernel(program)
    t0 = time.perf_counter()
    runs, violations = [], []
    for strategy, props in passes_for(program, options):
        pass_runs = []
        for name in names:
            left = None if options.max_seconds is None else max(0.0, options.max_seconds - (time.perf_counter() - t0))
            settings = Settings(strategy, props, options.max_states, left, options.max_memory, options.fail_fast,
                                options.progress, group, keep_states=group is None)
            pass_runs.append(engine_for(name, options)(program, settings))
        for ex in pass_runs:
            for v in ex.violations:
                kernel.recheck(v, strategy)
        _agree(pass_runs, strategy)
        runs.append(pass_runs)
        ex = pass_runs[0]
        for v in ex.violations:
            violations.append({"kind": v.kind, "trace": [program.events[e] for e in v.trace],
                               "message": v.message, "bthread": v.bthread, "cycle_start": v.cycle_start,
                               "strategy": strategy})
        if (options.fail_fast and ex.violations) or not all(r.complete for r in pass_runs):
            break
    return runs, violations


class Disagreement(BPError):
    """Two engines gave different results for one pass: an internal error."""


def _agree(runs: list[Exploration], strategy: str) -> None:
    """Raise Disagreement unless the engines found the same kinds and, for deadlock, assertion and hot terminal
    states, the same traces (hot cycles: each engine's own, re-checked by the kernel). Only complete passes
    are compared (fail-fast passes: the first kinds found)."""
    done = [r for r in runs if r.complete or r.stop.name == "FAIL_FAST"]
    for a, b in zip(done, done[1:], strict=False):
        va = {v.kind: v for v in a.violations}
        vb = {v.kind: v for v in b.violations}
        if a.stop != b.stop or set(va) != set(vb):
            raise Disagreement(f"the {a.engine} and {b.engine} engines disagree under strategy {strategy}: "
                               f"{sorted(va) or 'verified'} ({a.stop.name.lower()}) vs {sorted(vb) or 'verified'} "
                               f"({b.stop.name.lower()})")
        for kind, v in va.items():
            w = vb[kind]
            if kind != "hot-cycle" and (v.trace, v.message, v.bthread) != (w.trace, w.message, w.bthread):
                raise Disagreement(f"the {a.engine} and {b.engine} engines give different {kind} counterexamples "
                                   f"under strategy {strategy}: {len(v.trace)} vs {len(w.trace)} events")


def env_block_warnings(program: CompiledProgram) -> list[str]:
    """System b-threads that block events an environment b-thread requests: the proof then assumes the
    world waits for the system, which at run time it will not."""

    env_events: set[int] = set()
    for b in program.bthreads:
        if b.env:
            env_events |= set(map(int, b.events[b.request.any(axis=0)]))
    out = []
    for b in program.bthreads:
        if b.env:
            continue
        hit = sorted(set(map(int, b.events[b.block.any(axis=0)])) & env_events)
        if hit:
            shown = ", ".join(program.events[e] for e in hit[:3]) + (" ..." if len(hit) > 3 else "")
            out.append(f"system b-thread {b.name} blocks environment event(s) {shown}: the proof assumes the "
                       "world waits for it, which at run time it will not")
    return out


def _judge(expect: Any, verdict: str, kinds: set[str], options: CheckOptions) -> bool | None:
    if expect is None:
        return None
    if verdict in ("error", "incomplete"):
        return False
    if expect == "verified":
        return verdict == "verified"
    checked = {k for p in options.properties for k in PROPERTIES[p]}
    wanted = set(expect) & checked
    if options.fail_fast:
        return kinds <= wanted and bool(kinds) == bool(wanted)
    return kinds == wanted


GRACE = 0.5  # seconds past --max-seconds before the watchdog stops an exploration that did not stop itself


def _load(path: Path, params: dict, options: CheckOptions, deadline: float | None,
          phase: list[str]) -> tuple[CompiledProgram, Any, dict, tuple[str, ...], bool, str, Any]:
    """Load and compile (through the compile cache): (program, declarations, parameters used, compile report,
    whether the tables were cached, the source key of a certificate, the b-program of a Python model)."""
    if path.suffix == ".json":
        program, decl, used = load_model(path, params)
        return program, decl, used, (), False, json_source(path), None
    extra: dict[str, Any] = {"deadline": deadline}
    if options.max_bthread_states is not None:
        extra["max_bthread_states"] = options.max_bthread_states
    if options.max_step_seconds is not None:
        extra["step_seconds"] = options.max_step_seconds
    if options.compile_progress is not None:
        extra["progress"] = options.compile_progress
    report = CompileReport() if options.report else None
    if report is not None:
        extra["report"] = report
    m = compile_model(path, params, phase=phase.append, **extra)
    return m.program, m.decl, m.used, tuple(report or ()), m.cached, m.source, m.bprogram


def _stopped(path: Path, options: CheckOptions, phase: str, exc: BaseException | None = None) -> str:
    """The message of a check stopped at --max-seconds while loading, naming the file (and line)."""
    where = str(path)
    if exc is not None and phase in ("importing", "model()"):
        line = _user_line(exc, path)
        where += "" if line == "?" else f":{line}"
    doing = {"importing": "importing the model", "model()": "calling model()",
             "loading": "loading the model"}.get(phase, "compiling")
    return f"{where}: stopped at --max-seconds={options.max_seconds:g} while {doing}"


def check_model(path: Path, params: dict, options: CheckOptions) -> CheckResult:
    """Check one model file; every problem becomes a result with a message, never an exception: an
    unexpected exception inside bpverify is an error result that says so (exit code 2, no traceback)."""
    t0 = time.perf_counter()
    try:
        return _check_model(path, params, options)
    except Exception as exc:  # noqa: BLE001 - a bug of ours must not pass for a verdict, nor end the run
        return CheckResult(str(path), None, params, "error", False, None, None, time.perf_counter() - t0, None,
                           f"internal error: {type(exc).__name__}: {exc} (a bug in bpverify: please report it)")


def _check_model(path: Path, params: dict, options: CheckOptions) -> CheckResult:
    """`check_model` without its net for bpverify's own bugs.

    `options.max_seconds` covers importing, ``model()``, compiling and exploring: a limit met before the
    exploration gives verdict error, one met while exploring incomplete. A signal timer (bpverify.limits)
    holds it inside user code too; an exploration that does not stop itself is stopped `GRACE` s later."""
    t0 = time.perf_counter()
    model = str(path)
    deadline = deadline_after(options.max_seconds)

    def dog(at: float | None) -> contextlib.AbstractContextManager:
        return contextlib.nullcontext() if at is None else Watchdog(at)

    phase = ["loading"]
    program = None
    try:
        with dog(None if deadline is None else deadline + GRACE):
            try:
                with dog(deadline):
                    program, decl, used, report, cached, source, bprogram = _load(path, params, options, deadline,
                                                                                  phase)
            except TimeLimit as exc:
                return CheckResult(model, None, params, "error", False, None, None, time.perf_counter() - t0,
                                   None, _stopped(path, options, phase[-1], exc))
            except BPError as exc:
                message = _stopped(path, options, phase[-1]) if isinstance(exc, CompileTimeout) else str(exc)
                return CheckResult(model, None, params, "error", False, None, None, time.perf_counter() - t0,
                                   None, message)
            explore = options if deadline is None else replace(options, max_seconds=max(0.0, deadline -
                                                                                        time.monotonic()))
            try:
                if options.certify and (options.reduce or options.symmetry):
                    raise BPError("--certify: a certificate is of the tables as compiled: drop --reduce and --symmetry")
                runs, violations = run_passes(program, explore, decl.symmetry)
                explorations = [r[0] for r in runs]
            except Disagreement as exc:
                return CheckResult(model, program.name, used, "error", False, None, None,
                                   time.perf_counter() - t0, None, f"internal error: {exc}", program=program)
            except KernelError as exc:
                return CheckResult(model, program.name, used, "error", False, None, None,
                                   time.perf_counter() - t0, None,
                                   f"internal error: the kernel rejected a counterexample: {exc}", program=program)
            except BPError as exc:
                return CheckResult(model, program.name, used, "error", False, None, None,
                                   time.perf_counter() - t0, None, str(exc), program=program)
    except TimeLimit as exc:  # the exploration overran its own limit by GRACE
        if program is None:  # (only if loading outlived its own watchdog)
            return CheckResult(model, None, params, "error", False, None, None, time.perf_counter() - t0, None,
                               _stopped(path, options, phase[-1], exc))
        return CheckResult(model, program.name, used, "incomplete", False, None, None, time.perf_counter() - t0,
                           None if decl.expect is None else False,
                           f"stopped at --max-seconds={options.max_seconds:g} while exploring", program=program,
                           compile_report=report, cached=cached)
    complete = all(ex.complete for r in runs for ex in r) and bool(explorations)
    if violations:
        verdict = "violation"
    elif not complete:
        verdict = "incomplete"
    else:
        verdict = "verified"
    stops = [ex.stop for r in runs for ex in r if not ex.complete]
    if stops:
        message = stops[0].value
    elif violations:
        message = ", ".join(sorted({v["kind"] for v in violations}))
    else:
        message = "no deadlock, assertion or liveness violation" if options.properties == set(PROPERTIES) \
            else "no violation of " + ", ".join(sorted(options.properties))
    kinds = {v["kind"] for v in violations}
    first = explorations[0] if explorations else None
    passes = tuple({"strategy": ex.strategy, "properties": sorted(ex.properties), "states": ex.states,
                    "transitions": ex.transitions, "depth": ex.depth, "seconds": round(ex.seconds, 6),
                    "engine": ex.engine, "stop": ex.stop.name.lower(), "peak_bytes": ex.peak_bytes,
                    "reduction": "+".join(name for name, on in (("bisimulation", options.reduce),
                                                                ("symmetry", options.symmetry)) if on) or None}
                   for ex in explorations)
    vac = _vacuity(program, runs, options)
    certificate = None
    if options.certify and verdict == "verified":
        compile_options = {} if options.max_bthread_states is None else {
            "max_bthread_states": options.max_bthread_states}
        certificate = make_certificate(model, used, source, program, options.engine, runs, compile_options)
    return CheckResult(model, program.name, used, verdict, complete,
                       first.states if first else 0, first.transitions if first else 0,
                       time.perf_counter() - t0, _judge(decl.expect, verdict, kinds, options), message,
                       tuple(violations), program.compile_seconds, passes, tuple(env_block_warnings(program)),
                       program, report, cached, vac, options.vacuity == "error" and bool(vac and vac["count"]),
                       certificate, bprogram)


def _vacuity(program: CompiledProgram, runs: list[list[Exploration]], options: CheckOptions) -> dict | None:
    """What the explicit explorations never exercised, over every pass (None: no explicit engine ran, or it
    explored orbits or a reduced program)."""
    if options.reduce or options.symmetry:
        return None
    merged = Facts()
    for r in runs:
        ex = next((e for e in r if e.reached is not None), None)
        if ex is None:
            return None
        merged.merge(facts(program, ex.reached, ex.strategy, ex.complete))
    return vacuity(program, merged)
