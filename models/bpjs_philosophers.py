"""BPjs's dining philosophers (src/test/resources/BPJSDiningPhil.js): sticks wait for a pick-up while
blocking the releases, then wait for a release while blocking the pick-ups; each philosopher picks its
right stick, then its left. BPjs reports 10 / 35 / 118 / 392 / 1297 states for n = 2..6; one deadlock
(every philosopher holds its right stick)."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = ["deadlock"]


def pick(i: int, side: str) -> Event:
    return Event(f"Pick{i}{side}")


def rel(i: int, side: str) -> Event:
    return Event(f"Rel{i}{side}")


@bthread
def stick(i: int, n: int):
    j = i % n + 1
    pick_me = [pick(i, "R"), pick(j, "L")]
    release_me = [rel(i, "R"), rel(j, "L")]
    while True:
        yield sync(wait_for=pick_me, block=release_me)
        yield sync(wait_for=release_me, block=pick_me)


@bthread
def phil(i: int):
    while True:
        yield sync(request=pick(i, "R"))
        yield sync(request=pick(i, "L"))
        yield sync(request=rel(i, "L"))
        yield sync(request=rel(i, "R"))


def model(n: int = 5) -> BProgram:
    return BProgram([b for i in range(1, n + 1) for b in (stick(i, n), phil(i))], name=f"bpjs-philosophers-{n}")
