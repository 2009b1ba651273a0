"""How far a place / pour lowers the held object along the aligned camera ray, from the depth image.

Only what a robot's camera gives is used: the depth image (m along the optical axis), the target's and
the carried object's saliency regions and the intrinsics. No world frame, no object model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Lowering:
    """`step`: m to move along the ray (direction with z = 1: the depth changes by `step`), >= 0;
    `surface`: the target depth the object's underside is lowered towards, from `pixels` depth pixels
    (0: none seen, `surface` is the fallback); `bottom`: the object's underside depth before the move,
    from `held_pixels` depth pixels of it (0: none, assumed 3 cm past the fingertips)."""

    step: float
    surface: float
    pixels: int
    bottom: float
    held_pixels: int

    def describe(self, pixel: tuple[float, float]) -> str:
        return (f"lowered {self.step:.3f} m along the ray through ({pixel[0]:.0f}, {pixel[1]:.0f}) px (target "
                f"{self.surface:.3f} m deep from {self.pixels} px, the object's underside {self.bottom:.3f} m "
                + (f"from {self.held_pixels} px)" if self.held_pixels else "assumed: no depth of it)"))


def seen_depths(depth: np.ndarray | None, region: np.ndarray | None) -> np.ndarray:
    """The valid depths (finite, > 0) under `region`; none without a depth image of the region's shape."""
    if depth is None or region is None or depth.shape != region.shape:
        return np.zeros(0)
    vals = depth[region]
    return vals[np.isfinite(vals) & (vals > 0)]


def region_radius(pixels: float, depth: float, focal_px: float) -> float:
    """The radius (m) of a disc of `pixels` px seen at `depth` m."""
    return math.sqrt(pixels / math.pi) * depth / focal_px


def lowering(depth: np.ndarray | None, target: np.ndarray | None, held: np.ndarray | None, focal_px: float,
             fingertips: float, clearance: float, fallback: float) -> Lowering:
    """Lower until the held object's underside is `clearance` m short of the target's median seen depth
    (into a container, past its rim: released low, the object falls little and lands where the ray
    points). `target`, `held`: (H, W) bool regions; `fingertips`: their depth (m), what lies within 5 cm
    of it is the hand and what it holds; `fallback`: the target's depth when none is seen."""
    # The target's map counts the carried object's pixels inside the target's outline as target
    # (occlusion filling): depths within reach of the fingers are the object in the hand, not the target.
    seen = target if held is None or target is None else target & ~held
    rim = seen_depths(depth, seen)
    rim = rim[rim > fingertips + 0.05]
    surface = float(np.median(rim)) if rim.size else fallback
    obj = seen_depths(depth, held)
    if obj.size:
        z = float(np.median(obj))
        bottom = z + region_radius(float(held.sum()), z, focal_px)
    else:
        bottom = fingertips + 0.03
    return Lowering(max(0.0, surface - bottom - clearance), surface, int(rim.size), bottom, int(obj.size))
