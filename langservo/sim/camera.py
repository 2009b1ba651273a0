"""Eye-in-hand camera geometry: mount on the Panda hand, intrinsics, projection, view matrices.

Frames:
- hand frame (`panda_hand` link): z along the fingers (approach axis), y the fingers' closing axis.
- camera frame (OpenCV convention): x right in the image, y down, z forward along the optical axis.

The camera sits on the hand `mount_offset` (m, hand frame) off the approach axis, with its image x
axis along the hand's y axis, and is pitched so that the gripper point (between the fingertips,
`grasp_point` in the hand frame) projects to `gripper_pixel_frac` of the image (default
(1/2, 4/5): the paper's heuristic gripper point (W/2, 4H/5)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraConfig:
    """Intrinsics and mount of the eye-in-hand camera."""

    width: int = 336
    height: int = 336
    fov_deg: float = 70.0  # vertical field of view
    near: float = 0.02  # m; the fingertips are ~0.14 m from the lens
    far: float = 3.0
    mount_offset: tuple[float, float, float] = (0.065, 0.0, 0.0)  # hand frame, m (on the +x side of the hand)
    grasp_point: tuple[float, float, float] = (0.0, 0.0, 0.105)  # hand frame, m (panda_grasptarget)
    gripper_pixel_frac: tuple[float, float] = (0.5, 0.8)

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"camera image must be at least 8x8 px, got {self.width}x{self.height}")
        if not 10.0 <= self.fov_deg <= 150.0:
            raise ValueError(f"fov_deg={self.fov_deg} outside [10, 150]")
        if not 0 < self.near < self.far:
            raise ValueError(f"need 0 < near < far, got near={self.near}, far={self.far}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels)."""
        return (self.height / 2) / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def intrinsics(self) -> np.ndarray:
        """K (3,3): pixel = K @ (x/z, y/z, 1); principal point at the image centre."""
        f = self.focal_px
        return np.array([[f, 0, self.width / 2], [0, f, self.height / 2], [0, 0, 1.0]])

    @property
    def gripper_pixel(self) -> tuple[float, float]:
        """Designed projection (u, v) px of the gripper point."""
        return (self.gripper_pixel_frac[0] * self.width, self.gripper_pixel_frac[1] * self.height)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def camera_in_hand(cfg: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose in the hand frame: (R (3,3) camera->hand, t (3,) m).

    R's columns are the camera axes in hand coordinates. Before pitching: camera x = hand y,
    camera y = -hand x (towards the fingers, which are on the -x side of the camera), camera z =
    hand z. Then the camera is pitched about its x axis so that the grasp point lands on the
    configured pixel row; the column stays at the image centre because the point has x_cam = 0.
    """
    t = np.asarray(cfg.mount_offset, dtype=float)
    base = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]).astype(float)
    g_cam = base.T @ (np.asarray(cfg.grasp_point, dtype=float) - t)  # grasp point in the unpitched camera
    if abs(g_cam[0]) > 1e-9:
        raise ValueError("mount_offset must have zero y so that the gripper point is on the image's centre column")
    current = math.atan2(g_cam[1], g_cam[2])  # angle below the optical axis now
    fy = cfg.focal_px
    wanted = math.atan2(cfg.gripper_pixel[1] - cfg.height / 2, fy)
    # Rotating the camera by +a about its x axis moves points down in the image by a.
    R = base @ _rot_x(wanted - current)
    return R, t


def project(points_cam: np.ndarray, cfg: CameraConfig) -> np.ndarray:
    """Pixels (N,2) (u, v) of camera-frame points (N,3) (z > 0 in front)."""
    p = np.atleast_2d(points_cam)
    f = cfg.focal_px
    return np.column_stack([f * p[:, 0] / p[:, 2] + cfg.width / 2, f * p[:, 1] / p[:, 2] + cfg.height / 2])


def pixel_ray(u: float, v: float, cfg: CameraConfig) -> np.ndarray:
    """Unit direction (3,) in the camera frame of the ray through pixel (u, v)."""
    f = cfg.focal_px
    d = np.array([(u - cfg.width / 2) / f, (v - cfg.height / 2) / f, 1.0])
    return d / np.linalg.norm(d)


def view_matrix(R_wc: np.ndarray, t_wc: np.ndarray) -> list[float]:
    """OpenGL view matrix (column-major, 16) for a camera with pose (R world<-cam, t) (OpenCV axes)."""
    # OpenGL camera looks along -z with y up: flip the y and z axes of the OpenCV frame.
    R_gl = R_wc @ np.diag([1.0, -1.0, -1.0])
    V = np.eye(4)
    V[:3, :3] = R_gl.T
    V[:3, 3] = -R_gl.T @ t_wc
    return V.T.reshape(-1).tolist()


def projection_matrix(cfg: CameraConfig) -> list[float]:
    """OpenGL projection matrix (column-major, 16) matching `intrinsics` (centre principal point)."""
    n, f = cfg.near, cfg.far
    aspect = cfg.width / cfg.height
    t = 1.0 / math.tan(math.radians(cfg.fov_deg) / 2)
    P = np.zeros((4, 4))
    P[0, 0] = t / aspect
    P[1, 1] = t
    P[2, 2] = -(f + n) / (f - n)
    P[2, 3] = -2 * f * n / (f - n)
    P[3, 2] = -1.0
    return P.T.reshape(-1).tolist()


def depth_from_buffer(zbuf: np.ndarray, cfg: CameraConfig) -> np.ndarray:
    """Metric depth along the optical axis (H,W) float32 from the renderer's [0,1] z-buffer."""
    n, f = cfg.near, cfg.far
    return (f * n / (f - (f - n) * zbuf)).astype(np.float32)
