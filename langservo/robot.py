"""The robot interface the servo loop sees.

The simulator (`langservo.sim`) implements it, and so would a real-arm driver (ROS or vendor SDK).
The controller only ever talks to this protocol, never to PyBullet, so a real arm plugs in by
implementing these few methods.
"""

from __future__ import annotations

from typing import Literal, Protocol, runtime_checkable

import numpy as np

ControlSpace = Literal["joint", "cartesian"]


@runtime_checkable
class Robot(Protocol):
    """An arm with an eye-in-hand camera and a gripper.

    Controlled coordinates are either joint positions (rad; `control_space == "joint"`) or an
    end-effector pose increment in the camera/tool frame (`"cartesian"`: metres and radians,
    ordered as the robot's `axis_names`). The servo controller works with whichever the robot
    declares, over `dof` coordinates.
    """

    @property
    def control_space(self) -> ControlSpace:
        """Whether `command_velocity` takes joint or Cartesian velocities."""
        ...

    @property
    def axis_names(self) -> tuple[str, ...]:
        """Names of the controlled coordinates, length `dof` (e.g. joint names or "vx", "wz")."""
        ...

    @property
    def dof(self) -> int:
        """Number of controlled coordinates."""
        ...

    def positions(self) -> np.ndarray:
        """Current controlled coordinates, shape (dof,).

        Joint space: joint angles in rad. Cartesian space: the pose integrated along the
        controlled axes since the robot was created (m, rad), so that differences of two readings
        are the motion actually executed (what Broyden's update needs).
        """
        ...

    def velocity_limits(self) -> np.ndarray:
        """Largest allowed |velocity| per coordinate, shape (dof,), rad/s or m/s."""
        ...

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        """Apply `velocity` (shape (dof,)) for `duration` seconds, then hold still. Blocking."""
        ...

    def stop(self) -> None:
        """Stop all motion now."""
        ...

    def camera_image(self) -> np.ndarray:
        """Eye-in-hand RGB image, (H, W, 3) uint8."""
        ...

    def open_gripper(self) -> None:
        """Open the gripper fully. Blocking."""
        ...

    def close_gripper(self) -> None:
        """Close the gripper (until contact). Blocking."""
        ...
