"""``bpverify view RUN.jsonl``: one self-contained HTML page that replays a recorded flight.

The page (the template ``view.html`` beside this module, with the flight as inline JSON: no network, no
library) draws a top view of the world — the grid, static obstacles (hidden ones hatched; in a 3D world
the cells at the UAV's level dark, the others grey, with how many levels each column occupies), the
dynamic obstacles' bodies and trails, the true and the estimated trajectory, the references, the latest
lidar scan, start, goal and home — with play / pause / scrub, the time, alarms, fail-safe and collision
marked on the map, under the slider and in the timeline of BP events (who requested each, who blocked what).

Long flights are decimated so that the page stays small: at most `MAX_SAMPLES` trajectory samples and
`MAX_SAMPLES` obstacle positions (evenly strided, 10 Hz or less, the last always kept), at most `MAX_SCANS`
scans (evenly strided) of at most `MAX_RAYS` rays each; every BP step and every mark is kept.
"""

from __future__ import annotations

import json
import math
import os
from importlib import resources
from pathlib import Path

from bpverify.errors import BPError

__all__ = ["MAX_RAYS", "MAX_SAMPLES", "MAX_SCANS", "ViewError", "flight_data", "read_flight_log", "render_page",
           "write_view"]

MAX_SAMPLES = 5000
MAX_SCANS = 400
MAX_RAYS = 180
_RATE = 10.0  # Hz: the most the page keeps of the 50 Hz samples
_MARKS = ("alarm", "failsafe", "collision", "notice")


class ViewError(BPError):
    """The file is not a flight log `bpverify view` can read."""


def read_flight_log(path: str | os.PathLike) -> list[dict]:
    """The rows of a ``bpverify run --record`` log; `ViewError` naming the file when it is not one."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ViewError(f"{p}: no such flight log") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ViewError(f"{p}: cannot read the flight log: {getattr(exc, 'strerror', None) or exc}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            raise ViewError(f"{p}: line {n} is not JSON: not a flight log of `bpverify run --record`") from None
        if not isinstance(row, dict) or not isinstance(row.get("type"), str):
            raise ViewError(f"{p}: line {n} has no row type: not a flight log of `bpverify run --record`")
        rows.append(row)
    if not rows or rows[0]["type"] != "start" or not isinstance(rows[0].get("world"), dict):
        raise ViewError(f"{p}: not a flight log of `bpverify run --record` (no start row with the world)")
    return rows


def _stride(n: int, limit: int) -> int:
    return max(1, math.ceil(n / limit))


def _every(items: list, step: int) -> list:
    """Every `step`-th item, the last always kept."""
    kept = items[::step]
    if items and kept[-1] is not items[-1]:
        kept.append(items[-1])
    return kept


def flight_data(rows: list[dict]) -> dict:
    """The page's data from the log's rows (decimated as the module says)."""
    start = rows[0]
    world = dict(start["world"])
    by: dict[str, list[dict]] = {}
    for r in rows[1:]:
        by.setdefault(r["type"], []).append(r)
    samples = by.get("sample", [])
    period = samples[1]["t"] - samples[0]["t"] if len(samples) > 1 else 0.02
    samples = _every(samples, max(round(1 / (_RATE * period)) if period > 0 else 1, _stride(len(samples), MAX_SAMPLES)))
    steps = by.get("step", [])
    # obstacle bodies: the `obstacles` rows (10 Hz), else the positions on the step rows
    bodies = [(r["t"], r["positions"]) for r in by.get("obstacles", [])] or \
        [(s["t"], [o["position"] for o in s.get("obstacles", [])]) for s in steps]
    bodies = _every(bodies, _stride(len(bodies), MAX_SAMPLES))
    scans = []
    for s in _every(by.get("scan", []), _stride(len(by.get("scan", [])), MAX_SCANS)):
        k = _stride(len(s["ranges"]), MAX_RAYS)
        scans.append({"t": s["t"], "sensor": s["sensor"], "origin": s["origin"], "angle_min": s["angle_min"],
                      "angle_increment": s["angle_increment"], "range_max": s["range_max"], "stride": k,
                      "ranges": s["ranges"][::k]})
    marks = []
    for r in rows:
        if r["type"] in _MARKS:
            t = r.get("t", r.get("time", 0.0))
            text = r.get("message") or r.get("reason") or (f"with {r['with']}, {r['depth']} m deep"
                                                            if r["type"] == "collision" else "")
            kind = f"{r['type']} ({r['kind']})" if r.get("kind") else r["type"]
            marks.append({"t": t, "type": kind, "text": text, "position": r.get("position") or _truth_at(samples, t)})
    end = by.get("end", [None])[-1]
    times = [x["t"] for x in samples] + [s["t"] for s in steps] + [m["t"] for m in marks] + [0.0]
    c = world["cell_size"]
    first = world["start"]
    world["start_xyz"] = [(first[0] + 0.5) * c, (first[1] + 0.5) * c, 0.0]
    return {"model": start.get("model", ""), "name": start.get("name", ""), "seed": start.get("seed"),
            "radius": start.get("radius", 0.3), "world": world, "t_end": max(times),
            "n_obstacles": len(bodies[0][1]) if bodies else 0,
            "samples": {"t": [x["t"] for x in samples], "truth": [x["truth"] for x in samples],
                        "estimate": [x.get("estimate") or x["truth"] for x in samples]},
            "bodies": {"t": [b[0] for b in bodies], "positions": [b[1] for b in bodies]},
            "steps": [{k: s.get(k) for k in ("n", "t", "event", "source", "requested_by", "blocked", "reference")}
                      for s in steps],
            "scans": scans, "marks": marks, "end": end}


def _truth_at(samples: list[dict], t: float) -> list[float] | None:
    """The true position of the last sample at or before `t`."""
    best = None
    for s in samples:
        if s["t"] > t:
            break
        best = s["truth"]
    return best


def render_page(data: dict) -> str:
    """The HTML page of `flight_data`'s `data`."""
    template = resources.files(__package__).joinpath("view.html").read_text(encoding="utf-8")
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return template.replace("__FLIGHT__", blob)


def write_view(log: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the page of the flight log `log` to `out` (default: beside it, ``.html``); the page's path."""
    log = Path(log)
    try:
        data = flight_data(read_flight_log(log))
    except (KeyError, IndexError, TypeError, ValueError) as exc:
        raise ViewError(f"{log}: a malformed flight log ({type(exc).__name__}: {exc})") from None
    target = Path(out) if out is not None else log.with_suffix(".html")
    try:
        target.write_text(render_page(data), encoding="utf-8")
    except OSError as exc:
        raise ViewError(f"{target}: cannot write the page: {exc.strerror}") from None
    return target


def add_command(subparsers) -> None:
    """Register ``view`` on the `subparsers` of ``bpverify``'s argument parser."""
    v = subparsers.add_parser(
        "view", help="write an HTML page that replays a flight log (bpverify run --record)",
        description="Write one self-contained HTML page (no network) that replays the flight log RUN.jsonl: the "
                    "map, obstacles, true and estimated trajectory, references, lidar, play / pause / scrub, alarms, "
                    "and the BP events with who requested and who blocked each. 3D worlds are shown from the top, "
                    "at the UAV's level. Exit code: 0 written, 2 an error (a missing file, not a flight log).")
    v.add_argument("log", metavar="RUN.jsonl", help="a flight log of `bpverify run --record`")
    v.add_argument("-o", "--output", metavar="RUN.html", default=None,
                   help="the page to write (default: the log's name with .html)")
    v.set_defaults(func=view_command)


def view_command(args) -> int:
    """``bpverify view``: 0 written (its path printed), 2 an error (one line naming the file)."""
    import sys

    try:
        page = write_view(args.log, args.output)
    except BPError as exc:
        print(f"bpverify view: {exc}", file=sys.stderr)
        return 2
    print(page)
    return 0
