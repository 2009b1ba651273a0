"""Result types of the servo controllers: per-step records, outcome, and the reasons a run ends."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class ServoStatus(StrEnum):
    """Why a servo run ended. A `StrEnum`, so it compares equal to its plain string value."""

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    DIVERGED = "diverged"            # the (tolerance-scaled) error norm grew for k consecutive steps
    TARGET_LOST = "target_lost"      # no measurement for more than k consecutive frames
    SINGULAR_JACOBIAN = "singular_jacobian"  # the Jacobian stayed ill-conditioned after re-estimation
    STALLED = "stalled"              # no progress for k steps, also after a fresh exploratory Jacobian
    # Counts as converged: the (filtered) error stayed within the noise floor, a small multiple of the
    # tolerance that the measurement noise cannot resolve, for k frames (see NoiseHandling).
    SETTLED = "settled"
    LEFT_VIEW = "left_view"          # lost because image features left the image (run(..., view=...))


@dataclass(frozen=True)
class StepRecord:
    """One control iteration.

    Attributes:
        iteration: 0-based index of the control step (exploration moves are not counted).
        error: measured stacked error (M,), or None when the target was lost this frame.
        error_norm: Euclidean norm of `error` (mixed units: px and sine), NaN when lost.
        jacobian_cond: condition number of the tolerance-scaled Jacobian used for this step (its rows that
            motion changes: `jacobian.moving_rows`).
        q: robot positions at the measurement (dof,).
        dq: measured change of positions since the previous valid measurement (dof,); zeros on the
            first step.
        command: velocity sent to the robot for this step (dof,), zeros when lost or converged.
        lost: True when `measure()` returned None.
        predicted: True when `error` is not measured but predicted from the last measurement and the
            Jacobian (the target hidden behind an occluder; see `UIBVSConfig.max_predicted_frames`).
    """

    iteration: int
    error: np.ndarray | None
    error_norm: float
    jacobian_cond: float
    q: np.ndarray
    dq: np.ndarray
    command: np.ndarray
    lost: bool
    predicted: bool = False


@dataclass
class ServoResult:
    """Outcome of a servo run.

    `reason` is a `ServoStatus` value ("converged" on success). `final_error` is the last valid
    measurement (M,) or None if none was ever made. `jacobian` is the final estimate (M, dof), None for
    a run that never got one. `exploration_moves` counts the exploratory motions (each out and back).
    """

    converged: bool
    reason: str
    iterations: int
    history: list[StepRecord] = field(default_factory=list)
    final_error: np.ndarray | None = None
    jacobian: np.ndarray | None = None
    exploration_moves: int = 0
    reestimations: int = 0
    predicted_frames: int = 0

    @property
    def error_norms(self) -> np.ndarray:
        """(iterations,) error norms per step, NaN for lost frames."""
        return np.array([r.error_norm for r in self.history], dtype=float)
