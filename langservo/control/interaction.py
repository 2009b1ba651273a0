"""Interaction matrices of image points and lines (Chaumette & Hutchinson 2006; as in ViSP and Corke).

All matrices map the camera's velocity screw (vx, vy, vz, wx, wy, wz), expressed in the camera frame
(m/s, rad/s), to the feature velocity, for a static scene.
"""

from __future__ import annotations

import numpy as np

from langservo.control.camera import CameraIntrinsics


def point_interaction_matrix(x: float, y: float, depth: float) -> np.ndarray:
    """(2, 6) interaction matrix of a normalised image point (x, y) at depth Z (m)."""
    if not depth > 0:
        raise ValueError(f"point depth must be positive (in front of the camera), got {depth}")
    iz = 1.0 / depth
    return np.array([
        [-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y],
        [0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x],
    ])


def pixel_points_interaction_matrix(pixels: np.ndarray, depths: np.ndarray,
                                    intrinsics: CameraIntrinsics) -> np.ndarray:
    """(2P, 6) interaction matrix of P pixel points (u_1, v_1, u_2, v_2, ...), px per (m or rad).

    Pixel velocities are (fx x_dot, fy y_dot), so each normalised row pair is scaled by (fx, fy).
    """
    xy = intrinsics.normalize(np.asarray(pixels, dtype=float).reshape(-1, 2))
    depths = np.asarray(depths, dtype=float).reshape(-1)
    if depths.size != xy.shape[0]:
        raise ValueError(f"got {xy.shape[0]} points but {depths.size} depths")
    scale = np.array([[intrinsics.fx], [intrinsics.fy]])
    return np.vstack([scale * point_interaction_matrix(x, y, z) for (x, y), z in zip(xy, depths)])


def line_parameters(p1: np.ndarray, p2: np.ndarray) -> tuple[float, float]:
    """(rho, theta) of the normalised image line through p1, p2: x cos(theta) + y sin(theta) = rho.

    The normal is the left perpendicular of p2 - p1 (no sign normalisation, so it stays continuous
    under small motions).
    """
    d = np.asarray(p2, dtype=float) - np.asarray(p1, dtype=float)
    length = float(np.hypot(d[0], d[1]))
    if length == 0.0:
        raise ValueError("line_parameters needs two distinct points")
    n = np.array([-d[1], d[0]]) / length
    return float(n @ np.asarray(p1, dtype=float)), float(np.arctan2(n[1], n[0]))


def line_interaction_matrix(rho: float, theta: float, plane: np.ndarray) -> np.ndarray:
    """(2, 6) interaction matrix of an image line (rho, theta), rows d rho and d theta.

    `plane` (A, B, C, D), camera frame: a plane A X + B Y + C Z + D = 0 that contains the 3-D line and
    does not pass through the optical centre (D != 0); see `plane_through_line`.
    """
    a, b, c, d = (float(v) for v in plane)
    if abs(d) < 1e-12:
        raise ValueError("the plane through the 3-D line must not contain the optical centre (D = 0)")
    cos_t, sin_t = np.cos(theta), np.sin(theta)
    lam_rho = (a * rho * cos_t + b * rho * sin_t + c) / d
    lam_theta = (a * sin_t - b * cos_t) / d
    return np.array([
        [lam_rho * cos_t, lam_rho * sin_t, -lam_rho * rho, (1 + rho * rho) * sin_t, -(1 + rho * rho) * cos_t, 0.0],
        [lam_theta * cos_t, lam_theta * sin_t, -lam_theta * rho, -rho * cos_t, -rho * sin_t, -1.0],
    ])


def plane_through_line(point: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """(A, B, C, D) of a plane containing the 3-D line (camera frame) and not the optical centre.

    The plane perpendicular to the line's interpretation plane: normal u x (P x u), which has
    n . P = |P x u|^2 > 0 unless the line passes through the centre.
    """
    p = np.asarray(point, dtype=float)
    u = np.asarray(direction, dtype=float)
    n = np.cross(u, np.cross(p, u))
    if np.linalg.norm(n) < 1e-12:
        raise ValueError("the 3-D line passes through the optical centre; its image is a point")
    n = n / np.linalg.norm(n)
    return np.array([n[0], n[1], n[2], -float(n @ p)])
