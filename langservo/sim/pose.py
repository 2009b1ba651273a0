"""Rigid poses and the rotation maps the sim's kinematics use: `Pose`, `rotvec` (log), `expmap` (exp)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation


def rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of a rotation matrix (log map); fast path for the control loop."""
    c = (np.trace(R) - 1.0) / 2.0
    angle = math.acos(max(-1.0, min(1.0, c)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-6:
        return w / 2.0
    if angle > math.pi - 1e-3:  # near pi the antisymmetric part vanishes: use the robust path
        return Rotation.from_matrix(R).as_rotvec()
    return w * (angle / (2.0 * math.sin(angle)))


def expmap(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


@dataclass
class Pose:
    """Rigid pose: R (3,3) rotation frame->world, t (3,) m."""

    R: np.ndarray
    t: np.ndarray

    def compose(self, other: "Pose") -> "Pose":
        return Pose(self.R @ other.R, self.t + self.R @ other.t)

    def inverse(self) -> "Pose":
        return Pose(self.R.T, -self.R.T @ self.t)

    @property
    def quat(self) -> tuple[float, float, float, float]:
        x, y, z, w = Rotation.from_matrix(self.R).as_quat()
        return (float(x), float(y), float(z), float(w))

    @staticmethod
    def from_pb(pos, orn) -> "Pose":
        return Pose(np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3), np.asarray(pos, dtype=float))

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t
        return T
