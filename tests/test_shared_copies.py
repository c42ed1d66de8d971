"""tests/data holds copies of the conformance programs and Moving AI data that the project's developers keep
in ../shared beside their checkout: where that folder exists, the copies must stay identical to it (elsewhere
the test is skipped and the copies are what the tests use)."""

import filecmp

import pytest
from helpers import DATA, SHARED


@pytest.mark.parametrize("sub", ["conformance", "benchmarks/movingai"])
def test_copies_match_shared(sub):
    if not (SHARED / sub).is_dir():
        pytest.skip("no ../shared beside this checkout: the copies are what the tests use")
    theirs, ours = SHARED / sub, DATA / sub.split("/")[-1]
    names = {p.relative_to(theirs) for p in theirs.rglob("*") if p.is_file()}
    assert names == {p.relative_to(ours) for p in ours.rglob("*") if p.is_file()}
    assert all(filecmp.cmp(theirs / n, ours / n, shallow=False) for n in names)
