"""Amodal completion of a partly hidden round target: an ellipse through its visible outline.

In a place stage the carried object, held close to the eye-in-hand camera, hides most of the container
below it; what stays visible is often a sliver of the far rim. The sliver's centroid lies on that rim,
so servoing it under the carried object lands the object on the rim. The rim of a bowl, plate, cup or
bucket images as an ellipse: fitted to the outline points that are true object boundary (not the edge
of the occluder, not the image border), it gives the container's whole extent, and its centre.

The fit is kept only when it is consistent with the image: the ellipse may extend beyond the visible
region only where something hides it, and it must hold the visible region. A triangle, an L-shaped
region or a sliver too short to fix an ellipse fails these checks and gets no completion; a rectangle
passes (see ``AmodalConfig``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from langservo.geometry.gating import pixels_near


@dataclass(frozen=True)
class AmodalConfig:
    """The defaults are loose enough to let a segmenter's ragged rim through; they also pass an ellipse
    through a rectangle (corners ~94 % covered, ~11 % of the ellipse on background), whose hidden part
    then counts as a rounded rectangle's.

    min_points: boundary points (px) the fit needs; edge_px: outline points this close to the occluder
    or the image border are occlusion edges, not object boundary; max_unexplained: largest share of the
    ellipse that may lie on pixels neither visible target nor occluder; min_covered: smallest share of
    the visible region inside the ellipse; max_area_ratio: largest ellipse area / visible area."""

    min_points: int = 12
    edge_px: int = 3
    max_unexplained: float = 0.12
    min_covered: float = 0.9
    max_area_ratio: float = 8.0

    def __post_init__(self) -> None:
        if self.min_points < 5 or self.edge_px < 1:
            raise ValueError(f"min_points must be >= 5 and edge_px >= 1, got {self.min_points}, {self.edge_px}")
        if not (0 <= self.max_unexplained < 1 and 0 < self.min_covered <= 1 and self.max_area_ratio > 1):
            raise ValueError("need 0 <= max_unexplained < 1, 0 < min_covered <= 1 and max_area_ratio > 1")


def amodal_ellipse(visible: np.ndarray, occluder: np.ndarray, config: AmodalConfig = AmodalConfig()
                   ) -> np.ndarray | None:
    """The filled ellipse (H, W) bool through the true boundary of ``visible`` (H, W) bool, partly hidden
    by ``occluder`` (H, W) bool; None when the target does not touch the occluder or no consistent
    ellipse fits."""
    if visible.shape != occluder.shape or visible.ndim != 2:
        raise ValueError(f"visible and occluder must be (H, W) of one shape, got {visible.shape}, {occluder.shape}")
    visible, occluder = visible.astype(bool, copy=False), occluder.astype(bool, copy=False)
    h, w = visible.shape
    n_visible = int(visible.sum())
    if n_visible == 0 or not occluder.any():
        return None
    near_occluder = pixels_near(occluder, config.edge_px)
    contours, _ = cv2.findContours(visible.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return None
    points = np.concatenate([c.reshape(-1, 2) for c in contours])  # (N, 2) as (x, y)
    x, y = points[:, 0], points[:, 1]
    hidden_edge = near_occluder[y, x]
    if not hidden_edge.any():
        return None  # nothing hides it: the visible region is the whole target
    e = config.edge_px
    border = (x < e) | (y < e) | (x >= w - e) | (y >= h - e)
    keep = points[~hidden_edge & ~border]
    if len(keep) < config.min_points:
        return None
    (cx, cy), (a, b), angle = cv2.fitEllipse(keep.astype(np.float32))
    if not (np.isfinite([cx, cy, a, b, angle]).all() and a > 1 and b > 1):
        return None
    if np.pi * a * b / 4 > config.max_area_ratio * n_visible:
        return None
    ellipse = np.zeros((h, w), np.uint8)
    cv2.ellipse(ellipse, ((float(cx), float(cy)), (float(a), float(b)), float(angle)), 1, thickness=-1)
    inside = ellipse > 0
    n_inside = int(inside.sum())
    if n_inside == 0:
        return None
    if int((inside & visible).sum()) < config.min_covered * n_visible:
        return None
    if int((inside & ~visible & ~occluder).sum()) > config.max_unexplained * n_inside:
        return None
    return inside


def fill_occluded(target: np.ndarray, occluder: np.ndarray, threshold: float = 0.5,
                  amodal: AmodalConfig | None = None) -> np.ndarray:
    """The target's saliency with the occluder's pixels inside the target's convex hull set to 1, and,
    with `amodal`, inside the ellipse through the target's visible outline (`amodal_ellipse`).

    A carried object in front of the target hides its middle once they are aligned: the visible rest is
    a ring or a few slivers whose centroid jumps from frame to frame. Counting the hidden part inside
    the target's outline as target gives the centroid of the whole outline (amodal completion by the
    convex hull); when only the far rim shows, the ellipse through it restores the hidden near half.
    `target`: (H, W) float in [0, 1]; `occluder`: (H, W) bool. Returns a new float32 map (`target`
    itself when nothing is visible or nothing occludes).
    """
    visible = target >= threshold
    if not visible.any() or not occluder.any():
        return target
    points = cv2.findNonZero(visible.astype(np.uint8))
    hull = cv2.convexHull(points)
    inside = np.zeros(target.shape, np.uint8)
    cv2.fillConvexPoly(inside, hull, 1)
    out = np.array(target, dtype=np.float32, copy=True)
    out[(inside > 0) & occluder] = 1.0
    if amodal is not None:
        ellipse = amodal_ellipse(visible, occluder, amodal)
        if ellipse is not None:
            out[ellipse & occluder] = 1.0
    return out
