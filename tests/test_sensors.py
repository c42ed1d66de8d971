"""Lidar ray casting (exactness against dense sampling), noise, dropout, GPS, barometer, gusts, obstacles."""

import math
import time

import numpy as np
import pytest

from bpverify.errors import InvalidArgument
from bpverify.runtime import sensors
from bpverify.runtime.obstacles import MovingObstacle, obstacle_arrays
from bpverify.runtime.sensors import GPS, Barometer, Lidar, WindGusts


def wall_world():
    occ = np.zeros((30, 30), dtype=bool)
    occ[20, :] = True  # a wall of cells x = 20, i.e. the plane x = 20 m
    return occ


def test_lidar_hits_a_known_wall_at_the_known_distance():
    lidar = Lidar(360, max_range=25.0)
    ranges = lidar.cast((5.5, 10.5, 1.0), wall_world(), 1.0)
    azimuth = np.degrees(np.arctan2(lidar.directions[:, 1], lidar.directions[:, 0]))
    for deg in (0, 10, 30, -30):
        i = int(np.argmin(np.abs(azimuth - deg)))
        assert ranges[i] == pytest.approx(14.5 / math.cos(math.radians(deg)), abs=1e-9)
    assert np.all(np.isinf(ranges[np.abs(azimuth) > 90]))  # nothing behind
    assert np.all(np.isinf(ranges[np.abs(azimuth) > math.degrees(math.acos(14.5 / 25.0)) + 1]))


def test_planar_and_tilted_rays_in_a_3d_world():
    occ = np.zeros((20, 20, 10), dtype=bool)
    occ[:, :, 6] = True  # a ceiling at z = 6 m
    lidar = Lidar(8, max_range=30.0, elevations=(0.0, math.radians(30)))
    ranges = lidar.cast((10.5, 10.5, 2.0), occ, 1.0)
    assert np.all(np.isinf(ranges[:8]))  # level rays leave the grid
    assert ranges[8:] == pytest.approx(np.full(8, 4.0 / math.sin(math.radians(30))))
    # a 2D world is infinitely tall: tilted rays hit its walls at the slant range
    tilted = Lidar(1, max_range=30.0, fov=0.1, elevations=(math.radians(60),))
    assert tilted.cast((5.5, 10.5, 1.0), wall_world(), 1.0)[0] == pytest.approx(29.0)


def dense_first_hit(origin, direction, occ, cell, max_range, step=1e-3):
    t = np.arange(0.0, max_range, step)
    idx = np.floor((origin[None, : occ.ndim] + t[:, None] * direction[None, : occ.ndim]) / cell).astype(int)
    inside = np.all((idx >= 0) & (idx < occ.shape), axis=1)
    blocked = np.zeros(len(t), dtype=bool)
    blocked[inside] = occ[tuple(idx[inside].T)]
    return t[np.argmax(blocked)] if blocked.any() else np.inf


@pytest.mark.parametrize("dims", [2, 3])
def test_ray_casting_never_misses_a_blocked_cell_dense_sampling_finds(dims):
    rng = np.random.default_rng(dims)
    shape = (16, 16) if dims == 2 else (12, 12, 12)
    occ = rng.random(shape) < 0.08
    cell, max_range = 0.7, 9.0
    lidar = Lidar(90, max_range, fov=6.0, elevations=(0.0,) if dims == 2 else (-0.9, -0.2, 0.35, 1.1))
    for _ in range(4):
        origin = rng.uniform(0.5, np.array(shape) * cell - 0.5)
        origin = np.append(origin, 1.0) if dims == 2 else origin
        occ[tuple(np.floor(origin[:dims] / cell).astype(int))] = False
        ranges = lidar.cast(origin, occ, cell)
        assert 0.3 < np.isfinite(ranges).mean() < 1  # most rays hit something, some leave the grid
        for direction, r in zip(lidar.directions, ranges, strict=True):
            dense = dense_first_hit(origin, direction, occ, cell, max_range)
            assert r <= dense + 1e-9  # no blocked cell the samples meet is missed
            if np.isfinite(r):  # the hit is where the ray enters a blocked cell from a free one
                inner, outer = (np.floor((origin[:dims] + (r + e) * direction[:dims]) / cell).astype(int)
                                for e in (1e-7, -1e-7))
                assert occ[tuple(inner)] and not occ[tuple(outer)]


@pytest.mark.parametrize("dims", [2, 3])
def test_rays_from_cell_boundaries_and_corners_enter_the_cells_they_move_into(dims):
    rng = np.random.default_rng(10 + dims)
    shape = (14, 14) if dims == 2 else (10, 10, 10)
    occ = rng.random(shape) < 0.15
    lidar = Lidar(72, 8.0, elevations=(0.0,) if dims == 2 else (-0.5, 0.3))
    for _ in range(6):
        origin = rng.integers(2, np.array(shape) - 2).astype(float)  # a cell corner
        origin[rng.random(dims) < 0.5] += 0.5  # or the middle of a face or an edge
        origin = np.append(origin, 1.0) if dims == 2 else origin
        ranges = lidar.cast(origin, occ, 1.0)
        for direction, r in zip(lidar.directions, ranges, strict=True):
            if np.abs(direction[:dims]).min() < 1e-9:
                continue  # along a boundary plane: it grazes the cells on both sides
            start = origin + 1e-7 * direction  # the cell the ray moves into, not the one behind it
            assert r <= dense_first_hit(start, direction, occ, 1.0, 8.0) + 1e-6


@pytest.mark.parametrize("dims", [2, 3])
def test_the_compiled_cast_gives_the_arrays_ranges_bit_for_bit(dims):
    lib = sensors._native()
    if lib is None:
        pytest.skip("no C compiler: the arrays cast")
    rng = np.random.default_rng(20 + dims)
    lidar = Lidar(180, 10.0, elevations=(0.0,) if dims == 2 else tuple(np.radians(np.arange(-80, 81, 20))))
    for _ in range(40):
        shape = tuple(int(n) for n in rng.integers(2, 30 if dims == 2 else 10, dims))
        cell = float(rng.choice([0.3, 1.0, 1.5]))
        occ = rng.random(shape) < rng.uniform(0.0, 0.5)
        origin = np.append(rng.uniform(-2.0, cell * np.array(shape) + 2.0), 1.5)[:3]  # outside the grid too
        origin[rng.random(3) < 0.4] = cell * rng.integers(0, 5)  # on boundaries and corners
        rays = lidar._rays(dims, cell)
        exact = sensors._cast_grid(origin, rays, occ, cell, lidar.max_range)
        assert np.array_equal(sensors._cast_grid(origin, rays, occ, cell, lidar.max_range, lib), exact)


def test_rays_starting_inside_a_blocked_cell_or_an_obstacle_read_zero():
    occ = wall_world()
    assert np.all(Lidar(12).cast((20.5, 3.5, 1.0), occ, 1.0) == 0)
    ranges = Lidar(12).cast((5.5, 5.5, 1.0), occ, 1.0, [(5.6, 5.5, 3.0)], [0.5])
    assert np.all(ranges == 0)  # a 2D world's obstacles are vertical cylinders


def test_dynamic_obstacles_are_seen_as_spheres_in_3d_and_cylinders_in_2d():
    lidar = Lidar(4, max_range=20.0, elevations=(0.0, 0.5))
    ranges3 = lidar.cast((1.0, 1.0, 1.0), np.zeros((40, 40, 5), dtype=bool), 1.0,
                         [(6.0, 1.0, 1.0), (1.0, 4.0, 1.0)], [0.5, 1.0])
    assert ranges3[0] == pytest.approx(4.5) and ranges3[1] == pytest.approx(2.0)
    assert np.isinf(ranges3[4])  # the tilted ray passes over the sphere
    ranges2 = lidar.cast((1.0, 1.0, 1.0), np.zeros((40, 40), dtype=bool), 1.0, [(6.0, 1.0, 0.0)], [0.5])
    assert ranges2[0] == pytest.approx(4.5) and ranges2[4] == pytest.approx(4.5 / math.cos(0.5))


def test_dropout_fraction_and_noise_are_right_statistically():
    occ = np.zeros((64, 64), dtype=bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    lidar = Lidar(360, max_range=100.0, noise_std=0.05, dropout=0.2)
    rng = np.random.default_rng(1)
    truth = lidar.cast((32.0, 32.0, 1.0), occ, 1.0)
    scans = np.array([lidar.scan((32.0, 32.0, 1.0), occ, 1.0, rng=rng) for _ in range(50)])
    dropped = np.isinf(scans).mean()
    sigma = math.sqrt(0.2 * 0.8 / scans.size)
    assert abs(dropped - 0.2) < 4 * sigma
    errors = (scans - truth)[np.isfinite(scans)]
    assert abs(errors.std() - 0.05) < 0.005 and abs(errors.mean()) < 0.005


def test_scans_are_deterministic_given_the_seed():
    lidar = Lidar(90, noise_std=0.1, dropout=0.1)
    a, b = (lidar.scan((5.5, 10.5, 1.0), wall_world(), 1.0, rng=np.random.default_rng(3)) for _ in range(2))
    assert np.array_equal(a, b)
    with pytest.raises(InvalidArgument, match="rng"):
        lidar.scan((5.5, 10.5, 1.0), wall_world(), 1.0)


def test_detections_are_the_blocked_cells_the_scan_hit():
    occ = wall_world()
    lidar = Lidar(360, max_range=25.0)
    pos = (5.5, 10.5, 1.0)
    seen = lidar.detections(pos, lidar.cast(pos, occ, 1.0), 1.0, occ.shape)
    assert seen == {(20, j) for j in range(30)}  # the whole wall is within 25 m, no other cell
    noisy = Lidar(360, max_range=25.0, noise_std=0.01, dropout=0.5)
    part = noisy.detections(pos, noisy.scan(pos, occ, 1.0, rng=np.random.default_rng(0)), 1.0, occ.shape)
    assert part and all(occ[c] for c in part if c[0] == 20) and all(c[0] in (19, 20) for c in part)


def test_detections_read_from_an_estimate_step_as_deep_as_it_may_err():
    occ = np.zeros((5, 5), dtype=bool)
    occ[2, 3] = True  # the cell north of the lidar's, whose face is the line y = 3, 0.5 m away
    lidar = Lidar(36, max_range=5.0)
    truth, estimate = (2.5, 2.5, 1.0), (2.5, 2.42, 1.0)  # the estimate 0.08 m south of the truth
    ranges = lidar.cast(truth, occ, 1.0)
    # read from the estimate, the returns fall 0.08 m short of the face: inside the lidar's own free cell
    assert lidar.detections(estimate, ranges, 1.0, occ.shape) == {(2, 2)}
    # 0.09 m deeper, the rays within 27 degrees of the face's normal (0.09 cos(a) > 0.08) reach into it
    assert (2, 3) in lidar.detections(estimate, ranges, 1.0, occ.shape, depth=0.09)


def test_scan_of_360_rays_on_a_64x64_grid(record_property):
    rng = np.random.default_rng(0)
    occ = rng.random((64, 64)) < 0.2
    occ[32, 32] = False
    lidar = Lidar(360, max_range=30.0)
    ranges = lidar.scan((32.5, 32.5, 1.0), occ, 1.0)
    start = time.perf_counter()
    for _ in range(20):
        lidar.scan((32.5, 32.5, 1.0), occ, 1.0)
    record_property("scan_360_rays_64x64_ms", (time.perf_counter() - start) / 20 * 1e3)
    assert ranges.shape == (360,) and np.isfinite(ranges).all()


def test_gps_barometer_and_gusts():
    rng = np.random.default_rng(5)
    gps = GPS(0.5, jump=(10.0, (3.0, 0.0, 0.0)))
    before = np.array([gps.measure((1.0, 2.0, 3.0), 5.0, rng) for _ in range(2000)])
    after = np.array([gps.measure((1.0, 2.0, 3.0), 10.0, rng) for _ in range(2000)])
    assert np.allclose(before.mean(axis=0), (1, 2, 3), atol=0.05)
    assert np.allclose(before.std(axis=0), 0.5, atol=0.03)
    assert np.allclose(after.mean(axis=0), (4, 2, 3), atol=0.05)
    heights = [Barometer(0.2).measure((0.0, 0.0, 7.0), rng) for _ in range(2000)]
    assert abs(np.mean(heights) - 7.0) < 0.02 and abs(np.std(heights) - 0.2) < 0.02
    gusts = [WindGusts(2.0, np.random.default_rng(9)) for _ in range(2)]
    speeds = [[float(np.linalg.norm(g.step(0.05))) for _ in range(4000)] for g in gusts]
    assert speeds[0] == speeds[1] and max(speeds[0]) <= 2.0 and np.mean(speeds[0]) > 0.3


@pytest.mark.parametrize("make, name", [
    (lambda: Lidar(0), "n_rays"),
    (lambda: Lidar(10, max_range=-1), "max_range"),
    (lambda: Lidar(10, dropout=1.0), "dropout"),
    (lambda: Lidar(10, noise_std=float("nan")), "noise_std"),
    (lambda: Lidar(10, fov=7.0), "fov"),
    (lambda: Lidar(10, elevations=(2.0,)), "elevations"),
    (lambda: Lidar(10).cast((0.0, 0.0), wall_world(), 1.0), "pos"),
    (lambda: Lidar(10).cast((0.0, 0.0, 0.0), wall_world().astype(int), 1.0), "occupied"),
    (lambda: Lidar(10).cast((0.0, 0.0, 0.0), wall_world(), 0.0), "cell_size"),
    (lambda: Lidar(10).cast((0.0, 0.0, 0.0), wall_world(), 1.0, [(1.0, 1.0, 1.0)], [0.0]), "obstacle_radii"),
    (lambda: Lidar(10).detections((0.0, 0.0, 0.0), np.zeros(3), 1.0, (3, 3)), "ranges"),
    (lambda: GPS(-1.0), "noise_std"),
    (lambda: GPS(1.0, jump=(1.0, (1.0, 2.0))), "jump offset"),
    (lambda: WindGusts(1.0, None), "rng"),
    (lambda: WindGusts(1.0, np.random.default_rng(), time_constant=0), "time_constant"),
])
def test_invalid_sensor_arguments_name_the_parameter(make, name):
    with pytest.raises(InvalidArgument, match=name):
        make()


# ---- dynamic obstacles ---------------------------------------------------------------------------------

ROUTE = [(1, 1), (2, 1), (3, 2), (3, 2), (2, 2)]  # an axis move, a diagonal, a wait, and back to (1, 1)


def test_obstacle_position_along_its_route():
    ob = MovingObstacle(ROUTE, speed=0.5, radius=0.3, cell_size=2.0)
    d = 4 * math.sqrt(2)  # seconds a diagonal step of 2 * sqrt(2) m takes at 0.5 m/s
    lap = 12 + 2 * d
    expected = {0.0: (3, 3), 2.0: (4, 3), 4.0: (5, 3), 4 + d: (7, 5), 8 + d: (7, 5), 10 + d: (6, 5),
                12 + d: (5, 5), 12 + 1.5 * d: (4, 4), lap: (3, 3), lap + 2: (4, 3)}
    for t, xy in expected.items():
        assert ob.position(t) == pytest.approx((*xy, 0.0)), t
    assert ob.cell(1.9) == (1, 1) and ob.cell(2.1) == (2, 1)
    stop = MovingObstacle(ROUTE[:3], speed=0.5, radius=0.3, cell_size=2.0, cyclic=False, altitude=4.0)
    assert stop.position(1000.0) == pytest.approx((7.0, 5.0, 4.0)) and stop.cell(1000.0) == (3, 2)
    still = MovingObstacle([(4, 4, 4)], speed=1.0, radius=0.3, cell_size=1.0)
    assert still.position(9.0) == pytest.approx((4.5, 4.5, 4.5)) and still.cells_within(0, 99) == {(4, 4, 4)}


def test_cells_within_contains_every_cell_the_obstacle_is_in_during_the_horizon():
    for cyclic in (True, False):
        route = ROUTE if cyclic else ROUTE[:4]
        ob = MovingObstacle(route, speed=0.7, radius=0.3, cell_size=1.0, cyclic=cyclic)
        for t0 in np.arange(0.0, 20.0, 0.37):
            predicted = ob.cells_within(t0, 1.5)
            seen = {ob.cell(t) for t in np.linspace(t0, t0 + 1.5, 60)}
            assert seen <= predicted and len(predicted) <= len(seen) + 1
            assert seen <= ob.reachable_cells(t0, 1.5)


def test_deviation_leaves_the_route_prediction_but_not_the_speed_bound():
    ob = MovingObstacle(ROUTE, speed=0.5, radius=0.3, cell_size=1.0)
    ob.deviate(3.0, towards=(6, 6))
    t0, horizon = 3.0, 2.0
    assert ob.position(3.0) == pytest.approx(MovingObstacle(ROUTE, 0.5, 0.3, 1.0).position(3.0))
    cells = {ob.cell(t) for t in np.linspace(t0, 30.0, 400)}
    assert (6, 6) in cells and not cells <= set(ROUTE)
    assert ob.position(100.0) == pytest.approx((6.5, 6.5, 0.0))  # it stays where it went
    for t in np.arange(t0, 12.0, 0.5):
        reach = ob.reachable_cells(t, horizon)
        assert all(ob.cell(s) in reach for s in np.linspace(t, t + horizon, 20))
    ob.deviate(3.0, towards=(9, 9), speed=3.0)  # faster than the model assumes: escapes the bound
    assert ob.cell(5.0) not in ob.reachable_cells(3.0, 2.0)


def test_obstacle_arrays_feed_the_lidar():
    obs = [MovingObstacle([(5, 1), (6, 1)], 0.5, 0.5, 1.0), MovingObstacle([(1, 8)], 0.5, 0.25, 1.0)]
    centres, radii = obstacle_arrays(obs, 0.0)
    assert centres.shape == (2, 3) and radii.tolist() == [0.5, 0.25]
    free = np.zeros((10, 10), dtype=bool)
    ranges = Lidar(4, max_range=20.0).cast((1.5, 1.5, 1.0), free, 1.0, centres, radii)
    assert ranges[0] == pytest.approx(3.5) and ranges[1] == pytest.approx(6.75)
    assert obstacle_arrays([], 0.0)[0].shape == (0, 3)


@pytest.mark.parametrize("kwargs, name", [
    (dict(route=[]), "route"),
    (dict(route=[(0, 0), (2, 0)]), r"route\[0\] and route\[1\]"),
    (dict(route=[(0, 0), (1, 0), (2, 0)]), "last and the first"),
    (dict(route=[(0, 0), (1, 0, 0)]), r"route\[1\]"),
    (dict(route=[(0.5, 0)]), r"route\[0\]"),
    (dict(speed=0), "speed"),
    (dict(radius=-1), "radius"),
    (dict(cell_size=float("inf")), "cell_size"),
])
def test_invalid_obstacles_name_the_parameter(kwargs, name):
    args = dict(route=[(0, 0), (1, 0)], speed=1.0, radius=0.3, cell_size=1.0) | kwargs
    with pytest.raises(InvalidArgument, match=name):
        MovingObstacle(**args)


@pytest.mark.parametrize("call, name", [
    (lambda ob: ob.deviate(1.0, towards=(1, 1, 1)), "towards"),
    (lambda ob: ob.deviate(-1.0, towards=(1, 1)), "t=-1.0"),
    (lambda ob: ob.position(float("nan")), "t=nan"),
    (lambda ob: ob.cells_within(0.0, -1.0), "horizon"),
])
def test_invalid_obstacle_calls_name_the_argument(call, name):
    with pytest.raises(InvalidArgument, match=name):
        call(MovingObstacle([(0, 0)], 1.0, 0.3, 1.0))
