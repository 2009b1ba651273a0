"""Gating of the target's connected components from frame to frame."""

from __future__ import annotations

import numpy as np
import pytest

from langservo.geometry.gating import GateConfig, gate_region, pixels_near


def disc(shape, centre, r, value=1.0):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    return np.where((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= r * r, value, 0.0)


def test_first_frame_keeps_the_heaviest_blob_and_its_near_pieces():
    S = disc((100, 100), (30, 30), 12) + disc((100, 100), (80, 80), 5)
    S[30, 44:47] = 1.0  # a sliver 2 px from the big disc: part of it
    gated, region = gate_region(S, 0.5, None, GateConfig(gate_px=4, reference_width=100))
    assert region[30, 30] and region[30, 45] and not region[80, 80]
    assert gated[80, 80] == 0 and gated[30, 30] == 1.0


def test_later_frames_follow_the_previous_region_not_the_biggest_blob():
    cfg = GateConfig(gate_px=5, reference_width=100)
    previous = disc((100, 100), (20, 20), 6) > 0
    S = disc((100, 100), (23, 21), 6) + disc((100, 100), (70, 70), 20)  # moved 3 px; a bigger stray blob
    gated, region = gate_region(S, 0.5, previous, cfg)
    assert region[21, 23] and not region[70, 70]
    # the target vanished (hidden): nothing near the previous region -> empty, no jump to the blob
    gated, region = gate_region(disc((100, 100), (70, 70), 20), 0.5, previous, cfg)
    assert not region.any() and not gated.any()


def test_gate_scales_with_width_and_rejects_bad_input():
    assert GateConfig(gate_px=16, reference_width=336).radius(168) == 8
    with pytest.raises(ValueError):
        GateConfig(gate_px=0)
    with pytest.raises(ValueError, match="2-D"):
        gate_region(np.zeros((2, 2, 2)), 0.5, None)
    with pytest.raises(ValueError, match="previous region"):
        gate_region(np.zeros((4, 4)), 0.5, np.zeros((3, 3), bool))
    gated, region = gate_region(np.zeros((4, 4)), 0.5, None)
    assert not region.any()


def test_pixels_near_is_a_disc_of_the_radius():
    mask = np.zeros((9, 9), np.int32)
    mask[4, 4] = 256  # any nonzero value counts (256 is 0 as uint8)
    near = pixels_near(mask, 2)
    assert near.dtype == bool and near[4, 4] and near[4, 6] and near[2, 4]
    assert not near[2, 2] and not near[6, 6]  # the square's corners are 2.8 px away: outside
    assert not pixels_near(np.zeros((5, 5), bool), 3).any()
