"""`langservo ros node`: the servo system as a ROS 1 node (rospy glue over `bridge` and `safety`).

Topics (names relative to the node's namespace unless they start with "/" or "~"): see docs/ros.md.
A task in words on `~task` (std_msgs/String) runs in a worker thread: plan, servo, primitives; the
result goes to `~result` (latched JSON), progress to `~progress`, the overlay to `~overlay` and the
error vector to `~error`. `~cancel` (std_srvs/Trigger) stops the arm and ends the task.
"""

from __future__ import annotations

import json
import threading
import time
import traceback
from typing import Any

import numpy as np
import rospy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger, TriggerResponse

from langservo.ros import msgs
from langservo.ros.bridge import BridgeRobot, BridgeTaskEnvironment, JointStates, LabelMasks, RobotLink
from langservo.ros.config import NodeConfig
from langservo.ros.convert import ImageFormatError, depth_from_fields, mono_from_fields
from langservo.ros.safety import CommandChannel, Frame, FrameBuffer, RunFault


def _service_call(name: str, kind: type, *args: Any) -> Any:
    try:
        rospy.wait_for_service(name, timeout=5.0)
        return rospy.ServiceProxy(name, kind)(*args)
    except (rospy.ROSException, rospy.ServiceException) as exc:
        raise RunFault(f"service {name} failed: {exc}") from exc


class ServoNode:
    """Subscriptions, publishers, services and the task worker of `langservo ros node`."""

    def __init__(self, config: NodeConfig) -> None:
        self.cfg = c = config
        self.frames = FrameBuffer()
        self.joints = JointStates()
        self.masks = LabelMasks() if c.masks_topic else None
        self._K: np.ndarray | None = None
        self._depths: dict[float, np.ndarray] = {}
        joint = c.control_space == "joint"
        self._cmd_pub = rospy.Publisher(c.command_topic, Float64MultiArray if joint else TwistStamped,
                                        queue_size=1, tcp_nodelay=True)
        self.channel = CommandChannel(c.limits, self.frames, self._publish_command, c.max_image_age, log=rospy.logwarn)
        link = RobotLink(self._gripper, self._view if c.view_service else None)
        self.robot = BridgeRobot(c, self.channel, self.joints, link)
        self.env = BridgeTaskEnvironment(c, self.robot, self.frames, self.masks, lambda: self._K)
        self._result_pub = rospy.Publisher("~result", String, queue_size=10, latch=True)
        self._progress_pub = rospy.Publisher("~progress", String, queue_size=50)
        self._overlay_pub = rospy.Publisher("~overlay", Image, queue_size=1)
        self._error_pub = rospy.Publisher("~error", Float64MultiArray, queue_size=10)
        self.perception = self._perception()
        self.planner = self._planner()
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._subscribe()
        rospy.Service("~cancel", Trigger, self._on_cancel)
        self._timer = rospy.Timer(rospy.Duration(1.0 / c.control_rate), lambda _e: self.channel.tick())
        rospy.on_shutdown(self._on_shutdown)
        rospy.loginfo(f"langservo node ready: {c.control_space} commands on {self._cmd_pub.resolved_name}, "
                      f"camera {rospy.resolve_name(self.image_topic)}, perception {c.perception}")

    @property
    def image_topic(self) -> str:
        """The camera topic subscribed: image_transport's compressed topic beside the raw one when asked."""
        return self.cfg.image_topic + ("/compressed" if self.cfg.compressed else "")

    # --- set-up ---------------------------------------------------------------------------------
    def _perception(self) -> Any:
        from langservo.pipeline.perception_setup import PerceptionFactory

        factory = PerceptionFactory(self.cfg.perception, self.cfg.model_dir or None, threads=self.cfg.threads or None)
        return factory.prepare().for_env(self.env)

    def _planner(self) -> Any:
        from langservo.planning import make_planner

        return make_planner(self.cfg.planner)

    def _subscribe(self) -> None:
        c = self.cfg
        # tcp_nodelay: a frame's last TCP segment must not wait for the previous one's ACK (Nagle); the
        # servo waits for a fresh frame after every motion, so each frame's delay is a step's delay.
        fast = {"buff_size": 2 ** 24, "tcp_nodelay": True}
        rospy.Subscriber(self.image_topic, CompressedImage if c.compressed else Image, self._on_image, queue_size=1,
                         **fast)
        if c.depth_topic:
            rospy.Subscriber(c.depth_topic, Image, self._on_depth, queue_size=2, **fast)
        if c.camera_info_topic:
            rospy.Subscriber(c.camera_info_topic, CameraInfo, self._on_info, queue_size=1)
        rospy.Subscriber(c.joint_states_topic, JointState, self._on_joints, queue_size=5, tcp_nodelay=True)
        if self.masks is not None:
            rospy.Subscriber(c.masks_topic, Image, self._on_masks, queue_size=5, **fast)
            rospy.Subscriber(c.masks_legend_topic, String, self._on_legend, queue_size=1)
        rospy.Subscriber("~task", String, self._on_task, queue_size=1)

    # --- callbacks ------------------------------------------------------------------------------
    def _on_image(self, msg: Image | CompressedImage) -> None:
        try:
            rgb = msgs.rgb_of(msg, self.cfg.expected_size)
        except ImageFormatError as exc:
            rospy.logerr(f"malformed camera image on {rospy.resolve_name(self.image_topic)}: {exc}")
            self.channel.zero(f"malformed camera image: {exc}")
            return
        stamp = msg.header.stamp.to_sec()
        depth = self._depths.get(stamp)
        if depth is None and self._depths:
            depth = self._depths[max(self._depths)]
        if depth is not None and depth.shape != rgb.shape[:2]:
            depth = None
        self.frames.put(Frame(rgb, stamp, time.monotonic(), depth))

    def _on_depth(self, msg: Image) -> None:
        try:
            depth = depth_from_fields(msgs.fields(msg))
        except ImageFormatError as exc:
            rospy.logerr_throttle(5.0, f"depth image ignored: {exc}")
            return
        stamp = msg.header.stamp.to_sec()
        self._depths[stamp] = depth
        newest = self.frames.newest()
        if newest is not None and newest.stamp == stamp and depth.shape == newest.rgb.shape[:2]:
            newest.depth = depth  # the colour frame came first (cameras publish both, in either order)
        for old in sorted(self._depths)[:-5]:
            self._depths.pop(old, None)

    def _on_info(self, msg: CameraInfo) -> None:
        K = np.array(msg.K, dtype=float).reshape(3, 3)
        if K[0, 0] > 0 and K[1, 1] > 0:
            self._K = K

    def _on_joints(self, msg: JointState) -> None:
        self.joints.update(list(msg.name), list(msg.position))

    def _on_masks(self, msg: Image) -> None:
        assert self.masks is not None
        try:
            self.masks.put(msg.header.stamp.to_sec(), mono_from_fields(msgs.fields(msg)))
        except ImageFormatError as exc:
            rospy.logerr_throttle(5.0, f"label mask ignored: {exc}")

    def _on_legend(self, msg: String) -> None:
        assert self.masks is not None
        try:
            self.masks.set_legend(json.loads(msg.data))
        except (ValueError, TypeError, AttributeError) as exc:
            rospy.logerr(f"mask legend is not JSON {{phrase: bit}}: {exc}")

    def _on_cancel(self, _req: Any) -> TriggerResponse:
        running = self._worker is not None and self._worker.is_alive()
        self.channel.zero("cancelled (~cancel)")
        return TriggerResponse(success=running, message="cancelled the running task" if running else "no task ran")

    def _on_shutdown(self) -> None:
        self.channel.zero("node shutting down")
        for _ in range(3):
            self._publish_command(np.zeros(self.channel.dof))

    # --- robot calls ----------------------------------------------------------------------------
    def _publish_command(self, v: np.ndarray) -> None:
        msg = (msgs.array_msg(v, "joint_velocity") if self.cfg.control_space == "joint"
               else msgs.twist_msg(v, rospy.Time.now(), self.cfg.command_frame))
        try:
            self._cmd_pub.publish(msg)
        except rospy.ROSException:
            # Once shutdown is asked the topics close, the timer may still tick: the robot's dead-man holds it.
            if not rospy.core.is_shutdown_requested():
                raise

    def _gripper(self, close: bool) -> tuple[bool, str]:
        c = self.cfg
        if c.gripper_open_service and c.gripper_close_service:
            r = _service_call(c.gripper_close_service if close else c.gripper_open_service, Trigger)
        else:
            r = _service_call(c.gripper_service, SetBool, close)
        return bool(r.success), str(r.message)

    def _view(self) -> tuple[bool, str]:
        r = _service_call(self.cfg.view_service, Trigger)
        return bool(r.success), str(r.message)

    # --- tasks ----------------------------------------------------------------------------------
    def _on_task(self, msg: String) -> None:
        text = msg.data.strip()
        with self._lock:
            if self._worker is not None and self._worker.is_alive():
                self._publish_result({"task": text, "success": False, "reason": "busy: a task is running (~cancel it)"})
                return
            self.channel.clear()
            self._worker = threading.Thread(target=self._run, args=(text,), name="langservo-task", daemon=True)
            self._worker.start()

    def _run(self, text: str) -> None:
        from langservo.pipeline.runner import TaskRunConfig, run_task

        t0 = time.perf_counter()
        self._progress({"event": "start", "task": text})
        try:
            result = run_task(text, self.env, self.perception, self.planner, TaskRunConfig(),
                              on_step=self._on_step, on_stage=self._on_stage)
            out = task_summary(text, result.to_dict(), self.channel.fault)
        except Exception as exc:  # run_task records its own failures; this is the glue's
            out = {"task": text, "success": False, "reason": f"{type(exc).__name__}: {exc}",
                   "traceback": traceback.format_exc()}
        finally:
            self.channel.zero()
        out.setdefault("timings", {})["total_s"] = round(time.perf_counter() - t0, 3)
        self._publish_result(out)

    def _on_step(self, event: Any) -> None:
        self.env.note_maps(event.maps, event.carried)
        r = event.record
        self._progress({"event": "step", "stage": event.stage, "iteration": int(r.iteration), "lost": bool(r.lost),
                        "error_norm": None if not np.isfinite(r.error_norm) else round(float(r.error_norm), 3)})
        if r.error is not None:
            self._error_pub.publish(msgs.array_msg(np.asarray(r.error), event.stage))
        if self._overlay_pub.get_num_connections() > 0:
            from langservo.pipeline.overlay import overlay_frame

            frame = self.env.frame  # stamped as the camera frame it was drawn on, as derived images are
            stamp = rospy.Time.from_sec(frame.stamp) if frame is not None else rospy.Time.now()
            self._overlay_pub.publish(msgs.image_msg(overlay_frame(event), stamp, self.cfg.command_frame))

    def _on_stage(self, stage: Any) -> None:
        self._progress({"event": "stage", **stage_summary(stage.to_dict())})

    def _progress(self, data: dict[str, Any]) -> None:
        self._progress_pub.publish(String(data=json.dumps(data)))

    def _publish_result(self, data: dict[str, Any]) -> None:
        self._result_pub.publish(String(data=json.dumps(data)))
        rospy.loginfo(f"task {data.get('task')!r}: success={data.get('success')} ({data.get('reason')})")


def stage_summary(stage: dict[str, Any]) -> dict[str, Any]:
    """One stage of `StageResult.to_dict()` as the result reports it."""
    servo = stage.get("servo") or {}
    iterations = int(servo.get("iterations", 0))
    return {"stage": stage["name"], "prompts": stage["prompts"], "constraints": stage["constraints"],
            "converged": servo.get("converged"), "servo_reason": servo.get("reason"), "iterations": iterations,
            "primitive": stage.get("primitive"), "duration_s": stage["duration_s"],
            "rate_hz": round(iterations / stage["duration_s"], 2) if stage["duration_s"] > 0 else None}


def task_summary(text: str, result: dict[str, Any], fault: str | None) -> dict[str, Any]:
    """The `~result` JSON of one task: success, reason (a safety stop names itself), stages, timings."""
    reason = result["reason"]
    if fault is not None and not result["success"]:
        reason = fault  # "camera lost: ...", "cancelled (~cancel)", "malformed camera image: ..."
    stages = [stage_summary(s) for s in result["stages"]]
    return {"task": text, "success": bool(result["success"]), "reason": reason,
            "failed_stage": result["failed_stage"], "stages": stages,
            "plan": result.get("plan"),
            "timings": {"run_s": result["duration_s"], **{f"{s['stage']}_s": s["duration_s"] for s in stages}}}


def main(config: NodeConfig) -> int:
    ServoNode(config)
    rospy.spin()
    return 0
