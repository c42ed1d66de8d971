"""`run --plot`: the goal stays visible under the final position, alarms are marked (needs the 'plot' extra)."""

import numpy as np
import pytest
from helpers import SMALL_NAV_MODEL

from bpverify.runtime.mission import MissionConfig, fly, load_mission

mpl_image = pytest.importorskip("matplotlib.image")
from bpverify.runtime.plot import plot_mission  # noqa: E402


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    d = tmp_path_factory.mktemp("plot")
    (d / "small.py").write_text(SMALL_NAV_MODEL, encoding="utf-8")
    return load_mission(d / "small.py", {"hidden": True})


def pixels(result, path) -> np.ndarray:
    plot_mission(result, path)
    return (mpl_image.imread(path)[:, :, :3] * 255).round().astype(int)


def count(px, colour, tol=30) -> int:
    return int((np.abs(px - np.array(colour)).sum(axis=2) <= tol).sum())


def test_alarms_are_marked_and_the_goal_stays_visible(mission, tmp_path):
    calm = fly(mission, MissionConfig())
    alarmed = fly(mission, MissionConfig(deviations=((0, 5.0, None),)))
    assert calm.outcome == "reached_goal" and not calm.alarms and alarmed.alarms
    goal, magenta = (44, 160, 44), (255, 0, 255)
    a, b = pixels(calm, tmp_path / "calm.png"), pixels(alarmed, tmp_path / "alarm.png")
    assert count(a, magenta) == 0 < count(b, magenta)
    assert count(a, goal) > 200  # the goal's and start's rings, the final position under one of them
