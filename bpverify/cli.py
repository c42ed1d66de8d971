"""The command line: ``bpverify check | recheck | export | plan | run | experiment | view | replay``. Only this
module prints."""

from __future__ import annotations

import argparse
import contextlib
import json
import re
import sys
import time
from collections.abc import Callable
from pathlib import Path

from . import __version__
from .check import ENGINE_CHOICES, CheckOptions, CheckResult, check_model
from .errors import BPError
from .explorer import PROPERTIES
from .explorer.certificate import write_certificate
from .limits import STEP_SECONDS, TimeLimit, Watchdog, deadline_after
from .models import find_models, load_model, parse_params
from .report import format_json, format_junit, format_text
from .runtime import replay, view
from .runtime.commands import add_commands
from .runtime.monitor import record_verified
from .sarif import format_sarif

__all__ = ["main"]


class Progress:
    """A live progress line on stderr, shown once a model has taken a second and refreshed at most five times
    a second: the exploration's states, rate and depth (call it), or the compile's b-thread (`compiling`)."""

    def __init__(self, label: str, stream=sys.stderr):
        self.label = label
        self.stream = stream
        self.shown = False
        self.last = 0.0
        self.started = time.monotonic()
        self._compile_from: tuple[float, int] | None = None  # (time, transitions) at the first compile report
        self._counts: dict[str, int] = {}  # the last transition count of each b-thread's compiler
        self._compiled = 0  # transitions compiled, over every b-thread

    def _show(self, text: str, elapsed: float) -> None:
        now = time.monotonic()
        if elapsed < 1.0 or now - self.last < 0.2:
            return
        self.last = now
        self.shown = True
        self.stream.write(f"\r{self.label}: {text}\x1b[K")
        self.stream.flush()

    def __call__(self, states: int, transitions: int, depth: int, elapsed: float) -> None:
        rate = states / elapsed if elapsed else 0.0
        self._show(f"{states:,} states, {rate:,.0f} states/s, depth {depth}", elapsed)

    def compiling(self, bthread: str, local_states: int, transitions: int) -> None:
        """The compiler's `progress` callback (every 1024 local transitions; `transitions` counts those of
        `bthread`'s compiler, which starts again from 0 when a b-thread is replayed)."""
        now = time.monotonic()
        last = self._counts.get(bthread, 0)
        self._counts[bthread] = transitions
        self._compiled += transitions - last if transitions > last else transitions
        if self._compile_from is None:
            self._compile_from = (now, self._compiled)
        t, n = self._compile_from
        rate = (self._compiled - n) / (now - t) if now > t + 0.5 else self._compiled / max(now - self.started, 1e-9)
        self._show(f"compiling {bthread}: {local_states:,} local states, {rate:,.0f} transitions/s",
                   now - self.started)

    def done(self) -> None:
        """Clear the line (if it was shown)."""
        if self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self.shown = False


def _positive(kind: type) -> Callable[[str], float]:
    """An argparse type: a number of `kind` (int or float) greater than zero."""
    def parse(text: str) -> float:
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not value > 0 or value == float("inf"):
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what} > 0, got {text!r}")
        return value

    parse.__name__ = f"positive {kind.__name__}"
    return parse


def _properties(text: str) -> frozenset[str]:
    props = frozenset(p.strip() for p in text.split(",") if p.strip())
    bad = props - set(PROPERTIES)
    if bad or not props:
        raise argparse.ArgumentTypeError(f"unknown properties {sorted(bad)}; choose from {sorted(PROPERTIES)}")
    return props


def _memory(text: str) -> int:
    units = {"k": 2**10, "m": 2**20, "g": 2**30}
    t = text.strip().lower().rstrip("b")
    try:
        size = int(float(t[:-1]) * units[t[-1]]) if t and t[-1] in units else int(t)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"{text!r}: give bytes or a size like 8G, 512M") from None
    if size <= 0:
        raise argparse.ArgumentTypeError(f"expected a size > 0, got {text!r}")
    return size


def _address(text: str) -> str:
    """An argparse type: a Ray cluster address, `auto` or HOST:PORT (or ray://HOST:PORT, Ray Client)."""
    if text != "auto" and not re.fullmatch(r"(ray://)?[^\s:/]+:\d{1,5}", text):
        raise argparse.ArgumentTypeError(f"expected auto or HOST:PORT, got {text!r}")
    return text


def _start_ray(args) -> bool:
    """For `--engine ray`, connect to Ray and start the workers: whether Ray was connected here (then
    `distributed.shutdown` ends it). BPError when that cannot be done, or for --address or --workers without
    --engine ray."""
    if args.engine != "ray":
        if args.address is not None or args.workers is not None:
            raise BPError(f"{'--address' if args.address is not None else '--workers'} needs --engine ray")
        return False
    from .explorer import distributed

    return distributed.connect(args.address, args.workers)


def _verbose(result: CheckResult, stream=None) -> None:
    """-v: how the model was compiled (time, local transitions per b-thread, b-threads replayed and why)."""
    program = result.program
    if program is None:
        return
    if Path(result.model).suffix == ".json":
        head = "a JSON model, not compiled"
    elif result.cached:
        head = f"tables from the compile cache (compiled in {result.compile_seconds:.2f} s)"
    else:
        head = f"compiled in {result.compile_seconds:.2f} s"
    lines = [f"{result.model}: {head}"]
    for b in program.bthreads:
        lines.append(f"  b-thread {b.name}{' (env)' if b.env else ''}: {b.n_states:,} states, "
                     f"{int((b.next >= 0).sum()):,} local transitions")
    lines += [f"  {line}" for line in result.compile_report]
    print("\n".join(lines), file=stream or sys.stderr)


def _cmd_check(args) -> int:
    try:
        params = parse_params(args.param)
        paths = find_models(args.paths)
    except BPError as exc:
        print(f"bpverify check: {exc}", file=sys.stderr)
        return 2
    if not paths:
        print(f"bpverify check: no models found in {' '.join(args.paths)}", file=sys.stderr)
        return 2
    try:
        ray = _start_ray(args)
    except BPError as exc:
        print(f"bpverify check: {exc}", file=sys.stderr)
        return 2
    try:
        return _check_paths(args, params, paths)
    finally:
        if ray:
            from .explorer import distributed

            distributed.shutdown()


def _check_paths(args, params: dict, paths: list[Path]) -> int:
    """Check every model of `paths` and print the results: the exit code."""
    results = []
    tty = sys.stderr.isatty()
    for path in paths:
        progress = Progress(str(path)) if tty else None
        options = CheckOptions(args.strategy, args.check, args.max_states, args.max_seconds, args.max_memory,
                               args.fail_fast, args.engine, args.max_bthread_states, args.reduce, args.symmetry,
                               progress, args.max_step_seconds, progress.compiling if progress else None,
                               args.verbose, vacuity=args.vacuity, certify=args.certify is not None,
                               address=args.address, workers=args.workers)
        try:
            results.append(check_model(path, params if path.suffix == ".py" else {}, options))
        finally:
            if progress:
                progress.done()
        if results[-1].program is not None:  # every check is recorded: a failing re-check withdraws a pass
            record_verified(results[-1].program, results[-1].to_json())
        if args.verbose:
            _verbose(results[-1])
        if results[-1].certificate is not None:
            try:
                write_certificate(Path(args.certify), results[-1].certificate)
            except OSError as exc:
                print(f"bpverify check: --certify {args.certify}: {exc}", file=sys.stderr)
                return 2
    if args.format == "text":
        text = format_text(results, args.verbose)
    else:
        text = {"json": format_json, "junit": format_junit, "sarif": format_sarif}[args.format](results)
    print(text)
    if any(r.verdict in ("error", "incomplete") for r in results):
        return 2
    return 0 if all(r.passed for r in results) else 1


def _cmd_recheck(args) -> int:
    from .recheck import recheck_file

    folder = Path(args.folder)
    files = sorted(folder.glob("*.cert.json")) if folder.is_dir() else []
    if not files:
        print(f"bpverify recheck: no certificates (*.cert.json) in {folder}", file=sys.stderr)
        return 2
    rows, failed = [], 0
    for f in files:
        try:
            c = recheck_file(f)
            rows.append({"certificate": str(f), "model": c.model, "name": c.name, "confirmed": True,
                         "message": c.summary, "seconds": round(c.seconds, 6)})
        except BPError as exc:  # Rejected, or a model that no longer loads
            failed += 1
            rows.append({"certificate": str(f), "model": None, "name": None, "confirmed": False,
                         "message": str(exc), "seconds": None})
    if args.format == "json":
        print(json.dumps({"results": rows}, indent=1))
    else:
        for row in rows:
            if row["confirmed"]:
                print(f"{row['model']} [{row['name']}]: confirmed — {row['message']}, {row['seconds']:.2f} s")
            else:
                print(f"{row['certificate']}: REJECTED — {row['message']}")
        print(f"{len(rows) - failed} of {len(rows)} certificates confirmed")
    return 2 if failed else 0


def _cmd_export(args) -> int:
    from .lts_json import program_to_json
    from .runtime.rosexport import FLIGHT_FORMATS

    if args.model.endswith(".jsonl") or args.to in FLIGHT_FORMATS:
        return _export_flight(args)
    args.to = args.to or "json"
    deadline = deadline_after(args.max_seconds)
    progress = Progress(args.model) if sys.stderr.isatty() else None
    options = {"step_seconds": args.max_step_seconds, "deadline": deadline}
    if progress:
        options["progress"] = progress.compiling
    try:
        params = parse_params(args.param)
        try:
            with Watchdog(deadline) if deadline is not None else contextlib.nullcontext():
                program, decl, _ = load_model(Path(args.model), params, **options)
        except TimeLimit:
            raise BPError(f"{args.model}: stopped at --max-seconds={args.max_seconds:g} while loading and "
                          "compiling") from None
        finally:
            if progress:
                progress.done()
        if args.to == "json":
            text = json.dumps(program_to_json(program, decl.expect), indent=1)
        elif args.to == "promela":
            from .promela import program_to_promela

            text = program_to_promela(program)
        else:
            text = _graph_text(args, program)
    except BPError as exc:
        print(f"bpverify export: {exc}", file=sys.stderr)
        return 2
    if args.output:
        Path(args.output).write_text(text + "\n")
    else:
        print(text)
    return 0


def _export_flight(args) -> int:
    """``export RUN.jsonl --to mcap|rosbag1|rosbag2``: a flight log as ROS messages (docs/ROS.md)."""
    from .runtime.rosexport import FLIGHT_FORMATS, export_flight

    flight = "|".join(FLIGHT_FORMATS)
    model_only = [o for o, given in (("-p", args.param), ("--product", args.product), ("--trace", args.trace),
                                     ("--max-states", args.max_states)) if given]
    if not args.model.endswith(".jsonl"):
        error = f"{args.model}: --to {args.to} exports a flight log (RUN.jsonl of `bpverify run --record`)"
    elif args.to not in FLIGHT_FORMATS:
        error = f"{args.model}: a flight log exports --to {flight}" + (f", not {args.to}" if args.to else "")
    elif model_only:
        error = f"{args.model}: {', '.join(model_only)}: for models, not flight logs"
    else:
        try:
            s = export_flight(args.model, args.to, args.output)
        except BPError as exc:
            error = str(exc)
        else:
            print(f"{s.path}: {s.messages:,} messages on {s.topics} topics")
            return 0
    print(f"bpverify export: {error}", file=sys.stderr)
    return 2


def _graph_text(args, program) -> str:
    """``export --to dot|graphml``: the b-threads' LTSs or (``--product``) the product, a trace highlighted."""
    from .graphs import bthread_graph, product_graph, read_trace, to_dot, to_graphml

    trace = read_trace(Path(args.trace), Path(args.model), args.violation) if args.trace else ()
    if args.product:
        g = product_graph(program, args.max_states or PRODUCT_STATES, trace)
    else:
        g = bthread_graph(program, trace)
    return to_dot(g) if args.to == "dot" else to_graphml(g)


PRODUCT_STATES = 10_000  # export --product's default --max-states


def _cmd_plan(args) -> int:
    from nav_bthreads.planner import format_plan_text, plan_scenarios

    try:
        results = plan_scenarios(args.map, args.scen)
    except BPError as exc:
        print(f"bpverify plan: {exc}", file=sys.stderr)
        return 2
    if args.format == "json":
        print(json.dumps({"results": results}, indent=1))
    else:
        print(format_plan_text(results))
    ok = all(r["length"] is not None and abs(r["length"] - r["optimal"]) <= 1e-4 for r in results)
    return 0 if ok else 1


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bpverify", description="Model checker and runtime for behavioral "
                                "programming (b-threads), built for UAV navigation.")
    p.add_argument("--version", action="version", version=f"bpverify {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="verify models: deadlock, safety (assertions), liveness (hot cycles)",
                       epilog=CHECK_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("paths", nargs="+", help="model files (.py defining model() or a BPpy program, .json) or "
                                            "directories")
    c.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter, as a JSON literal (repeatable)")
    c.add_argument("--format", choices=["text", "json", "junit", "sarif"], default="text",
                   help="text (default), json, junit (XML for CI), sarif (SARIF 2.1.0, for code scanning)")
    c.add_argument("--strategy", choices=["all", "priority"], default=None,
                   help="explore every enabled event (all) or the runtime's choice (priority); "
                        "default: the model's STRATEGY for liveness, all for deadlock and safety")
    c.add_argument("--check", type=_properties, default=frozenset(PROPERTIES), metavar="PROPS",
                   help="comma-separated properties: deadlock,safety,liveness (default: all)")
    c.add_argument("--max-states", type=_positive(int), default=None, metavar="N",
                   help="end the check as incomplete when the product needs more states")
    c.add_argument("--max-seconds", type=_positive(float), default=None, metavar="S",
                   help="seconds per model, for importing, model(), compiling and exploring (each model of "
                        "the run gets its own S): met before exploring, the verdict is error; while "
                        "exploring, incomplete")
    c.add_argument("--max-memory", type=_memory, default=None, metavar="SIZE",
                   help="end the check as incomplete before the visited set needs more (e.g. 8G)")
    c.add_argument("--address", type=_address, default=None, metavar="auto|HOST:PORT",
                   help="--engine ray: the Ray cluster to run on (auto: the one `ray start` began on this machine; "
                        "default: a private local Ray instance)")
    c.add_argument("--workers", type=_positive(int), default=None, metavar="N",
                   help="--engine ray: how many workers, one CPU each (default: every CPU of the cluster)")
    c.add_argument("--max-bthread-states", type=_positive(int), default=None, metavar="N",
                   help="per-b-thread state limit while compiling Python b-threads")
    c.add_argument("--max-step-seconds", type=_positive(float), default=STEP_SECONDS, metavar="S",
                   help=f"how long one b-thread step may run without yielding while compiling (default "
                        f"{STEP_SECONDS:g}): longer is an error naming the b-thread and line")
    c.add_argument("-v", "--verbose", action="store_true",
                   help="also print the counterexamples of models that failed as expected, and, on stderr, "
                        "how each model was compiled: seconds, local transitions per b-thread, b-threads replayed "
                        "rather than resumed and why")
    c.add_argument("--fail-fast", action="store_true", help="stop at the first violation")
    c.add_argument("--reduce", action="store_true",
                   help="minimise each b-thread (bisimulation) before the product: same verdicts and traces, "
                        "fewer states (counted on the reduced product)")
    c.add_argument("--symmetry", action="store_true",
                   help="explore one state per orbit of the model's symmetry(**params) group: the same deadlock "
                        "and safety verdicts, real (shortest) traces, counts of orbits; with --check "
                        "deadlock,safety")
    c.add_argument("--engine", choices=sorted(ENGINE_CHOICES), default="explicit",
                   help="explicit (= vector): the numpy engine (default); reference: the readable breadth-first "
                        "search; symbolic: z3 (Spacer proofs, bounded model checking; states not counted); both: "
                        "explicit and symbolic, and any disagreement is an internal error (exit 2); ray: the "
                        "vector engine's search spread over a Ray cluster (extra distributed)")
    c.add_argument("--certify", default=None, metavar="DIR",
                   help="write a certificate of each verified model into DIR (bpverify recheck DIR confirms them)")
    c.add_argument("--vacuity", choices=["warn", "error"], default="warn",
                   help="what the exploration never exercised: warn (default: reported) or error (the check "
                        "fails, exit 1)")
    c.set_defaults(func=_cmd_check)

    e = sub.add_parser("export", help="write a model as bpverify-lts/1 JSON, Promela for SPIN, or a graph (dot, "
                       "GraphML) of its b-threads or product; or a flight log as MCAP or a ROS bag")
    e.add_argument("model", help="a model file (.py defining model(), .json), or a flight log (.jsonl, from "
                                 "run --record)")
    e.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter, as a JSON literal (repeatable)")
    e.add_argument("--to", choices=["json", "promela", "dot", "graphml", "mcap", "rosbag1", "rosbag2"], default=None,
                   help="json: the bpverify-lts/1 tables (default); promela: for SPIN; dot, graphml: graphs, one "
                        "cluster (dot) or component (graphml) per b-thread; a flight log: mcap (ROS 2 messages, "
                        "for Foxglove), rosbag1 (.bag, for Rviz), rosbag2 (a directory), needing the 'ros' extra")
    e.add_argument("--product", action="store_true",
                   help="dot, graphml: the reachable product (every enabled event) instead of the b-threads")
    e.add_argument("--max-states", type=_positive(int), default=None, metavar="N",
                   help=f"--product: refuse a product of more than N states (default {PRODUCT_STATES:,})")
    e.add_argument("--trace", metavar="REPORT.json", default=None,
                   help="dot, graphml: highlight a counterexample of this `check --format json` report")
    e.add_argument("--violation", default="0", metavar="N|KIND",
                   help="which of the report's violations: its index from 0 (default 0) or the first of a kind")
    e.add_argument("-o", "--output", default=None, help="file to write (default: standard output; a flight log: "
                                                        "RUN.mcap, RUN.bag or the directory RUN_rosbag2)")
    e.add_argument("--max-seconds", type=_positive(float), default=None, metavar="S",
                   help="seconds for importing, model() and compiling")
    e.add_argument("--max-step-seconds", type=_positive(float), default=STEP_SECONDS, metavar="S",
                   help=f"how long one b-thread step may run without yielding (default {STEP_SECONDS:g})")
    e.set_defaults(func=_cmd_export)

    r = sub.add_parser("recheck", help="confirm the certificates in DIR (from check --certify) without searching")
    r.add_argument("folder", metavar="DIR", help="the folder of certificates (*.cert.json) to confirm")
    r.add_argument("--format", choices=["text", "json"], default="text", help="text (default) or json")
    r.set_defaults(func=_cmd_recheck)

    pl = sub.add_parser("plan", help="run the A* planner on a Moving AI map's scenarios")
    pl.add_argument("map", help="a Moving AI map (.map for 2D, .3dmap for 3D)")
    pl.add_argument("--scen", default=None, help="its scenario file (default: the .scen beside the map)")
    pl.add_argument("--format", choices=["text", "json"], default="text", help=FORMAT_HELP)
    pl.set_defaults(func=_cmd_plan)
    add_commands(sub)
    view.add_command(sub)
    replay.add_command(sub)
    return p


FORMAT_HELP = "text for people (default), json for programs"
CHECK_EPILOG = """exit codes:
  0  every model got what it declares (EXPECT; without EXPECT: verified)
  1  some model did not (a violation, or verified where violations were expected)
  2  an error, or an incomplete check (a limit such as --max-states or --max-seconds was reached)"""


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # paths given after options (`check a.py -p n=3 b.py`)
        if hasattr(args, "paths") and not any(x.startswith("-") for x in extra):
            args.paths += extra
        else:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("bpverify: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader went away (e.g. `| head`): not an error of ours
        sys.stderr.close()
        return 0
    except OSError as exc:  # a file that cannot be read or written (-o in a missing folder, ...)
        print(f"bpverify {args.command}: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001 - one line and exit 2, never a traceback
        print(f"bpverify {args.command}: internal error: {type(exc).__name__}: {exc} (a bug in bpverify: please "
              "report it)", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
