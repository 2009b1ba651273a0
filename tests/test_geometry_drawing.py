import math

import numpy as np
import pytest

from langservo.geometry import (
    ConstraintSpec,
    ObjectGripperInteraction,
    SaliencyFeatures,
    draw_constraints,
    gripper_features,
    saliency_features,
)

H, W = 72, 96


def _target_map() -> np.ndarray:
    v, u = np.mgrid[0:H, 0:W]
    x, y = u - 30.0, v - 25.0
    th = 0.5
    along = x * math.cos(th) + y * math.sin(th)
    across = -x * math.sin(th) + y * math.cos(th)
    return ((np.abs(along) < 15) & (np.abs(across) < 4)).astype(np.float32)


ALL = [ConstraintSpec(k) for k in ("p2p", "p2l", "l2l", "par")]


def test_overlay_shape_dtype_and_changes_pixels():
    image = np.full((H, W, 3), 90, np.uint8)
    S = _target_map()
    og = ObjectGripperInteraction(ALL, (W, H))
    err = og.errors(S)
    out = draw_constraints(image, og.features, ALL, masks={"target": S > 0.5}, error=err)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert out is not image and np.all(image == 90)  # input untouched
    changed = np.any(out != image, axis=2)
    assert changed.mean() > 0.05
    # the mask is tinted: inside pixels differ from the plain background
    inside = S > 0.5
    assert changed[inside].mean() > 0.9


def test_each_constraint_draws_something_of_its_own():
    image = np.zeros((H, W, 3), np.uint8)
    feats = {"gripper": gripper_features(W, H), "target": saliency_features(_target_map())}
    base = draw_constraints(image, feats, [])
    for spec in ALL:
        out = draw_constraints(image, feats, [spec])
        assert np.any(out != base), spec.kind


def test_lost_target_and_grey_float_images_are_handled():
    feats = {"gripper": gripper_features(W, H), "target": SaliencyFeatures.lost_result("gone")}
    out = draw_constraints(np.zeros((H, W), np.float32), feats, ALL)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8 and out.any()


def test_bad_images_and_masks_are_refused():
    feats = {"gripper": gripper_features(W, H)}
    with pytest.raises(ValueError, match="RGB"):
        draw_constraints(np.zeros((H, W, 4), np.uint8), feats, [])
    with pytest.raises(ValueError, match="mask shape"):
        draw_constraints(np.zeros((H, W, 3), np.uint8), feats, [], masks={"target": np.zeros((4, 4), bool)})
