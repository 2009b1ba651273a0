"""Bookkeeping shared by the servo loops: tolerance checks, settling, divergence and lost frames."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from langservo.control.config import NoiseHandling
from langservo.control.types import ServoStatus
from langservo.robot import Robot

Measure = Callable[[], "np.ndarray | None"]


def check_tolerance(tolerance: np.ndarray) -> np.ndarray:
    """(M,) positive finite per-component tolerances."""
    tol = np.asarray(tolerance, dtype=float).reshape(-1)
    if tol.size == 0:
        raise ValueError("tolerance is empty; give one threshold per error component")
    if not np.all(np.isfinite(tol)) or np.any(tol <= 0):
        raise ValueError(f"tolerance must be positive and finite per component, got {tol.tolist()}")
    return tol


def check_error(error: np.ndarray, size: int) -> np.ndarray:
    """The measured error as a float (size,) array, or a clear error when measure() returned junk."""
    e = np.asarray(error, dtype=float).reshape(-1)
    if e.shape != (size,):
        raise ValueError(
            f"measure() returned an error of {e.size} components but tolerance has {size}; "
            "the stacked error and the tolerances must describe the same constraints"
        )
    if not np.all(np.isfinite(e)):
        raise ValueError(f"measure() returned a non-finite error {e.tolist()}; return None for a lost target")
    return e


class ServoMonitor:
    """Tracks settling (all |e_i| <= tol_i for `settle_steps` valid frames), divergence, stalls and loss.

    Divergence is judged on the tolerance-scaled norm ||e / tol||: a step counts as growth only if the
    norm rises by more than `divergence_margin` tolerance units, so measurement noise near the goal
    does not read as divergence. Lost frames neither extend nor break the settling streak: they carry
    no information and the robot holds still during them.

    With `noise` (NoiseHandling) the monitor knows the noise floor: when the mean of the last
    `floor_frames` measured errors is within tolerance up to that mean's own noise (2 sigma / sqrt(n)
    tolerances), the run has SETTLED: what is left of the error is noise, not a wrong Jacobian (whose
    error stays put on average and reads as a stall).
    """

    def __init__(self, tolerance: np.ndarray, settle_steps: int, divergence_steps: int,
                 divergence_margin: float, max_lost_frames: int, stall_steps: int = 0,
                 stall_ratio: float = 0.9, noise: NoiseHandling | None = None) -> None:
        self.tolerance = tolerance
        self.noise = noise
        self._recent: deque[np.ndarray] = deque(maxlen=noise.floor_frames if noise is not None else 1)
        self.stall_steps = stall_steps
        self.stall_ratio = stall_ratio
        self._best: float | None = None
        self._since_best = 0
        self.settle_steps = settle_steps
        self.divergence_steps = divergence_steps
        self.divergence_margin = divergence_margin
        self.max_lost_frames = max_lost_frames
        self._settled = 0
        self._growing = 0
        self._lost = 0
        self._last_norm: float | None = None

    def scaled_norm(self, error: np.ndarray) -> float:
        return float(np.linalg.norm(error / self.tolerance))

    def on_lost(self) -> ServoStatus | None:
        """Register a lost frame; TARGET_LOST once more than `max_lost_frames` in a row."""
        self._lost += 1
        return ServoStatus.TARGET_LOST if self._lost > self.max_lost_frames else None

    def on_error(self, error: np.ndarray, sigma: float = 0.0, measured: np.ndarray | None = None
                 ) -> ServoStatus | None:
        """Register a valid frame: `error` to judge (the filtered one with noise handling), the frame's
        `measured` error and the noise `sigma` (tolerance units). CONVERGED, SETTLED, DIVERGED, STALLED
        or None (keep going)."""
        self._lost = 0
        within = bool(np.all(np.abs(error) <= self.tolerance))
        self._settled = self._settled + 1 if within else 0
        if self._settled >= self.settle_steps:
            return ServoStatus.CONVERGED
        if self._at_noise_floor(error, error if measured is None else measured, sigma):
            return ServoStatus.SETTLED
        norm = self.scaled_norm(error)
        if self._last_norm is not None and norm > self._last_norm + self.divergence_margin:
            self._growing += 1
        else:
            self._growing = 0
        self._last_norm = norm
        if self._growing >= self.divergence_steps:
            return ServoStatus.DIVERGED
        return ServoStatus.STALLED if self._stalled(norm) else None

    def _at_noise_floor(self, error: np.ndarray, measured: np.ndarray, sigma: float) -> bool:
        """Is the mean of the last `floor_frames` measured errors within tolerance, up to its noise
        (2 sigma / sqrt(n), the whole band at most `floor_multiple` tolerances), and `error` in that
        band too (a mean near zero of an error still swinging through it is no floor)?"""
        if self.noise is None:
            return False
        self._recent.append(measured)
        n = len(self._recent)
        if n < self.noise.floor_frames or sigma <= 0.0:
            return False
        band = min(self.noise.floor_multiple, 1.0 + 2.0 * sigma / np.sqrt(n))
        mean = np.mean(self._recent, axis=0)
        return bool(np.all(np.abs(mean) <= band * self.tolerance) and np.all(np.abs(error) <= band * self.tolerance))

    def _stalled(self, norm: float) -> bool:
        """True once `stall_steps` valid frames passed without a real improvement of the best norm
        (by the factor `stall_ratio`, or by one tolerance unit near the goal)."""
        if self.stall_steps <= 0:
            return False
        if self._best is None or norm <= max(self._best * self.stall_ratio, self._best - 1.0):
            self._best, self._since_best = norm, 0
            return False
        self._since_best += 1
        return self._since_best >= self.stall_steps

    def reset_stall(self) -> None:
        """Start the stall window afresh (after a new Jacobian)."""
        self._best, self._since_best = None, 0

    def reset_motion(self) -> None:
        """Forget the divergence history (after the robot moved outside the loop, e.g. exploring)."""
        self._growing = 0
        self._last_norm = None
        self._recent.clear()


def hold_still(robot: Robot, dt: float) -> np.ndarray:
    """Command zero velocity for one frame (what the controller does while the target is lost)."""
    zero = np.zeros(robot.dof)
    robot.command_velocity(zero, dt)
    return zero


def measure_holding(robot: Robot, measure: Measure, dt: float, max_lost_frames: int,
                    samples: int = 1) -> np.ndarray | None:
    """Average `samples` valid measurements, holding still through lost frames.

    Returns None when more than `max_lost_frames` consecutive frames are lost.
    """
    values = measure_frames(robot, measure, dt, max_lost_frames, samples)
    return None if values is None else np.mean(values, axis=0)


def measure_frames(robot: Robot, measure: Measure, dt: float, max_lost_frames: int,
                   samples: int) -> list[np.ndarray] | None:
    """`samples` valid measurements taken holding still (None: more than `max_lost_frames` lost in a row)."""
    values: list[np.ndarray] = []
    lost = 0
    while len(values) < samples:
        e = measure()
        if e is None:
            lost += 1
            if lost > max_lost_frames:
                return None
            hold_still(robot, dt)
            continue
        lost = 0
        values.append(np.asarray(e, dtype=float).reshape(-1))
    return values
