"""`bpverify view`: the page of a recorded flight, loaded in a real headless Chromium (skipped when `chromium`
is not installed). The oracles are the log's own rows: its cells and positions mapped to pixels by hand from
the map's outline in the screenshot, its steps against the timeline's rows."""

import json
import time

import numpy as np
import pytest
from chromium import Chromium
from helpers import SMALL_NAV_MODEL

from bpverify.cli import main
from bpverify.runtime.mission import MissionConfig, fly, load_mission
from bpverify.runtime.view import MAX_SAMPLES, flight_data, read_flight_log, write_view

WALL, HIDDEN, OBSTACLE, MARK, GOAL = (0x50, 0x50, 0x50), (0xB3, 0x9D, 0xDB), (0xE0, 0x20, 0x20), \
    (0xD5, 0x00, 0xF9), (0xF9, 0xA8, 0x25)
WIDTH, HEIGHT = 1200, 800


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A small recorded flight with a hidden wall and an alarm (obstacle 0 leaves its route at 5 s for (6,1), away
    from where the fail-safe is marked): the fail-safe."""
    d = tmp_path_factory.mktemp("view")
    (d / "small.py").write_text(SMALL_NAV_MODEL, encoding="utf-8")
    result = fly(load_mission(d / "small.py", {"hidden": True}), MissionConfig(deviations=((0, 5.0, (6, 1)),)),
                 record=d / "run.jsonl")
    assert result.outcome == "failsafe"
    rows = [json.loads(line) for line in (d / "run.jsonl").read_text().splitlines()]
    return d, rows, write_view(d / "run.jsonl")


@pytest.fixture(scope="module")
def browser():
    try:
        c = Chromium(WIDTH, HEIGHT)
    except FileNotFoundError:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    yield c
    c.close()


def near(px: np.ndarray, colour, tol: int = 12) -> np.ndarray:
    return np.abs(px.astype(int) - np.array(colour)).sum(axis=2) <= tol


def load(browser, page, fragment: str) -> np.ndarray:
    browser.load(page.as_uri() + "#" + fragment)
    assert browser.console() == []  # no console message at all: no error, no exception
    assert browser.eval("document.body.dataset.status") == "ok"
    assert browser.eval("document.body.dataset.errors") == "0"
    return browser.screenshot()


class Geometry:
    """World metres to screenshot pixels, from where the walls are: the border walls of the world outline its
    grid (in the map canvas, which the browser placed)."""

    def __init__(self, browser, px: np.ndarray, world: dict):
        r = browser.eval("(() => { const b = document.getElementById('map').getBoundingClientRect(); "
                         "return [b.left, b.top, b.right, b.bottom]; })()")
        x0, y0, x1, y1 = (round(v) for v in r)
        ys, xs = np.nonzero(near(px[y0:y1, x0:x1], WALL))
        self.left, self.top = x0 + xs.min(), y0 + ys.min()
        nx, ny = world["shape"][:2]
        self.scale = (xs.max() + 1 - xs.min()) / (nx * world["cell_size"])
        assert abs((ys.max() + 1 - ys.min()) / self.scale - ny * world["cell_size"]) < 0.05  # square cells
        self.c = world["cell_size"]

    def __call__(self, p) -> tuple[int, int]:
        """(row, column) of the point `p` (m)."""
        return int(round(self.top + p[1] * self.scale)), int(round(self.left + p[0] * self.scale))

    def cell(self, c) -> tuple[int, int]:
        return self(((c[0] + 0.5) * self.c, (c[1] + 0.5) * self.c))


def patch(px, rc, r: int = 3) -> np.ndarray:
    return px[rc[0] - r:rc[0] + r + 1, rc[1] - r:rc[1] + r + 1]


def test_the_page_is_self_contained_and_small(flight):
    _, rows, page = flight
    html = page.read_text(encoding="utf-8")
    assert "http://" not in html and "https://" not in html and " src=" not in html and "<link" not in html
    assert page.stat().st_size < 400_000
    data = flight_data(rows)
    assert len(data["steps"]) == sum(r["type"] == "step" for r in rows)
    assert len(data["samples"]["t"]) <= sum(r["type"] == "sample" for r in rows) / 4  # 10 Hz of 50 Hz


def test_the_scene_at_the_end(browser, flight):
    """Walls, the hidden wall, the goal, the obstacle where the log says, the true path, the fail-safe mark."""
    _, rows, page = flight
    world = rows[0]["world"]
    px = load(browser, page, "t=1000")
    geo = Geometry(browser, px, world)
    hidden = {tuple(c) for c in world["hidden"]}
    for c in world["occupied"]:
        want = HIDDEN if tuple(c) in hidden else WALL
        assert near(patch(px, geo.cell(c)), want).mean() > 0.5, c
    assert near(patch(px, geo.cell((3, 2))), (255, 255, 255)).mean() > 0.3  # a free cell stays white
    assert near(patch(px, geo.cell(world["goal"]), 30), GOAL).sum() > 20  # the goal's ring
    last = [r for r in rows if r["type"] == "obstacles"][-1]
    assert near(patch(px, geo(last["positions"][0]), 2), OBSTACLE).mean() > 0.8
    failsafe = next(r for r in rows if r["type"] == "failsafe")
    samples = [r for r in rows if r["type"] == "sample" and r["truth"][2] > 0.5]
    marked = np.array(geo(failsafe["position"]))  # where the marks are drawn over the path
    # and the bodies, drawn over it where they end: the UAV's and the obstacles'
    bodies = [(np.array(geo(samples[-1]["truth"])), rows[0]["radius"] * geo.scale + 3)]
    bodies += [(np.array(geo(p)), world["obstacle_radius"] * geo.scale + 3) for p in last["positions"]]
    for s in samples[::25]:  # the true path: black within 2 px of every point of the log
        at = np.array(geo(s["truth"]))
        if np.abs(at - marked).max() > 10 and all(np.linalg.norm(at - c) > r for c, r in bodies):
            assert (patch(px, geo(s["truth"]), 2).max(axis=2) < 60).any(), s["t"]
    assert near(patch(px, geo(failsafe["position"]), 6), MARK, 40).sum() > 5
    assert "failsafe" in browser.eval("document.getElementById('info').textContent")


def test_scrubbing_moves_the_obstacle(browser, flight):
    """At 3 s the obstacle is where the log's 3 s row puts it, and not where it ends."""
    _, rows, page = flight
    px = load(browser, page, "t=3")
    assert browser.eval("document.getElementById('time').textContent").startswith("t = 3.00 s")
    geo = Geometry(browser, px, rows[0]["world"])
    at3 = next(r for r in rows if r["type"] == "obstacles" and abs(r["t"] - 3.0) < 1e-6)
    assert near(patch(px, geo(at3["positions"][0]), 2), OBSTACLE).mean() > 0.8
    end = [r for r in rows if r["type"] == "obstacles"][-1]["positions"][0]
    assert np.hypot(end[0] - at3["positions"][0][0], end[1] - at3["positions"][0][1]) > 0.3
    assert not near(patch(px, geo(end), 1), OBSTACLE).any()
    browser.eval("(() => { const s = document.getElementById('scrub'); s.value = '6.5'; "
                 "s.dispatchEvent(new Event('input')); })()")
    assert browser.eval("document.body.dataset.t") == "6.50"


def test_play_and_pause(browser, flight):
    _, _, page = flight
    load(browser, page, "t=0")
    browser.eval("document.getElementById('play').click()")
    time.sleep(0.6)
    t1 = float(browser.eval("document.body.dataset.t"))
    browser.eval("document.getElementById('play').click()")
    t2 = float(browser.eval("document.body.dataset.t"))
    time.sleep(0.3)
    assert 0 < t1 <= t2 == float(browser.eval("document.body.dataset.t"))
    assert browser.eval("document.getElementById('play').textContent") == "Play"


def test_the_timeline_names_who_requested_and_blocked(browser, flight):
    _, rows, page = flight
    load(browser, page, "selftest=20")
    assert browser.eval("document.body.dataset.frames") == "22"  # 21 self-test frames and the first
    assert "22 frames rendered" in browser.eval("document.title")
    texts = browser.eval("[...document.querySelectorAll('#timeline > div:not(.mark)')].map(d => d.textContent)")
    steps = [r for r in rows if r["type"] == "step"]
    assert len(texts) == len(steps)
    for text, s in zip(texts, steps, strict=True):
        assert f"{s['n']}. {s['event']} [{s['source']}]" in text
        assert all(b in text for b in s["requested_by"])
        for e, who in s["blocked"].items():
            assert f"{e} by {', '.join(who)}" in text
    marks = browser.eval("[...document.querySelectorAll('#timeline > div.mark')].map(d => d.textContent)")
    assert any("alarm (obstacle-track)" in m for m in marks) and any("failsafe" in m for m in marks)


def test_a_3d_world_is_a_top_view_at_the_uav_level(browser, tmp_path):
    """A made-up 3D log: a column occupied on level 0 only is dark while the UAV flies at level 0, grey at 1."""
    start = {"type": "start", "model": "m.py", "name": "three-d", "seed": 0, "radius": 0.3,
             "world": {"dims": 3, "shape": [4, 4, 2], "cell_size": 1.0, "altitude": 0.0, "obstacle_radius": 0.12,
                       "occupied": [[2, 2, 0]], "hidden": [], "start": [0, 0, 0], "goal": [3, 3, 1],
                       "home": [0, 0, 0]}}
    samples = [{"type": "sample", "t": t / 10, "truth": [0.5, 0.5, 0.5 if t < 10 else 1.5],
                "estimate": [0.5, 0.5, 0.5]} for t in range(20)]
    log = tmp_path / "three.jsonl"
    log.write_text("\n".join(json.dumps(r) for r in [start, *samples]) + "\n")
    page = write_view(log)
    low = load(browser, page, "t=0.5")
    rc = Geometry.__new__(Geometry)
    r = browser.eval("(() => { const b = document.getElementById('map').getBoundingClientRect(); "
                     "return [b.left, b.top, b.right - b.left]; })()")
    rc.left, rc.top, rc.scale, rc.c = r[0] + 6, r[1] + 6, (r[2] - 12) / 4, 1.0  # the page's 6 px padding
    assert near(patch(low, rc.cell((2, 2))), WALL).mean() > 0.5
    high = load(browser, page, "t=1.5")
    assert near(patch(high, rc.cell((2, 2))), (0x9E, 0x9E, 0x9E)).mean() > 0.5
    assert "level 1 of 0..1" in browser.eval("document.getElementById('info').textContent")


def test_decimation_keeps_long_flights_small():
    start = {"type": "start", "world": {"dims": 2, "shape": [2, 2], "cell_size": 1.0, "start": [0, 0]}}
    rows = [start] + [{"type": "sample", "t": i * 0.02, "truth": [0, 0, 0]} for i in range(30_000)]  # 600 s
    data = flight_data(rows)
    assert len(data["samples"]["t"]) <= MAX_SAMPLES + 1 and data["samples"]["t"][-1] == rows[-1]["t"]


@pytest.mark.parametrize("text, says", [(None, "no such flight log"), ("{\n", "line 1 is not JSON"),
                                        ('{"type": "step"}\n', "no start row"), ("[1]\n", "no row type")])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, text, says):
    log = tmp_path / "bad.jsonl"
    if text is not None:
        log.write_text(text)
    assert main(["view", str(log)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(log) in err and says in err
    with pytest.raises(Exception, match=says):
        read_flight_log(log)


def test_view_writes_the_page(flight, capsys):
    d, _, _ = flight
    assert main(["view", str(d / "run.jsonl"), "-o", str(d / "page.html")]) == 0
    assert capsys.readouterr().out.strip() == str(d / "page.html") and (d / "page.html").stat().st_size > 10_000
