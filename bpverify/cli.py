"""The command line: ``bpverify check | export | plan | run | experiment``. Only this module prints."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .check import CheckOptions, check_model
from .errors import BPError
from .explorer import ENGINES, PROPERTIES
from .models import find_models, load_model, parse_params
from .report import format_json, format_junit, format_text
from .runtime.commands import add_commands
from .runtime.monitor import record_verified

__all__ = ["main"]


class Progress:
    """A live progress line on stderr (states, rate, depth), shown once a check has run for a second."""

    def __init__(self, label: str, stream=sys.stderr):
        self.label = label
        self.stream = stream
        self.shown = False
        self.last = 0.0

    def __call__(self, states: int, transitions: int, depth: int, elapsed: float) -> None:
        now = time.monotonic()
        if elapsed < 1.0 or now - self.last < 0.2:
            return
        self.last = now
        self.shown = True
        rate = states / elapsed if elapsed else 0.0
        self.stream.write(f"\r{self.label}: {states:,} states, {rate:,.0f} states/s, depth {depth}   ")
        self.stream.flush()

    def done(self) -> None:
        if self.shown:
            self.stream.write("\r\x1b[K")
            self.stream.flush()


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
        return int(float(t[:-1]) * units[t[-1]]) if t and t[-1] in units else int(t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--max-memory {text!r}: give bytes or a size like 8G, 512M") from None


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
    results = []
    tty = sys.stderr.isatty()
    for path in paths:
        progress = Progress(str(path)) if tty else None
        options = CheckOptions(args.strategy, args.check, args.max_states, args.max_seconds, args.max_memory,
                               args.fail_fast, args.engine, args.max_bthread_states, args.reduce, args.symmetry,
                               progress)
        results.append(check_model(path, params if path.suffix == ".py" else {}, options))
        if results[-1].program is not None:  # every check is recorded: a failing re-check withdraws a pass
            record_verified(results[-1].program, results[-1].to_json())
        if progress:
            progress.done()
    text = {"text": format_text, "json": format_json, "junit": format_junit}[args.format](results)
    print(text)
    if any(r.verdict in ("error", "incomplete") for r in results):
        return 2
    return 0 if all(r.passed for r in results) else 1


def _cmd_export(args) -> int:
    from .lts_json import program_to_json

    try:
        params = parse_params(args.param)
        program, decl, _ = load_model(Path(args.model), params)
        if args.to == "json":
            text = json.dumps(program_to_json(program, decl.expect), indent=1)
        else:
            from .promela import program_to_promela

            text = program_to_promela(program)
    except BPError as exc:
        print(f"bpverify export: {exc}", file=sys.stderr)
        return 2
    if args.output:
        Path(args.output).write_text(text + "\n")
    else:
        print(text)
    return 0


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
    sub = p.add_subparsers(dest="command", required=True)

    c = sub.add_parser("check", help="verify models: deadlock, safety (assertions), liveness (hot cycles)")
    c.add_argument("paths", nargs="+", help="model files (.py defining model(), .json) or directories")
    c.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE",
                   help="a model() parameter, as a JSON literal (repeatable)")
    c.add_argument("--format", choices=["text", "json", "junit"], default="text")
    c.add_argument("--strategy", choices=["all", "priority"], default=None,
                   help="explore every enabled event (all) or the runtime's choice (priority); "
                        "default: the model's STRATEGY for liveness, all for deadlock and safety")
    c.add_argument("--check", type=_properties, default=frozenset(PROPERTIES), metavar="PROPS",
                   help="comma-separated properties: deadlock,safety,liveness (default: all)")
    c.add_argument("--max-states", type=int, default=None, metavar="N")
    c.add_argument("--max-seconds", type=float, default=None, metavar="S")
    c.add_argument("--max-memory", type=_memory, default=None, metavar="SIZE",
                   help="end the check as incomplete before the visited set needs more (e.g. 8G)")
    c.add_argument("--max-bthread-states", type=int, default=None, metavar="N",
                   help="per-b-thread state limit while compiling Python b-threads")
    c.add_argument("--fail-fast", action="store_true", help="stop at the first violation")
    c.add_argument("--reduce", action="store_true",
                   help="minimise each b-thread (bisimulation) before the product: same verdicts and traces, "
                        "fewer states (counted on the reduced product)")
    c.add_argument("--symmetry", action="store_true",
                   help="explore one state per orbit of the model's symmetry(**params) group: the same deadlock "
                        "and safety verdicts, real (shortest) traces, counts of orbits; with --check "
                        "deadlock,safety")
    c.add_argument("--engine", choices=sorted(ENGINES), default="vector",
                   help="vector: the numpy engine (default); reference: the readable breadth-first search")
    c.set_defaults(func=_cmd_check)

    e = sub.add_parser("export", help="write a model as a bpverify-lts/1 JSON file, or as Promela for SPIN")
    e.add_argument("model")
    e.add_argument("-p", "--param", action="append", default=[], metavar="NAME=VALUE")
    e.add_argument("--to", choices=["json", "promela"], default="json")
    e.add_argument("-o", "--output", default=None, help="file to write (default: standard output)")
    e.set_defaults(func=_cmd_export)

    pl = sub.add_parser("plan", help="run the A* planner on a Moving AI map's scenarios")
    pl.add_argument("map")
    pl.add_argument("--scen", default=None)
    pl.add_argument("--format", choices=["text", "json"], default="text")
    pl.set_defaults(func=_cmd_plan)
    add_commands(sub)
    return p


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


if __name__ == "__main__":
    sys.exit(main())
