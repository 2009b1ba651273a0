"""Scripted stand-ins for the servo stage, using ground truth (tests, benchmarks, demos only).

`align_gripper` puts the hand where a converged grasp-stage servo would: the target's centre on
the camera ray through the gripper point, `standoff` m beyond it, with the fingers across the
target's long axis when asked. `align_carried` does the same for the place stage: the held
object's centre over the container centre in the image. The servo loop never calls these.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from langservo.sim.camera import pixel_ray, project
from langservo.sim.pose import Pose
from langservo.sim.views import target_point

if TYPE_CHECKING:
    from langservo.sim.world import SceneObject, SimWorld


def long_axis(world: "SimWorld", body: int, link: int) -> np.ndarray:
    """World direction (3,) of the longest primitive of a link (its first collision shape)."""
    shape = pb.getCollisionShapeData(body, link, physicsClientId=world.client)[0]
    geom, dims, lorn = shape[2], shape[3], shape[6]
    if geom == pb.GEOM_BOX:
        local = np.eye(3)[int(np.argmax(dims))]
    else:  # cylinder / capsule: along the shape's z
        local = np.array([0.0, 0.0, 1.0])
    if link < 0:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=world.client)
    else:
        pos, orn = pb.getLinkState(body, link, physicsClientId=world.client)[:2]
    R_link = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
    R_shape = np.array(pb.getMatrixFromQuaternion(lorn)).reshape(3, 3)
    return R_link @ R_shape @ local


def _ray_to(world: "SimWorld", hand: Pose, u: float, v: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre and world ray direction through pixel (u, v) for a given hand pose."""
    cam = hand.compose(world.robot._hand_cam)
    return cam.t, cam.R @ pixel_ray(u, v, world.camera)


def align_gripper(world: "SimWorld", obj: "SceneObject", part: str | None = None, standoff: float = 0.1,
                  across_long_axis: bool = False) -> float:
    """Teleport the hand so the gripper pixel's ray meets the target centre `standoff` m past the
    gripper point. Returns the pixel error (px) of the target centre after the move."""
    robot = world.robot
    link = obj.link_index(part) if part else -1
    T = target_point(world, obj, link)
    hand = robot.hand_pose()
    R = hand.R
    if across_long_axis:
        ax = long_axis(world, obj.body, link)
        z = R[:, 2]
        ax = ax - np.dot(ax, z) * z
        if np.linalg.norm(ax) > 1e-6:
            ax /= np.linalg.norm(ax)
            if np.dot(ax, R[:, 0]) < 0:
                ax = -ax
            ang = np.arctan2(np.dot(np.cross(R[:, 0], ax), z), np.dot(R[:, 0], ax))
            R = Rotation.from_rotvec(z * ang).as_matrix() @ R
    hand = Pose(R, hand.t)
    u, v = world.camera.gripper_pixel
    c, d = _ray_to(world, hand, u, v)
    g = hand.t + R @ np.asarray(world.camera.grasp_point)
    dist = float(np.linalg.norm(g - c)) + standoff
    new_c = T - d * dist
    robot.solve_ik(Pose(R, hand.t + (new_c - c)), iterations=10)
    cam = robot.camera_pose()
    px = project((cam.R.T @ (T - cam.t))[None], world.camera)[0]
    return float(np.hypot(px[0] - u, px[1] - v))


def align_carried(world: "SimWorld", carried: "SceneObject", container: "SceneObject",
                  height: float = 0.08) -> tuple[float, float]:
    """Teleport the hand (holding `carried`) so that the carried object's centre is `height` m above
    the container's top and on the camera ray through the top's centre, as an aligned place servo
    leaves them; returns that centre's pixel to pass to `place`/`pour`."""
    robot = world.robot
    lo, hi = pb.getAABB(container.body, -1, physicsClientId=world.client)
    top = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, hi[2]])
    clo, chi = pb.getAABB(carried.body, -1, physicsClientId=world.client)
    centre = (np.array(clo) + np.array(chi)) / 2
    goal = top + np.array([0, 0, height + (centre[2] - clo[2])])
    # The camera rides with the hand, `offset` from the carried object's centre: on the ray from the
    # camera through `top`, the centre lies `offset * rise / offset_z` from `top` (rise: above it).
    offset = robot.camera_pose().t - centre
    goal[:2] += offset[:2] * (goal[2] - top[2]) / offset[2]
    hand = robot.hand_pose()
    # Slowly (<= 0.15 m/s): an open container's contents would fly out of a fast move.
    robot.move_hand_to(Pose(hand.R, hand.t + goal - centre),
                       duration=max(0.5, float(np.linalg.norm(goal - centre)) / 0.15))
    world.step_time(0.3)
    cam = robot.camera_pose()
    px = project((cam.R.T @ (top - cam.t))[None], world.camera)[0]
    return float(px[0]), float(px[1])
