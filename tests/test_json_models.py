"""The bpverify-lts/1 loader: defaults, and one table of invalid inputs, each error naming what is wrong."""

import copy

import pytest

from bpverify import ModelError
from bpverify.lts_json import program_from_json

GOOD = {"format": "bpverify-lts/1", "name": "m", "events": ["a", "b"],
        "bthreads": [{"name": "x", "states": [{"request": ["a"], "next": {"a": 1}}, {"wait_for": ["b"],
                                                                                     "next": {"b": 0}}]}]}


def mutate(path, value):
    doc = copy.deepcopy(GOOD)
    target = doc
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return doc


INVALID = [
    (mutate(["format"], "lts/0"), "format"),
    (mutate(["events"], ["a", "a"]), "more than once"),
    (mutate(["bthreads", 0, "states", 0, "request"], ["c"]),
     "b-thread 'x', state 0: 'request' names unknown event 'c'"),
    (mutate(["bthreads", 0, "states", 0, "next"], {}), "state 0: \"next\" has no entry for ['a']"),
    (mutate(["bthreads", 0, "states", 0, "next"], {"a": 1, "b": 0}), "neither requested nor waited for"),
    (mutate(["bthreads", 0, "states", 0, "next"], {"a": 7}), "must be a state index in 0..1"),
    (mutate(["bthreads", 0, "initial"], 2), "\"initial\""),
    (mutate(["bthreads", 0, "states", 1, "hot"], "yes"), "\"hot\" must be true or false"),
    (mutate(["bthreads", 0, "states", 1, "fail"], 3), "\"fail\" must be null or a message"),
    (mutate(["bthreads", 0, "states", 0, "cost"], {"a": "high"}), "\"cost\"['a'] must be a number"),
    (mutate(["bthreads", 0, "states", 0, "waitfor"], ["a"]), "unknown keys ['waitfor']"),
    (mutate(["bthreads", 0, "states"], []), "non-empty list"),
    (mutate(["bthreads"], []), "non-empty list"),
    (mutate(["expect"], "fine"), "\"expect\""),
    (mutate(["strategy"], "random"), "\"strategy\""),
    (mutate(["bthreads", 0, "env"], 1), "\"env\" must be true or false"),
]


@pytest.mark.parametrize("doc,message", INVALID)
def test_invalid(doc, message):
    with pytest.raises(ModelError) as exc:
        program_from_json(doc, "m.json")
    assert message in str(exc.value) and str(exc.value).startswith("m.json")


def test_defaults():
    p = program_from_json({"format": "bpverify-lts/1", "events": ["a"],
                           "bthreads": [{"states": [{"request": ["a"], "next": {"a": 0}}]}]}, "d.json")
    b = p.bthreads[0]
    assert p.name == "d" and b.initial == 0 and not b.env and not b.hot.any() and b.cost is None
    assert p.strategy is None
