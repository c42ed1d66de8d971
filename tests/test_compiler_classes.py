"""One test per class of compiler bug an independent review found, each a hand-written program whose correct
result is derived by hand (and agrees with the oracle of unfold.py), in both compile modes."""

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from bthread_gen import load_source
from helpers import MODES, ROOT, summary
from programs import naive_explore
from unfold import unfold_program

from bpverify import CompileError
from bpverify.cli import main
from bpverify.compiler import compile_program
from bpverify.lts_json import program_to_json

HEAD = '''import dataclasses
import os
import random
import secrets
import time
import uuid

from bpverify import BProgram, Event, EventSet, bthread, sync

A, B, C, D = Event("A"), Event("B"), Event("C"), Event("D")
'''


def load(body: str, stem: str = "case"):
    """The module of HEAD + `body` (which defines b-threads and `model()`), from a real file."""
    return load_source(HEAD + textwrap.dedent(body), stem)


def checked(module, resume: bool) -> dict:
    """The reference engine's summary of the compiled program, after checking that the oracle agrees."""
    got = summary(compile_program(module.model(), resume=resume))
    doc, _ = unfold_program(module.model())
    want = naive_explore(doc)
    assert (got["states"], got["transitions"], got["kinds"]) == (want["states"], want["transitions"], want["kinds"])
    assert {k: t for k, t in got["traces"].items() if k != "hot-cycle"} == want["traces"]
    return got


def one_thread(body: str) -> str:
    return textwrap.dedent(body) + "\n\ndef model():\n    return BProgram([t()], name='case')\n"


# -- 1. lossy state keys: what the b-thread later observes must not be merged away -------------------------
LOSSY = {
    "dict-order": '''
        @bthread
        def t():
            d = {}
            if (yield sync(request=[A, B])) == A:
                d["a"] = 0
                d["b"] = 0
            else:
                d["b"] = 0
                d["a"] = 0
            yield sync(request=C)
            assert next(iter(d)) == "a", "b came first"
        ''',
    "set-order": '''
        @bthread
        def t():
            s = set()
            if (yield sync(request=[A, B])) == A:
                s.add(1)
                s.add(9)
            else:
                s.add(9)
                s.add(1)
            yield sync(request=C)
            assert next(iter(s)) == 1, "9 came first"
        ''',
    "int-float-bool": '''
        @bthread
        def t():
            x = {A: 1, B: 1.0, D: True}[(yield sync(request=[A, B, D]))]
            yield sync(request=C)
            assert repr(x) == "1", "not the int"
        ''',
    "list-tuple": '''
        @bthread
        def t():
            x = [1] if (yield sync(request=[A, B])) == A else (1,)
            yield sync(request=C)
            assert isinstance(x, list), "a tuple"
        ''',
    "aliasing": '''
        @bthread
        def t():
            p = [0]
            q = [0] if (yield sync(request=[A, B])) == A else p
            yield sync(request=C)
            q.append(1)
            assert p == [0], "p changed through q"
        ''',
    "dataclass-extra-attribute": '''
        @dataclasses.dataclass
        class Point:
            x: int


        @bthread
        def t():
            p = Point(1)
            if (yield sync(request=[A, B])) == B:
                p.tag = "set outside the fields"
            yield sync(request=C)
            assert not hasattr(p, "tag"), "tagged"
        ''',
}


@MODES
@pytest.mark.parametrize("case", sorted(LOSSY))
def test_lossy_keys_are_violations(case, resume):
    # the second branch (B) is the one that fails: a merge that keeps the first branch's generator hides it
    got = checked(load(one_thread(LOSSY[case]), case.replace("-", "_")), resume)
    assert got["kinds"] == ["assertion"]
    assert got["traces"]["assertion"] == ["B", "C"]
    assert got["states"] == 5  # initial, after A, after B (same key as after A, another future), done, fail


# -- 2. EventSets are evaluated at the yield, before the generator changes what they read --------------------
LATE_BLOCK = {"closure": ("armed = False", "lambda ev: armed and ev == B", "armed = True"),
              "default-argument": ("armed = [False]", "lambda ev, a=armed: a[0] and ev == B", "armed[0] = True")}


@MODES
@pytest.mark.parametrize("idiom", sorted(LATE_BLOCK))
def test_block_evaluated_at_the_yield_no_false_verified(idiom, resume):
    init, pred, change = LATE_BLOCK[idiom]
    got = checked(load(one_thread(f'''
        @bthread
        def t():
            yield sync(request=C)
            {init}
            e = yield sync(request=[A, B], block=EventSet({pred}))
            {change}
            assert e != B, "took B"
            yield sync(request=D)
        '''), "late_block"), resume)
    assert got["kinds"] == ["assertion"] and got["traces"]["assertion"] == ["C", "B"]


LATE_OPEN = {"closure": ("shut = True", "lambda ev: not shut", "shut = False"),
             "default-argument": ("shut = [True]", "lambda ev, s=shut: not s[0]", "shut[0] = False")}


@MODES
@pytest.mark.parametrize("idiom", sorted(LATE_OPEN))
def test_block_evaluated_at_the_yield_no_false_deadlock(idiom, resume):
    init, pred, change = LATE_OPEN[idiom]
    got = checked(load(one_thread(f'''
        @bthread
        def t():
            yield sync(request=C)
            {init}
            yield sync(request=[A, B], block=EventSet({pred}))
            {change}
            yield sync(request=D)
        '''), "late_open"), resume)
    # C, then A or B (one state after either), then D: 4 product states, 4 transitions
    assert got["kinds"] == [] and (got["states"], got["transitions"]) == (4, 4)


LATE_WAIT = {"closure": ("seen = []", "lambda ev: ev == B and ev not in seen"),
             "default-argument": ("seen = []", "lambda ev, s=seen: ev == B and ev not in s")}


@MODES
@pytest.mark.parametrize("idiom", sorted(LATE_WAIT))
def test_wait_for_evaluated_at_the_yield(idiom, resume):
    init, pred = LATE_WAIT[idiom]
    got = checked(load(f'''
        @bthread
        def watcher():
            yield sync(request=C)
            {init}
            e = yield sync(request=A, wait_for=EventSet({pred}))
            seen.append(B)
            assert e != B, "B happened"


        @bthread
        def late():
            yield sync(wait_for=C)
            yield sync(request=B)


        def model():
            return BProgram([watcher(), late()], name="case")
        ''', "late_wait"), resume)
    assert got["kinds"] == ["assertion"] and got["traces"]["assertion"] == ["C", "B"]


# -- 3. a suspended b-thread's `finally` does not run while it matters ------------------------------------
FINALLY = {"closure": ("shut = True", "lambda ev: shut and ev == A", "shut = False"),
           "default-argument": ("shut = [True]", "lambda ev, s=shut: s[0] and ev == A", "shut[0] = False")}


@MODES
@pytest.mark.parametrize("idiom", sorted(FINALLY))
def test_finally_does_not_run_while_suspended(idiom, resume):
    init, pred, change = FINALLY[idiom]
    got = checked(load(one_thread(f'''
        @bthread
        def t():
            yield sync(request=C)
            {init}
            try:
                yield sync(request=A, block=EventSet({pred}))
            finally:
                {change}
        '''), "finally"), resume)
    assert got["kinds"] == ["deadlock"] and got["traces"]["deadlock"] == ["C"]


# -- 4. shared mutable state and nondeterminism are refused ------------------------------------------------
SHARED = {
    "global-object": ('''
        class Config:
            pass


        CONFIG = Config()
        CONFIG.count = 0


        @bthread
        def counter():
            yield sync(request=A)
            CONFIG.count += 1
            yield sync(request=B)


        def model():
            return BProgram([counter()])
        ''', r"global CONFIG|CONFIG"),
    "class-attribute": ('''
        class Counter:
            n = 0


        @bthread
        def counter():
            yield sync(request=A)
            Counter.n += 1
            yield sync(request=B)


        def model():
            return BProgram([counter()])
        ''', r"Counter"),
    "argument": ('''
        @bthread
        def counter(box):
            yield sync(request=A)
            box.append(1)
            yield sync(request=B)


        def model():
            return BProgram([counter([])])
        ''', r"argument 0|argument box|\bbox\b"),
    "closure": ('''
        def make():
            box = []

            @bthread
            def counter():
                yield sync(request=A)
                box.append(1)
                yield sync(request=B)

            return counter


        def model():
            return BProgram([make()()])
        ''', r"closure variable box|\bbox\b"),
    "global-dict-through-helper": ('''
        STATS = {}


        def bump():
            STATS["n"] = STATS.get("n", 0) + 1


        @bthread
        def counter():
            yield sync(request=A)
            bump()
            yield sync(request=B)


        def model():
            return BProgram([counter()])
        ''', r"global STATS|STATS"),
}
RANDOM = {
    "random": ("assert random.random() < 0.5, 'unlucky'", r"random"),
    "time": ("assert time.time() > 0, 'before 1970'", r"time"),
    "urandom": ("assert os.urandom(1) is not None, 'no bytes'", r"urandom"),
    "uuid": ("assert uuid.uuid4() is not None, 'no id'", r"uuid"),
    "secrets": ("assert secrets.randbelow(2) >= 0, 'negative'", r"secrets"),
}


def _random_case(call: str) -> str:
    return f'''
        @bthread
        def counter():
            yield sync(request=A)
            {call}


        def model():
            return BProgram([counter()])
        '''


REFUSED = {**{k: v for k, v in SHARED.items()}, **{k: (_random_case(c), r) for k, (c, r) in RANDOM.items()},
           "identity-local": ('''
        @bthread
        def counter():
            token = object()
            yield sync(request=A)


        def model():
            return BProgram([counter()])
        ''', r"token")}


def _refusal(module, resume: bool) -> str:
    with pytest.raises(CompileError) as info:
        compile_program(module.model(), resume=resume)
    return str(info.value)


def _names_it(message: str, what: str, module) -> None:
    assert re.search(r"b-thread counter", message), message
    assert re.search(what, message), message
    assert re.search(re.escape(module.__file__) + r":\d+", message), message
    assert "\n" not in message.strip(), message


@MODES
@pytest.mark.parametrize("case", sorted(REFUSED))
def test_refused(case, resume):
    text, what = REFUSED[case]
    module = load(text, case.replace("-", "_"))
    for _ in range(5 if case in RANDOM else 1):  # a random outcome must be refused every time
        _names_it(_refusal(module, resume), what, module)


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_refused_by_the_cli(case, capsys):
    text, what = REFUSED[case]
    module = load(text, case.replace("-", "_"))
    assert main(["check", module.__file__]) == 2
    out = capsys.readouterr()
    assert "Traceback" not in out.out + out.err
    lines = [line for line in (out.out + out.err).splitlines() if re.search(r"b-thread counter", line)]
    assert len(lines) == 1 and re.search(what, lines[0]), out


def test_cli_refusal_in_a_fresh_process():
    module = load(SHARED["global-object"][0], "global_object_cli")
    run = subprocess.run([sys.executable, "-m", "bpverify.cli", "check", module.__file__], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2, run
    assert "Traceback" not in run.stdout + run.stderr
    assert re.search(r"b-thread counter.*CONFIG|CONFIG.*b-thread counter", run.stdout + run.stderr)


# Shared state that one branch leaves behind for another: the path through A writes it once, and the path
# through B, explored after it in the same process, would read it. Alone, the B path fails.
BRANCH_LEFT = {  # (module-level setup, what the A path writes, what the B path asserts, what the refusal names)
    "environment-variable": ("", "os.environ['BPV_BRANCH_FLAG'] = '1'", "os.environ.get('BPV_BRANCH_FLAG') == '1'",
                             r"global environ of module os"),
    "library-module-attribute": ("", "textwrap.bpv_seen = True", "getattr(textwrap, 'bpv_seen', False)",
                                 r"names bound in module textwrap"),
    "new-global": ("", "global seen; seen = True", "'seen' in globals()", r"names bound in the globals of"),
    "user-module-attribute": ("", "{helper}.flag = True", "getattr({helper}, 'flag', False)",
                              r"names bound in module {helper}"),
    "function-attribute": ("def helper():\n    pass", "helper.flag = True", "getattr(helper, 'flag', False)",
                           r"global helper changed"),
    "memoryview": ("BUFFER = bytearray(b'ab')\nVIEW = memoryview(BUFFER)", "VIEW[0] = 120", "VIEW[0] == 120",
                   r"global VIEW holds a memoryview object, whose changes cannot be watched"),
    "cached-property-value": ("import functools\nclass Log:\n    @functools.cached_property\n    def seen(self):\n"
                              "        return []\nLOG = Log()\nLOG.seen", "LOG.seen.append(1)", "LOG.seen",
                              r"global LOG changed"),
    "weak-dictionary": ("import weakref\nclass Key:\n    pass\nKEY = Key()\nSEEN = weakref.WeakKeyDictionary()",
                        "SEEN[KEY] = 1", "KEY in SEEN", r"global SEEN holds .*, whose changes cannot be watched"),
}


def _branch_case(case: str) -> tuple[str, str]:
    helper = load_source('"""A module of the user\'s."""\n', "helper").__name__
    setup, write, read, what = (x.format(helper=helper) for x in BRANCH_LEFT[case])
    return f'''
import textwrap
import {helper}
{setup}


@bthread
def t():
    e = yield sync(request=[A, B])
    if e == A:
        {write}
    yield sync(request=C)
    if e == B:
        assert {read}, "left behind by the A path"


def model():
    return BProgram([t()])
''', what


@MODES
@pytest.mark.parametrize("case", sorted(BRANCH_LEFT))
def test_state_left_behind_by_another_branch_is_refused(case, resume, monkeypatch):
    monkeypatch.delenv("BPV_BRANCH_FLAG", raising=False)
    monkeypatch.delattr(textwrap, "bpv_seen", raising=False)  # left by the other mode's run
    text, what = _branch_case(case)
    module = load(text, case.replace("-", "_"))
    oracle = ("import importlib.util, sys\n"  # the B path alone, in a fresh interpreter: it fails
              f"spec = importlib.util.spec_from_file_location('m', {module.__file__!r})\n"
              "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
              "g = m.model().bthreads[0].instantiate(); next(g); g.send(m.B)\n"
              "try:\n    g.send(m.C)\nexcept AssertionError:\n    print('fails')\n")
    env = {k: v for k, v in os.environ.items() if k != "BPV_BRANCH_FLAG"}
    run = subprocess.run([sys.executable, "-c", oracle], capture_output=True, text=True, timeout=60, env=env,
                         cwd=Path(module.__file__).parent)
    assert run.stdout.strip() == "fails", run
    with pytest.raises(CompileError) as info:
        compile_program(module.model(), resume=resume)
    assert re.search(r"b-thread t ", str(info.value)) and re.search(what, str(info.value)), info.value
    assert module.__file__ in str(info.value)


# -- 5. crashes and wrong refusals -----------------------------------------------------------------------------
@MODES
def test_a_cached_property_may_fill_in_while_compiling(resume):
    """The memoisation idiom: computed for the first time by a step of the compilation, it is no change."""
    module = load(one_thread('''
        import functools


        class Limits:
            @functools.cached_property
            def most(self):
                return 2


        LIMITS = Limits()


        @bthread
        def t():
            n = 0
            while n < LIMITS.most:
                yield sync(request=A)
                n += 1
        '''), "cached_fill")
    got = checked(module, resume)
    assert (got["states"], got["transitions"], got["kinds"]) == (3, 2, [])


@MODES
def test_a_submodule_imported_while_compiling_is_no_change(resume, tmp_path, monkeypatch):
    """Importing a submodule binds it in its package (as a lazy package does on first use): not shared state."""
    package = tmp_path / "lazy_package"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "sub.py").write_text("VALUE = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("lazy_package", "lazy_package.sub"):  # fresh in each mode
        monkeypatch.delitem(sys.modules, name, raising=False)
    module = load(one_thread('''
        import importlib

        import lazy_package


        @bthread
        def t():
            yield sync(request=A)
            assert importlib.import_module("lazy_package.sub").VALUE == lazy_package.sub.VALUE == 1
        '''), "lazy_submodule")
    assert summary(compile_program(module.model(), resume=resume))["kinds"] == []


@MODES
def test_yield_from_a_list_of_syncs(resume):
    module = load(one_thread('''
        @bthread
        def t():
            yield from [sync(request=A), sync(request=B)]
            yield from (sync(request=C),)
        '''), "yield_from_list")
    got = checked(module, resume)
    assert (got["states"], got["transitions"], got["kinds"]) == (4, 3, [])
    assert [len(b["states"]) for b in program_to_json(compile_program(module.model(), resume=resume))
            ["bthreads"]] == [4]


@MODES
def test_constant_objects_from_outside_are_not_refused(resume):
    module = load('''
        class Limits:
            """No __eq__: compared by identity, but made outside the b-thread and only read."""

            def __init__(self, n):
                self.n = n

            def __repr__(self):
                return "Limits"


        LIMITS = Limits(2)


        @bthread
        def bounded(limits):
            k = 0
            while k < limits.n and k < LIMITS.n:
                yield sync(request=A)
                k += 1


        def model():
            return BProgram([bounded(LIMITS)], name="case")
        ''', "constants")
    got = checked(module, resume)
    assert (got["states"], got["transitions"], got["kinds"]) == (3, 2, [])


@MODES
def test_deterministic_bthreads_are_not_refused_as_random(resume):
    module = load('''
        @dataclasses.dataclass
        class Box:
            """Equal by value and unhashable."""
            items: list


        @bthread
        def random_walk():
            x = float("nan")
            box = Box([])
            for e in (A, B):
                yield sync(request=e)
                x = float("nan")  # another NaN object with the same bits
                box.items.append(e.name)
            yield sync(request=C)


        def model():
            return BProgram([random_walk()], name="case")
        ''', "deterministic")
    got = checked(module, resume)
    assert (got["states"], got["transitions"], got["kinds"]) == (4, 3, [])
