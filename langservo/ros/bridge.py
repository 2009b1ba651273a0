"""A `Robot` and a `TaskEnvironment` fed by middleware callbacks (ROS-agnostic).

The node's glue (ROS 1 `node.py`; a ROS 2 node alike) feeds frames into a `FrameBuffer`, joint
states and label masks into `JointStates` / `LabelMasks`, sends what `CommandChannel.tick` gives at
the control rate, and hands the gripper and viewing-pose calls in as a `RobotLink`. The servo loop
(`pipeline.run_task`) then runs on these objects as on the simulator.

The finishing primitives are timed motions of the camera frame plus gripper calls, computed from the
pixel the servo aligned, the camera intrinsics, the hand-eye geometry (`NodeConfig.grasp_point`,
`approach`) and, when an aligned depth image comes with the frames, the depth seen there.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from langservo.outcome import PrimitiveOutcome
from langservo.ros.config import NodeConfig
from langservo.ros.lowering import lowering, region_radius, seen_depths
from langservo.ros.safety import CommandChannel, Frame, FrameBuffer, RunFault

Pixel = tuple[float, float]
# How long frames that keep arriving may all predate the last motion (latency, a clock offset).
FRESH_TIMEOUT = 5.0
# Oracle perception (tests): how long one frame's label mask may take to come, and how long frames may
# come without one (a node that has just subscribed gets masks seconds after its first frames under load).
MASK_WAIT, MASK_TIMEOUT = 2.0, 10.0


@dataclass(frozen=True)
class RobotLink:
    """Calls into the robot's middleware: `gripper(close) -> (ok, message)` (ok after closing: something
    is held), `view() -> (ok, message)` to the place stage's viewing pose (None: a timed lift)."""

    gripper: Callable[[bool], tuple[bool, str]]
    view: Callable[[], tuple[bool, str]] | None = None


class JointStates:
    """The newest joint positions by name (from sensor_msgs/JointState)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pos: dict[str, float] = {}

    def update(self, names: list[str], positions: list[float]) -> None:
        with self._lock:
            self._pos.update({n: float(p) for n, p in zip(names, positions)})

    def get(self, names: tuple[str, ...]) -> np.ndarray:
        with self._lock:
            missing = [n for n in names if n not in self._pos]
            if missing:
                raise RunFault(f"no joint state for {', '.join(missing)} (check ~joint_states_topic, ~joint_names)")
            return np.array([self._pos[n] for n in names])


def _phrase_key(phrase: str) -> str:
    words = phrase.lower().replace(".", " ").split()
    return " ".join(words[1:] if words[:1] in (["the"], ["a"]) else words)


class LabelMasks:
    """Label masks (mono8, one bit per phrase) by frame stamp, with the legend {phrase: bit}.

    TEST hook for oracle perception (the simulator's ground truth), and the annotation source of
    classical perception (a person's mask of the first frame)."""

    def __init__(self, keep: int = 30) -> None:
        self._cond = threading.Condition()
        self._masks: deque[tuple[float, np.ndarray]] = deque(maxlen=keep)
        self._legend: dict[str, int] = {}

    def set_legend(self, legend: dict[str, int]) -> None:
        with self._cond:
            self._legend = {_phrase_key(k): int(v) for k, v in legend.items()}
            self._cond.notify_all()

    def put(self, stamp: float, labels: np.ndarray) -> None:
        with self._cond:
            self._masks.append((stamp, labels))
            self._cond.notify_all()

    def _labels_at(self, stamp: float) -> np.ndarray | None:
        """The kept mask of the frame stamped `stamp`, or None (call with the condition held)."""
        return next((m for s, m in reversed(self._masks) if abs(s - stamp) < 1e-6), None)

    def wait_for(self, stamp: float, timeout: float) -> bool:
        """Wait until the mask of the frame stamped `stamp` is here (True). False when a later frame's
        mask came without it, or after `timeout` s: it will not come (dropped, or published before this
        node's subscription was connected, as for a run's first frames on a loaded machine)."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                if self._labels_at(stamp) is not None:
                    return True
                if any(s > stamp + 1e-6 for s, _ in self._masks):
                    return False
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)

    def lookup(self, phrase: str, stamp: float, shape: tuple[int, int], timeout: float = 10.0) -> np.ndarray:
        """(H, W) bool mask of `phrase` in the frame stamped `stamp` (all False when it is not known).
        The wait is long: on a loaded machine the latched legend reaches a node that has just subscribed
        seconds after its first frame (a frame whose mask will not come at all is `wait_for`'s case)."""
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                labels = self._labels_at(stamp)
                if labels is not None and self._legend:
                    break
                left = end - time.monotonic()
                if left <= 0:
                    raise RunFault(f"no label mask for the frame stamped {stamp:.3f} (masks topic silent?)")
                self._cond.wait(left)
            bit = self._legend.get(_phrase_key(phrase))
        if bit is None or labels.shape != tuple(shape):
            return np.zeros(shape, dtype=bool)
        return (labels & (1 << bit)) > 0


def intrinsics_for(width: int, height: int, fov_deg: float) -> np.ndarray:
    """K (3, 3) of a square-pixel camera with vertical field of view `fov_deg`, centred principal point."""
    f = (height / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])


class BridgeRobot:
    """`langservo.robot.Robot` over a command channel: velocities are sent by the node's publisher at the
    control rate, `command_velocity` holds one for its duration, then zero.

    Cartesian positions integrate the commanded camera-frame motion (the driver executes the twist it is
    sent); joint positions come from the joint states."""

    def __init__(self, config: NodeConfig, channel: CommandChannel, joints: JointStates, link: RobotLink,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config, self.channel, self.joints, self.link, self.clock = config, channel, joints, link, clock
        self._integrated = np.zeros(len(config.axes))
        self.motion_end = -math.inf  # when the last motion stopped (fresh frames come after it), `clock`
        self.motion_end_stamp = -math.inf  # the same on the wall clock frames are stamped with

    @property
    def control_space(self) -> str:
        return self.config.control_space

    @property
    def axis_names(self) -> tuple[str, ...]:
        return self.config.axes

    @property
    def dof(self) -> int:
        return len(self.config.axes)

    def positions(self) -> np.ndarray:
        if self.control_space == "joint":
            return self.joints.get(self.config.joint_names)
        return self._integrated.copy()

    def velocity_limits(self) -> np.ndarray:
        return self.config.limits.copy()

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        if not (duration >= 0 and math.isfinite(duration)):
            raise ValueError(f"duration must be a finite non-negative number of seconds, got {duration}")
        v = self.channel.set(velocity)
        t0 = self.clock()
        try:
            while (left := t0 + duration - self.clock()) > 0:
                time.sleep(min(left, 0.005))
                if self.channel.fault is not None:
                    raise RunFault(self.channel.fault)
        finally:
            self.channel.zero()
            self.mark_still()
        if self.control_space == "cartesian":
            self._integrated += v * duration

    def mark_still(self) -> None:
        """The arm stopped now: frames used from here on must be taken after this."""
        self.motion_end, self.motion_end_stamp = self.clock(), time.time()

    def move(self, translation: np.ndarray, speed: float, rotation: np.ndarray | None = None,
             angular_speed: float = 0.4) -> None:
        """A timed camera-frame motion: `translation` (3,) m, optional `rotation` (3,) rad (rotation vector)
        at the same time, at most `speed` m/s and `angular_speed` rad/s. Cartesian control only."""
        if self.control_space != "cartesian":
            raise RunFault("the timed primitives need ~control_space cartesian (a twist-controlled arm)")
        t = np.asarray(translation, dtype=float)
        w = np.zeros(3) if rotation is None else np.asarray(rotation, dtype=float)
        duration = max(float(np.linalg.norm(t)) / min(speed, self.config.max_linear),
                       float(np.linalg.norm(w)) / min(angular_speed, self.config.max_angular))
        if duration <= 1e-6:
            return
        self.command_velocity(np.concatenate([t, w]) / duration, duration)

    def stop(self) -> None:
        self.channel.zero()

    def camera_image(self) -> np.ndarray:
        raise RunFault("BridgeRobot.camera_image: frames come through BridgeTaskEnvironment.camera_image")

    def open_gripper(self) -> None:
        self.link.gripper(False)

    def close_gripper(self) -> None:
        self.link.gripper(True)


class BridgeTaskEnvironment:
    """`TaskEnvironment` over a `BridgeRobot`: frames from the buffer, primitives as timed motions."""

    def __init__(self, config: NodeConfig, robot: BridgeRobot, frames: FrameBuffer,
                 masks: LabelMasks | None = None, intrinsics: Callable[[], np.ndarray | None] = lambda: None) -> None:
        self.config, self._robot, self.frames, self.masks = config, robot, frames, masks
        self._intrinsics = intrinsics
        self.frame: Frame | None = None
        self.maps: dict[str, np.ndarray] = {}
        self._holding = False
        self.log: list[str] = []

    # --- TaskEnvironment ------------------------------------------------------------------------
    @property
    def robot(self) -> BridgeRobot:
        return self._robot

    def camera_image(self) -> np.ndarray:
        """The first frame taken after the last motion stopped. Frames that keep arriving but were taken
        before (in transit) are waited through for up to `FRESH_TIMEOUT` s; no frame arriving for
        `max_image_age` s is a lost camera. Oracle perception skips frames whose label masks will not
        come, for up to `MASK_TIMEOUT` s."""
        ch = self._robot.channel
        end = time.monotonic() + FRESH_TIMEOUT
        masks_end = time.monotonic() + MASK_TIMEOUT
        after = self._robot.motion_end
        while True:
            if ch.fault is not None:
                raise RunFault(ch.fault)
            frame = self.frames.wait_after(after, self.config.max_image_age, self._robot.motion_end_stamp)
            if frame is not None and not self._mask_lost(frame):
                break
            if frame is not None:  # oracle: this frame's masks will not come; the next frame's will
                if time.monotonic() > masks_end:
                    raise RunFault(f"no label mask came for any frame in {MASK_TIMEOUT} s (is "
                                   f"{self.config.masks_topic} published for every frame?)")
                after = frame.received + 1e-6
                continue
            age = self.frames.age()
            if age > self.config.max_image_age:
                what = "no camera frame yet" if age == math.inf else f"no camera frame for {age:.2f} s"
                ch.zero(f"camera lost: {what} (max_image_age {self.config.max_image_age} s)")
                raise RunFault(ch.fault or "camera lost")
            if time.monotonic() > end:
                ch.zero(f"camera frames are all stamped before the last motion ended ({FRESH_TIMEOUT} s): "
                        "is the camera's clock in sync with the node's?")
                raise RunFault(ch.fault or "stale camera stamps")
        self.frame = frame
        return frame.rgb

    def _mask_lost(self, frame: Frame) -> bool:
        """Oracle perception reads every frame's label mask: is this frame's lost? (Classical perception
        reads an annotation of a stage's first frame only, so it never waits here.)"""
        if self.masks is None or self.config.perception != "oracle":
            return False
        return not self.masks.wait_for(frame.stamp, MASK_WAIT)

    def mask(self, phrase: str) -> np.ndarray:
        """Label mask of `phrase` in the last frame (oracle: TEST ONLY; classical: the annotation)."""
        if self.masks is None or self.frame is None:
            raise RunFault("no label masks: set ~masks_topic and ~masks_legend_topic")
        return self.masks.lookup(phrase, self.frame.stamp, self.frame.rgb.shape[:2])

    def note_maps(self, maps: dict[str, np.ndarray], carried: np.ndarray | None = None) -> None:
        """The last step's saliency maps by source and the carried object's region (`StepEvent.carried`):
        the primitives read the depths under them."""
        self.maps = dict(maps)
        if carried is not None:
            self.maps["carried"] = carried.astype(np.float32)

    def grasp(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        return self._grasp("grasp", pixel, self.config.lift)

    def pull(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        g = self._grasp("pull", pixel, 0.0)
        if not g.ok:
            return g
        a = self._approach()
        self._robot.move(-a * self.config.lift, self.config.primitive_speed / 2)
        self._gripper(False)
        return PrimitiveOutcome("pull", True, "pull: grasped the handle and pulled back along the approach axis")

    def view_place_target(self) -> PrimitiveOutcome:
        self.maps = {}  # a new view: what the last stage saw is gone
        link = self._robot.link
        if link.view is None:
            self._robot.move(-self._approach() * self.config.lift, self.config.primitive_speed)
            return PrimitiveOutcome("view_place_target", True, "lifted for the place view (no ~view_service)")
        ok, msg = link.view()
        self._after_call()
        return PrimitiveOutcome("view_place_target", bool(ok), msg or "viewing pose service called")

    def place(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        how = self._lower_over(pixel, self.config.place_clearance)
        self._gripper(False)
        self._robot.move(-self._approach() * self.config.retreat, self.config.primitive_speed)
        return PrimitiveOutcome("place", True, f"place: {how} and released")

    def pour(self, pixel: Pixel | None = None) -> PrimitiveOutcome:
        how = self._lower_over(pixel, 0.1)
        self._robot.move(np.zeros(3), self.config.primitive_speed, rotation=np.array([math.radians(125), 0, 0]))
        return PrimitiveOutcome("pour", True, f"pour: {how} and tilted about the fingers' axis")

    def holding(self) -> bool:
        return self._holding

    def check(self) -> tuple[bool, str]:
        return True, "every stage and its primitive ran (a robot cannot check the outcome itself)"

    def describe(self) -> dict[str, Any]:
        c = self.config
        return {"robot": "ros", "control_space": c.control_space, "image_topic": c.image_topic,
                "depth": bool(c.depth_topic), "perception": c.perception}

    # --- geometry -------------------------------------------------------------------------------
    def _approach(self) -> np.ndarray:
        a = np.asarray(self.config.approach, dtype=float)
        return a / np.linalg.norm(a)

    def _K(self, shape: tuple[int, ...]) -> np.ndarray:
        K = self._intrinsics()
        return K if K is not None else intrinsics_for(shape[1], shape[0], self.config.fov_deg)

    def _ray(self, pixel: Pixel | None) -> tuple[np.ndarray, Pixel]:
        """(direction with z = 1 in the camera frame, the pixel) of `pixel` (None: the gripper's (W/2, 4H/5))."""
        if self.frame is None:
            raise RunFault("no camera frame before the primitive")
        h, w = self.frame.rgb.shape[:2]
        u, v = pixel if pixel is not None else (w / 2, 0.8 * h)
        K = self._K(self.frame.rgb.shape)
        return np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0]), (u, v)

    def _gripper(self, close: bool) -> bool:
        ok, msg = self._robot.link.gripper(close)
        self._after_call()
        self.log.append(f"gripper {'close' if close else 'open'}: {msg}")
        self._holding = bool(ok) if close else False
        return bool(ok)

    def _after_call(self) -> None:
        """After a blocking robot call (gripper, viewing pose) move only once a frame taken after it
        came: the camera rule holds for the motions that follow."""
        self._robot.mark_still()
        self.camera_image()

    def _grasp(self, name: str, pixel: Pixel | None, lift: float) -> PrimitiveOutcome:
        """Open, go to `pregrasp` before the point seen at `pixel`, along the approach to `grasp_reach`
        past its surface, close, back out `lift` m along the approach."""
        c = self.config
        self._gripper(False)
        ray, (u, v) = self._ray(pixel)
        g = np.asarray(c.grasp_point, dtype=float)
        z = self._object_depth(self.maps.get("target"), (u, v), g[2])
        a = self._approach()
        goal = ray * z
        self._robot.move(goal - a * c.pregrasp - g, c.primitive_speed)
        self._robot.move(a * c.pregrasp, c.primitive_speed / 2)
        held = self._gripper(True)
        if lift > 0:
            self._robot.move(-a * lift, c.primitive_speed)
        if not held:
            return PrimitiveOutcome(name, False, f"{name}: the gripper closed on nothing ({self.log[-1]}; "
                                                 f"object centre {z:.3f} m deep at ({u:.0f}, {v:.0f}) px)")
        return PrimitiveOutcome(name, True, f"{name}: closed on an object {z:.3f} m away"
                                + (f" and lifted {lift:.2f} m" if lift > 0 else ""))

    def _object_depth(self, saliency: np.ndarray | None, pixel: Pixel, fingertips: float) -> float:
        """Depth (m, along the optical axis) of the centre of what the servo aligned at `pixel`: the median
        depth of the target's region past the fingertips plus its radius (from its image area; at most
        `grasp_reach` + 2 cm), or the depth at the pixel plus `grasp_reach` with no region, or
        `approach_distance` with no depth image."""
        c = self.config
        h, w = self.frame.rgb.shape[:2]
        u, v = pixel
        region = saliency >= 0.5 if saliency is not None and saliency.shape == (h, w) else None
        if region is None or not region.any():
            region = np.zeros((h, w), bool)
            region[max(0, int(v) - 2):int(v) + 3, max(0, int(u) - 2):int(u) + 3] = True
            extra = None
        else:
            extra = region.sum()
        depths = seen_depths(self.frame.depth, region)
        depths = depths[depths > fingertips + 0.005]  # what lies past the fingertips, not the fingers
        if not depths.size:
            return c.approach_distance
        z = float(np.median(depths))
        if extra is None:
            return z + c.grasp_reach
        radius = region_radius(float(extra), z, self._K(self.frame.rgb.shape)[0, 0])
        return z + min(radius, c.grasp_reach + 0.02)

    def _lower_over(self, pixel: Pixel | None, clearance: float) -> str:
        """Move the carried object along the camera ray through `pixel` as `lowering` says (without depth,
        `approach_distance` stands in for the target's); returns what it did, in words."""
        c = self.config
        ray, (u, v) = self._ray(pixel)
        maps = {k: self.maps[k] >= 0.5 for k in ("target", "carried") if self.maps.get(k) is not None}
        g = np.asarray(c.grasp_point, dtype=float)
        low = lowering(self.frame.depth, maps.get("target"), maps.get("carried"), self._K(self.frame.rgb.shape)[0, 0],
                       float(g[2]), clearance, c.approach_distance)
        if low.step > 0:
            self._robot.move(ray * low.step, c.primitive_speed / 2)
        return low.describe((u, v))
