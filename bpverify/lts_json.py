"""The JSON model format `bpverify-lts/1`: a validating loader and the exporter."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .errors import ModelError
from .program import CompiledProgram, StateSpec

__all__ = ["FORMAT", "load_json_model", "program_from_json", "program_to_json"]

FORMAT = "bpverify-lts/1"
_STATE_KEYS = {"request", "wait_for", "block", "next", "hot", "fail", "cost", "label"}
_THREAD_KEYS = {"name", "initial", "env", "states"}
_TOP_KEYS = {"format", "name", "events", "bthreads", "expect", "strategy"}


def load_json_model(path: str | Path) -> tuple[CompiledProgram, Any]:
    """Read a `bpverify-lts/1` file: the program and its declared ``expect`` (None when absent)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ModelError(f"{path}: cannot read: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ModelError(f"{path}:{exc.lineno}: not valid JSON: {exc.msg}") from None
    return program_from_json(doc, str(path)), doc.get("expect")


def _fail(where: str, msg: str):
    raise ModelError(f"{where}: {msg}")


def _event_list(value: Any, where: str, key: str, index: dict[str, int]) -> frozenset[int]:
    if not isinstance(value, list):
        _fail(where, f"{key!r} must be a list of event names, got {value!r}")
    out = set()
    for e in value:
        if not isinstance(e, str):
            _fail(where, f"{key!r} lists {e!r}, which is not an event name (a string)")
        if e not in index:
            _fail(where, f"{key!r} names unknown event {e!r} (not in \"events\")")
        out.add(index[e])
    return frozenset(out)


def program_from_json(doc: Any, source: str = "<json>") -> CompiledProgram:
    """Validate a parsed `bpverify-lts/1` document; errors name the b-thread, the state and the problem."""
    if not isinstance(doc, dict):
        _fail(source, "a bpverify-lts/1 model is a JSON object")
    if doc.get("format") != FORMAT:
        _fail(source, f"\"format\" must be {FORMAT!r}, got {doc.get('format')!r}")
    extra = set(doc) - _TOP_KEYS
    if extra:
        _fail(source, f"unknown keys {sorted(extra)}; allowed: {sorted(_TOP_KEYS)}")
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str):
        _fail(source, f"\"name\" must be a string, got {name!r}")
    events = doc.get("events")
    if not isinstance(events, list) or not all(isinstance(e, str) and e for e in events):
        _fail(source, "\"events\" must be a list of non-empty event names")
    if len(set(events)) != len(events):
        dup = sorted({e for e in events if events.count(e) > 1})
        _fail(source, f"\"events\" lists {dup} more than once")
    strategy = doc.get("strategy")
    if strategy not in (None, "all", "priority"):
        _fail(source, f"\"strategy\" must be \"all\" or \"priority\", got {strategy!r}")
    _check_expect(doc.get("expect"), source)
    index = {e: i for i, e in enumerate(events)}
    threads = doc.get("bthreads")
    if not isinstance(threads, list) or not threads:
        _fail(source, "\"bthreads\" must be a non-empty list")
    built, names = [], set()
    for k, bt in enumerate(threads):
        where = f"{source}: bthreads[{k}]"
        if not isinstance(bt, dict):
            _fail(where, "a b-thread is a JSON object")
        bname = bt.get("name", f"bthread{k}")
        if not isinstance(bname, str) or not bname:
            _fail(where, f"\"name\" must be a non-empty string, got {bname!r}")
        if bname in names:
            _fail(where, f"two b-threads are named {bname!r}")
        names.add(bname)
        where = f"{source}: b-thread {bname!r}"
        extra = set(bt) - _THREAD_KEYS
        if extra:
            _fail(where, f"unknown keys {sorted(extra)}; allowed: {sorted(_THREAD_KEYS)}")
        states = bt.get("states")
        if not isinstance(states, list) or not states:
            _fail(where, "\"states\" must be a non-empty list")
        initial = bt.get("initial", 0)
        if not _is_int(initial) or not 0 <= initial < len(states):
            _fail(where, f"\"initial\" must be a state index in 0..{len(states) - 1}, got {initial!r}")
        env = bt.get("env", False)
        if not isinstance(env, bool):
            _fail(where, f"\"env\" must be true or false, got {env!r}")
        built.append((bname, env, initial, [_state(st, f"{where}, state {s}", index, len(states))
                                            for s, st in enumerate(states)]))
    return CompiledProgram.build(name, events, built, strategy=strategy)


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _state(st: Any, where: str, index: dict[str, int], n_states: int) -> StateSpec:
    if not isinstance(st, dict):
        _fail(where, "a state is a JSON object")
    extra = set(st) - _STATE_KEYS
    if extra:
        _fail(where, f"unknown keys {sorted(extra)}; allowed: {sorted(_STATE_KEYS)}")
    req = _event_list(st.get("request", []), where, "request", index)
    wait = _event_list(st.get("wait_for", []), where, "wait_for", index)
    block = _event_list(st.get("block", []), where, "block", index)
    nxt_raw = st.get("next", {})
    if not isinstance(nxt_raw, dict):
        _fail(where, f"\"next\" must be an object from event name to state index, got {nxt_raw!r}")
    nxt = {}
    for e, t in nxt_raw.items():
        if e not in index:
            _fail(where, f"\"next\" names unknown event {e!r}")
        if not _is_int(t) or not 0 <= t < n_states:
            _fail(where, f"\"next\"[{e!r}] must be a state index in 0..{n_states - 1}, got {t!r}")
        nxt[index[e]] = t
    names = {v: k for k, v in index.items()}
    missing = sorted(names[e] for e in (req | wait) - set(nxt))
    if missing:
        _fail(where, f"\"next\" has no entry for {missing} (each requested or waited-for event needs one)")
    spare = sorted(names[e] for e in set(nxt) - (req | wait))
    if spare:
        _fail(where, f"\"next\" has entries for {spare}, which are neither requested nor waited for")
    hot = st.get("hot", False)
    if not isinstance(hot, bool):
        _fail(where, f"\"hot\" must be true or false, got {hot!r}")
    fail = st.get("fail")
    if fail is not None and not isinstance(fail, str):
        _fail(where, f"\"fail\" must be null or a message string, got {fail!r}")
    cost_raw = st.get("cost", {})
    if not isinstance(cost_raw, dict):
        _fail(where, f"\"cost\" must be an object from event name to number, got {cost_raw!r}")
    cost = {}
    for e, c in cost_raw.items():
        if e not in index:
            _fail(where, f"\"cost\" names unknown event {e!r}")
        if isinstance(c, bool) or not isinstance(c, (int, float)):
            _fail(where, f"\"cost\"[{e!r}] must be a number, got {c!r}")
        cost[index[e]] = float(c)
    label = st.get("label", "")
    if not isinstance(label, str):
        _fail(where, f"\"label\" must be a string, got {label!r}")
    return StateSpec(req, wait, block, nxt, hot, fail, cost, label)


def _check_expect(expect: Any, where: str) -> None:
    from .explorer.result import KINDS

    if expect is None or expect == "verified":
        return
    if isinstance(expect, list) and all(k in KINDS for k in expect):
        return
    _fail(where, f"\"expect\" must be \"verified\" or a list of kinds from {list(KINDS)}, got {expect!r}")


def program_to_json(program: CompiledProgram, expect: Any = None) -> dict:
    """The `bpverify-lts/1` document of a compiled program (checking it gives the same results)."""
    events = list(program.events)
    threads = []
    for b in program.bthreads:
        states = []
        for s in range(b.n_states):
            sp = b.state_spec(s)
            st: dict[str, Any] = {}
            for key, val in (("request", sp.request), ("wait_for", sp.wait_for), ("block", sp.block)):
                if val:
                    st[key] = [events[e] for e in sorted(val)]
            if sp.next:
                st["next"] = {events[e]: t for e, t in sorted(sp.next.items())}
            if sp.hot:
                st["hot"] = True
            if sp.fail is not None:
                st["fail"] = sp.fail
            if sp.cost:
                st["cost"] = {events[e]: c for e, c in sorted(sp.cost.items())}
            if sp.label:
                st["label"] = sp.label
            states.append(st)
        threads.append({"name": b.name, "initial": b.initial, "env": b.env, "states": states})
    doc: dict[str, Any] = {"format": FORMAT, "name": program.name, "events": events}
    if expect is not None:
        doc["expect"] = expect
    if program.strategy is not None:
        doc["strategy"] = program.strategy
    doc["bthreads"] = threads
    return doc
