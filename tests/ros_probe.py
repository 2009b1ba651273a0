"""Test helper run as its own process (rospy allows one node per process): records topics to JSON lines,
publishes a task, or publishes malformed camera images. Used by tests/test_ros_live.py only.

    python tests/ros_probe.py record OUT.jsonl [--joint] [--overlay]
        # commands (--joint: Float64MultiArray), results, progress, joints, ground truth; --overlay: the
        # node's overlays too, the first few saved with their camera frame as OUT-overlayN.npz
    python tests/ros_probe.py task "put the strawberry in the bowl"
    python tests/ros_probe.py badimage ENCODING WIDTH HEIGHT   # 10 Hz until killed
    python tests/ros_probe.py move VZ SECONDS   # twists at 30 Hz, then zero and at once the gripper
        # service: prints the gripper point before and after as JSON
"""

from __future__ import annotations

import json
import sys
import time
from collections import OrderedDict

import numpy as np

import rospy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool

TOPICS = {
    "/servo/command": TwistStamped,
    "/langservo/result": String,
    "/langservo/progress": String,
    "/langservo_sim/test/ground_truth": String,
    "/joint_states": JointState,
    "/camera/color/camera_info": CameraInfo,  # one per camera frame the sim publishes
}


OVERLAYS = 3  # overlays saved with the camera frame they were drawn on


def _summary(msg) -> dict:
    if isinstance(msg, Float64MultiArray):
        return {"v": list(msg.data)}
    if isinstance(msg, Image):
        return {"stamp": msg.header.stamp.to_sec(), "size": [msg.width, msg.height], "encoding": msg.encoding}
    if isinstance(msg, TwistStamped):
        t = msg.twist
        return {"stamp": msg.header.stamp.to_sec(),
                "v": [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]}
    if isinstance(msg, CameraInfo):
        return {"stamp": msg.header.stamp.to_sec()}
    if isinstance(msg, JointState):
        return {"stamp": msg.header.stamp.to_sec(), "q": list(msg.position)}
    return {"data": msg.data}


def _pixels(msg: Image) -> np.ndarray:
    return np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.width, -1)


def record(path: str, joint: bool, overlay: bool) -> None:
    out = open(path, "a", buffering=1)
    frames: OrderedDict[float, np.ndarray] = OrderedDict()  # the newest camera frames by stamp
    saved = []

    def cb(msg, topic):
        out.write(json.dumps({"topic": topic, "t": time.time(), **_summary(msg)}) + "\n")

    def on_frame(msg):
        frames[msg.header.stamp.to_sec()] = _pixels(msg)
        while len(frames) > 60:
            frames.popitem(last=False)

    def on_overlay(msg):
        cb(msg, "/langservo/overlay")
        frame = frames.get(msg.header.stamp.to_sec())
        if len(saved) < OVERLAYS and frame is not None:
            saved.append(path.replace(".jsonl", f"-overlay{len(saved)}.npz"))
            np.savez(saved[-1], overlay=_pixels(msg), frame=frame)

    topics = dict(TOPICS, **({"/servo/command": Float64MultiArray} if joint else {}))
    for topic, kind in topics.items():
        rospy.Subscriber(topic, kind, cb, callback_args=topic, queue_size=100, tcp_nodelay=True)
    if overlay:  # the node draws overlays only while someone subscribes
        for topic, fn in (("/camera/color/image_raw", on_frame), ("/langservo/overlay", on_overlay)):
            rospy.Subscriber(topic, Image, fn, queue_size=5, buff_size=2 ** 24, tcp_nodelay=True)
    out.write(json.dumps({"topic": "probe", "t": time.time(), "data": "ready"}) + "\n")
    rospy.spin()


def task(text: str) -> None:
    pub = rospy.Publisher("/langservo/task", String, queue_size=1, latch=True)
    end = time.time() + 20
    while pub.get_num_connections() == 0 and time.time() < end:
        time.sleep(0.05)
    pub.publish(String(text))
    time.sleep(1.0)


def badimage(encoding: str, width: int, height: int) -> None:
    pub = rospy.Publisher("/camera/color/image_raw", Image, queue_size=1)
    rate = rospy.Rate(10)
    while not rospy.is_shutdown():
        msg = Image(height=height, width=width, encoding=encoding, step=width * 3, data=bytes(width * height * 3))
        msg.header.stamp = rospy.Time.now()
        pub.publish(msg)
        rate.sleep()


def _gripper_point() -> list[float]:
    """Where the sim's gripper point is, from its answer to an open (a no-op on an open gripper)."""
    rospy.wait_for_service("/gripper", 30)
    msg = rospy.ServiceProxy("/gripper", SetBool)(False).message
    return [float(x) for x in msg.split("(", 1)[1].split(")", 1)[0].split(",")]


def move(vz: float, seconds: float) -> None:
    pub = rospy.Publisher("/servo/command", TwistStamped, queue_size=1, tcp_nodelay=True)
    end = time.time() + 20
    while pub.get_num_connections() == 0 and time.time() < end:
        time.sleep(0.05)
    before = _gripper_point()
    t0 = time.time()
    msg = TwistStamped()
    while time.time() < t0 + seconds:
        msg.header.stamp = rospy.Time.now()
        msg.twist.linear.z = vz
        pub.publish(msg)
        time.sleep(1 / 30)
    msg.header.stamp = rospy.Time.now()
    msg.twist.linear.z = 0.0
    pub.publish(msg)
    commanded = vz * (msg.header.stamp.to_sec() - t0)
    after = _gripper_point()
    print(json.dumps({"before": before, "after": after, "commanded": commanded}), flush=True)


if __name__ == "__main__":
    what = sys.argv[1]
    rospy.init_node(f"probe_{what}", anonymous=True, disable_signals=False)
    if what == "record":
        record(sys.argv[2], "--joint" in sys.argv[3:], "--overlay" in sys.argv[3:])
    elif what == "task":
        task(sys.argv[2])
    elif what == "move":
        move(float(sys.argv[2]), float(sys.argv[3]))
    else:
        badimage(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
