"""Homogeneous image points and lines.

Conventions (see `design.md`): pixels, origin top-left, u to the right, v down. A point is
(u, v, 1); a line (a, b, c) holds the points with a u + b v + c = 0 and is normalised so that
a^2 + b^2 = 1, which makes ``point . line`` a signed distance in pixels.

Lines here are *directed*: ``line_through(f_i, f_j)`` = f_i x f_j has direction f_j - f_i, which is
(b, -a). The sign of a signed distance therefore says on which side of the directed line a
point lies (positive = to the right of the direction in image coordinates, where v points down).
"""

from __future__ import annotations

import math

import numpy as np

_EPS = 1e-9


class GeometryError(ValueError):
    """Degenerate geometric input (identical points, NaN, a line at infinity)."""


def homogeneous(p: np.ndarray | tuple[float, ...] | list[float]) -> np.ndarray:
    """A finite image point as (u, v, 1), float64 shape (3,).

    Accepts (u, v) or homogeneous (x, y, w) with w != 0 (then divided by w).
    """
    arr = np.asarray(p, dtype=np.float64).reshape(-1)
    if arr.shape == (2,):
        arr = np.array([arr[0], arr[1], 1.0])
    elif arr.shape == (3,):
        if not np.all(np.isfinite(arr)):
            raise GeometryError(f"point {arr.tolist()} is not finite")
        if abs(arr[2]) < _EPS:
            raise GeometryError(f"point {arr.tolist()} is at infinity (w = 0); pass a finite image point")
        arr = arr / arr[2]
    else:
        raise GeometryError(f"a point needs 2 (u, v) or 3 homogeneous values, got shape {np.shape(p)}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"point {arr.tolist()} is not finite")
    return arr


def normalize_line(line: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """Scale (a, b, c) so that a^2 + b^2 = 1 (keeping its sign, hence its direction).

    Raises `GeometryError` for non-finite values and for the line at infinity (a = b = 0).
    """
    arr = np.asarray(line, dtype=np.float64).reshape(-1)
    if arr.shape != (3,):
        raise GeometryError(f"a line needs 3 values (a, b, c), got shape {np.shape(line)}")
    if not np.all(np.isfinite(arr)):
        raise GeometryError(f"line {arr.tolist()} is not finite")
    norm = math.hypot(arr[0], arr[1])
    if norm < _EPS * max(1.0, abs(arr[2])):
        raise GeometryError(f"line {arr.tolist()} is the line at infinity (a = b = 0); it has no image position")
    return arr / norm


def line_through(f_i: np.ndarray | tuple[float, ...], f_j: np.ndarray | tuple[float, ...]) -> np.ndarray:
    """The normalised line f_i x f_j through two image points, directed from f_i to f_j.

    Points are (u, v) or homogeneous (x, y, w). Returns float64 (3,) with a^2 + b^2 = 1.
    Raises `GeometryError` if the points coincide (no unique line) or are not finite.
    """
    p = homogeneous(f_i)
    q = homogeneous(f_j)
    gap = math.hypot(q[0] - p[0], q[1] - p[1])
    if gap < 1e-9 * max(1.0, float(np.max(np.abs(p[:2]))), float(np.max(np.abs(q[:2])))):
        raise GeometryError(
            f"cannot draw a line through identical points {p[:2].tolist()} and {q[:2].tolist()}; "
            "pass two distinct points"
        )
    return normalize_line(np.cross(p, q))


def line_from_point_direction(p: np.ndarray | tuple[float, ...],
                              direction: np.ndarray | tuple[float, float]) -> np.ndarray:
    """The normalised line through `p` with direction (du, dv); same orientation as line_through(p, p + d)."""
    point = homogeneous(p)
    d = np.asarray(direction, dtype=np.float64).reshape(-1)
    if d.shape != (2,) or not np.all(np.isfinite(d)):
        raise GeometryError(f"direction must be 2 finite values (du, dv), got {np.asarray(direction).tolist()}")
    norm = math.hypot(d[0], d[1])
    if norm < _EPS:
        raise GeometryError("direction (0, 0) does not define a line; pass a non-zero direction")
    du, dv = d / norm
    a, b = -dv, du
    return np.array([a, b, -(a * point[0] + b * point[1])])


def line_direction(line: np.ndarray) -> np.ndarray:
    """Unit direction (du, dv) = (b, -a) of a directed line, shape (2,)."""
    n = normalize_line(line)
    return np.array([n[1], -n[0]]) + 0.0  # + 0.0 turns -0.0 into 0.0, so atan2 stays in (-pi, pi]


def line_angle(line: np.ndarray) -> float:
    """Angle of a directed line's direction, atan2(dv, du) in (-pi, pi] rad (image coordinates, v down)."""
    return direction_angle(line_direction(line))


def direction_angle(d: np.ndarray) -> float:
    """atan2(dv, du) of a direction, in (-pi, pi] rad (never -pi)."""
    angle = math.atan2(float(d[1]) + 0.0, float(d[0]) + 0.0)
    return math.pi if angle <= -math.pi else angle


def signed_distance(p: np.ndarray | tuple[float, ...], line: np.ndarray) -> float:
    """Signed distance in pixels of point `p` from `line` (f . l with both normalised)."""
    return float(homogeneous(p) @ normalize_line(line))


def project_onto_line(p: np.ndarray | tuple[float, ...], line: np.ndarray) -> np.ndarray:
    """Foot of the perpendicular from `p` on `line`, (u, v) shape (2,)."""
    point = homogeneous(p)
    n = normalize_line(line)
    dist = point @ n
    return point[:2] - dist * n[:2]
