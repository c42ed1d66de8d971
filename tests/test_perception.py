"""Lidar perception of the dynamic obstacles: the tracker's fits against closed forms, and flights that see
the obstacles through the lidar (dropout, noise, occlusion) against flights on the ground truth."""

import math

import numpy as np
import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.runtime.mission import MissionConfig, fly, load_mission
from bpverify.runtime.perception import ObstacleTracker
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
    assert tr.tracks[0].sightings == 0 and tr.uncertainty(0, 3.0) == pytest.approx(0.2 * 3.0)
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
    """nav_crossing: the wall with two gaps hides lane 4 from the UAV waiting at lane 2. On ground truth the
    flight reaches the goal; on lidar tracks the unseen patrol grows uncertain as the UAV nears its lane and
    the track monitor fails safe — never a collision."""
    crossing = load_mission(ROOT / "models" / "nav_crossing.py", {})
    for seed in range(3):
        truth = fly(crossing, MissionConfig(seed=seed, **FAULTS))
        seen = fly(crossing, MissionConfig(seed=seed, perception="lidar", **FAULTS))
        assert truth.outcome == "reached_goal" and truth.perception is None
        assert seen.outcome == "failsafe" and seen.collision is None and seen.min_clearance > 0
        alarm = seen.alarms[0]
        assert alarm.kind == "obstacle-track" and "as the lidar saw it" in alarm.message
        assert seen.perception["max_age"] >= 2.0 and math.isfinite(seen.perception["max_error"])
