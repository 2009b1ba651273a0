"""Random eye-in-hand start poses that look at a target: top-down, frontal, or random oblique.

A pose is sampled as an approach direction (the hand's z axis: straight down for "top",
horizontal towards the target for "front", 15..75 degrees below horizontal for "random"), a
distance from the gripper point to the target, small offsets across the approach and a roll about
it. It is accepted when inverse kinematics reaches it and the target's centre projects well
inside the image above the fingers, and (checked by a render) enough of the target is visible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from langservo.sim import panda
from langservo.sim.camera import project
from langservo.sim.pose import Pose
from langservo.sim.world import SceneObject, SimWorld

ViewKind = Literal["top", "front", "random"]


@dataclass(frozen=True)
class ViewSampling:
    """Ranges of the start-pose sampler (m, rad)."""

    top_height: tuple[float, float] = (0.2, 0.34)  # gripper point above the target centre
    front_distance: tuple[float, float] = (0.18, 0.32)  # gripper point to target, horizontally
    random_distance: tuple[float, float] = (0.2, 0.34)
    lateral: float = 0.05  # offsets across the approach axis
    yaw: float = math.pi / 2  # top view: hand yaw around the forward direction
    azimuth: float = 0.45  # front/random: approach direction around the robot->target direction
    roll: float = 0.35  # front/random: roll about the approach axis
    # Accepted projection of the target centre (fractions of W and H).
    u_range: tuple[float, float] = (0.12, 0.88)
    v_range: tuple[float, float] = (0.08, 0.72)
    tries: int = 40


def target_point(world: SimWorld, obj: SceneObject, link: int = -1) -> np.ndarray:
    """Centre (3,) m of the world AABB of one link of an object (-1 = base link)."""
    lo, hi = pb.getAABB(obj.body, link, physicsClientId=world.client)
    return (np.array(lo) + np.array(hi)) / 2


def move_rigidly(world: SimWorld, bodies: Sequence[int], moved: Pose) -> None:
    """Teleport `bodies` by the rigid motion `moved` (world frame) and stop them: what a held object
    does when the hand holding it is teleported (moving the arm alone would yank it through the
    grasp constraint)."""
    for body in bodies:
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=world.client)
        new = moved.compose(Pose.from_pb(pos, orn))
        pb.resetBasePositionAndOrientation(body, new.t.tolist(), new.quat, physicsClientId=world.client)
        pb.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=world.client)


def _frame(z: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Hand rotation with z = approach, x = the image-up direction closest to `up`."""
    z = z / np.linalg.norm(z)
    x = up - np.dot(up, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _rot_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def sample_hand_pose(target: np.ndarray, kind: ViewKind, rng: np.random.Generator, s: ViewSampling,
                     roll: float = 0.0) -> Pose:
    """A hand pose (not yet checked) whose gripper point looks at `target` from the given side.

    The gripper point (hand frame (0,0,0.105)) is what is placed relative to the target; the caller
    converts it to the hand frame.
    """
    forward = np.array([target[0], target[1], 0.0])
    forward = forward / max(np.linalg.norm(forward), 1e-6)
    if kind == "top":
        z = np.array([0.0, 0.0, -1.0])
        up = _rot_about(np.array([0, 0, 1.0]), float(rng.uniform(-s.yaw, s.yaw))) @ forward
        R = _frame(z, up)
        dist = float(rng.uniform(*s.top_height))
    else:
        az = float(rng.uniform(-s.azimuth, s.azimuth))
        horiz = _rot_about(np.array([0, 0, 1.0]), az) @ forward
        if kind == "front":
            z = horiz
            dist = float(rng.uniform(*s.front_distance))
        else:
            el = math.radians(float(rng.uniform(15, 75)))
            z = math.cos(el) * horiz + np.array([0, 0, -math.sin(el)])
            dist = float(rng.uniform(*s.random_distance))
        R = _frame(z, np.array([0.0, 0.0, 1.0]))
        R = _rot_about(R[:, 2], roll + float(rng.uniform(-s.roll, s.roll))) @ R
    off = R[:, 0] * rng.uniform(-s.lateral, s.lateral) + R[:, 1] * rng.uniform(-s.lateral, s.lateral)
    grasp_point = target - dist * R[:, 2] + off
    return Pose(R, grasp_point)


def look_at_object(world: SimWorld, obj: SceneObject, kind: ViewKind, rng: np.random.Generator,
                   part: str | None = None, sampling: ViewSampling | None = None, roll: float = 0.0,
                   min_pixels: int | None = None, carried: Sequence[int] = (),
                   min_visible_share: float | None = None) -> bool:
    """Move the arm (teleport) to a random pose of `kind` that sees `obj` (or its `part`).

    carried: bodies held in the hand (the grasped object and its contents). They are moved rigidly with
    the hand at every try, before the visibility render, so a pose where the object in the hand hides
    `obj` is refused (checked with the object left behind, a place-stage view could show the container
    behind the carried object only). min_visible_share: also refuse a pose where less than this share
    of what the camera would see of `obj` without the carried bodies stays visible past them.

    Returns False (arm and carried bodies left at the last try) when no sampled pose passed the checks.
    """
    if min_visible_share is not None and not 0 < min_visible_share <= 1:
        raise ValueError(f"min_visible_share must be in (0, 1], got {min_visible_share}")
    s = sampling or ViewSampling()
    cam = world.camera
    link = obj.link_index(part) if part else -1
    target = target_point(world, obj, link)
    need = min_pixels if min_pixels is not None else max(12, int(0.0015 * cam.width * cam.height))
    robot = world.robot
    grasp_offset = np.asarray(cam.grasp_point, dtype=float)
    held_at = robot.hand_pose()  # the hand pose the carried bodies are currently attached at
    for _ in range(s.tries):
        g = sample_hand_pose(target, kind, rng, s, roll)
        hand = Pose(g.R, g.t - g.R @ grasp_offset)
        robot.reset_joints(panda.HOME_Q)
        _, dp, dr = robot.solve_ik(hand, iterations=8)
        if carried:
            now = robot.hand_pose()
            move_rigidly(world, carried, now.compose(held_at.inverse()))
            held_at = now
        if dp > 0.005 or dr > 0.03:
            continue
        camp = robot.camera_pose()
        pc = camp.R.T @ (target - camp.t)
        if pc[2] <= 0.05:
            continue
        u, v = project(pc[None], cam)[0]
        if not (s.u_range[0] * cam.width <= u <= s.u_range[1] * cam.width
                and s.v_range[0] * cam.height <= v <= s.v_range[1] * cam.height):
            continue
        visible = _pixels_of(world, obj, link, part)
        if visible < need:
            continue
        if min_visible_share is None or not carried:
            return True
        if visible >= min_visible_share * _pixels_without(world, obj, link, part, carried):
            return True
    return False


def _pixels_of(world: SimWorld, obj: SceneObject, link: int, part: str | None) -> int:
    """How many pixels of this camera view show `obj` (or its `part`, link `link`)."""
    seg = world.observe().seg
    return int((seg == obj.seg_value(link)).sum()) if part else int(((seg & 0xFFFFFF) == obj.body).sum())


def _pixels_without(world: SimWorld, obj: SceneObject, link: int, part: str | None, bodies: Sequence[int]) -> int:
    """`_pixels_of` with `bodies` out of the view (moved 10 m up for the render, then put back)."""
    c = world.client
    kept = [pb.getBasePositionAndOrientation(b, physicsClientId=c) for b in bodies]
    for b, (pos, orn) in zip(bodies, kept):
        pb.resetBasePositionAndOrientation(b, [pos[0], pos[1], pos[2] + 10.0], orn, physicsClientId=c)
    try:
        return _pixels_of(world, obj, link, part)
    finally:
        for b, (pos, orn) in zip(bodies, kept):
            pb.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=c)
            pb.resetBaseVelocity(b, [0, 0, 0], [0, 0, 0], physicsClientId=c)
