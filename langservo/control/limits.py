"""Command limits shared by the controllers: per-DoF velocity and per-step limits."""

from __future__ import annotations

import numpy as np


def scale_to_limits(velocity: np.ndarray, max_velocity: np.ndarray, max_step: np.ndarray, dt: float) -> np.ndarray:
    """Scale `velocity` (dof,) uniformly so that |v_i| <= max_velocity_i and |v_i| dt <= max_step_i.

    Uniform scaling keeps the direction (and hence the predicted error direction) of the command,
    unlike per-axis clipping.
    """
    bound = np.minimum(max_velocity, max_step / dt)
    mag = np.abs(velocity)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.where(mag > 0, bound / mag, np.inf)
    scale = min(1.0, float(np.min(ratios))) if ratios.size else 1.0
    # A hair below the bound so that float round-off never lands on the wrong side.
    return velocity * (scale * (1.0 - 1e-9) if scale < 1.0 else 1.0)


def move_duration(increment: np.ndarray, max_velocity: np.ndarray, dt: float) -> float:
    """Shortest duration (>= dt) over which `increment` can be executed within the velocity limits."""
    needed = float(np.max(np.abs(increment) / max_velocity)) if increment.size else 0.0
    return max(dt, needed * (1.0 + 1e-9))


def effective_velocity_limits(robot_limits: np.ndarray, configured: np.ndarray) -> np.ndarray:
    """The tighter of the robot's and the configuration's velocity limits, checked for sanity."""
    robot_limits = np.asarray(robot_limits, dtype=float)
    if robot_limits.shape != configured.shape:
        raise ValueError(
            f"robot.velocity_limits() has shape {robot_limits.shape}, expected ({configured.size},) = robot.dof"
        )
    if not np.all(robot_limits > 0):
        raise ValueError(f"robot.velocity_limits() must be positive, got {robot_limits.tolist()}")
    return np.minimum(robot_limits, configured)
