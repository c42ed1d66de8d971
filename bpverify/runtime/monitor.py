"""The conformance monitor, and the record of which models passed their checks.

At run time the environment b-threads are not driven by the engine: their events come from the world.
The proof holds for a flight only as long as the world behaves as the verified environment model says,
so `Monitor.check` accepts an event from the world only if the model allows it in the current product
state (an environment b-thread requests it there and no b-thread blocks it), and otherwise returns an
`Alarm` naming the event, the state and the assumption that broke; the runtime then fails safe.

`bpverify check` records every check in ``verified.json`` in the user's bpverify folder (`verified_path`:
``$BPVERIFY_CACHE``, else ``~/.cache/bpverify``), keyed by `CompiledProgram.fingerprint`, so the record is
found from any directory; `require_verified` refuses to fly a model whose last check is missing, did not
verify it, or was of other model contents.
"""

from __future__ import annotations

import fcntl
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from bpverify.errors import BPError, InvalidArgument

from ..cache import record_folder
from ..events import Event
from ..explorer import PROPERTIES
from ..program import CompiledProgram
from .engine import Engine, State, bits

__all__ = ["Alarm", "Monitor", "UnverifiedModel", "record_verified", "require_verified", "verified_path",
           "verified_record"]


@dataclass(frozen=True)
class Alarm:
    """A broken assumption: the runtime stops selecting events and fails safe.

    Attributes
    ----------
    time : float
        Simulated time (s).
    kind : str
        ``"environment"`` (an event the model does not allow); a physical assumption of the refinement:
        ``"obstacle-track"`` (an obstacle left the cells the model lets it sweep), ``"tracking"`` (the
        tracking error bound), ``"gps"`` (a GPS jump the lidar cannot stand in for, or its fixes no longer
        can), ``"timing"`` (an action outlasted its period);
        ``"waiting"`` (the world did not report what the model waits for, e.g. a hidden obstacle the lidar
        should see); ``"deadlock"``, ``"livelock"``, ``"failure"`` (possible only in unverified models).
    message : str
        What happened, with numbers, for people.
    assumption : str
        Which assumption broke (e.g. the environment b-thread and its state).
    event : str or None
        The offending event, when there is one.
    state : tuple of int or None
        The product state at the alarm.
    """

    time: float
    kind: str
    message: str
    assumption: str = ""
    event: str | None = None
    state: State | None = field(default=None, repr=False)

    def to_json(self) -> dict:
        return {"time": round(self.time, 6), "kind": self.kind, "message": self.message,
                "assumption": self.assumption, "event": self.event,
                "state": None if self.state is None else list(self.state)}


Describe = Callable[[Event | str, list], str]


def _key(e: Event | str) -> tuple:
    """What kind of event `e` is, for "the model allows only ...": its name and, with two or more data
    items, the first (``obstacle(1,(5,4))`` is of kind ``("obstacle", 1)``)."""
    if isinstance(e, Event):
        return (e.name, e.data[0]) if len(e.data) >= 2 else (e.name,)
    name, _, rest = e.partition("(")
    first = rest.split(",", 1)[0] if "," in rest else None
    return (name, first) if first is not None else (name,)


def _default_describe(event: Event | str, allowed: list) -> str:
    alts = ", ".join(map(str, allowed)) or "no event of that kind"
    return f"{event} is not allowed by the environment model: it allows only {alts}"


class Monitor:
    """Checks each event from the world against the verified environment model.

    Parameters
    ----------
    engine : Engine
        The engine running the program (the monitor reads its tables, never changes its state).
    describe : callable, optional
        ``describe(event, allowed_events_of_the_same_kind) -> str``, the sentence of an alarm; the default
        names the event and the alternatives.
    """

    def __init__(self, engine: Engine, describe: Describe | None = None):
        if not isinstance(engine, Engine):
            raise InvalidArgument(f"Monitor needs an Engine, got engine={engine!r}")
        self.engine = engine
        self.describe = describe or _default_describe
        program = engine.program
        objects = program.event_objects
        self._objects: tuple = objects if objects is not None else program.events
        self._kinds = [_key(e) for e in self._objects]
        self.alarms: list[Alarm] = []

    def check(self, state: State, event: Event | str, time: float = 0.0) -> Alarm | None:
        """None if the model allows `event` in `state`; otherwise the `Alarm` (also kept in `alarms`)."""
        text = str(event)
        e = self.engine.index(text)
        allowed = self.engine.allowed_env(state)
        if e is not None and allowed >> e & 1:
            return None
        kind = _key(event)
        same = [self._objects[a] for a in bits(allowed) if self._kinds[a] == kind]
        alarm = Alarm(time, "environment", self.describe(event, same), self._assumption(state, kind), text, state)
        self.alarms.append(alarm)
        return alarm

    def _assumption(self, state: State, kind: tuple) -> str:
        """The environment b-threads that model events of `kind`, with their current states."""
        program = self.engine.program
        owners = []
        for i in self.engine.env_ids:
            b = program.bthreads[i]
            if any(self._kinds[int(e)] == kind for e in b.events):
                owners.append(i)
        if not owners:
            return "no environment b-thread models events of this kind"
        labels = self.engine.labels(state, tuple(owners))
        return "; ".join(f"{name} [{label}]" for name, label in labels.items())


class UnverifiedModel(BPError):
    """The model has no passing check of these contents: the runtime refuses to fly it."""


def verified_path() -> Path:
    """The record of checks: ``verified.json`` in `bpverify.cache.record_folder`."""
    folder = record_folder()
    if folder is None:
        raise UnverifiedModel("no private folder for the record of checks: set BPVERIFY_CACHE to a folder only "
                              "you can write")
    return folder / "verified.json"


@contextmanager
def _locked(target: Path) -> Iterator[None]:
    """Hold ``target.lock`` exclusively, so that two checks recording at once both keep their entries."""
    with open(target.with_name(target.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


def _read(path: Path) -> dict:
    try:
        text = path.read_text()
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise UnverifiedModel(f"cannot read {path}: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise UnverifiedModel(f"{path} is not valid JSON ({exc.msg}, line {exc.lineno}): delete it and check "
                              f"the model again") from None
    if not isinstance(data, dict):
        raise UnverifiedModel(f"{path} must hold a JSON object of checks by fingerprint: delete it and check "
                              f"the model again")
    return data


def verified_record(program: CompiledProgram, path: str | os.PathLike | None = None) -> dict | None:
    """The recorded last check of exactly `program`'s contents, or None when there is none.

    Raises `UnverifiedModel` when the file exists but cannot be read.
    """
    entry = _read(Path(path or verified_path())).get(program.fingerprint())
    return entry if isinstance(entry, dict) else None


def record_verified(program: CompiledProgram, result_json: Mapping, path: str | os.PathLike | None = None) -> dict:
    """Record a check of `program` (one result object of ``bpverify check --format json``) and return the entry.

    The entry is ``{"model", "params", "verdict", "passed", "checked_at", "properties"}``; ``passed`` is
    true only for a complete ``verified`` verdict (a model that shows the violations it expects is not
    safe to fly), and ``properties`` lists what the check's passes covered. A later check of the same
    contents replaces the entry, so a failing re-check withdraws an earlier pass. ``model`` is the file's
    absolute path. The file is replaced atomically, under a lock (checks may record side by side).
    """
    if not isinstance(result_json, Mapping) or "verdict" not in result_json:
        raise InvalidArgument(f"result_json must be one result object of `bpverify check --format json`, "
                              f"got {result_json!r}")
    target = Path(path or verified_path())
    verdict = result_json["verdict"]
    covered = sorted({p for ps in result_json.get("passes", ()) for p in ps.get("properties", ())})
    model = result_json.get("model")
    entry = {"model": None if model is None else str(Path(model).resolve()),
             "params": dict(result_json.get("params") or {}), "verdict": verdict,
             "passed": verdict == "verified" and bool(result_json.get("complete", True)),
             "checked_at": datetime.now(UTC).isoformat(timespec="seconds"), "properties": covered}
    target.parent.mkdir(parents=True, exist_ok=True)
    with _locked(target):
        try:
            data = _read(target)
        except UnverifiedModel:
            data = {}  # an unreadable record is replaced: the checks it held must be run again
        data[program.fingerprint()] = entry
        fd, tmp = tempfile.mkstemp(prefix=".verified-", suffix=".json", dir=target.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
        os.replace(tmp, target)
    return entry


def _same_file(a: str, b: str | os.PathLike) -> bool:
    try:
        return Path(a).resolve() == Path(b).resolve()
    except OSError:
        return a == str(b)


def require_verified(program: CompiledProgram, model: str | os.PathLike, path: str | os.PathLike | None = None) -> dict:
    """The passing record of `program`; raises `UnverifiedModel` saying why there is none and what to do."""
    path = path or verified_path()
    fix = f"run `bpverify check {model}` (with the same -p parameters) first, or fly it anyway with --unverified"
    entry = verified_record(program, path)
    if entry is None:
        others = [e for e in _read(Path(path)).values()
                  if isinstance(e, dict) and _same_file(str(e.get("model")), model)]
        if others:
            last = max(others, key=lambda e: str(e.get("checked_at")))
            raise UnverifiedModel(f"{model}: these model contents were never checked (the model, its "
                                  f"b-threads or its parameters changed since the check of "
                                  f"{last.get('checked_at')} with params {json.dumps(last.get('params'))}): {fix}")
        raise UnverifiedModel(f"{model}: no check of this model is recorded in {path}: {fix}")
    if not entry.get("passed"):
        raise UnverifiedModel(f"{model}: its last check ({entry.get('checked_at')}) gave verdict "
                              f"{entry.get('verdict')!r}, not verified: fix the model, or fly it anyway with "
                              f"--unverified")
    missing = sorted(set(PROPERTIES) - set(entry.get("properties") or PROPERTIES))
    if missing:
        raise UnverifiedModel(f"{model}: its last check did not cover {', '.join(missing)}: {fix}")
    return entry
