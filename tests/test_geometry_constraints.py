import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langservo.geometry import (
    ConstraintSpec,
    SaliencyFeatures,
    StackedError,
    TargetLostError,
    constraint_errors,
    gripper_features,
    l2l,
    line_from_point_direction,
    p2l,
    p2p,
    par,
    stack_errors,
    tolerances_for,
)

coord = st.floats(-300, 300, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
SETTINGS = settings(max_examples=40, deadline=None)


def _dir(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def _features(point, theta, half=10.0) -> SaliencyFeatures:
    p = np.asarray(point, float)
    d = _dir(theta)
    return SaliencyFeatures(
        point=p,
        line=line_from_point_direction(p, d),
        angle=math.atan2(d[1], d[0]),
        endpoints=np.stack([p - half * d, p + half * d]),
        elongation=5.0,
        area=100.0,
        confidence=1.0,
    )


@SETTINGS
@given(coord, coord, coord, coord)
def test_p2p_is_the_displacement(u1, v1, u2, v2):
    np.testing.assert_allclose(p2p((u1, v1), (u2, v2)), [u2 - u1, v2 - v1])
    assert np.all(p2p((u1, v1), (u1, v1)) == 0.0)


@SETTINGS
@given(coord, coord, angle, st.floats(-80, 80), st.floats(-80, 80))
def test_p2l_zero_on_line_and_signed_distance_off_it(u, v, theta, along, off):
    line = line_from_point_direction((u, v), _dir(theta))
    on = np.array([u, v]) + along * _dir(theta)
    assert abs(p2l(on, line)[0]) < 1e-9 * max(1.0, abs(u), abs(v), abs(along)) * 100
    # moving off the line by `off` along the normal changes the error by `off` with its sign
    moved = on + off * line[:2]
    assert math.isclose(p2l(moved, line)[0], off, abs_tol=1e-6)
    # the opposite side gives the opposite sign
    mirrored = on - off * line[:2]
    assert math.isclose(p2l(mirrored, line)[0], -off, abs_tol=1e-6)


@SETTINGS
@given(coord, coord, angle, st.floats(-60, 60), st.floats(-60, 60), st.floats(0.5, 40), st.floats(-0.8, 0.8))
def test_l2l_zero_iff_both_points_on_line(u, v, theta, s1, s2, off, tilt):
    if abs(s1 - s2) < 1.0:
        return
    d = _dir(theta)
    line = line_from_point_direction((u, v), d)
    f1 = np.array([u, v]) + s1 * d
    f2 = np.array([u, v]) + s2 * d
    assert np.all(np.abs(l2l(f1, f2, line)) < 1e-6)
    # shifting one point off the line makes exactly that component non-zero
    e = l2l(f1 + off * line[:2], f2, line)
    assert math.isclose(e[0], off, abs_tol=1e-6) and abs(e[1]) < 1e-6


def test_summed_l2l_misses_rotation_that_stacked_sees():
    line = line_from_point_direction((50.0, 50.0), (1.0, 0.0))
    # a segment crossing the line at its midpoint, at 45 degrees
    f1, f2 = np.array([40.0, 40.0]), np.array([60.0, 60.0])
    summed = l2l(f1, f2, line, summed=True)
    stacked = l2l(f1, f2, line)
    assert summed.shape == (1,) and abs(summed[0]) < 1e-9
    assert stacked.shape == (2,) and np.allclose(np.abs(stacked), 10.0)


@SETTINGS
@given(angle, st.floats(-1.4, 1.4), coord, coord, coord, coord)
def test_par_is_sine_of_the_acute_angle_and_ignores_direction(theta, delta, u1, v1, u2, v2):
    l1 = line_from_point_direction((u1, v1), _dir(theta))
    l2 = line_from_point_direction((u2, v2), _dir(theta + delta))
    e = par(l1, l2)[0]
    assert math.isclose(e, math.sin(delta), abs_tol=1e-9)
    # flipping either line's direction changes nothing
    for a, b in ((-l1, l2), (l1, -l2), (-l1, -l2)):
        assert math.isclose(par(a, b)[0], e, abs_tol=1e-9)
    # parallel lines (either direction) give exactly zero-ish
    l3 = line_from_point_direction((u2, v2), -_dir(theta))
    assert abs(par(l1, l3)[0]) < 1e-12


@SETTINGS
@given(angle, st.floats(0.05, 1.4))
def test_par_sign_follows_rotation_side(theta, delta):
    l1 = line_from_point_direction((0.0, 0.0), _dir(theta))
    clockwise = line_from_point_direction((0.0, 0.0), _dir(theta + delta))
    counter = line_from_point_direction((0.0, 0.0), _dir(theta - delta))
    assert par(l1, clockwise)[0] > 0 > par(l1, counter)[0]
    # a larger angle gives a larger error
    bigger = line_from_point_direction((0.0, 0.0), _dir(theta + min(delta * 1.1, 1.5)))
    assert par(l1, bigger)[0] >= par(l1, clockwise)[0]


ALL = [ConstraintSpec("p2p"), ConstraintSpec("p2l"), ConstraintSpec("l2l"), ConstraintSpec("par")]


def test_stacked_error_layout_and_tolerances():
    g = gripper_features(336, 336)
    t = _features((200.0, 100.0), 0.3)
    err = constraint_errors(ALL, {"gripper": g, "target": t})
    assert isinstance(err, StackedError)
    assert err.vector.shape == (6,)
    assert [sl for _, sl in err.parts] == [slice(0, 2), slice(2, 3), slice(3, 5), slice(5, 6)]
    assert err.labels == ("p2p.du", "p2p.dv", "p2l.d", "l2l.d1", "l2l.d2", "par.sin")
    np.testing.assert_allclose(err.tolerances(px=2.0, sine=0.05), [2, 2, 2, 2, 2, 0.05])
    np.testing.assert_allclose(tolerances_for(ALL), err.tolerances())
    np.testing.assert_allclose(err.part(ConstraintSpec("p2p")), [200.0 - 168.0, 100.0 - 268.8])
    summed = constraint_errors(ALL, {"gripper": g, "target": t}, l2l_summed=True)
    assert summed.vector.shape == (5,)
    assert not err.converged()


def test_zero_error_when_target_matches_gripper():
    g = gripper_features(336, 336)
    # target on the gripper's vertical line at the gripper point
    t = _features(g.point, -math.pi / 2)
    err = constraint_errors(ALL, {"gripper": g, "target": t})
    assert np.allclose(err.vector, 0.0, atol=1e-9)
    assert err.converged()


def test_lost_features_give_none_or_raise():
    g = gripper_features(64, 64)
    lost = SaliencyFeatures.lost_result("no pixel reaches threshold 0.5")
    assert constraint_errors(ALL, {"gripper": g, "target": lost}) is None
    assert constraint_errors(ALL, {"gripper": g}) is None
    with pytest.raises(TargetLostError, match="target: no pixel"):
        stack_errors(ALL, {"gripper": g, "target": lost})
    # an unused lost source does not matter
    ok = constraint_errors([ConstraintSpec("p2p")], {"gripper": g, "target": _features((1, 2), 0), "carried": lost})
    assert ok is not None


def test_bad_spec_lists_are_refused():
    with pytest.raises(ValueError, match="no constraints"):
        constraint_errors([], {})
    with pytest.raises(TypeError, match="ConstraintSpec"):
        constraint_errors(["p2p"], {})
