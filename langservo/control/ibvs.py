"""Calibrated IBVS baseline: v = -lambda L^+ e with the analytic interaction matrix L.

Unlike UIBVS this needs camera intrinsics and depth (the caller's `measure` supplies L for the
current frame, e.g. from `interaction.py`), and a robot that takes the camera's velocity screw
(`control_space == "cartesian"`, 6 axes in the camera frame).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from langservo.control.config import IBVSConfig, per_dof
from langservo.control.jacobian import condition_number, damped_pinv
from langservo.control.limits import effective_velocity_limits, scale_to_limits
from langservo.control.monitor import ServoMonitor, check_error, check_tolerance, hold_still
from langservo.control.types import ServoResult, ServoStatus, StepRecord
from langservo.robot import Robot

IBVSMeasure = Callable[[], "tuple[np.ndarray, np.ndarray] | None"]


class CalibratedIBVS:
    """Classical IBVS (Chaumette & Hutchinson 2006): v = -lambda L^+ e in the camera frame."""

    def __init__(self, config: IBVSConfig | None = None) -> None:
        self.config = config or IBVSConfig()

    def run(self, robot: Robot, measure: IBVSMeasure, tolerance: np.ndarray,
            on_step: Callable[[StepRecord], None] | None = None) -> ServoResult:
        """Servo until within tolerance; `measure()` -> (error (M,), L (M, 6)) or None when lost."""
        cfg = self.config
        if robot.control_space != "cartesian" or robot.dof != 6:
            raise ValueError(
                "calibrated IBVS commands the camera velocity screw: the robot must be Cartesian with 6 axes "
                f"(got control_space={robot.control_space!r}, dof={robot.dof})"
            )
        tol = check_tolerance(tolerance)
        vmax = effective_velocity_limits(robot.velocity_limits(), per_dof(cfg.max_velocity, 6, "max_velocity"))
        smax = per_dof(cfg.max_step, 6, "max_step")
        monitor = ServoMonitor(tol, cfg.settle_steps, cfg.divergence_steps, cfg.divergence_margin,
                               cfg.max_lost_frames)
        result = ServoResult(converged=False, reason=ServoStatus.MAX_ITERATIONS, iterations=0)

        def finish(status: ServoStatus) -> ServoResult:
            robot.stop()
            result.converged = status == ServoStatus.CONVERGED
            result.reason = status
            result.iterations = len(result.history)
            return result

        def record(step: StepRecord) -> None:
            result.history.append(step)
            if on_step is not None:
                on_step(step)

        q_last: np.ndarray | None = None
        for iteration in range(cfg.max_iterations):
            q = robot.positions().astype(float)
            got = measure()
            if got is None:
                command = hold_still(robot, cfg.dt)
                record(StepRecord(iteration, None, float("nan"), float("nan"), q, np.zeros(6), command, True))
                status = monitor.on_lost()
                if status is not None:
                    return finish(status)
                continue
            e = check_error(got[0], tol.size)
            interaction = np.asarray(got[1], dtype=float)
            if interaction.shape != (tol.size, 6):
                raise ValueError(f"interaction matrix has shape {interaction.shape}, expected ({tol.size}, 6)")
            result.final_error = e
            result.jacobian = interaction
            dq = q - q_last if q_last is not None else np.zeros(6)
            q_last = q
            scaled_l = interaction / tol[:, None]
            cond = condition_number(scaled_l)
            status = monitor.on_error(e)
            if status is None and cond > cfg.max_condition:
                status = ServoStatus.SINGULAR_JACOBIAN
            if status is not None:
                record(StepRecord(iteration, e, float(np.linalg.norm(e)), cond, q, dq, np.zeros(6), False))
                return finish(status)
            scaled_e = e / tol
            gain = cfg.adaptive_gain(float(np.max(np.abs(scaled_e)))) if cfg.adaptive_gain is not None else cfg.gain
            velocity = scale_to_limits(-gain * damped_pinv(scaled_l, cfg.damping) @ scaled_e, vmax, smax, cfg.dt)
            robot.command_velocity(velocity, cfg.dt)
            record(StepRecord(iteration, e, float(np.linalg.norm(e)), cond, q, dq, velocity, False))
        return finish(ServoStatus.MAX_ITERATIONS)
