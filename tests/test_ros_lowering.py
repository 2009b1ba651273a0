"""How far the ROS bridge's place / pour lowers the held object (langservo.ros.lowering), on depth images
made for the purpose: a target seen at a known depth, the held object in front of it."""

from __future__ import annotations

import numpy as np
import pytest

from langservo.ros.lowering import lowering

H = W = 100
F = 100.0  # px
FINGERTIPS = 0.11


def _disc(cx: float, cy: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:H, :W]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def _scene(target_depth: float = 0.40, held_depth: float = 0.09, held_r: float = 20.0):
    depth = np.full((H, W), 0.45, np.float32)  # the table behind
    target = _disc(50, 50, 40)
    depth[target] = target_depth
    held = _disc(50, 50, held_r)
    depth[held] = held_depth
    return depth, target, held


def test_the_held_object_goes_down_until_its_underside_is_clearance_short_of_the_target():
    depth, target, held = _scene()
    low = lowering(depth, target, held, F, FINGERTIPS, 0.02, 0.2)
    radius = 20.0 * 0.09 / F  # the held region's radius at its depth
    assert low.bottom == pytest.approx(0.09 + radius, abs=1e-3)
    assert low.surface == pytest.approx(0.40)
    assert low.step == pytest.approx(0.40 - 0.02 - (0.09 + radius), abs=1e-3)
    # The target's outline is filled behind the held object: those pixels are the object, not the target.
    assert low.pixels == int((target & ~held).sum())


def test_without_the_held_region_the_fingertips_stand_in_and_the_hand_is_not_the_target():
    depth, target, held = _scene()
    low = lowering(depth, target, None, F, FINGERTIPS, 0.02, 0.2)
    assert low.bottom == pytest.approx(FINGERTIPS + 0.03)
    # The held object's depths lie within 5 cm of the fingertips: left out of the target's even unmarked.
    assert low.surface == pytest.approx(0.40) and low.pixels == int((target & ~held).sum())


def test_no_target_depth_falls_back_and_never_raises_the_object():
    depth, target, held = _scene()
    low = lowering(None, target, held, F, FINGERTIPS, 0.02, 0.2)
    assert low.pixels == 0 and low.surface == 0.2 and low.bottom == pytest.approx(FINGERTIPS + 0.03)
    assert lowering(None, target, held, F, FINGERTIPS, 0.02, 0.1).step == 0.0  # the fallback is nearer
    text = lowering(depth, target, held, F, FINGERTIPS, 0.02, 0.2).describe((50, 50))
    assert "lowered 0.272 m along the ray through (50, 50) px" in text and "from 3768 px" in text, text
    assert "underside 0.108 m from 1257 px" in text, text
    assert "assumed" in lowering(depth, target, None, F, FINGERTIPS, 0.02, 0.2).describe((50, 50))
