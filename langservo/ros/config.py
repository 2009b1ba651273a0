"""Parameters of the ROS node and of the simulated ROS robot (validated frozen dataclasses).

Each field is a private ROS parameter of the same name (`~control_rate`, ...); `from_params` reads
them through any `get(name, default)` (rospy.get_param for ROS 1, a node's parameters for ROS 2).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from langservo.ros.convert import COMPRESSED_FORMATS

PERCEPTIONS = ("model", "classical", "oracle")
CONTROL_SPACES = ("cartesian", "joint")
CARTESIAN_AXES = ("vx", "vy", "vz", "wx", "wy", "wz")


def panda_mount() -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(gripper point, approach direction) in the camera frame of the simulator's Panda mount (the
    paper's hand-eye set-up): what the node assumes unless `~grasp_point` / `~approach` say otherwise."""
    from langservo.sim.camera import CameraConfig, camera_in_hand

    cfg = CameraConfig()
    R_hc, t_hc = camera_in_hand(cfg)
    grasp = R_hc.T @ (np.asarray(cfg.grasp_point) - t_hc)
    approach = R_hc.T @ np.array([0.0, 0.0, 1.0])
    return tuple(round(float(x), 6) for x in grasp), tuple(round(float(x), 6) for x in approach)


_GRASP, _APPROACH = panda_mount()


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class NodeConfig:
    """`langservo ros node` parameters (docs/ros.md lists them with their meaning)."""

    image_topic: str = "camera/color/image_raw"
    compressed: bool = False  # subscribe sensor_msgs/CompressedImage on image_topic + "/compressed"
    depth_topic: str = ""  # aligned depth (32FC1 m / 16UC1 mm); "" = none (fixed approach distances)
    camera_info_topic: str = "camera/color/camera_info"
    joint_states_topic: str = "joint_states"
    command_topic: str = "servo/command"
    command_frame: str = "camera_color_optical_frame"
    control_space: str = "cartesian"
    joint_names: tuple[str, ...] = ()
    control_rate: float = 50.0
    max_linear: float = 0.1
    max_angular: float = 0.6
    max_joint: float = 0.8
    perception: str = "model"
    model_dir: str = ""
    planner: str = "rules"
    image_width: int = 0  # 0: the first frame's size
    image_height: int = 0
    max_image_age: float = 0.5
    test_oracle: bool = False  # TEST ONLY: allows perception "oracle" (masks from masks_topic)
    masks_topic: str = ""  # mono8 label masks (bit per phrase) for oracle (test) / classical (annotation)
    masks_legend_topic: str = ""  # std_msgs/String JSON {phrase: bit}
    gripper_service: str = "gripper"  # std_srvs/SetBool: True closes, False opens
    gripper_open_service: str = ""  # std_srvs/Trigger pair, used instead when both are set
    gripper_close_service: str = ""
    view_service: str = ""  # std_srvs/Trigger moving to the place stage's viewing pose; "" = a timed lift
    fov_deg: float = 70.0  # vertical field of view when no CameraInfo arrives
    grasp_point: tuple[float, ...] = _GRASP  # gripper point in the camera frame (m), hand-eye calibration
    approach: tuple[float, ...] = _APPROACH  # the fingers' approach direction in the camera frame
    approach_distance: float = 0.2  # m from the camera to the object when there is no depth image
    grasp_reach: float = 0.015  # m past the seen surface the gripper point goes
    pregrasp: float = 0.06
    lift: float = 0.15
    place_clearance: float = 0.02
    retreat: float = 0.08
    primitive_speed: float = 0.08  # m/s of the primitives' timed motions
    threads: int = 0  # torch threads for the model (0: half the cores)

    def __post_init__(self) -> None:
        _check(self.control_space in CONTROL_SPACES,
               f"~control_space must be one of {CONTROL_SPACES}, got {self.control_space!r}")
        _check(self.perception in PERCEPTIONS, f"~perception must be one of {PERCEPTIONS}, got {self.perception!r}")
        _check(self.perception != "oracle" or self.test_oracle,
               "~perception oracle reads ground-truth masks and exists for tests only; on a robot use model "
               "(or classical with an annotation on ~masks_topic); tests set ~test_oracle true")
        _check(self.perception == "model" or bool(self.masks_topic),
               f"~perception {self.perception} needs ~masks_topic (label masks) and ~masks_legend_topic")
        _check(self.planner in ("rules", "llm"), f"~planner must be rules or llm, got {self.planner!r}")
        _check(self.control_space != "joint" or len(self.joint_names) > 0,
               "~control_space joint needs ~joint_names (the controlled joints, in command order)")
        for name in ("control_rate", "max_linear", "max_angular", "max_joint", "max_image_age", "fov_deg",
                     "approach_distance", "primitive_speed"):
            _check(float(getattr(self, name)) > 0, f"~{name} must be > 0, got {getattr(self, name)}")
        _check(self.image_width >= 0 and self.image_height >= 0, "~image_width/~image_height must be >= 0")
        _check(len(self.grasp_point) == 3 and len(self.approach) == 3, "~grasp_point and ~approach need 3 numbers")
        _check(float(np.linalg.norm(self.approach)) > 0.1, "~approach must be a direction (non-zero)")
        _check(bool(self.gripper_service) or bool(self.gripper_open_service and self.gripper_close_service),
               "set ~gripper_service (SetBool) or both ~gripper_open_service and ~gripper_close_service (Trigger)")

    @property
    def axes(self) -> tuple[str, ...]:
        return CARTESIAN_AXES if self.control_space == "cartesian" else tuple(self.joint_names)

    @property
    def limits(self) -> np.ndarray:
        if self.control_space == "joint":
            return np.full(len(self.joint_names), self.max_joint)
        return np.array([self.max_linear] * 3 + [self.max_angular] * 3)

    @property
    def expected_size(self) -> tuple[int, int] | None:
        return (self.image_width, self.image_height) if self.image_width and self.image_height else None


@dataclass(frozen=True)
class SimRobotConfig:
    """`langservo ros sim` parameters: which suite scene, how it is published, the dead-man."""

    task: str = "pp01"  # suite row id or task text
    seed: int = 0
    view: str = ""  # "top", "front" or "" (random, as in the suite)
    image_size: int = 160
    camera_rate: float = 10.0
    joint_state_rate: float = 50.0
    dead_man: float = 0.2
    control_space: str = "cartesian"
    image_topic: str = "camera/color/image_raw"
    depth_topic: str = "camera/aligned_depth_to_color/image_raw"
    camera_info_topic: str = "camera/color/camera_info"
    joint_states_topic: str = "joint_states"
    command_topic: str = "servo/command"
    gripper_service: str = "gripper"
    camera_frame: str = "camera_color_optical_frame"
    compressed_format: str = "jpeg"  # of image_topic + "/compressed", encoded only while someone subscribes
    test_masks: bool = False  # TEST ONLY: publish ground-truth label masks on ~test/masks (+ ~test/legend)

    def __post_init__(self) -> None:
        _check(self.control_space in CONTROL_SPACES,
               f"~control_space must be one of {CONTROL_SPACES}, got {self.control_space!r}")
        _check(self.view in ("", "top", "front"), f"~view must be top, front or empty, got {self.view!r}")
        _check(self.compressed_format in COMPRESSED_FORMATS,
               f"~compressed_format must be one of {COMPRESSED_FORMATS}, got {self.compressed_format!r}")
        _check(self.image_size >= 32, f"~image_size must be >= 32 px, got {self.image_size}")
        for name in ("camera_rate", "joint_state_rate", "dead_man"):
            _check(float(getattr(self, name)) > 0, f"~{name} must be > 0, got {getattr(self, name)}")


def from_params(cls: type, get: Callable[[str, Any], Any]) -> Any:
    """An instance of the config dataclass `cls` with each field read as `get(name, default)`."""
    values = {}
    for f in dataclasses.fields(cls):
        default = f.default
        value = get(f.name, list(default) if isinstance(default, tuple) else default)
        if isinstance(default, tuple):
            value = tuple(value)
        elif isinstance(default, bool):
            value = bool(value)
        elif isinstance(default, (int, float)) and not isinstance(value, bool):
            value = type(default)(value)
        elif isinstance(default, str):
            value = str(value)
        values[f.name] = value
    return cls(**values)
