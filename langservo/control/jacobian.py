"""Visuomotor Jacobian estimation: Broyden's rank-1 update, damped pseudo-inverse, conditioning."""

from __future__ import annotations

import numpy as np


def broyden_update(jacobian: np.ndarray, dq: np.ndarray, de: np.ndarray, alpha: float) -> np.ndarray:
    """Broyden's rank-1 secant update (Jagersand 1997).

    J <- J + alpha (de - J dq) dq^T / (dq^T dq), so that afterwards J dq moves a fraction `alpha` of the
    way towards the observed error change `de`. Shapes: J (M, N), dq (N,), de (M,). Returns a new array.
    """
    dq = np.asarray(dq, dtype=float)
    de = np.asarray(de, dtype=float)
    denom = float(dq @ dq)
    if denom <= 0.0:
        raise ValueError("Broyden update needs a non-zero motion dq")
    return jacobian + alpha * np.outer(de - jacobian @ dq, dq) / denom


def gated_broyden_update(jacobian: np.ndarray, dq: np.ndarray, de: np.ndarray, alpha: float,
                         min_change: np.ndarray, min_observed: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Broyden's update applied only to the rows whose error moved by at least `min_change` (M,).

    The update is row-separable, and a row whose predicted and observed changes are both below its
    threshold carries mostly measurement noise: updating it would random-walk J (with 1 px noise a
    sine row changes by ~0.01 per frame from noise alone). `min_observed` (default `min_change`) is
    the threshold for the observed change alone: set above the noise, it keeps rows that only noise
    moved from being picked. Returns (J, mask of updated rows).
    """
    dq = np.asarray(dq, dtype=float)
    de = np.asarray(de, dtype=float)
    observed = min_change if min_observed is None else min_observed
    informative = (np.abs(jacobian @ dq) >= min_change) | (np.abs(de) >= observed)
    updated = broyden_update(jacobian, dq, de, alpha)
    return np.where(informative[:, None], updated, jacobian), informative


def singular_values(matrix: np.ndarray) -> np.ndarray:
    """Singular values, largest first; min(M, N) of them."""
    return np.linalg.svd(matrix, compute_uv=False)


def condition_number(matrix: np.ndarray) -> float:
    """Ratio of the largest to the smallest of the min(M, N) singular values; inf when rank deficient.

    For a wide Jacobian (fewer errors than DoF) this measures whether every error direction can be
    produced, which is what the control law needs.
    """
    s = singular_values(matrix)
    if s.size == 0 or s[0] <= 0.0 or not np.all(np.isfinite(s)):
        return float("inf")
    if s[-1] <= s[0] * 1e-15:
        return float("inf")
    return float(s[0] / s[-1])


def moving_rows(matrix: np.ndarray) -> np.ndarray:
    """The rows of a Jacobian that any motion changes. A row that is exactly zero is an error a rule
    holds at zero (a round target's par rows): it carries no direction, so it is no sign of a singular
    J, and the damped pseudo-inverse already gives it no weight."""
    matrix = np.asarray(matrix, dtype=float)
    return matrix[np.any(matrix != 0.0, axis=1)]


def damped_pinv(matrix: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares pseudo-inverse V diag(s / (s^2 + mu^2)) U^T, (N, M) for an (M, N) input.

    `damping` is relative: mu = damping * s_max, so it only bites once the condition number approaches
    1 / damping and needs no unit-dependent tuning. damping = 0 gives the Moore-Penrose inverse.
    """
    u, s, vt = np.linalg.svd(matrix, full_matrices=False)
    if s.size == 0 or s[0] <= 0.0:
        return np.zeros(matrix.shape[::-1])
    mu2 = (damping * s[0]) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(s > s[0] * 1e-12, s / (s * s + mu2), 0.0)
    return (vt.T * inv) @ u.T


def jacobian_from_pairs(dqs: np.ndarray, des: np.ndarray) -> np.ndarray:
    """Least-squares Jacobian from K motion/error-change pairs: min ||J dQ - dE||, dQ (N, K), dE (M, K).

    Robust to a robot that does not move exactly along one axis: the measured motions are used.
    """
    dqs = np.asarray(dqs, dtype=float)
    des = np.asarray(des, dtype=float)
    # J dQ = dE  <=>  dQ^T J^T = dE^T
    jt, *_ = np.linalg.lstsq(dqs.T, des.T, rcond=None)
    return jt.T
