"""A third-person view of the simulated arm and table (for videos and the web page).

The world's own arm has no visual meshes on links 0..7 (the eye-in-hand camera never sees them, and
drawing them costs most of a frame), so this view loads a second, fully visible Panda that takes
no part in physics: no collisions, parked far below the table, and moved onto the real arm with its
joint angles only for the moment of a render. The eye-in-hand images, masks and dynamics are those
of a world without it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pybullet as pb

from langservo.sim import panda

if TYPE_CHECKING:
    from langservo.sim.world import SimWorld

_PARKED = (0.0, 0.0, -20.0)  # beyond every eye-in-hand camera's far plane (3 m)
_BACKGROUND = (205, 214, 222)  # RGB of the floor/sky behind the table


@dataclass(frozen=True)
class OverviewConfig:
    """Where the third-person camera stands (m, deg) and the image size (px)."""

    width: int = 336
    height: int = 336
    target: tuple[float, float, float] = (0.4, 0.0, 0.3)
    distance: float = 1.7
    yaw_deg: float = 60.0  # around the vertical, from the robot's +x axis
    pitch_deg: float = -30.0
    fov_deg: float = 50.0

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(f"overview image must be at least 16x16 px, got {self.width}x{self.height}")
        if not 0.2 <= self.distance <= 10.0:
            raise ValueError(f"overview distance {self.distance} m outside [0.2, 10]")


@dataclass
class OverviewCamera:
    """Renders `world` from a fixed camera beside the table: `render() -> (H, W, 3) uint8`."""

    world: "SimWorld"
    config: OverviewConfig = field(default_factory=OverviewConfig)
    _ghost: int = field(default=-1, init=False, repr=False)

    def _load_ghost(self) -> int:
        cid = self.world.client
        urdf = panda.panda_urdf(self.world._cache, render_arm=True)
        body = pb.loadURDF(str(urdf), list(_PARKED), useFixedBase=True, physicsClientId=cid)
        for j in range(-1, pb.getNumJoints(body, physicsClientId=cid)):
            pb.setCollisionFilterGroupMask(body, j, 0, 0, physicsClientId=cid)
        return body

    def _pose_ghost(self, base: tuple[float, float, float]) -> None:
        cid, real = self.world.client, self.world.robot.body
        for j in range(pb.getNumJoints(real, physicsClientId=cid)):
            pb.resetJointState(self._ghost, j, pb.getJointState(real, j, physicsClientId=cid)[0], physicsClientId=cid)
        pos, orn = pb.getBasePositionAndOrientation(real, physicsClientId=cid)
        pb.resetBasePositionAndOrientation(self._ghost, [p + b for p, b in zip(pos, base)], orn, physicsClientId=cid)

    def render(self) -> np.ndarray:
        """The scene now, with the whole arm drawn and the table top painted in."""
        if self._ghost < 0:
            self._ghost = self._load_ghost()
        c, cid = self.config, self.world.client
        view = pb.computeViewMatrixFromYawPitchRoll(list(c.target), c.distance, c.yaw_deg, c.pitch_deg, 0.0, 2)
        proj = pb.computeProjectionMatrixFOV(c.fov_deg, c.width / c.height, 0.05, 10.0)
        self._pose_ghost((0.0, 0.0, 0.0))
        try:
            _, _, rgba, _, seg = pb.getCameraImage(c.width, c.height, view, proj, renderer=pb.ER_TINY_RENDERER,
                                                   flags=pb.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
                                                   physicsClientId=cid)
        finally:
            self._pose_ghost(_PARKED)
        rgb = np.asarray(rgba, np.uint8).reshape(c.height, c.width, 4)[:, :, :3]
        seg = np.asarray(seg, np.int32).reshape(c.height, c.width)
        body = np.where(seg >= 0, seg & 0xFFFFFF, -1)
        # The real hand coincides with the ghost's, so either one's pixels are right.
        drawn = (body >= 0) & (body != self.world.table)
        out = np.empty_like(rgb)
        out[:] = _BACKGROUND
        self._paint_table(out, np.asarray(view).reshape(4, 4).T, np.asarray(proj).reshape(4, 4).T)
        out[drawn] = rgb[drawn]
        return out

    def _paint_table(self, out: np.ndarray, view: np.ndarray, proj: np.ndarray) -> None:
        """Fill the projected table top (the world draws it analytically, so the renderer skips it)."""
        x0, x1, y0, y1 = self.world._table_extent
        corners = np.array([[x0, y0, 0, 1], [x1, y0, 0, 1], [x1, y1, 0, 1], [x0, y1, 0, 1]], float).T
        clip = proj @ view @ corners
        if np.any(clip[3] <= 1e-6):
            return  # a corner behind the camera: skip rather than draw a wrong polygon
        ndc = clip[:2] / clip[3]
        h, w = out.shape[:2]
        px = np.stack([(ndc[0] + 1) * 0.5 * w, (1 - ndc[1]) * 0.5 * h], axis=1)
        colour = tuple(int(v) for v in self.world._table_rgb)
        cv2.fillConvexPoly(out, np.round(px).astype(np.int32), colour, cv2.LINE_AA)
