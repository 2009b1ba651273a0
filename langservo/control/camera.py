"""Pinhole intrinsics and small rotation helpers (camera frame: x right, y down, z forward)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels; image `width` x `height`."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float = 60.0) -> "CameraIntrinsics":
        """Square pixels, principal point at the image centre, horizontal field of view `fov_deg`."""
        if width <= 0 or height <= 0 or not 0 < fov_deg < 180:
            raise ValueError("need positive image size and 0 < fov_deg < 180")
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
        return cls(f, f, width / 2.0, height / 2.0, width, height)

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """(P, 3) camera-frame points -> (P, 2) pixels (u, v). Points must have Z > 0."""
        p = np.asarray(points_camera, dtype=float)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1)

    def normalize(self, pixels: np.ndarray) -> np.ndarray:
        """(P, 2) pixels -> (P, 2) normalised image coordinates (x, y) = ((u - cx)/fx, (v - cy)/fy)."""
        px = np.asarray(pixels, dtype=float)
        return np.stack([(px[:, 0] - self.cx) / self.fx, (px[:, 1] - self.cy) / self.fy], axis=1)

    def back_project(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(P, 2) pixels and (P,) depths -> (P, 3) camera-frame points."""
        xy = self.normalize(pixels)
        z = np.asarray(depth, dtype=float)
        return np.stack([xy[:, 0] * z, xy[:, 1] * z, z], axis=1)

    def in_view(self, pixels: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(P,) bool: inside the image with `margin` px to spare."""
        px = np.asarray(pixels, dtype=float)
        return ((px[:, 0] >= margin) & (px[:, 0] <= self.width - margin)
                & (px[:, 1] >= margin) & (px[:, 1] <= self.height - margin))


def skew(w: np.ndarray) -> np.ndarray:
    """3x3 cross-product matrix [w]x."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_from_rotvec(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) rad -> 3x3 rotation matrix."""
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3) + skew(w)
    k = skew(w / angle)
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def se3_exp(twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exponential of a body twist (v, w) (6,): the rigid motion (R, t) it produces in unit time."""
    v = np.asarray(twist[:3], dtype=float)
    w = np.asarray(twist[3:], dtype=float)
    angle = float(np.linalg.norm(w))
    rot = rotation_from_rotvec(w)
    if angle < 1e-12:
        return rot, v.copy()
    k = skew(w / angle)
    left = np.eye(3) + (1 - math.cos(angle)) / angle * k + (angle - math.sin(angle)) / angle * (k @ k)
    return rot, left @ v
