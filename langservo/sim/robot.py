"""SimRobot: the simulated Panda behind the `langservo.robot.Robot` protocol.

The arm is moved kinematically: each command is integrated in small sub-steps; every sub-step
solves inverse kinematics for the new hand pose, sets the joints (resetJointState, plus position
motors holding them there) and runs the physics steps for that time, so objects, the grasped
object, doors and particles move under real physics while the arm follows exactly.

Grasping (documented choice): `close_gripper` drives the fingers closed with a force until they
stall; then a fixed constraint between the hand and one touched object link is created at their
current relative pose, so the object is held rigidly until `open_gripper` removes it (`pivot_grasp`
turns it into a pivot at the gripper point, for door handles). The link is
one pinched by both fingers (contact normals within ~78 deg of the closing axis), preferring the
primitive's target; the target also counts when both fingers touch it at all with the gripper not
shut, or one finger pinches it while the gripper stalled > 3 mm open. Finger friction alone would
let light objects slip under the kinematic arm. The robot does not collide with the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from langservo.robot import ControlSpace
from langservo.sim import panda
from langservo.sim.camera import CameraConfig, camera_in_hand
from langservo.sim.config import SimRobotConfig
from langservo.sim.physics import Physics
from langservo.sim.pose import Pose, expmap, rotvec

AXES = ("vx", "vy", "vz", "wx", "wy", "wz")
# Tool frame axes in the hand frame: x = hand y, y = -hand x, z = hand z (camera axes without pitch).
R_HAND_TOOL = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]).astype(float)

# How hard the grasp constraint may pull the held link to its pose in the hand (N). The fingers are
# moved kinematically and press into what they hold; at 300 N their contact forces won over the
# constraint and a round object swung round the hand and slid up out of the fingers while carried.
GRASP_HOLD_FORCE = 3000.0
# The door handle's pivot (pull) keeps the hold the door rows were measured with.
PIVOT_HOLD_FORCE = 300.0


@dataclass
class Grasp:
    body: int
    link: int
    constraint: int


class SimRobot:
    """Panda with eye-in-hand camera and parallel gripper, loaded as `body` in `physics`.

    Implements `langservo.robot.Robot`. Cartesian mode integrates the executed camera (or tool)
    frame motion of `command_velocity` along `axes` for `positions()` (moves made by primitives and
    resets are not added: they are not servo motion); joint mode exposes the 7 arm joints.
    `render` returns a fresh eye-in-hand RGB frame (the world renders the scene, not the robot).
    """

    def __init__(self, physics: Physics, body: int, config: SimRobotConfig, camera: CameraConfig,
                 render: Callable[[], np.ndarray]) -> None:
        self._physics = physics
        self._render = render
        self._cid = physics.client
        self.body = body
        self.config = config
        R_hc, t_hc = camera_in_hand(camera)
        self._hand_cam = Pose(R_hc, t_hc)
        self._hand_tool = Pose(R_HAND_TOOL, np.asarray(camera.grasp_point, dtype=float))
        self._integrated = np.zeros(len(config.axes)) if config.control_space == "cartesian" else None
        self._axis_idx = [AXES.index(a) for a in config.axes] if config.control_space == "cartesian" else []
        self.grasp: Grasp | None = None
        self._finger_target = panda.FINGER_OPEN
        self._q_hold = np.array(panda.HOME_Q)
        self.reset_joints(panda.HOME_Q, fingers=self._finger_target)

    # --- protocol -------------------------------------------------------------------------------

    @property
    def control_space(self) -> ControlSpace:
        return self.config.control_space

    @property
    def axis_names(self) -> tuple[str, ...]:
        if self.config.control_space == "joint":
            return tuple(f"panda_joint{i + 1}" for i in panda.ARM_JOINTS)
        return self.config.axes

    @property
    def dof(self) -> int:
        return len(self.axis_names)

    def positions(self) -> np.ndarray:
        if self.config.control_space == "joint":
            return self.joint_positions()
        assert self._integrated is not None
        return self._integrated.copy()

    def velocity_limits(self) -> np.ndarray:
        if self.config.control_space == "joint":
            return np.full(7, self.config.max_joint)
        return np.array([self.config.max_linear if a.startswith("v") else self.config.max_angular
                         for a in self.config.axes])

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (self.dof,):
            raise ValueError(f"velocity must have shape ({self.dof},) for axes {self.axis_names}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"velocity has non-finite entries: {v}")
        if duration < 0 or not math.isfinite(duration):
            raise ValueError(f"duration must be a finite non-negative number of seconds, got {duration}")
        v = np.clip(v, -self.velocity_limits(), self.velocity_limits())
        n = max(1, math.ceil(duration / self.config.ik_substep - 1e-9))
        dt = duration / n
        for _ in range(n):
            if self.config.control_space == "joint":
                q = np.clip(self.joint_positions() + v * dt, panda.Q_LOWER, panda.Q_UPPER)
                self._set_arm(q)
            else:
                self._cartesian_substep(v, dt)
            self._physics.step_time(dt)

    def stop(self) -> None:
        # Kinematic arm: it holds the last pose; nothing is in motion between commands.
        self._set_arm(self.joint_positions())

    def camera_image(self) -> np.ndarray:
        return self._render()

    def open_gripper(self) -> None:
        self.release()
        self._drive_fingers(panda.FINGER_OPEN, max_time=0.6)

    def close_gripper(self, prefer_body: int | None = None) -> None:
        """Close until the fingers stall; hold what they touch (see the module docstring).

        `prefer_body`: when several objects touch the fingers, hold this one (the primitive's
        target) if it is among them.
        """
        self._drive_fingers(0.0, max_time=0.8)
        if self.config.hold_with_constraint and self.grasp is None:
            self._attach_contact(prefer_body)

    # --- kinematics -----------------------------------------------------------------------------

    def joint_positions(self) -> np.ndarray:
        return np.array([pb.getJointState(self.body, j, physicsClientId=self._cid)[0] for j in panda.ARM_JOINTS])

    def finger_width(self) -> float:
        """Distance between the fingers (m)."""
        return float(sum(pb.getJointState(self.body, j, physicsClientId=self._cid)[0] for j in panda.FINGER_JOINTS))

    def hand_pose(self) -> Pose:
        st = pb.getLinkState(self.body, panda.HAND_LINK, computeForwardKinematics=True, physicsClientId=self._cid)
        return Pose.from_pb(st[4], st[5])

    def camera_pose(self) -> Pose:
        """Camera frame (OpenCV axes) in the world."""
        return self.hand_pose().compose(self._hand_cam)

    def tool_pose(self) -> Pose:
        """Tool frame at the gripper point (x = image right, y = image down, z along the fingers)."""
        return self.hand_pose().compose(self._hand_tool)

    def hand_from_camera(self, cam: Pose) -> Pose:
        return cam.compose(self._hand_cam.inverse())

    def hand_from_tool(self, tool: Pose) -> Pose:
        return tool.compose(self._hand_tool.inverse())

    def reset_joints(self, q: np.ndarray | tuple[float, ...], fingers: float | None = None) -> None:
        """Teleport the arm without physics; resets integration. `fingers` (m, each finger) teleports
        the fingers there too and makes it their target; without it they stay where they are.

        The fingers of a closed grasp stall on the object, short of their target (0, shut): teleporting
        them to the target sank them into the held object, and the contact solver then pushed it out
        along the fingers (3 cm in 0.2 s for a lemon after a place-stage viewing pose, which then
        stayed behind when the hand went down to place it)."""
        self._set_arm(np.asarray(q, dtype=float))
        if fingers is not None:
            self._finger_target = fingers
            for j in panda.FINGER_JOINTS:
                pb.resetJointState(self.body, j, fingers, physicsClientId=self._cid)
        self._hold_fingers()

    def solve_ik(self, hand: Pose, iterations: int = 4, restarts: int = 3) -> tuple[np.ndarray, float, float]:
        """Arm joints reaching `hand`, the arm is left there. Returns (q (7,), error m, error rad).

        Starts from the current joints (continuity); if that stalls (error > 2 mm / 0.02 rad), it
        restarts from the home pose and from random joint seeds and keeps the best solution.
        """
        start = self.joint_positions()
        best = self._ik_from(start, hand, iterations)
        rng = np.random.default_rng(0)  # fixed seeds: the same request gives the same arm pose
        seeds = [np.array(panda.HOME_Q)] + [rng.uniform(panda.Q_LOWER, panda.Q_UPPER) for _ in range(restarts - 1)]
        for seed in seeds[:restarts]:
            if best[1] < 2e-3 and best[2] < 2e-2:
                break
            self._set_arm(seed)
            cand = self._ik_from(self.joint_positions(), hand, iterations + 4)
            if cand[1] + 0.1 * cand[2] < best[1] + 0.1 * best[2]:
                best = cand
        self._set_arm(best[0])
        return best

    def _ik_from(self, q: np.ndarray, hand: Pose, iterations: int) -> tuple[np.ndarray, float, float]:
        quat = hand.quat
        dp = dr = float("inf")
        for _ in range(iterations):
            sol = pb.calculateInverseKinematics(
                self.body, panda.HAND_LINK, hand.t.tolist(), quat,
                lowerLimits=list(panda.Q_LOWER) + [0, 0], upperLimits=list(panda.Q_UPPER) + [0.04, 0.04],
                jointRanges=[u - lo for lo, u in zip(panda.Q_LOWER, panda.Q_UPPER)] + [0.04, 0.04],
                restPoses=list(q) + [0.04, 0.04], maxNumIterations=60, residualThreshold=1e-5,
                physicsClientId=self._cid)
            q = np.clip(np.array(sol[:7]), panda.Q_LOWER, panda.Q_UPPER)
            self._set_arm(q)
            now = self.hand_pose()
            dp = float(np.linalg.norm(now.t - hand.t))
            dr = float(np.linalg.norm(rotvec(now.R.T @ hand.R)))
            if dp < 5e-4 and dr < 5e-3:
                break
        return q, dp, dr

    def move_hand_to(self, hand: Pose, duration: float = 0.0, max_step: float = 0.01,
                     restarts: int = 8) -> tuple[float, float]:
        """Move the hand along a straight line/slerp to `hand` (sim kinematics, for primitives).

        Interpolates in pieces of at most `max_step` m / 5*max_step rad, stepping physics for
        `duration` s overall (at least one physics step per piece); `restarts` bounds the IK
        re-seeding per piece (see `solve_ik`). Returns the final (m, rad) error.
        """
        start = self.hand_pose()
        dist = float(np.linalg.norm(hand.t - start.t))
        rot = Rotation.from_matrix(start.R.T @ hand.R)
        ang = float(np.linalg.norm(rot.as_rotvec()))
        n = max(1, math.ceil(max(dist / max_step, ang / (5 * max_step))))
        err = (0.0, 0.0)
        for k in range(1, n + 1):
            a = k / n
            R = start.R @ Rotation.from_rotvec(rot.as_rotvec() * a).as_matrix()
            _, dp, dr = self.solve_ik(Pose(R, start.t + a * (hand.t - start.t)), restarts=restarts)
            err = (dp, dr)
            self._physics.step_time(max(duration / n, self._physics.time_step))
        return err

    # --- internals ------------------------------------------------------------------------------

    def _frame_pose(self) -> Pose:
        return self.camera_pose() if self.config.frame == "camera" else self.tool_pose()

    def _cartesian_substep(self, v: np.ndarray, dt: float) -> None:
        twist = np.zeros(6)
        twist[self._axis_idx] = v
        before = self._frame_pose()
        target = Pose(before.R @ expmap(twist[3:] * dt), before.t + before.R @ twist[:3] * dt)
        hand = target.compose((self._hand_cam if self.config.frame == "camera" else self._hand_tool).inverse())
        self.solve_ik(hand, iterations=3, restarts=1)
        after = self._frame_pose()
        executed = np.concatenate([before.R.T @ (after.t - before.t),
                                   rotvec(before.R.T @ after.R)])
        assert self._integrated is not None
        self._integrated += executed[self._axis_idx]

    def _set_arm(self, q: np.ndarray) -> None:
        for j, qj in zip(panda.ARM_JOINTS, q):
            pb.resetJointState(self.body, j, float(qj), physicsClientId=self._cid)
        self._q_hold = np.asarray(q, dtype=float)
        pb.setJointMotorControlArray(self.body, list(panda.ARM_JOINTS), pb.POSITION_CONTROL,
                                     targetPositions=self._q_hold.tolist(), forces=[2000.0] * 7,
                                     physicsClientId=self._cid)

    def _hold_fingers(self) -> None:
        pb.setJointMotorControlArray(self.body, list(panda.FINGER_JOINTS), pb.POSITION_CONTROL,
                                     targetPositions=[self._finger_target] * 2,
                                     forces=[self.config.gripper_force] * 2, physicsClientId=self._cid)

    def _drive_fingers(self, target: float, max_time: float) -> None:
        self._finger_target = target
        self._hold_fingers()
        steps = max(1, int(max_time / self._physics.time_step))
        last = self.finger_width()
        stalled = 0
        for k in range(steps):
            self._physics.step(1)
            if k % 6 == 5:
                w = self.finger_width()
                stalled = stalled + 1 if abs(w - last) < 2e-4 else 0
                last = w
                if abs(w - 2 * target) < 1e-3 or stalled >= 3:
                    break

    def _attach_contact(self, prefer_body: int | None = None) -> None:
        touch: dict[tuple[int, int], set[int]] = {}  # pinching contacts
        anyhow: dict[tuple[int, int], set[int]] = {}  # all contacts
        closing_axis = self.hand_pose().R[:, 1]
        for finger in (panda.LEFT_FINGER, panda.RIGHT_FINGER):
            for c in pb.getContactPoints(bodyA=self.body, linkIndexA=finger, physicsClientId=self._cid):
                if c[2] in self._physics.static_bodies or c[2] == self.body:
                    continue
                anyhow.setdefault((c[2], c[4]), set()).add(finger)
                # A pinch pushes along the closing axis; a fingertip resting on a plate does not.
                if abs(float(np.dot(c[7], closing_axis))) >= 0.2:
                    touch.setdefault((c[2], c[4]), set()).add(finger)
        width = self.finger_width()
        both = [k for k, f in touch.items() if len(f) == 2]
        preferred_both = [k for k in both if k[0] == prefer_body]
        # The preferred object (the primitive's target) also counts when both fingers touch it
        # at all with the gripper not fully shut (flat objects), or one finger pinches it while
        # the gripper stalled open (awkwardly placed objects). Anything else must be pinched.
        preferred_loose = [k for k, f in anyhow.items() if k[0] == prefer_body and len(f) == 2] if width > 1e-3 else []
        preferred_one = [k for k in touch if k[0] == prefer_body] if width > 0.003 else []
        group = preferred_both or both or preferred_loose or preferred_one
        if not group:
            return
        body, link = group[0]
        hand, obj = self._com_pose(self.body, panda.HAND_LINK), self._com_pose(body, link)
        rel = hand.inverse().compose(obj)  # object frame in the hand frame
        cid = pb.createConstraint(self.body, panda.HAND_LINK, body, link, pb.JOINT_FIXED, [0, 0, 0],
                                  parentFramePosition=rel.t.tolist(), childFramePosition=[0, 0, 0],
                                  parentFrameOrientation=rel.quat, childFrameOrientation=[0, 0, 0, 1],
                                  physicsClientId=self._cid)
        pb.changeConstraint(cid, maxForce=GRASP_HOLD_FORCE, physicsClientId=self._cid)
        self.grasp = Grasp(body, link, cid)

    def pivot_grasp(self) -> bool:
        """Let the held link turn about the gripper point, as a bar handle turns in a pinch: the fixed
        grasp constraint becomes a point-to-point one there. Returns False (and changes nothing) when
        nothing is held.

        The pull primitive uses it for doors: a hand rigidly fixed to a door handle must turn with the
        door, and the wrist can run into its limit well before the door is open (joint 5 at -2.97 rad
        after 20 deg of a closet door, from a servoed start pose)."""
        if self.grasp is None:
            return False
        body, link = self.grasp.body, self.grasp.link
        tool = self.tool_pose().t
        hand, obj = self._com_pose(self.body, panda.HAND_LINK), self._com_pose(body, link)
        pb.removeConstraint(self.grasp.constraint, physicsClientId=self._cid)
        cid = pb.createConstraint(self.body, panda.HAND_LINK, body, link, pb.JOINT_POINT2POINT, [0, 0, 0],
                                  parentFramePosition=(hand.R.T @ (tool - hand.t)).tolist(),
                                  childFramePosition=(obj.R.T @ (tool - obj.t)).tolist(),
                                  physicsClientId=self._cid)
        pb.changeConstraint(cid, maxForce=PIVOT_HOLD_FORCE, physicsClientId=self._cid)
        self.grasp = Grasp(body, link, cid)
        return True

    def _com_pose(self, body: int, link: int) -> Pose:
        """A link's centre-of-mass (inertial) frame in the world: constraint frames are relative to it."""
        if link == -1:
            pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=self._cid)
        else:
            pos, orn = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=self._cid)[:2]
        return Pose.from_pb(pos, orn)

    def release(self) -> None:
        """Remove the grasp constraint (if any) without moving the fingers."""
        if self.grasp is not None:
            pb.removeConstraint(self.grasp.constraint, physicsClientId=self._cid)
            self.grasp = None

    def holding(self) -> tuple[int, int] | None:
        """(body id, link index) of the held object, or None."""
        return None if self.grasp is None else (self.grasp.body, self.grasp.link)
