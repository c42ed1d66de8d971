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

import math

import numpy as np
from scipy import ndimage

__all__ = ["Region", "blocked_cells"]

_FLUSH = 4  # half-diagonals of slack before the points are dilated (the dilation overshoots by ~2 of them)
_NOISE_SIGMAS = 6.0  # range noise (standard deviations) a return may be short of the truth
_ROUNDING = 0.002  # m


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

    def clear(self, blocked, allowance: float) -> None:
        """Remove the centres a scan saw free. `blocked(points) -> bool array` says, for grid points seen from
        the estimate, whether a body centred anywhere within a half-diagonal of each would have met a ray
        before its return (`blocked_cells`); the estimate errs by up to `allowance` (m)."""
        if not len(self.points()):
            return
        reach = self.slack + allowance + self.half
        box, sub = self._box(reach + self.step)
        # only the grid points within `reach` of the region's matter
        wanted = ndimage.distance_transform_edt(~sub, sampling=self.step) <= reach + self.step
        idx = np.argwhere(wanted)
        free = np.zeros(sub.shape, dtype=bool)
        free[tuple(idx.T)] = blocked((idx + [s.start for s in box] + 0.5) * self.step)
        # a centre is cleared when every grid point within `reach` of it is free (the distance to the
        # nearest point that is not, over the padded box, exceeds `reach`)
        gap = ndimage.distance_transform_edt(np.pad(free, 1), sampling=self.step)[
            tuple(slice(1, n + 1) for n in free.shape)]
        sub &= ~(gap > reach)
        self.cells[box] = sub
        self._changed(box)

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
