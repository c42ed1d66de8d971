"""A ROS 1 subscriber for tests/test_ros.py, run by the Python rospy is installed for (Debian: /usr/bin/python3).

`python3 ros_listener.py TOPIC... ` subscribes to every TOPIC with `rospy.AnyMsg`, decodes each message with
the classes genpy generates from the definition its publisher sent (nothing of bpverify or rosbags), and prints
one JSON line per message: topic, type, the MD5 sum declared and the one genpy computes, the fields. It prints
`ready` once subscribed and ends half a second after the last message that followed the `end` row on /bp/mission (or
after 60 s).
"""

import json
import math
import sys
import threading
import time

import genpy
import genpy.dynamic
import rospy

QUIET = 0.5  # s without a message, after the end row, before it ends

def plain(x):
    if isinstance(x, genpy.Message):
        return {k: plain(getattr(x, k)) for k in x.__slots__}
    if isinstance(x, genpy.TVal):
        return {"sec": x.secs, "nanosec": x.nsecs}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return repr(x)  # "inf", "nan": JSON has neither
    return x


def main() -> None:
    done = threading.Event()
    classes = {}
    lock = threading.Lock()
    last = [time.monotonic()]

    def received(msg, topic):
        last[0] = time.monotonic()
        h = msg._connection_header
        key = (h["type"], h["md5sum"])
        with lock:
            if key not in classes:
                classes[key] = genpy.dynamic.generate_dynamic(h["type"], h["message_definition"])[h["type"]]
            cls = classes[key]
            decoded = cls().deserialize(msg._buff)
            print(json.dumps({"topic": topic, "type": h["type"], "md5": h["md5sum"], "genpy_md5": cls._md5sum,
                              "msg": plain(decoded)}), flush=True)
        if topic == "/bp/mission" and '"type":"end"' in decoded.data:
            done.set()

    rospy.init_node("listener", anonymous=True, disable_signals=True)
    for topic in sys.argv[1:]:
        rospy.Subscriber(topic, rospy.AnyMsg, received, callback_args=topic)
    print("ready", flush=True)
    done.wait(60)
    while time.monotonic() - last[0] < QUIET:  # each topic has its own connection: let the others catch up
        time.sleep(0.05)
    rospy.signal_shutdown("done")


if __name__ == "__main__":
    main()
