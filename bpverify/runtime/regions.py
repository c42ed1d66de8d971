"""Where an obstacle may be: a set of centres kept from what the lidar saw and what it did not see.

A `Region` is the set of grid points (the centres of cells of edge `step`, over the world's box) within
`slack` metres of which the obstacle's centre may be. It holds the truth as long as each operation does:

- `grow` by the distance the obstacle may fly (its speed times the time since the last scan): the slack
  grows; once it is large the points are dilated (every cell whose centre is within ``slack + h`` of a
  point, h the cell's half-diagonal) and the slack falls back to h;
- `clear` with a scan's free space: a finite return at range r means no body meets the ray before
  ``r - 6 noise`` (up to that many standard deviations of range noise); a ray with no return (dropout, or
  nothing in range) says nothing. Seen from the estimate, which may be off by the allowance a, a centre is
  cleared only when the ball of radius ``slack + a`` around it lies in the union of the rays' blocked sets
  (`blocked_cells`);
- `reset` to a detection: the fit's ball (error bound plus a) intersected with the region.

What it costs: the work of a scan is bounded by the part of the region the rays can reach, not by the
region or the map. `clear` looks only at the tiles (`_TILES` cells a side) that hold points within the
longest return of the origin and that `Scan.maybe` — the longest return among the rays `blocked_cells`
would test for any point of a tile, from a sparse table of maxima over azimuth windows per scan line —
does not rule out; of their points only those blocked themselves, then those whose ball's rim is blocked,
have their whole ball tested. The dilation is the union of the points shifted along the ball's rows, over
the region's box; `reset` reads the old points on the new ball's window only. Each gives the same cells as
the distance transform over the whole grid that defines it (tests/test_perception.py checks both).

`regions.c` (built on first use, like `sensors`' cast, and used only if it clears and dilates test regions
exactly as the arrays do) does the same in loops: `bp_clear` visits the region's points within the longest
return, one by one, and tests a point's ball only once the point is blocked, stopping at the first free
grid point of the ball (each grid point tested once per clear); `bp_dilate` widens the runs of set cells of
each row. Its `blocked` is `blocked_cells`'s arithmetic, and leaves to numpy the points whose bearing or
elevation is within `_TIE` of a tie (atan2 may differ by ulps between libraries). Before it, a necessary
test per point and per segment of a row (a blocked point is within ``limit + 2 (radius - h)`` of the origin
for one of the rays it tests): the longest such reach per bin of a pseudo-azimuth, once per scan
(`Scan.native`) for all regions.

The world's box bounds it, and the map's static cells: a body never overlaps one (the obstacles fly at
their level through free space, as the simulator's routes, roams and deviations do), so the points within
the body's radius of a static cell, less h, are never in a region (`free_centres`; each dilation and reset
keeps only the others). A dilation grows by a few half-diagonals at a time, far less than a cell, so an
unseen obstacle's region grows around walls, never through them. Nothing else is assumed of the obstacle:
not its route.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

from bpverify.native import built, compile_c

__all__ = ["Region", "Scan", "blocked_cells", "free_centres"]

_FLUSH = 4  # half-diagonals of slack before the points are dilated (the dilation overshoots by ~2 of them)
_NOISE_SIGMAS = 6.0  # range noise (standard deviations) a return may be short of the truth
_ROUNDING = 0.002  # m
_AROUND = np.array([-1, 0, 1])  # the neighbouring azimuths (and scan lines) `blocked_cells` tests
_SMALL = 2048  # cells of a region's box (within the scan's reach) below which `Region.clear` skips the tiles
_TILES = {2: 5, 3: 4}  # cells per tile edge by dimension: `Region.clear` works on the tiles a scan may reach
_BINS = 1  # `regions.c`'s pseudo-azimuth bins per ray
_TIE = 1e-9  # ray widths (and rad of elevation) within which `regions.c` leaves a point's rays to numpy


@functools.lru_cache(maxsize=64)
def _ball_offsets_cached(d: int, step: float, reach: float) -> np.ndarray:
    m = math.ceil(reach / step + 1e-9)
    off = np.argwhere(np.ones((2 * m + 1,) * d, dtype=bool)) - m
    keep = np.sqrt(((off * step) ** 2).sum(axis=1)) <= reach
    return off[keep]


@functools.lru_cache(maxsize=8)
def _inner(T: int, d: int) -> np.ndarray:
    """The offsets (T^d, d) of a tile's cells from its first."""
    return np.argwhere(np.ones((T,) * d, dtype=bool))


@functools.lru_cache(maxsize=64)
def _rim_cached(d: int, step: float, reach: float) -> np.ndarray:
    ball = _ball_offsets_cached(d, step, reach)
    dirs = np.array([v for v in np.ndindex(*(3,) * d) if any(x != 1 for x in v)], dtype=np.float64) - 1
    return np.unique(ball[np.argmax(ball @ dirs.T, axis=0)], axis=0)


def _rim(d: int, step: float, reach: float) -> np.ndarray:
    """The ball's (`_ball_offsets`) farthest offsets along the axes and the diagonals."""
    return _rim_cached(d, step, math.ceil(reach * 1e9) / 1e9)


def _ball_offsets(d: int, step: float, reach: float) -> np.ndarray:
    """The grid offsets (n, d) within `reach` (m) of a grid point (the distance a distance transform of the
    grid of edge `step` measures)."""
    return _ball_offsets_cached(d, step, math.ceil(reach * 1e9) / 1e9)  # rounded up: never a smaller ball


class Region:
    """The possible centres of one obstacle (see the module docstring).

    Parameters
    ----------
    extent : sequence of float
        The world's box (m) per axis, from 0.
    step : float
        Grid step (m).
    centre : array_like
        Where the obstacle is known to be (its first 2 or 3 coordinates are used).
    radius : float
        How far from `centre` it may be (m).
    free : numpy.ndarray, optional
        The grid points where a centre may be (`free_centres`); default everywhere.
    """

    def __init__(self, extent, step: float, centre, radius: float, free: np.ndarray | None = None):
        self.dims = len(extent)
        self.step = float(step)
        self.shape = tuple(max(1, math.ceil(float(e) / self.step)) for e in extent)
        self.half = self.step * math.sqrt(self.dims) / 2
        self.cells = np.zeros(self.shape, dtype=bool)
        self.free = free
        if free is not None and free.shape != self.shape:
            raise ValueError(f"free has shape {free.shape}, the region's grid {self.shape}")
        self.slack = self.half
        self._points: np.ndarray | None = None  # the grid points, until the cells change
        self._span: tuple[np.ndarray, np.ndarray] = (np.zeros(self.dims, int), np.zeros(self.dims, int))
        self._ball(np.asarray(centre, dtype=np.float64)[: self.dims], float(radius))

    # -- queries --------------------------------------------------------------------------------------------
    def points(self) -> np.ndarray:
        """The grid points (n, dims), m; the obstacle's centre is within `slack` of one of them."""
        if self._points is None:
            lo, hi = self._span
            sub = self.cells[tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))]
            self._points = (np.argwhere(sub) + lo + 0.5) * self.step
        return self._points

    def points_within(self, lo, hi) -> np.ndarray:
        """The grid points (n, dims) in the box from `lo` to `hi` (m, per axis; a superset: every point of the
        region within the box is among them, none outside the box grown by a cell)."""
        a = np.maximum(np.floor(np.asarray(lo, dtype=np.float64)[: self.dims] / self.step).astype(int), self._span[0])
        b = np.minimum(np.floor(np.asarray(hi, dtype=np.float64)[: self.dims] / self.step).astype(int) + 1,
                       self._span[1])
        if np.any(b <= a):
            return np.zeros((0, self.dims))
        return (np.argwhere(self.cells[tuple(slice(int(x), int(y)) for x, y in zip(a, b, strict=True))]) + a
                + 0.5) * self.step

    def contains(self, point) -> bool:
        """Whether `point` is in the region (within `slack` of a grid point)."""
        return self.meets(point, 0.0)

    def meets(self, centre, radius: float) -> bool:
        """Whether the ball of `radius` around `centre` meets the region."""
        q = np.asarray(centre, dtype=np.float64)[: self.dims]
        r = self.slack + radius + 1e-9
        # the point of q's cell is within h <= slack of q, so within r: when it is set, the ball meets the region
        at = [math.floor(x / self.step) for x in q.tolist()]
        if all(0 <= a < n for a, n in zip(at, self.shape, strict=True)) and self.cells[tuple(at)]:
            return True
        lo = [max(math.floor((x - r) / self.step), int(a)) for x, a in zip(q.tolist(), self._span[0], strict=True)]
        hi = [min(math.floor((x + r) / self.step) + 1, int(b)) for x, b in zip(q.tolist(), self._span[1], strict=True)]
        if any(b <= a for a, b in zip(lo, hi, strict=True)):
            return False
        sub = self.cells[tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))]
        if not sub.any():
            return False
        gap = np.linalg.norm((np.argwhere(sub) + np.array(lo) + 0.5) * self.step - q, axis=1)
        return float(np.min(gap)) <= r

    def bound(self, near=None, within: float = math.inf) -> tuple[np.ndarray, float]:
        """A ball (centre, radius) holding the region; with `near`, only its part within `within` of `near`
        (the nearest point alone when none is)."""
        p = self.points()
        if near is not None and len(p):
            gap = np.linalg.norm(p - np.asarray(near, dtype=np.float64)[: self.dims], axis=1)
            p = p[gap <= within] if (gap <= within).any() else p[[int(np.argmin(gap))]]
        if not len(p):
            return np.zeros(self.dims), 0.0
        c = (p.min(axis=0) + p.max(axis=0)) / 2
        return c, float(np.linalg.norm(p - c, axis=1).max()) + self.slack

    # -- updates --------------------------------------------------------------------------------------------
    def grow(self, distance: float) -> None:
        """The obstacle may have flown `distance` (m) since."""
        self.slack += max(0.0, float(distance))
        if self.slack >= _FLUSH * self.half:
            self._dilate(self.slack + self.half)
            self.slack = self.half

    def clear(self, scan: Scan, allowance: float) -> None:
        """Remove the centres `scan` saw free. ``scan.blocked(points) -> bool array`` says, for grid points seen
        from the estimate, whether a body centred anywhere within a half-diagonal of each would have met a ray
        before its return (`blocked_cells`); the estimate errs by up to `allowance` (m). A centre is cleared
        when every grid point within ``reach = slack + allowance + h`` of it is blocked (and in the grid).

        Only the region's points within the rays' longest return and two radii of the origin are candidates
        (a cleared centre is blocked itself); `regions.c` tests them one by one (`_native`), else `_cleared`
        does with arrays."""
        span_lo, span_hi = self._span
        if not scan.any or np.any(span_hi <= span_lo):
            return
        reach = self.slack + allowance + self.half
        far, o = scan.top + 2 * scan.radius, scan.origin.tolist()
        lo = [max(int(a), math.floor((o[k] - far) / self.step)) for k, a in enumerate(span_lo)]
        hi = [min(int(b), math.floor((o[k] + far) / self.step) + 1) for k, b in enumerate(span_hi)]
        if any(b <= a for a, b in zip(lo, hi, strict=True)):
            return
        lib = _native()
        flat = self._cleared(scan, reach, lo, hi) if lib is None else _cleared_native(lib, self.cells, self.step,
                                                                                         scan, reach, lo, hi)
        if not len(flat):
            return
        gone = np.unravel_index(flat, self.shape)
        self.cells[gone] = False
        self._points = None
        if any(np.any((g == a) | (g == b - 1)) for g, a, b in zip(gone, span_lo, span_hi, strict=True)):
            self._changed(tuple(slice(int(x), int(y)) for x, y in zip(span_lo, span_hi, strict=True)))  # may shrink

    def _cleared(self, scan: Scan, reach: float, lo: list[int], hi: list[int]) -> np.ndarray:
        """The flat indices of the centres in the window [lo, hi) that `scan` clears, with arrays: tiles
        of `_TILES` cells that hold points and that `Scan.maybe` does not rule out give the candidates, the
        candidates that are blocked themselves the centres to test, and only the tiles around those are tested
        for the balls of `reach`. The outcome is the same as testing every grid point near the region
        (`Scan.maybe` only drops what `blocked` would refuse)."""
        T, d, step = _TILES[self.dims], self.dims, self.step
        lo, hi = np.array(lo), np.array(hi)
        none = np.zeros(0, dtype=np.int64)
        grid = np.array(self.shape)
        span = (T - 1) / 2 * step * math.sqrt(d)  # a tile's grid points lie within this of its centre
        inner = _inner(T, d)
        tlo, thi = lo // T, -(-hi // T)
        a, nt = tlo * T, thi - tlo
        window = tuple(slice(int(x), int(y)) for x, y in zip(lo, hi, strict=True))
        if int(np.prod(hi - lo)) <= _SMALL:  # few cells: their points directly
            pts = np.argwhere(self.cells[window]) + (lo - a)
        else:
            # the tiles that hold points and that some ray may reach
            sub = np.zeros(tuple(nt * T), dtype=bool)
            b = np.minimum(thi * T, grid)
            sub[tuple(slice(0, int(y - x)) for x, y in zip(a, b, strict=True))] = \
                self.cells[tuple(slice(int(x), int(y)) for x, y in zip(a, b, strict=True))]
            held = sub.reshape(tuple(x for n in nt for x in (int(n), T))).any(axis=tuple(range(1, 2 * d, 2)))
            tiles = np.argwhere(held)
            if not len(tiles):
                return none
            tiles = tiles[scan.maybe((tiles + tlo) * T * step + T / 2 * step, span)]
            if not len(tiles):
                return none
            pts = (tiles[:, None, :] * T + inner[None, :, :]).reshape(-1, d)  # within `sub`
            pts = pts[sub[tuple(pts.T)]]
        # the region's points there, blocked themselves: the centres that may be cleared
        pts = pts[scan.blocked((pts + a + 0.5) * step)]
        if not len(pts):
            return none
        ball = _ball_offsets(d, step, reach)
        # most fail on the ball's rim: first its farthest point away from the origin, then those along the axes
        # and the diagonals (necessary conditions, so the same centres survive)
        rel = (pts + a + 0.5) * step - scan.origin[None, :d]
        for probes in (ball[np.argmax(ball @ rel.T, axis=0)][:, None, :], _rim(d, step, reach)[None, :, :]):
            g = pts[:, None, :] + probes + a
            ok = np.all((g >= 0) & (g < grid), axis=2)
            ok[ok] = scan.blocked((g[ok] + 0.5) * step)
            keep = ok.all(axis=1)
            pts, rel = pts[keep], rel[keep]
            if not len(pts):
                return none
        # every grid point within `reach` of them: the tiles around theirs, tested where `maybe` allows
        m = math.ceil(reach / step + 1e-9)
        mt = -(-m // T)
        near = np.zeros(tuple(nt + 2 * mt), dtype=bool)
        near[tuple((pts // T + mt).T)] = True
        near = ndimage.maximum_filter(near, size=2 * mt + 1, mode="constant")
        ntiles = np.argwhere(near) - mt  # tile indices relative to `tlo` (may be outside the region's tiles)
        centres = (ntiles + tlo) * T * step + T / 2 * step
        ntiles = ntiles[scan.maybe(centres, span)]
        free = np.zeros(tuple((nt + 2 * mt) * T + 2 * m), dtype=bool)  # `sub`'s cells at offset mt*T + m
        if len(ntiles):
            q = (ntiles[:, None, :] * T + inner[None, :, :]).reshape(-1, d)  # relative to `a`
            g = q + a
            q = q[np.all((g >= 0) & (g < grid), axis=1)]  # beyond the grid: not free
            free[tuple((q + mt * T + m).T)] = scan.blocked((q + a + 0.5) * step)
        flat = np.ravel_multi_index(tuple((pts + mt * T + m).T), free.shape)
        offs = np.ravel_multi_index(tuple((ball + m).T), free.shape) - np.ravel_multi_index((m,) * d, free.shape)
        fr = free.ravel()
        cleared = np.zeros(len(pts), dtype=bool)
        chunk = max(1, 2_000_000 // len(offs))
        for i in range(0, len(pts), chunk):
            cleared[i: i + chunk] = fr[flat[i: i + chunk, None] + offs[None, :]].all(axis=1)
        return np.ravel_multi_index(tuple((pts[cleared] + a).T), self.shape)

    def reset(self, centre, radius: float) -> None:
        """A detection: the centre is within `radius` of `centre` (and still in the region): the grid points
        within ``radius + h`` of `centre` (`_ball`) that are within ``slack + h`` of a point, or all of them
        when none is."""
        reach = self.slack + self.half
        box, ball = self._ball_mask(np.asarray(centre, dtype=np.float64)[: self.dims], float(radius))
        # the old points within `reach` of the ball's box, over a window that holds them (read before clearing)
        ball_off = _ball_offsets(self.dims, self.step, reach)
        m = int(np.abs(ball_off).max()) + 1
        start = np.array([x.start for x in box])
        stop = np.array([x.stop for x in box])
        wlo, whi = np.maximum(start - m, 0), np.minimum(stop + m, self.shape)
        old = self.cells[tuple(slice(int(x), int(y)) for x, y in zip(wlo, whi, strict=True))]
        kept = None
        if old.any():
            near = _dilated(old, ball_off, _native())
            near = near[tuple(slice(int(x - w), int(y - w)) for x, y, w in zip(start, stop, wlo, strict=True))]
            kept = ball & near
        new = kept if kept is not None and kept.any() else ball
        if self.free is not None and (new & self.free[box]).any():  # (a fit wholly off the free space: kept)
            new = new & self.free[box]
        lo, hi = self._span
        if np.all(hi > lo):
            self.cells[tuple(slice(int(x), int(y)) for x, y in zip(lo, hi, strict=True))] = False
        self.cells[box] = new
        idx = np.argwhere(new)
        self._span = (idx.min(axis=0) + start, idx.max(axis=0) + start + 1)
        self._points = None
        self.slack = self.half

    # -- the grid -------------------------------------------------------------------------------------------
    def _changed(self, box: tuple[slice, ...]) -> None:
        """The cells changed within `box` only: the points' bounding box (within the old one and `box`), anew."""
        start, stop = np.array([x.start for x in box]), np.array([x.stop for x in box])
        lo, hi = self._span
        if np.any(hi <= lo):  # no points before
            lo, hi = start, stop
        lo, hi = np.minimum(lo, start), np.maximum(hi, stop)
        sub = self.cells[tuple(slice(int(x), int(y)) for x, y in zip(lo, hi, strict=True))]
        held = [np.flatnonzero(sub.any(axis=tuple(b for b in range(self.dims) if b != a))) for a in range(self.dims)]
        self._span = ((np.array([h[0] for h in held]) + lo, np.array([h[-1] for h in held]) + lo + 1)
                      if len(held[0]) else (lo, lo))
        self._points = None

    def _ball(self, centre: np.ndarray, radius: float) -> tuple[slice, ...]:
        """Set every grid point within ``radius + h`` of `centre` (so that the ball is within h of them)."""
        box, mask = self._ball_mask(centre, radius)
        self.cells[box] |= mask
        self._changed(box)
        return box

    def _ball_mask(self, centre: np.ndarray, radius: float) -> tuple[tuple[slice, ...], np.ndarray]:
        """The grid points within ``radius + h`` of `centre`: a box and its mask (a centre outside the world's
        box, none within: its nearest grid point)."""
        r = radius + self.half
        lo = np.maximum(np.floor((centre - r) / self.step).astype(int), 0)
        hi = np.minimum(np.ceil((centre + r) / self.step).astype(int) + 1, self.shape)
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        d2 = 0.0
        for axis, (s, c) in enumerate(zip(box, centre, strict=True)):
            g = ((np.arange(s.start, s.stop) + 0.5) * self.step - c) ** 2
            d2 = d2 + g.reshape((-1,) + (1,) * (self.dims - 1 - axis))
        mask = np.broadcast_to(d2 <= r * r, tuple(max(0, s.stop - s.start) for s in box))
        if not mask.any():
            near = np.clip((centre / self.step).astype(int), 0, np.array(self.shape) - 1)
            return tuple(slice(int(a), int(a) + 1) for a in near), np.ones((1,) * self.dims, dtype=bool)
        return box, mask.copy()

    def _box(self, margin: float) -> tuple[tuple[slice, ...], np.ndarray]:
        """The bounding box of the points grown by `margin` (m), clipped to the grid, and its cells (a copy)."""
        pad = math.ceil(margin / self.step)
        lo = np.maximum(self._span[0] - pad, 0)
        hi = np.minimum(self._span[1] + pad, self.shape)
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        return box, self.cells[box].copy()

    def _dilate(self, radius: float) -> None:
        """Set every grid point within `radius` of a point (`_dilated`); the bounding box grows by the ball's
        extent along each axis."""
        lo, hi = self._span
        if np.any(hi <= lo):
            return
        ball = _ball_offsets(self.dims, self.step, radius)
        box, sub = self._box(radius + self.step)
        grown = _dilated(sub, ball, _native())
        self.cells[box] = grown if self.free is None else grown & self.free[box]
        if self.free is None:
            k = ball.max(axis=0)
            self._span = (np.maximum(lo - k, 0), np.minimum(hi + k, self.shape))
            self._points = None
        else:
            self._changed(box)


def free_centres(static: np.ndarray, cell: float, step: float, clearance: float) -> np.ndarray:
    """The grid points (`Region`'s grid of edge `step` over the map `static` of cells of edge `cell`, which
    `step` divides) at least `clearance` (m) from every static cell: where a centre within h of the point may
    be, for a body of radius ``clearance + h``. Only the cells next to a point's matter, so `clearance` must
    be below a cell; beyond the map is free."""
    n = round(cell / step)
    if abs(n * step - cell) > 1e-9 * cell or not 0 < clearance < cell:
        raise ValueError(f"step {step} must divide the cell {cell}, and clearance {clearance} be within a cell")
    d = static.ndim
    u = (np.arange(n) + 0.5) * step  # a point's place in its cell, per axis
    gaps = {-1: u, 0: np.zeros(n), 1: cell - u}  # its distance along an axis to the neighbouring cell that way
    near = np.zeros(tuple(s * n for s in static.shape), dtype=bool)
    for off in np.ndindex(*(3,) * d):
        o = [int(x) - 1 for x in off]
        d2 = sum(gaps[x].reshape((-1,) + (1,) * (d - 1 - a)) ** 2 for a, x in enumerate(o))
        close = np.broadcast_to(d2 < clearance * clearance, (n,) * d)
        if not close.any():
            continue
        shifted = np.zeros_like(static, dtype=bool)  # shifted[c] = static[c + o] (beyond the map: free)
        dst = tuple(slice(max(0, -x), s - max(0, x)) for x, s in zip(o, static.shape, strict=True))
        src = tuple(slice(max(0, x), s - max(0, -x)) for x, s in zip(o, static.shape, strict=True))
        shifted[dst] = static[src]
        near |= np.kron(shifted, close).astype(bool)
    return ~near


def _rows(ball: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`bp_dilate`'s rows of `ball`: the offsets (k, 2) along the first two axes (a leading 0 in 2D) and the
    half-width along the last of each."""
    return _rows_cached(np.ascontiguousarray(ball, dtype=np.int64).tobytes(), ball.shape[1])


@functools.lru_cache(maxsize=64)
def _rows_cached(data: bytes, d: int) -> tuple[np.ndarray, np.ndarray]:
    padded = np.pad(np.frombuffer(data, dtype=np.int64).reshape(-1, d), ((0, 0), (3 - d, 0)))
    keys, inverse = np.unique(padded[:, :2], axis=0, return_inverse=True)
    widths = np.zeros(len(keys), dtype=np.int64)
    np.maximum.at(widths, inverse.ravel(), np.abs(padded[:, 2]))
    return np.ascontiguousarray(keys, dtype=np.int64), widths


def _dilated(sub: np.ndarray, ball: np.ndarray, lib: ctypes.CDLL | None = None) -> np.ndarray:
    """`sub` dilated by the grid offsets `ball` (symmetric, as `_ball_offsets`), within `sub`'s box: the
    dilations along the first axis (by each half-width the ball has), shifted along the others and joined;
    with `lib` (`_native`), `bp_dilate` widens the runs of each row along the last axis instead."""
    if lib is not None:
        keys, widths = _rows(ball)
        out = np.zeros(sub.shape, dtype=bool)
        shape = (1,) * (3 - sub.ndim) + sub.shape
        lib.bp_dilate(*shape, np.ascontiguousarray(sub).ctypes.data, len(widths), keys.ctypes.data,
                      widths.ctypes.data, out.ctypes.data)
        return out
    widths: dict[tuple[int, ...], int] = {}
    for o in ball:
        key = tuple(int(x) for x in o[1:])
        widths[key] = max(widths.get(key, 0), abs(int(o[0])))
    along = [sub]
    cur = sub.copy()
    for w in range(1, max(widths.values()) + 1):
        if w < len(sub):
            cur[w:] |= sub[:-w]
            cur[:-w] |= sub[w:]
        along.append(cur.copy())
    out = np.zeros_like(sub)
    for key, w in widths.items():
        if any(abs(r) >= n for r, n in zip(key, sub.shape[1:], strict=True)):
            continue
        dst = (slice(None),) + tuple(slice(r, n) if r >= 0 else slice(0, n + r)
                                     for r, n in zip(key, sub.shape[1:], strict=True))
        src = (slice(None),) + tuple(slice(0, n - r) if r >= 0 else slice(-r, n)
                                     for r, n in zip(key, sub.shape[1:], strict=True))
        out[dst] |= along[w][src]
    return out


class Scan:
    """One scan's free space, seen from `origin` (`blocked_cells`'s arguments): `blocked` for grid points, and
    `maybe`, a cheap superset test for balls of them, so that the grid points no ray reaches are never tested.

    A point q is blocked only when some ray with a return at range L has ``|q - origin| < L + 2 radius``
    (it lies beyond the body's radius along the ray, within it across, and short of ``L + radius``), among
    the rays `blocked_cells` tests for it: its 3 nearest azimuths on its 3 nearest scan lines. `maybe` bounds
    the azimuths and elevations a ball's points are seen at, and takes the longest return there (a sparse
    table of maxima over azimuth windows, per scan line), on the lines whose elevation is within the body's
    angular radius of the ball's (a ray passes within a radius of a point it blocks)."""

    def __init__(self, origin, units, lines, n_az: int, ranges, radius: float, half: float, noise: float):
        self.origin, self.units, self.lines, self.n_az = origin, units, lines, n_az
        self.ranges, self.radius, self.half, self.noise = ranges, radius, half, noise
        raw = np.asarray(ranges, dtype=np.float64) - (_NOISE_SIGMAS * noise + _ROUNDING)
        limit = np.where(np.isfinite(raw), raw, -np.inf).reshape(-1, n_az)  # (lines, azimuths)
        self.any = bool(np.isfinite(limit).any()) and radius > half
        self._raw, self._limit = raw, limit
        self._table: np.ndarray | None = None  # built on the first `maybe`
        self._native: tuple | None = None  # `regions.c`'s arguments, on the first native clear
        self._keep: tuple = ()  # the arrays they point to
        self._tops = limit.max(axis=1)
        self.top = float(self._tops.max())  # the longest return's limit (m; -inf: none)

    def _windows(self) -> np.ndarray:
        """Maxima over windows of 2^k azimuths from each (twice round, for windows across 0): (levels, lines,
        2 azimuths)."""
        if self._table is None:
            n = self.n_az
            levels = int(math.floor(math.log2(n))) + 1
            table = np.full((levels, len(self._limit), 2 * n), -np.inf)
            table[0, :, :n] = table[0, :, n:] = self._limit
            for k in range(1, levels):
                w = 2 ** (k - 1)
                np.maximum(table[k - 1, :, : 2 * n - w], table[k - 1, :, w:], out=table[k, :, : 2 * n - w])
                table[k, :, 2 * n - w:] = table[k - 1, :, 2 * n - w:]  # (windows past the end: never read)
            self._table = table
        return self._table

    def native(self, lib: ctypes.CDLL) -> tuple:
        """`bp_clear`'s arguments from the scan: the integers (dims, azimuths, lines, bins) and the pointers to
        the origin, the rays' units, the lines' elevations, the limits (`blocked_cells`'s, inf where no
        return) and, per pseudo-azimuth bin (`_bin_rays`), the square of the longest limit plus two radii
        among the rays a point in the bin may test (-1: none)."""
        if self._native is None:
            d = len(self.units[0])
            rays = _bin_rays(self.n_az)
            reach2 = np.empty(len(rays))
            top = self._limit[0] if len(self._limit) == 1 else self._limit.max(axis=0)
            lib.bp_reach2(len(rays), rays.shape[1], rays.ctypes.data, np.ascontiguousarray(top).ctypes.data,
                          self.radius, reach2.ctypes.data)
            arrays = (np.ascontiguousarray(self.origin[:d], dtype=np.float64),
                      np.ascontiguousarray(self.units, dtype=np.float64),
                      np.ascontiguousarray(self.lines, dtype=np.float64), np.ascontiguousarray(self._raw), reach2)
            self._keep = arrays
            self._native = (d, self.n_az, len(self.lines), len(reach2), [x.ctypes.data for x in arrays])
        return self._native

    def blocked(self, points: np.ndarray) -> np.ndarray:
        return blocked_cells(points, self.origin, self.units, self.lines, self.n_az, self.ranges, self.radius,
                             self.half, self.noise)

    def maybe(self, centres: np.ndarray, within: float) -> np.ndarray:
        """For each centre (n, d), whether some grid point within `within` (m) of it may be blocked (False:
        none is)."""
        n, d = centres.shape
        q = centres - self.origin[None, :d]
        dist = np.sqrt((q * q).sum(axis=1))
        flat = np.hypot(q[:, 0], q[:, 1])
        width = 2 * math.pi / self.n_az
        bearing = np.arctan2(q[:, 1], q[:, 0])
        spread = np.arcsin(np.clip(within / np.maximum(flat, 1e-12), 0.0, 1.0))
        first = np.floor((bearing - spread) / width).astype(np.int64) - 1
        last = np.ceil((bearing + spread) / width).astype(np.int64) + 1
        count = last - first + 1
        whole = (flat <= within) | (count >= self.n_az)
        count = np.clip(count, 1, self.n_az)
        start = first % self.n_az
        level = np.floor(np.log2(count)).astype(np.int64)
        table = self._windows()
        best = np.maximum(table[level, :, start], table[level, :, start + count - 2 ** level])  # (n, L)
        best = np.where(whole[:, None], self._tops[None, :], best)
        if d == 3 and len(self.lines) > 1:  # the scan lines nearest the elevations the ball is seen at
            el = np.arctan2(q[:, 2], flat)
            tilt = np.arcsin(np.clip(within / np.maximum(dist, 1e-12), 0.0, 1.0))
            low = np.searchsorted(self.lines, el - tilt) - 1
            high = np.searchsorted(self.lines, el + tilt) + 1
            rows = np.arange(len(self.lines))[None, :]
            # and within the body's angular radius of them (the ray passes within a radius of the point)
            wide = np.arcsin(np.clip(self.radius / np.maximum(dist - within, 1e-12), 0.0, 1.0))[:, None]
            off = np.abs(self.lines[None, :] - el[:, None]) - tilt[:, None]
            near = (((rows >= low[:, None]) & (rows <= high[:, None]) & (off < wide + 1e-9))
                    | (dist <= within + self.radius)[:, None])
            best = np.where(near, best, -np.inf)
        return dist - within < best.max(axis=1) + 2 * self.radius


def blocked_cells(points: np.ndarray, origin: np.ndarray, units: np.ndarray, lines: np.ndarray, n_az: int,
                  ranges: np.ndarray, radius: float, half: float, noise: float) -> np.ndarray:
    """For each grid point (n, d), whether a body of `radius` centred anywhere within `half` of it would have
    met one of the scan's rays before its return, seen from `origin` (d = 2: planar, bodies as cylinders;
    d = 3: balls). Each point is tested against the rays nearest its bearing (3 azimuths on each of the 3
    nearest scan lines); a ray with no return tests nothing.

    `units` are the rays' unit directions over the d axes (``len(lines) * n_az``, d), line by line, each line
    a full circle of `n_az` azimuths starting at 0; `lines` the lines' elevations (rad, increasing)."""
    n, d = points.shape
    if radius - half <= 0 or n == 0:
        return np.zeros(n, dtype=bool)
    q = points - origin[None, :d]
    i0 = np.rint(np.arctan2(q[:, 1], q[:, 0]) / (2 * math.pi / n_az)).astype(np.int64)
    az = (i0[:, None] + _AROUND[None, :]) % n_az  # (n, 3)
    if d == 2:
        ray = az
    else:
        j0 = np.searchsorted(lines, np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1])))
        rows = np.clip(j0[:, None] + _AROUND[None, :], 0, len(lines) - 1)
        ray = (rows[:, :, None] * n_az + az[:, None, :]).reshape(n, -1)  # (n, 9)
    u = units[ray]  # (n, k, d)
    along = q[:, None, 0] * u[:, :, 0]
    qq = q[:, 0] * q[:, 0]
    for i in range(1, d):  # the sums in the axes' order
        along = along + q[:, None, i] * u[:, :, i]
        qq = qq + q[:, i] * q[:, i]
    perp = np.sqrt(np.maximum(qq[:, None] - along * along, 0.0)) + half
    entry = along + half - np.sqrt(np.maximum(radius * radius - perp * perp, 0.0))
    limit = (ranges - (_NOISE_SIGMAS * noise + _ROUNDING))[ray]  # inf where no return: tests nothing
    hit = (along - half > radius) & (perp < radius) & (entry < limit) & np.isfinite(limit)
    return hit.any(axis=1)


@functools.lru_cache(maxsize=8)
def _bin_rays(n_az: int) -> np.ndarray:
    """Per bin of `regions.c`'s pseudo-azimuth (the diamond angle p in [0, 4), `_BINS` bins a ray), the
    azimuths (bins, k) a point in it may test: those within two of the bin's bearings (one for the rays
    `blocked_cells` tests beside the nearest, one for rounding)."""
    bins = _BINS * n_az
    p = np.arange(bins + 1) * (4 / bins)
    x = np.where(p <= 2, 1 - p, p - 3)  # the direction at each bin's edge
    y = np.where(p <= 1, p, np.where(p <= 3, 2 - p, p - 4))
    bearing = np.arctan2(y, x) % (2 * math.pi)
    bearing[-1] = 2 * math.pi
    width = 2 * math.pi / n_az
    first = np.floor(bearing[:-1] / width).astype(np.int64) - 2
    last = np.ceil(bearing[1:] / width).astype(np.int64) + 2
    rays = first[:, None] + np.arange(int((last - first).max()) + 1)[None, :]
    return np.minimum(rays, last[:, None]) % n_az


@functools.lru_cache(maxsize=64)
def _ball_padded(d: int, step: float, reach: float) -> tuple[np.ndarray, list[int]]:
    """`_ball_offsets`, the farthest first, over 3 axes (a leading 0 in 2D), contiguous: `bp_clear`'s ball; and
    its extent per axis."""
    ball = _ball_offsets_cached(d, step, reach)
    ball = ball[np.argsort(-(ball * ball).sum(axis=1), kind="stable")]
    ball = np.ascontiguousarray(np.pad(ball, ((0, 0), (3 - d, 0))), dtype=np.int64)
    return ball, np.abs(ball).max(axis=0).tolist()


def _cleared_native(lib: ctypes.CDLL, cells: np.ndarray, step: float, scan: Scan, reach: float, lo: list[int],
                    hi: list[int]) -> np.ndarray:
    """`Region._cleared` by `bp_clear`: the flat indices of the centres of `cells` in the window [lo, hi) that
    `scan` clears (the undecided ones tested with `blocked_cells`)."""
    d, pad = cells.ndim, 3 - cells.ndim
    dims, n_az, n_lines, n_bins, ptrs = scan.native(lib)
    ball, m = _ball_padded(d, step, math.ceil(reach * 1e9) / 1e9)
    lo3, hi3 = [0] * pad + lo, [1] * pad + hi
    # the grid's shape, the window's corners, the ball's extent; (out) how many undecided
    geo = np.array([1] * pad + list(cells.shape) + lo3 + hi3 + m + [0], dtype=np.int64)
    size = math.prod(b - a for a, b in zip(lo3, hi3, strict=True))
    memo = np.zeros(math.prod(b - a + 2 * e for a, b, e in zip(lo3, hi3, m, strict=True)), dtype=np.uint8)
    out = np.empty(2 * size, dtype=np.int64)
    n = lib.bp_clear(dims, n_az, n_lines, n_bins, *ptrs, scan.radius, scan.half, 2 * math.pi / n_az, _TIE, step,
                     cells.ctypes.data, geo.ctypes.data, ball.ctypes.data, len(ball), memo.ctypes.data,
                     out.ctypes.data)
    if not geo[12]:
        return out[:n]
    pts = np.stack(np.unravel_index(out[size: size + geo[12]], cells.shape), axis=1)
    g = pts[:, None, :] + ball[None, :, pad:]
    ok = np.all((g >= 0) & (g < np.array(cells.shape)), axis=2)
    ok[ok] = scan.blocked((g[ok] + 0.5) * step)
    return np.concatenate([out[:n], np.ravel_multi_index(tuple(pts[ok.all(axis=1)].T), cells.shape)])


_SOURCE = Path(__file__).with_name("regions.c")


def _open(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.bp_clear.argtypes = ([ctypes.c_int64] * 4 + [ctypes.c_void_p] * 5 + [ctypes.c_double] * 5
                             + [ctypes.c_void_p] * 3 + [ctypes.c_int64] + [ctypes.c_void_p] * 2)
    lib.bp_clear.restype = ctypes.c_int64
    lib.bp_reach2.argtypes = [ctypes.c_int64] * 2 + [ctypes.c_void_p] * 2 + [ctypes.c_double, ctypes.c_void_p]
    lib.bp_reach2.restype = None
    lib.bp_dilate.argtypes = [ctypes.c_int64] * 3 + [ctypes.c_void_p, ctypes.c_int64] + [ctypes.c_void_p] * 3
    lib.bp_dilate.restype = None
    return lib


@functools.cache
def _native() -> ctypes.CDLL | None:
    """`regions.c`, built on first use (`bpverify.native`), if it clears and dilates test regions exactly as
    the arrays do; else None (the arrays)."""
    tag = hashlib.sha256(_SOURCE.read_bytes() + sys.platform.encode()).hexdigest()[:16]
    lib = built(f"regions-{tag}.so", lambda path: compile_c(_SOURCE, path, ["-std=gnu99", "-ffp-contract=off"]),
                _open)
    return lib if lib is not None and _agrees(lib) else None


def _agrees(lib: ctypes.CDLL) -> bool:
    """Whether `lib` clears and dilates random regions under test scans as the arrays do."""
    from .sensors import Lidar

    rng = np.random.default_rng(0)
    for dims in (2, 3):
        occ = np.zeros((6, 6) if dims == 2 else (6, 6, 3), dtype=bool)
        occ[4, 1:5] = True
        lidar = Lidar(180, 5.0, 0.01, 0.2, elevations=(0.0,) if dims == 2 else tuple(np.linspace(-0.6, 0.6, 13)))
        step = 1.0 / (25 if dims == 2 else 20)
        for _ in range(4 - dims):
            origin = np.array([2.5, 2.5, 1.5]) + rng.uniform(-0.4, 0.4, 3)
            ranges = lidar.scan(origin, occ, 1.0, np.array([[4.0, 2.0, 1.6]]), np.array([0.12]), rng)
            units = lidar.directions[:, :dims] / np.linalg.norm(lidar.directions[:, :dims], axis=1)[:, None]
            lines = np.arcsin(np.clip(lidar.directions[:: lidar.n_rays, 2], -1.0, 1.0))
            centre = np.append(rng.uniform(1.5, 3.0, 2), 1.5)[:dims]
            reg = Region(occ.shape, step, centre, rng.uniform(0.2, 0.3) / (dims - 1))
            scan = Scan(origin, units, lines, lidar.n_rays, ranges, 0.12, reg.half, 0.01)
            if dims == 2:  # a ball of one point: every blocked point of a full window cleared
                idx = np.argwhere(np.ones((100, 100), dtype=bool)) + 25
                want = np.ravel_multi_index(tuple(idx[scan.blocked((idx + 0.5) * step)].T), reg.shape)
                got = _cleared_native(lib, np.ones(reg.shape, dtype=bool), step, scan, step / 4, [25, 25], [125, 125])
                if not np.array_equal(np.sort(got), want):
                    return False
            lo, hi = (x.tolist() for x in reg._span)
            reach = reg.half * rng.uniform(1.5, 4.0)
            want = reg._cleared(scan, reach, lo, hi)
            if not np.array_equal(np.sort(want), np.sort(_cleared_native(lib, reg.cells, step, scan, reach, lo, hi))):
                return False
            ball = _ball_offsets(dims, step, reach)
            sub = reg._box(reach + step)[1]
            if not np.array_equal(_dilated(sub, ball), _dilated(sub, ball, lib)):
                return False
    return True
