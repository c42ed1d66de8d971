"""Deliberately broken (hot terminal): the mission may land before it has visited the goal.

"visit the goal" stays hot until "at_goal"; the mission lets the UAV land at once, and after landing
nothing is requested: the program ends while a b-thread is hot."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = ["hot-terminal"]
TAKEOFF, AT_GOAL, LAND = Event("takeoff"), Event("at_goal"), Event("land")


@bthread
def mission():
    yield sync(request=TAKEOFF)
    if (yield sync(request=[AT_GOAL, LAND])) == AT_GOAL:
        yield sync(request=LAND)


@bthread
def visit_goal():
    yield sync(wait_for=AT_GOAL, hot=True)


def model() -> BProgram:
    return BProgram([mission(), visit_goal()], name="broken-early-landing")
