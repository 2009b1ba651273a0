import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from langservo.geometry import (
    GeometryError,
    homogeneous,
    line_angle,
    line_from_point_direction,
    line_through,
    normalize_line,
    project_onto_line,
    signed_distance,
)

coord = st.floats(-500, 500, allow_nan=False)
SETTINGS = settings(max_examples=40, deadline=None)


@SETTINGS
@given(coord, coord, coord, coord)
@example(0.0, 0.0, -1.0, -0.0)  # pointing along -u: +pi from line_angle, -pi from atan2
def test_line_through_is_normalised_and_contains_both_points(u1, v1, u2, v2):
    if math.hypot(u2 - u1, v2 - v1) < 1e-3:
        return
    line = line_through((u1, v1), (u2, v2))
    assert math.isclose(line[0] ** 2 + line[1] ** 2, 1.0, rel_tol=1e-12)
    assert abs(homogeneous((u1, v1)) @ line) < 1e-7
    assert abs(homogeneous((u2, v2)) @ line) < 1e-7
    # directed from the first point to the second; compared modulo 2 pi (+pi and -pi are one direction,
    # and atan2 gives -pi for a -0.0 ordinate)
    turn = math.remainder(line_angle(line) - math.atan2(v2 - v1, u2 - u1), 2 * math.pi)
    assert abs(turn) < 1e-9


@SETTINGS
@given(coord, coord, st.floats(0, 2 * math.pi), st.floats(-50, 50))
def test_signed_distance_in_pixels(u, v, theta, offset):
    d = np.array([math.cos(theta), math.sin(theta)])
    line = line_from_point_direction((u, v), d)
    normal = line[:2]
    p = np.array([u, v]) + offset * normal + 7.0 * d
    assert math.isclose(signed_distance(p, line), offset, abs_tol=1e-7)
    foot = project_onto_line(p, line)
    assert abs(signed_distance(foot, line)) < 1e-7


def test_homogeneous_points_are_dehomogenised():
    np.testing.assert_allclose(homogeneous((4.0, 6.0, 2.0)), [2.0, 3.0, 1.0])
    # a line through homogeneous points equals the one through their pixel coordinates
    np.testing.assert_allclose(line_through((2, 2, 2), (6, 2, 2)), line_through((1, 1), (3, 1)))


@pytest.mark.parametrize(
    "p, q, message",
    [
        ((1.0, 2.0), (1.0, 2.0), "identical points"),
        ((np.nan, 2.0), (1.0, 2.0), "not finite"),
        ((1.0, np.inf), (1.0, 2.0), "not finite"),
        ((1.0, 2.0, 0.0), (1.0, 2.0), "at infinity"),
        ((1.0, 2.0, 3.0, 4.0), (1.0, 2.0), "2 \\(u, v\\) or 3"),
    ],
)
def test_degenerate_points_raise(p, q, message):
    with pytest.raises(GeometryError, match=message):
        line_through(p, q)


def test_line_at_infinity_and_nan_lines_raise():
    with pytest.raises(GeometryError, match="line at infinity"):
        normalize_line((0.0, 0.0, 5.0))
    with pytest.raises(GeometryError, match="not finite"):
        normalize_line((np.nan, 1.0, 0.0))
    with pytest.raises(GeometryError, match="non-zero direction"):
        line_from_point_direction((0, 0), (0, 0))
