"""`bpverify check` and `export`: output formats, EXPECT, exit codes, parameters, errors as results."""

import json
import re
import shutil
import subprocess
import textwrap
import xml.etree.ElementTree as ET

import pytest
from helpers import CONFORMANCE, ROOT

from bpverify.cli import main
from bpverify.models import find_models

MODELS = ROOT / "models"


def run(capsys, *argv):
    code = main(list(map(str, argv)))
    out = capsys.readouterr()
    return code, out.out, out.err


def results(capsys, *argv):
    code, out, _ = run(capsys, *argv, "--format", "json")
    return code, json.loads(out)["results"]


def test_models_directory_passes(capsys):
    code, res = results(capsys, "check", str(MODELS))
    assert code == 0 and all(r["expected"] for r in res) and len(res) == 17
    assert {r["name"] for r in res} >= {"hot-cold-3", "tictactoe", "bpjs-philosophers-5", "nav-crossing",
                                         "nav-berlin-32", "two-taps"}


def test_json_fields(capsys):
    code, res = results(capsys, "check", CONFORMANCE / "deadlock_and_fail.py")
    r = res[0]
    assert code == 1  # violations and no EXPECT
    for key in ("model", "name", "params", "verdict", "complete", "states", "transitions", "seconds",
                "expected", "message", "violations"):
        assert key in r
    assert r["verdict"] == "violation" and r["complete"] and r["expected"] is None
    v = {x["kind"]: x for x in r["violations"]}
    assert v["deadlock"]["trace"] == ["A"] and v["assertion"]["trace"] == ["B"]
    assert v["assertion"]["bthread"] == "chooser" and v["assertion"]["message"] == "took B"
    assert set(v["deadlock"]) >= {"kind", "trace", "message", "bthread", "cycle_start"}


def test_expect_mismatch_fails(tmp_path, capsys):
    src = (MODELS / "hot_cold.py").read_text().replace('EXPECT = "verified"', 'EXPECT = ["deadlock"]')
    (tmp_path / "hc.py").write_text(src)
    code, res = results(capsys, "check", tmp_path / "hc.py")
    assert code == 1 and res[0]["expected"] is False and res[0]["verdict"] == "verified"


def test_params_json_literals_and_type_hints(capsys):
    code, res = results(capsys, "check", MODELS / "philosophers.py", "-p", "n=3")
    assert res[0]["params"] == {"n": 3} and res[0]["states"] == 26
    code, res = results(capsys, "check", MODELS / "philosophers.py", "-p", "n=true")
    assert code == 2 and res[0]["verdict"] == "error" and "does not fit" in res[0]["message"]
    code, res = results(capsys, "check", MODELS / "philosophers.py", "-p", "m=3")
    assert code == 2 and "no parameter 'm'" in res[0]["message"] and res[0]["states"] is None


def test_bool_params_accept_python_spelling(tmp_path, capsys):
    (tmp_path / "flag.py").write_text(
        "from bpverify import BProgram, Event, bthread, sync\n"
        "@bthread\ndef b(flag):\n    yield sync(request=Event('on' if flag else 'off'))\n"
        "def model(guard_on: bool = True) -> BProgram:\n    return BProgram([b(guard_on)], name='flag')\n")
    for spelling in ("false", "False"):
        code, res = results(capsys, "check", tmp_path / "flag.py", "-p", f"guard_on={spelling}")
        assert code == 0 and res[0]["params"] == {"guard_on": False}


def test_incomplete_exits_2(capsys):
    code, res = results(capsys, "check", MODELS / "philosophers_fixed.py", "--max-states", "10")
    assert code == 2 and res[0]["verdict"] == "incomplete" and not res[0]["complete"]
    assert "max_states" in res[0]["message"]


def test_violation_before_limit_is_violation(capsys):
    code, res = results(capsys, "check", MODELS / "broken_clearance.py", "--max-states", "1")
    assert res[0]["verdict"] == "violation"


def test_fail_fast_and_check(capsys):
    code, res = results(capsys, "check", CONFORMANCE / "deadlock_and_fail.py", "--fail-fast")
    assert len(res[0]["violations"]) >= 1 and not res[0]["complete"]
    code, res = results(capsys, "check", CONFORMANCE / "deadlock_and_fail.py", "--check", "safety")
    assert [v["kind"] for v in res[0]["violations"]] == ["assertion"]


def test_priority_strategy_flag(capsys):
    code, res = results(capsys, "check", CONFORMANCE / "priority_pick.py", "--strategy", "priority")
    assert code == 0 and res[0]["verdict"] == "verified" and res[0]["states"] == 2


def test_errors_are_results_not_tracebacks(tmp_path, capsys):
    (tmp_path / "bad.py").write_text("def model():\n    return 1 / 0\n")
    (tmp_path / "broken.json").write_text('{"format": "bpverify-lts/1", "events": ["a"], "bthreads": '
                                          '[{"name": "x", "states": [{"request": ["b"]}]}]}')
    code, res = results(capsys, "check", tmp_path)
    assert code == 2
    msgs = {r["model"].rsplit("/", 1)[-1]: r["message"] for r in res}
    assert "bad.py:2" in msgs["bad.py"] and "ZeroDivisionError" in msgs["bad.py"]
    assert "b-thread 'x', state 0" in msgs["broken.json"] and "'b'" in msgs["broken.json"]


def test_text_counterexample_shows_last_step(capsys):
    code, out, _ = run(capsys, "check", MODELS / "broken_clearance.py", "-v")
    assert code == 0
    assert "requests takeoff" in out and "blocks takeoff" in out


def test_as_expected_is_one_line_unless_verbose(capsys):
    """A model that fails as expected gets one line (its kinds and trace lengths); -v shows the traces."""
    code, out, _ = run(capsys, "check", MODELS / "philosophers.py", "-p", "n=3")
    assert code == 0 and out.splitlines() == [out.splitlines()[0], "1 of 1 models passed"]
    assert "deadlock (as expected)" not in out and "(as expected)" in out and "; deadlock in 3 events" in out
    code, out, _ = run(capsys, "check", MODELS / "philosophers.py", "-p", "n=3", "-v")
    assert "at the last state:" in out and "       1. take(0,0)" in out


def test_json_has_version_and_last_state(capsys):
    from bpverify import __version__

    code, out, _ = run(capsys, "check", MODELS / "philosophers.py", "-p", "n=3", "--format", "json")
    doc = json.loads(out)
    assert doc["tool"] == "bpverify" and doc["version"] == __version__
    last = doc["results"][0]["violations"][0]["last_state"]
    # the deadlock: each philosopher holds its left fork and requests its right one, which its fork blocks
    assert [b["requests"] for b in last if b["bthread"].startswith("philosopher")] == \
        [["take(0,1)"], ["take(1,2)"], ["take(2,0)"]]
    blocked = sorted(e for b in last for e in b["blocks"])
    assert blocked == ["take(0,1)", "take(1,2)", "take(2,0)"]
    code, out, _ = run(capsys, "check", MODELS / "philosophers.py", "-p", "n=3", "-v")
    for b in last:
        assert f"{b['bthread']} [{b['state']}]: " in out


def test_check_help_lists_exit_codes_and_every_option_has_help():
    from bpverify.cli import build_parser

    parser = build_parser()
    assert "exit codes:" in parser._subparsers._group_actions[0].choices["check"].format_help()
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"


def test_old_spellings_of_experiment_still_parse(capsys):
    from bpverify.cli import build_parser
    from bpverify.runtime.commands import experiment_args

    parse = build_parser().parse_args
    new = experiment_args(parse(["experiment", "m.py", "-o", "d"]))
    old = experiment_args(parse(["experiment", "--model", "m.py", "--out", "d"]))
    assert (new.model, new.out) == (old.model, old.out) == ("m.py", "d")
    assert "--model is deprecated" in capsys.readouterr().err
    assert experiment_args(parse(["experiment"])).model.endswith("nav_scenario.py")


def test_junit(capsys):
    code, out, _ = run(capsys, "check", MODELS / "hot_cold.py", CONFORMANCE / "hot_deadlock.py",
                       "--format", "junit")
    suite = ET.fromstring(out)
    assert suite.get("tests") == "2" and suite.get("failures") == "1"
    assert code == 1


def test_export_round_trip_every_model(tmp_path, capsys):
    for model in (m for m in find_models([str(MODELS)]) if not m.name.startswith("nav_")):
        out = tmp_path / (model.stem + ".json")
        assert main(["export", str(model), "--to", "json", "-o", str(out)]) == 0
        _, a = results(capsys, "check", model)
        _, b = results(capsys, "check", out)
        keep = ("verdict", "states", "transitions", "violations", "expected")
        assert {k: a[0][k] for k in keep} == {k: b[0][k] for k in keep}, model.name


def test_a_program_without_bthreads_is_an_error(capsys):
    code, res = results(capsys, "check", MODELS / "philosophers.py", "-p", "n=0")
    assert code == 2 and res[0]["message"].endswith("model(n=0) returned a program with no b-threads")


def test_missing_path(capsys):
    code, _, err = run(capsys, "check", "no/such/dir")
    assert code == 2 and "no such file" in err


@pytest.mark.parametrize("argv", [["check"], ["check", "x", "--check", "speed"], ["frobnicate"]])
def test_usage_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2


def test_warns_when_system_blocks_environment(tmp_path, capsys):
    (tmp_path / "waits.py").write_text(
        "from bpverify import BProgram, Event, bthread, sync\n"
        "@bthread(env=True)\ndef world():\n    yield sync(request=Event('gust'))\n"
        "@bthread\ndef uav():\n    yield sync(request=Event('fly'), block=Event('gust'))\n"
        "def model() -> BProgram:\n    return BProgram([world(), uav()], name='waits')\n")
    code, res = results(capsys, "check", tmp_path / "waits.py")
    assert any("uav blocks environment event(s) gust" in w for w in res[0]["warnings"])
    code, out, _ = run(capsys, "check", tmp_path / "waits.py")
    assert "warning: system b-thread uav blocks" in out


REDUCIBLE = """
from bpverify import BProgram, Event, bthread, sync

A, B, C = Event("A"), Event("B"), Event("C")


@bthread
def choose():
    e = yield sync(request=[A, B])
    x = str(e)  # two reported states (x = 'A', x = 'B') with one future
    del e
    yield sync(request=C)


def model():
    return BProgram([choose()], name="reducible")
"""


def test_reduce_flag_names_the_reduction(capsys, tmp_path):
    model = tmp_path / "reducible.py"
    model.write_text(REDUCIBLE)
    _, full = results(capsys, "check", model)
    code, red = results(capsys, "check", model, "--reduce")
    assert full[0]["states"] == 4 and red[0]["states"] == 3  # start, after A, after B (merged), done
    assert code == 0 and red[0]["verdict"] == full[0]["verdict"] == "verified"  # it ends: every b-thread done
    assert {p["reduction"] for p in red[0]["passes"]} == {"bisimulation"}
    assert {p["reduction"] for p in full[0]["passes"]} == {None}


def test_promela_export_has_one_step_per_requested_event(tmp_path, capsys):
    out = tmp_path / "p.pml"
    assert main(["export", str(MODELS / "philosophers.py"), "-p", "n=3", "--to", "promela", "-o", str(out)]) == 0
    text = out.read_text()
    assert text.count(":: d_step") == 12 and "active proctype product()" in text  # 6 takes, 6 puts


@pytest.mark.skipif(not (shutil.which("spin") and shutil.which("gcc")), reason="needs SPIN's spin and gcc on PATH")
def test_spin_stores_the_products_states(tmp_path):
    assert main(["export", str(MODELS / "philosophers.py"), "-p", "n=3", "--to", "promela",
                 "-o", str(tmp_path / "p.pml")]) == 0
    subprocess.run(["spin", "-a", "p.pml"], cwd=tmp_path, check=True, capture_output=True)
    subprocess.run(["gcc", "-O2", "-DSAFETY", "-DNOREDUCE", "-o", "pan", "pan.c"], cwd=tmp_path, check=True)
    res = subprocess.run(["./pan", "-E", "-A"], cwd=tmp_path, capture_output=True, text=True).stdout
    assert " 26 states, stored" in res


@pytest.mark.parametrize("where", ["import", "model", "bthread"])
def test_sys_exit_in_a_model_is_an_error_not_an_exit(tmp_path, capsys, where):
    """`sys.exit(0)` at import, in model() or in a b-thread: exit 2 with the file and line, and the other
    models of the run are still checked."""
    bad = tmp_path / "quits.py"
    body = {"import": "sys.exit(0)\n", "model": "", "bthread": ""}[where]
    bad.write_text("import sys\nfrom bpverify import BProgram, Event, bthread, sync\n" + body + textwrap.dedent(f'''
        @bthread
        def quitter():
            yield sync(request=Event("A"))
            {"sys.exit(0)" if where == "bthread" else "pass"}

        def model():
            {"sys.exit(0)" if where == "model" else "pass"}
            return BProgram([quitter()])
        '''))
    good = MODELS / "hot_cold.py"
    code, res = results(capsys, "check", str(bad), str(good))
    assert code == 2 and [r["verdict"] for r in res] == ["error", "verified"]
    assert "SystemExit" in res[0]["message"] and "quits.py:" in res[0]["message"]


def test_an_internal_error_is_a_result_not_a_traceback(monkeypatch, capsys):
    import bpverify.check as check

    def broken(*args, **kwargs):
        raise AttributeError("a bug")

    monkeypatch.setattr(check, "_check_model", broken)
    code, res = results(capsys, "check", str(MODELS / "hot_cold.py"))
    assert code == 2 and res[0]["verdict"] == "error"
    assert res[0]["message"].startswith("internal error: AttributeError: a bug")


def test_version(capsys):
    import bpverify

    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out == f"bpverify {bpverify.__version__}\n"


def _fenced(text: str, lang: str) -> list[str]:
    """The bodies of the ```lang blocks of a Markdown text."""
    return re.findall(rf"^```{lang}\n(.*?)^```", text, re.S | re.M)


def test_readme_example_is_the_shipped_model():
    """README's first example is models/two_taps.py, verbatim; docs/SEMANTICS.md's JSON example is
    docs/examples/taps.json, verbatim (both are checked by the commands the docs show)."""
    readme = (ROOT / "README.md").read_text()
    assert (MODELS / "two_taps.py").read_text() in _fenced(readme, "python")
    semantics = (ROOT / "docs" / "SEMANTICS.md").read_text()
    assert (ROOT / "docs" / "examples" / "taps.json").read_text() in _fenced(semantics, "json")
