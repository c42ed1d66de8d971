"""Deliberately broken (hot cycle): the UAV may orbit a waypoint forever while "reach the goal" is hot.

The navigator may always choose "orbit" instead of "advance"; nothing forces progress, so some run never
reaches the goal: a hot cycle (a livelock). Under the runtime's priority strategy, giving "advance" the
lower cost would fix it (see docs)."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = ["hot-cycle"]
ORBIT, ADVANCE, ARRIVE = Event("orbit"), Event("advance"), Event("arrive")


@bthread
def navigator(legs: int):
    k = 0
    while k < legs:
        if (yield sync(request=[ORBIT, ADVANCE])) == ADVANCE:
            k += 1
    yield sync(request=ARRIVE)


@bthread
def reach_goal():
    yield sync(wait_for=ARRIVE, hot=True)


def model(legs: int = 3) -> BProgram:
    return BProgram([navigator(legs), reach_goal()], name="broken-orbit")
