"""Points and lines from saliency maps (PCA), and the gripper's heuristic features.

Paper, "Attention Interaction": PCA over the saliency map S_fuse gives the target point f2 (for
p2p) and the line f34 (for p2l, l2l, par); the gripper side uses a static point f1 = (W/2, 4H/5)
and the vertical line through the image centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from langservo.geometry.homogeneous import direction_angle, homogeneous, line_from_point_direction

# Second moment of a unit pixel about its centre, per axis: treating pixels as unit squares
# rather than points keeps one-pixel-wide regions (and single pixels) well defined.
_PIXEL_VARIANCE = 1.0 / 12.0


@dataclass(frozen=True, eq=False)
class SaliencyFeatures:
    """Point and line features of one region, in pixels (u right, v down).

    Attributes:
        point: (2,) centroid (u, v) px.
        line: (3,) directed line (a, b, c) through `point` along the major axis, a^2 + b^2 = 1.
        angle: direction of `line`, atan2(dv, du) in (-pi, pi] rad, image coordinates.
        endpoints: (2, 2) two points on `line`, rows (u, v); the line runs from row 0 to row 1.
        elongation: major / minor eigenvalue of the region's covariance (>= 1; inf for a line).
        area: thresholded region size in px (0 for heuristic features).
        confidence: in [0, 1]; see `saliency_features`.
        lost: True when no usable region was found; then the arrays are NaN.
        reason: why the target is lost ("" otherwise).
        eigenvalues: (2,) covariance eigenvalues (major, minor) in px^2.
    """

    point: np.ndarray
    line: np.ndarray
    angle: float
    endpoints: np.ndarray
    elongation: float
    area: float
    confidence: float
    lost: bool = False
    reason: str = ""
    eigenvalues: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    def __post_init__(self) -> None:
        # Read-only float64 copies: features are shared (e.g. the carried object's, fixed for a
        # whole servo run), so nobody may change them in place.
        for name, shape in (("point", (2,)), ("line", (3,)), ("endpoints", (2, 2)), ("eigenvalues", (2,))):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(f"SaliencyFeatures.{name} must have shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def to_dict(self) -> dict:
        """JSON-friendly dict (lists and floats; NaN stays NaN) for logs."""
        return {
            "point": self.point.tolist(),
            "line": self.line.tolist(),
            "angle": self.angle,
            "endpoints": self.endpoints.tolist(),
            "elongation": self.elongation,
            "area": self.area,
            "confidence": self.confidence,
            "lost": self.lost,
            "reason": self.reason,
            "eigenvalues": self.eigenvalues.tolist(),
        }

    @property
    def homogeneous_point(self) -> np.ndarray:
        """(u, v, 1) of `point`."""
        return np.array([self.point[0], self.point[1], 1.0])

    @property
    def direction(self) -> np.ndarray:
        """Unit direction (du, dv) of `line`."""
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    @classmethod
    def lost_result(cls, reason: str) -> "SaliencyFeatures":
        """A "target lost" result: NaN geometry, zero area and confidence."""
        nan2 = np.full(2, np.nan)
        return cls(
            point=nan2.copy(),
            line=np.full(3, np.nan),
            angle=float("nan"),
            endpoints=np.full((2, 2), np.nan),
            elongation=float("nan"),
            area=0.0,
            confidence=0.0,
            lost=True,
            reason=reason,
            eigenvalues=nan2.copy(),
        )


def _canonical_direction(d: np.ndarray) -> np.ndarray:
    """Pick one of +-d: pointing right, or up (dv < 0) when vertical. Angle then lies in [-pi/2, pi/2)."""
    if d[0] < -1e-12 or (abs(d[0]) <= 1e-12 and d[1] > 0):
        return -d
    return d


def saliency_features(
    S: np.ndarray,
    threshold: float = 0.5,
    previous: SaliencyFeatures | None = None,
    largest_component: bool = False,
    *,
    endpoint_sigmas: float = 2.0,
    min_area: int = 1,
) -> SaliencyFeatures:
    """Centroid and principal line of the salient region of a map.

    Args:
        S: (H, W) float saliency map, values in [0, 1].
        threshold: pixels with S >= threshold form the region.
        previous: features of the same target in the previous frame; the line direction is flipped
            if needed to agree with it (|angle change| <= 90 deg), so it never jumps by 180 deg.
            Without it (or if it is lost) the direction points right, or up when vertical.
        largest_component: keep only the largest 8-connected component (by area).
        endpoint_sigmas: endpoints lie this many standard deviations along the major axis from
            the centroid (2 sigma reaches the tips of an ellipse).
        min_area: regions smaller than this (px) count as lost.

    Returns:
        `SaliencyFeatures`. The point is the saliency-weighted centroid of the region; the line
        passes through it along the covariance's major eigenvector. `confidence` is the mean
        saliency inside the kept region times the share of the above-threshold saliency mass
        that the kept region holds (lower when the map is faint or split into blobs).
        An empty, all-below-threshold or non-finite map gives a lost result (``lost=True``).

    Raises:
        ValueError: `S` is not 2-D, or `threshold` is not finite (programming errors, not a lost target).
    """
    arr = np.asarray(S)
    if arr.ndim != 2:
        raise ValueError(f"saliency map must be 2-D (H, W), got shape {arr.shape}; pass one map per prompt")
    if not math.isfinite(threshold):
        raise ValueError(f"threshold must be finite, got {threshold}")
    if arr.size == 0:
        return SaliencyFeatures.lost_result("empty saliency map")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        return SaliencyFeatures.lost_result("saliency map has non-finite values")
    above = arr >= threshold
    if not above.any():
        return SaliencyFeatures.lost_result(f"no pixel reaches threshold {threshold}")
    region = above
    if largest_component:
        count, labels, stats, _ = cv2.connectedComponentsWithStats(above.astype(np.uint8), connectivity=8)
        # label 0 is the background; there is at least one component because `above` is non-empty
        biggest = 1 + int(np.argmax(stats[1:count, cv2.CC_STAT_AREA]))
        region = labels == biggest
    area = int(region.sum())
    if area < min_area:
        return SaliencyFeatures.lost_result(f"region of {area} px is below min_area={min_area}")

    vs, us = np.nonzero(region)
    # Weights of at least a tiny positive value so that threshold=0 on a zero map still works.
    weights = np.maximum(arr[vs, us], 1e-12)
    mass = weights.sum()
    u0 = float((weights * us).sum() / mass)
    v0 = float((weights * vs).sum() / mass)
    du = us - u0
    dv = vs - v0
    cov = np.array(
        [
            [(weights * du * du).sum() / mass + _PIXEL_VARIANCE, (weights * du * dv).sum() / mass],
            [(weights * du * dv).sum() / mass, (weights * dv * dv).sum() / mass + _PIXEL_VARIANCE],
        ]
    )
    evals, evecs = np.linalg.eigh(cov)  # ascending
    major, minor = float(evals[1]), float(max(evals[0], 0.0))
    direction = _canonical_direction(evecs[:, 1])
    if previous is not None and not previous.lost and math.isfinite(previous.angle):
        if direction @ previous.direction < 0:
            direction = -direction
    angle = direction_angle(direction)
    centre = np.array([u0, v0])
    half = endpoint_sigmas * math.sqrt(major)
    endpoints = np.stack([centre - half * direction, centre + half * direction])
    mass_above = np.maximum(arr[above], 1e-12).sum()
    confidence = float(np.clip(mass / area, 0.0, 1.0) * (mass / mass_above))
    return SaliencyFeatures(
        point=centre,
        line=line_from_point_direction(centre, direction),
        angle=angle,
        endpoints=endpoints,
        elongation=major / minor if minor > 0 else float("inf"),
        area=float(area),
        confidence=confidence,
        eigenvalues=np.array([major, minor]),
    )


def gripper_features(
    width: int,
    height: int,
    point: tuple[float, float] = (0.5, 0.8),
    line_u: float = 0.5,
    line_v: tuple[float, float] = (0.8, 0.2),
) -> SaliencyFeatures:
    """The gripper's heuristic features for object-gripper interaction (paper: f1 = (W/2, 4H/5)).

    Args:
        width, height: image size in px.
        point: f1 as fractions (u / W, v / H) of the image size.
        line_u: the vertical line f12 lies at u = line_u * W (0.5: through the image centre).
        line_v: v / H of the line's two endpoints, in order; the default runs from f1's height
            upwards, so the line points up like a vertical saliency line without `previous`.

    Returns:
        `SaliencyFeatures` with area 0, elongation inf and confidence 1 (nothing is measured).
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got width={width}, height={height}")
    if line_v[0] == line_v[1]:
        raise ValueError(f"the gripper line's endpoints need two different heights, got line_v={line_v}")
    f1 = homogeneous((point[0] * width, point[1] * height))[:2]
    u = line_u * width
    endpoints = np.array([[u, line_v[0] * height], [u, line_v[1] * height]])
    direction = np.array([0.0, 1.0 if line_v[1] > line_v[0] else -1.0])
    return SaliencyFeatures(
        point=f1,
        line=line_from_point_direction(endpoints[0], direction),
        angle=direction_angle(direction),
        endpoints=endpoints,
        elongation=float("inf"),
        area=0.0,
        confidence=1.0,
        eigenvalues=np.array([np.nan, np.nan]),
    )
