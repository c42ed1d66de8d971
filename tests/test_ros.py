"""Flight logs as ROS messages: `bpverify export RUN.jsonl --to mcap|rosbag1|rosbag2` read back by other readers
than the writer (mcap's reader, SQLite, Debian's rosbag) and CDR / ROS 1 bytes decoded here by hand, compared with
the rows; and `bpverify run --ros` against a roscore on 127.0.0.1, heard by a rospy subscriber that decodes with
genpy alone. The live test and Debian's rosbag reader are skipped when ROS 1 is not installed (.ci/run installs it).
"""

import json
import math
import os
import shutil
import socket
import sqlite3
import struct
import subprocess
import sys
import time
import xmlrpc.client
from collections import Counter
from pathlib import Path

import pytest
from helpers import ROOT, SMALL_NAV_MODEL

from bpverify.cli import main
from bpverify.runtime import rosbridge
from bpverify.runtime.mission import MissionConfig, fly, load_mission

pytest.importorskip("rosbags")
pytest.importorskip("mcap")

from mcap.reader import make_reader  # noqa: E402
from rosbags.rosbag1 import Reader as Bag1Reader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

DEBIAN_PYTHON = "/usr/bin/python3"
WORLD = {"dims": 2, "shape": [4, 3], "cell_size": 1.0, "altitude": 1.5, "occupied": [[0, 0], [2, 1]],
         "hidden": [[2, 1]], "start": [1, 1], "goal": [3, 2], "home": [1, 1], "obstacle_radius": 0.12}
SAMPLES = [(0.0, [1.5, 1.5, 0.0]), (0.02, [1.5, 1.5, 0.01]), (0.5, [1.6, 1.5, 1.0]), (1.0, [2.0, 1.25, 1.5]),
           (1.02, [2.01, 1.25, 1.5])]
HAND_ROWS = [
    {"type": "start", "model": "hand.py", "name": "hand", "bthreads": ["a", "b"], "cell_size": 1.0, "world": WORLD},
    *({"type": "sample", "t": t, "truth": p, "velocity": [0.5, 0.0, 0.0], "estimate": [p[0] + 0.1, p[1], p[2]]}
      for t, p in SAMPLES[:3]),
    {"type": "alarm", "time": 0.5, "kind": "obstacle-track", "message": "m", "assumption": "a", "event": None,
     "state": [1, 2]},
    {"type": "step", "n": 1, "t": 1.0, "event": "move((1,1),(2,1))", "source": "system", "requested_by": ["a"],
     "blocked": {"land((1,1))": ["b"]}, "state": [1, 3], "pose": [2.0, 1.25, 1.5], "truth": [2.0, 1.25, 1.5],
     "reference": [2.5, 1.5, 1.5], "obstacles": [{"k": 0, "cell": [1, 2], "position": [1.7, 2.5, 1.5]}],
     "seen": [[2, 1]]},
    *({"type": "sample", "t": t, "truth": p, "velocity": [0.5, 0.0, 0.0], "estimate": [p[0] + 0.1, p[1], p[2]]}
      for t, p in SAMPLES[3:]),
    {"type": "scan", "t": 1.02, "sensor": "tracking", "origin": [2.01, 1.25, 1.5], "angle_min": 0.0,
     "angle_increment": math.pi / 2, "range_max": 10.0, "ranges": [1.0, None, 2.5, None]},
    {"type": "failsafe", "t": 1.02, "reason": "r", "position": [2.01, 1.25, 1.5]},
    {"type": "end", "outcome": "failsafe", "sim_time": 1.5},
]


def ns(t: float) -> int:
    return round(t * 1e9)


# -- decoding by hand: CDR (little endian, aligned from after the 4-byte encapsulation) and ROS 1 -------------
class Cdr:
    def __init__(self, data: bytes):
        assert bytes(data[:4]) == b"\x00\x01\x00\x00"  # CDR_LE
        self.b, self.i = bytes(data[4:]), 0

    def take(self, fmt: str):
        size = struct.calcsize(fmt)
        self.i += -self.i % size
        (v,) = struct.unpack_from("<" + fmt, self.b, self.i)
        self.i += size
        return v

    def string(self) -> str:
        n = self.take("I")
        s = self.b[self.i:self.i + n - 1].decode()  # a NUL ends it
        self.i += n
        return s

    def header(self) -> tuple[int, str]:
        sec, nanosec = self.take("i"), self.take("I")
        return sec * 10**9 + nanosec, self.string()

    def pose_stamped(self) -> tuple[int, str, list[float]]:
        stamp, frame = self.header()
        return stamp, frame, [self.take("d") for _ in range(7)]

    def laser_scan(self) -> dict:
        stamp, frame = self.header()
        names = ("angle_min", "angle_max", "angle_increment", "time_increment", "scan_time", "range_min", "range_max")
        scan = {"stamp": stamp, "frame": frame, **{k: self.take("f") for k in names}}
        scan["ranges"] = [self.take("f") for _ in range(self.take("I"))]
        scan["intensities"] = [self.take("f") for _ in range(self.take("I"))]
        return scan


def ros1_pose_stamped(data: bytes) -> tuple[int, str, list[float]]:
    _seq, sec, nsec, n = struct.unpack_from("<IIII", data, 0)
    frame = bytes(data[16:16 + n]).decode()
    return sec * 10**9 + nsec, frame, list(struct.unpack_from("<7d", data, 16 + n))


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


# -- fixtures --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def hand_log(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ros") / "hand.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in HAND_ROWS))
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ros") / "small_nav.py"
    path.write_text(SMALL_NAV_MODEL)
    return path


@pytest.fixture(scope="module")
def flight(small, tmp_path_factory) -> tuple[Path, list[dict]]:
    """A real flight (its first 8 s) with the scans of every sensor (map, hidden, tracking), a hidden wall seen."""
    log = tmp_path_factory.mktemp("ros") / "flight.jsonl"
    fly(load_mission(small, {"hidden": True}), MissionConfig(seed=1, perception="lidar", max_time=8.0), record=log)
    return log, [json.loads(line) for line in log.read_text().splitlines()]


def export(log: Path, to: str, out: Path, capsys) -> None:
    assert main(["export", str(log), "--to", to, "-o", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{out}: ")


def expected_counts(rows: list[dict]) -> Counter:
    """Messages per topic, counted from the rows by docs/ROS.md's table."""
    kinds = Counter(r["type"] for r in rows)
    samples = [r["t"] for r in rows if r["type"] == "sample"]
    paths, due = 0, 0.0
    for t in samples:
        if t >= due - 1e-9:
            paths, due = paths + 1, t + 1.0
    c = Counter({"/uav/pose": kinds["sample"], "/uav/velocity": kinds["sample"],
                 "/uav/estimate": sum(r["type"] == "sample" and r["estimate"] is not None for r in rows),
                 "/tf": kinds["sample"] + kinds["scan"], "/uav/path": paths + 1, "/bp/events": kinds["step"],
                 "/uav/reference": sum(r["type"] == "step" and r["reference"] is not None for r in rows),
                 "/world/obstacles": 1 + kinds["step"], "/world/moving": kinds["obstacles"], "/bp/mission": 2,
                 "/bp/alarms": sum(kinds[k] for k in ("alarm", "failsafe", "collision", "notice"))})
    c.update(f"/uav/scan/{r['sensor']}" for r in rows if r["type"] == "scan")
    return +c


# -- MCAP ------------------------------------------------------------------------------------------------------
def read_mcap(path: Path) -> list[tuple[str, str, int, bytes]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.profile == "ros2"
        out = []
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert (schema.encoding, channel.message_encoding) == ("ros2msg", "cdr")
            assert message.log_time == message.publish_time
            out.append((channel.topic, schema.name, message.log_time, message.data))
    return out


def test_mcap_of_a_hand_made_log_is_its_rows(hand_log, tmp_path, capsys):
    export(hand_log, "mcap", tmp_path / "hand.mcap", capsys)
    messages = read_mcap(tmp_path / "hand.mcap")
    assert [m[2] for m in messages] == sorted(m[2] for m in messages)  # in order of their stamps
    by_topic: dict[str, list] = {}
    for topic, schema, stamp, data in messages:
        by_topic.setdefault(topic, []).append((schema, stamp, data))
    assert Counter({t: len(v) for t, v in by_topic.items()}) == expected_counts(HAND_ROWS)
    # the true pose and the estimate, at every sample: position, the identity orientation, frame map
    for topic, offset in (("/uav/pose", 0.0), ("/uav/estimate", 0.1)):
        got = [Cdr(d).pose_stamped() for s, _, d in by_topic[topic]]
        assert {s for s, _, _ in by_topic[topic]} == {"geometry_msgs/msg/PoseStamped"}
        assert got == [(ns(t), "map", [p[0] + offset, p[1], p[2], 0.0, 0.0, 0.0, 1.0]) for t, p in SAMPLES]
    # the scan: null is +inf (REP 117: no return within range), in the lidar frame placed by /tf at its origin
    ((schema, stamp, data),) = by_topic["/uav/scan/tracking"]
    scan = Cdr(data).laser_scan()
    assert schema == "sensor_msgs/msg/LaserScan" and stamp == scan["stamp"] == ns(1.02)
    assert scan["ranges"] == [1.0, math.inf, 2.5, math.inf] and scan["intensities"] == []
    assert (scan["frame"], scan["angle_min"], scan["range_max"]) == ("lidar", 0.0, 10.0)
    assert scan["angle_increment"] == f32(math.pi / 2) and scan["angle_max"] == f32(3 * math.pi / 2)
    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    tfs = [ros2.deserialize_cdr(d, s).transforms[0] for s, _, d in by_topic["/tf"]]
    lidar = [tf for tf in tfs if tf.child_frame_id == "lidar"]
    assert len(lidar) == 1 and (lidar[0].transform.translation.x, lidar[0].transform.translation.y) == (2.01, 1.25)
    assert [tf.transform.translation.z for tf in tfs if tf.child_frame_id == "uav"] == [p[2] for _, p in SAMPLES]
    # the scene: static cells as cubes (2D: columns to twice the altitude), the hidden one, seen at the step
    first, last = (ros2.deserialize_cdr(d, s) for s, _, d in (by_topic["/world/obstacles"][0],
                                                               by_topic["/world/obstacles"][-1]))
    cubes = {m.ns: [(p.x, p.y, p.z) for p in m.points] for m in first.markers if m.type == 6}
    assert cubes == {"static": [(0.5, 0.5, 1.5)], "hidden": [(2.5, 1.5, 1.5)], "seen": []}
    static = next(m for m in first.markers if m.ns == "static")
    assert (static.scale.x, static.scale.z, static.header.frame_id) == (1.0, 3.0, "map")
    cubes = {m.ns: [(p.x, p.y, p.z) for p in m.points] for m in last.markers if m.type == 6}
    assert cubes == {"static": [(0.5, 0.5, 1.5)], "hidden": [], "seen": [(2.5, 1.5, 1.5)]}
    (body,) = [m for m in last.markers if m.ns == "moving"]
    assert (body.id, body.type, body.pose.position.x, body.pose.position.y, body.scale.x) == (0, 2, 1.7, 2.5, 0.24)
    # the reference, the event (who requested it, who blocked what), the alarms, the path
    ref = ros2.deserialize_cdr(by_topic["/uav/reference"][0][2], "visualization_msgs/msg/MarkerArray")
    assert [(m.ns, m.pose.position.x, m.text) for m in ref.markers] == [("reference", 2.5, ""),
                                                                      ("event", 2.5, "move((1,1),(2,1))")]
    ((_, stamp, data),) = by_topic["/bp/events"]
    event = json.loads(Cdr(data).string())
    assert stamp == ns(1.0) and event["requested_by"] == ["a"] and event["blocked"] == {"land((1,1))": ["b"]}
    alarms = [(stamp, json.loads(Cdr(d).string())) for _, stamp, d in by_topic["/bp/alarms"]]
    assert [(s, a["type"]) for s, a in alarms] == [(ns(0.5), "alarm"), (ns(1.02), "failsafe")]
    paths = [(stamp, ros2.deserialize_cdr(d, s)) for s, stamp, d in by_topic["/uav/path"]]
    assert [(stamp, [p.pose.position.x for p in m.poses]) for stamp, m in paths] == [
        (0, [1.5]), (ns(1.0), [1.5, 1.6, 2.0]), (ns(1.5), [1.5, 1.6, 2.0])]  # every 1 s, poses 0.1 s apart, the end


def test_a_flight_as_mcap_decodes_from_its_schemas_with_mcap_ros2(flight, tmp_path, capsys):
    """mcap-ros2-support parses the ros2msg schema text (what Foxglove reads) and decodes the CDR on its own."""
    decoder = pytest.importorskip("mcap_ros2.decoder")
    log, rows = flight
    export(log, "mcap", tmp_path / "f.mcap", capsys)
    with open(tmp_path / "f.mcap", "rb") as f:
        decoded = [(c.topic, m) for _, c, _, m in make_reader(f, decoder_factories=[decoder.DecoderFactory()])
                   .iter_decoded_messages(log_time_order=False)]
    assert Counter(t for t, _ in decoded) == expected_counts(rows)
    samples = [r for r in rows if r["type"] == "sample"]
    assert [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for t, m in decoded if t == "/uav/pose"] == [
        r["truth"] for r in samples]
    assert [[m.twist.linear.x, m.twist.linear.y] for t, m in decoded if t == "/uav/velocity"] == [
        r["velocity"][:2] for r in samples]
    scans = [r for r in rows if r["type"] == "scan" and r["sensor"] == "hidden"]
    assert [list(m.ranges) for t, m in decoded if t == "/uav/scan/hidden"] == [
        [math.inf if x is None else f32(x) for x in r["ranges"]] for r in scans]
    scenes = [m for t, m in decoded if t == "/world/obstacles"]
    seen = [[(p.x, p.y) for k in m.markers if k.ns == "seen" for p in k.points] for m in scenes]
    assert seen[0] == [] and seen[-1] == [(3.5, 1.5)]  # the hidden cell (3,1), once reported


# -- rosbag2, read with SQLite; rosbag1, read with rosbags' reader, decoded by hand -----------------------------
def test_rosbag2_read_with_sqlite_is_the_rows(hand_log, tmp_path, capsys):
    export(hand_log, "rosbag2", tmp_path / "bag2", capsys)
    (db,) = (tmp_path / "bag2").glob("*.db3")
    with sqlite3.connect(db) as con:
        topics = {i: (name, typ, fmt) for i, name, typ, fmt in
                  con.execute("SELECT id, name, type, serialization_format FROM topics")}
        rows = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id").fetchall()
    assert {fmt for _, _, fmt in topics.values()} == {"cdr"}
    assert Counter(topics[i][0] for i, _, _ in rows) == expected_counts(HAND_ROWS)
    poses = [Cdr(d).pose_stamped() for i, _, d in rows if topics[i][0] == "/uav/pose"]
    assert [(s, p[:3]) for s, _, p in poses] == [(ns(t), p) for t, p in SAMPLES]
    assert all(t == Cdr(d).header()[0] for i, t, d in rows if topics[i][0] == "/uav/pose")
    assert f"message_count: {len(rows)}" in (tmp_path / "bag2" / "metadata.yaml").read_text()


def test_rosbag1_decoded_by_hand_is_the_rows(hand_log, tmp_path, capsys):
    export(hand_log, "rosbag1", tmp_path / "hand.bag", capsys)
    with Bag1Reader(tmp_path / "hand.bag") as bag:
        types = {c.topic: (c.msgtype, c.digest) for c in bag.connections}
        messages = [(c.topic, t, d) for c, t, d in bag.messages()]
    assert types["/uav/pose"] == ("geometry_msgs/msg/PoseStamped", "d3812c3cbc69362b77dc0b19b345f8f5")  # ROS 1's
    assert types["/tf"][1] == "94810edda583a504dfda3829e70d7eec"
    assert Counter(topic for topic, _, _ in messages) == expected_counts(HAND_ROWS)
    got = [(t, ros1_pose_stamped(d)) for topic, t, d in messages if topic == "/uav/pose"]
    assert got == [(ns(t), (ns(t), "map", [*p, 0.0, 0.0, 0.0, 1.0])) for t, p in SAMPLES]


def debian_has(module: str) -> bool:
    return Path(DEBIAN_PYTHON).exists() and subprocess.run(
        [DEBIAN_PYTHON, "-c", f"import {module}"], capture_output=True).returncode == 0


DUMP_BAG = """
import json, sys, rosbag
for topic, msg, t in rosbag.Bag(sys.argv[1]).read_messages():
    row = {"topic": topic, "t": t.to_nsec(), "type": msg._type}
    if topic == "/uav/pose":
        row["pose"] = [msg.pose.position.x, msg.pose.position.y, msg.pose.position.z, msg.header.stamp.to_nsec()]
    if topic == "/uav/scan/tracking":
        row["ranges"] = [repr(r) for r in msg.ranges]
    if topic == "/bp/events":
        row["event"] = json.loads(msg.data)["event"]
    print(json.dumps(row))
"""


def test_a_flight_as_rosbag1_read_by_debian_rosbag(flight, tmp_path, capsys):
    if not debian_has("rosbag"):
        pytest.skip("Debian's python3-rosbag (ros-core) is not installed")
    log, rows = flight
    export(log, "rosbag1", tmp_path / "flight.bag", capsys)
    out = subprocess.run([DEBIAN_PYTHON, "-c", DUMP_BAG, str(tmp_path / "flight.bag")], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    got = [json.loads(line) for line in out.splitlines()]
    assert Counter(m["topic"] for m in got) == expected_counts(rows)
    samples = [r for r in rows if r["type"] == "sample"]
    assert [m["pose"] for m in got if "pose" in m] == [[*r["truth"], ns(r["t"])] for r in samples]
    scans = [r for r in rows if r["type"] == "scan" and r["sensor"] == "tracking"]  # one a time, at 10 Hz
    assert [m["ranges"] for m in got if "ranges" in m] == [
        [repr(math.inf if x is None else f32(x)) for x in r["ranges"]] for r in scans]
    assert sorted(m["event"] for m in got if "event" in m) == sorted(r["event"] for r in rows if r["type"] == "step")


def test_a_flight_exports_every_row_in_each_format(flight, tmp_path, capsys):
    log, rows = flight
    kinds = Counter(r["type"] for r in rows)
    assert {r["sensor"] for r in rows if r["type"] == "scan"} == {"map", "hidden", "tracking"}
    assert kinds["step"] and any(r["seen"] for r in rows if r["type"] == "step")
    want = expected_counts(rows)
    export(log, "mcap", tmp_path / "f.mcap", capsys)
    messages = read_mcap(tmp_path / "f.mcap")
    assert Counter(m[0] for m in messages) == want
    poses = [Cdr(d).pose_stamped() for topic, _, _, d in messages if topic == "/uav/pose"]
    assert [(s, p[:3]) for s, _, p in poses] == [(ns(r["t"]), r["truth"]) for r in rows if r["type"] == "sample"]
    export(log, "rosbag2", tmp_path / "f2", capsys)
    with sqlite3.connect(next((tmp_path / "f2").glob("*.db3"))) as con:
        assert con.execute("SELECT count(*) FROM messages").fetchone() == (sum(want.values()),)
    assert main(["export", str(log), "--to", "rosbag1"]) == 0  # default: beside the log
    assert capsys.readouterr().out.startswith(f"{log.with_suffix('.bag')}: {sum(want.values()):,} messages")


# -- errors ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("args, message", [
    (["{log}"], "a flight log exports --to mcap|rosbag1|rosbag2"),
    (["{log}", "--to", "dot"], "a flight log exports --to mcap|rosbag1|rosbag2, not dot"),
    (["{log}", "--to", "mcap", "--product"], "--product: for models, not flight logs"),
    ([str(ROOT / "models" / "nav_crossing.py"), "--to", "rosbag2"], "--to rosbag2 exports a flight log"),
    (["{missing}", "--to", "mcap"], "missing.jsonl: No such file or directory"),
    (["{garbage}", "--to", "mcap"], "garbage.jsonl:2: not JSON"),
    (["{headless}", "--to", "mcap"], "does not begin with the start row"),
    (["{truncated}", "--to", "rosbag1"], "row 2 (sample) does not convert: no 'truth'"),
    (["{log}", "--to", "mcap", "-o", "{tmp}/no/dir/x.mcap"], "cannot write"),
    (["{log}", "--to", "rosbag2", "-o", "{tmp}"], "it exists (a rosbag2 is a new directory)"),
])
def test_export_errors_are_one_line_and_exit_2(hand_log, tmp_path, capsys, args, message):
    (tmp_path / "garbage.jsonl").write_text(json.dumps(HAND_ROWS[0]) + "\n{nope\n")
    (tmp_path / "headless.jsonl").write_text(json.dumps(HAND_ROWS[1]) + "\n")
    (tmp_path / "truncated.jsonl").write_text(json.dumps(HAND_ROWS[0]) + "\n" + '{"type": "sample", "t": 0}\n')
    names = {"log": hand_log, "tmp": tmp_path, **{k: tmp_path / f"{k}.jsonl" for k in ("missing", "garbage",
                                                                                       "headless", "truncated")}}
    assert main(["export", *(a.format(**names) for a in args)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bpverify export: ") and message in err and err.count("\n") == 1


def test_export_without_the_extra_names_it(hand_log, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags raises ImportError
    assert main(["export", str(hand_log), "--to", "mcap", "-o", str(tmp_path / "x.mcap")]) == 2
    assert "needs the 'ros' extra (rosbags, mcap): pip install 'bpverify[ros]'" in capsys.readouterr().err


def test_ros_options_without_rospy_or_ros_are_one_line(small, monkeypatch, capsys):
    assert main(["run", str(small), "--unverified", "--ros-speed", "3"]) == 2
    assert "--ros-master and --ros-speed go with --ros" in capsys.readouterr().err
    if debian_has("rospy"):  # a master that does not answer: an error before compiling (apart: sys.path)
        code = subprocess.run([sys.executable, "-c", "import sys; from bpverify.cli import main; sys.exit(main())",
                               "run", str(small), "--ros", "--ros-master", f"http://127.0.0.1:{free_port()}"],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert code.returncode == 2 and code.stderr.count("\n") == 1
        assert code.stderr.startswith("bpverify run: --ros: no ROS master at http://127.0.0.1:")
    monkeypatch.setitem(sys.modules, "rospy", None)
    monkeypatch.setattr(rosbridge, "DIST_PACKAGES", Path("/nonexistent"))
    assert main(["run", str(small), "--unverified", "--ros"]) == 2
    err = capsys.readouterr().err
    assert "--ros needs rospy (ROS 1): on Debian, apt-get install python3-rospy ros-core" in err
    assert err.count("\n") == 1


# -- the live bridge -------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_master(uri: str, core: subprocess.Popen, seconds: float = 30) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            code, _, _ = xmlrpc.client.ServerProxy(uri).getSystemState("/test")
            if code == 1:
                return
        except OSError:
            pass
        assert core.poll() is None, "roscore ended"
        time.sleep(0.1)
    raise AssertionError(f"no ROS master at {uri} after {seconds} s")


@pytest.fixture
def roscore(tmp_path):
    if shutil.which("roscore") is None or not debian_has("rospy"):
        pytest.skip("ROS 1 (roscore, rospy) is not installed: apt-get install python3-rospy ros-core")
    probe = subprocess.run([sys.executable, "-c", "from bpverify.runtime.rosbridge import import_rospy as i; i()"],
                           cwd=ROOT, capture_output=True, text=True)  # apart: it may extend sys.path
    if probe.returncode:
        pytest.skip(f"rospy does not import in this Python: {probe.stderr.strip().splitlines()[-1]}")
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**os.environ, "ROS_MASTER_URI": uri, "ROS_HOME": str(tmp_path / "ros"), "ROS_IP": "127.0.0.1"}
    env.pop("ROS_HOSTNAME", None)
    core = subprocess.Popen(["roscore", "-p", str(port)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for_master(uri, core)
        yield env
    finally:
        core.terminate()
        try:
            core.wait(10)
        except subprocess.TimeoutExpired:
            core.kill()
            core.wait()


def test_run_ros_publishes_the_flight_to_a_roscore(roscore, small, tmp_path):
    topics = ["/uav/pose", "/uav/scan/tracking", "/bp/events", "/bp/alarms", "/bp/mission", "/world/obstacles",
              "/clock", "/uav/path"]
    listener = subprocess.Popen([DEBIAN_PYTHON, str(ROOT / "tests" / "ros_listener.py"), *topics], env=roscore,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline() == "ready\n"
        log = tmp_path / "live.jsonl"
        run = subprocess.run(
            [sys.executable, "-c", "import sys; from bpverify.cli import main; sys.exit(main())", "run", str(small),
             "-p", "hidden=true", "--seed", "1", "--perception", "lidar", "--unverified", "--ros", "--ros-master",
             roscore["ROS_MASTER_URI"], "--ros-speed", "0", "--max-time", "6", "--record", str(log)],
            cwd=ROOT, env=roscore, capture_output=True, text=True, timeout=120)
        assert run.returncode in (0, 1) and "Traceback" not in run.stderr, run.stderr  # 1: the timeout
        out, err = listener.communicate(timeout=60)
    finally:
        listener.kill()
    heard = [json.loads(line) for line in out.splitlines()]
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert heard and all(m["md5"] == m["genpy_md5"] for m in heard), err  # each declared as ROS 1 defines it
    want = expected_counts(rows)
    counts = Counter(m["topic"] for m in heard)
    samples = [r for r in rows if r["type"] == "sample"]
    assert counts == {**{t: want[t] for t in topics if t in want}, "/clock": len(samples)}
    poses = [m["msg"] for m in heard if m["topic"] == "/uav/pose"]  # in the flight's order, nothing dropped
    assert [[p["pose"]["position"][k] for k in "xyz"] for p in poses] == [r["truth"] for r in samples]
    assert [p["header"]["stamp"] for p in poses] == [{"sec": ns(r["t"]) // 10**9, "nanosec": ns(r["t"]) % 10**9}
                                                     for r in samples]
    assert [m["msg"]["clock"] for m in heard if m["topic"] == "/clock"] == [p["header"]["stamp"] for p in poses]
    scans = [m["msg"]["ranges"] for m in heard if m["topic"] == "/uav/scan/tracking"]
    assert scans == [["inf" if x is None else f32(x) for x in r["ranges"]] for r in rows
                     if r["type"] == "scan" and r["sensor"] == "tracking"]
    events = [json.loads(m["msg"]["data"])["event"] for m in heard if m["topic"] == "/bp/events"]
    assert events == [r["event"] for r in rows if r["type"] == "step"]
