"""The examples in the docstrings run and show what they claim."""

import doctest
import importlib
import pkgutil

import pytest

import bpverify
import nav_bthreads

MODULES = sorted(m.name for pkg in (bpverify, nav_bthreads)
                 for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."))


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    try:
        module = importlib.import_module(name)
    except ImportError as exc:  # an optional extra that is not installed
        pytest.skip(f"{name} needs {exc.name}")
    failed, _ = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert failed == 0
