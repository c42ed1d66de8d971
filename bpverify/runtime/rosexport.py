"""A flight log's rows as ROS messages: one conversion (`RowConverter`), written as MCAP, rosbag1 or rosbag2
(`export_flight`) or published live by `bpverify.runtime.rosbridge`.

The conversion makes plain field dictionaries (`RosMessage.fields`, ROS 2 type names); `Encoder` builds them
into messages of rosbags' ROS 2 Humble or ROS 1 Noetic type store, missing fields defaulted (a ROS 1 header's
``seq``, a ROS 2 marker's texture), and serializes them (CDR for MCAP and rosbag2, ROS 1 for rosbag1 and the
bridge). The topics, types, frames and stamps are docs/SEMANTICS.md's (7.2) and docs/ROS.md's. Needs the
extra ``ros`` (rosbags, mcap), imported only when a flight is exported.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import BPError, InvalidArgument

__all__ = ["FLIGHT_FORMATS", "TOPICS", "Encoder", "ExportSummary", "RosMessage", "RosUnavailable", "RowConverter",
           "convert", "export_flight", "read_log", "require_ros", "ros_time"]

FLIGHT_FORMATS = ("mcap", "rosbag1", "rosbag2")
FRAME, UAV_FRAME, LIDAR_FRAME = "map", "uav", "lidar"
SENSORS = ("map", "hidden", "tracking")
TOPICS = {  # topic: ROS 2 type name
    "/tf": "tf2_msgs/msg/TFMessage",
    "/uav/pose": "geometry_msgs/msg/PoseStamped",
    "/uav/estimate": "geometry_msgs/msg/PoseStamped",
    "/uav/velocity": "geometry_msgs/msg/TwistStamped",
    "/uav/path": "nav_msgs/msg/Path",
    "/uav/reference": "visualization_msgs/msg/MarkerArray",
    **{f"/uav/scan/{s}": "sensor_msgs/msg/LaserScan" for s in SENSORS},
    "/world/obstacles": "visualization_msgs/msg/MarkerArray",
    "/world/moving": "visualization_msgs/msg/MarkerArray",
    "/bp/events": "std_msgs/msg/String",
    "/bp/alarms": "std_msgs/msg/String",
    "/bp/mission": "std_msgs/msg/String",
}
_ALARMS = ("alarm", "failsafe", "collision", "notice")  # the rows of /bp/alarms
PATH_SPACING = 0.1  # s between two poses of /uav/path
PATH_PERIOD = 1.0  # s between two /uav/path messages
_MARKER = {"CUBE_LIST": 6, "SPHERE": 2, "CYLINDER": 3, "TEXT_VIEW_FACING": 9}
_COLOURS = {"static": (0.55, 0.55, 0.55, 1.0), "hidden": (1.0, 0.55, 0.0, 0.5), "seen": (0.9, 0.1, 0.1, 0.9),
            "moving": (0.15, 0.35, 0.95, 1.0), "goal": (1.0, 0.8, 0.0, 0.8), "home": (0.1, 0.8, 0.2, 0.8),
            "reference": (0.1, 0.8, 0.2, 1.0), "event": (1.0, 1.0, 1.0, 1.0)}


class RosUnavailable(BPError):
    """A ROS library is missing: the ``ros`` extra (rosbags, mcap), or rospy for ``run --ros``."""


def require_ros() -> None:
    """Raise `RosUnavailable`, naming the extra, unless rosbags and mcap can be imported."""
    try:
        import mcap  # noqa: F401
        import rosbags  # noqa: F401
    except ImportError as exc:
        raise RosUnavailable(f"flight export needs the 'ros' extra (rosbags, mcap): pip install 'bpverify[ros]' "
                             f"({exc})") from None


@dataclass(frozen=True)
class RosMessage:
    """One message: its topic, ROS 2 type name, stamp (ns of sim time) and fields (nested dicts and lists)."""

    topic: str
    msgtype: str
    stamp: int
    fields: dict


def _ns(t: float) -> int:
    return round(t * 1e9)


def ros_time(ns: int) -> dict:
    """The fields of a ``builtin_interfaces/Time`` (ROS 1: ``time``) of `ns` nanoseconds."""
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _xyz(p: Iterable[float]) -> dict:
    x, y, z = (float(v) for v in p)
    return {"x": x, "y": y, "z": z}


def _pose(p: Iterable[float]) -> dict:
    return {"position": _xyz(p), "orientation": {"w": 1.0}}  # a point mass: no attitude, the identity


def _rgba(name: str) -> dict:
    return dict(zip("rgba", _COLOURS[name], strict=True))


class RowConverter:
    """Flight-log rows, fed in the log's order, to ROS messages (`feed`); it keeps the world and the path."""

    def __init__(self):
        self.world: dict | None = None
        self.path: list[dict] = []
        self.next_pose = self.next_path = 0.0
        self.t = 0.0  # the latest time seen

    def feed(self, row: dict) -> list[RosMessage]:
        """The messages of one row (a `start` row first; rows of other types give none); raises KeyError,
        TypeError or ValueError on a malformed row."""
        kind = row["type"]
        if self.world is None and kind != "start":
            raise ValueError("the log does not begin with a start row")
        t = row.get("t", row.get("time"))
        if t is not None:
            self.t = max(self.t, float(t))
        if kind in _ALARMS:
            return [self._string("/bp/alarms", _ns(self.t if t is None else float(t)), row)]
        handler = {"start": self._start, "sample": self._sample, "step": self._step, "scan": self._scan,
                   "obstacles": self._moving, "end": self._end}.get(kind)
        return handler(row) if handler else []

    def _header(self, ns: int, frame: str = FRAME) -> dict:
        return {"stamp": ros_time(ns), "frame_id": frame}

    def _string(self, topic: str, ns: int, row: dict) -> RosMessage:
        return RosMessage(topic, TOPICS[topic], ns, {"data": json.dumps(row, separators=(",", ":"))})

    def _tf(self, ns: int, child: str, p: list[float]) -> RosMessage:
        tf = {"header": self._header(ns), "child_frame_id": child,
              "transform": {"translation": _xyz(p), "rotation": {"w": 1.0}}}
        return RosMessage("/tf", TOPICS["/tf"], ns, {"transforms": [tf]})

    def _start(self, row: dict) -> list[RosMessage]:
        w = row["world"]
        self.world = {"dims": int(w["dims"]), "cell": float(w["cell_size"]), "altitude": float(w["altitude"]),
                      "occupied": [tuple(c) for c in w["occupied"]], "hidden": {tuple(c) for c in w["hidden"]},
                      "goal": tuple(w["goal"]), "home": tuple(w["home"]), "radius": float(w["obstacle_radius"])}
        return [self._string("/bp/mission", 0, row), self._obstacles(0, [], [])]

    def _sample(self, row: dict) -> list[RosMessage]:
        ns = _ns(row["t"])
        out = [RosMessage("/uav/pose", TOPICS["/uav/pose"], ns,
                          {"header": self._header(ns), "pose": _pose(row["truth"])}),
               RosMessage("/uav/velocity", TOPICS["/uav/velocity"], ns,
                          {"header": self._header(ns), "twist": {"linear": _xyz(row["velocity"])}}),
               self._tf(ns, UAV_FRAME, row["truth"])]
        if row.get("estimate") is not None:
            out.insert(1, RosMessage("/uav/estimate", TOPICS["/uav/estimate"], ns,
                                     {"header": self._header(ns), "pose": _pose(row["estimate"])}))
        if row["t"] >= self.next_pose - 1e-9:
            self.path.append({"header": self._header(ns), "pose": _pose(row["truth"])})
            self.next_pose = row["t"] + PATH_SPACING
        if row["t"] >= self.next_path - 1e-9:
            out.append(self._path(ns))
            self.next_path = row["t"] + PATH_PERIOD
        return out

    def _path(self, ns: int) -> RosMessage:
        return RosMessage("/uav/path", TOPICS["/uav/path"], ns, {"header": self._header(ns), "poses": list(self.path)})

    def _step(self, row: dict) -> list[RosMessage]:
        ns = _ns(row["t"])
        event = {k: row[k] for k in ("n", "t", "event", "source", "requested_by", "blocked", "state", "seen")}
        out = [self._string("/bp/events", ns, event)]
        if row.get("reference") is not None:
            ref = [float(x) for x in row["reference"]]
            markers = [self._marker(ns, "reference", 0, "SPHERE", ref, (0.2, 0.2, 0.2)),
                       {**self._marker(ns, "event", 0, "TEXT_VIEW_FACING", [ref[0], ref[1], ref[2] + 0.4],
                                       (0.0, 0.0, 0.3)), "text": row["event"]}]
            out.append(RosMessage("/uav/reference", TOPICS["/uav/reference"], ns, {"markers": markers}))
        moving = [(int(o["k"]), o["position"]) for o in row["obstacles"] if o.get("position") is not None]
        out.append(self._obstacles(ns, moving, [tuple(c) for c in row["seen"]]))
        return out

    def _moving(self, row: dict) -> list[RosMessage]:
        """The moving bodies alone, at the log's 10 Hz ``obstacles`` rows (the scene follows the BP steps)."""
        ns, d = _ns(row["t"]), 2 * self.world["radius"]
        markers = [self._marker(ns, "moving", k, "SPHERE", p, (d, d, d)) for k, p in enumerate(row["positions"])]
        return [RosMessage("/world/moving", TOPICS["/world/moving"], ns, {"markers": markers})]

    def _scan(self, row: dict) -> list[RosMessage]:
        ns = _ns(row["t"])
        sensor = row["sensor"]
        if sensor not in SENSORS:
            raise ValueError(f"unknown sensor {sensor!r}")
        ranges = [math.inf if r is None else float(r) for r in row["ranges"]]  # REP 117: +inf, no return
        scan = {"header": self._header(ns, LIDAR_FRAME), "angle_min": float(row["angle_min"]),
                "angle_max": float(row["angle_min"]) + float(row["angle_increment"]) * (len(ranges) - 1),
                "angle_increment": float(row["angle_increment"]), "range_max": float(row["range_max"]),
                "ranges": ranges}
        topic = f"/uav/scan/{sensor}"
        return [self._tf(ns, LIDAR_FRAME, row["origin"]), RosMessage(topic, TOPICS[topic], ns, scan)]

    def _end(self, row: dict) -> list[RosMessage]:
        ns = _ns(max(self.t, float(row.get("sim_time") or 0.0)))
        return [self._path(ns), self._string("/bp/mission", ns, row)]

    def _marker(self, ns: int, name: str, k: int, kind: str, p: list[float], scale: tuple[float, ...],
                colour: str | None = None) -> dict:
        return {"header": self._header(ns), "ns": name, "id": k, "type": _MARKER[kind], "pose": _pose(p),
                "scale": dict(zip("xyz", scale, strict=True)), "color": _rgba(colour or name)}

    def _centre(self, cell: tuple[int, ...]) -> list[float]:
        w = self.world
        c = w["cell"]
        z = (cell[2] + 0.5) * c if w["dims"] == 3 else w["altitude"]
        return [(cell[0] + 0.5) * c, (cell[1] + 0.5) * c, z]

    def _obstacles(self, ns: int, moving: list[tuple[int, list[float]]], seen: list[tuple]) -> RosMessage:
        """The scene: static cells (2D: columns from the ground to twice the altitude), hidden ones not yet seen,
        hidden ones seen, the goal and home, and the moving bodies."""
        w = self.world
        c = w["cell"]
        height = c if w["dims"] == 3 else 2 * w["altitude"]
        seen_set = set(seen) & w["hidden"]
        groups = {"static": [x for x in w["occupied"] if x not in w["hidden"]],
                  "hidden": sorted(w["hidden"] - seen_set), "seen": sorted(seen_set)}
        markers = []
        for name, cells in groups.items():
            m = self._marker(ns, name, 0, "CUBE_LIST", [0.0, 0.0, 0.0], (c, c, height))
            m["points"] = [_xyz(self._centre(x)) for x in cells]
            markers.append(m)
        for name in ("goal", "home"):
            p = self._centre(w[name])
            markers.append(self._marker(ns, name, 0, "CYLINDER", [p[0], p[1], 0.02], (0.8 * c, 0.8 * c, 0.04)))
        d = 2 * w["radius"]
        markers += [self._marker(ns, "moving", k, "SPHERE", p, (d, d, d)) for k, p in moving]
        return RosMessage("/world/obstacles", TOPICS["/world/obstacles"], ns, {"markers": markers})


# -- encoding --------------------------------------------------------------------------------------------------
class Encoder:
    """Builds `RosMessage.fields` into rosbags messages and serializes them: ROS 2 (CDR) or ROS 1."""

    def __init__(self, ros: int):
        from rosbags.interfaces import Nodetype
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.ros, self._nodetype = ros, Nodetype
        self.store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        if "tf2_msgs/msg/TFMessage" not in self.store.types:  # not in rosbags' Noetic store
            self.store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms",
                                                   "tf2_msgs/msg/TFMessage"))

    def name(self, msgtype: str) -> str:
        """The type's name as this ROS spells it (ROS 1: ``geometry_msgs/PoseStamped``)."""
        return msgtype.replace("/msg/", "/") if self.ros == 1 else msgtype

    def definition(self, msgtype: str) -> tuple[str, str]:
        """The type's full message definition (its dependencies appended) and the MD5 sum ROS 1 gives it."""
        return self.store.generate_msgdef(msgtype, ros_version=self.ros)

    def encode(self, m: RosMessage) -> bytes:
        msg = self.build(m.msgtype, m.fields)
        data = self.store.serialize_ros1(msg, m.msgtype) if self.ros == 1 else self.store.serialize_cdr(msg, m.msgtype)
        return bytes(data)

    def build(self, msgtype: str, fields: dict) -> Any:
        """The message `msgtype` of `fields`, every missing field its default (0, "", false, empty)."""
        _, defs = self.store.fielddefs[msgtype]
        return self.store.types[msgtype](**{name: self._value(desc, fields.get(name)) for name, desc in defs})

    def _value(self, desc: tuple, value: Any) -> Any:
        kind, arg = desc
        n = self._nodetype
        if kind == n.BASE:
            if value is not None:
                return value
            return {"string": "", "bool": False}.get(arg[0], 0.0 if arg[0].startswith("float") else 0)
        if kind == n.NAME:
            return self.build(arg, value or {})
        (sub, size), items = arg, list(value or [])
        if kind == n.ARRAY:
            items += [None] * (size - len(items))
        if sub[0] == n.BASE and sub[1][0] != "string":
            dtype = {"byte": "uint8", "char": "uint8", "bool": "bool"}.get(sub[1][0], sub[1][0])
            return np.array([0 if x is None else x for x in items], dtype=dtype)
        return [self._value(sub, x) for x in items]


# -- the log and the files -------------------------------------------------------------------------------------
def read_log(path: str | os.PathLike) -> list[dict]:
    """The rows of a JSON Lines flight log (from ``bpverify run --record``); `InvalidArgument` names the line."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidArgument(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
    rows = []
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InvalidArgument(f"{path}:{i}: not JSON ({exc.msg})") from None
        if not isinstance(row, dict) or "type" not in row:
            raise InvalidArgument(f"{path}:{i}: not a flight log row (a JSON object with a type)")
        rows.append(row)
    if not rows or rows[0]["type"] != "start":
        raise InvalidArgument(f"{path}: not a flight log: it does not begin with the start row of "
                              "`bpverify run --record`")
    return rows


def convert(rows: list[dict], path: str | os.PathLike = "log") -> Iterator[RosMessage]:
    """The messages of a log's rows, in row order; `InvalidArgument` names a row that does not convert."""
    converter = RowConverter()
    for i, row in enumerate(rows, 1):
        try:
            yield from converter.feed(row)
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            what = f"no {exc}" if isinstance(exc, KeyError) else str(exc)
            raise InvalidArgument(f"{path}: row {i} ({row.get('type')}) does not convert: {what}") from None


@dataclass(frozen=True)
class ExportSummary:
    """What `export_flight` wrote."""

    path: Path
    messages: int
    topics: int


def export_flight(log: str | os.PathLike, to: str, output: str | os.PathLike | None = None) -> ExportSummary:
    """Write the flight log `log` as `to` (mcap, rosbag1 or rosbag2) to `output` (default beside the log:
    RUN.mcap, RUN.bag, the directory RUN_rosbag2), messages in order of their stamps."""
    require_ros()
    if to not in FLIGHT_FORMATS:
        raise InvalidArgument(f"unknown flight format {to!r}: {', '.join(FLIGHT_FORMATS)}")
    log = Path(log)
    out = Path(output) if output is not None else {"mcap": log.with_suffix(".mcap"), "rosbag1": log.with_suffix(".bag"),
                                                   "rosbag2": log.with_name(log.stem + "_rosbag2")}[to]
    messages = sorted(convert(read_log(log), log), key=lambda m: m.stamp)  # stable: row order at equal stamps
    if not out.parent.is_dir():
        raise InvalidArgument(f"cannot write {out}: no directory {out.parent}")
    if to == "rosbag2":
        if out.exists():
            raise InvalidArgument(f"cannot write {out}: it exists (a rosbag2 is a new directory)")
        _write_rosbag2(messages, out)
    else:
        tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        try:
            (_write_mcap if to == "mcap" else _write_rosbag1)(messages, tmp)
            os.replace(tmp, out)
        except OSError as exc:
            raise InvalidArgument(f"cannot write {out}: {exc.strerror or exc}") from None
        finally:
            tmp.unlink(missing_ok=True)
    return ExportSummary(out, len(messages), len({m.topic for m in messages}))


def _write_mcap(messages: list[RosMessage], path: Path) -> None:
    """MCAP with the ROS 2 profile: ``ros2msg`` schemas, CDR messages (what Foxglove's panels read)."""
    from mcap.writer import Writer

    enc = Encoder(2)
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library=f"bpverify {__version__}")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        sequence: dict[str, int] = {}
        for m in messages:
            if m.msgtype not in schemas:
                schemas[m.msgtype] = writer.register_schema(m.msgtype, "ros2msg", enc.definition(m.msgtype)[0].encode())
            if m.topic not in channels:
                channels[m.topic] = writer.register_channel(m.topic, "cdr", schemas[m.msgtype])
            sequence[m.topic] = sequence.get(m.topic, 0) + 1
            writer.add_message(channels[m.topic], log_time=m.stamp, data=enc.encode(m), publish_time=m.stamp,
                               sequence=sequence[m.topic])
        writer.finish()


def _write_rosbag1(messages: list[RosMessage], path: Path) -> None:
    from rosbags.rosbag1 import Writer

    enc = Encoder(1)
    with Writer(path) as writer:
        conns: dict[str, Any] = {}
        for m in messages:
            if m.topic not in conns:
                conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=enc.store, callerid="/bpverify")
            writer.write(conns[m.topic], m.stamp, enc.encode(m))


def _write_rosbag2(messages: list[RosMessage], path: Path) -> None:
    """A rosbag2 directory: metadata version 8 (the oldest rosbags writes), one SQLite file (ROS 2's storage
    before Iron)."""
    from rosbags.rosbag2 import Writer, WriterError

    enc = Encoder(2)
    try:
        with Writer(path, version=8) as writer:
            conns: dict[str, Any] = {}
            for m in messages:
                if m.topic not in conns:
                    conns[m.topic] = writer.add_connection(m.topic, m.msgtype, typestore=enc.store)
                writer.write(conns[m.topic], m.stamp, enc.encode(m))
    except (WriterError, OSError) as exc:
        raise InvalidArgument(f"cannot write {path}: {exc}") from None
