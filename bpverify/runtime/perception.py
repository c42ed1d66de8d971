"""The dynamic obstacles as the lidar sees them: returns off the known map, clustered, fitted, tracked as
regions.

A scan is read from the vehicle's *estimate* (where the autopilot believes the lidar is): each finite
return is a point ``estimate + range * direction``. Points whose ray ends on a cell the known map shows
blocked (hidden obstacles are not on it until the search found them) are the map's. The rest are clustered
(consecutive rays whose points lie within a body's diameter), and each cluster is fitted with a ball (a
circle in 2D) of the known body radius by Gauss-Newton; a fit whose residuals exceed the range noise is not
a body (a wall face of a hidden obstacle, say). In 3D a cluster on one scan line does not fix the centre
along the scan surface's normal: `_fit_line` sweeps that offset and keeps every centre the points allow,
with the hull's half-width as the error bound.

Each obstacle has a `Region` (`bpverify.runtime.regions`): where its centre may be given everything the
lidar saw and did not see. Every scan grows it by the obstacle's speed times the time since the last, then
clears the centres the scan's rays crossed without a return short of them (a ray with no return counts as
one as far as a ball can be certified between rays, up to the lidar's range, when the lidar loses no return,
its dropout 0; with dropout it says nothing); a
fit is the obstacle's only when its ball (error bound plus the estimate's allowance) meets that obstacle's
region and no other's (so a body is never taken for another: each true centre is in its own region), and
then the region shrinks to the ball. What the model must hear and what the monitor must check are decided
on those regions (`bpverify.runtime.mission`), never on the simulator's ground truth.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.linalg import _umath_linalg

from .regions import Region, Scan, free_centres
from .sensors import Lidar

__all__ = ["ObstacleTracker", "Track", "line_fit_error"]

_FIT_ITERATIONS = 8
_MIN_POINTS = 3  # returns a cluster needs to be fitted
_SWEEP = 40  # offsets along a scan surface's normal per body radius, for a cluster on one scan line
_TOLERANCE = 0.002  # m of residual allowed beyond four standard deviations of the range noise
_SPREAD = 4.0  # the largest standard error of a one-line fit's in-surface centre, in (noise + 2 mm)s


def line_fit_error(radius: float, noise: float) -> float:
    """The error bound (m) of `ObstacleTracker`'s fit of a ball crossed by one scan line through its centre's
    height (the worst case, the points on a great circle): the offsets along the surface's normal whose
    residuals stay within the tolerance reach ``sqrt(r^2 - (r - tol)^2)``, plus half a sweep step and four
    standard errors of the in-surface fit (the fit refuses a cluster whose standard error exceeds
    ``_SPREAD (noise + 2 mm)``)."""
    tol = 4 * noise + _TOLERANCE + radius / _SWEEP / 2
    return math.sqrt(max(radius * radius - (radius - tol) ** 2, 0.0)) + radius / _SWEEP / 2 + \
        4 * _SPREAD * (noise + 0.002)


@dataclass
class Track:
    """What the lidar last saw of one obstacle: its fitted centre (m), when (s), and the fit's error bound (m)."""

    centre: np.ndarray
    seen: float
    error: float
    sightings: int = 0


class ObstacleTracker:
    """Tracks (and regions) of K dynamic obstacles from lidar scans.

    Parameters
    ----------
    lidar : Lidar
        The tracking lidar (full circle of azimuths, one or more scan lines): its rays, in the order of its
        ranges.
    known : numpy.ndarray
        The known occupancy grid (hidden obstacles cleared).
    cell_size : float
    radius : float
        The obstacles' body radius (m).
    speeds : sequence of float
        Each obstacle's speed (m/s): how fast an unseen one may have moved.
    starts : sequence of array_like
        Where each obstacle is known to start (m): the model's initial state.
    noise : float
        The lidar's range noise (standard deviation, m).
    allowance : float
        The bound on the position estimate's error (m).
    """

    def __init__(self, lidar: Lidar, known: np.ndarray, cell_size: float, radius: float,
                 speeds: Sequence[float], starts: Sequence[Sequence[float]], noise: float, allowance: float):
        self.dirs = np.asarray(lidar.directions, dtype=np.float64)
        self.n_az = lidar.n_rays
        self.lines = np.arcsin(np.clip(self.dirs[:: self.n_az, 2], -1.0, 1.0))
        self.known, self.cell, self.radius = known.copy(), float(cell_size), float(radius)
        self.dims = known.ndim
        border = np.pad(self.known, 1, constant_values=True)  # the known map in a blocked border, flat
        self._strides = np.array(border.strides) // border.itemsize
        self._border = border.ravel()
        units = self.dirs[:, : self.dims]
        self.units = units / np.linalg.norm(units, axis=1)[:, None]  # over the world's axes
        self.speeds = [float(v) for v in speeds]
        self.noise, self.allowance = float(noise), float(allowance)
        self.tracks = [Track(np.asarray(s, dtype=np.float64).copy(), 0.0, 0.0) for s in starts]
        extent = np.array(known.shape) * self.cell
        step = self.cell / (25 if self.dims == 2 else 20)
        self.regions = [Region(extent, step, s, 0.0) for s in starts]
        w = self.radius - self.regions[0].half if self.regions else 0.0  # how far off a ray `blocked_cells` reaches
        # a ray with no return: nothing within the lidar's range when it loses no return (dropout 0), else
        # nothing known (a lost return and an empty ray look the same); counted only as far as a centre's ball
        # (of at least h, wider than the w = radius - h that `blocked_cells` grants around a ray) could be
        # certified at all: where half the gap between neighbouring rays, in azimuth and between the closest
        # scan lines, is below w; twice that, for margin
        self.silent = None
        if lidar.dropout == 0:
            gap = max([2 * math.pi / self.n_az] + ([float(np.diff(self.lines).min())] if len(self.lines) > 1 else []))
            self.silent = min(float(lidar.max_range), 2 * w / math.sin(gap / 2)) if w > 0 else None
        if 0 < w < self.cell:  # no centre where the body would overlap the map's static cells
            free = np.ones(self.regions[0].shape, dtype=bool)  # (the grid may pass the map by a rounding)
            on_map = free_centres(known, self.cell, step, w)
            common = tuple(slice(0, min(a, b)) for a, b in zip(free.shape, on_map.shape, strict=True))
            free[common] = on_map[common]
            for reg in self.regions:
                reg.free = free
        self.scans = 0
        self.last = 0.0

    def chart(self, cells: Iterable[tuple[int, ...]]) -> None:
        """Hidden static obstacles the search found: their returns are the map's from now on."""
        for c in cells:
            self.known[tuple(c)] = True
            self._border[int(np.dot(np.add(c, 1), self._strides))] = True

    def possible(self, k: int, t: float) -> tuple[np.ndarray, float]:
        """Where obstacle k's centre may be at time `t`: grid points (n, dims) and the slack (m) around them."""
        reg = self.regions[k]
        return reg.points(), reg.slack + self.speeds[k] * max(0.0, t - self.last)

    def slack(self, k: int, t: float) -> float:
        """`possible`'s slack alone (m)."""
        return self.regions[k].slack + self.speeds[k] * max(0.0, t - self.last)

    def possible_within(self, k: int, t: float, lo, hi) -> tuple[np.ndarray, float]:
        """`possible`, only the grid points in the box from `lo` to `hi` (m; `Region.points_within`)."""
        return self.regions[k].points_within(lo, hi), self.slack(k, t)

    def bound(self, k: int, t: float, near=None, within: float = math.inf) -> tuple[np.ndarray, float]:
        """A ball (centre (3,), radius) holding obstacle k's possible centres at `t` (`Region.bound`); the
        centre's coordinates beyond the world's axes are the last fit's."""
        c, r = self.regions[k].bound(near, within)
        centre = self.tracks[k].centre.copy()
        centre[: self.dims] = c
        return centre, r + self.speeds[k] * max(0.0, t - self.last)

    def update(self, t: float, estimate: np.ndarray, ranges: np.ndarray) -> None:
        """Take one scan (`Lidar.scan` order) taken at time `t`, read from `estimate`."""
        self.scans += 1
        d = self.dims
        est = np.asarray(estimate, dtype=np.float64)
        for k, reg in enumerate(self.regions):
            reg.grow(self.speeds[k] * max(0.0, t - self.last))
        self.last = t

        seen = ranges if self.silent is None else np.where(np.isinf(ranges), self.silent, ranges)
        scan = Scan(est, self.units, self.lines, self.n_az, seen, self.radius, self.regions[0].half, self.noise)
        for reg in self.regions:
            reg.clear(scan, self.allowance)
        ok = np.isfinite(ranges) & (ranges > 0)
        if not ok.any():
            return
        idx = np.flatnonzero(ok)
        pts = est[None, :] + ranges[ok, None] * self.dirs[ok]
        keep = ~self._on_map(pts[:, :d])
        centres = [c for c in self._clusters(idx[keep], pts[keep]) if c is not None]
        self._associate(t, centres)

    def _on_map(self, pts: np.ndarray) -> np.ndarray:
        """Whether each point (n, dims) may be a return off the known map: a blocked cell lies within the
        estimate's allowance and 2 cm of it (the corners of that box), or it is outside the map."""
        m = self.allowance + 0.02
        shape = np.array(self.known.shape)
        hit = np.zeros(len(pts), dtype=bool)
        # the box's lowest and highest cells per axis, outside the map on its blocked border: flat indices
        lo, hi = ((np.clip(np.floor((pts + s) / self.cell).astype(np.int64), -1, shape) + 1) * self._strides
                  for s in (-m, m))
        for corner in itertools.product((lo, hi), repeat=self.dims):
            hit |= self._border[sum(e[:, a] for a, e in enumerate(corner))]
        return hit

    def _clusters(self, rays: np.ndarray, pts: np.ndarray):
        """Fitted centres (and error bounds) of the clusters of consecutive rays' points."""
        if len(pts) == 0:
            return
        d = 2 if self.dims == 2 else 3
        gap = np.linalg.norm(np.diff(pts[:, :d], axis=0), axis=1) > 2 * self.radius + 4 * self.noise + 0.02
        breaks = np.flatnonzero(gap) + 1
        for group in np.split(np.arange(len(pts)), breaks):
            if len(group) >= _MIN_POINTS:
                r = rays[group]
                if self.dims == 3 and len(np.unique(r // self.n_az)) == 1:
                    yield self._fit_line(pts[group], self.dirs[r])
                else:
                    yield self._fit(pts[group], self.dirs[r])

    def _fit(self, pts: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The centre of a ball of the body radius through `pts` (least squares), with an error bound; None
        when the points do not lie on such a ball."""
        d = 2 if self.dims == 2 else 3
        p = pts[:, :d]
        c = p.mean(axis=0) + self.radius * _unit(dirs[:, :d].mean(axis=0))
        for _ in range(_FIT_ITERATIONS):
            off = c - p
            dist = _norms(off)
            dist = np.where(dist > 1e-12, dist, 1e-12)
            jac = off / dist[:, None]
            res = dist - self.radius
            step = _lstsq(jac, -res)
            c = c + step
            if _norm(step) < 1e-9:
                break
        res = _norms(c - p) - self.radius
        if np.abs(res).max() > 4 * self.noise + 0.01:
            return None
        # the spread of the centre: residual noise over the fit's geometry (a short arc fits loosely)
        jac = (c - p) / np.maximum(_norms(c - p), 1e-12)[:, None]
        try:
            cov = _inv(jac.T @ jac)
        except np.linalg.LinAlgError:
            return None
        spread = (self.noise + 0.002) * math.sqrt(float(np.trace(cov)))
        if spread > self.radius:
            return None
        centre = pts[0].copy()
        centre[:d] = c
        return centre, 4 * spread

    def _fit_line(self, pts: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float] | None:
        """A ball of the body radius through points of one scan line: for offsets s along the scan surface's
        normal n (over [-r, r]), the least-squares centre in the surface's two other directions; every
        offset whose residuals stay within the tolerance (four noise widths, 2 mm, and half a step: a
        residual moves at most as fast as the centre) is possible. The centre is the middle of their hull,
        the error bound its half-width plus half a step and four standard errors of the in-surface fit.
        None when no offset fits or the points are too few to fix the in-surface directions."""
        r = self.radius
        u = _unit(dirs.mean(axis=0))
        t = _unit(np.cross((0.0, 0.0, 1.0), u))
        n = np.cross(u, t)
        ds = r / _SWEEP
        tol = 4 * self.noise + _TOLERANCE + ds / 2
        base = pts.mean(axis=0) + r * u
        basis = np.stack([u, t], axis=1)  # (3, 2)
        found: list[np.ndarray] = []
        spread = 0.0
        for half in (np.arange(0, _SWEEP + 1), -np.arange(1, _SWEEP + 1)):
            ab = np.zeros(2)
            for i in half:
                origin = base + i * ds * n
                ab, worst, cov = _fit_plane(pts, origin, basis, r, ab)
                if cov is None:
                    return None
                if worst <= tol:
                    found.append(origin + ab[0] * u + ab[1] * t)
                    spread = max(spread, math.sqrt(float(np.trace(cov))))
        if not found or spread > _SPREAD:
            return None
        hull = np.array(found)
        centre = (hull.min(axis=0) + hull.max(axis=0)) / 2
        error = float(np.linalg.norm(hull - centre, axis=1).max()) + ds / 2 + 4 * spread * (self.noise + 0.002)
        return (centre, error) if error <= 2 * r else None

    def _associate(self, t: float, found: list[tuple[np.ndarray, float]]) -> None:
        """A fitted centre is obstacle k's when its ball (error bound plus the estimate's allowance) meets k's
        region and no other's; then k's region shrinks to that ball."""
        for centre, error in found:
            reach = error + self.allowance
            owners = [k for k, reg in enumerate(self.regions) if reg.meets(centre, reach)]
            if len(owners) != 1:
                continue
            k = owners[0]
            self.regions[k].reset(centre, reach)
            tr = self.tracks[k]
            tr.centre, tr.seen, tr.error, tr.sightings = centre, t, error, tr.sightings + 1


def _fit_plane(pts: np.ndarray, origin: np.ndarray, basis: np.ndarray, radius: float,
               ab: np.ndarray) -> tuple[np.ndarray, float, np.ndarray | None]:
    """Gauss-Newton for centres ``origin + basis @ (a, b)`` (`basis`: the columns u and t) of a ball of
    `radius` through `pts`, from `ab`: the solution, its largest residual, and the inverse normal matrix
    (None when singular)."""
    for _ in range(_FIT_ITERATIONS):
        off = origin + basis @ ab - pts
        dist = np.maximum(_norms(off), 1e-12)
        jac = (off / dist[:, None]) @ basis
        step = _lstsq(jac, radius - dist)
        ab = ab + step
        if _norm(step) < 1e-10:
            break
    off = origin + basis @ ab - pts
    dist = np.maximum(_norms(off), 1e-12)
    jac = (off / dist[:, None]) @ basis
    try:
        cov = _inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        cov = None
    return ab, float(np.abs(dist - radius).max()), cov


# The fits' linear algebra without numpy.linalg's wrappers (most of a small problem's cost): the same
# LAPACK calls and the same operations as lstsq, inv and norm, so the same numbers, bit for bit.
def _failed(message: str):
    def raise_(err, flag):
        raise np.linalg.LinAlgError(message)
    return raise_


_LSTSQ_FAILED = _failed("SVD did not converge in Linear Least Squares")
_SINGULAR = _failed("Singular matrix")
_EPS = float(np.finfo(np.float64).eps)


def _lstsq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.lstsq(a, b, rcond=None)[0]`` for a float (m, n) `a` and (m,) `b`."""
    with np.errstate(call=_LSTSQ_FAILED, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _umath_linalg.lstsq(a, b[:, None], _EPS * max(a.shape), signature="ddd->ddid")[0][:, 0]


def _inv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(a)`` for a float square `a`."""
    with np.errstate(call=_SINGULAR, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _umath_linalg.inv(a, signature="d->d")


def _norms(x: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(x, axis=1)`` for a float (n, d) `x`."""
    return np.sqrt(np.add.reduce(x * x, axis=1))


def _norm(v: np.ndarray) -> float:
    """``np.linalg.norm(v)`` for a float vector `v`."""
    return math.sqrt(float(v.dot(v)))


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v
