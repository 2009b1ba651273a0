"""Configuration dataclasses of the simulator (defaults reproduce the paper's set-up)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

from langservo.sim.camera import CameraConfig

CartesianFrame = Literal["camera", "tool"]


@dataclass(frozen=True)
class SimRobotConfig:
    """How the controller drives the simulated arm.

    control_space "cartesian": velocities along `axes` (subset of vx, vy, vz, wx, wy, wz; m/s and
    rad/s) in `frame`: "camera" = the eye-in-hand camera frame (x right, y down, z optical axis),
    "tool" = the same axes without the camera's pitch, centred on the gripper point (z along the
    fingers). control_space "joint": the 7 arm joint velocities (rad/s).
    """

    control_space: Literal["cartesian", "joint"] = "cartesian"
    axes: tuple[str, ...] = ("vx", "vy", "vz", "wz")
    frame: CartesianFrame = "camera"
    max_linear: float = 0.1  # m/s
    max_angular: float = 0.6  # rad/s
    max_joint: float = 0.8  # rad/s
    ik_substep: float = 1 / 20  # s of motion per inverse-kinematics update inside command_velocity
    gripper_force: float = 40.0  # N per finger
    hold_with_constraint: bool = True  # see SimRobot.close_gripper

    def __post_init__(self) -> None:
        valid = ("vx", "vy", "vz", "wx", "wy", "wz")
        if self.control_space == "cartesian":
            bad = [a for a in self.axes if a not in valid]
            if bad or not self.axes or len(set(self.axes)) != len(self.axes):
                raise ValueError(f"axes must be distinct names from {valid}, got {self.axes}")
        if self.control_space not in ("cartesian", "joint"):
            raise ValueError(f"control_space must be 'cartesian' or 'joint', got {self.control_space!r}")
        if self.frame not in ("camera", "tool"):
            raise ValueError(f"frame must be 'camera' or 'tool', got {self.frame!r}")


@dataclass(frozen=True)
class SimConfig:
    """World configuration. `image_size` sets a square camera unless `camera` is given."""

    image_size: int = 336
    camera: CameraConfig | None = None
    seed: int = 0
    time_step: float = 1 / 240  # s per physics step
    render_arm: bool = False  # arm links 0..7 are behind the eye-in-hand camera; skip their meshes
    shadows: bool = False
    analytic_table: bool = True  # draw the table top by ray casting instead of TinyRenderer (2x faster)
    cache_dir: str | None = None  # generated URDFs; default: $LANGSERVO_SIM_CACHE or a temp folder
    table_rgba: tuple[float, float, float, float] = (0.72, 0.6, 0.48, 1.0)
    settle_steps: int = 60  # physics steps after placing objects
    robot: SimRobotConfig = field(default_factory=SimRobotConfig)

    def __post_init__(self) -> None:
        if self.camera is None and self.image_size < 8:
            raise ValueError(f"image_size must be >= 8, got {self.image_size}")
        if not 0 < self.time_step <= 0.02:
            raise ValueError(f"time_step must be in (0, 0.02] s, got {self.time_step}")

    @property
    def camera_config(self) -> CameraConfig:
        if self.camera is not None:
            return self.camera
        return replace(CameraConfig(), width=self.image_size, height=self.image_size)
