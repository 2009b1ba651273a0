"""Measurement noise in the servo loop: its level, estimated from recent frames, and a filtered error.

A real camera's features jitter by a pixel or two from frame to frame, so near the goal the measured
error is mostly noise. `NoiseEstimator` measures that noise from the frames themselves: between two
frames the error moves by J dq plus the difference of two noises (variance 2 sigma^2), and near the
goal, where the noise floor matters, the motion is small and J dq well predicted, so the residual
de - J dq is noise. `ErrorFilter` then blends the Jacobian's prediction e_{k-1} + J dq with each new
frame (a per-row Kalman-like gain): noise is averaged out, while changes far above the noise (a
Jacobian that is off, a moving target) pass at once.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from langservo.control.config import NoiseHandling

# Gaussian: sigma = 1.4826 median(|x|); the residual of two frames has sqrt(2) sigma.
_MAD_TO_SIGMA = 1.4826 / np.sqrt(2.0)


class NoiseEstimator:
    """The measurement noise's standard deviation in tolerance units (pooled over the error rows)."""

    def __init__(self, cfg: NoiseHandling, tolerance: np.ndarray) -> None:
        self.cfg = cfg
        self.tolerance = tolerance
        self._residuals: deque[np.ndarray] = deque(maxlen=cfg.window)
        self._at_rest: float | None = None

    def observe_still(self, frames: list[np.ndarray]) -> None:
        """Frames taken holding still: their spread is the noise alone (used until the loop has its own)."""
        if len(frames) >= 2:
            scaled = np.asarray(frames) / self.tolerance
            self._at_rest = float(np.sqrt(np.mean(np.var(scaled, axis=0, ddof=1))))

    def observe(self, de: np.ndarray, predicted_de: np.ndarray) -> None:
        """Register one frame-to-frame error change and what the Jacobian predicted for it."""
        self._residuals.append((de - predicted_de) / self.tolerance)

    def sigma(self) -> float:
        """The configured noise, else the robust estimate from the last `window` frames (until there are
        3 of them, the spread of the frames last taken holding still; 0 without either).

        Frames held still that were exactly alike mean a noise-free measurement: then 0 throughout (the
        residuals would only measure how far J is off, and filtering that would just add lag).
        """
        if self.cfg.noise_std is not None:
            return self.cfg.noise_std
        if self._at_rest is not None and self._at_rest == 0.0:
            return 0.0
        if len(self._residuals) < 3:
            return self._at_rest or 0.0
        return float(_MAD_TO_SIGMA * np.median(np.abs(np.concatenate(self._residuals))))


class ErrorFilter:
    """e_hat <- p + K (e - p), p = e_hat + J dq; per row K = max(min_gain, v^2 / (v^2 + (2 sigma)^2)).

    v = e - p is the innovation: one within the noise is averaged (K near `min_gain`), one far above
    it is taken nearly whole. With no noise (sigma = 0) the filter passes the measurement unchanged.
    """

    def __init__(self, cfg: NoiseHandling, tolerance: np.ndarray) -> None:
        self.min_gain = cfg.min_filter_gain
        self.tolerance = tolerance
        self.estimate: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the estimate (after exploring: the robot moved outside the loop)."""
        self.estimate = None

    def update(self, e: np.ndarray, predicted_change: np.ndarray, sigma: float) -> np.ndarray:
        """Blend the measurement `e` (M,) with the prediction; returns the filtered error (M,)."""
        if self.estimate is None or sigma <= 0.0:
            self.estimate = e.copy()
            return self.estimate.copy()
        prior = self.estimate + predicted_change
        innovation = (e - prior) / self.tolerance
        spread = (2.0 * sigma) ** 2
        gain = np.maximum(self.min_gain, innovation ** 2 / (innovation ** 2 + spread))
        self.estimate = prior + gain * (e - prior)
        return self.estimate.copy()


def broyden_weight(predicted_change: np.ndarray, observed_change: np.ndarray, tolerance: np.ndarray,
                   sigma: float) -> float:
    """Factor [0, 1] on Broyden's alpha: S / (S + 2 M sigma^2), all in tolerance units.

    The observed change de carries two frames' noise (2 M sigma^2 in all); the signal S is the larger
    of the predicted change ||J dq||^2 and what of ||de||^2 the noise does not explain (a motion that J
    wrongly takes for a null one is worth learning from). A motion whose signal is not well above the
    noise mostly teaches J the noise, so its update is damped accordingly.
    """
    if sigma <= 0.0:
        return 1.0
    noise = 2.0 * predicted_change.size * sigma ** 2
    # Observed energy counts only beyond twice the noise's mean (noise alone exceeds that in ~1% of frames).
    signal = max(float(np.sum((predicted_change / tolerance) ** 2)),
                 float(np.sum((observed_change / tolerance) ** 2)) - 2.0 * noise)
    return signal / (signal + noise) if signal > 0 else 0.0


def exploration_samples(cfg: NoiseHandling, samples: int, sigma: float) -> int:
    """Frames to average per exploratory pose: `samples`, times (sigma / explore_noise)^2 when noisier.

    The exploratory Jacobian's error grows with the noise over sqrt(frames); its weakest directions
    (a camera's x translation against its y rotation) are barely above it at 1 px already, and a wrong
    weak direction drives the servo away from the goal. At most `max_explore_samples`.
    """
    wanted = int(np.ceil(samples * (sigma / cfg.explore_noise) ** 2 - 1e-9))
    return max(samples, min(cfg.max_explore_samples, wanted))
