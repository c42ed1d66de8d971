"""BPpy 1.0.4 programs as they are (bpverify.from_bppy): BPpy's published examples (tests/data/bppy, MIT, from
github.com/bThink-BGU/BPpy) checked by bpverify against hand-derived counts and BPpy's own search, and the
deadlock BPpy's verifier misses, replayed in BPpy's own runtime."""

import json
import sys
import textwrap

import pytest
from helpers import ROOT

from bpverify.cli import main

bppy = pytest.importorskip("bppy")
from bppy.analysis.dfs_bprogram_verifier import DFSBProgramVerifier  # noqa: E402
from bppy.utils.dfs import DFSBProgram  # noqa: E402

DATA = ROOT / "tests" / "data" / "bppy"


def check(capsys, *argv):
    code = main(["check", *map(str, argv), "--format", "json"])
    return code, json.loads(capsys.readouterr().out)["results"]


@pytest.fixture
def bppy_dir(monkeypatch):
    """The examples importable by name, as BPpy's own search imports them."""
    monkeypatch.syspath_prepend(str(DATA))
    yield
    for name in ("dining_philosophers", "hot_cold_verification", "tic_tac_toe_priorities"):
        sys.modules.pop(name, None)


def hot_cold_all_counts() -> tuple[int, int]:
    """hot_cold_all by hand: a state is (HOTs, COLDs, last event); an event may follow unless it was the last,
    three of each."""
    seen, todo, transitions = {(0, 0, None)}, [(0, 0, None)], 0
    while todo:
        h, c, last = todo.pop()
        for nxt, ok in (((h + 1, c, "H"), h < 3 and last != "H"), ((h, c + 1, "C"), c < 3 and last != "C")):
            if ok:
                transitions += 1
                if nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
    return len(seen), transitions


@pytest.mark.parametrize("name, counts", [
    ("hello_world", (4, 4)),  # Hello and World in either order: {}, {H}, {W}, {H, W}
    ("hot_cold_bath", (7, 6)),  # COLD, HOT, COLD, HOT, COLD, HOT: one path
    ("hot_cold_all", hot_cold_all_counts()),  # (13, 12)
])
def test_examples_as_published(capsys, name, counts):
    """The module is the example verbatim: its BProgram is the one built under `if __name__ == "__main__":`."""
    code, res = check(capsys, DATA / f"{name}.py")
    r = res[0]
    assert code == 0 and r["verdict"] == "verified" and (r["states"], r["transitions"]) == counts
    assert r["name"] == name


def _bppy_replay(make, trace: list[str]):
    """Run BPpy's own runtime along `trace` (event strings): every event selectable when taken; the tickets
    at the end."""
    program = make()
    program.setup()
    strategy = program.event_selection_strategy
    for step in trace:
        chosen = [e for e in strategy.selectable_events(program.tickets) if e.name == step]
        assert chosen, f"{step} is not selectable in BPpy after the events before it"
        program.advance_bthreads(program.tickets, chosen[0])
    return program


def test_deadlock_bppys_verifier_misses(capsys, bppy_dir):
    import dining_philosophers as dp

    code, res = check(capsys, DATA / "dining_philosophers.py")
    r = res[0]
    init, visited = DFSBProgram(dp.init_bprogram).run()  # BPpy's own product search
    assert (r["states"], r["transitions"]) == (len(visited), sum(len(v.transitions) for v in visited)) == (78, 198)
    assert code == 1 and [v["kind"] for v in r["violations"]] == ["deadlock"]
    trace = r["violations"][0]["trace"]
    assert trace == ["T0L", "T1L", "T2L"]  # every philosopher holds one fork
    end = _bppy_replay(dp.init_bprogram, trace)
    assert not end.event_selection_strategy.selectable_events(end.tickets)
    assert any("request" in t for t in end.tickets)  # a deadlock, not the end of the program
    assert DFSBProgramVerifier(dp.init_bprogram).verify() == (True, None)  # BPpy: no violation


def test_fixed_philosophers_verified(capsys):
    code, res = check(capsys, DATA / "dining_philosophers.py", "-p", "fixed=true")
    # BPpy's DFSBProgram finds the same 239 states and 564 transitions (7 s, so not run here)
    assert code == 0 and (res[0]["states"], res[0]["transitions"]) == (239, 564)


def test_assertion_as_bppy_finds_it(tmp_path, capsys, bppy_dir):
    """hot_cold_verification (verbatim: it runs BPpy's verifier at import, printing, which goes to stderr) has
    two programs: model() picks."""
    for fn in ("bp_gen", "bp_gen_new"):
        (tmp_path / f"{fn}.py").write_text(f"from hot_cold_verification import {fn} as model\n")
    code, res = check(capsys, tmp_path / "bp_gen.py", tmp_path / "bp_gen_new.py")
    bad, good = res
    assert [v["kind"] for v in bad["violations"]] == ["assertion"]
    assert bad["violations"][0]["trace"] == ["COLD", "COLD"]  # BPpy's counterexample: (COLD, COLD)
    assert bad["violations"][0]["bthread"] == "check"
    assert good["verdict"] == "verified"
    code, res = check(capsys, DATA / "hot_cold_verification.py")
    assert code == 2 and "several functions return a BProgram (bp_gen, bp_gen_new)" in res[0]["message"]


def test_tic_tac_toe_ends_in_a_deadlock_bppy_reaches(capsys, bppy_dir):
    """BPpy's tic-tac-toe with priorities: every enabled move is explored (priorities are not modelled); at
    a game's end player_x still requests a move that end_of_game blocks."""
    code, res = check(capsys, DATA / "tic_tac_toe_priorities.py")
    r = res[0]
    assert code == 1 and r["states"] == 75_092 and [v["kind"] for v in r["violations"]] == ["deadlock"]
    trace = r["violations"][0]["trace"]
    assert trace[-1] in ("XWin", "OWin", "Draw")
    import tic_tac_toe_priorities as ttt

    from bpverify.from_bppy import entry

    build, _ = entry(ttt, DATA / "tic_tac_toe_priorities.py")  # the BProgram(...) of its __main__ block

    def make():  # every enabled event, as bpverify explores, rather than the highest priority ones
        program = build()
        program.event_selection_strategy = bppy.SimpleEventSelectionStrategy()
        return program

    end = _bppy_replay(make, trace)
    assert not end.event_selection_strategy.selectable_events(end.tickets)


PROGRAM = '''
import bppy as bp

@bp.thread
def asker():
    yield bp.sync(request=bp.BEvent("ask", {"n": 1}), mustFinish=True)
    yield bp.sync(request=bp.BEvent("done"))

@bp.thread
def stopper():
    e = yield bp.sync(waitFor=bp.EventSet(lambda e: e.name == "ask"))
    assert e.data == {"n": 1}
    yield bp.sync(block=bp.EventSetList([bp.BEvent("done")]))

def model():
    return bp.BProgram(bthreads=[asker(), stopper()], event_selection_strategy=bp.SimpleEventSelectionStrategy())
'''


def test_events_event_sets_and_must_finish(tmp_path, capsys):
    """BEvent data in the event string, the BEvent sent back with its data, EventSet and EventSetList, and
    mustFinish as a hot sync (a deadlock while hot is also a hot terminal state)."""
    (tmp_path / "prog.py").write_text(PROGRAM)
    code, res = check(capsys, tmp_path / "prog.py")
    v = {x["kind"]: x for x in res[0]["violations"]}
    assert res[0]["states"] == 2 and set(v) == {"deadlock"}
    assert v["deadlock"]["trace"] == ["ask(('n',1))"]
    (tmp_path / "hot.py").write_text(PROGRAM.replace('request=bp.BEvent("done")', 'request=bp.BEvent("done"), '
                                                     'mustFinish=True'))
    code, res = check(capsys, tmp_path / "hot.py")
    assert {x["kind"] for x in res[0]["violations"]} == {"deadlock", "hot-terminal"}


@pytest.mark.parametrize("body, message", [
    ("C = bp.choice({1: 0.5, 2: 0.5})\n@bp.thread\ndef t():\n    yield C\n", "yielded a bppy choice"),
    ("@bp.thread\ndef t():\n    yield bp.sync(request=bp.All())\n", "takes a BEvent or a list of BEvents"),
    ("@bp.thread\ndef t():\n    yield 5\n", "yielded 5"),
    ("def t():\n    yield bp.sync(request=bp.BEvent('A'))\n", "was not made by a @bppy.thread function"),
    ("@bp.thread\ndef t():\n    yield bp.sync(request=bp.BEvent(''))\n", "a BEvent needs a non-empty name"),
])
def test_refusals_name_the_problem(tmp_path, capsys, body, message):
    (tmp_path / "bad.py").write_text("import bppy as bp\n" + body + textwrap.dedent('''
        if __name__ == "__main__":
            bp.BProgram(bthreads=[t()], event_selection_strategy=bp.SimpleEventSelectionStrategy()).run()
        '''))
    code, res = check(capsys, tmp_path / "bad.py")
    assert code == 2 and res[0]["verdict"] == "error" and message in res[0]["message"]


def test_without_bppy_installed(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "bppy", None)  # `import bppy` raises ModuleNotFoundError
    (tmp_path / "b.py").write_text("import bppy as bp\n\ndef model():\n    return bp.BProgram()\n")
    code, res = check(capsys, tmp_path / "b.py")
    assert code == 2 and "pip install 'bpverify[bppy]'" in res[0]["message"]


def test_directories_find_bppy_programs():
    from bpverify.models import find_models

    names = {p.name for p in find_models([str(DATA)])}
    assert names == {"hello_world.py", "hot_cold_bath.py", "hot_cold_all.py", "hot_cold_verification.py",
                     "dining_philosophers.py", "tic_tac_toe_priorities.py"}
