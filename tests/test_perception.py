"""Lidar perception of the dynamic obstacles: the tracker's fits against closed forms, and flights that see
the obstacles through the lidar (dropout, noise, occlusion) against flights on the ground truth."""

import math

import numpy as np
import pytest
from helpers import ROOT, SMALL_NAV_MODEL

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
