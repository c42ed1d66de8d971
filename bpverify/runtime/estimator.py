"""The autopilot's position estimate: GPS and barometer fixes blended, checked by lidar scans matched to the map.

GPS and barometer fixes (`PoseEstimator`), taken at the true position, are blended into the estimate at
`gps_rate`; the vehicle tracks its reference in that estimate. Lidar scans matched against the static map
and the hidden obstacles the lidar has found (`ScanMatcher`) check the estimate. A GPS whose fixes are
implausible, or disagree with the map beyond the estimation allowance (a GPS jump), is ignored from then on;
the lidar's fixes stand in for it while they are precise enough, else the flight must fail safe.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtri

from .sensors import GPS, Barometer, Lidar
from .world import NavWorld

__all__ = ["MapFix", "PoseEstimator", "ScanMatcher", "estimation_allowance"]


_RATE = 10.0  # GPS fixes per second
_TIME_CONSTANT = 2.0  # s: how slowly the estimate follows the fixes
_WINDOW = 10  # fixes whose mean innovation the drift gate tests
_MIN_RAYS = 8  # rays across an axis a lidar fix needs
_INCIDENCE = 0.5  # least |cos| between a ray and the normal of the face it hits (60 degrees)
_TOLERANCE = 0.001  # m a lidar fix may err beyond its standard errors (rounding)
_CONSISTENCY = 1e-6  # the chance a consistent axis's residuals are taken for inconsistent ones
_RECHECK = 0.9  # of its gate: when the error the lidar predicts is beyond, it checks at once
_RECHECK_FIXES = 10  # fixes after which the lidar checks the estimate anyway


def estimation_allowance(noise_std: float, dims: int, rate: float = _RATE, time_constant: float = _TIME_CONSTANT
                         ) -> float:
    """A bound (m) on the norm of `PoseEstimator`'s error over `dims` axes: 4 standard deviations of the blend
    of fixes with noise `noise_std` (in steady state; a fault such as a GPS jump is not noise)."""
    a = min(1.0, 1.0 / (rate * time_constant))
    return 4.0 * noise_std * math.sqrt(a / (2 - a)) * math.sqrt(dims)


@dataclass(frozen=True)
class MapFix:
    """What a lidar scan matched against the map says of the position estimate along x and y.

    ``offset[k]`` is the estimate's error (estimate minus truth) along axis k, ``std[k]`` its standard error
    and ``rays[k]`` the rays that measured it; ``offset`` and ``std`` are nan where fewer than the matcher's
    ``min_rays`` saw mapped structure across axis k.
    """

    offset: np.ndarray  # (2,) m
    std: np.ndarray  # (2,) m
    rays: np.ndarray  # (2,) int


class ScanMatcher:
    """Lidar scans matched against the static map: how far off the position estimate is, along x and y.

    Seen from the estimate, a return lands at ``q = estimate + range * u`` (u the ray's direction). Each is
    matched with the nearest cell face across x and across y that the map shows (a world's hidden obstacles
    are not on it until the lidar has found them: `chart`) and that the ray can hit: entering a blocked cell
    from a free one, at an incidence within 60 degrees. A return matching both (a corner) or neither is not
    used, nor a dropout, nor a return within 4 noise standard deviations of ``max_range`` (where noise is
    cut). If the vehicle is truly at ``estimate - e`` and the ray hit that face, ``q`` lies ``e_k`` beyond it
    along its axis k, plus range noise: the point-to-plane residual. The faces are axis-aligned planes, so the
    least-squares offset (Gauss-Newton converges in one step) is the mean residual of each axis, once the
    residuals beyond 3 robust standard deviations (1.4826 MAD, at least the range noise's) of their median are
    dropped: returns from dynamic or hidden obstacles near a face, or from another face near a corner. The
    standard error is the residuals' spread, at least the range noise's, over the square root of their number.

    One position error moves every return of an axis by the same amount, so the residuals kept must agree
    within the range noise (and the 1 mm rounding tolerance): an axis whose residuals fail the chi-square test
    of that (each residual's variance taken as their mean; at the 1e-6 level) has no fix. Its rays did not hit
    the faces they were matched with (the side of an obstacle the map does not show, a face of another level),
    and their mean is no position.

    Parameters
    ----------
    world : NavWorld
    lidar : Lidar
        The lidar whose scans are matched (its directions, range and range noise).
    min_rays : int
        Rays an axis needs for a fix.
    height_error : float
        How far the estimate's height may be off (m). In 3D a return is matched only with a face that the map
        shows at every height within that of the estimate's (near a level's floor, the scan may be in either).
    """

    def __init__(self, world: NavWorld, lidar: Lidar, min_rays: int = _MIN_RAYS, height_error: float = 0.0):
        self.cell, self.min_rays = world.cell_size, int(min_rays)
        self.noise, self.max_range = lidar.noise_std, lidar.max_range
        d = self.dims = world.dims
        sizes = [n + 2 for n in world.shape]
        grid = np.zeros(sizes, dtype=bool)  # a free border: indices beyond the map are clipped into it
        grid[(slice(1, -1),) * d] = world.occupied
        for cell in world.hidden:
            grid[tuple(np.asarray(cell) + 1)] = False
        self._grid = grid.ravel()
        self._top = np.array(sizes) - 1
        self._strides = np.array([math.prod(sizes[m + 1:]) for m in range(d)])
        u = lidar.directions
        self._dirs = u[:, None, :d]  # (n, 1, d)
        self._steep = np.abs(u[:, :2]) >= _INCIDENCE  # (n, 2)
        self._back = np.where(self._steep, 1.0 / np.where(self._steep, u[:, :2], 1.0), 0.0)  # 1 / u_k
        self._spread = lidar.noise_std * np.abs(u[:, :2])  # of a residual, by the range noise
        self._ahead = np.where(u[:, :2] > 0, 1.0, -1.0)
        self._axes = np.arange(2)
        h = height_error / self.cell if d == 3 else 0.0
        self._levels = np.linspace(-h, h, math.ceil(2 * h) + 1)  # heights (cells) the scan may be at, < 1 apart
        self._consistent = chdtri(np.maximum(np.arange(len(u)), 1), _CONSISTENCY)  # chi-square quantile, by n - 1

    def chart(self, cells: Iterable[tuple[int, ...]]) -> None:
        """Put `cells` (grid indices: hidden obstacles the lidar has found) on the map the scans are matched to."""
        for cell in cells:
            self._grid[int((np.asarray(cell) + 1) @ self._strides)] = True

    def match(self, estimate: np.ndarray, ranges: np.ndarray) -> MapFix:
        """Match the scan `ranges` (`Lidar.scan` order), taken where the vehicle truly is, against the map
        seen from `estimate` (m)."""
        c, d, k = self.cell, self.dims, self._axes
        r = np.asarray(ranges, dtype=np.float64)
        seen = (r > 0) & (r <= self.max_range - 4 * self.noise)  # no dropout (inf)
        q = np.asarray(estimate, dtype=np.float64)[:d] / c + np.where(seen, r / c, 0.0)[:, None] * self._dirs[:, 0]
        face = np.round(q[:, :2])  # the nearest boundary across x and across y, in cells
        residual = q[:, :2] - face  # (n, 2)
        meet = q[:, None, :] - (residual * self._back)[:, :, None] * self._dirs  # (n, 2, d): where the ray meets it
        fits = self._steep & seen[:, None]
        for dz in self._levels:  # a face at every level the scan may be at
            cells = meet.copy()
            if dz:
                cells[..., 2] += dz
            np.floor(cells, out=cells)
            cells += 1  # indices in the padded grid
            cells[:, k, k] = face + (self._ahead > 0)  # the cell beyond the face
            fits &= self._blocked(cells)
            cells[:, k, k] -= self._ahead  # the cell before it
            fits &= ~self._blocked(cells)
        fits &= ~fits[:, ::-1]  # not a corner
        residual *= c
        offset, std, rays = np.full(2, np.nan), np.full(2, np.nan), np.zeros(2, dtype=np.int64)
        for axis in range(2):
            e, spread = residual[fits[:, axis], axis], self._spread[fits[:, axis], axis]
            if len(e) < self.min_rays:
                continue
            mid = np.partition(e, len(e) // 2)[len(e) // 2]
            dev = np.abs(e - mid)
            keep = dev <= max(3 * 1.4826 * np.partition(dev, len(e) // 2)[len(e) // 2], 3 * self.noise, 1e-6 * c)
            e, spread = e[keep], spread[keep]
            n = len(e)
            if n < self.min_rays:
                continue
            mean = e.sum() / n
            scatter = float((e - mean) @ (e - mean))
            if scatter > self._consistent[n - 1] * (spread @ spread / n + _TOLERANCE ** 2):
                continue  # the residuals disagree: not one position error
            var = max(scatter / (n - 1), spread @ spread / n)  # of one residual
            offset[axis], std[axis], rays[axis] = mean, math.sqrt(var / n), n
        return MapFix(offset, std, rays)

    def _blocked(self, idx: np.ndarray) -> np.ndarray:
        """Whether each padded cell index (..., dims) is blocked on the map."""
        return self._grid[np.clip(idx, 0, self._top).astype(np.int64) @ self._strides]


class PoseEstimator:
    """The autopilot's position estimate: GPS (x, y) and barometer (z) fixes blended at `rate`, checked
    against the lidar's fixes on the map.

    Each fix moves the estimate by ``alpha = 1 / (rate * time_constant)`` of its innovation (fix minus
    estimate). Three gates find the GPS faulty (a jump): one fix beyond ``6 sigma + 0.1 m`` on some axis;
    the mean of the last `window` beyond ``5 sigma / sqrt(window) + 0.05 m`` (a smaller jump, caught before
    the slow blend has absorbed much of it); and the lidar's fix (`locate`) placing the estimate off along
    x or y by more than ``sqrt(A^2 + (5 s)^2) + 1 mm``, A the `estimation_allowance` and s the fix's
    standard error (a jump too small for the others, caught as the blend carries the estimate beyond the
    allowance). The lidar checks every 10 fixes in the air, and at the next fix when its last one lacked an
    axis or the error it predicts passes 90 % of its gate: its last fix plus what the GPS fixes moved the
    estimate since, as nothing else changes the error between two lidar fixes (dead reckoning is exact
    here). A faulty GPS is ignored from then on (the barometer still blends z) and the estimate takes each
    lidar fix, on each axis that has one. That keeps the error within the allowance while every lidar fix is
    trustworthy: on x and y, ``4 s + 1 mm <= 4 sigma sqrt(alpha / (2 - alpha))``, 4 standard deviations of
    the blend. `update` says when the GPS is found faulty and whether the flight must fail safe (the lidar
    cannot stand in for it, or no longer can). The estimation error (estimate minus truth) is kept.

    Parameters
    ----------
    noise_std : float
        Noise of the GPS and of the barometer (m).
    rng : numpy.random.Generator
    jump : (time, offset), optional
        A GPS fault: from `time` every fix is off by `offset` (2 or 3 numbers, m).
    rate, time_constant : float
        Fixes per second; the blend's time constant (s).
    window : int
        Fixes averaged by the drift gate.
    dims : int
        Axes of the world (2 or 3): the allowance's.
    locate : callable, optional
        ``locate(t, truth, estimate)``: the `MapFix` of a scan at time `t` taken at the true position;
        without it only the GPS gates watch the fixes.
    """

    def __init__(self, noise_std: float, rng: np.random.Generator, jump: tuple[float, Sequence[float]] | None = None,
                 rate: float = _RATE, time_constant: float = _TIME_CONSTANT, window: int = _WINDOW, dims: int = 3,
                 locate: Callable[[float, np.ndarray, np.ndarray], MapFix] | None = None):
        if jump is not None:
            off = tuple(float(x) for x in jump[1])
            jump = (float(jump[0]), off + (0.0,) * (3 - len(off)))
        self.gps = GPS(noise_std, jump)
        self.baro = Barometer(noise_std)
        self.noise_std = float(noise_std)
        self.rng = rng
        self.locate = locate
        self.interval = 1.0 / rate
        self.alpha = min(1.0, self.interval / time_constant)
        self.gate = 6.0 * self.noise_std + 0.1
        self.drift_gate = 5.0 * self.noise_std / math.sqrt(window) + 0.05
        self.allowance = estimation_allowance(noise_std, dims, rate, time_constant)
        self.blend_std = self.noise_std * math.sqrt(self.alpha / (2 - self.alpha))
        self._recent: deque[np.ndarray] = deque(maxlen=window)
        self._predicted = np.zeros(2)  # the error along x and y by the lidar's last fix and the GPS fixes since
        self._gate = np.full(2, np.inf)  # the last lidar fix's gate
        self._stale = _RECHECK_FIXES  # fixes since the lidar's last
        self.error = np.zeros(3)
        self.rejected = False  # the GPS is faulty and ignored
        self.lost = False  # ... and the lidar could not stand in for it

    def update(self, t: float, truth: np.ndarray, airborne: bool = True) -> tuple[str, bool] | None:
        """Take the fixes at time `t` at the true position `truth`: a message when the GPS is found faulty
        or the lidar can no longer stand in for it, and whether the flight must fail safe. On the ground
        (not `airborne`) the lidar, whose plane may be at the floor, does not check."""
        fix = self.gps.measure(truth, t, self.rng)
        fix[2] = self.baro.measure(truth, self.rng)
        estimate = truth + self.error
        fault = None
        if self.rejected:
            self.error[2] += self.alpha * (fix[2] - estimate[2])
        else:
            fault = self._gps_gates(fix, fix - estimate)
        if self.locate is None or not airborne:
            if fault is None:
                return None
            self.rejected = self.lost = True
            return fault + "; the GPS is ignored from now on", True
        self._stale += 1
        with np.errstate(invalid="ignore"):  # nan: the last lidar fix lacked the axis
            near = np.any(~(np.abs(self._predicted) <= _RECHECK * self._gate))
        if fault is None and not near and self._stale < _RECHECK_FIXES:
            return None
        self._stale = 0
        found = self.locate(t, estimate - self.error, estimate)
        self._gate = np.sqrt(self.allowance ** 2 + (5 * found.std) ** 2) + _TOLERANCE
        self._predicted = found.offset.copy()
        if fault is None and not self.rejected:
            fault = self._map_gate(found)
        if fault is None and not self.rejected:
            return None
        known = np.isfinite(found.offset)
        self.error[:2][known] -= found.offset[known]
        self._predicted[known] = 0.0
        doubt = self._doubt(found)
        if fault is not None:
            self.rejected, self.lost = True, doubt is not None
            if doubt is None:
                return (f"{fault}; the GPS is ignored from now on and the estimate follows the lidar's fixes on "
                        f"the map (moved by ({-found.offset[0]:.3f}, {-found.offset[1]:.3f}) m)"), False
            return f"{fault}; the GPS is ignored from now on and the lidar cannot stand in for it: {doubt}", True
        if doubt is not None and not self.lost:
            self.lost = True
            return f"the lidar, standing in for the faulty GPS, {doubt}: no position fix within the allowance", True
        return None

    def _gps_gates(self, fix: np.ndarray, innovation: np.ndarray) -> str | None:
        """Blend the fix, or say why the GPS is faulty."""
        self._recent.append(innovation)
        mean = np.mean(self._recent, axis=0) if len(self._recent) == self._recent.maxlen else np.zeros(3)
        where = f"GPS fix ({', '.join(f'{x:.2f}' for x in fix)})"
        if np.any(np.abs(innovation) > self.gate):
            return (f"{where} is {np.linalg.norm(innovation):.2f} m from the estimate, beyond the "
                    f"{self.gate:.2f} m gate: a GPS jump")
        if np.any(np.abs(mean) > self.drift_gate):
            return (f"{where}: the last {len(self._recent)} fixes are off the estimate by "
                    f"{np.linalg.norm(mean):.2f} m on average, beyond the {self.drift_gate:.2f} m gate: a GPS jump")
        self.error += self.alpha * innovation
        self._predicted += self.alpha * innovation[:2]
        return None

    def _map_gate(self, found: MapFix) -> str | None:
        """Why the lidar's fix finds the GPS faulty, if it does."""
        gate = self._gate
        with np.errstate(invalid="ignore"):  # nan: no fix along the axis
            off = np.abs(found.offset) > gate
        if not off.any():
            return None
        k = int(np.argmax(off))
        dx, dy = (0.0 if math.isnan(v) else v for v in found.offset)
        return (f"the lidar's fix on the map ({found.rays[k]} rays) places the estimate ({dx:.3f}, {dy:.3f}) m "
                f"off the vehicle, beyond the {gate[k]:.3f} m gate along {'xy'[k]} (the {self.allowance:.3f} m "
                f"estimation allowance and 5 standard errors of the fix): a GPS jump")

    def _doubt(self, found: MapFix) -> str | None:
        """Why the lidar's fix cannot keep the estimate within the allowance, if it cannot."""
        for k in range(2):
            if found.rays[k] == 0:
                return f"sees too little mapped structure across {'xy'[k]} for a fix"
            if 4 * found.std[k] + _TOLERANCE > 4 * self.blend_std:
                return (f"fixes {'xy'[k]} only to a standard error of {found.std[k]:.4f} m, more than the "
                        f"{self.blend_std:.4f} m the {self.allowance:.3f} m allowance needs")
        return None
