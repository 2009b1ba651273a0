"""Reading images and masks with clear errors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def _imread(path: str | Path, flags: int, what: str) -> np.ndarray:
    """cv2.imread with clear errors for a missing file and an undecodable one."""
    from langservo.imagefile import check_image_header

    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{what} not found: {p}")
    check_image_header(p)  # the pixel-count limit, before decoding
    img = cv2.imread(str(p), flags)
    if img is None:
        raise ValueError(f"cannot decode {what} {p} (corrupt or not an image)")
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """(H, W, 3) uint8 RGB; greyscale and RGBA are converted. Raises FileNotFoundError / ValueError."""
    return cv2.cvtColor(_imread(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_mask(path: str | Path, threshold: int = 127) -> np.ndarray:
    """(H, W) bool from a greyscale (or colour) PNG: pixels above ``threshold`` are foreground."""
    return _imread(path, cv2.IMREAD_GRAYSCALE, "mask") > threshold


def write_png(path: str | Path, array: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3 RGB) uint8 array as PNG, atomically."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    arr = array if array.ndim == 2 else cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError(f"cannot encode {p}")
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(p)
