"""The Ray engine: the vector engine's breadth-first search, hash-partitioned over Ray actors.

Every rule is `vector.py`'s (levels in rank order, classification before expansion, level-atomic limits,
the same hot-cycle choice), so both give identical states, transitions, verdicts and traces. What is
distributed, and how (docs/DISTRIBUTED.md has the measurements):

- Each worker (a Ray actor) owns the states whose key hashes to it: their visited keys and, per level, the
  part of the frontier among them, ordered by global rank (a state's place in the order of least shortest
  traces, as in `vector.py`).
- A level takes three calls per worker, chained by object references (the driver handles no arrays, and
  waits once per level for the small summaries): `expand` commits the previous level, runs `vector`'s
  chunk expansion (`vector._Run.expand`, with its compiled kernel where it applies) over the worker's
  frontier and splits the distinct successors, each with its least (parent rank, event), by owner: the
  one bulk exchange; `merge` gathers a worker's successors from every worker as sorted runs, keeps each
  key's least order and drops the visited ones; `rank` numbers the new states: the orders are split by
  parent rank into one range per worker, and range k's owner, which reads from every `merge` summary how
  many new states lie in lower ranges, sorts its range and sends each rank back (8 bytes each way per new
  state). Range k's owner keeps its sorted orders as the level's parent links, from which the driver
  rebuilds a trace one level at a time. (The expansion is vector's own code: the tests compare both.)
- Each worker reports its frontier's first failed, deadlocked and hot terminal state (least rank); the
  driver keeps the least over the workers, as `vector._classify` keeps the least over chunks.
- Hot cycles: transitions hot at both ends travel with the successors to the owner of their target, which
  resolves the target's global index when the level commits; at the end the driver gathers this hot
  sub-graph and runs `liveness.find_hot_cycle` on it, so the hot sub-graph (about 17 bytes an edge) must
  fit on the driver.
- Memory: each worker keeps `vector`'s budget (`Settings.max_memory` divided among the workers, else 60 %
  of its node's MemAvailable divided among that node's workers); a worker over it stops the search as
  incomplete (`StopReason.MAX_MEMORY`). Symmetry reduction is the vector engine's alone.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..__main__ import HASH_SEED
from ..errors import BPError
from ..program import CompiledProgram
from . import compiled, vector
from .liveness import HotEdges, find_hot_cycle
from .result import Exploration, Settings, StopReason, Violation
from .visited import SortedRuns, merge_sorted

__all__ = ["explore", "connect", "shutdown", "workers", "owners"]

_MIX = np.uint64(0x9E3779B97F4A7C15)  # Fibonacci hashing, as kernel.c
_KINDS = ("assertion", "deadlock", "hot-terminal")
_CONNECT_SECONDS = 5.0
_POLL = 0.2  # seconds between returns to Python while waiting for the workers (signals, limits)


def _ray():
    """The ray module, or a BPError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise BPError("--engine ray needs Ray, which is not installed: pip install 'bpverify[distributed]'") \
            from None
    return ray


def owners(keys: np.ndarray, n: int) -> np.ndarray:
    """The worker (0..n-1) that owns each (k, W) key: a multiplicative hash of its words."""
    h = keys[:, 0].view(np.uint64).copy()
    for w in range(1, keys.shape[1]):
        h *= _MIX
        h ^= keys[:, w].view(np.uint64)
    h *= _MIX
    return ((h >> np.uint64(32)) % np.uint64(n)).astype(np.int64)


class _Shard:
    """One worker: its share of the visited set, of each level's frontier and of the parent links."""

    def __init__(self, index: int, n: int):
        self.index, self.n = index, n
        self.node = _ray().get_runtime_context().get_node_id()
        self.run: vector._Run | None = None

    def node_id(self) -> str:
        """The Ray node this worker runs on."""
        return self.node

    def reset(self, program: CompiledProgram, settings: Settings, cycles: bool, budget: int | None,
              sharing: int) -> None:
        """Start an exploration of `program`: nothing visited, nothing pending; `budget` bytes (None: the
        vector engine's share of this node's MemAvailable, divided among the `sharing` workers on it)."""
        self.close()
        if budget is None:
            budget = int(vector.DEFAULT_MEMORY_FRACTION * vector.available_memory()) // sharing
        tb = self.tables = vector.tables(program)
        self.E = max(1, tb.n_events)
        self.settings = settings
        # vector's chunk expansion over this worker's frontier; its own visited set stays empty (successors
        # are filtered by their owners), its offset 0 (hot edges come back with frontier positions)
        self.run = vector._Run(tb, settings, SortedRuns(tb.width, cycles), HotEdges(tb.hot_words) if cycles else None,
                               budget)
        self.run.offsets = [0]
        self.visited = SortedRuns(tb.width, cycles)
        self.edges = HotEdges(tb.hot_words) if cycles else None
        self.frontier = np.zeros((0, tb.width), np.int64)
        self.ranks = np.zeros(0, np.int64)
        self.links: dict[int, np.ndarray] = {}  # level -> sorted orders of this worker's range of ranks
        self.link_bytes = 0
        self.pending: tuple | None = None
        self.offset = 0
        if vector.COMPILED and tb.width == 1 and settings.strategy == "all" and not cycles:
            lib = compiled.load()
            if lib is not None:
                self.run.native = compiled.Search(lib, tb, 0)
                self.run.native.drop_levels()

    def close(self) -> None:
        """Free the compiled kernel's buffers."""
        if self.run is not None and self.run.native is not None:
            self.run.native.close()
        self.run = None

    def start(self, key: np.ndarray) -> None:
        """Take the initial state if this worker owns it (rank 0 of level 0)."""
        if owners(key, self.n)[0] == self.index:
            self.frontier = key.copy()
            self.ranks = np.zeros(1, np.int64)
            self.visited.add(key.copy(), np.zeros(1, np.int64))

    def _count_bytes(self) -> None:
        """Have the budget count what this worker keeps (the chunk expansion counts the frontier itself)."""
        self.run.frontier = self.frontier
        self.run.link_bytes = (self.visited.nbytes + self.link_bytes + self.ranks.nbytes
                               + (self.edges.nbytes if self.edges is not None else 0))

    def expand(self, want: frozenset, offset: int, *ranks: np.ndarray) -> list:
        """Commit the pending level with `ranks` (if given: see `commit`), then expand this worker's part
        of that level's frontier, looking for the violations `want`: [summary, successors for worker 0, ...].

        A part is (keys, least orders, hot edges' sources, events, target keys, hot bits), keys sorted."""
        if ranks:
            self.commit(offset, *ranks)
        run, tb, E = self.run, self.tables, self.E
        self._count_bytes()
        n = len(self.frontier)
        per_state = 64 + 8 * len(tb.sizes) + 48 * tb.event_words + (40 + 24 * tb.width) * run.degree
        step = int(max(vector._MIN_CHUNK, min(vector._CHUNK_BYTES, (run.budget or vector._CHUNK_BYTES << 4) >> 4)
                       // per_state))
        level = vector._Level()
        found: dict[str, tuple] = {}
        hot: list[tuple] = []
        generate = True
        for a in range(0, n, step):
            ch = run.expand(a, min(n, a + step), want, generate)
            for kind, at in (("assertion", ch.fail_at), ("deadlock", ch.deadlock_at), ("hot-terminal", ch.hot_at)):
                if at >= 0 and kind not in found:
                    q = ch.start + at
                    found[kind] = (int(self.ranks[q]), self.frontier[q].tolist(),
                                   ch.hot_bthread if kind == "hot-terminal" else None)
            if ch.edges is not None:
                src, ev, _, bits, dst = ch.edges
                hot.append((self.offset + self.ranks[src], ev, dst, bits))
                ch.edges = None
            level.add(ch)
            if not ch.generated or not run.fits(level.nbytes) or (self.settings.fail_fast and ch.violated):
                generate = False
        transitions = level.transitions
        keys, order = level.new_states(tb.width)
        del level
        if len(order):
            order = self.ranks[order // E] * E + order % E
        run.degree = max(1.0, transitions / n) if n else run.degree
        parts = _split(owners(keys, self.n), self.n, keys, order)
        if hot:
            src, ev, dst = (np.concatenate([h[k] for h in hot]) for k in range(3))
            bits = np.concatenate([h[3] for h in hot], axis=1)
        else:
            src, ev = np.zeros(0, np.int64), np.zeros(0, tb.event_dtype)
            dst, bits = np.zeros((0, tb.width), np.int64), np.zeros((tb.hot_words, 0), np.uint64)
        edge_parts = _split(owners(dst, self.n), self.n, src, ev, dst, bits.T)
        out = [p + (s, e, d, b.T) for p, (s, e, d, b) in zip(parts, edge_parts, strict=True)]
        sent = sum(x.nbytes for d, p in enumerate(out) if d != self.index for x in p)
        summary = {"transitions": transitions, "generated": generate, "found": found, "sent": sent,
                   "peak": run.peak}
        return [summary] + out

    def merge(self, size: int, *parts: tuple) -> list:
        """Gather this worker's successors of a level of `size` states: keep each key's least order, drop the
        visited keys; [summary, orders in parent range 0, ...] for the ranking."""
        tb, E = self.tables, self.E
        runs = [(p[0], p[1]) for p in parts if len(p[0])]  # each sorted by key
        while len(runs) > 1:  # merged pairwise, each key with its least order (`merge_sorted` writes into its
            pairs = zip(runs[:-1:2], runs[1::2], strict=True)  # first values: a copy, Ray's arrays are read-only)
            runs = [merge_sorted(a, b, va.copy(), vb) for (a, va), (b, vb) in pairs] + runs[len(runs) & ~1:]
        keys, order = runs[0] if runs else (np.zeros((0, tb.width), np.int64), np.zeros(0, np.int64))
        fresh = ~self.visited.lookup(keys)[0]
        keys, order = keys[fresh], order[fresh]
        bucket = (order // E) * self.n // max(1, size)
        edges = tuple(np.concatenate([p[k] for p in parts], axis=-1 if k == 5 else 0) for k in range(2, 6))
        self.pending = (keys, order, bucket, edges)
        commit = len(keys) * (16 * tb.width + self.visited.bytes_per_key() + 24) \
            + self.visited.merge_bytes(len(keys)) + sum(x.nbytes for x in edges)
        self._count_bytes()
        fits = self.run.fits(commit)
        split = _split(bucket, self.n, order)
        summary = {"count": len(keys), "ranges": [len(p[0]) for p in split], "fits": fits,
                   "sent": sum(p[0].nbytes for k, p in enumerate(split) if k != self.index)}
        return [summary] + [p[0] for p in split]

    def rank(self, level: int, size: int, *args: Any) -> list:
        """Number the new states of parent range `self.index` (args: every worker's `merge` summary, then
        the orders it sent here), keep their orders as the links of `level`; [ranks for worker 0's orders,
        ...], each in the order it was sent."""
        summaries, parts = args[:self.n], args[self.n:]
        base = sum(sum(x["ranges"][:self.index]) for x in summaries)
        order = np.concatenate(parts)
        perm = order.argsort()
        ranks = np.empty(len(order), np.int64)
        ranks[perm] = base + np.arange(len(order))
        self.links[level] = order[perm].astype(vector._link_dtype(size * self.E))
        self.link_bytes += self.links[level].nbytes
        out = np.split(ranks, np.cumsum([len(p) for p in parts])[:-1])
        return out if self.n > 1 else out[0]

    def commit(self, offset: int, *parts: np.ndarray) -> None:
        """Make the pending level this worker's frontier (its first state has global index `offset`)."""
        keys, _, bucket, (src, ev, dst, bits) = self.pending
        self.pending = None
        ranks = np.empty(len(keys), np.int64)
        ranks[np.argsort(bucket.astype(np.int16) if self.n < (1 << 15) else bucket, kind="stable")] = \
            np.concatenate(parts)  # as `_split` sent them
        by_rank = ranks.argsort()
        self.frontier, self.ranks, self.offset = keys[by_rank], ranks[by_rank], offset
        self.visited.add(keys, offset + ranks if self.edges is not None else None)
        if self.edges is not None and len(src):
            self.edges.add(src, ev, self.visited.lookup(dst)[1], bits)

    def link(self, level: int, at: int) -> int:
        """The order (parent rank * events + event) of the state at `at` in this worker's range of `level`."""
        return int(self.links[level][at])

    def hot_edges(self) -> tuple[np.ndarray, ...]:
        """The hot edges this worker resolved (source, event, target, hot bits), handed over."""
        return self.edges.arrays()


def _split(owner: np.ndarray, n: int, *arrays: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """The rows of `arrays` per owner 0..n-1, each in its original order."""
    if n == 1:
        return [tuple(np.ascontiguousarray(a) for a in arrays)]
    order = np.argsort(owner.astype(np.int16) if n < (1 << 15) else owner, kind="stable")  # radix sort
    cuts = np.searchsorted(owner[order], np.arange(1, n))
    return list(zip(*(np.split(a[order], cuts) for a in arrays), strict=True))


@dataclass
class _Pool:
    """The Ray connection and the workers of this process, reused by every exploration."""

    actors: list = field(default_factory=list)
    per_node: list = field(default_factory=list)  # how many workers share each worker's node
    started: bool = False  # `connect` connected to Ray (`shutdown` disconnects)


_POOL = _Pool()


def connect(address: str | None = None, n_workers: int | None = None, shards: bool = True) -> bool:
    """Connect to Ray (`address`: "auto", HOST:PORT, or None for a private local instance; an initialised
    Ray is used as it is) and start `n_workers` workers (default: one per CPU of the cluster; a local
    instance gets that many CPUs). With ``shards=False`` no workers are kept (they hold a CPU each): the
    cluster is left to plain tasks (`bpverify experiment --engine ray`). Whether this call connected (the
    caller then owns it: `shutdown`)."""
    ray = _ray()
    connected = not ray.is_initialized()
    if connected:
        import bpverify

        # The workers must run the driver's bpverify and hash strings as it does (bpverify.__main__): a cluster
        # gets it shipped (a runtime environment, some 2 s per start); a local instance inherits the driver's
        # PYTHONPATH with it in front, and its PYTHONHASHSEED (its processes start during ray.init and keep the
        # environment they were started with).
        package = Path(bpverify.__file__).parent
        quiet = {"include_dashboard": False, "logging_level": logging.WARNING, "log_to_driver": False}
        saved = os.environ.get("PYTHONPATH")
        try:
            if address is None:
                os.environ["PYTHONPATH"] = os.pathsep.join([str(package.parent)] + ([saved] if saved else []))
                ray.init(address="local", num_cpus=n_workers or os.cpu_count() or 1, **quiet)
            else:
                _probe(address)
                seed = os.environ.get("PYTHONHASHSEED", "")  # the cluster's workers hash strings as the driver does
                env = {"py_modules": [str(package)],
                       "env_vars": {"PYTHONHASHSEED": seed if seed.isdigit() else HASH_SEED}}
                ray.init(address=address, runtime_env=env, **quiet)
        except Exception as exc:  # noqa: BLE001 - Ray raises many kinds; each becomes one clear line
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            where = "start a local Ray instance" if address is None else f"connect to the Ray cluster at {address}"
            raise BPError(f"--engine ray: could not {where}: {first}") from None
        finally:
            if saved is None:
                os.environ.pop("PYTHONPATH", None)
            else:
                os.environ["PYTHONPATH"] = saved
        _POOL.started = True
    cpus = int(ray.cluster_resources().get("CPU", 0))
    n = n_workers or cpus
    if n > cpus:
        if connected:
            shutdown()
        raise BPError(f"--workers {n}: the Ray cluster has {cpus} CPU(s), one per worker")
    if not shards:
        _drop_actors()
    elif len(_POOL.actors) != n:
        _drop_actors()
        actor = ray.remote(num_cpus=1)(_Shard)
        _POOL.actors = [actor.options(scheduling_strategy="SPREAD").remote(i, n) for i in range(n)]
        nodes = _get([a.node_id.remote() for a in _POOL.actors])
        _POOL.per_node = [nodes.count(x) for x in nodes]
    return connected


def _probe(address: str) -> None:
    """Fail fast where nothing listens at HOST:PORT (ray.init would retry for minutes)."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=_CONNECT_SECONDS).close()
    except (OSError, ValueError) as exc:
        raise ConnectionError(f"nothing answers at {host}:{port} ({exc.strerror or exc})") from None


def workers() -> int:
    """How many workers the pool has (0 before `connect`)."""
    return len(_POOL.actors)


def _drop_actors() -> None:
    if _POOL.actors:
        ray = _ray()
        for a in _POOL.actors:
            ray.kill(a)
    _POOL.actors, _POOL.per_node = [], []


def shutdown() -> None:
    """Stop the workers; if `connect` connected, disconnect from Ray too (which stops a local instance)."""
    _drop_actors()
    if _POOL.started:
        _ray().shutdown()
        _POOL.started = False


def _get(refs: Sequence, deadline: float | None = None) -> list | None:
    """ray.get, returning to Python every `_POLL` s so that signal handlers (the time limits) can run;
    None once `deadline` (a perf_counter time) has passed."""
    ray = _ray()
    refs = list(refs)
    while True:
        try:
            _, rest = ray.wait(refs, num_returns=len(refs), timeout=_POLL)
        except SystemError as exc:  # Ray wraps what a signal handler raised inside its wait
            if isinstance(exc.__cause__, BaseException) and not isinstance(exc.__cause__, Exception):
                raise exc.__cause__ from None
            raise
        if not rest:
            return ray.get(refs)
        if deadline is not None and time.perf_counter() > deadline:
            return None


def _call(method: Any, n: int, *args: Any) -> list:
    """Call an actor method with `n` return values: their references."""
    refs = method.options(num_returns=n).remote(*args)
    return [refs] if n == 1 else list(refs)


def explore(program: CompiledProgram, settings: Settings, address: str | None = None, n_workers: int | None = None,
            levels: list | None = None) -> Exploration:
    """Explore the product of `program` breadth-first under `settings` on Ray workers (see `connect`); the
    result is `vector.explore`'s. `levels`, when given, gets one dict per expanded level: its frontier,
    new states, transitions, bytes sent between workers, and seconds."""
    if settings.symmetry is not None:
        raise BPError("--symmetry: symmetry reduction is built into the vector engine")
    ray = _ray()
    connect(address, n_workers)
    actors = _POOL.actors
    try:
        return _explore(ray, actors, program, settings, levels)
    except BaseException as exc:  # a time limit, an interrupt or a dead worker: the workers' state is unknown
        _drop_actors()
        if isinstance(exc, ray.exceptions.RayActorError):
            raise BPError(f"--engine ray: a worker died ({type(exc).__name__}); out of memory on its node?") \
                from None
        raise


def _explore(ray: Any, actors: list, program: CompiledProgram, settings: Settings, levels: list | None) -> Exploration:
    t0 = time.perf_counter()
    tb = vector.tables(program)
    kinds = settings.kinds()
    cycles = "hot-cycle" in kinds and len(tb.hot_ids) > 0
    W, E = len(actors), max(1, tb.n_events)
    share = None if settings.max_memory is None else settings.max_memory // W
    shipped = ray.put(replace(program, event_objects=None))
    remote = replace(settings, progress=None)
    _get([a.reset.remote(shipped, remote, cycles, share, _POOL.per_node[i]) for i, a in enumerate(actors)])
    del shipped
    for a in actors:
        a.start.remote(tb.initial)
    offsets, bounds = [0], {}  # per level: first global index; rank boundaries of the workers' link ranges
    states, transitions, depth, size, peak = 1, 0, 0, 1, 0
    found: dict[str, Violation] = {}

    def trace(level: int, rank: int) -> tuple[int, ...]:
        out = []
        for d in range(level, 0, -1):
            k = int(np.searchsorted(bounds[d], rank, side="right")) - 1
            rank, ev = divmod(_get([actors[k].link.remote(d, rank - int(bounds[d][k]))])[0], E)
            out.append(ev)
        return tuple(reversed(out))

    stop = StopReason.COMPLETE
    deadline = None if settings.max_seconds is None else t0 + settings.max_seconds
    busy = False  # the workers are still on a level that was given up
    rk: list = []  # the last level's ranks, per ranking worker and destination, for its commit
    while size:
        level, t_level = len(offsets) - 1, time.perf_counter()
        want = kinds.difference(found)
        # one round of calls per level, chained by references; a level is committed by the next expand
        exp = [_call(a.expand, W + 1, want, offsets[-1], *[r[d] for r in rk]) for d, a in enumerate(actors)]
        mer = [_call(a.merge, W + 1, size, *[exp[s][1 + d] for s in range(W)]) for d, a in enumerate(actors)]
        rk = [_call(a.rank, W, level + 1, size, *[m[0] for m in mer], *[mer[s][1 + k] for s in range(W)])
              for k, a in enumerate(actors)]
        done = _get([e[0] for e in exp], deadline)
        if done is None:  # time ran out inside the level: it is dropped, and the busy workers with it
            stop, busy = StopReason.MAX_SECONDS, True
            break
        for kind in _KINDS:
            hits = [x["found"][kind] for x in done if kind in x["found"]]
            if hits and kind not in found:
                rank, key, bthread = min(hits, key=lambda h: h[0])
                found[kind] = _violation(tb, kind, np.array(key, np.int64), bthread, trace(level, rank))
        peak = max(peak, sum(x["peak"] for x in done))
        if settings.fail_fast and found:
            stop = StopReason.FAIL_FAST
            break
        if settings.max_seconds is not None and time.perf_counter() - t0 > settings.max_seconds:
            stop = StopReason.MAX_SECONDS
            break
        if not all(x["generated"] for x in done):
            stop = StopReason.MAX_MEMORY
            break
        merged = _get([m[0] for m in mer], deadline)
        if merged is None:
            stop, busy = StopReason.MAX_SECONDS, True
            break
        count = sum(x["count"] for x in merged)
        if settings.max_states is not None and states + count > settings.max_states:
            stop = StopReason.MAX_STATES
            break
        if not all(x["fits"] for x in merged):
            stop = StopReason.MAX_MEMORY
            break
        bounds[level + 1] = np.concatenate([[0], np.cumsum(np.sum([x["ranges"] for x in merged], axis=0))])
        offsets.append(offsets[-1] + size)
        level_transitions = sum(x["transitions"] for x in done)
        transitions += level_transitions
        states += count
        if count:
            depth += 1
        if levels is not None:
            levels.append({"level": level, "frontier": size, "new": count, "transitions": level_transitions,
                           "sent": sum(x["sent"] for x in done) + 2 * sum(x["sent"] for x in merged),
                           "seconds": time.perf_counter() - t_level})
        size = count
        if settings.progress:
            settings.progress(states, transitions, depth, time.perf_counter() - t0)

    if busy:
        _drop_actors()
    elif cycles and not (settings.fail_fast and found):
        if stop is StopReason.COMPLETE:  # the last level's hot edges
            _get([a.commit.remote(offsets[-1], *[r[d] for r in rk]) for d, a in enumerate(actors)])
        edges = HotEdges(tb.hot_words)
        for part in _get([a.hot_edges.remote() for a in actors]):
            edges.add(*part)
        hit = find_hot_cycle(edges, tb.hot_ids, states)
        if hit is not None:
            state, bt, cycle = hit
            level = int(np.searchsorted(offsets, state, side="right")) - 1
            prefix = trace(level, state - offsets[level])
            found["hot-cycle"] = Violation("hot-cycle", prefix + tuple(cycle), "a b-thread can stay hot forever",
                                           tb.names[bt], len(prefix))
            if settings.fail_fast and stop is StopReason.COMPLETE:
                stop = StopReason.FAIL_FAST
    violations = tuple(found[k] for k in ("deadlock", "assertion", "hot-cycle", "hot-terminal") if k in found)
    return Exploration(states, transitions, violations, stop, time.perf_counter() - t0, settings.strategy,
                       settings.properties, depth, "ray", peak)


def _violation(tb: vector._Tables, kind: str, key: np.ndarray, bthread: int | None,
               trace: tuple[int, ...]) -> Violation:
    """The violation of `kind` at the state `key` reached by `trace` (as `vector._record` words it)."""
    loc = tb.locals(key[None])[0]
    if kind == "assertion":
        bthread = next(int(i) for i in tb.failers if tb.fail_of[tb.offset[i] + loc[i]])
        return Violation(kind, trace, tb.messages[bthread][int(loc[bthread])], tb.names[bthread])
    return Violation(kind, trace, vector._MESSAGES[kind], None if bthread is None else tb.names[bthread])
