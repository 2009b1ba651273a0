"""Amodal completion: an ellipse through the visible outline of a partly hidden round target."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from langservo.geometry.amodal import AmodalConfig, amodal_ellipse, fill_occluded

H = W = 120


def _ellipse(cx: float, cy: float, a: float, b: float, angle: float = 0.0) -> np.ndarray:
    m = np.zeros((H, W), np.uint8)
    cv2.ellipse(m, ((cx, cy), (2 * a, 2 * b), angle), 1, thickness=-1)
    return m > 0


def _centroid(mask: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()])


def test_far_rim_of_a_hidden_bowl_gives_back_its_centre():
    bowl = _ellipse(60, 50, 30, 18)
    lemon = _ellipse(60, 62, 28, 28)  # in front of the bowl, hiding all but its far rim
    visible = bowl & ~lemon
    assert np.linalg.norm(_centroid(visible) - (60, 50)) > 8  # the visible sliver's centroid is on the far rim
    full = amodal_ellipse(visible, lemon)
    assert full is not None
    assert np.linalg.norm(_centroid(full) - (60, 50)) < 2.5
    filled = fill_occluded(visible.astype(np.float32), lemon, 0.5, AmodalConfig()) >= 0.5
    assert np.linalg.norm(_centroid(filled) - (60, 50)) < 2.5
    assert not (filled & ~bowl & ~lemon).any()  # the completion only adds hidden pixels
    hull_only = fill_occluded(visible.astype(np.float32), lemon, 0.5) >= 0.5
    assert np.linalg.norm(_centroid(hull_only) - (60, 50)) > 4  # what the convex hull alone gives


def test_no_completion_when_nothing_hides_the_target_or_the_shape_is_no_ellipse():
    disc = _ellipse(60, 60, 20, 20)
    far = _ellipse(10, 10, 4, 4)
    assert amodal_ellipse(disc, far) is None  # not touching the occluder
    assert amodal_ellipse(disc, np.zeros_like(disc)) is None
    tri = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(tri, np.array([[20, 100], [100, 100], [60, 20]]), 1)
    hand = np.zeros((H, W), bool)
    hand[85:, 45:75] = True
    assert amodal_ellipse((tri > 0) & ~hand, hand) is None  # an ellipse through a triangle juts out of it
    ell = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(ell, np.array([[10, 10], [60, 10], [60, 20], [20, 20], [20, 90], [10, 90]]), 1)
    hand2 = np.zeros((H, W), bool)
    hand2[80:, :30] = True
    assert amodal_ellipse((ell > 0) & ~hand2, hand2) is None  # nor an L-shaped one
    sliver = _ellipse(60, 60, 30, 30) & ~_ellipse(60, 64, 30, 30)
    occ = _ellipse(60, 64, 30, 30)
    assert amodal_ellipse(sliver, occ, AmodalConfig(min_points=400)) is None  # too few boundary points


def test_bad_inputs_say_what_is_wrong():
    with pytest.raises(ValueError, match="one shape"):
        amodal_ellipse(np.zeros((4, 4), bool), np.zeros((5, 4), bool))
    with pytest.raises(ValueError, match="min_points"):
        AmodalConfig(min_points=3)
    with pytest.raises(ValueError, match="max_unexplained"):
        AmodalConfig(max_unexplained=1.5)
