"""Keep the named side of a two-region saliency map: "the left closet handle" -> the left blob.

The built-in compact model marks both handles of a double closet for "the left closet handle" and for
"the right closet handle" alike: its masked fusion lets no image token see another, so "left of the other
one" can only come from the convolutional decoder, which is too small to learn it (on its test split the
mask for the left handle overlaps the right handle as much as the left). When a phrase names one side and
the above-threshold map falls into two or more regions (each at least a tenth of the largest: a handle half
hidden under the fingers is still one), this keeps the region furthest to that side of the image and zeroes
the others. A map with one region (one handle in view, or the model got it right) is returned unchanged,
so the filter costs a model that does tell sides apart nothing.

Sides are the image's: the eye-in-hand camera looks at the scene from the front, as a person standing
there would, and the simulator names the closet's doors that way.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from langservo.geometry.gating import pixels_near

_SIDE = re.compile(r"\b(left|right)\b")


def named_side(phrase: str) -> str | None:
    """"left" or "right" when `phrase` names exactly one of them as a word, else None."""
    sides = set(_SIDE.findall(phrase.lower()))
    return sides.pop() if len(sides) == 1 else None


@dataclass(frozen=True)
class SideFilterConfig:
    """threshold: pixels with S >= threshold form the regions (the feature extractor's threshold);
    min_share: a region counts as a candidate when its area is at least this share of the largest
    region's (smaller specks are left alone, not chosen); margin_px: the kept region grows by this many
    px so that its soft edge below the threshold survives."""

    threshold: float = 0.5
    min_share: float = 0.1
    margin_px: int = 3

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f"SideFilterConfig.threshold must be in (0, 1], got {self.threshold}")
        if not 0.0 < self.min_share <= 1.0:
            raise ValueError(f"SideFilterConfig.min_share must be in (0, 1], got {self.min_share}")
        if self.margin_px < 0:
            raise ValueError(f"SideFilterConfig.margin_px must be >= 0, got {self.margin_px}")


def keep_side(S: np.ndarray, side: str, config: SideFilterConfig = SideFilterConfig()) -> np.ndarray:
    """`S` with every candidate region but the one furthest to `side` set to 0.

    Args:
        S: (H, W) float saliency in [0, 1].
        side: "left" (smallest centroid u) or "right" (largest).

    Returns:
        (H, W) float32; `S` itself (unchanged) when fewer than two candidate regions exist.
    """
    if side not in ("left", "right"):
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    above = (S >= config.threshold).astype(np.uint8)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(above, connectivity=8)
    if n < 3:  # background + at most one region
        return S
    areas = stats[1:, cv2.CC_STAT_AREA]
    candidates = [i + 1 for i in np.flatnonzero(areas >= config.min_share * areas.max())]
    if len(candidates) < 2:
        return S
    xs = centroids[candidates, 0]
    chosen = candidates[int(np.argmin(xs) if side == "left" else np.argmax(xs))]
    keep = pixels_near(labels == chosen, config.margin_px)
    # Other regions' soft edges inside the margin stay; their above-threshold cores do not.
    keep &= ~((labels != chosen) & (labels != 0))
    return np.where(keep, S, 0.0).astype(np.float32)
