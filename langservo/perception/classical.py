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
class Track:
    """One region followed by KLT: the region on the frame it was seeded on, warped by the similarity
    transform from that frame's features to their tracked positions."""

    mask0: np.ndarray  # (H, W) region on the seed frame: uint8 0/1 (warped nearest) or float32 map (bilinear)
    points0: np.ndarray  # (N, 2) float32 features on the seed frame
    points: np.ndarray  # (N, 2) float32 current positions of the same features
    alive: np.ndarray  # (N,) bool
    lost: bool = False
    moved: bool = False  # advanced past its seed frame (until then it renders mask0 as it is)


def gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 grey version of an (H, W, 3) RGB frame, as KLT tracks it."""
    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)


def seed_track(region: np.ndarray, gray_frame: np.ndarray, config: TrackingConfig,
               where: np.ndarray | None = None) -> Track:
    """A track of `region` (uint8 0/1 mask or float32 map) with corners found inside `where` (bool; None:
    the region's non-zero pixels) on `gray_frame`; lost at once when fewer than `min_points` are found."""
    where = region > 0 if where is None else where
    corners = None
    if where.any():
        corners = cv2.goodFeaturesToTrack(gray_frame, config.max_corners, config.quality_level, config.min_distance,
                                          mask=where.astype(np.uint8) * 255)
    points = np.zeros((0, 2), np.float32) if corners is None else corners.reshape(-1, 2).astype(np.float32)
    track = Track(region, points.copy(), points.copy(), np.ones(len(points), bool))
    track.lost = len(points) < config.min_points
    return track


def advance_track(track: Track, prev: np.ndarray, gray_frame: np.ndarray, config: TrackingConfig) -> None:
    """Move `track`'s features from grey frame `prev` to `gray_frame` (forward-backward checked)."""
    cfg = config
    track.moved = True
    idx = np.flatnonzero(track.alive)
    if len(idx) < cfg.min_points:
        track.lost = True
        return
    lk = dict(winSize=(cfg.window, cfg.window), maxLevel=cfg.pyramid_levels)
    p0 = track.points[idx].reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, gray_frame, p0, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(gray_frame, prev, p1, None, **lk)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    h, w = gray_frame.shape
    p1 = p1.reshape(-1, 2)
    inside = (p1[:, 0] >= 0) & (p1[:, 0] < w) & (p1[:, 1] >= 0) & (p1[:, 1] < h)
    good = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.forward_backward_px) & inside
    track.points[idx] = p1
    track.alive[idx] = good
    track.lost = int(track.alive.sum()) < cfg.min_points


def render_track(track: Track, shape: tuple[int, int], config: TrackingConfig) -> np.ndarray:
    """The tracked region on the current frame, (H, W) float32 (zeros when lost)."""
    if track.lost:
        return np.zeros(shape, np.float32)
    if not track.moved:
        return track.mask0.astype(np.float32)
    alive = track.alive
    transform, inliers = cv2.estimateAffinePartial2D(
        track.points0[alive], track.points[alive], method=cv2.RANSAC, ransacReprojThreshold=config.ransac_px,
    )
    if transform is None or int(inliers.sum()) < config.min_points:
        track.lost = True
        return np.zeros(shape, np.float32)
    flags = cv2.INTER_NEAREST if track.mask0.dtype == np.uint8 else cv2.INTER_LINEAR
    warped = cv2.warpAffine(track.mask0, transform, (shape[1], shape[0]), flags=flags)
    return warped.astype(np.float32)


@dataclass
class TrackingPerception:
    """KLT tracking of regions annotated on the first frame.

    Args:
        annotate: phrase -> (H, W) bool mask on the first frame (the "user's annotation").
    """

    annotate: MaskLookup
    config: TrackingConfig = field(default_factory=TrackingConfig)
    name: str = field(default="classical", init=False)
    _tracks: dict[str, Track] = field(default_factory=dict, init=False, repr=False)
    _prev_gray: np.ndarray | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        self._tracks.clear()
        self._prev_gray = None

    def _start(self, phrase: str, gray_frame: np.ndarray) -> Track:
        mask = np.asarray(self.annotate(phrase), dtype=bool)
        if mask.shape != gray_frame.shape:
            raise ValueError(f"annotation for {phrase!r} has shape {mask.shape}, image is {gray_frame.shape}")
        return seed_track(mask.astype(np.uint8), gray_frame, self.config)

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        frame = gray(image)
        prev = self._prev_gray
        for phrase in prompts:
            if phrase not in self._tracks:
                self._tracks[phrase] = self._start(phrase, frame)
            elif prev is not None:
                advance_track(self._tracks[phrase], prev, frame, self.config)
        self._prev_gray = frame
        return np.stack([render_track(self._tracks[p], frame.shape, self.config) for p in prompts])
