"""ROS 1 message <-> numpy glue (rospy message classes; the field logic lives in `convert`)."""

from __future__ import annotations

import numpy as np
import rospy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from langservo.ros.convert import (
    ImageFields,
    compressed_from_rgb,
    fields_from_array,
    rgb_from_compressed,
    rgb_from_fields,
)


def fields(msg: Image) -> ImageFields:
    return ImageFields(int(msg.height), int(msg.width), str(msg.encoding), int(msg.is_bigendian), int(msg.step),
                       bytes(msg.data))


def rgb_of(msg: Image | CompressedImage, expected: tuple[int, int] | None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an Image (rgb8/bgr8) or CompressedImage; raises ImageFormatError."""
    if isinstance(msg, CompressedImage):
        from langservo.ros.convert import ImageFormatError

        rgb = rgb_from_compressed(msg.data, msg.format)
        if expected is not None and (rgb.shape[1], rgb.shape[0]) != tuple(expected):
            raise ImageFormatError(f"compressed camera image is {rgb.shape[1]}x{rgb.shape[0]} px, the node "
                                   f"expects {expected[0]}x{expected[1]}")
        return rgb
    return rgb_from_fields(fields(msg), expected)


def image_msg(array: np.ndarray, stamp: rospy.Time, frame_id: str, encoding: str | None = None) -> Image:
    f = fields_from_array(array, encoding)
    msg = Image(height=f.height, width=f.width, encoding=f.encoding, is_bigendian=f.is_bigendian, step=f.step,
                data=f.data)
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def compressed_msg(rgb: np.ndarray, stamp: rospy.Time, frame_id: str, fmt: str = "jpeg") -> CompressedImage:
    data, format_string = compressed_from_rgb(rgb, fmt)
    msg = CompressedImage(format=format_string, data=data)
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg


def twist_msg(v: np.ndarray, stamp: rospy.Time, frame_id: str) -> TwistStamped:
    msg = TwistStamped()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    (msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z,
     msg.twist.angular.x, msg.twist.angular.y, msg.twist.angular.z) = (float(x) for x in v)
    return msg


def twist_array(msg: TwistStamped) -> np.ndarray:
    t = msg.twist
    return np.array([t.linear.x, t.linear.y, t.linear.z, t.angular.x, t.angular.y, t.angular.z])


def array_msg(v: np.ndarray, label: str = "") -> Float64MultiArray:
    msg = Float64MultiArray(data=[float(x) for x in v])
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(v), stride=len(v))]
    return msg


def camera_info_msg(K: np.ndarray, width: int, height: int, stamp: rospy.Time, frame_id: str) -> CameraInfo:
    msg = CameraInfo(width=width, height=height, distortion_model="plumb_bob", D=[0.0] * 5)
    msg.K = [float(x) for x in K.reshape(-1)]
    msg.R = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    msg.P = [K[0, 0], 0.0, K[0, 2], 0.0, 0.0, K[1, 1], K[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    return msg
