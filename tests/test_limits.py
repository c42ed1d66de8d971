"""Limits and feedback of `bpverify check`: --max-seconds through import, model(), compile and exploration
(wall time measured on a fresh process), the step limit, argument checks, compile progress and -v."""

import io
import json
import os
import subprocess
import sys
import time

import pytest
from helpers import ROOT

import bpverify.check
import bpverify.models
from bpverify.check import CheckOptions, check_model
from bpverify.cli import Progress, main
from bpverify.explorer.result import Exploration
from bpverify.limits import TimeLimit, Watchdog, deadline_after
from bpverify.models import compile_model

HEAD = "from bpverify import BProgram, Event, bthread, sync\n"
GOOD = HEAD + "EXPECT = 'verified'\n@bthread\ndef a():\n    yield sync(request=Event('A'))\n" \
              "def model():\n    return BProgram([a()], name='good')\n"
MODELS = {
    "loop_import.py": HEAD + "while True:\n    pass\ndef model():\n    return BProgram([], name='x')\n",
    "loop_model.py": HEAD + "def model():\n    while True:\n        pass\n",
    "loop_compile.py": HEAD + "@bthread\ndef count():\n    i = 0\n    while True:\n"
                       "        yield sync(request=Event('tick'))\n        i += 1\n"
                       "def model():\n    return BProgram([count()], name='count')\n",
    "spin.py": HEAD + "@bthread\ndef spin():\n    yield sync(request=Event('A'))\n    while True:\n        pass\n"
               "def model():\n    return BProgram([spin()], name='spin')\n",
}


def cli(tmp_path, *argv) -> tuple[int, list[dict], str, float]:
    """`bpverify check ... --format json` in a fresh process: (exit code, results, stderr, wall seconds)."""
    env = {**os.environ, "BPVERIFY_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "bpverify.cli", "check", *map(str, argv), "--format", "json"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=30)
    wall = time.monotonic() - t0
    return p.returncode, json.loads(p.stdout)["results"] if p.stdout else [], p.stderr, wall


@pytest.fixture
def startup(tmp_path_factory) -> float:
    """Wall seconds of a trivial check in a fresh process, beyond the 0.5 s it takes on an idle machine
    (a loaded machine starts Python slower; the limits are measured past that), taken just before each
    test: the load changes while the suite runs."""
    folder = tmp_path_factory.mktemp("startup")
    (folder / "good.py").write_text(GOOD)
    return max(0.0, cli(folder, folder / "good.py")[3] - 0.5)


@pytest.fixture
def files(tmp_path):
    for name, src in {**MODELS, "good.py": GOOD}.items():
        (tmp_path / name).write_text(src)
    return tmp_path


@pytest.mark.parametrize("name, doing, lines", [("loop_import.py", "importing the model", (2, 3)),
                                                ("loop_model.py", "calling model()", (3, 4)),
                                                ("loop_compile.py", "compiling", ())])
def test_max_seconds_covers_loading(files, startup, name, doing, lines):
    code, res, err, wall = cli(files, files / name, files / "good.py", "--max-seconds", "1")
    # the limit and a second past it, the good model's check and Python's start: all slower on a loaded
    # machine by about what the start is (3.13 s against 2.5 + 0.61 in a clean-clone CI run at load 3)
    assert code == 2 and wall < 2.5 + 1.5 * startup, (wall, err)
    assert "Traceback" not in err
    bad, good = res
    wheres = [f"{files / name}:{line}" for line in lines] or [str(files / name)]  # the loop's line
    assert bad["verdict"] == "error"
    assert bad["message"] in [f"{where}: stopped at --max-seconds=1 while {doing}" for where in wheres]
    assert good["verdict"] == "verified"  # the next model gets its own second


def test_step_limit(files, startup):
    code, res, err, wall = cli(files, files / "spin.py", "--max-step-seconds", "0.3")
    assert code == 2 and wall < 2.5 + startup, (wall, err)
    message = res[0]["message"]
    assert res[0]["verdict"] == "error" and "b-thread spin" in message and str(files / "spin.py:") in message
    assert "more than 0.3 s without yielding" in message


def test_exploration_limit_is_incomplete(tmp_path, startup):
    (tmp_path / "wide.py").write_text(HEAD + "@bthread\ndef c(k):\n    for i in range(30):\n"
                                      "        yield sync(request=Event('inc', (k,)))\n"
                                      "def model():\n    return BProgram([c(k) for k in range(6)], name='wide')\n")
    code, res, err, wall = cli(tmp_path, tmp_path / "wide.py", "--max-seconds", "0.5")
    assert code == 2 and wall < 2.0 + startup, (wall, err)
    assert res[0]["verdict"] == "incomplete" and res[0]["states"] > 0


def test_watchdog_stops_an_exploration_that_does_not_stop(files, monkeypatch):
    def stuck(program, settings) -> Exploration:
        while True:
            pass

    monkeypatch.setitem(bpverify.check.ENGINES, "vector", stuck)
    t0 = time.monotonic()
    r = check_model(files / "good.py", {}, CheckOptions(max_seconds=0.3))
    assert time.monotonic() - t0 < 0.3 + bpverify.check.GRACE + 0.3
    assert r.verdict == "incomplete" and r.expected is False and "while exploring" in r.message


def test_nested_watchdog_keeps_the_earlier_deadline():
    t0 = time.monotonic()
    with pytest.raises(TimeLimit), Watchdog(deadline_after(0.3)), Watchdog(deadline_after(10)):
        while True:
            pass
    assert time.monotonic() - t0 < 0.6


@pytest.mark.parametrize("option", ["--max-states", "--max-seconds", "--max-memory", "--max-bthread-states",
                                    "--max-step-seconds"])
@pytest.mark.parametrize("value", ["0", "-1"])
def test_limits_must_be_positive(capsys, option, value):
    with pytest.raises(SystemExit) as exit_:
        main(["check", "x.py", option, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2 and err[-1].startswith(f"bpverify check: error: argument {option}: expected")


@pytest.mark.parametrize("option", ["--runs", "--jobs"])
def test_experiment_counts_are_checked_first(capsys, option):
    t0 = time.monotonic()
    assert main(["experiment", option, "0"]) == 2
    assert "must be at least 1" in capsys.readouterr().err and time.monotonic() - t0 < 1


def test_compile_progress_reaches_the_compiler_only_on_a_miss(tmp_path, monkeypatch):
    (tmp_path / "steps.py").write_text(HEAD + "@bthread\ndef c():\n    for i in range(1100):\n"
                                       "        yield sync(request=Event('tick'))\n"
                                       "def model():\n    return BProgram([c()], name='steps')\n")
    calls = []
    m = compile_model(tmp_path / "steps.py", {}, progress=lambda *a: calls.append(a))
    assert not m.cached and calls and calls[0] == ("c", calls[0][1], 1024)
    calls.clear()  # a hit (in a long test session the cache may decline to store: stale modules elsewhere)
    monkeypatch.setattr(bpverify.models, "cached_compile", lambda path, used, fn, **kw: (m.program, True))
    assert compile_model(tmp_path / "steps.py", {}, progress=lambda *a: calls.append(a)).cached and not calls


def test_progress_line():
    out = io.StringIO()
    p = Progress("models/x.py", out)
    p.compiling("navigator", 10, 1024)  # before a second: nothing
    assert out.getvalue() == ""
    p.started -= 2
    p.compiling("navigator", 12345, 2048)
    assert "\rmodels/x.py: compiling navigator: 12,345 local states, " in out.getvalue()
    assert "transitions/s" in out.getvalue()
    p.done()
    assert out.getvalue().endswith("\r\x1b[K")


def test_verbose(files, capsys, monkeypatch):
    code = main(["check", str(files / "good.py"), "-v"])
    out = capsys.readouterr()
    assert code == 0 and f"{files / 'good.py'}: compiled in" in out.err
    assert "b-thread a: 2 states, 1 local transitions" in out.err and "compiled in" not in out.out
    monkeypatch.setattr(bpverify.models, "cached_compile", lambda path, used, fn, **kw: (fn(), True))
    main(["check", str(files / "good.py"), "-v"])
    assert "tables from the compile cache" in capsys.readouterr().err
