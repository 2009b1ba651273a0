"""Test helper run as its own process (rospy allows one node per process): records topics to JSON lines,
publishes a task, or publishes malformed camera images. Used by tests/test_ros_live.py only.

    python tests/ros_probe.py record OUT.jsonl          # commands, results, progress, joints, ground truth
    python tests/ros_probe.py task "put the strawberry in the bowl"
    python tests/ros_probe.py badimage ENCODING WIDTH HEIGHT   # 10 Hz until killed
"""

from __future__ import annotations

import json
import sys
import time

import rospy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String

TOPICS = {
    "/servo/command": TwistStamped,
    "/langservo/result": String,
    "/langservo/progress": String,
    "/langservo_sim/test/ground_truth": String,
    "/joint_states": JointState,
    "/camera/color/camera_info": CameraInfo,  # one per camera frame the sim publishes
}


def _summary(msg) -> dict:
    if isinstance(msg, TwistStamped):
        t = msg.twist
        return {"stamp": msg.header.stamp.to_sec(),
                "v": [t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z]}
    if isinstance(msg, CameraInfo):
        return {"stamp": msg.header.stamp.to_sec()}
    if isinstance(msg, JointState):
        return {"stamp": msg.header.stamp.to_sec(), "q": list(msg.position)}
    return {"data": msg.data}


def record(path: str) -> None:
    out = open(path, "a", buffering=1)

    def cb(msg, topic):
        out.write(json.dumps({"topic": topic, "t": time.time(), **_summary(msg)}) + "\n")

    for topic, kind in TOPICS.items():
        rospy.Subscriber(topic, kind, cb, callback_args=topic, queue_size=100, tcp_nodelay=True)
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


if __name__ == "__main__":
    what = sys.argv[1]
    rospy.init_node(f"probe_{what}", anonymous=True, disable_signals=False)
    if what == "record":
        record(sys.argv[2])
    elif what == "task":
        task(sys.argv[2])
    else:
        badimage(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
