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
  (`blocked_cells`, then a distance transform);
- `reset` to a detection: the fit's ball (error bound plus a) intersected with the region.

The world's box bounds it: the obstacles fly between cell centres of the map. Nothing else is assumed of
the obstacle — not its route, nor the walls (a deviation flies straight), so an unseen obstacle's region
grows through walls at its speed.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy import ndimage

__all__ = ["Region", "Scan", "blocked_cells"]

_FLUSH = 4  # half-diagonals of slack before the points are dilated (the dilation overshoots by ~2 of them)
_NOISE_SIGMAS = 6.0  # range noise (standard deviations) a return may be short of the truth
_ROUNDING = 0.002  # m
_TILE = 8  # cells per tile edge: `Region.clear` works on the tiles a scan may reach


@functools.lru_cache(maxsize=64)
def _ball_offsets_cached(d: int, step: float, reach: float) -> np.ndarray:
    m = math.ceil(reach / step + 1e-9)
    off = np.argwhere(np.ones((2 * m + 1,) * d, dtype=bool)) - m
    keep = np.sqrt(((off * step) ** 2).sum(axis=1)) <= reach
    return off[keep]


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
    """

    def __init__(self, extent, step: float, centre, radius: float):
        self.dims = len(extent)
        self.step = float(step)
        self.shape = tuple(max(1, math.ceil(float(e) / self.step)) for e in extent)
        self.half = self.step * math.sqrt(self.dims) / 2
        self.cells = np.zeros(self.shape, dtype=bool)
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
        lo = np.maximum(np.floor((q - r) / self.step).astype(int), self._span[0])
        hi = np.minimum(np.floor((q + r) / self.step).astype(int) + 1, self._span[1])
        if np.any(hi <= lo):
            return False
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        idx = np.argwhere(self.cells[box])
        return len(idx) > 0 and float(np.min(np.linalg.norm((idx + lo + 0.5) * self.step - q, axis=1))) <= r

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

        Only the region's part the rays can reach is worked on: tiles of `_TILE` cells that hold points and
        that `Scan.maybe` does not rule out give the candidates, the candidates that are blocked themselves
        the centres to test, and only the tiles around those are tested for the balls of `reach`. The
        outcome is the same as testing every grid point near the region (`Scan.maybe` only drops what
        `blocked` would refuse)."""
        lo, hi = self._span
        if np.any(hi <= lo) or not scan.any:
            return
        reach = self.slack + allowance + self.half
        T, d, step = _TILE, self.dims, self.step
        grid = np.array(self.shape)
        tlo, thi = lo // T, -(-hi // T)
        sub = np.zeros(tuple((thi - tlo) * T), dtype=bool)
        a, b = tlo * T, np.minimum(thi * T, grid)
        sub[tuple(slice(0, int(y - x)) for x, y in zip(a, b, strict=True))] = \
            self.cells[tuple(slice(int(x), int(y)) for x, y in zip(a, b, strict=True))]
        nt = thi - tlo
        tiled = sub.reshape(tuple(x for n in nt for x in (int(n), T)))
        held = tiled.any(axis=tuple(range(1, 2 * d, 2)))
        tiles = np.argwhere(held)
        if not len(tiles):
            return
        span = (T - 1) / 2 * step * math.sqrt(d)  # the tile's grid points lie within this of its centre
        tiles = tiles[scan.maybe((tiles + tlo) * T * step + T / 2 * step, span)]
        if not len(tiles):
            return
        # the region's points in those tiles, blocked themselves: the centres that may be cleared
        inner = np.argwhere(np.ones((T,) * d, dtype=bool))
        pts = (tiles[:, None, :] * T + inner[None, :, :]).reshape(-1, d)  # within `sub`
        pts = pts[sub[tuple(pts.T)]]
        pts = pts[scan.blocked((pts + a + 0.5) * step)]
        if not len(pts):
            return
        # every grid point within `reach` of them: the tiles around theirs, tested where `maybe` allows
        m = math.ceil(reach / step + 1e-9)
        mt = -(-m // T)
        near = np.zeros(tuple(nt + 2 * mt), dtype=bool)
        near[tuple((np.unique(pts // T, axis=0) + mt).T)] = True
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
        ball = _ball_offsets(d, step, reach)
        flat = np.ravel_multi_index(tuple((pts + mt * T + m).T), free.shape)
        offs = np.ravel_multi_index(tuple((ball + m).T), free.shape) - np.ravel_multi_index((m,) * d, free.shape)
        fr = free.ravel()
        cleared = np.zeros(len(pts), dtype=bool)
        chunk = max(1, 2_000_000 // len(offs))
        for i in range(0, len(pts), chunk):
            cleared[i: i + chunk] = fr[flat[i: i + chunk, None] + offs[None, :]].all(axis=1)
        if not cleared.any():
            return
        gone = pts[cleared] + a
        self.cells[tuple(gone.T)] = False
        self._points = None
        if np.any((gone == lo) | (gone == hi - 1)):  # the bounding box may shrink
            self._changed(tuple(slice(int(x), int(y)) for x, y in zip(lo, hi, strict=True)))

    def reset(self, centre, radius: float) -> None:
        """A detection: the centre is within `radius` of `centre` (and still in the region)."""
        reach = self.slack + self.half
        old_box, old = self._box(reach + self.step)
        self.cells[old_box] = False
        box = self._ball(np.asarray(centre, dtype=np.float64)[: self.dims], float(radius))
        # keep what is also within `reach` of the old points (over the old box grown: beyond it, nothing is)
        gap = ndimage.distance_transform_edt(~np.pad(old, 1), sampling=self.step)
        near = np.zeros(self.shape, dtype=bool)
        near[old_box] = gap[tuple(slice(1, n + 1) for n in old.shape)] <= reach
        kept = self.cells[box] & near[box]
        if kept.any():
            self.cells[box] = kept
        self.slack = self.half
        self._changed(box)

    # -- the grid -------------------------------------------------------------------------------------------
    def _changed(self, box: tuple[slice, ...]) -> None:
        """The cells changed within `box` only: the points' bounding box (within the old one and `box`), anew."""
        start, stop = np.array([x.start for x in box]), np.array([x.stop for x in box])
        lo, hi = self._span
        if np.any(hi <= lo):  # no points before
            lo, hi = start, stop
        lo, hi = np.minimum(lo, start), np.maximum(hi, stop)
        idx = np.argwhere(self.cells[tuple(slice(int(x), int(y)) for x, y in zip(lo, hi, strict=True))])
        self._span = (idx.min(axis=0) + lo, idx.max(axis=0) + lo + 1) if len(idx) else (lo, lo)
        self._points = None

    def _ball(self, centre: np.ndarray, radius: float) -> tuple[slice, ...]:
        """Set every grid point within ``radius + h`` of `centre` (so that the ball is within h of them)."""
        r = radius + self.half
        lo = np.maximum(np.floor((centre - r) / self.step).astype(int), 0)
        hi = np.minimum(np.ceil((centre + r) / self.step).astype(int) + 1, self.shape)
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        grids = np.meshgrid(*[(np.arange(s.start, s.stop) + 0.5) * self.step for s in box], indexing="ij")
        d2 = sum((g - c) ** 2 for g, c in zip(grids, centre, strict=True))
        self.cells[box] |= d2 <= r * r
        if not self.cells[box].any():  # a centre outside the world's box: its nearest grid point
            near = np.clip((centre / self.step).astype(int), 0, np.array(self.shape) - 1)
            self.cells[tuple(near)] = True
            box = tuple(slice(int(a), int(a) + 1) for a in near)
        self._changed(box)
        return box

    def _box(self, margin: float) -> tuple[tuple[slice, ...], np.ndarray]:
        """The bounding box of the points grown by `margin` (m), clipped to the grid, and its cells (a copy)."""
        pad = math.ceil(margin / self.step)
        lo = np.maximum(self._span[0] - pad, 0)
        hi = np.minimum(self._span[1] + pad, self.shape)
        box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
        return box, self.cells[box].copy()

    def _dilate(self, radius: float) -> None:
        if not len(self.points()):
            return
        box, sub = self._box(radius + self.step)
        gap = ndimage.distance_transform_edt(~sub, sampling=self.step)
        self.cells[box] = gap <= radius
        self._changed(box)


class Scan:
    """One scan's free space, seen from `origin` (`blocked_cells`'s arguments): `blocked` for grid points, and
    `maybe`, a cheap superset test for balls of them, so that the grid points no ray reaches are never tested.

    A point q is blocked only when some ray with a return at range L has ``|q - origin| < L + 2 radius``
    (it lies beyond the body's radius along the ray, within it across, and short of ``L + radius``), among
    the rays `blocked_cells` tests for it: its 3 nearest azimuths (on any scan line)."""

    def __init__(self, origin, units, lines, n_az: int, ranges, radius: float, half: float, noise: float):
        self.origin, self.units, self.lines, self.n_az = origin, units, lines, n_az
        self.ranges, self.radius, self.half, self.noise = ranges, radius, half, noise
        limit = np.asarray(ranges, dtype=np.float64) - (_NOISE_SIGMAS * noise + _ROUNDING)
        limit = np.where(np.isfinite(limit), limit, -np.inf).reshape(-1, n_az).max(axis=0)  # per azimuth
        self.any = bool(np.isfinite(limit).any()) and radius > half
        # a sparse table of maxima over azimuth windows (twice round, for windows across 0)
        table = [np.concatenate([limit, limit])]
        while 2 ** len(table) <= n_az:
            w = 2 ** (len(table) - 1)
            prev = table[-1]
            table.append(np.maximum(prev, np.concatenate([prev[w:], np.full(w, -np.inf)])))
        self._table = np.stack(table)
        self._top = float(limit.max())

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
        best = np.maximum(self._table[level, start], self._table[level, start + count - 2 ** level])
        best = np.where(whole, self._top, best)
        return dist - within < best + 2 * self.radius


def blocked_cells(points: np.ndarray, origin: np.ndarray, units: np.ndarray, lines: np.ndarray, n_az: int,
                  ranges: np.ndarray, radius: float, half: float, noise: float) -> np.ndarray:
    """For each grid point (n, d), whether a body of `radius` centred anywhere within `half` of it would have
    met one of the scan's rays before its return, seen from `origin` (d = 2: planar, bodies as cylinders;
    d = 3: balls). Each point is tested against the rays nearest its bearing (3 azimuths on each of the 3
    nearest scan lines); a ray with no return tests nothing.

    `units` are the rays' unit directions over the d axes (``len(lines) * n_az``, d), line by line, each line
    a full circle of `n_az` azimuths starting at 0; `lines` the lines' elevations (rad, increasing)."""
    n, d = points.shape
    out = np.zeros(n, dtype=bool)
    reach = radius - half
    if reach <= 0 or n == 0:
        return out
    q = points - origin[None, :d]
    i0 = np.rint(np.arctan2(q[:, 1], q[:, 0]) / (2 * math.pi / n_az)).astype(np.int64)
    if d == 2:
        rows = [0]
    else:
        j0 = np.searchsorted(lines, np.arctan2(q[:, 2], np.hypot(q[:, 0], q[:, 1])))
        rows = [np.clip(j0 + dj, 0, len(lines) - 1) for dj in (-1, 0, 1)]
    qq = (q * q).sum(axis=1)
    limit = ranges - (_NOISE_SIGMAS * noise + _ROUNDING)  # inf where no return: tests nothing
    for j in rows:
        for di in (-1, 0, 1):
            ray = j * n_az + (i0 + di) % n_az
            along = (q * units[ray]).sum(axis=1)
            perp = np.sqrt(np.maximum(qq - along * along, 0.0)) + half
            entry = along + half - np.sqrt(np.maximum(radius * radius - perp * perp, 0.0))
            out |= (along - half > radius) & (perp < radius) & (entry < limit[ray]) & np.isfinite(limit[ray])
    return out
