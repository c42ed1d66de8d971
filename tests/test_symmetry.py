"""Symmetry reduction: orbit counts, the full product's verdicts, real traces (re-checked by the kernel),
and the rejection of generators that are not symmetries."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from programs import lts_docs

from bpverify.check import CheckOptions, check_model, check_program
from bpverify.errors import BPError, ModelError
from bpverify.lts_json import program_from_json
from bpverify.models import load_model
from bpverify.symmetry import group_of

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
SAFETY = CheckOptions(properties=frozenset({"deadlock", "safety"}))


def necklaces(n: int, colours: int) -> int:
    """Orbits of colours**n seatings under the n rotations (Burnside)."""
    return sum(colours ** math.gcd(n, k) for k in range(n)) // n


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_philosophers_orbits_and_deadlock(n):
    """3**n - 1 states (all seatings but one, which the rotations fix) fall into necklaces - 1 orbits."""
    result = check_model(MODELS / "philosophers.py", {"n": n}, replace(SAFETY, symmetry=True))
    assert result.verdict == "violation" and result.passed
    assert result.states == necklaces(n, 3) - 1
    assert result.passes[0]["reduction"] == "symmetry"
    assert [v["kind"] for v in result.violations] == ["deadlock"]
    assert len(result.violations[0]["trace"]) == n  # shortest: everyone takes a left fork


def test_group_is_the_rotations():
    program, decl, _ = load_model(MODELS / "philosophers.py", {"n": 5})
    assert len(group_of(program, decl.symmetry)) == 5


def test_a_broken_symmetry_is_rejected():
    """philosophers_fixed's last philosopher takes its right fork first: turning the table is no symmetry;
    nor is turning the b-threads but not their events, or a mapping that leaves the program."""
    from dining import turn_table

    fixed, _, _ = load_model(MODELS / "philosophers_fixed.py", {"n": 4})
    with pytest.raises(ModelError, match="philosopher.* maps to .*which is not one"):
        group_of(fixed, [turn_table(4)])
    program, _, _ = load_model(MODELS / "philosophers.py", {"n": 4})
    turn = turn_table(4)
    with pytest.raises(ModelError, match="is not a symmetry: b-thread .* does not touch the image of"):
        group_of(program, [lambda s: turn(s) if s.startswith(("philosopher", "fork")) else s])
    with pytest.raises(ModelError, match="maps to 'nobody'"):
        group_of(program, [{"fork(0,4)": "nobody"}])


def test_unsupported_uses_are_errors():
    program, decl, _ = load_model(MODELS / "philosophers.py", {"n": 4})
    with pytest.raises(BPError, match="declares no symmetry"):
        check_program(program, replace(SAFETY, symmetry=True))
    with pytest.raises(BPError, match="vector engine"):
        check_program(program, replace(SAFETY, symmetry=True, engine="reference"), decl.symmetry)


def test_hot_cycles_and_priority_are_refused():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from philosophers import philosophers_json

    def turn(name: str) -> str:  # phil{i}, fork{j}, {verb}_{i}_{f} around a table of 4
        head = name.rstrip("0123456789_")
        if head in ("phil", "fork"):
            return f"{head}{(int(name[len(head):]) + 1) % 4}"
        verb, i, f = name.split("_")
        return f"{verb}_{(int(i) + 1) % 4}_{(int(f) + 1) % 4}"

    program = program_from_json(philosophers_json(4, hot=True))
    assert len(group_of(program, [turn])) == 4
    with pytest.raises(BPError, match="hot cycles"):
        check_program(program, replace(SAFETY, symmetry=True, properties=frozenset({"liveness"})), (turn,))
    with pytest.raises(BPError, match="priority"):
        check_program(program, replace(SAFETY, symmetry=True, strategy="priority"), (turn,))
    explorations, violations = check_program(program, replace(SAFETY, symmetry=True), (turn,))
    assert explorations[0].states == necklaces(4, 3) - 1 and [v["kind"] for v in violations] == ["deadlock"]


def test_cli_reports_orbits():
    out = subprocess.run([sys.executable, "-m", "bpverify.cli", "check", str(MODELS / "philosophers.py"), "-p", "n=6",
                          "--symmetry", "--check", "deadlock,safety"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "129 states" in out.stdout and "orbits under the symmetry" in out.stdout


def ring(doc: dict, k: int) -> tuple[dict, dict]:
    """k copies of a random program around a ring: copy c's event x is x@c or, for every other event of
    the alphabet, x@(c+1); and the generator that turns the ring by one."""
    shift = {e: i % 2 for i, e in enumerate(doc["events"])}

    def rename(e: str, c: int) -> str:
        return f"{e}@{(c + shift[e]) % k}"

    threads = []
    for c in range(k):
        for t in doc["bthreads"]:
            states = [{key: ({rename(e, c): v for e, v in val.items()} if isinstance(val, dict) else
                             [rename(e, c) for e in val] if isinstance(val, list) else val)
                       for key, val in s.items()} for s in t["states"]]
            threads.append({**t, "name": f"{t['name']}@{c}", "states": states})
    events = [f"{e}@{c}" for e in doc["events"] for c in range(k)]
    turn = {f"{x}@{c}": f"{x}@{(c + 1) % k}" for x in doc["events"] + [t["name"] for t in doc["bthreads"]]
            for c in range(k)}
    return {**doc, "events": events, "bthreads": threads}, turn


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lts_docs(max_threads=2, max_states=3), st.integers(2, 3))
def test_random_rings_keep_the_verdicts(doc, k):
    """Deadlock and assertion verdicts equal the full product's, every trace replays in the kernel
    (check_program re-checks it), and the orbits number between states / k and states."""
    program = program_from_json(ring(doc, k)[0])
    exact, exact_v = check_program(program, SAFETY)
    reduced, reduced_v = check_program(program, replace(SAFETY, symmetry=True), (ring(doc, k)[1],))
    assert sorted(v["kind"] for v in reduced_v) == sorted(v["kind"] for v in exact_v)
    assert exact[0].states / k <= reduced[0].states <= exact[0].states
    for e, r in zip(sorted(exact_v, key=lambda v: v["kind"]), sorted(reduced_v, key=lambda v: v["kind"]),
                    strict=True):
        assert len(r["trace"]) == len(e["trace"])  # shortest


@pytest.mark.parametrize("n", [4, 5])
def test_orbits_with_multi_word_keys(monkeypatch, n):
    """Keys of several words (a word per few b-threads) give the same orbits and verdicts."""
    from bpverify.explorer import vector

    monkeypatch.setattr(vector, "_CODE_LIMIT", 1 << 6)
    program, decl, _ = load_model(MODELS / "philosophers.py", {"n": n})
    assert vector.tables(program).width > 2
    explorations, violations = check_program(program, replace(SAFETY, symmetry=True), decl.symmetry)
    assert explorations[0].states == necklaces(n, 3) - 1
    assert [v["kind"] for v in violations] == ["deadlock"]
