"""BPjs's hot/cold water taps (src/test/resources/HotNCold.js): three hot and three cold portions, an
alternator that starts with cold (so as not to burn a thumb), then "allDone". 8 states, verified."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = "verified"
HOT, COLD, DONE = Event("hotEvent"), Event("coldEvent"), Event("allDone")


@bthread
def add(event: Event, times: int):
    for _ in range(times):
        yield sync(request=event)


@bthread
def alternator(times: int):
    for _ in range(times):
        yield sync(wait_for=COLD, block=HOT)
        yield sync(wait_for=HOT, block=COLD)
    yield sync(request=DONE)


def model(times: int = 3) -> BProgram:
    return BProgram([add(HOT, times), add(COLD, times), alternator(times)], name=f"hot-cold-{times}")
