"""Keeping image features in view: which error rows are pixel coordinates, and where the image ends.

A servo on pixel errors knows nothing of the image border: the least-squares step may carry a feature
out of the image (then the target is lost, although the goal is in view). Given an `ImageWindow`, the
controller pushes features in a band along the border back inside (`border_push`), shortens steps whose
predicted pixels would cross the border (`inside_scale`), and can tell "left the view" from any other
lost frame (`outside`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from langservo.control.config import ViewKeeping


@dataclass(frozen=True)
class ImageWindow:
    """Error rows that are image coordinates: pixel_i = e_i + offset_i, inside [low_i, high_i].

    Rows that are not pixels (a sine, an angle) have offset NaN and are ignored.
    """

    offset: np.ndarray  # (M,)
    low: np.ndarray     # (M,)
    high: np.ndarray    # (M,)

    @classmethod
    def for_points(cls, goal_px: np.ndarray, width: float, height: float) -> "ImageWindow":
        """Errors (u1 - u1*, v1 - v1*, ...) of point features with goal pixels `goal_px` (2P,)."""
        goal = np.asarray(goal_px, dtype=float).reshape(-1)
        if goal.size % 2 or goal.size == 0 or width <= 0 or height <= 0:
            raise ValueError(f"goal_px needs (u, v) pairs and the image a positive size, got {goal.size} "
                             f"numbers and {width} x {height}")
        high = np.tile([float(width), float(height)], goal.size // 2)
        return cls(goal, np.zeros_like(goal), high)

    def check(self, size: int) -> "ImageWindow":
        for name in ("offset", "low", "high"):
            if np.asarray(getattr(self, name)).shape != (size,):
                raise ValueError(f"ImageWindow.{name} must have one entry per error row ({size})")
        return self

    def pixels(self, error: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pixel rows mask (M,), pixels of those rows)."""
        rows = np.isfinite(self.offset)
        return rows, error[rows] + self.offset[rows]


def border_push(error: np.ndarray, window: ImageWindow, keeping: ViewKeeping) -> np.ndarray:
    """The error the control law drives to zero: `error` plus, for a feature within `margin_px` of the
    border, `weight` times its depth into that band, signed so that removing it moves the feature in."""
    rows, px = window.pixels(error)
    low, high = window.low[rows] + keeping.margin_px, window.high[rows] - keeping.margin_px
    push = np.maximum(0.0, px - high) - np.maximum(0.0, low - px)
    out = error.copy()
    out[rows] += keeping.weight * push
    return out


def inside_scale(error: np.ndarray, change: np.ndarray, window: ImageWindow, keeping: ViewKeeping) -> float:
    """Largest c in [0, 1] such that the pixels of error + c * change stay `hard_margin_px` inside.

    Only features inside that bound now constrain the step (one already beyond it must be free to
    come back); the feasible set is an interval, so any shorter step stays inside too.
    """
    rows, px = window.pixels(error)
    d = change[rows]
    low, high = window.low[rows] + keeping.hard_margin_px, window.high[rows] - keeping.hard_margin_px
    scale = 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        up = (px <= high) & (px + d > high)
        down = (px >= low) & (px + d < low)
        if np.any(up):
            scale = min(scale, float(np.min((high - px)[up] / d[up])))
        if np.any(down):
            scale = min(scale, float(np.min((low - px)[down] / d[down])))
    return max(0.0, scale)


def outside(error: np.ndarray, window: ImageWindow, margin: float = 0.0) -> bool:
    """True when some feature pixel of `error` lies outside the image shrunk by `margin` px."""
    rows, px = window.pixels(error)
    return bool(np.any((px < window.low[rows] + margin) | (px > window.high[rows] - margin)))
