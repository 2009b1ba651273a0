"""Random start poses for the segment (p2p + par) task on the free-flying camera plant.

A start puts the target segment in view: its midpoint up to `max_offset` of the image size from the
image centre, rotated in the image by up to `max_rotation_deg` from the vertical (the par goal),
tilted out of the image plane by up to `max_tilt_deg`, at a depth in `depth_range`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from langservo.control.camera import CameraIntrinsics, rotation_from_rotvec
from langservo.control.plant import FreeFlyingCameraPlant, PlanarArmPlant, default_goal
from langservo.pixels import REFERENCE_WIDTH


@dataclass(frozen=True)
class SegmentStartConfig:
    image_size: int = REFERENCE_WIDTH
    fov_deg: float = 60.0
    max_rotation_deg: float = 40.0
    max_offset: float = 0.30
    max_tilt_deg: float = 15.0
    depth_range: tuple[float, float] = (0.30, 0.50)    # m, camera to segment midpoint
    length_range: tuple[float, float] = (0.15, 0.22)   # m, segment length
    margin_px: float = 25.0                            # endpoints this far inside the image at the start
    # Where the midpoint must go: "centre" of the image, or the paper's gripper point f1 = (W/2, 4H/5).
    # The centre leaves room for the long segments that a 0.01 parallel tolerance under 1 px noise needs.
    goal: str = "centre"

    def goal_point(self, intrinsics: CameraIntrinsics) -> np.ndarray:
        """(2,) px goal of the segment midpoint."""
        if self.goal == "centre":
            return np.array([intrinsics.cx, intrinsics.cy])
        if self.goal == "gripper":
            return default_goal(intrinsics)
        raise ValueError(f"unknown goal {self.goal!r}; use 'centre' or 'gripper'")


def random_segment_points(rng: np.random.Generator, intrinsics: CameraIntrinsics,
                          cfg: SegmentStartConfig) -> np.ndarray:
    """(2, 3) segment endpoints in the camera frame (= world frame of a plant starting at identity)."""
    for _ in range(1000):
        offset = rng.uniform(-cfg.max_offset, cfg.max_offset, size=2) * np.array([intrinsics.width, intrinsics.height])
        mid_px = np.array([intrinsics.cx, intrinsics.cy]) + offset
        depth = rng.uniform(*cfg.depth_range)
        mid = intrinsics.back_project(mid_px[None], np.array([depth]))[0]
        psi = math.radians(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg))
        direction = np.array([-math.sin(psi), math.cos(psi), 0.0])   # image vertical rotated by psi
        tilt_axis = np.array([math.cos(psi), math.sin(psi), 0.0])     # in-plane, perpendicular to it
        direction = rotation_from_rotvec(
            tilt_axis * math.radians(rng.uniform(-cfg.max_tilt_deg, cfg.max_tilt_deg))) @ direction
        half = 0.5 * rng.uniform(*cfg.length_range) * direction
        points = np.stack([mid - half, mid + half])
        if np.all(points[:, 2] > 0.05) and bool(np.all(intrinsics.in_view(intrinsics.project(points), cfg.margin_px))):
            return points
    raise RuntimeError("could not sample a segment in view; loosen SegmentStartConfig")


def random_segment_plant(rng: np.random.Generator, cfg: SegmentStartConfig = SegmentStartConfig(),
                         noise_px: float = 0.0, drop_rate: float = 0.0,
                         noise_rng: np.random.Generator | None = None) -> FreeFlyingCameraPlant:
    """A free-flying camera plant at identity looking at a random segment (points 0 and 1)."""
    intrinsics = CameraIntrinsics.from_fov(cfg.image_size, cfg.image_size, cfg.fov_deg)
    points = random_segment_points(rng, intrinsics, cfg)
    return FreeFlyingCameraPlant(intrinsics, points, noise_px=noise_px, drop_rate=drop_rate, rng=noise_rng)


def random_arm_plant(rng: np.random.Generator, cfg: SegmentStartConfig = SegmentStartConfig(),
                     length_range: tuple[float, float] = (0.10, 0.16)) -> "PlanarArmPlant":
    """A `PlanarArmPlant` (joint space) at a random bent pose over a random segment on the table.

    The segment lies in the table plane under the camera, its midpoint up to `cfg.max_offset` of the
    image off centre and rotated by up to `cfg.max_rotation_deg` in the image.
    """
    intrinsics = CameraIntrinsics.from_fov(cfg.image_size, cfg.image_size, cfg.fov_deg)
    q0 = np.array([0.0, 1.6, -1.0]) + rng.uniform(-0.3, 0.3, size=3)
    plant = PlanarArmPlant(intrinsics, np.zeros((2, 3)), q0=q0)
    rot, t = plant.camera_pose()
    for _ in range(1000):
        offset = rng.uniform(-cfg.max_offset, cfg.max_offset, size=2) * np.array([intrinsics.width, intrinsics.height])
        mid_px = np.array([intrinsics.cx, intrinsics.cy]) + offset
        mid = t + rot @ intrinsics.back_project(mid_px[None], np.array([plant.height]))[0]
        psi = math.radians(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg))
        direction = rot @ np.array([-math.sin(psi), math.cos(psi), 0.0])
        half = 0.5 * rng.uniform(*length_range) * direction
        plant.points_world = np.stack([mid - half, mid + half])
        px = plant.true_projections()
        if px is not None and bool(np.all(intrinsics.in_view(px, cfg.margin_px))):
            return plant
    raise RuntimeError("could not sample an arm start with the segment in view")


@dataclass(frozen=True)
class FourPointStartConfig:
    """The classical four-point task: a square of points facing the camera at its goal pose.

    Goal: the camera at the world origin (identity), the square's centre `depth` m ahead on the
    optical axis. A start displaces the camera from there by up to `max_translation` m and
    `max_rotation_deg` per axis (uniform), resampled until every point is in view.
    """

    image_size: int = REFERENCE_WIDTH
    focal_px: float = 300.0
    depth: float = 0.5                 # m, goal distance of the square
    side: float = 0.2                  # m, side of the square (120 px at the goal)
    max_translation: float = 0.05      # m per axis
    max_rotation_deg: float = 12.0     # per axis

    def intrinsics(self) -> CameraIntrinsics:
        c = self.image_size / 2.0
        return CameraIntrinsics(self.focal_px, self.focal_px, c, c, self.image_size, self.image_size)

    def points(self) -> np.ndarray:
        """(4, 3) the square's corners in the world (= goal camera) frame."""
        h = self.side / 2.0
        return np.array([[-h, -h, self.depth], [h, -h, self.depth], [h, h, self.depth], [-h, h, self.depth]])

    def goal_pixels(self) -> np.ndarray:
        """(8,) the corners' pixels at the goal pose, (u1, v1, u2, v2, ...)."""
        return self.intrinsics().project(self.points()).reshape(-1)


def random_four_point_plant(rng: np.random.Generator, cfg: FourPointStartConfig = FourPointStartConfig(),
                            noise_px: float = 0.0, noise_rng: np.random.Generator | None = None
                            ) -> FreeFlyingCameraPlant:
    """A free-flying camera at a random start pose near the goal, all four points in view."""
    intrinsics = cfg.intrinsics()
    for _ in range(1000):
        rotation = rotation_from_rotvec(np.radians(rng.uniform(-cfg.max_rotation_deg, cfg.max_rotation_deg, 3)))
        position = rng.uniform(-cfg.max_translation, cfg.max_translation, 3)
        plant = FreeFlyingCameraPlant(intrinsics, cfg.points(), rotation=rotation, position=position,
                                      noise_px=noise_px, rng=noise_rng)
        if plant.true_projections() is not None:
            return plant
    raise RuntimeError("could not sample a four-point start in view; loosen FourPointStartConfig")
