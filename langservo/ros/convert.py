"""sensor_msgs/Image <-> numpy, without cv_bridge (ROS-agnostic: works on the message's fields).

cv_bridge pulls in the system's OpenCV and numpy builds; the few encodings the node needs are
simple to convert by hand, honouring `step` (row padding) and `is_bigendian`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

COLOR_ENCODINGS = ("rgb8", "bgr8")


class ImageFormatError(ValueError):
    """An image message the node cannot use (encoding, size, or data length wrong)."""


@dataclass(frozen=True)
class ImageFields:
    """The fields of a sensor_msgs/Image."""

    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: bytes


_CHANNELS = {"rgb8": (3, np.uint8), "bgr8": (3, np.uint8), "mono8": (1, np.uint8), "32FC1": (1, np.float32)}


def _array(f: ImageFields) -> np.ndarray:
    if f.encoding not in _CHANNELS:
        raise ImageFormatError(f"unsupported image encoding {f.encoding!r}; use one of {', '.join(_CHANNELS)}")
    channels, dtype = _CHANNELS[f.encoding]
    item = np.dtype(dtype).itemsize
    row = f.width * channels * item
    if f.height < 1 or f.width < 1:
        raise ImageFormatError(f"image has no pixels ({f.width}x{f.height})")
    if f.step < row:
        raise ImageFormatError(f"image step {f.step} is shorter than a {f.width}-px {f.encoding} row ({row} bytes)")
    if len(f.data) < f.step * f.height:
        raise ImageFormatError(f"image data has {len(f.data)} bytes, {f.height} rows of step {f.step} need "
                               f"{f.step * f.height}")
    raw = np.frombuffer(f.data, dtype=np.uint8, count=f.step * f.height).reshape(f.height, f.step)[:, :row]
    dt = np.dtype(dtype).newbyteorder(">" if f.is_bigendian else "<") if item > 1 else np.dtype(dtype)
    arr = np.ascontiguousarray(raw).view(dt).reshape(f.height, f.width, channels)
    return arr.astype(dtype, copy=False)


def rgb_from_fields(f: ImageFields, expected: tuple[int, int] | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an rgb8/bgr8 image; `expected` (width, height) px, None: any size."""
    if f.encoding not in COLOR_ENCODINGS:
        raise ImageFormatError(f"camera image encoding {f.encoding!r} is not a colour encoding the node takes "
                               f"({', '.join(COLOR_ENCODINGS)}); set the camera driver to rgb8 or bgr8")
    if expected is not None and (f.width, f.height) != tuple(expected):
        raise ImageFormatError(f"camera image is {f.width}x{f.height} px, the node expects {expected[0]}x{expected[1]} "
                               "(parameter ~image_width/~image_height; 0 takes the first frame's size)")
    arr = _array(f)
    return np.ascontiguousarray(arr[:, :, ::-1] if f.encoding == "bgr8" else arr)


def depth_from_fields(f: ImageFields) -> np.ndarray:
    """(H, W) float32 metres of a 32FC1 depth image (16UC1 millimetres also accepted)."""
    if f.encoding == "16UC1":
        raw = np.frombuffer(f.data, dtype=np.dtype("u2").newbyteorder(">" if f.is_bigendian else "<"),
                            count=(f.step // 2) * f.height).reshape(f.height, f.step // 2)[:, :f.width]
        return (raw.astype(np.float32) / 1000.0)
    if f.encoding != "32FC1":
        raise ImageFormatError(f"depth image encoding {f.encoding!r}; use 32FC1 (m) or 16UC1 (mm)")
    return _array(f)[:, :, 0]


def mono_from_fields(f: ImageFields) -> np.ndarray:
    """(H, W) uint8 of a mono8 image (label masks)."""
    if f.encoding != "mono8":
        raise ImageFormatError(f"mask image encoding {f.encoding!r}; use mono8")
    return _array(f)[:, :, 0]


def fields_from_array(image: np.ndarray, encoding: str | None = None) -> ImageFields:
    """Image fields of (H, W, 3) uint8 RGB ("rgb8"), (H, W) uint8 ("mono8") or (H, W) float32 ("32FC1")."""
    arr = np.ascontiguousarray(image)
    if encoding is None:
        encoding = "rgb8" if arr.ndim == 3 else ("32FC1" if arr.dtype == np.float32 else "mono8")
    channels, dtype = _CHANNELS[encoding]
    if encoding == "bgr8":
        arr = np.ascontiguousarray(arr[:, :, ::-1])
    arr = arr.astype(np.dtype(dtype).newbyteorder("<"), copy=False)
    h, w = arr.shape[:2]
    return ImageFields(h, w, encoding, 0, w * channels * arr.dtype.itemsize, arr.tobytes())


COMPRESSED_FORMATS = ("jpeg", "png")


def compressed_from_rgb(rgb: np.ndarray, fmt: str = "jpeg") -> tuple[bytes, str]:
    """(data, format string) of a sensor_msgs/CompressedImage holding (H, W, 3) uint8 RGB, the way
    image_transport's compressed plugin writes them ("rgb8; jpeg compressed bgr8")."""
    import cv2

    if fmt not in COMPRESSED_FORMATS:
        raise ValueError(f"compressed format must be one of {COMPRESSED_FORMATS}, got {fmt!r}")
    ok, buf = cv2.imencode("." + ("jpg" if fmt == "jpeg" else fmt), np.ascontiguousarray(rgb[:, :, ::-1]))
    if not ok:
        raise ImageFormatError(f"image of shape {rgb.shape} does not encode as {fmt}")
    return buf.tobytes(), f"rgb8; {fmt} compressed bgr8"


def rgb_from_compressed(data: bytes, fmt: str = "") -> np.ndarray:
    """(H, W, 3) uint8 RGB of a sensor_msgs/CompressedImage's JPEG/PNG bytes."""
    import cv2

    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if bgr is None:
        raise ImageFormatError(f"compressed image ({fmt or 'unknown format'}, {buf.size} bytes) does not decode")
    return np.ascontiguousarray(bgr[:, :, ::-1])
