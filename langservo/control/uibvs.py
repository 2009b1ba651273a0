"""Uncalibrated IBVS (Broyden-estimated Jacobian) and its waypoint ("move, wait, measure") variant."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from langservo.control.config import UIBVSConfig, WaypointConfig, per_dof
from langservo.control.explore import ExploreLimits, explore_jacobian
from langservo.control.jacobian import condition_number, damped_pinv, gated_broyden_update
from langservo.control.limits import effective_velocity_limits, move_duration, scale_to_limits
from langservo.control.monitor import (
    Measure,
    ServoMonitor,
    check_error,
    check_tolerance,
    hold_still,
    measure_holding,
)
from langservo.control.types import ServoResult, ServoStatus, StepRecord
from langservo.robot import Robot

OnStep = Callable[[StepRecord], None]


class UIBVS:
    """e_dot = J_u(q) q_dot with J_u estimated online by Broyden's method; q_dot = -lambda J_u^+ e.

    Works in whatever space the robot declares (joint or Cartesian, any number of DoF): the
    controller only reads `robot.positions()` and sends `robot.command_velocity(qdot, dt)`.
    """

    def __init__(self, config: UIBVSConfig | None = None) -> None:
        self.config = config or UIBVSConfig()

    # --- the step the subclasses change -------------------------------------------------------
    def _apply(self, robot: Robot, direction: np.ndarray, scaled_error_inf: float,
               max_velocity: np.ndarray, max_step: np.ndarray) -> np.ndarray:
        """Execute the Gauss-Newton direction -J^+ e (dof,) as a velocity for one dt; returns it."""
        cfg = self.config
        gain = cfg.adaptive_gain(scaled_error_inf) if cfg.adaptive_gain is not None else cfg.gain
        velocity = scale_to_limits(gain * direction, max_velocity, max_step, cfg.dt)
        robot.command_velocity(velocity, cfg.dt)
        return velocity

    # --- the loop -----------------------------------------------------------------------------
    def run(self, robot: Robot, measure: Measure, tolerance: np.ndarray,
            on_step: OnStep | None = None) -> ServoResult:
        """Servo until every |e_i| <= tolerance_i for `settle_steps` frames, or a failure.

        Args:
            robot: implements `langservo.robot.Robot`.
            measure: grabs a fresh frame and returns the stacked error (M,) or None when lost.
            tolerance: (M,) per-component thresholds (px for point/line errors, sine for par).
            on_step: called with every `StepRecord` (progress bars, videos).
        """
        cfg = self.config
        tol = check_tolerance(tolerance)
        dof = robot.dof
        vmax = effective_velocity_limits(robot.velocity_limits(), per_dof(cfg.max_velocity, dof, "max_velocity"))
        smax = per_dof(cfg.max_step, dof, "max_step")
        step = per_dof(cfg.explore_step, dof, "explore_step")
        limits = ExploreLimits(vmax, smax, cfg.dt)
        monitor = ServoMonitor(tol, cfg.settle_steps, cfg.divergence_steps, cfg.divergence_margin,
                               cfg.max_lost_frames)
        result = ServoResult(converged=False, reason=ServoStatus.MAX_ITERATIONS, iterations=0)

        def finish(status: ServoStatus) -> ServoResult:
            robot.stop()
            result.converged = status == ServoStatus.CONVERGED
            result.reason = status
            result.iterations = len(result.history)
            return result

        def estimate() -> tuple[np.ndarray | None, ServoStatus | None]:
            """Explore (re-estimating while ill-conditioned and allowed); J or a failure status."""
            while True:
                base = measure_holding(robot, measure, cfg.dt, cfg.max_lost_frames, cfg.explore_samples)
                if base is None:
                    return None, ServoStatus.TARGET_LOST
                base = check_error(base, tol.size)
                found = explore_jacobian(robot, measure, base, step, limits, cfg.explore_central,
                                         cfg.explore_samples, cfg.max_lost_frames)
                result.exploration_moves += found.moves
                if found.jacobian is None:
                    return None, ServoStatus.TARGET_LOST
                if condition_number(found.jacobian / tol[:, None]) <= cfg.max_condition:
                    return found.jacobian, None
                if result.reestimations >= cfg.max_reestimations:
                    return None, ServoStatus.SINGULAR_JACOBIAN
                result.reestimations += 1

        jacobian, failure = estimate()
        if failure is not None:
            return finish(failure)
        result.jacobian = jacobian
        q_last: np.ndarray | None = None
        e_last: np.ndarray | None = None
        rejected = 0
        for iteration in range(cfg.max_iterations):
            q = robot.positions().astype(float)
            raw = measure()
            if raw is None:
                command = hold_still(robot, cfg.dt)
                self._record(result, on_step, StepRecord(
                    iteration, None, float("nan"), condition_number(jacobian / tol[:, None]), q,
                    np.zeros(dof), command, True))
                status = monitor.on_lost()
                if status is not None:
                    return finish(status)
                continue
            e = check_error(raw, tol.size)
            result.final_error = e
            dq = q - q_last if q_last is not None else np.zeros(dof)
            if (q_last is not None and cfg.broyden_alpha > 0.0
                    and float(np.linalg.norm(dq)) >= max(cfg.broyden_min_step, 1e-12)):
                candidate, _ = gated_broyden_update(jacobian, dq, e - e_last, cfg.broyden_alpha,
                                                    cfg.broyden_min_change * tol)
                if condition_number(candidate / tol[:, None]) <= cfg.max_condition:
                    jacobian, rejected = candidate, 0
                else:
                    # Keep the last good estimate; persistent rejection means J really changed.
                    rejected += 1
                    if rejected >= cfg.max_rejected_updates:
                        if result.reestimations >= cfg.max_reestimations:
                            return finish(ServoStatus.SINGULAR_JACOBIAN)
                        result.reestimations += 1
                        jacobian, failure = estimate()
                        if failure is not None:
                            return finish(failure)
                        rejected = 0
                        monitor.reset_motion()
                        q_last = e_last = None
                        continue
            result.jacobian = jacobian
            q_last, e_last = q, e
            scaled_j = jacobian / tol[:, None]
            cond = condition_number(scaled_j)
            status = monitor.on_error(e)
            if status is not None:
                self._record(result, on_step, StepRecord(
                    iteration, e, float(np.linalg.norm(e)), cond, q, dq, np.zeros(dof), False))
                return finish(status)
            scaled_e = e / tol
            direction = -damped_pinv(scaled_j, cfg.damping) @ scaled_e
            command = self._apply(robot, direction, float(np.max(np.abs(scaled_e))), vmax, smax)
            self._record(result, on_step, StepRecord(
                iteration, e, float(np.linalg.norm(e)), cond, q, dq, command, False))
        return finish(ServoStatus.MAX_ITERATIONS)

    @staticmethod
    def _record(result: ServoResult, on_step: OnStep | None, record: StepRecord) -> None:
        result.history.append(record)
        if on_step is not None:
            on_step(record)


class WaypointServo(UIBVS):
    """The paper's comparison mode: the same Broyden estimate drives small position increments.

    Each step moves by `step_fraction` of the Gauss-Newton step (limited by `max_step`), at up to the
    velocity limits, then stands still for `settle_time` before the next frame ("move, wait, measure").
    """

    def __init__(self, config: WaypointConfig | None = None) -> None:
        super().__init__(config or WaypointConfig())

    def _apply(self, robot: Robot, direction: np.ndarray, scaled_error_inf: float,
               max_velocity: np.ndarray, max_step: np.ndarray) -> np.ndarray:
        cfg = self.config
        assert isinstance(cfg, WaypointConfig)
        increment = cfg.step_fraction * direction
        # Per-DoF step limit by uniform scaling (dt = 1 turns scale_to_limits into a pure step bound).
        increment = scale_to_limits(increment, np.full_like(max_step, np.inf), max_step, 1.0)
        duration = move_duration(increment, max_velocity, cfg.dt)
        velocity = increment / duration
        robot.command_velocity(velocity, duration)
        if cfg.settle_time > 0:
            robot.command_velocity(np.zeros_like(velocity), cfg.settle_time)
        return velocity
