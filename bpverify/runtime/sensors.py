"""Simulated sensors and wind: a ray-casting lidar, GPS, barometer and random gusts.

All of them are deterministic given the `numpy.random.Generator` passed in. The world is an occupancy grid
``occupied`` indexed ``[x, y]`` or ``[x, y, z]``; cell ``(i, j[, k])`` covers ``[i c, (i+1) c) x ...``
with ``c = cell_size``. A 2D grid applies at every height (its blocked cells are infinitely tall), and so
do the dynamic obstacles of a 2D world, which the lidar sees as vertical cylinders (spheres in 3D).
Outside the grid is free space; the ground is not modelled.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from bpverify.errors import InvalidArgument
from bpverify.native import built, compile_c

__all__ = ["GPS", "Barometer", "Lidar", "WindGusts"]


def _nonneg(name: str, value: float, fix: str, positive: bool = False) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument(f"{name} must be a number, got {name}={value!r}: {fix}") from exc
    if not math.isfinite(x) or x < 0 or (positive and x == 0):
        raise InvalidArgument(f"{name} must be a finite number {'>' if positive else '>='} 0, "
                              f"got {name}={value!r}: {fix}")
    return x


def _point(name: str, value: ArrayLike) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise InvalidArgument(f"{name} must be 3 finite numbers (x, y, z in metres), got {name}={value!r}")
    return arr


def _grid(occupied: ArrayLike, cell_size: float) -> tuple[np.ndarray, float]:
    occ = np.asarray(occupied)
    if occ.dtype != bool or occ.ndim not in (2, 3):
        raise InvalidArgument(f"occupied must be a 2D or 3D bool array, got dtype {occ.dtype} and shape "
                              f"{occ.shape}: pass grid.occupied")
    return occ, _nonneg("cell_size", cell_size, "give the cell edge in metres", positive=True)


def _rng(rng: np.random.Generator | None, who: str) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise InvalidArgument(f"{who} needs rng, a numpy.random.Generator, got rng={rng!r}: "
                              f"pass numpy.random.default_rng(seed)")
    return rng


@dataclass(frozen=True)
class _Rays:
    """What `_cast_grid` needs of a lidar's ray directions in a grid: per ray (n), axis (nd) and boundary (K)."""

    up: np.ndarray  # (n, nd) bool: the ray does not move down the axis
    pace: np.ndarray  # (n, nd): time per unit of the axis, inf where the ray does not move along it
    steps: np.ndarray  # (n, nd, K): time from the first crossing of the axis to the k-th
    entered: np.ndarray  # (n, nd, K): the axis index of the cell entered at the k-th crossing, less the start's
    scaled: np.ndarray  # (nd, n, 1, 1): the direction over the cell size
    nudge: np.ndarray  # (n, nd): a billionth of a cell along the ray, in cells
    squares: np.ndarray  # (n, 1): the squared length of the direction over the nd axes (`_cast_bodies`'s a)

    @classmethod
    def of(cls, dirs: np.ndarray, nd: int, cell: float, max_range: float) -> _Rays:
        d = dirs[:, :nd]
        k = np.arange(math.ceil(max_range / cell) + 1)
        moving = d != 0
        pace = np.full(d.shape, np.inf)
        pace[moving] = 1.0 / np.abs(d[moving])
        up = d >= 0
        steps = k * np.where(moving, cell * pace, 0.0)[:, :, None]
        entered = np.where(up[:, :, None], 1.0 + k, -1.0 - k)
        return cls(up, pace, steps, entered, np.ascontiguousarray((d / cell).T)[:, :, None, None], 1e-9 * d,
                   np.einsum("ij,ij->i", d, d)[:, None])


def _cast_grid(origin: np.ndarray, rays: _Rays, occupied: np.ndarray, cell: float, max_range: float,
               lib: ctypes.CDLL | None = None) -> np.ndarray:
    """Distance along each ray to the first blocked cell it enters (inf if none within `max_range`).

    A ray enters each cell across the boundary of one axis, so its first blocked cell is the nearest of the
    first blocked cells it enters across each axis. The boundaries of one axis are crossed at ``t0 + k c /
    |d|``, computed directly (no accumulation), and the cell entered is found just past each crossing, so
    every cell whose interior a ray passes through is tested. Outside the grid is free. With `lib` (`_native`),
    `cast.c` runs the crossings in one loop, with the same numbers as the arrays.
    """
    nd = occupied.ndim
    o = origin[:nd]
    first = np.floor(o / cell)
    ahead = np.where(rays.up, (first + 1) * cell - o, o - first * cell)  # to the first boundary: >= 0 but for rounding
    t0 = np.maximum(ahead, 1e-300) * rays.pace  # inf where the ray does not move along the axis
    sizes = [n + 2 for n in occupied.shape]
    grid = np.zeros(sizes, dtype=bool)  # a free border: indices beyond the grid are clipped into it
    grid[(slice(1, -1),) * nd] = occupied
    strides = [math.prod(sizes[m + 1:]) for m in range(nd)]
    if lib is not None:
        hit = np.empty(len(t0))
        arrays = (t0, rays.steps, rays.entered, rays.scaled, o / cell + 1, first,
                  np.array(sizes, dtype=np.float64) - 1, np.array(strides, dtype=np.float64), grid.view(np.uint8))
        lib.bp_cast_grid(*rays.steps.shape, *(np.ascontiguousarray(x).ctypes.data for x in arrays), max_range,
                         1e-9 * cell, hit.ctypes.data)
    else:
        cross = t0[:, :, None] + rays.steps  # (n, nd, K), increasing in K
        past = np.minimum(cross, max_range) + 1e-9 * cell  # just past each crossing
        flat = np.zeros(cross.shape)
        for m in range(nd):
            idx = past * rays.scaled[m]
            idx += o[m] / cell + 1
            np.floor(idx, out=idx)  # the padded index of the cell entered
            idx[:, m] = first[m] + 1 + rays.entered[:, m]
            np.clip(idx, 0, sizes[m] - 1, out=idx)
            flat += idx * strides[m]
        hit = np.where(grid.ravel()[flat.astype(np.int64)], cross, np.inf).min(axis=(1, 2))
    hit[hit >= max_range] = np.inf
    start = np.clip(np.floor(o / cell + 1 + rays.nudge), 0, np.array(sizes) - 1)  # the padded cells the rays start in
    return np.where(grid.ravel()[start.astype(np.int64) @ np.array(strides)], 0.0, hit)  # 0 from inside a blocked cell


_CAST_SOURCE = Path(__file__).with_name("cast.c")


def _open(path: Path) -> ctypes.CDLL:
    lib = ctypes.CDLL(str(path))
    lib.bp_cast_grid.argtypes = [ctypes.c_int64] * 3 + [ctypes.c_void_p] * 9 + [ctypes.c_double] * 2 + [
        ctypes.c_void_p]
    lib.bp_cast_grid.restype = None
    return lib


@functools.cache
def _native() -> ctypes.CDLL | None:
    """`cast.c`, built on first use (`bpverify.native`: about 0.2 s once), if it casts test scans exactly as
    the arrays do; else None (the arrays cast)."""
    tag = hashlib.sha256(_CAST_SOURCE.read_bytes() + sys.platform.encode()).hexdigest()[:16]
    lib = built(f"cast-{tag}.so", lambda path: compile_c(_CAST_SOURCE, path, ["-std=gnu99", "-ffp-contract=off"]),
                _open)
    if lib is None:
        return None
    rng = np.random.default_rng(0)
    lidar = Lidar(97, 7.0, elevations=(-0.6, 0.0, 0.3))
    for shape, cell in (((9, 8), 1.0), ((7, 6, 4), 1.5)):
        occ = rng.random(shape) < 0.25
        for _ in range(4):
            origin = np.append(rng.uniform(0, cell * np.array(shape)), 1.0)[:3]
            origin[rng.integers(len(shape))] = cell * rng.integers(shape[0])  # on a boundary
            rays = lidar._rays(len(shape), cell)
            exact = _cast_grid(origin, rays, occ, cell, 7.0)
            if not np.array_equal(exact, _cast_grid(origin, rays, occ, cell, 7.0, lib)):
                return None
    return lib


def _cast_bodies(origin: np.ndarray, dirs: np.ndarray, a: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                 cylinders: bool) -> np.ndarray:
    """Distance along each ray to the nearest sphere (or vertical cylinder), inf if it misses them all; `a`
    (N, 1) holds the rays' squared lengths over the axes that count (1 for spheres: unit rays)."""
    if len(centres) == 0:
        return np.full(len(dirs), np.inf)
    nd = 2 if cylinders else 3
    oc = origin[None, :nd] - centres[:, :nd]  # (K, nd)
    d = dirs[:, :nd]
    b = d @ oc.T  # (N, K)
    c = np.einsum("ij,ij->i", oc, oc)[None, :] - radii[None, :] ** 2
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    t = np.where((disc >= 0) & (a > 0) & (t >= 0), t, np.inf)
    t = np.where(np.broadcast_to(c <= 0, t.shape), 0.0, t)  # the ray starts inside the body
    return functools.reduce(np.minimum, t.T)  # the least per ray (a reduction along rows is slow)


class Lidar:
    """A scanning range finder fixed in the world frame (the point-mass vehicle has no heading).

    Parameters
    ----------
    n_rays : int
        Rays per elevation, spread evenly over `fov` around the x axis (over the full circle by default).
    max_range : float
        Longest range measured (m); no return beyond it.
    noise_std : float
        Standard deviation of the Gaussian range noise (m).
    dropout : float
        Probability, in [0, 1), that a ray gives no return (inf).
    fov : float
        Horizontal field of view (rad), in (0, 2 pi].
    elevations : sequence of float
        Elevation angles of the scan lines (rad), in (-pi/2, pi/2); ``(0.0,)`` is a planar lidar.

    Attributes
    ----------
    directions : numpy.ndarray
        Unit vectors of the rays, shape ``(len(elevations) * n_rays, 3)``, elevation by elevation; every
        range array follows this order.

    Examples
    --------
    >>> occ = np.zeros((10, 10), dtype=bool); occ[8, :] = True
    >>> Lidar(4, 20.0).cast((2.5, 5.5, 1.0), occ, 1.0)
    array([5.5, inf, inf, inf])
    """

    def __init__(self, n_rays: int = 360, max_range: float = 20.0, noise_std: float = 0.0,
                 dropout: float = 0.0, fov: float = 2 * math.pi, elevations: Sequence[float] = (0.0,)):
        if isinstance(n_rays, bool) or not isinstance(n_rays, int | np.integer) or n_rays < 1:
            raise InvalidArgument(f"n_rays must be an int >= 1, got n_rays={n_rays!r}")
        self.n_rays = int(n_rays)
        self.max_range = _nonneg("max_range", max_range, "give the range in metres", positive=True)
        self.noise_std = _nonneg("noise_std", noise_std, "give the noise in metres (0 for none)")
        self.dropout = _nonneg("dropout", dropout, "give a probability in [0, 1)")
        if self.dropout >= 1:
            raise InvalidArgument(f"dropout must be in [0, 1), got dropout={dropout!r}")
        self.fov = _nonneg("fov", fov, "give an angle in radians", positive=True)
        if self.fov > 2 * math.pi + 1e-12:
            raise InvalidArgument(f"fov must be at most 2 pi, got fov={fov!r}")
        elev = np.array(elevations, dtype=np.float64).ravel()
        if len(elev) == 0 or not np.all(np.abs(elev) < math.pi / 2):
            raise InvalidArgument(f"elevations must be angles in (-pi/2, pi/2) radians, got "
                                  f"elevations={elevations!r}")
        if self.fov >= 2 * math.pi:
            azimuth = 2 * math.pi * np.arange(self.n_rays) / self.n_rays
        elif self.n_rays > 1:
            azimuth = np.linspace(-self.fov / 2, self.fov / 2, self.n_rays)
        else:
            azimuth = np.zeros(1)
        el, az = np.meshgrid(elev, azimuth, indexing="ij")
        self.directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)],
                                   axis=-1).reshape(-1, 3)
        self.directions.setflags(write=False)
        self._grid_rays: dict[tuple[int, float], _Rays] = {}

    def _rays(self, nd: int, cell: float) -> _Rays:
        key = (nd, cell)
        if key not in self._grid_rays:
            self._grid_rays[key] = _Rays.of(self.directions, nd, cell, self.max_range)
        return self._grid_rays[key]

    def cast(self, pos: ArrayLike, occupied: ArrayLike, cell_size: float,
             obstacle_centres: ArrayLike | None = None,
             obstacle_radii: ArrayLike | None = None) -> np.ndarray:
        """Exact ranges, without noise or dropout: the ground truth of `scan`.

        Returns
        -------
        numpy.ndarray
            Shape ``(len(directions),)``: distance to the first blocked cell or obstacle body along each
            ray, 0 if the lidar is inside one, inf if nothing is within ``max_range``.
        """
        origin = _point("pos", pos)
        occ, cell = _grid(occupied, cell_size)
        centres = np.zeros((0, 3)) if obstacle_centres is None else np.array(obstacle_centres, dtype=float)
        if centres.ndim == 1 and centres.size == 0:
            centres = centres.reshape(0, 3)
        radii = np.zeros(0) if obstacle_radii is None else np.array(obstacle_radii, dtype=float).ravel()
        if centres.ndim != 2 or centres.shape[1] != 3 or len(radii) != len(centres) \
                or not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii)) and np.all(radii > 0)):
            raise InvalidArgument(f"obstacle_centres must be a (K, 3) array and obstacle_radii K positive "
                                  f"radii, got shapes {centres.shape} and {radii.shape}")
        rays = self._rays(occ.ndim, cell)
        ranges = np.minimum(_cast_grid(origin, rays, occ, cell, self.max_range, _native()),
                            _cast_bodies(origin, self.directions, rays.squares, centres, radii, occ.ndim == 2))
        ranges[ranges > self.max_range] = np.inf
        return ranges

    def scan(self, pos: ArrayLike, occupied: ArrayLike, cell_size: float,
             obstacle_centres: ArrayLike | None = None, obstacle_radii: ArrayLike | None = None,
             rng: np.random.Generator | None = None) -> np.ndarray:
        """One noisy scan: `cast`, then Gaussian noise on every return and random dropouts.

        Parameters
        ----------
        pos : array_like of 3 floats
            The lidar's position (m).
        occupied, cell_size
            The static occupancy grid and its cell edge (m).
        obstacle_centres, obstacle_radii : array_like, optional
            Dynamic obstacles: ``(K, 3)`` centres and ``(K,)`` radii (m).
        rng : numpy.random.Generator
            Needed when ``noise_std`` or ``dropout`` is non-zero.

        Returns
        -------
        numpy.ndarray
            Ranges in [0, max_range], inf where there is no return.
        """
        ranges = self.cast(pos, occupied, cell_size, obstacle_centres, obstacle_radii)
        if self.noise_std > 0 or self.dropout > 0:
            gen = _rng(rng, "Lidar.scan with noise or dropout")
            if self.noise_std > 0:
                ranges = np.clip(ranges + gen.normal(0.0, self.noise_std, len(ranges)), 0.0, self.max_range)
            if self.dropout > 0:
                ranges[gen.random(len(ranges)) < self.dropout] = np.inf
        return ranges

    def detections(self, pos: ArrayLike, ranges: ArrayLike, cell_size: float,
                   shape: Sequence[int], depth: float = 0.0) -> set[tuple[int, ...]]:
        """The grid cells a scan saw blocked: the cell just beyond each finite return (`depth` m beyond it: for
        a scan read from an estimate `pos` that may err by that much).

        Parameters
        ----------
        pos : array_like of 3 floats
            Where the scan was taken (m).
        ranges : array_like
            A scan, in the order of `directions`.
        cell_size : float
        shape : sequence of int
            The grid's shape (2 or 3 numbers); returns outside the grid are dropped.

        Returns
        -------
        set of tuple of int
            Cells ``(i, j[, k])``.
        """
        origin = _point("pos", pos)
        cell = _nonneg("cell_size", cell_size, "give the cell edge in metres", positive=True)
        r = np.asarray(ranges, dtype=np.float64)
        if r.shape != (len(self.directions),):
            raise InvalidArgument(f"ranges must have shape ({len(self.directions)},), one per ray, "
                                  f"got {r.shape}")
        dims = np.asarray(shape, dtype=np.int64)
        if dims.shape not in ((2,), (3,)):
            raise InvalidArgument(f"shape must be the grid's 2 or 3 sizes, got shape={shape!r}")
        seen = np.isfinite(r) & (r <= self.max_range)
        reach = r[seen] + 1e-6 * cell + depth  # step over the boundary into the cell that returned the ray
        points = origin[None, : len(dims)] + reach[:, None] * self.directions[seen, : len(dims)]
        idx = np.floor(points / cell).astype(np.int64)
        idx = idx[np.all((idx >= 0) & (idx < dims), axis=1)]
        return {tuple(int(i) for i in row) for row in np.unique(idx, axis=0)}


class GPS:
    """Position fixes with Gaussian noise and an optional jump (a fault: a constant offset from a time on).

    Parameters
    ----------
    noise_std : float
        Standard deviation of the noise on each coordinate (m).
    jump : tuple (time, offset), optional
        From ``time`` (s) on, every fix is off by ``offset`` (3 numbers, m).
    """

    def __init__(self, noise_std: float, jump: tuple[float, ArrayLike] | None = None):
        self.noise_std = _nonneg("noise_std", noise_std, "give the noise in metres (0 for none)")
        if jump is None:
            self.jump = None
        else:
            if not isinstance(jump, tuple | list) or len(jump) != 2:
                raise InvalidArgument(f"jump must be (time, offset), got jump={jump!r}")
            self.jump = (_nonneg("jump time", jump[0], "give seconds >= 0"), _point("jump offset", jump[1]))

    def measure(self, pos: ArrayLike, t: float, rng: np.random.Generator) -> np.ndarray:
        """A fix of the true position `pos` at time `t` (s): shape (3,)."""
        fix = _point("pos", pos) + _rng(rng, "GPS.measure").normal(0.0, self.noise_std, 3)
        if self.jump is not None and t >= self.jump[0]:
            fix += self.jump[1]
        return fix


class Barometer:
    """Height above the ground (z) with Gaussian noise of `noise_std` metres."""

    def __init__(self, noise_std: float):
        self.noise_std = _nonneg("noise_std", noise_std, "give the noise in metres (0 for none)")

    def measure(self, pos: ArrayLike, rng: np.random.Generator) -> float:
        """The measured height (m) at the true position `pos`."""
        return float(_point("pos", pos)[2] + _rng(rng, "Barometer.measure").normal(0.0, self.noise_std))


class WindGusts:
    """Random gusts: the wind relaxes towards a target that jumps at random times.

    Targets are drawn uniformly in the ball of radius `max_gust`, at exponentially distributed intervals of
    mean `mean_interval`; the wind follows with the first-order lag `time_constant`. The wind is a convex
    combination of targets, so its speed never exceeds `max_gust`. Pass it to `Vehicle.step` as ``wind``.

    Parameters
    ----------
    max_gust : float
        Largest wind speed (m/s).
    rng : numpy.random.Generator
    time_constant, mean_interval : float
        Seconds.
    """

    def __init__(self, max_gust: float, rng: np.random.Generator, time_constant: float = 1.0,
                 mean_interval: float = 3.0):
        self.max_gust = _nonneg("max_gust", max_gust, "give a wind speed in m/s")
        self._rng = _rng(rng, "WindGusts")
        self.time_constant = _nonneg("time_constant", time_constant, "give seconds", positive=True)
        self.mean_interval = _nonneg("mean_interval", mean_interval, "give seconds", positive=True)
        self._t = 0.0
        self._wind = np.zeros(3)
        self._target = np.zeros(3)
        self._next = self._rng.exponential(self.mean_interval)

    @property
    def velocity(self) -> np.ndarray:
        """The current wind velocity (m/s), a copy."""
        return self._wind.copy()

    def step(self, dt: float) -> np.ndarray:
        """Advance by `dt` seconds and return the wind velocity (m/s), shape (3,)."""
        dt = _nonneg("dt", dt, "give seconds", positive=True)
        while self._t >= self._next:
            direction = self._rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            self._target = direction * self.max_gust * self._rng.random() ** (1 / 3)
            self._next += self._rng.exponential(self.mean_interval)
        self._wind += (self._target - self._wind) * (1 - math.exp(-dt / self.time_constant))
        self._t += dt
        return self._wind.copy()
