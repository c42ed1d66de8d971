"""Deliberately broken (assertion): the mission flies more legs than the battery holds.

A battery b-thread asserts that no move is made on an empty battery; the route has five legs and the
battery four charges. The checker reports the shortest trace to the failed assertion."""

from bpverify import BProgram, Event, EventSet, assert_that, bthread, sync

EXPECT = ["assertion"]
MOVES = EventSet(lambda e: e.name == "move", "moves")


@bthread
def route(legs: int):
    yield sync(request=Event("takeoff"))
    for leg in range(legs):
        yield sync(request=Event("move", (leg,)))
    yield sync(request=Event("land"))


@bthread
def battery(charges: int):
    while True:
        yield sync(wait_for=MOVES)
        assert_that(charges > 0, "moved on an empty battery")
        charges -= 1


def model(legs: int = 5, charges: int = 4) -> BProgram:
    return BProgram([route(legs), battery(charges)], name="broken-battery")
