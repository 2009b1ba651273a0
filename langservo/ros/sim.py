"""`langservo ros sim`: a suite task's PyBullet scene published as a ROS robot.

Publishes the eye-in-hand camera (rgb8 Image, aligned 32FC1 depth, CameraInfo) at `~camera_rate` and
the joint states; takes twists (camera frame) or joint velocities on the command topic and the gripper
as a std_srvs/SetBool service; `~view_place_target` (Trigger) moves, holding the object, to the place
stage's viewing pose (what a taught pose does on a real arm). Dead-man: a command older than
`~dead_man` s (0.2) stops the arm, as real drivers do.

TEST ONLY (the node never reads them): `~test/ground_truth` (JSON success/reason of the scene),
`~test/masks` + `~test/legend` (ground-truth label masks, with ~test_masks), `~test/camera_off` /
`~test/camera_on` (Trigger: stop / resume the camera publisher, for the camera-lost test).

PyBullet is single-threaded: service calls are queued and run by the main loop between physics steps.
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pybullet as pb
import rospy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, SetBoolResponse, Trigger, TriggerResponse

from langservo.ros import msgs
from langservo.ros.config import CARTESIAN_AXES, SimRobotConfig
from langservo.ros.safety import DeadMan


def _scene_id(task: str) -> str:
    from langservo.pipeline.commands import task_row_for

    return task_row_for(task).id


class SimRobotNode:
    """The simulated arm behind ROS topics and services (see the module docstring)."""

    def __init__(self, cfg: SimRobotConfig) -> None:
        from langservo.pipeline.environment import SimTaskEnvironment
        from langservo.sim import SimConfig, SimWorld
        from langservo.sim.config import SimRobotConfig as ArmConfig

        self.cfg = cfg
        arm = ArmConfig(control_space=cfg.control_space, axes=CARTESIAN_AXES, frame="camera")
        self.world = SimWorld(SimConfig(image_size=cfg.image_size, seed=cfg.seed, robot=arm))
        self.env = SimTaskEnvironment.reset(self.world, _scene_id(cfg.task), cfg.seed, view=cfg.view or None)
        self.robot = self.world.robot
        self.deadman = DeadMan(self.robot.dof, cfg.dead_man, clock=time.time)  # stamps are wall time
        self.camera_on = True
        self._jobs: queue.Queue[tuple[Callable[[], Any], list[Any], threading.Event]] = queue.Queue()
        self._image_pub = rospy.Publisher(cfg.image_topic, Image, queue_size=1)
        # image_transport's layout: the same frames JPEG/PNG-compressed beside the raw topic.
        self._compressed_pub = rospy.Publisher(cfg.image_topic + "/compressed", CompressedImage, queue_size=1)
        self._depth_pub = rospy.Publisher(cfg.depth_topic, Image, queue_size=1)
        self._info_pub = rospy.Publisher(cfg.camera_info_topic, CameraInfo, queue_size=1)
        self._joint_pub = rospy.Publisher(cfg.joint_states_topic, JointState, queue_size=5)
        self._truth_pub = rospy.Publisher("~test/ground_truth", String, queue_size=1, latch=True)
        self._mask_pub = rospy.Publisher("~test/masks", Image, queue_size=5) if cfg.test_masks else None
        scene = self.env.scene
        self.legend = {p: k for k, p in enumerate(x for x in (scene.grasp_prompt, scene.place_prompt) if x)}
        if cfg.test_masks:
            rospy.Publisher("~test/legend", String, queue_size=1, latch=True).publish(String(json.dumps(self.legend)))
        kind = Float64MultiArray if cfg.control_space == "joint" else TwistStamped
        rospy.Subscriber(cfg.command_topic, kind, self._on_command, queue_size=1, tcp_nodelay=True)
        rospy.Service(cfg.gripper_service, SetBool, lambda r: self._queued(lambda: self._grip(bool(r.data))))
        rospy.Service("~view_place_target", Trigger, lambda _r: self._queued(self._view))
        rospy.Service("~test/camera_off", Trigger, lambda _r: self._set_camera(False))
        rospy.Service("~test/camera_on", Trigger, lambda _r: self._set_camera(True))
        self._q_last: tuple[float, np.ndarray] | None = None
        self._ref: Any = None  # the commanded camera pose while moving (see _move)
        rospy.loginfo(f"langservo sim: scene {scene.task.id} ({scene.task.task_text!r}), {scene.view} view, "
                      f"{cfg.control_space} commands on {rospy.resolve_name(cfg.command_topic)}")

    # --- callbacks (rospy threads) ---------------------------------------------------------------
    def _on_command(self, msg: TwistStamped | Float64MultiArray) -> None:
        stamped = isinstance(msg, TwistStamped)
        v = msgs.twist_array(msg) if stamped else np.asarray(msg.data, dtype=float)
        try:
            self.deadman.receive(v, msg.header.stamp.to_sec() if stamped else None)
        except ValueError as exc:
            rospy.logerr_throttle(2.0, f"command ignored: {exc}")

    def _queued(self, job: Callable[[], Any]) -> Any:
        out: list[Any] = []
        done = threading.Event()
        self._jobs.put((job, out, done))
        done.wait()
        return out[0]

    def _set_camera(self, on: bool) -> TriggerResponse:
        self.camera_on = on
        rospy.logwarn(f"TEST: camera publisher {'resumed' if on else 'stopped'}")
        return TriggerResponse(success=True, message=f"camera {'on' if on else 'off'}")

    # --- jobs (main loop) ------------------------------------------------------------------------
    def _grip(self, close: bool) -> SetBoolResponse:
        tool = self.robot.tool_pose().t
        where = f"gripper point at ({tool[0]:.3f}, {tool[1]:.3f}, {tool[2]:.3f}) m"
        if not close:
            self.robot.open_gripper()
            return SetBoolResponse(success=True, message="opened, " + where)
        self.robot.close_gripper()
        held = self.robot.holding() is not None
        return SetBoolResponse(success=held,
                               message=("closed on an object, " if held else "closed on nothing, ") + where)

    def _view(self) -> TriggerResponse:
        r = self.env.view_place_target()
        return TriggerResponse(success=r.ok, message=r.reason)

    # --- main loop -------------------------------------------------------------------------------
    def spin(self) -> None:
        cfg = self.cfg
        last = time.time()
        next_frame = next_joints = next_truth = last
        while not rospy.is_shutdown():
            while not self._jobs.empty():
                # A service call comes after the commands sent before it: they run first, as a real arm
                # has moved until the call (a gripper opened mid-descent would drop the object high).
                now = time.time()
                self._advance(max(last, now - 1.0), now)
                job, out, done = self._jobs.get()
                try:
                    out.append(job())
                finally:
                    done.set()
                last = time.time()  # the job's own motion ran in simulated time
                self._ref = None
            now = time.time()
            self._advance(max(last, now - 1.0), now)  # a loop slower than real time still executes every command
            last = now
            if now >= next_frame:
                if self.camera_on:
                    self._publish_frame(now)
                next_frame = max(next_frame + 1.0 / cfg.camera_rate, now)
            if now >= next_joints:
                self._publish_joints(now)
                next_joints = max(next_joints + 1.0 / cfg.joint_state_rate, now)
            if now >= next_truth:
                self._truth_pub.publish(String(json.dumps(self._truth())))
                next_truth = now + 0.5
            time.sleep(max(0.0, min(next_frame, next_joints) - time.time()) if self._jobs.empty() else 0.0)

    def _truth(self) -> dict:
        """The scene's success and reason, and where its task's objects are (world x, y, z in m)."""
        ok, why = self.env.check()
        scene = self.env.scene
        where = {role: [round(float(x), 4) for x in pb.getBasePositionAndOrientation(
                     o.body, physicsClientId=self.world.client)[0]]
                 for role, o in (("target", scene.target), ("carried", scene.carried)) if o is not None}
        return {"success": ok, "reason": why, "holding": self.robot.holding() is not None, "objects": where}

    def _advance(self, t0: float, t1: float) -> None:
        """Wall time [t0, t1]: each command for the time it counted (dead-man), physics for the rest."""
        was = self.deadman.tripped
        moved = 0.0
        for v, dt in self.deadman.segments(t0, t1):
            if np.any(v != 0):
                self._move(v, dt)
                moved += dt
        if self.deadman.tripped and not was:
            rospy.logwarn(f"dead-man: no command for {self.cfg.dead_man} s, arm stopped")
        if moved == 0.0:
            self._ref = None  # at rest: the next motion starts from where the arm is
        if t1 - t0 > moved:
            self.world.step_time(t1 - t0 - moved)

    def _move(self, v: np.ndarray, dt: float) -> None:
        """Execute velocity `v` for `dt` s. Cartesian: the camera follows a reference pose integrated from
        the commands (IK each 0.05 s), so that, as on a real arm's velocity controller, the IK's residuals
        are made up rather than lost; it restarts from the arm where the arm cannot follow (> 3 cm)."""
        if self.cfg.control_space == "joint":
            self.robot.command_velocity(v, dt)
            return
        from langservo.sim.pose import Pose, expmap

        robot = self.robot
        v = np.clip(v, -robot.velocity_limits(), robot.velocity_limits())
        n = max(1, int(np.ceil(dt / 0.05 - 1e-9)))
        for _ in range(n):
            cam = robot.camera_pose()
            ref = self._ref if self._ref is not None and np.linalg.norm(self._ref.t - cam.t) < 0.03 else cam
            self._ref = Pose(ref.R @ expmap(v[3:] * dt / n), ref.t + ref.R @ v[:3] * (dt / n))
            robot.solve_ik(robot.hand_from_camera(self._ref), iterations=3, restarts=1)
            self.world.step_time(dt / n)

    def _publish_frame(self, now: float) -> None:
        """Camera frames stamped `now`, the wall time the physics has advanced to: a command the node sends
        after `now` is not executed in this frame yet, so the stamp must not claim a later state. The colour
        image goes first: the servo waits for it, depth and masks are matched to it by stamp."""
        stamp = rospy.Time.from_sec(now)
        obs = self.world.observe()
        self.env._obs = obs  # the scene's masks and checks refer to this frame
        frame = self.cfg.camera_frame
        cam = self.world.camera
        self._image_pub.publish(msgs.image_msg(obs.rgb, stamp, frame, "rgb8"))
        if self._mask_pub is not None:
            labels = np.zeros(obs.rgb.shape[:2], np.uint8)
            for phrase, bit in self.legend.items():
                labels[self.world.mask_for(phrase, obs)] |= np.uint8(1 << bit)
            self._mask_pub.publish(msgs.image_msg(labels, stamp, frame, "mono8"))
        if self._depth_pub.get_num_connections() > 0:
            self._depth_pub.publish(msgs.image_msg(obs.depth.astype(np.float32), stamp, frame, "32FC1"))
        self._info_pub.publish(msgs.camera_info_msg(cam.intrinsics, cam.width, cam.height, stamp, frame))
        if self._compressed_pub.get_num_connections() > 0:
            self._compressed_pub.publish(msgs.compressed_msg(obs.rgb, stamp, frame, self.cfg.compressed_format))

    def _publish_joints(self, now: float) -> None:
        """Joint states stamped `now`, the wall time the physics has advanced to (the dead-man test reads
        the stamps)."""
        q = self.robot.joint_positions()
        vel = np.zeros_like(q) if self._q_last is None else (q - self._q_last[1]) / max(now - self._q_last[0], 1e-6)
        self._q_last = (now, q)
        msg = JointState(name=[f"panda_joint{i + 1}" for i in range(len(q))] + ["panda_finger_joint1",
                                                                                "panda_finger_joint2"],
                         position=[float(x) for x in q] + [self.robot.finger_width() / 2] * 2,
                         velocity=[float(x) for x in vel] + [0.0, 0.0])
        msg.header.stamp = rospy.Time.from_sec(now)
        self._joint_pub.publish(msg)


def main(cfg: SimRobotConfig) -> int:
    SimRobotNode(cfg).spin()
    return 0
