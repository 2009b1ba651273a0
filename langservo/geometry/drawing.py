"""Overlay of features and constraint errors on a camera image (for the CLI and servo videos)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from langservo.geometry.constraints import StackedError, constraint_errors
from langservo.geometry.features import SaliencyFeatures
from langservo.geometry.homogeneous import GeometryError, project_onto_line
from langservo.geometry.spec import ConstraintSpec
from langservo.pixels import REFERENCE_WIDTH

# RGB colours per feature source.
SOURCE_COLORS: dict[str, tuple[int, int, int]] = {
    "gripper": (40, 220, 40),
    "carried": (255, 150, 0),
    "target": (230, 40, 230),
}
ERROR_COLOR = (255, 255, 0)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _as_rgb_uint8(image: np.ndarray) -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim == 2:
        arr = np.repeat(arr[:, :, None], 3, axis=2)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB or (H, W) grey, got shape {arr.shape}")
    if arr.dtype == np.uint8:
        return arr.copy()
    if np.issubdtype(arr.dtype, np.floating):
        if not np.all(np.isfinite(arr)):
            raise ValueError("image has non-finite values")
        scale = 255.0 if arr.max(initial=0.0) <= 1.0 else 1.0
        return np.clip(arr * scale, 0, 255).astype(np.uint8)
    raise ValueError(f"image must be uint8 or float, got {arr.dtype}")


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _draw_full_line(img: np.ndarray, line: np.ndarray, color: tuple[int, int, int], thickness: int) -> None:
    """Draw the infinite line a u + b v + c = 0 clipped to the image."""
    h, w = img.shape[:2]
    a, b, c = (float(x) for x in line)
    foot = np.array([-a * c, -b * c])  # closest point to the origin (a^2 + b^2 = 1)
    d = np.array([b, -a])
    span = 4.0 * (w + h)
    ok, p, q = cv2.clipLine((0, 0, w, h), _pt(foot - span * d), _pt(foot + span * d))
    if ok:
        cv2.line(img, p, q, color, thickness, cv2.LINE_AA)


def _tint(img: np.ndarray, mask: np.ndarray, color: tuple[int, int, int], alpha: float = 0.4) -> None:
    m = np.asarray(mask)
    if m.shape != img.shape[:2]:
        raise ValueError(f"mask shape {m.shape} does not match image {img.shape[:2]}")
    weight = np.nan_to_num(m.astype(np.float32)).clip(0, 1)[..., None] * alpha
    blended = img.astype(np.float32) * (1 - weight) + np.array(color, np.float32) * weight
    img[:] = blended.round().astype(np.uint8)


def _draw_features(img: np.ndarray, name: str, f: SaliencyFeatures, scale: int) -> None:
    color = SOURCE_COLORS.get(name, (255, 255, 255))
    if f.lost:
        return
    _draw_full_line(img, f.line, color, max(1, scale))
    for e in f.endpoints:
        cv2.circle(img, _pt(e), 2 * scale + 1, color, -1, cv2.LINE_AA)
    cv2.drawMarker(img, _pt(f.point), color, cv2.MARKER_CROSS, 8 * scale + 4, max(1, scale), cv2.LINE_AA)


def _draw_error(img: np.ndarray, spec: ConstraintSpec, feats: Mapping[str, SaliencyFeatures], scale: int) -> None:
    src, tgt = feats[spec.source], feats[spec.target]
    thick = max(1, scale)
    try:
        if spec.kind == "p2p":
            cv2.arrowedLine(img, _pt(src.point), _pt(tgt.point), ERROR_COLOR, thick, cv2.LINE_AA, tipLength=0.15)
        elif spec.kind == "p2l":
            cv2.line(img, _pt(src.point), _pt(project_onto_line(src.point, tgt.line)), ERROR_COLOR, thick, cv2.LINE_AA)
        elif spec.kind == "l2l":
            for e in src.endpoints:
                cv2.line(img, _pt(e), _pt(project_onto_line(e, tgt.line)), ERROR_COLOR, thick, cv2.LINE_AA)
        elif spec.kind == "par":
            # the source's direction drawn through the target point: parallel when it overlays the target line
            d = src.direction * 0.25 * min(img.shape[:2])
            cv2.line(img, _pt(tgt.point - d), _pt(tgt.point + d), ERROR_COLOR, thick, cv2.LINE_AA)
    except GeometryError:
        return  # a degenerate feature has nothing meaningful to draw


def _legend_lines(
    constraints: Sequence[ConstraintSpec], feats: Mapping[str, SaliencyFeatures], error: StackedError | None
) -> list[tuple[str, tuple[int, int, int]]]:
    lines: list[tuple[str, tuple[int, int, int]]] = []
    for name, f in feats.items():
        color = SOURCE_COLORS.get(name, (255, 255, 255))
        lines.append((f"{name}: LOST" if f.lost else name, color))
    if error is None and constraints:
        error = constraint_errors(constraints, feats)
    if error is None:
        if constraints:
            lines.append(("error: target lost", ERROR_COLOR))
        return lines
    for spec, sl in error.parts:
        values = error.vector[sl]
        if spec.kind == "par":
            text = (f"par {spec.source}-{spec.target}: sin={values[0]:+.3f} "
                    f"({np.degrees(np.arcsin(np.clip(values[0], -1, 1))):+.1f} deg)")
        else:
            text = f"{spec.kind} {spec.source}-{spec.target}: " + " ".join(f"{v:+.1f}" for v in values) + " px"
        lines.append((text, ERROR_COLOR))
    return lines


def draw_constraints(
    image: np.ndarray,
    features: Mapping[str, SaliencyFeatures],
    constraints: Sequence[ConstraintSpec],
    masks: Mapping[str, np.ndarray] | None = None,
    error: StackedError | None = None,
) -> np.ndarray:
    """RGB overlay of masks, features and constraint errors.

    Args:
        image: (H, W, 3) RGB uint8 (or float in [0, 1], or (H, W) grey).
        features: features by source name ("gripper", "carried", "target").
        constraints: the specs whose errors are drawn (arrows for p2p, perpendicular segments for
            p2l/l2l, the source direction through the target point for par).
        masks: optional (H, W) bool or [0, 1] float masks by source name, tinted in its colour.
        error: the stacked error to print in the legend; computed from `features` when None.

    Returns:
        (H, W, 3) uint8 RGB, a new array.
    """
    img = _as_rgb_uint8(image)
    scale = max(1, round(min(img.shape[:2]) / REFERENCE_WIDTH))
    for name, mask in (masks or {}).items():
        _tint(img, mask, SOURCE_COLORS.get(name, (255, 255, 255)))
    for name, f in features.items():
        _draw_features(img, name, f, scale)
    for spec in constraints:
        if all(n in features and not features[n].lost for n in (spec.source, spec.target)):
            _draw_error(img, spec, features, scale)
    font_scale = 0.35 * scale
    y = int(12 * scale)
    for text, color in _legend_lines(constraints, features, error):
        (tw, th), base = cv2.getTextSize(text, _FONT, font_scale, 1)
        cv2.rectangle(img, (2, y - th - 2), (6 + tw, y + base), (0, 0, 0), -1)
        cv2.putText(img, text, (4, y), _FONT, font_scale, color, 1, cv2.LINE_AA)
        y += th + base + 4
    return img
