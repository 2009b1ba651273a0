"""p2p + par errors of an image segment, without the geometry package (plant targets, bench).

A segment (two image points) stands for an elongated target: its midpoint must reach the gripper
point (p2p, e = f2 - f1, px) and its direction must be parallel to a reference direction, by default
the image vertical (par, sine of the angle). Same conventions as `langservo.geometry`.
"""

from __future__ import annotations

import numpy as np

DEFAULT_REFERENCE = np.array([0.0, 1.0])  # image vertical (v grows downwards)


def _oriented(p_a: np.ndarray, p_b: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, float]:
    """Direction p_b - p_a, flipped to point along `reference`, and the flip sign (+1 or -1).

    A line has no direction; orienting it along the reference keeps the sine continuous for angles
    within +-90 degrees of the reference (no 180-degree flips between frames).
    """
    d = np.asarray(p_b, dtype=float) - np.asarray(p_a, dtype=float)
    if float(np.hypot(d[0], d[1])) == 0.0:
        raise ValueError("segment endpoints coincide; the segment has no direction")
    sign = 1.0 if float(d @ reference) >= 0.0 else -1.0
    return sign * d, sign


def segment_errors(p_a: np.ndarray, p_b: np.ndarray, goal: np.ndarray,
                   reference: np.ndarray = DEFAULT_REFERENCE) -> np.ndarray:
    """(3,) error [midpoint - goal (px, 2), sin(angle from reference to segment)].

    Args: p_a, p_b (2,) px endpoints; goal (2,) px gripper point f1; reference (2,) unit direction.
    """
    ref = np.asarray(reference, dtype=float) / np.linalg.norm(reference)
    d, _ = _oriented(p_a, p_b, ref)
    d_hat = d / np.linalg.norm(d)
    mid = 0.5 * (np.asarray(p_a, dtype=float) + np.asarray(p_b, dtype=float))
    sine = ref[0] * d_hat[1] - ref[1] * d_hat[0]
    return np.array([mid[0] - goal[0], mid[1] - goal[1], sine])


def segment_error_jacobian(p_a: np.ndarray, p_b: np.ndarray,
                           reference: np.ndarray = DEFAULT_REFERENCE) -> np.ndarray:
    """(3, 4) derivative of `segment_errors` w.r.t. (u_a, v_a, u_b, v_b)."""
    ref = np.asarray(reference, dtype=float) / np.linalg.norm(reference)
    d, sign = _oriented(p_a, p_b, ref)
    length = float(np.linalg.norm(d))
    d_hat = d / length
    sine = ref[0] * d_hat[1] - ref[1] * d_hat[0]
    # d sine / d d = (grad of ref x d - sine * d_hat) / |d|
    grad_d = (np.array([-ref[1], ref[0]]) - sine * d_hat) / length
    jac = np.zeros((3, 4))
    jac[0, 0] = jac[0, 2] = 0.5
    jac[1, 1] = jac[1, 3] = 0.5
    jac[2, 0:2] = -sign * grad_d
    jac[2, 2:4] = sign * grad_d
    return jac
