"""Dining philosophers with philosopher and fork b-threads; every philosopher takes its left fork first.

3**n - 1 states and one deadlock: everyone holds a left fork. Philosophers are not hot here: this model is
about deadlock (see philosophers_hungry.py for starvation). philosophers_fixed.py breaks the symmetry."""

from bpverify import BProgram, Event, bthread, sync

EXPECT = ["deadlock"]


def take(i: int, f: int) -> Event:
    return Event("take", (i, f))


def put(i: int, f: int) -> Event:
    return Event("put", (i, f))


@bthread
def philosopher(i: int, first: int, second: int, hungry_is_hot: bool = False):
    while True:
        yield sync(request=take(i, first))
        yield sync(request=take(i, second), hot=hungry_is_hot)
        yield sync(request=put(i, first))
        yield sync(request=put(i, second))


@bthread
def fork(j: int, n: int):
    users = (j, (j - 1) % n)
    takes = [take(u, j) for u in users]
    while True:
        holder = (yield sync(wait_for=takes)).data[0]
        yield sync(wait_for=put(holder, j), block=takes)
        del holder  # a dead local would be state: a free fork remembering its last holder


def table(n: int, fixed: bool, hungry_is_hot: bool = False) -> BProgram:
    """n philosophers taking left (i) then right (i+1); with `fixed` the last one takes right first."""
    phils = []
    for i in range(n):
        first, second = i, (i + 1) % n
        if fixed and i == n - 1:
            first, second = second, first
        phils.append(philosopher(i, first, second, hungry_is_hot))
    name = f"philosophers{'-fixed' if fixed else ''}{'-hungry' if hungry_is_hot else ''}-{n}"
    return BProgram(phils + [fork(j, n) for j in range(n)], name=name)


def model(n: int = 5) -> BProgram:
    return table(n, fixed=False)
