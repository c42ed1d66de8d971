# models/two_taps.py
from bpverify import BProgram, Event, bthread, sync

HOT, COLD = Event("hot"), Event("cold")
EXPECT = "verified"

@bthread
def pour(event, times):
    for _ in range(times):
        yield sync(request=event)

@bthread
def alternate():
    while True:
        yield sync(wait_for=HOT, block=COLD)
        yield sync(wait_for=COLD, block=HOT)

def model(times: int = 3) -> BProgram:
    return BProgram([pour(HOT, times), pour(COLD, times), alternate()], name="two-taps")
