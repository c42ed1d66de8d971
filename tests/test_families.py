"""Closed-form families: counts derived by hand."""

import pytest
from families import independent, philosophers
from helpers import from_doc, summary

from bpverify.explorer import ENGINES


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("n", [1, 3, 6, 9])
def test_independent_bits(n, engine):
    got = summary(from_doc(independent(n)), engine)
    assert got["states"] == 2**n and got["transitions"] == n * 2**n and got["kinds"] == []


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_philosophers_left_first_deadlock(n, engine):
    got = summary(from_doc(philosophers(n)), engine)
    assert got["states"] == 3**n - 1
    assert got["kinds"] == ["deadlock"]
    # the shortest deadlock: every philosopher takes its left fork (least trace: in index order)
    assert got["traces"]["deadlock"] == [f"take_{i}_{i}" for i in range(n)]


@pytest.mark.parametrize("engine", sorted(ENGINES))
@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_philosophers_fixed(n, engine):
    got = summary(from_doc(philosophers(n, fixed=True)), engine)
    assert got["states"] == 3**n and got["kinds"] == []


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_bpjs_dining_philosophers_counts(engine):
    """BPjs's model (sticks wait/block, right stick first) gives 10 / 35 / 118 / 392 / 1297 states, one deadlock."""
    from helpers import ROOT

    from bpverify.models import load_model

    for n, states in zip(range(2, 7), [10, 35, 118, 392, 1297], strict=True):
        program, _, _ = load_model(ROOT / "models" / "bpjs_philosophers.py", {"n": n})
        got = summary(program, engine)
        assert got["states"] == states and got["kinds"] == ["deadlock"]
