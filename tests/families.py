"""Closed-form program families as bpverify-lts/1 documents (their state counts are known by hand)."""

from __future__ import annotations


def independent(n: int) -> dict:
    """n b-threads, each toggling between two states on its own event: 2**n states, no violation."""
    events = [f"flip{i}" for i in range(n)]
    threads = [{"name": f"bit{i}", "states": [{"request": [e], "next": {e: 1}}, {"request": [e], "next": {e: 0}}]}
               for i, e in enumerate(events)]
    return {"format": "bpverify-lts/1", "name": f"independent-{n}", "events": events, "bthreads": threads}


def philosophers(n: int, fixed: bool = False) -> dict:
    """Dining philosophers with philosopher and fork b-threads, each philosopher taking its left fork first.

    3**n - 1 states and one deadlock (everyone holds a left fork); with ``fixed`` the last philosopher
    takes its right fork first: 3**n states, deadlock-free.
    """
    events: list[str] = []

    def ev(*parts) -> str:
        s = "_".join(map(str, parts))
        if s not in events:
            events.append(s)
        return s

    threads = []
    for i in range(n):
        first, second = i, (i + 1) % n
        if fixed and i == n - 1:
            first, second = second, first
        steps = [ev("take", i, first), ev("take", i, second), ev("put", i, first), ev("put", i, second)]
        threads.append({"name": f"phil{i}", "states": [{"request": [e], "next": {e: (k + 1) % 4}}
                                                       for k, e in enumerate(steps)]})
    for j in range(n):
        users = [j, (j - 1) % n]
        takes = [ev("take", u, j) for u in users]
        held = [{"wait_for": [ev("put", u, j)], "block": takes, "next": {ev("put", u, j): 0}} for u in users]
        threads.append({"name": f"fork{j}",
                        "states": [{"wait_for": takes, "next": {t: 1 + k for k, t in enumerate(takes)}}] + held})
    return {"format": "bpverify-lts/1", "name": f"philosophers-{n}{'-fixed' if fixed else ''}",
            "events": events, "bthreads": threads}
