"""Servoing over a subset of a robot's axes, and which axes a stage's constraints need.

The image errors of a stage constrain only some motions: points on the table plane are aligned by
translating across the optical axis (vx, vy); a line orientation (par, l2l) also needs the roll
about it (wz). Servoing the other axes only adds null-space drift to the Broyden estimate, so each
stage drives a `AxisSubsetRobot` view of the arm that holds the remaining axes at zero.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from langservo.geometry.spec import ConstraintSpec
from langservo.robot import ControlSpace, Robot

POINT_AXES: tuple[str, ...] = ("vx", "vy")
ROTATION_AXIS = "wz"
ORIENTING_KINDS = frozenset({"par", "l2l"})


def stage_axes(specs: Sequence[ConstraintSpec], robot: Robot, point_axes: Sequence[str] = POINT_AXES,
               rotation_axis: str = ROTATION_AXIS) -> tuple[str, ...]:
    """Axes to servo for a stage: `point_axes`, plus `rotation_axis` when a constraint orients a line.

    A joint-space robot keeps all its joints (an arm's joints each move the image). Axes the robot
    does not have are an error that names what it has.
    """
    if robot.control_space == "joint":
        return tuple(robot.axis_names)
    wanted = list(point_axes)
    if any(s.kind in ORIENTING_KINDS for s in specs):
        wanted.append(rotation_axis)
    missing = [a for a in wanted if a not in robot.axis_names]
    if missing:
        raise ValueError(
            f"the robot has no Cartesian axes {missing} (it has {list(robot.axis_names)}); "
            "configure it with these axes or servo it in joint space"
        )
    return tuple(wanted)


class AxisSubsetRobot:
    """A `Robot` view of `robot` that moves only `axes`; the others are commanded 0.

    Implements `langservo.robot.Robot`; gripper and camera calls go to the wrapped robot.
    """

    def __init__(self, robot: Robot, axes: Sequence[str]) -> None:
        names = list(robot.axis_names)
        unknown = [a for a in axes if a not in names]
        if unknown or not axes:
            raise ValueError(f"axes {list(axes)} must be a non-empty subset of the robot's axes {names}")
        self.base = robot
        self._axes = tuple(axes)
        self._index = np.array([names.index(a) for a in axes], dtype=int)

    @property
    def control_space(self) -> ControlSpace:
        return self.base.control_space

    @property
    def axis_names(self) -> tuple[str, ...]:
        return self._axes

    @property
    def dof(self) -> int:
        return len(self._axes)

    def positions(self) -> np.ndarray:
        return np.asarray(self.base.positions(), dtype=float)[self._index]

    def velocity_limits(self) -> np.ndarray:
        return np.asarray(self.base.velocity_limits(), dtype=float)[self._index]

    def command_velocity(self, velocity: np.ndarray, duration: float) -> None:
        v = np.asarray(velocity, dtype=float).reshape(-1)
        if v.shape != (self.dof,):
            raise ValueError(f"velocity must have shape ({self.dof},) for axes {self._axes}, got {v.shape}")
        full = np.zeros(self.base.dof)
        full[self._index] = v
        self.base.command_velocity(full, duration)

    def stop(self) -> None:
        self.base.stop()

    def camera_image(self) -> np.ndarray:
        return self.base.camera_image()

    def open_gripper(self) -> None:
        self.base.open_gripper()

    def close_gripper(self) -> None:
        self.base.close_gripper()
