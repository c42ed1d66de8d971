"""String hashing: Python salts it per process, so a set of strings iterates in another order in each one.

A b-thread that lets that order matter must get one verdict from every `bpverify check` (the command pins
PYTHONHASHSEED, bpverify/__main__.py), and the compile cache must never hand the tables compiled under one
seed to a process with another. The oracle is plain Python: which element a set yields first under a seed,
read in a fresh interpreter, with no bpverify in it."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

WORDS = ("alpha", "beta", "gamma", "delta", "epsilon")
MODEL = textwrap.dedent(f"""
    from bpverify import BProgram, Event, bthread, sync

    @bthread
    def pick():
        first = next(iter(set({WORDS!r})))
        yield sync(request=Event("go"))
        assert first == "alpha", first

    def model():
        return BProgram([pick()], name="set-order")
""")


def first_word(seed: str) -> str:
    """The element a set of WORDS yields first in a process hashing with `seed` (the oracle)."""
    env = {**os.environ, "PYTHONHASHSEED": seed}
    return subprocess.run([sys.executable, "-c", f"print(next(iter(set({WORDS!r}))))"], env=env,
                          capture_output=True, text=True, check=True).stdout.strip()


def verdict(cmd: list[str], model, cache, seed: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONHASHSEED"}
    env["BPVERIFY_CACHE"] = str(cache)
    if seed is not None:
        env["PYTHONHASHSEED"] = seed
    out = subprocess.run([sys.executable, *cmd, "check", str(model), "--format", "json"], env=env,
                         capture_output=True, text=True, timeout=120)
    return json.loads(out.stdout)["results"][0]["verdict"]


def expected(word: str) -> str:
    return "verified" if word == "alpha" else "violation"


@pytest.fixture
def model(tmp_path):
    path = tmp_path / "set_order.py"
    path.write_text(MODEL)
    return path


def test_the_command_checks_one_program_whatever_the_seed(model, tmp_path):
    """Unset, random and other seeds: every check explores the program as it runs with PYTHONHASHSEED=0."""
    want = expected(first_word("0"))
    got = [verdict(["-m", "bpverify"], model, tmp_path / f"cache-{k}", seed)
           for k, seed in enumerate((None, "random", "7"))]
    assert got == [want] * 3


def test_the_cache_keeps_each_seed_to_its_own_tables(model, tmp_path):
    """Through the Python API (no pinning) each process gets its own seed's verdict, with one cache folder
    shared: under two seeds whose sets start differently, the second must not reuse the first's tables."""
    words = {seed: first_word(seed) for seed in map(str, range(1, 40))}
    a = next(s for s, w in words.items() if w == "alpha")
    b = next(s for s, w in words.items() if w != "alpha")
    api = ["-c", "import sys; from bpverify.cli import main; sys.exit(main())"]
    cache = tmp_path / "shared"
    got = [verdict(api, model, cache, seed) for seed in (a, b, a)]
    assert got == ["verified", "violation", "verified"]
