"""Keep a target's region consistent from frame to frame (gating of connected components).

A learned segmenter marks more than the target now and then: a blob on a similar-looking object, a
sliver on the gripper. The paper's features take the whole salient region, so such a blob pulls the
centroid and the principal line away from the target, and when the real target is hidden (behind the
carried object in a place stage) the blob becomes "the target". Gating keeps only the connected
components of the thresholded map that lie within ``gate_px`` of the region kept in the previous
frame; on the first frame (or after the target was lost) it keeps the component of largest saliency
mass and whatever lies within ``gate_px`` of it, so an object split in two by an occluder stays whole.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from langservo.pixels import REFERENCE_WIDTH, at_width


@dataclass(frozen=True)
class GateConfig:
    """gate_px: how far (px at `reference_width`) a component may lie from the previous region and
    still belong to the target (objects move a few px per control step); reference_width: image
    width (px) that gate_px is given at; it scales with the image width."""

    gate_px: float = 16.0
    reference_width: int = REFERENCE_WIDTH

    def __post_init__(self) -> None:
        if not self.gate_px > 0 or self.reference_width < 1:
            raise ValueError(f"gate_px must be > 0 and reference_width >= 1, got {self.gate_px}, "
                             f"{self.reference_width}")

    def radius(self, width: int) -> int:
        return max(1, int(round(at_width(self.gate_px, width, self.reference_width))))


def pixels_near(mask: np.ndarray, radius: int) -> np.ndarray:
    """(H, W) bool: the pixels within `radius` px of `mask` (any dtype, nonzero = in), the mask included.

    A disc, not a square: "within r px" then means the same in every direction, wherever it is asked
    (gating, occluder contact, occluder edges)."""
    k = 2 * radius + 1
    return cv2.dilate((mask != 0).astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0


def touching(region: np.ndarray, occluders: Sequence[np.ndarray], gap_px: int) -> bool:
    """Does the (H, W) bool `region` come within `gap_px` px of any of the (H, W) bool `occluders`?
    (A target touching what stands in front of it may be hidden behind it, not gone.)"""
    if not occluders:
        return False
    front = np.logical_or.reduce(list(occluders))
    return bool((pixels_near(front, gap_px) & region).any())


def gate_region(S: np.ndarray, threshold: float, previous: np.ndarray | None,
                config: GateConfig = GateConfig()) -> tuple[np.ndarray, np.ndarray]:
    """The saliency map with everything outside the target's gated region set to 0.

    Args:
        S: (H, W) float saliency in [0, 1].
        threshold: pixels with S >= threshold form the region (as in `saliency_features`).
        previous: (H, W) bool region kept in the previous frame, or None (first frame / lost).
        config: the gate size.

    Returns:
        (gated map (H, W) float32, kept region (H, W) bool). The region is empty when nothing
        reaches the threshold, or when nothing lies near the previous region (the target left the
        view or is hidden: the caller sees a lost target rather than a jump to something else).
    """
    arr = np.asarray(S, dtype=np.float32)
    if arr.ndim != 2:
        raise ValueError(f"saliency map must be 2-D (H, W), got shape {arr.shape}")
    if previous is not None and previous.shape != arr.shape:
        raise ValueError(f"previous region has shape {previous.shape}, the map {arr.shape}")
    above = arr >= threshold
    empty = np.zeros(arr.shape, bool)
    if not above.any():
        return np.zeros_like(arr), empty
    count, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=8)
    radius = config.radius(arr.shape[1])
    if previous is not None and previous.any():
        seed = previous
    else:
        mass = np.bincount(labels.ravel(), weights=np.where(above, arr, 0.0).ravel(), minlength=count)
        mass[0] = 0.0
        seed = labels == int(np.argmax(mass))
    near = pixels_near(seed, radius)
    keep = np.unique(labels[near & above])
    keep = keep[keep > 0]
    if keep.size == 0:
        return np.zeros_like(arr), empty
    region = np.isin(labels, keep)
    return np.where(region, arr, 0.0).astype(np.float32), region
