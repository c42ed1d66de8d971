"""Deliberately broken (deadlock): take-off waits for a clearance that the tower only gives after landing.

The UAV requests take-off; a safety b-thread blocks take-off until "cleared"; the tower requests "cleared"
only after "land". Nothing is enabled: a deadlock at the initial state, with the empty trace."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = ["deadlock"]
TAKEOFF, CLEARED, LAND = Event("takeoff"), Event("cleared"), Event("land")


@bthread
def uav():
    yield sync(request=TAKEOFF)
    yield sync(request=LAND)


@bthread
def no_takeoff_before_clearance():
    yield sync(wait_for=CLEARED, block=TAKEOFF)


@bthread
def tower():
    yield sync(wait_for=LAND)
    yield sync(request=CLEARED)


def model() -> BProgram:
    return BProgram([uav(), no_takeoff_before_clearance(), tower()], name="broken-clearance")
