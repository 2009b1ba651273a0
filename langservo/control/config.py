"""Configuration of the servo controllers.

Defaults are for an eye-in-hand arm servoed at about 10 Hz: `dt` = 0.1 s per control step, errors in
pixels (points, lines) and sines (parallelism). Lengths are in the robot's controlled coordinates
(rad for joints; m and rad for Cartesian axes).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

FloatOrPerDof = float | Sequence[float]


def per_dof(value: FloatOrPerDof, dof: int, name: str) -> np.ndarray:
    """Broadcast a scalar or per-DoF setting to (dof,) and check it is positive and finite."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(dof, float(arr))
    if arr.shape != (dof,):
        raise ValueError(f"{name} has shape {arr.shape}; give one number or one per controlled axis ({dof})")
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"{name} must be positive and finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's adaptive gain: lambda(x) = (l0 - linf) exp(-slope0 x / (l0 - linf)) + linf.

    `x` is the infinity norm of the tolerance-scaled error (1.0 = at tolerance). Large errors get
    `gain_inf`, errors near zero get `gain_zero`; `slope_zero` is d lambda / dx at x = 0 (negative of).
    Units of the gains: 1/s.
    """

    gain_zero: float = 4.0
    gain_inf: float = 1.5
    slope_zero: float = 0.1

    def __post_init__(self) -> None:
        if self.gain_zero <= 0 or self.gain_inf <= 0 or self.slope_zero < 0:
            raise ValueError("adaptive gain needs gain_zero > 0, gain_inf > 0 and slope_zero >= 0")

    def __call__(self, x: float) -> float:
        span = self.gain_zero - self.gain_inf
        if abs(span) < 1e-12:
            return self.gain_inf
        return float(span * np.exp(-self.slope_zero * x / span) + self.gain_inf)


@dataclass(frozen=True)
class NoiseHandling:
    """How UIBVS deals with measurement noise (a real camera's features jitter by a pixel or two).

    The noise level (standard deviation, in tolerance units: 1 px noise on a 2 px tolerance is 0.5)
    is `noise_std` if given, else estimated from the last `window` frames (see `control.noise`).
    It sets three things:
    - the error the control law and the convergence test see is filtered: the Jacobian's prediction
      blended with each frame, by at least `min_filter_gain` (1: no filtering);
    - Broyden's update is damped when the motion's change is small against the noise, and a row is only
      updated once its change exceeds `broyden_snr` times the noise of a frame difference (and at least
      UIBVSConfig.broyden_min_change tolerances), or its observed change alone exceeds that by 3 sigma;
    - exploration averages more frames per pose when the noise is high (see `explore_noise`);
    - a run whose last `floor_frames` measured errors average within tolerance, up to that mean's noise
      (1 + 2 sigma / sqrt(n) tolerances, at most `floor_multiple`), with the filtered error within that
      band too (it no longer moves through it), ends "settled" (at the noise floor, counted as
      converged) instead of running on until it "stalls".
    """

    noise_std: float | None = None
    window: int = 12
    min_filter_gain: float = 0.3
    broyden_snr: float = 2.0
    floor_multiple: float = 2.0
    floor_frames: int = 10
    # Exploration: with noise above `explore_noise` (measured on the first frames, holding still), each
    # pose averages more frames, up to `max_explore_samples`: UIBVSConfig.explore_samples * (sigma /
    # explore_noise)^2.
    explore_noise: float = 0.75
    max_explore_samples: int = 8

    def __post_init__(self) -> None:
        if self.noise_std is not None and not (np.isfinite(self.noise_std) and self.noise_std >= 0):
            raise ValueError(f"noise_std must be >= 0 (tolerance units) or None to estimate it, got {self.noise_std}")
        if self.explore_noise <= 0 or self.max_explore_samples < 1:
            raise ValueError(f"need explore_noise > 0 and max_explore_samples >= 1, got {self.explore_noise}, "
                             f"{self.max_explore_samples}")
        if self.window < 3 or self.floor_frames < 1:
            raise ValueError(f"need window >= 3 and floor_frames >= 1, got {self.window}, {self.floor_frames}")
        if not 0.0 < self.min_filter_gain <= 1.0:
            raise ValueError(f"min_filter_gain must be in (0, 1], got {self.min_filter_gain}")
        if self.broyden_snr < 0 or self.floor_multiple < 1.0:
            raise ValueError(f"need broyden_snr >= 0 and floor_multiple >= 1, got {self.broyden_snr}, "
                             f"{self.floor_multiple}")


@dataclass(frozen=True)
class ViewKeeping:
    """Keeping image features in view, for a run given an `ImageWindow` (see `control.view`).

    A feature closer than `margin_px` to the image border adds `weight` times its depth into that band
    to its error, pushing it back inside; and each step is shortened so that no feature's predicted
    pixel (e + J dq) crosses `hard_margin_px` from the border.
    """

    margin_px: float = 20.0
    weight: float = 1.0
    hard_margin_px: float = 2.0

    def __post_init__(self) -> None:
        if self.margin_px < 0 or self.weight < 0 or not 0 <= self.hard_margin_px <= self.margin_px:
            raise ValueError(f"need margin_px >= hard_margin_px >= 0 and weight >= 0, got {self}")


@dataclass(frozen=True)
class UIBVSConfig:
    """Uncalibrated IBVS with a Broyden-estimated visuomotor Jacobian.

    Control law: qdot = -lambda J^+ e (damped least squares on the tolerance-scaled system, so that
    pixel and sine rows are weighted by their tolerances).
    """

    dt: float = 0.1                        # s per control step (~10 Hz camera)
    gain: float = 2.0                      # lambda, 1/s, when `adaptive_gain` is None
    adaptive_gain: AdaptiveGain | None = None
    # Exploratory initial Jacobian: one move per DoF of this size, then back to the start pose.
    explore_step: FloatOrPerDof = 0.03     # rad or m (or rad for Cartesian rotations)
    explore_central: bool = True           # central differences (+h, -h): independent noise per column
    explore_samples: int = 2               # frames averaged per exploration pose: J quality under noise
    # Broyden rank-1 update J <- J + alpha (de - J dq) dq^T / (dq^T dq).
    broyden_alpha: float = 0.5
    broyden_min_step: float = 0.004        # skip the update when |dq| is below this (noise dominates)
    broyden_min_change: float = 3.0        # per row: update only if |J dq| or |de| >= this many tolerances
    # Conditioning guard on the tolerance-scaled Jacobian.
    max_condition: float = 1e4
    max_rejected_updates: int = 10         # consecutive rejected updates before re-estimating
    max_reestimations: int = 1             # exploratory re-estimations allowed per run
    damping: float = 0.005                 # DLS damping, relative to the largest singular value
    # Limits (the robot's own velocity limits are applied as well).
    max_velocity: FloatOrPerDof = 0.5      # per DoF, units/s
    max_step: FloatOrPerDof = 0.04         # per DoF and control step, units
    # Termination.
    max_iterations: int = 300
    settle_steps: int = 3                  # consecutive valid frames within tolerance
    divergence_steps: int = 10             # consecutive growing steps => diverged
    divergence_margin: float = 1.0         # growth per step that counts, in tolerance units
    max_lost_frames: int = 10              # consecutive lost frames tolerated
    # Stall: the best error norm did not drop by `stall_ratio` (or by one tolerance unit) in
    # `stall_steps` valid frames. The Jacobian no longer describes the motion (e.g. after a contact
    # or a change of view) and Broyden cannot fix it from tiny steps: re-explore, then give up.
    # 0 turns the check off.
    stall_steps: int = 40
    stall_ratio: float = 0.9
    # Divergence: True re-explores the Jacobian as for a stall (within `max_reestimations`) before
    # ending as "diverged". An exploration can give a column of the wrong sign (a target whose visible
    # part changes while exploring), and Broyden's rank-one updates shrink it too slowly to stop the
    # error growing. False: end at once.
    reexplore_on_divergence: bool = True
    # Occlusion: while the caller says the target is hidden (run(..., occluded=...)), servo on the error
    # predicted from the last measurement and the Jacobian, e = e_k + J (q - q_k), for at most this
    # many frames (0: hold still as for any lost frame). No Broyden update uses predicted errors.
    max_predicted_frames: int = 0
    # Any other lost frame: True keeps moving on the predicted error (as above) instead of holding
    # still, for the same `max_lost_frames`; such frames never count towards convergence. A segmenter
    # that drops the target in one view finds it again only in another, and a still camera shows the
    # same view (in simulation, the same image). False: hold still, as a plain servo loop does.
    coast_lost: bool = False
    # Measurement noise: its estimate filters the error, damps Broyden and lets a run settle at the noise
    # floor (see NoiseHandling). None: every frame taken as exact.
    noise: NoiseHandling | None = NoiseHandling()
    # Used when run(..., view=ImageWindow(...)) says which error rows are image coordinates.
    view: ViewKeeping = ViewKeeping()

    def __post_init__(self) -> None:
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.gain <= 0:
            raise ValueError(f"gain must be positive, got {self.gain}")
        if not 0.0 <= self.broyden_alpha <= 1.0:
            raise ValueError(f"broyden_alpha must be in [0, 1], got {self.broyden_alpha}")
        for name in ("max_iterations", "settle_steps", "divergence_steps", "max_lost_frames", "explore_samples",
                     "max_rejected_updates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_reestimations < 0:
            raise ValueError("max_reestimations must be >= 0")
        if self.max_predicted_frames < 0:
            raise ValueError(f"max_predicted_frames must be >= 0, got {self.max_predicted_frames}")
        if self.stall_steps < 0 or not 0.0 < self.stall_ratio < 1.0:
            raise ValueError(f"stall_steps must be >= 0 and stall_ratio in (0, 1), got {self.stall_steps}, "
                             f"{self.stall_ratio}")
        if self.max_condition <= 1:
            raise ValueError("max_condition must be > 1")
        if self.damping < 0 or self.broyden_min_step < 0 or self.broyden_min_change < 0:
            raise ValueError("damping and broyden_min_step must be >= 0")


@dataclass(frozen=True)
class WaypointConfig(UIBVSConfig):
    """Waypoint ("move, wait, measure") mode: each step moves by a fraction of the Gauss-Newton step.

    The increment dq = -step_fraction J^+ e (limited by `max_step`) is executed as a move at up to the
    velocity limits, followed by `settle_time` s of standing still before the next frame.
    `gain` and `adaptive_gain` (velocity-mode settings) are not used here.
    """

    step_fraction: float = 0.5
    settle_time: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.step_fraction <= 1.0:
            raise ValueError(f"step_fraction must be in (0, 1], got {self.step_fraction}")
        if self.settle_time < 0:
            raise ValueError("settle_time must be >= 0")


@dataclass(frozen=True)
class IBVSConfig:
    """Calibrated IBVS baseline: v = -lambda L^+ e in the camera frame (Chaumette & Hutchinson 2006)."""

    dt: float = 0.1
    gain: float = 2.0
    adaptive_gain: AdaptiveGain | None = None
    damping: float = 0.0
    max_velocity: FloatOrPerDof = 0.5
    max_step: FloatOrPerDof = 0.04
    max_iterations: int = 300
    settle_steps: int = 3
    divergence_steps: int = 10
    divergence_margin: float = 1.0
    max_lost_frames: int = 10
    max_condition: float = 1e6

    def __post_init__(self) -> None:
        if self.dt <= 0 or self.gain <= 0:
            raise ValueError("dt and gain must be positive")
        for name in ("max_iterations", "settle_steps", "divergence_steps", "max_lost_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
