"""The dynamic obstacles as the lidar sees them: returns off the known map, clustered, fitted, tracked.

A scan is read from the vehicle's *estimate* (where the autopilot believes the lidar is): each finite
return is a point ``estimate + range * direction``. Points whose ray ends on a cell the known map shows
blocked (hidden obstacles are not on it) are the map's. The rest are clustered (consecutive rays whose
points lie within a body's diameter), and each cluster is fitted with a ball (a circle in 2D) of the known
body radius by Gauss-Newton; a fit whose residuals exceed the range noise is not a body (a wall face of a
hidden obstacle, say). Fitted centres are associated with the tracks, nearest first, within each track's
gate. A track knows where it last saw its obstacle and when: its *uncertainty* at time t is the fit's error
bound, plus how far the obstacle may have flown since at its world's speed, plus the estimate's allowance
(the points are read from the estimate). What the model must hear and what the monitor must check are
decided on those tracks (`bpverify.runtime.mission`), never on the simulator's ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["ObstacleTracker", "Track"]

_FIT_ITERATIONS = 8
_MIN_POINTS = 3  # returns a cluster needs to be fitted


@dataclass
class Track:
    """What the lidar last saw of one obstacle: its centre (m), when (s), and the fit's error bound (m)."""

    centre: np.ndarray
    seen: float
    error: float
    sightings: int = 0


class ObstacleTracker:
    """Tracks of K dynamic obstacles from lidar scans.

    Parameters
    ----------
    directions : numpy.ndarray
        The lidar's unit ray directions (N, 3), in the order of its ranges.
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

    def __init__(self, directions: np.ndarray, known: np.ndarray, cell_size: float, radius: float,
                 speeds: Sequence[float], starts: Sequence[Sequence[float]], noise: float, allowance: float):
        self.dirs = np.asarray(directions, dtype=np.float64)
        self.known, self.cell, self.radius = known, float(cell_size), float(radius)
        self.dims = known.ndim
        self.speeds = [float(v) for v in speeds]
        self.noise, self.allowance = float(noise), float(allowance)
        self.tracks = [Track(np.asarray(s, dtype=np.float64).copy(), 0.0, 0.0) for s in starts]
        self.scans = 0

    def uncertainty(self, k: int, t: float) -> float:
        """How far (m) obstacle k's centre may be from its track at time `t`."""
        tr = self.tracks[k]
        return tr.error + self.speeds[k] * max(0.0, t - tr.seen) + self.allowance

    def update(self, t: float, estimate: np.ndarray, ranges: np.ndarray) -> None:
        """Take one scan (`Lidar.scan` order) taken at time `t`, read from `estimate`."""
        self.scans += 1
        d = self.dims
        ok = np.isfinite(ranges) & (ranges > 0)
        if not ok.any():
            return
        idx = np.flatnonzero(ok)
        pts = np.asarray(estimate, dtype=np.float64)[None, :] + ranges[ok, None] * self.dirs[ok]
        beyond = np.floor((pts[:, :d] + 0.02 * self.dirs[ok, :d]) / self.cell).astype(np.int64)
        inside = np.all((beyond >= 0) & (beyond < np.array(self.known.shape)), axis=1)
        on_map = np.zeros(len(pts), dtype=bool)
        on_map[inside] = self.known[tuple(beyond[inside].T)]
        keep = ~on_map
        centres = [c for c in self._clusters(idx[keep], pts[keep]) if c is not None]
        self._associate(t, centres)

    def _clusters(self, rays: np.ndarray, pts: np.ndarray):
        """Fitted centres (and error bounds) of the clusters of consecutive rays' points."""
        if len(pts) == 0:
            return
        d = 2 if self.dims == 2 else 3
        gap = np.linalg.norm(np.diff(pts[:, :d], axis=0), axis=1) > 2 * self.radius + 4 * self.noise + 0.02
        breaks = np.flatnonzero(gap) + 1
        for group in np.split(np.arange(len(pts)), breaks):
            if len(group) >= _MIN_POINTS:
                yield self._fit(pts[group], self.dirs[rays[group]])

    def _fit(self, pts: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The centre of a ball of the body radius through `pts` (least squares), with an error bound; None
        when the points do not lie on such a ball."""
        d = 2 if self.dims == 2 else 3
        p = pts[:, :d]
        c = p.mean(axis=0) + self.radius * _unit(dirs[:, :d].mean(axis=0))
        for _ in range(_FIT_ITERATIONS):
            off = c - p
            dist = np.linalg.norm(off, axis=1)
            dist = np.where(dist > 1e-12, dist, 1e-12)
            jac = off / dist[:, None]
            res = dist - self.radius
            step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
            c = c + step
            if np.linalg.norm(step) < 1e-9:
                break
        res = np.linalg.norm(c - p, axis=1) - self.radius
        if np.abs(res).max() > 4 * self.noise + 0.01:
            return None
        # the spread of the centre: residual noise over the fit's geometry (a short arc fits loosely)
        jac = (c - p) / np.maximum(np.linalg.norm(c - p, axis=1), 1e-12)[:, None]
        try:
            cov = np.linalg.inv(jac.T @ jac)
        except np.linalg.LinAlgError:
            return None
        spread = (self.noise + 0.002) * math.sqrt(float(np.trace(cov)))
        if spread > self.radius:
            return None
        centre = pts[0].copy()
        centre[:d] = c
        return centre, 4 * spread

    def _associate(self, t: float, found: list[tuple[np.ndarray, float]]) -> None:
        """Each fitted centre to the nearest track whose gate it is in, nearest pairs first."""
        pairs = []
        for j, (centre, _) in enumerate(found):
            for k, tr in enumerate(self.tracks):
                dist = float(np.linalg.norm((centre - tr.centre)[: self.dims]))
                if dist <= self.uncertainty(k, t) + 4 * self.noise + 0.05:
                    pairs.append((dist, k, j))
        used_k, used_j = set(), set()
        for _, k, j in sorted(pairs):
            if k in used_k or j in used_j:
                continue
            used_k.add(k)
            used_j.add(j)
            centre, error = found[j]
            tr = self.tracks[k]
            tr.centre, tr.seen, tr.error, tr.sightings = centre, t, error, tr.sightings + 1


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v
