"""The physics handle the robot and the primitives act through: one PyBullet client, its simulated
clock and its static bodies, and PyBullet's joint-info tuple under field names."""

from __future__ import annotations

from typing import NamedTuple

import pybullet as pb


class JointInfo(NamedTuple):
    """`pybullet.getJointInfo`'s tuple, field by field (names and link names are bytes, as PyBullet
    gives them; limits in rad or m; the frame is relative to the parent link's centre of mass)."""

    index: int
    name: bytes
    type: int
    q_index: int
    u_index: int
    flags: int
    damping: float
    friction: float
    lower_limit: float
    upper_limit: float
    max_force: float
    max_velocity: float
    link_name: bytes
    axis: tuple[float, float, float]
    parent_frame_position: tuple[float, float, float]
    parent_frame_orientation: tuple[float, float, float, float]
    parent_index: int


def joint_info(client: int, body: int, joint: int) -> JointInfo:
    """The joint `joint` of `body` (its index is that of the link it moves)."""
    return JointInfo(*pb.getJointInfo(body, joint, physicsClientId=client))


class Physics:
    """One PyBullet client with its simulated clock.

    The clock counts physics steps; `step_time` carries fractions of a step over to the next call so
    that many short commands add up to the time they asked for. `static_bodies` never move (the table):
    a grasp does not hold them and a primitive's ray looks past them for an object.
    """

    def __init__(self, client: int, time_step: float) -> None:
        if time_step <= 0:
            raise ValueError(f"time_step must be a positive number of seconds, got {time_step}")
        self.client = client
        self.time_step = time_step
        self.steps = 0  # physics steps taken: the simulated clock (`sim_time`)
        self.static_bodies: set[int] = set()
        self._time_debt = 0.0

    def step(self, n: int = 1) -> None:
        """Run `n` physics steps."""
        for _ in range(n):
            pb.stepSimulation(physicsClientId=self.client)
        self.steps += n

    @property
    def sim_time(self) -> float:
        """Simulated seconds since the client was made (physics steps x time step)."""
        return self.steps * self.time_step

    def step_time(self, seconds: float) -> None:
        """Advance physics by `seconds` (fractions of a step carry over to the next call)."""
        self._time_debt += seconds
        n = int(self._time_debt / self.time_step + 1e-9)
        self._time_debt -= n * self.time_step
        self.step(n)
