"""Initial Jacobian by exploratory motions: one small move per controlled DoF, then back."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from langservo.control.jacobian import jacobian_from_pairs
from langservo.control.monitor import Measure, check_error, measure_holding
from langservo.robot import Robot


@dataclass(frozen=True)
class ExploreLimits:
    """Per-DoF limits the exploratory moves obey (the same as the control steps)."""

    max_velocity: np.ndarray  # (dof,)
    max_step: np.ndarray      # (dof,) per tick of dt
    dt: float


def move_by(robot: Robot, increment: np.ndarray, limits: ExploreLimits) -> None:
    """Execute a position increment in ticks of dt, each within the velocity and step limits."""
    per_tick = np.minimum(limits.max_velocity * limits.dt, limits.max_step)
    ticks = max(1, math.ceil(float(np.max(np.abs(increment) / per_tick)) * (1 - 1e-12)))
    velocity = increment / (ticks * limits.dt)
    for _ in range(ticks):
        robot.command_velocity(velocity, limits.dt)


@dataclass
class Exploration:
    """Result of an exploratory estimate. `jacobian` is None when the target was lost meanwhile."""

    jacobian: np.ndarray | None
    moves: int


def _probe(robot: Robot, measure: Measure, q0: np.ndarray, offset: np.ndarray, limits: ExploreLimits,
           samples: int, max_lost_frames: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Move to q0 + offset, measure (e, q), and come back to q0. None when the target was lost there."""
    move_by(robot, q0 + offset - robot.positions(), limits)
    e = measure_holding(robot, measure, limits.dt, max_lost_frames, samples)
    q = robot.positions().astype(float)
    move_by(robot, q0 - robot.positions(), limits)
    return None if e is None else (e, q)


def explore_jacobian(robot: Robot, measure: Measure, base_error: np.ndarray, step: np.ndarray,
                     limits: ExploreLimits, central: bool, samples: int, max_lost_frames: int,
                     halvings: int = 2) -> Exploration:
    """Estimate J (M, dof) from one move of `step[i]` along each DoF i (and -step[i] if `central`).

    Uses the measured position changes (robot.positions()) rather than the commanded ones, and solves
    all pairs by least squares, so a robot that does not move exactly along one axis still gives a
    consistent estimate. The robot returns to its start pose after every probe. A probe that loses
    the target (it left the view) is retried with half the step, up to `halvings` times.
    """
    size = base_error.size
    q0 = robot.positions().astype(float)
    dqs: list[np.ndarray] = []
    des: list[np.ndarray] = []
    moves = 0
    for i in range(robot.dof):
        h = float(step[i])
        for _ in range(halvings + 1):
            unit = np.zeros(robot.dof)
            unit[i] = h
            moves += 1
            plus = _probe(robot, measure, q0, unit, limits, samples, max_lost_frames)
            minus = None
            if plus is not None and central:
                moves += 1
                minus = _probe(robot, measure, q0, -unit, limits, samples, max_lost_frames)
            if plus is not None and (minus is not None or not central):
                break
            h *= 0.5
        else:
            return Exploration(None, moves)
        e_plus, q_plus = check_error(plus[0], size), plus[1]
        if central:
            dqs.append(q_plus - minus[1])
            des.append(e_plus - check_error(minus[0], size))
        else:
            dqs.append(q_plus - q0)
            des.append(e_plus - base_error)
    return Exploration(jacobian_from_pairs(np.stack(dqs, axis=1), np.stack(des, axis=1)), moves)
