"""The compile cache (a hit gives the same tables without compiling; every input of the compile is in the key)
and the record of checks (found from any directory, safe when checks record side by side)."""

import argparse
import json
import sys
import threading
from pathlib import Path

import pytest
from helpers import SMALL_NAV_MODEL

from bpverify import cache, models
from bpverify.cli import main
from bpverify.lts_json import program_to_json
from bpverify.models import compile_model
from bpverify.runtime.commands import add_commands
from bpverify.runtime.monitor import record_verified, verified_path

MODEL = '''from pathlib import Path

from bpverify import BProgram, Event, bthread, sync
from taps_helper import EXTRA

NAMES = Path(__file__).with_name("names.txt")


@bthread
def tap(name, times):
    for _ in range(times):
        yield sync(request=Event(name))


def model(times: int = 2) -> BProgram:
    return BProgram([tap(n, times + EXTRA) for n in NAMES.read_text().split()], name="taps")
'''


@pytest.fixture
def taps(tmp_path, monkeypatch):
    """A model importing a module of its own and reading a data file, and a cache folder of its own."""
    monkeypatch.setenv("BPVERIFY_CACHE", str(tmp_path / "cache"))
    (tmp_path / "taps.py").write_text(MODEL)
    (tmp_path / "taps_helper.py").write_text("EXTRA = 1\n")
    (tmp_path / "names.txt").write_text("a b\n")
    return tmp_path / "taps.py"


def fresh(path: Path, params: dict | None = None, **options) -> models.CompiledModel:
    """`compile_model` as a new process would run it: the model and its modules imported again."""
    for name, module in list(sys.modules.items()):
        if name == "taps_helper" or str(getattr(module, "__file__", "")).startswith(str(path.parent)):
            del sys.modules[name]
    return compile_model(path, params or {}, **options)


def refuse_to_compile(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("compiled although the cache holds the tables")

    monkeypatch.setattr(models, "compile_program", fail)


def test_a_hit_gives_the_same_tables_without_compiling(taps, monkeypatch):
    first = fresh(taps)
    assert not first.cached
    refuse_to_compile(monkeypatch)
    again = fresh(taps)
    assert again.cached and again.used == first.used and again.decl.path == first.decl.path
    assert program_to_json(again.program) == program_to_json(first.program)
    assert again.program.fingerprint() == first.program.fingerprint()
    assert again.program.compile_seconds == first.program.compile_seconds > 0
    assert compile_model(taps, {}).cached  # in this process too


@pytest.mark.parametrize("change", ["model file", "imported module", "data file", "parameter", "limit"])
def test_each_input_of_the_compile_is_in_the_key(taps, change):
    base = fresh(taps)
    assert not base.cached and fresh(taps).cached
    params, options = {}, {}
    if change == "model file":
        taps.write_text(MODEL + "# edited\n")
    elif change == "imported module":
        (taps.parent / "taps_helper.py").write_text("EXTRA = 20\n")
    elif change == "data file":
        (taps.parent / "names.txt").write_text("a b c\n")
    elif change == "parameter":
        params = {"times": 3}
    else:
        options = {"max_bthread_states": 1000}
    changed = fresh(taps, params, **options)
    assert not changed.cached
    same = change in ("model file", "limit")
    assert (changed.program.fingerprint() == base.program.fingerprint()) == same
    assert fresh(taps, params, **options).cached  # the new entry is stored


@pytest.mark.parametrize("damage", [b"not a pickle", None])
def test_a_corrupt_entry_is_a_miss(taps, damage):
    first = fresh(taps)
    (entry,) = (taps.parent / "cache").glob("*.pickle")
    data = entry.read_bytes()
    entry.write_bytes(damage if damage is not None else data[:len(data) // 2])
    again = fresh(taps)
    assert not again.cached and again.program.fingerprint() == first.program.fingerprint()
    assert fresh(taps).cached


def test_off_disables_the_cache(taps, monkeypatch):
    monkeypatch.setenv("BPVERIFY_CACHE", "off")
    calls = []
    compile_program = models.compile_program
    monkeypatch.setattr(models, "compile_program", lambda *a, **k: calls.append(1) or compile_program(*a, **k))
    assert not fresh(taps).cached and not fresh(taps).cached and len(calls) == 2
    assert cache.compiled_folder() is None and not (taps.parent / "cache").exists()


def test_a_folder_others_can_write_is_not_used(taps):
    folder = taps.parent / "cache"
    folder.mkdir(mode=0o700)
    folder.chmod(0o777)
    assert cache.compiled_folder() is None
    assert not fresh(taps).cached and not fresh(taps).cached and not list(folder.iterdir())


def test_run_finds_the_check_from_another_directory_and_does_not_compile(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("BPVERIFY_CACHE", str(tmp_path / "cache"))
    small = tmp_path / "small_nav.py"
    small.write_text(SMALL_NAV_MODEL)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    monkeypatch.chdir(tmp_path / "a")
    assert main(["check", str(small)]) == 0
    assert verified_path() == tmp_path / "cache" / "verified.json" and not (tmp_path / "a" / ".bpverify").exists()
    refuse_to_compile(monkeypatch)
    monkeypatch.chdir(tmp_path / "b")
    parser = argparse.ArgumentParser(prog="bpverify")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["run", "../small_nav.py", "--format", "json"])
    capsys.readouterr()
    assert args.func(args) == 0
    assert json.loads(capsys.readouterr().out)["outcome"] == "reached_goal"


class Contents:
    """A stand-in for a compiled program: the record reads only its fingerprint."""

    def __init__(self, n: int):
        self.n = n

    def fingerprint(self) -> str:
        return f"contents-{self.n}"


def test_checks_recorded_side_by_side_are_all_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("BPVERIFY_CACHE", str(tmp_path / "cache"))
    result = {"model": "m.py", "verdict": "verified", "complete": True}
    threads = [threading.Thread(target=lambda n=n: [record_verified(Contents(n * 10 + k), result) for k in range(5)])
               for n in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(json.loads(verified_path().read_text())) == 40


def test_a_module_rewritten_alike_after_its_import_still_lets_the_tables_be_stored(taps, tmp_path_factory):
    """A project module written and imported while the process runs (as generated test programs are) is the
    code of its file; rewritten with the same bytes it still is. Edited since its import it is not: nothing
    is stored then, since the tables could be of the old code."""
    elsewhere = tmp_path_factory.mktemp("elsewhere")  # not below the model's folder: `fresh` keeps it imported
    helper = elsewhere / "unrelated_helper.py"
    helper.write_text("Y = 1\n")
    sys.path.insert(0, str(elsewhere))
    try:
        __import__("unrelated_helper")
        assert not fresh(taps).cached and fresh(taps).cached  # stored, then found
        helper.write_text("Y = 1\n")
        assert fresh(taps, {"times": 3}).cached is False and fresh(taps, {"times": 3}).cached
        helper.write_text("Y = 2\n")  # the module in this process is no longer its file
        assert fresh(taps, {"times": 4}).cached is False and fresh(taps, {"times": 4}).cached is False
    finally:
        sys.path.remove(str(elsewhere))
        sys.modules.pop("unrelated_helper", None)
