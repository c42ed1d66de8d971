"""``bpverify run --ros``: the flight's rows published on ROS 1 topics while it flies (docs/ROS.md).

`RosBridge` is a row sink of `bpverify.runtime.mission.fly`: each row goes through the export's conversion
(`rosexport.RowConverter`) and its messages are serialized by rosbags (ROS 1) and published by rospy as they
are: the bridge declares each topic with the type's name, MD5 sum and full definition, so any ROS 1
subscriber (Rviz, ``rostopic echo``, ``rosbag record``) reads them, and needs no message package beside
rospy. It also publishes ``/clock`` (the flight's time) for nodes run with ``use_sim_time``.

rospy comes from a ROS 1 install on the path, or from Debian's ``python3-rospy`` and ``ros-core``: those are
built for Debian's ``/usr/bin/python3``; when the running Python has the same minor version (Debian
bookworm: 3.11) and cannot import rospy, the bridge appends ``/usr/lib/python3/dist-packages`` to
``sys.path`` — after every other entry, so it only adds what this Python lacks (rospy, genpy, rosgraph,
rospkg).
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from ..errors import InvalidArgument
from .rosexport import TOPICS, Encoder, RosMessage, RosUnavailable, RowConverter, require_ros, ros_time

__all__ = ["DIST_PACKAGES", "RosBridge", "import_rospy"]

DIST_PACKAGES = Path("/usr/lib/python3/dist-packages")
LATCHED = ("/world/obstacles", "/bp/mission")  # what a late subscriber (Rviz opened mid-flight) needs at once
CONNECT_TIMEOUT = 3.0  # s at most for the subscribers already running to connect to the new topics


def import_rospy() -> Any:
    """rospy, from the path or from Debian's packages (see the module's docstring); `RosUnavailable` if neither."""
    try:
        import rospy
    except ImportError:
        debian = Path(f"/usr/lib/python3.{sys.version_info.minor}")  # Debian's Python is this one's version
        if DIST_PACKAGES.is_dir() and debian.is_dir() and str(DIST_PACKAGES) not in sys.path:
            sys.path.append(str(DIST_PACKAGES))
        try:
            import rospy
        except ImportError as exc:
            raise RosUnavailable(f"--ros needs rospy (ROS 1): on Debian, apt-get install python3-rospy ros-core; "
                                 f"else a ROS 1 install on PYTHONPATH ({exc})") from None
    return rospy


class RosBridge:
    """Publishes a flight's rows on the export's topics (and ``/clock``), at `speed` times real time (0: as fast
    as they come), to the ROS master `master` (default ``$ROS_MASTER_URI``, else ``http://localhost:11311``)."""

    def __init__(self, master: str | None = None, speed: float = 1.0):
        require_ros()
        rospy = self._rospy = import_rospy()
        import genpy
        import rosgraph

        master = master or os.environ.get("ROS_MASTER_URI") or "http://localhost:11311"
        try:
            online = rosgraph.is_master_online(master)
        except ValueError as exc:  # not an http URI
            raise InvalidArgument(f"--ros: {exc}") from None
        if not online:
            raise InvalidArgument(f"--ros: no ROS master at {master} (start roscore, or give --ros-master URI)")
        os.environ["ROS_MASTER_URI"] = master  # where rospy looks for it
        rospy.init_node("bpverify", anonymous=True, disable_signals=True)
        self.encoder, self.converter, self.speed = Encoder(1), RowConverter(), speed
        self.classes: dict[str, type] = {}
        self.publishers = {}
        with warnings.catch_warnings():  # no queue_size: publishing is synchronous, so no message is dropped
            warnings.simplefilter("ignore", SyntaxWarning)
            for topic, msgtype in {**TOPICS, "/clock": "rosgraph_msgs/msg/Clock"}.items():
                self.publishers[topic] = rospy.Publisher(topic, self._class(genpy, msgtype), latch=topic in LATCHED)
        self._connect(rosgraph.Master(rospy.get_name()))
        self.wall0: float | None = None

    def _connect(self, master) -> None:
        """Wait (`CONNECT_TIMEOUT` at most) until every subscriber the master knows of has connected."""
        me = self._rospy.get_name()
        _, subscribed, _ = master.getSystemState()
        want = {topic: sum(node != me for node in nodes) for topic, nodes in subscribed if topic in self.publishers}
        end = time.monotonic() + CONNECT_TIMEOUT
        while time.monotonic() < end and any(self.publishers[t].get_num_connections() < n for t, n in want.items()):
            time.sleep(0.02)

    def _class(self, genpy, msgtype: str) -> type:
        """A rospy message class carrying bytes already serialized, declared as the ROS 1 type `msgtype`."""
        if msgtype not in self.classes:
            text, md5 = self.encoder.definition(msgtype)

            def serialize(msg, buff):
                buff.write(msg.data)

            self.classes[msgtype] = type(msgtype.rsplit("/", 1)[-1], (genpy.Message,), {
                "__slots__": ("data",), "_slot_types": ("bytes",), "_type": self.encoder.name(msgtype),
                "_md5sum": md5, "_full_text": text, "_has_header": False, "serialize": serialize})
        return self.classes[msgtype]

    def write(self, obj: dict) -> None:
        """Publish the messages of one flight-log row, waiting for its time at `speed`."""
        row = json.loads(json.dumps(obj))  # exactly what the log file holds
        messages = self.converter.feed(row)
        if row["type"] == "sample":
            ns = messages[0].stamp
            messages.insert(0, RosMessage("/clock", "rosgraph_msgs/msg/Clock", ns, {"clock": ros_time(ns)}))
        for m in messages:
            self._wait(m.stamp)
            self.publishers[m.topic].publish(self.classes[m.msgtype](data=self.encoder.encode(m)))

    def _wait(self, stamp: int) -> None:
        if self.speed <= 0:
            return
        now = time.monotonic()
        if self.wall0 is None:
            self.wall0 = now - stamp * 1e-9 / self.speed
        delay = self.wall0 + stamp * 1e-9 / self.speed - now
        if delay > 0:
            time.sleep(delay)

    def close(self) -> None:
        """Leave the ROS graph (the flight has ended)."""
        self._rospy.signal_shutdown("the flight has ended")
