"""Lidar perception of the dynamic obstacles: the tracker's fits against closed forms, and flights that see
the obstacles through the lidar (dropout, noise, occlusion) against flights on the ground truth."""

import json
import math
import shutil

import numpy as np
import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.runtime import perception, regions
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from bpverify.runtime.perception import ObstacleTracker, line_fit_error
from bpverify.runtime.sensors import Lidar

FAULTS = dict(position_noise=0.1, lidar_dropout=0.3, gust=2.0)


def tracker_for(lidar, known, starts, noise=0.0):
    return ObstacleTracker(lidar, known, 1.0, 0.12, [0.2] * len(starts), starts, noise, 0.0)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_a_body_is_fitted_where_it_is(noise):
    """A 0.12 m cylinder at (6.3, 4.7) seen from (2.5, 2.5) over an empty 10 x 10 map: the fitted centre is
    within the tracker's own error bound of the truth (and within a few noise widths)."""
    lidar = Lidar(720, 20.0, noise)
    known = np.zeros((10, 10), dtype=bool)
    body = np.array([6.3, 4.7, 1.5])
    ranges = lidar.scan((2.5, 2.5, 1.5), known, 1.0, body[None], np.array([0.12]), np.random.default_rng(3))
    tr = tracker_for(lidar, known, [(6.25, 4.75, 1.5)], noise)  # within its gate: 0.2 m/s x 1 s
    tr.update(1.0, np.array([2.5, 2.5, 1.5]), ranges)
    track = tr.tracks[0]
    assert track.seen == 1.0 and track.sightings == 1
    error = float(np.linalg.norm(track.centre[:2] - body[:2]))
    assert error <= max(track.error, 1e-6) + 1e-9 and error < 5 * noise + 1e-6


def test_a_wall_or_a_far_body_is_not_taken_for_the_obstacle():
    """Returns from a wall the map does not show fit no 0.12 m body; a body beyond the track's gate is not
    associated (an unseen track keeps its last position and grows uncertain at its speed)."""
    lidar = Lidar(720, 20.0)
    truth = np.zeros((10, 10), dtype=bool)
    truth[6, 2:8] = True  # a hidden wall
    known = np.zeros_like(truth)
    ranges = lidar.scan((2.5, 4.5, 1.5), truth, 1.0)
    tr = tracker_for(lidar, known, [(6.5, 4.5, 1.5)])
    tr.update(1.0, np.array([2.5, 4.5, 1.5]), ranges)
    assert tr.tracks[0].sightings == 0 and tr.regions[0].contains((6.5, 4.5))
    far = lidar.scan((2.5, 2.5, 1.5), known, 1.0, np.array([[8.5, 8.5, 1.5]]), np.array([0.12]))
    tr.update(1.0, np.array([2.5, 2.5, 1.5]), far)  # 4.2 m from the track, 0.2 m/s x 1 s of gate
    assert tr.tracks[0].sightings == 0


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    path = tmp_path_factory.mktemp("perception") / "small_nav.py"
    path.write_text(SMALL_NAV_MODEL)
    return load_mission(path, {})


def test_seen_through_the_lidar_the_open_world_still_reaches_its_goal(small):
    """No wall hides the patrol's lane: with 30 % dropout, noise and gusts every flight on lidar tracks reaches
    the goal, the tracks stay within the perception's margin of the truth, and no body is ever met."""
    for seed in range(4):
        r = fly(small, MissionConfig(seed=seed, perception="lidar", **FAULTS))
        assert r.outcome == "reached_goal" and r.collision is None and r.min_clearance > 0
        assert r.perception["scans"] > 100 and r.perception["unseen_rounds"] == 0
        assert 0 < r.perception["max_error"] <= 0.13  # 0.25 m reserved less the 0.12 m body


def test_occlusion_matters_the_lidar_flight_differs_from_the_truth_and_never_collides():
    """nav_crossing: the wall with two gaps hides part of lane 4 from the UAV at lane 2. On ground truth every
    flight reaches the goal; on lidar regions the unseen patrol's region holds its true centre at every scan,
    the flights differ from the truth's (another path, or a fail-safe when the unseen region could reach the
    UAV's next move), and no body is ever met."""
    crossing = load_mission(ROOT / "models" / "nav_crossing.py", {})
    differ = goal = 0
    for seed in range(3):
        truth = fly(crossing, MissionConfig(seed=seed, **FAULTS))
        seen = fly(crossing, MissionConfig(seed=seed, perception="lidar", **FAULTS))
        assert truth.outcome == "reached_goal" and truth.perception is None
        assert seen.collision is None and seen.min_clearance > 0 and seen.perception["unsound"] == 0
        assert seen.perception["max_age"] >= 2.0 and math.isfinite(seen.perception["max_error"])
        goal += seen.outcome == "reached_goal"
        differ += seen.outcome != truth.outcome or len(seen.times) != len(truth.times) or \
            not np.allclose(seen.trajectory, truth.trajectory)
        if seen.outcome == "failsafe":
            alarm = seen.alarms[0]
            assert alarm.kind == "obstacle-track" and "the lidar leaves it possible" in alarm.message
    assert goal >= 1 and differ >= 1


@pytest.mark.parametrize("noise,dropout,allowance", [(0.0, 0.0, 0.0), (0.01, 0.3, 0.09)])
def test_a_region_holds_the_true_centre_and_shrinks_where_the_lidar_sees(noise, dropout, allowance):
    """A body walks a seeded random path (0.2 m/s, 0.1 s scans) behind and beside a wall, seen from a lidar whose
    estimate is off by up to `allowance`: after every scan its region holds the true centre (the oracle: the
    simulator's own position); where the lidar sees the body's surroundings the region stays small, and
    behind the wall it grows at the body's speed and no faster than the grid's overshoot allows."""
    rng = np.random.default_rng(7)
    lidar = Lidar(720, 10.0, noise, dropout)
    occ = np.zeros((10, 10), dtype=bool)
    occ[5, 4:8] = True  # a wall hiding the upper right from the lidar
    origin = np.array([2.5, 1.5, 1.5])
    body = np.array([7.5, 3.0, 1.5])
    tr = ObstacleTracker(lidar, occ, 1.0, 0.12, [0.2], [body], noise, allowance)
    heading = 1.2
    for n in range(1, 121):
        heading += rng.normal(0, 0.6)
        step = 0.02 * np.array([math.cos(heading), math.sin(heading), 0.0])
        body = np.clip(body + step, 0.5, 9.5)
        off = rng.uniform(-1, 1, 3) * allowance / math.sqrt(3) * np.array([1, 1, 0])
        ranges = lidar.scan(origin, occ, 1.0, body[None], np.array([0.12]), rng)
        tr.update(0.1 * n, origin + off, ranges)
        assert tr.regions[0].contains(body), f"scan {n}: the true centre left the region"
        _, r = tr.regions[0].bound()
        since = 0.1 * n - tr.tracks[0].seen
        assert r <= 1.5 * 0.2 * since + 0.3, f"scan {n}: the region outgrew the body's reach"
    assert tr.tracks[0].sightings > 10


def test_a_body_on_one_scan_line_is_fitted_within_its_bound():
    """3D: a ball of 0.12 m crossed by the horizontal scan line at heights from its centre to 9 cm off: the
    fit's centre is within its own error bound of the truth (closed form: the points lie on the circle of
    radius sqrt(r^2 - dz^2)); through the centre's height that bound is `line_fit_error`'s."""
    lidar = Lidar(720, 20.0, elevations=(0.0,))
    known = np.zeros((10, 10, 4), dtype=bool)
    for dz in (0.0, 0.03, -0.05, 0.09):
        body = np.array([6.3, 4.7, 1.5 + dz])
        ranges = lidar.scan((2.5, 2.5, 1.5), known, 1.0, body[None], np.array([0.12]))
        tr = ObstacleTracker(lidar, known, 1.0, 0.12, [0.2], [(6.25, 4.75, 1.5)], 0.0, 0.0)
        tr.update(1.0, np.array([2.5, 2.5, 1.5]), ranges)
        track = tr.tracks[0]
        assert track.sightings == 1, dz
        assert np.linalg.norm(track.centre - body) <= track.error + 1e-9
        if dz == 0.0:
            assert track.error <= line_fit_error(0.12, 0.0) + 1e-9
        assert tr.regions[0].contains(body)


def _world_and_scan(dims, rng, noise=0.0, dropout=0.0):
    """A small world with walls (and a body), a scan from inside it, and the scan's free space (`Scan`)."""
    from bpverify.runtime.regions import Scan

    shape = (10, 10) if dims == 2 else (10, 10, 4)
    occ = np.zeros(shape, dtype=bool)
    occ[5, 3:8] = True
    occ[2:4, 7] = True
    lidar = Lidar(720, 8.0, noise, dropout) if dims == 2 else \
        Lidar(720, 8.0, noise, dropout, elevations=tuple(np.radians(np.arange(-40, 41, 10))))
    origin = np.array([2.5, 2.5, 1.5]) + rng.uniform(-0.4, 0.4, 3)
    ranges = lidar.scan(origin, occ, 1.0, np.array([[6.5, 2.0, 1.6]]), np.array([0.12]), rng)
    dirs = lidar.directions
    units = dirs[:, :dims] / np.linalg.norm(dirs[:, :dims], axis=1)[:, None]
    lines = np.arcsin(np.clip(dirs[:: lidar.n_rays, 2], -1.0, 1.0))
    step = 1.0 / (25 if dims == 2 else 20)
    half = step * math.sqrt(dims) / 2
    return occ, Scan(origin, units, lines, lidar.n_rays, ranges, 0.12, half, noise), step


@pytest.mark.parametrize("dims", [2, 3])
def test_the_scans_cheap_test_never_rules_out_a_blocked_point(dims):
    """`Scan.maybe` (which lets `Region.clear` skip the tiles no ray reaches) is a superset test: every grid
    point `blocked_cells` finds blocked is within `within` of a centre `maybe` keeps; and it rules out most of
    the world (else it would be no use)."""
    rng = np.random.default_rng(dims)
    for _ in range(4):
        occ, scan, step = _world_and_scan(dims, rng, noise=0.01, dropout=0.2)
        extent = np.array(occ.shape, dtype=np.float64)
        pts = rng.uniform(0, 1, (20000, dims)) * extent
        blocked = scan.blocked(pts)
        assert blocked.sum() > 100
        for within in (0.0, 0.05, 0.3):
            off = rng.normal(size=pts.shape)
            off *= (within * rng.uniform(0, 1, len(pts)) / np.maximum(np.linalg.norm(off, axis=1), 1e-12))[:, None]
            maybe = scan.maybe(pts + off, within)
            assert maybe[blocked].all(), f"within {within}: a blocked point ruled out"
            assert maybe.mean() < 0.8


def _reference_clear(cells, step, half, slack, allowance, scan):
    """`Region.clear` as the distance transform over the whole grid (the definition)."""
    from scipy import ndimage

    reach = slack + allowance + half
    pts = (np.argwhere(np.ones(cells.shape, dtype=bool)) + 0.5) * step
    free = scan.blocked(pts).reshape(cells.shape)
    gap = ndimage.distance_transform_edt(np.pad(free, 1), sampling=step)[tuple(slice(1, n + 1) for n in cells.shape)]
    return cells & ~(gap > reach)


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("dims", [2, 3])
def test_a_regions_clear_and_growth_are_the_distance_transforms(dims, native, monkeypatch):
    """`Region.clear` (`regions.c`, or the arrays: tiles the scan may reach, the blocked candidates' balls)
    removes exactly the centres the distance transform over the whole grid does, and `Region.grow`'s dilation
    (runs widened along rows, or shifts along the ball's rows) sets exactly the cells within the dilation
    radius of a point, for random regions and scans."""
    from scipy import ndimage

    from bpverify.runtime.regions import Region

    if native:
        _compiled_regions()
    else:
        monkeypatch.setattr(regions, "_native", lambda: None)

    rng = np.random.default_rng(10 + dims)
    cleared = 0
    for trial in range(6 if dims == 2 else 2):
        occ, scan, step = _world_and_scan(dims, rng, noise=0.01 * (trial % 2), dropout=0.2 * (trial % 2))
        extent = np.array(occ.shape, dtype=np.float64) if dims == 2 else np.array([4.0, 4.0, 3.0])
        reg = Region(extent, step, np.append(rng.uniform(1.5, 3.5, 2), 1.5)[:dims], rng.uniform(0.4, 1.2))
        reg.grow(rng.uniform(0.0, 0.1))
        before = reg.cells.copy()
        allowance = float(rng.choice([0.0, 0.05]))
        want = _reference_clear(before, step, reg.half, reg.slack, allowance, scan)
        reg.clear(scan, allowance)
        assert (reg.cells == want).all(), f"trial {trial}: {(reg.cells != want).sum()} cells differ"
        cleared += int(before.sum() - want.sum())
        if not want.any():
            continue
        idx = np.argwhere(want)  # the bounding box stays tight
        assert (idx.min(axis=0) == reg._span[0]).all() and (idx.max(axis=0) + 1 == reg._span[1]).all()
        radius = reg.slack + 5 * reg.half
        reg.grow(4 * reg.half)  # past the flush: dilated by the slack grown and a half-diagonal
        assert reg.slack == reg.half
        assert (reg.cells == (ndimage.distance_transform_edt(~want, sampling=step) <= radius)).all()
    assert cleared > 0


def _compiled_regions():
    lib = regions._native()
    if lib is None:
        assert not shutil.which("cc") and not shutil.which("gcc"), "regions.c did not build or disagrees on load"
        pytest.skip("no C compiler: the arrays clear and dilate")
    return lib


@pytest.mark.parametrize("dims", [2, 3])
def test_the_compiled_clear_rules_out_no_blocked_point(dims):
    """`regions.c`'s cheap tests (the longest reach per pseudo-azimuth bin, for a point and for a row's
    segment) drop only points `blocked_cells` refuses: with every cell a centre and a ball of one point, the
    centres it clears are exactly the blocked grid points of the window."""
    lib = _compiled_regions()
    rng = np.random.default_rng(40 + dims)
    for trial in range(3):
        occ, scan, step = _world_and_scan(dims, rng, noise=0.01 * (trial % 2), dropout=0.2 * (trial % 2))
        shape = (250, 250) if dims == 2 else (80, 80, 60)
        at = np.floor(scan.origin[:dims] / step).astype(int)
        lo = [0] * dims if dims == 2 else np.maximum(at - 25, 0).tolist()
        hi = list(shape) if dims == 2 else np.minimum(at + 25, shape).tolist()
        idx = np.argwhere(np.ones(tuple(b - a for a, b in zip(lo, hi, strict=True)), dtype=bool)) + lo
        want = np.ravel_multi_index(tuple(idx[scan.blocked((idx + 0.5) * step)].T), shape)
        got = regions._cleared_native(lib, np.ones(shape, dtype=bool), step, scan, step / 4, lo, hi)
        assert len(want) > 1000
        assert np.array_equal(np.sort(got), want)


@pytest.mark.parametrize("tie", [regions._TIE, 0.2, 0.5])
@pytest.mark.parametrize("dims", [2, 3])
def test_the_compiled_clear_is_the_arrays_bit_for_bit(dims, tie, monkeypatch):
    """`regions.c` clears the centres the arrays (`Region._cleared`) do, on random regions and scans; a point
    whose bearing or elevation is within `_TIE` of a tie is left to `blocked_cells`, and with wider ties
    (0.5: every point that passes the cheap test) the outcome is the same."""
    from bpverify.runtime.regions import Region

    lib = _compiled_regions()
    monkeypatch.setattr(regions, "_TIE", tie)
    rng = np.random.default_rng(50 + dims)
    cleared = 0
    for trial in range(6 if dims == 2 else 3):
        occ, scan, step = _world_and_scan(dims, rng, noise=0.01 * (trial % 2), dropout=0.2 * (trial % 2))
        extent = np.array(occ.shape, dtype=np.float64) if dims == 2 else np.array([4.0, 4.0, 3.0])
        radius = rng.uniform(0.3, 1.0) if dims == 2 else rng.uniform(0.2, 0.5)
        reg = Region(extent, step, np.append(rng.uniform(1.5, 3.5, 2), 1.5)[:dims], radius)
        reg.grow(rng.uniform(0.0, 0.1))
        reach = reg.slack + float(rng.choice([0.0, 0.05])) + reg.half
        lo, hi = (x.tolist() for x in reg._span)
        want = np.sort(reg._cleared(scan, reach, lo, hi))
        assert np.array_equal(np.sort(regions._cleared_native(lib, reg.cells, step, scan, reach, lo, hi)), want)
        cleared += len(want)
    assert cleared > 0


@pytest.mark.parametrize("dims", [2, 3])
def test_meets_is_the_nearest_point_within_the_slack_and_radius(dims):
    """`Region.meets` (a set cell under the centre first, then the points in the ball's box) against the
    distance to every point of the region."""
    from bpverify.runtime.regions import Region

    rng = np.random.default_rng(70 + dims)
    step = 1.0 / (25 if dims == 2 else 20)
    answers = set()
    for _ in range(4):
        reg = Region([4.0] * dims, step, rng.uniform(1.0, 3.0, dims), rng.uniform(0.1, 0.6))
        reg.grow(rng.uniform(0.0, 0.1))
        for _ in range(200):
            p = reg.points()
            q = p[rng.integers(len(p))] + rng.normal(0.0, 0.15, dims)  # near the region's edge as well
            radius = float(rng.choice([0.0, rng.uniform(0.0, 0.2)]))
            want = float(np.linalg.norm(reg.points() - q, axis=1).min()) <= reg.slack + radius + 1e-9
            assert reg.meets(q, radius) == want
            answers.add(want)
    assert answers == {True, False}


@pytest.mark.parametrize("dims", [2, 3])
def test_the_compiled_dilation_is_the_arrays(dims):
    lib = _compiled_regions()
    rng = np.random.default_rng(60 + dims)
    for _ in range(30):
        sub = rng.random(tuple(rng.integers(1, 40 if dims == 2 else 15, dims))) < rng.uniform(0.0, 0.3)
        ball = regions._ball_offsets(dims, 0.04, rng.uniform(0.0, 0.3))
        assert np.array_equal(regions._dilated(sub, ball, lib), regions._dilated(sub, ball))


@pytest.mark.parametrize("dims", [2, 3])
def test_a_region_never_holds_a_centre_inside_a_wall_and_grows_around_walls(dims):
    """`free_centres` against the distance from each grid point to every static cell's box, measured point by
    point; a region with it grows by masked dilations: never onto those points, and around a wall, not
    through it (the oracle: a breadth-first search over the free points, one grid step at a time, which can
    only go around)."""
    from scipy import ndimage

    from bpverify.runtime.regions import Region, free_centres

    rng = np.random.default_rng(30 + dims)
    cell, n = 1.0, 10
    shape = (6, 6) if dims == 2 else (4, 4, 3)
    static = rng.random(shape) < 0.3
    step, clearance = cell / n, 0.12 - cell / n * math.sqrt(dims) / 2
    free = free_centres(static, cell, step, clearance)
    pts = (np.argwhere(np.ones(free.shape, dtype=bool)) + 0.5) * step
    lo = np.argwhere(static) * cell
    gap = np.maximum(np.maximum(lo[None] - pts[:, None], pts[:, None] - (lo[None] + cell)), 0.0)
    dist = np.sqrt((gap * gap).sum(axis=2)).min(axis=1) if len(lo) else np.full(len(pts), np.inf)
    assert (free.ravel() == (dist >= clearance)).all()

    # a wall across x = 3 with one gap at y = 0: grown beside the wall far from the gap, the region stays on its
    # side; grown beside the gap, it passes through
    shape = (8, 8) + (2,) * (dims - 2)
    static = np.zeros(shape, dtype=bool)
    static[3] = True
    static[3, 0] = False
    free = free_centres(static, cell, step, clearance)
    ball = ndimage.generate_binary_structure(dims, dims)
    far_side = np.zeros(free.shape, dtype=bool)
    far_side[: 3 * n] = True
    for y, crosses in ((6.5, False), (0.8, True)):
        start = np.array([4.5, y, 1.0][:dims])
        reg = Region(np.array(shape, dtype=np.float64) * cell, step, start, 0.2, free=free)
        for _ in range(12):
            reg.grow(4 * reg.half)
            assert not (reg.cells & ~free).any()
        # the oracle: every free point a walk of one grid step at a time through free points reaches (a
        # superset of the free points within the dilations' radii, 6 half-diagonals each, along a way around
        # walls)
        reach = np.zeros(free.shape, dtype=bool)
        reach[tuple(np.floor(start / step).astype(int))] = True
        for _ in range(math.ceil((0.2 + reg.half + 12 * 6 * reg.half) / step) + 2):
            reach = ndimage.binary_dilation(reach, ball) & free
        assert not (reg.cells & ~reach).any()
        assert (reg.cells & far_side).any() == crosses
        if not crosses:  # it grew: to 3 m and more from its start on its own side
            far = np.linalg.norm((np.argwhere(reg.cells) + 0.5) * step - start, axis=1)
            assert far.max() > 3.0


@pytest.mark.parametrize("name", ["nav_trap", "nav_tower"])
def test_what_run_flies_by_default_sees_through_the_lidar_and_reaches_the_goal(name):
    """`bpverify run`'s default is the lidar. nav_trap's drone hovers where the lidar sees it through the gap;
    nav_tower's bird above the UAV meets one of the 3D scan's lines (5 degrees apart, to 80). Both reach
    the goal on lidar regions that hold the true centre at every scan, and never meet a body."""
    from bpverify.cli import build_parser
    from bpverify.runtime.commands import config_from_args

    args = build_parser().parse_args(["run", f"models/{name}.py"])
    config = config_from_args(args, 3 if name == "nav_tower" else 2)
    assert config.perception == "lidar"
    r = fly(load_mission(ROOT / "models" / f"{name}.py", {}), config)
    assert r.outcome == "reached_goal" and r.collision is None and r.min_clearance > 0
    assert r.perception["scans"] > 100 and r.perception["unsound"] == 0


def test_the_fits_linear_algebra_is_numpys_bit_for_bit():
    rng = np.random.default_rng(4)
    for m in (3, 7, 40):
        a, b = rng.normal(size=(m, 2)), rng.normal(size=m)
        assert np.array_equal(perception._lstsq(a, b), np.linalg.lstsq(a, b, rcond=None)[0])
        x = rng.normal(size=(m, 3))
        assert np.array_equal(perception._norms(x), np.linalg.norm(x, axis=1))
        assert perception._norm(x[0]) == np.linalg.norm(x[0])
        assert np.array_equal(perception._inv(a.T @ a), np.linalg.inv(a.T @ a))
    with pytest.raises(np.linalg.LinAlgError):
        perception._inv(np.zeros((2, 2)))


@pytest.mark.parametrize("dims", [2, 3])
def test_on_map_is_a_blocked_or_outside_corner_of_the_allowance_box(dims):
    rng = np.random.default_rng(30 + dims)
    shape = (12, 9) if dims == 2 else (9, 7, 3)
    known = rng.random(shape) < 0.2
    lidar = Lidar(8, elevations=(0.0,) if dims == 2 else (-0.3, 0.3))
    for allowance in (0.0, 0.3, 1.7):
        tracker = ObstacleTracker(lidar, known, 1.0, 0.12, [0.2], [np.full(3, 0.5)], 0.0, allowance)
        tracker.chart([tuple(int(i) for i in rng.integers(0, shape))])  # the search found a hidden one
        pts = rng.uniform(-1.0, np.array(shape) + 1.0, (400, dims))
        pts[:100] = np.round(pts[:100]) + rng.choice([-allowance - 0.02, 0.0, allowance + 0.02], (100, dims))
        m = allowance + 0.02
        corners = m * (2 * np.array(list(np.ndindex(*(2,) * dims))) - 1)
        cells = np.floor((pts[:, None, :] + corners[None]) / 1.0).astype(np.int64)
        inside = np.all((cells >= 0) & (cells < shape), axis=2)
        hit = ~inside
        hit[inside] = tracker.known[tuple(cells[inside].T)]
        assert np.array_equal(tracker._on_map(pts), hit.any(axis=1))


@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_a_ray_without_return_clears_to_the_lidars_range_only_when_no_return_is_lost(dropout):
    """An open map, a body just beyond the lidar's range, unseen for 10 s: its region grows towards the lidar.
    With no dropout a ray without return means nothing within range, so the region never comes within the
    range (less the reach its clearing needs); with dropout such a ray says nothing and the region grows into
    the range. Either way it holds the true centre (the oracle: the body's own position)."""
    rng = np.random.default_rng(3)
    lidar = Lidar(720, 6.0, 0.0, dropout)
    occ = np.zeros((14, 5), dtype=bool)
    origin, body = np.array([2.0, 2.5, 1.5]), np.array([8.6, 2.5, 1.5])
    tr = ObstacleTracker(lidar, occ, 1.0, 0.12, [0.2], [body], 0.0, 0.0)
    for n in range(1, 101):
        ranges = lidar.scan(origin, occ, 1.0, body[None], np.array([0.12]), rng)
        assert not np.isfinite(ranges).any()  # nothing within range: the body is 6.6 m away
        tr.update(0.1 * n, origin, ranges)
        assert tr.regions[0].contains(body)
    near = float(np.linalg.norm(tr.regions[0].points() - origin[:2], axis=1).min())
    assert (near >= 6.0 - 0.3) == (dropout == 0), near


def test_the_shield_takes_another_action_the_model_enables_when_the_lidar_threatens_the_chosen_one(tmp_path):
    """nav_scenario's default world: an unseen patrol's region could meet the move the strategy chose; the
    runtime takes the strategy's next move or hover the monitor finds clear (a hover here), one the compiled
    program enables in that state (the oracle: the engine's enabled set, read from the flight log's state),
    logs a `shield` notice, and the flight still reaches the goal with sound regions and no body met."""
    from bpverify.runtime.engine import Engine

    mission = load_mission(ROOT / "models" / "nav_scenario.py", {})
    log = tmp_path / "shield.jsonl"
    r = fly(mission, MissionConfig(perception="lidar"), record=log)
    assert r.outcome == "reached_goal" and r.collision is None and r.perception["unsound"] == 0
    shields = [(t, m) for t, k, m in r.notices if k == "shield"]
    assert shields
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    engine = Engine(mission.program, "priority", 0)
    names = [str(e) for e in mission.program.event_objects]
    for t, message in shields:
        taken, _, refused = message.partition(" instead of ")
        refused = refused.split(":")[0]
        step = next(x for x in rows if x["type"] == "step" and x["t"] == round(t, 6) and x["event"] == taken)
        before = [x for x in rows if x["type"] == "step" and x["n"] == step["n"] - 1][0]["state"]
        enabled = {names[e] for e in range(len(names)) if engine.enabled(tuple(before)) >> e & 1}
        assert taken in enabled and refused in enabled and taken != refused
        assert taken.startswith(("move(", "hover("))  # never a landing: that is the fail-safe's, clear of reach


def test_nav_tower_flies_on_the_lidar_under_the_calm_faults():
    """0.1 m GPS noise, 30 % dropout, 2 m/s gusts: nav_tower reserves 0.35 m for a body, room for the 3D
    lidar's error, so the preflight lets it fly, and it reaches the goal with sound regions."""
    tower = load_mission(ROOT / "models" / "nav_tower.py", {})
    r = fly(tower, MissionConfig(perception="lidar", **FAULTS))
    assert r.outcome == "reached_goal" and r.collision is None and r.perception["unsound"] == 0
