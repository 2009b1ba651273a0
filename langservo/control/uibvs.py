"""Uncalibrated IBVS (Broyden-estimated Jacobian) and its waypoint ("move, wait, measure") variant."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields

import numpy as np

from langservo.control.config import UIBVSConfig, WaypointConfig, per_dof
from langservo.control.explore import ExploreLimits, explore_jacobian
from langservo.control.jacobian import condition_number, damped_pinv, gated_broyden_update, moving_rows
from langservo.control.limits import effective_velocity_limits, move_duration, scale_to_limits
from langservo.control.monitor import (
    Measure,
    ServoMonitor,
    check_error,
    check_tolerance,
    hold_still,
    measure_frames,
)
from langservo.control.noise import ErrorFilter, NoiseEstimator, broyden_weight, exploration_samples
from langservo.control.types import ServoResult, ServoStatus, StepRecord
from langservo.control.view import ImageWindow, border_push, inside_scale, outside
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
    def _gain(self, scaled_error_inf: float) -> float:
        cfg = self.config
        return cfg.adaptive_gain(scaled_error_inf) if cfg.adaptive_gain is not None else cfg.gain

    def _reach(self, scaled_error_inf: float) -> float:
        """The position change per unit of direction one step makes before the limits shorten it."""
        return self._gain(scaled_error_inf) * self.config.dt

    def _apply(self, robot: Robot, direction: np.ndarray, scaled_error_inf: float,
               max_velocity: np.ndarray, max_step: np.ndarray) -> np.ndarray:
        """Execute the Gauss-Newton direction -J^+ e (dof,) as a velocity for one dt; returns it."""
        cfg = self.config
        velocity = scale_to_limits(self._gain(scaled_error_inf) * direction, max_velocity, max_step, cfg.dt)
        robot.command_velocity(velocity, cfg.dt)
        return velocity

    def _step(self, robot: Robot, run: "_Run", e: np.ndarray) -> np.ndarray:
        """The control law on error `e` (M,): command one step, return the command (dof,).

        With an image window, features near the border are pushed back in and the step is shortened
        so that no predicted feature pixel leaves the image.
        """
        keeping = self.config.view
        target = border_push(e, run.view, keeping) if run.view is not None else e
        scaled_e = target / run.tol
        size = float(np.max(np.abs(scaled_e)))
        direction = -damped_pinv(run.scaled_jacobian(), self.config.damping) @ scaled_e
        if run.view is not None:
            direction = direction * inside_scale(e, run.jacobian @ (self._reach(size) * direction), run.view,
                                                 keeping)
        return self._apply(robot, direction, size, run.max_velocity, run.max_step)

    # --- the loop -----------------------------------------------------------------------------
    def run(self, robot: Robot, measure: Measure, tolerance: np.ndarray,
            on_step: OnStep | None = None, occluded: Callable[[], bool] | None = None,
            view: ImageWindow | None = None, restarted: Callable[[], bool] | None = None) -> ServoResult:
        """Servo until every |e_i| <= tolerance_i for `settle_steps` frames, or a failure.

        Args:
            robot: implements `langservo.robot.Robot`.
            measure: grabs a fresh frame and returns the stacked error (M,) or None when lost.
            tolerance: (M,) per-component thresholds (px for point/line errors, sine for par).
            on_step: called with every `StepRecord` (progress bars, videos).
            occluded: asked after a lost frame: is the target hidden behind something (rather than
                gone)? Then, for up to `max_predicted_frames` frames, the error is predicted from the
                last measurement and the Jacobian and the servo goes on (and may converge) on it.
            view: which error rows are image coordinates and where the image ends: features are then
                kept in view (see `UIBVSConfig.view`), and a target lost out of it is "left_view".
            restarted: asked after each measured frame: does it start afresh (a new segmenter result
                replaced a tracked region)? Its error change is then no motion's doing: no Broyden
                update and no noise sample is taken from it.
        Returns:
            ServoResult; `reason` is a `ServoStatus` ("converged", "settled", "max_iterations",
            "diverged", "target_lost", "left_view", "singular_jacobian", "stalled"). The robot is
            stopped on return.
        """
        run = _Run(self.config, robot, measure, check_tolerance(tolerance), on_step, view)
        failure = run.estimate()
        if failure is not None:
            return run.finish(failure)
        cfg = self.config
        q_last: np.ndarray | None = None
        e_last: np.ndarray | None = None
        predicted = 0  # consecutive predicted frames
        for _ in range(cfg.max_iterations):
            q = robot.positions().astype(float)
            raw = measure()
            if raw is None and q_last is not None and e_last is not None and occluded is not None \
                    and predicted < cfg.max_predicted_frames and occluded():
                predicted += 1
                run.result.predicted_frames += 1
                dq = q - q_last
                e = e_last + run.jacobian @ dq
                status = run.monitor.on_error(e)
                if status is not None and status != ServoStatus.STALLED:  # a stall needs measurements
                    run.record(e, q, dq, np.zeros(robot.dof), predicted=True)
                    return run.finish(status)
                run.record(e, q, dq, self._step(robot, run, e), predicted=True)
                continue
            if raw is None:
                status = run.monitor.on_lost()
                if status is None and cfg.coast_lost and q_last is not None and e_last is not None:
                    # Coast: step on e_k + J (q - q_k) without asking the monitor (no convergence on it).
                    command = self._step(robot, run, e_last + run.jacobian @ (q - q_last))
                else:
                    command = hold_still(robot, cfg.dt)
                run.record(None, q, np.zeros(robot.dof), command)
                if status is not None:
                    return run.finish(status)
                continue
            predicted = 0
            e = check_error(raw, run.tol.size)
            run.result.final_error = e
            dq = q - q_last if q_last is not None else np.zeros(robot.dof)
            jump = restarted is not None and restarted()
            seen = run.observe(e, dq, None if jump else e_last)  # filtered (noise-handling) or as measured
            if q_last is not None and not jump and not run.update(dq, e - e_last):
                # Updates kept making J ill-conditioned: the true J changed; explore afresh.
                failure = run.reestimate()
                if failure is not None:
                    return run.finish(failure)
                q_last = e_last = None
                continue
            q_last, e_last = q, e
            run.last_seen = (q, e)
            status = run.monitor.on_error(seen, run.sigma(), e)
            wrong_jacobian = status == ServoStatus.STALLED or (status == ServoStatus.DIVERGED
                                                              and cfg.reexplore_on_divergence)
            if wrong_jacobian and run.result.reestimations < cfg.max_reestimations:
                # No progress, or the error keeps growing: the Jacobian is off. Explore afresh from
                # here (counts as a re-estimation).
                run.record(e, q, dq, np.zeros(robot.dof))
                failure = run.reestimate()
                if failure is not None:
                    return run.finish(failure)
                run.monitor.reset_stall()  # (a new estimate forgets the divergence history itself)
                q_last = e_last = None
                continue
            if status is not None:
                run.record(e, q, dq, np.zeros(robot.dof))
                return run.finish(status)
            run.record(e, q, dq, self._step(robot, run, seen))
        return run.finish(ServoStatus.MAX_ITERATIONS)


class _Run:
    """State of one UIBVS run: limits, the Jacobian estimate with its guard, monitor and result."""

    def __init__(self, cfg: UIBVSConfig, robot: Robot, measure: Measure, tol: np.ndarray,
                 on_step: OnStep | None, view: ImageWindow | None = None) -> None:
        dof = robot.dof
        self.cfg, self.robot, self.measure, self.tol, self.on_step = cfg, robot, measure, tol, on_step
        self.max_velocity = effective_velocity_limits(robot.velocity_limits(),
                                                      per_dof(cfg.max_velocity, dof, "max_velocity"))
        self.max_step = per_dof(cfg.max_step, dof, "max_step")
        self.explore_step = per_dof(cfg.explore_step, dof, "explore_step")
        self.monitor = ServoMonitor(tol, cfg.settle_steps, cfg.divergence_steps, cfg.divergence_margin,
                                    cfg.max_lost_frames, cfg.stall_steps, cfg.stall_ratio, cfg.noise)
        self.noise = NoiseEstimator(cfg.noise, tol) if cfg.noise is not None else None
        self.filter = ErrorFilter(cfg.noise, tol) if cfg.noise is not None else None
        self.view = view.check(tol.size) if view is not None else None
        self.last_seen: tuple[np.ndarray, np.ndarray] | None = None  # (q, e) of the last measured frame
        self.result = ServoResult(converged=False, reason=ServoStatus.MAX_ITERATIONS, iterations=0)
        self.jacobian = np.zeros((tol.size, dof))
        self.rejected = 0

    def scaled_jacobian(self) -> np.ndarray:
        """J with each row divided by its tolerance: the system the guard and the control law use."""
        return self.jacobian / self.tol[:, None]

    def estimate(self) -> ServoStatus | None:
        """Exploratory J, re-explored while ill-conditioned and allowed; a failure status or None."""
        cfg = self.cfg
        limits = ExploreLimits(self.max_velocity, self.max_step, cfg.dt)
        while True:
            frames = measure_frames(self.robot, self.measure, cfg.dt, cfg.max_lost_frames, cfg.explore_samples)
            if frames is None:
                return ServoStatus.TARGET_LOST
            base = check_error(np.mean(frames, axis=0), self.tol.size)
            samples = cfg.explore_samples
            if self.noise is not None and cfg.noise is not None:
                self.noise.observe_still([check_error(f, self.tol.size) for f in frames])
                samples = exploration_samples(cfg.noise, samples, self.sigma())
            found = explore_jacobian(self.robot, self.measure, base, self.explore_step,
                                     limits, cfg.explore_central, samples, cfg.max_lost_frames)
            self.result.exploration_moves += found.moves
            if found.jacobian is None:
                return ServoStatus.TARGET_LOST
            if condition_number(moving_rows(found.jacobian / self.tol[:, None])) <= cfg.max_condition:
                self.jacobian = self.result.jacobian = found.jacobian
                self.rejected = 0
                self.monitor.reset_motion()
                if self.filter is not None:
                    self.filter.reset()
                return None
            if self.result.reestimations >= cfg.max_reestimations:
                return ServoStatus.SINGULAR_JACOBIAN
            self.result.reestimations += 1

    def reestimate(self) -> ServoStatus | None:
        """One more exploration if the budget allows, else SINGULAR_JACOBIAN."""
        if self.result.reestimations >= self.cfg.max_reestimations:
            return ServoStatus.SINGULAR_JACOBIAN
        self.result.reestimations += 1
        return self.estimate()

    def sigma(self) -> float:
        """The measurement noise in tolerance units (0 without noise handling)."""
        return self.noise.sigma() if self.noise is not None else 0.0

    def observe(self, e: np.ndarray, dq: np.ndarray, e_last: np.ndarray | None) -> np.ndarray:
        """Register a measured frame with the noise estimate and filter (before Broyden changes J);
        returns the error the control law and the monitor use."""
        if self.noise is None or self.filter is None:
            return e
        predicted = self.jacobian @ dq
        if e_last is not None:
            self.noise.observe(e - e_last, predicted)
        return self.filter.update(e, predicted, self.noise.sigma())

    def update(self, dq: np.ndarray, de: np.ndarray) -> bool:
        """Guarded Broyden update; False once `max_rejected_updates` in a row were rejected.

        An update that would push cond(J) over `max_condition` is dropped (J reverts to the last
        good estimate). Motions below `broyden_min_step` are skipped: their error change is noise.
        With noise handling, rows are updated only when they moved by `broyden_snr` times the noise of
        a frame difference, and alpha is damped by the motion's signal-to-noise ratio.
        """
        cfg = self.cfg
        if cfg.broyden_alpha <= 0.0 or float(np.linalg.norm(dq)) < max(cfg.broyden_min_step, 1e-12):
            return True
        alpha, min_change, min_observed = cfg.broyden_alpha, cfg.broyden_min_change, None
        if cfg.noise is not None:
            sigma = self.sigma()
            alpha *= broyden_weight(self.jacobian @ dq, de, self.tol, sigma)
            if alpha <= 0.0:
                return True
            # A frame difference carries sqrt(2) sigma of noise; an observed change alone must exceed it
            # by a further 3 sigma of that (else the gate picks the rows the noise moved most).
            min_change = max(min_change, cfg.noise.broyden_snr * np.sqrt(2.0) * sigma)
            min_observed = (min_change + 3.0 * np.sqrt(2.0) * sigma) * self.tol
        candidate, _ = gated_broyden_update(self.jacobian, dq, de, alpha, min_change * self.tol, min_observed)
        if condition_number(moving_rows(candidate / self.tol[:, None])) <= cfg.max_condition:
            self.jacobian = self.result.jacobian = candidate
            self.rejected = 0
            return True
        self.rejected += 1
        return self.rejected < cfg.max_rejected_updates

    def record(self, error: np.ndarray | None, q: np.ndarray, dq: np.ndarray, command: np.ndarray,
               predicted: bool = False) -> None:
        norm = float(np.linalg.norm(error)) if error is not None else float("nan")
        cond = condition_number(moving_rows(self.scaled_jacobian()))
        step = StepRecord(len(self.result.history), error, norm, cond, q, dq, command, error is None, predicted)
        self.result.history.append(step)
        if self.on_step is not None:
            self.on_step(step)

    def finish(self, status: ServoStatus) -> ServoResult:
        self.robot.stop()
        if status == ServoStatus.TARGET_LOST and self.view is not None and self.last_seen is not None:
            # Left the view: last seen in the border band, or predicted out of the image since.
            q, e = self.last_seen
            if outside(e, self.view, self.cfg.view.margin_px) or \
                    outside(e + self.jacobian @ (self.robot.positions() - q), self.view):
                status = ServoStatus.LEFT_VIEW
        self.result.converged = status in (ServoStatus.CONVERGED, ServoStatus.SETTLED)
        self.result.reason = status
        self.result.iterations = len(self.result.history)
        return self.result


class WaypointServo(UIBVS):
    """The paper's comparison mode: the same Broyden estimate drives small position increments.

    Each step moves by `step_fraction` of the Gauss-Newton step (limited by `max_step`), at up to the
    velocity limits, then stands still for `settle_time` before the next frame ("move, wait, measure").
    """

    def __init__(self, config: WaypointConfig | UIBVSConfig | None = None) -> None:
        if config is None:
            config = WaypointConfig()
        elif not isinstance(config, WaypointConfig):
            # A plain UIBVSConfig: keep its settings, add the waypoint defaults.
            config = WaypointConfig(**{f.name: getattr(config, f.name) for f in fields(UIBVSConfig)})
        super().__init__(config)

    def _reach(self, scaled_error_inf: float) -> float:
        cfg = self.config
        assert isinstance(cfg, WaypointConfig)
        return cfg.step_fraction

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
