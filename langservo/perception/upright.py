"""Show the segmentation model the camera frame the right way up, by whole quarter turns.

An eye-in-hand camera rolls with the wrist: to grasp the drawer's horizontal handle the fingers close
vertically, so the camera sees the closet turned by 90 degrees. The built-in compact model then takes the
(now horizontal-looking) door handles for "the drawer handle"; shown the frame upright, it finds the
drawer handle. CLIP itself learned from mostly upright photographs, so the paper's backbone likely prefers
them as well.

The arm knows which way is up in its camera image from its joint angles and the camera's mounting (no
calibration of intrinsics or hand-eye translation is needed: only the rough mount rotation). An
environment that knows it offers ``image_up() -> (u, v)``: the world's up direction projected into the
image (u to the right, v down; length = sine of the angle between the optical axis and the vertical).
Whole quarter turns lose nothing: no pixel is resampled, and the maps are turned back exactly. Cameras
looking almost straight down (short ``image_up``) are left as they are: there is no up in a top view.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# The world's up direction in image coordinates (u right, v down), or None when unknown.
ImageUp = Callable[[], "tuple[float, float] | None"]


@dataclass(frozen=True)
class UprightConfig:
    """min_tilt: act only when ``|image_up|`` (the sine of the optical axis' angle from the vertical) is at
    least this (0.5: the camera looks at least 30 degrees away from straight down or up);
    hysteresis_deg: keep the current quarter turn until up is this much beyond the 45-degree boundary to the
    next one, so that a wrist rotation near a diagonal does not make the model's view flip back and forth."""

    min_tilt: float = 0.5
    hysteresis_deg: float = 10.0

    def __post_init__(self) -> None:
        if not 0.0 < self.min_tilt <= 1.0:
            raise ValueError(f"min_tilt must be in (0, 1], got {self.min_tilt}")
        if not 0.0 <= self.hysteresis_deg < 45.0:
            raise ValueError(f"hysteresis_deg must be in [0, 45), got {self.hysteresis_deg}")


def up_angle_deg(up: tuple[float, float]) -> float:
    """Clockwise angle (deg, [0, 360)) from the image's up (-v) to ``up`` = (u, v)."""
    u, v = float(up[0]), float(up[1])
    return math.degrees(math.atan2(u, -v)) % 360.0


def quarter_turns(up: tuple[float, float] | None, config: UprightConfig = UprightConfig(),
                  current: int = 0) -> int:
    """How many counter-clockwise quarter turns (``np.rot90``'s k, 0..3) bring ``up`` nearest the image's up.

    ``current``: the turn in use, kept while ``up`` is within 45 + hysteresis degrees of it. None or a short
    ``up`` (a camera looking nearly straight down) gives 0."""
    if up is None or math.hypot(float(up[0]), float(up[1])) < config.min_tilt:
        return 0
    angle = up_angle_deg(up)
    # np.rot90 by k turns the image k x 90 degrees counter-clockwise, which brings a direction at k x 90
    # degrees clockwise from the top to the top.
    off = (angle - 90.0 * current + 180.0) % 360.0 - 180.0
    if abs(off) <= 45.0 + config.hysteresis_deg:
        return current % 4
    return int(round(angle / 90.0)) % 4


def turn_image(image: np.ndarray, k: int) -> np.ndarray:
    """(H, W, C) image turned k quarter turns counter-clockwise (contiguous, as the predictor expects)."""
    return image if k % 4 == 0 else np.ascontiguousarray(np.rot90(image, k, axes=(0, 1)))


def unturn_maps(maps: np.ndarray, k: int) -> np.ndarray:
    """(K, H', W') maps computed on a `turn_image(image, k)` back in the original image's frame."""
    return maps if k % 4 == 0 else np.ascontiguousarray(np.rot90(maps, -k, axes=(1, 2)))
