"""The paper's classical comparison: annotate once, then track (Vita-style interface).

On the first frame each prompt's region is annotated (here from a ground-truth mask, standing in
for a user's clicks); afterwards corner features inside it are tracked with pyramidal
Lucas-Kanade optical flow, a similarity transform is fitted from the first frame's features to
the tracked ones, and the annotated region is warped by it. There is no re-detection: when too
many features are lost (occlusion by the gripper, leaving the view, low texture such as glass)
the region is lost for the rest of the attempt, as the paper reports for this interface.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from langservo.perception.base import MaskLookup, check_prompts


@dataclass(frozen=True)
class TrackingConfig:
    """KLT tracking parameters (pixels unless stated)."""

    max_corners: int = 80
    quality_level: float = 0.01
    min_distance: float = 3.0
    min_points: int = 6  # fewer tracked features than this: the region is lost
    window: int = 15
    pyramid_levels: int = 3
    forward_backward_px: float = 1.5  # max forward-backward disagreement of a kept feature
    ransac_px: float = 3.0


@dataclass
class _Track:
    mask0: np.ndarray  # (H, W) uint8 annotated region on the first frame
    points0: np.ndarray  # (N, 2) float32 features on the first frame
    points: np.ndarray  # (N, 2) float32 current positions of the same features
    alive: np.ndarray  # (N,) bool
    lost: bool = False


def _gray(image: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


@dataclass
class TrackingPerception:
    """KLT tracking of regions annotated on the first frame.

    Args:
        annotate: phrase -> (H, W) bool mask on the first frame (the "user's annotation").
    """

    annotate: MaskLookup
    config: TrackingConfig = field(default_factory=TrackingConfig)
    name: str = field(default="classical", init=False)
    _tracks: dict[str, _Track] = field(default_factory=dict, init=False, repr=False)
    _prev_gray: np.ndarray | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        self._tracks.clear()
        self._prev_gray = None

    def _start(self, phrase: str, gray: np.ndarray) -> _Track:
        mask = np.asarray(self.annotate(phrase), dtype=bool)
        if mask.shape != gray.shape:
            raise ValueError(f"annotation for {phrase!r} has shape {mask.shape}, image is {gray.shape}")
        mask_u8 = mask.astype(np.uint8)
        cfg = self.config
        corners = None
        if mask.any():
            corners = cv2.goodFeaturesToTrack(
                gray, cfg.max_corners, cfg.quality_level, cfg.min_distance, mask=mask_u8 * 255
            )
        points = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2).astype(np.float32)
        track = _Track(mask_u8, points.copy(), points.copy(), np.ones(len(points), bool))
        track.lost = len(points) < cfg.min_points
        return track

    def _advance(self, track: _Track, prev: np.ndarray, gray: np.ndarray) -> None:
        cfg = self.config
        idx = np.flatnonzero(track.alive)
        if len(idx) < cfg.min_points:
            track.lost = True
            return
        lk = dict(winSize=(cfg.window, cfg.window), maxLevel=cfg.pyramid_levels)
        p0 = track.points[idx].reshape(-1, 1, 2)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, gray, p0, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev, p1, None, **lk)
        fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
        h, w = gray.shape
        p1 = p1.reshape(-1, 2)
        inside = (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
        good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.forward_backward_px) & inside
        track.points[idx] = p1
        track.alive[idx] = good
        track.lost = int(track.alive.sum()) < cfg.min_points

    def _render(self, track: _Track, shape: tuple[int, int]) -> np.ndarray:
        if track.lost:
            return np.zeros(shape, np.float32)
        alive = track.alive
        transform, inliers = cv2.estimateAffinePartial2D(
            track.points0[alive], track.points[alive], method=cv2.RANSAC,
            ransacReprojThreshold=self.config.ransac_px,
        )
        if transform is None or int(inliers.sum()) < self.config.min_points:
            track.lost = True
            return np.zeros(shape, np.float32)
        warped = cv2.warpAffine(track.mask0, transform, (shape[1], shape[0]), flags=cv2.INTER_NEAREST)
        return warped.astype(np.float32)

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        gray = _gray(image)
        prev = self._prev_gray
        for phrase in prompts:
            if phrase not in self._tracks:
                self._tracks[phrase] = self._start(phrase, gray)
            elif prev is not None:
                self._advance(self._tracks[phrase], prev, gray)
        self._prev_gray = gray
        return np.stack([self._render(self._tracks[p], gray.shape) for p in prompts])
