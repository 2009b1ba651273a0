"""Registering a target's outline, last seen whole, onto what an occluder leaves visible of it."""

from __future__ import annotations

import numpy as np
import pytest

from langservo.geometry.outline import (
    OutlineConfig,
    Similarity,
    outline_centre,
    register_outline,
    warp_outline,
)

H = W = 160
VV, UU = np.mgrid[0:H, 0:W]


def box(u: float, v: float, half_u: float, half_v: float) -> np.ndarray:
    return (np.abs(UU - u) <= half_u) & (np.abs(VV - v) <= half_v)


def test_similarity_matrix_turns_and_scales_about_the_centre_then_shifts():
    m = Similarity(3.0, -2.0, np.pi / 2, 2.0).matrix((10.0, 20.0))
    assert np.allclose(m @ [10.0, 20.0, 1.0], [13.0, 18.0])  # the centre only shifts
    assert np.allclose(m @ [11.0, 20.0, 1.0], [13.0, 20.0])  # +x turns to +y (image v down), doubled


def test_a_box_mostly_hidden_is_found_where_it_moved():
    outline = box(80, 60, 40, 12)  # an eyeglass box, seen whole
    centre = outline_centre(outline)
    true_move = Similarity(6.0, 9.0, 0.06, 1.0)
    now = warp_outline(outline, true_move, centre)
    held = box(80, 80, 30, 28)  # the carried object hides its middle; two ends stay visible
    visible = now & ~held
    fit = register_outline(outline, visible, held, [Similarity()])
    assert fit is not None
    move, moved = fit
    assert abs(move.tx - 6) <= 1.5 and abs(move.ty - 9) <= 1.5 and abs(move.angle - 0.06) <= 0.025
    assert (moved ^ now).sum() <= 0.1 * now.sum()
    assert np.hypot(*(np.array(outline_centre(moved)) - outline_centre(now))) <= 1.5
    sliver = visible & (UU < 80)  # the visible part's centroid alone is far off the box's centre
    assert np.hypot(*(np.array(outline_centre(sliver)) - outline_centre(now))) > 20


def test_the_prediction_start_reaches_a_move_past_the_search_radius_of_the_first():
    outline = box(60, 60, 20, 10)
    centre = outline_centre(outline)
    now = warp_outline(outline, Similarity(20.0, 0.0), centre)
    held = box(90, 75, 12, 12)
    config = OutlineConfig(max_shift_px=10.0)
    fit = register_outline(outline, now & ~held, held, [Similarity(12.0, 0.0), Similarity(18.0, 0.0)], config)
    assert fit is not None and abs(fit[0].tx - 20) <= 1


def test_no_fit_when_the_visible_region_is_not_the_outline():
    outline = box(60, 60, 20, 10)
    held = box(60, 90, 30, 15)
    other = box(60, 60, 8, 30) & ~held  # a tall bar: no shift of the flat box explains it
    assert register_outline(outline, other, held, [Similarity()]) is None
    assert register_outline(outline, np.zeros((H, W), bool), held, [Similarity()]) is None


def test_bad_inputs_and_settings_are_refused():
    with pytest.raises(ValueError, match="one shape"):
        register_outline(np.zeros((4, 4), bool), np.zeros((4, 5), bool), np.zeros((4, 4), bool), [Similarity()])
    with pytest.raises(ValueError, match="levels"):
        OutlineConfig(steps_px=(2.0,))
    with pytest.raises(ValueError, match="min_explained"):
        OutlineConfig(min_explained=0.0)
    with pytest.raises(ValueError, match="empty"):
        outline_centre(np.zeros((4, 4), bool))
