"""Dining philosophers as b-threads: the table that philosophers.py, philosophers_fixed.py and
philosophers_hungry.py check (this file defines no model() of its own)."""

from bpverify import BProgram, Event, bthread, sync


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


def turn_table(n: int):
    """The symmetry of the table: every seat moves one to the right (b-thread names and events alike)."""
    seats = {"philosopher": 3, "fork": 1, "take": 2, "put": 2}  # how many leading arguments are seats

    def turn(name: str) -> str:
        head, _, args = name.partition("(")
        args = args.rstrip(")").split(",")
        k = seats[head]
        return f"{head}({','.join([str((int(a) + 1) % n) for a in args[:k]] + args[k:])})"

    return turn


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
