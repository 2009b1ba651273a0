import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langservo.geometry import (
    ConstraintSpec,
    FeatureConfig,
    ObjectGripperInteraction,
    ObjectObjectInteraction,
    constraint_errors,
    gripper_features,
    make_interaction,
    saliency_features,
)
from langservo.tasktable import load_tasks

W, H = 80, 64
SETTINGS = settings(max_examples=15, deadline=None)


def bar(cu: float, cv: float, theta: float, length: float = 30.0, width: float = 6.0) -> np.ndarray:
    """A soft-edged bar (float32 (H, W) map), like a segmentation output."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    x, y = u - cu, v - cv
    along = x * math.cos(theta) + y * math.sin(theta)
    across = -x * math.sin(theta) + y * math.cos(theta)
    inside = np.clip(length / 2 + 0.5 - np.abs(along), 0, 1) * np.clip(width / 2 + 0.5 - np.abs(across), 0, 1)
    return inside.astype(np.float32)


GRIP = [ConstraintSpec("p2p"), ConstraintSpec("par")]
PLACE = [ConstraintSpec("p2p", source="carried"), ConstraintSpec("l2l", source="carried"),
         ConstraintSpec("par", source="carried")]


def test_object_gripper_errors_match_direct_computation():
    og = ObjectGripperInteraction(GRIP, (W, H))
    S = bar(30, 20, 0.4)
    err = og.errors(S)
    expected = constraint_errors(GRIP, {"gripper": gripper_features(W, H), "target": saliency_features(S)})
    np.testing.assert_allclose(err.vector, expected.vector)
    assert og.dim == 3 and og.tolerances().shape == (3,)
    assert set(og.features) == {"gripper", "target"}
    # target at the gripper point, along the vertical line: zero error
    g = og.gripper
    err = og.errors(bar(g.point[0], g.point[1], math.pi / 2, length=20))
    assert np.all(np.abs(err.vector) < [0.2, 0.2, 1e-3])  # sub-pixel: the bar is rasterised


def test_object_gripper_target_lost_and_recovered():
    og = ObjectGripperInteraction([ConstraintSpec("p2l")], (W, H))
    first = og.errors(bar(30, 30, 1.2))
    assert og.errors(np.zeros((H, W), np.float32)) is None
    assert og.features["target"].lost
    assert og.errors(np.full((H, W), np.nan, np.float32)) is None
    again = og.errors(bar(30, 30, 1.2))
    # orientation reference survives the lost frames: same sign as before
    np.testing.assert_allclose(again.vector, first.vector)


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=6))
def test_lines_do_not_flip_between_frames(theta0, steps):
    og = ObjectGripperInteraction([ConstraintSpec("p2l")], (W, H))
    theta = theta0
    og.errors(bar(40, 32, theta))
    for step in steps:
        prev = og.features["target"].direction
        theta += step
        og.errors(bar(40, 32, theta))
        assert og.features["target"].direction @ prev > 0


def test_object_object_carried_features_stay_fixed():
    oo = ObjectObjectInteraction(PLACE, (W, H))
    carried_map = bar(40, 50, math.pi / 2, length=20)
    first = oo.errors(bar(20, 15, 0.3), carried_map)
    fixed = oo.features["carried"]
    assert first is not None and oo.carried_updates == 1
    for k, cu in enumerate([25.0, 30.0, 35.0]):
        # later carried maps (here: moved, or absent) are ignored
        other = bar(20, 10, 0.0) if k % 2 else None
        err = oo.errors(bar(cu, 18, 0.3), other)
        assert oo.features["carried"] is fixed
        assert oo.carried_updates == 1
        target = oo.features["target"]
        assert abs(target.point[0] - cu) < 0.5  # the target is re-measured every frame
        expected = constraint_errors(PLACE, {"carried": fixed, "target": target})
        np.testing.assert_array_equal(err.vector, expected.vector)
    oo.reset()
    assert oo.carried is None
    oo.errors(bar(20, 15, 0.3), bar(20, 10, 0.0))
    assert oo.carried_updates == 1 and np.hypot(*(oo.carried.point - [20, 10])) < 0.5


def test_object_object_waits_for_a_visible_carried_object():
    oo = ObjectObjectInteraction(PLACE)
    assert oo.errors(bar(20, 15, 0.3), np.zeros((H, W), np.float32)) is None
    assert oo.carried is None
    with pytest.raises(ValueError, match="carried object's saliency map"):
        oo.errors(bar(20, 15, 0.3))
    assert oo.errors(bar(20, 15, 0.3), bar(40, 50, 1.0)) is not None
    assert oo.errors(np.zeros((H, W))) is None  # target lost


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="object-gripper interaction has no carried"):
        ObjectGripperInteraction(PLACE, (W, H))
    og = ObjectGripperInteraction(GRIP, (W, H))
    with pytest.raises(ValueError, match=r"expected \(H, W\) = \(64, 80\)"):
        og.errors(np.zeros((W, H)))
    with pytest.raises(ValueError, match="unknown interaction"):
        make_interaction("object-robot", GRIP, 64)


def test_every_suite_row_builds_its_interactions():
    for row in load_tasks():
        grasp = make_interaction(None, row.grasp_specs(), (W, H))
        assert isinstance(grasp, ObjectGripperInteraction)
        assert grasp.errors(bar(30, 30, 0.7)) is not None
        if row.place_specs():
            assert isinstance(make_interaction(None, row.place_specs(), (W, H)), ObjectObjectInteraction)
            place = make_interaction("object-object", row.place_specs(), (W, H),
                                     features=FeatureConfig(largest_component=True))
            err = place.errors(bar(30, 30, 0.7), bar(40, 50, 1.5, length=16))
            assert err is not None and err.vector.shape == (place.dim,)


def test_geometry_needs_neither_torch_nor_the_simulator():
    import subprocess
    import sys

    code = "import sys, langservo.geometry; print(sorted(m for m in ('torch', 'pybullet') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]"
