import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from langservo.geometry import (
    SaliencyFeatures,
    gripper_features,
    homogeneous,
    line_from_point_direction,
    saliency_features,
)

SIZE = 96
SETTINGS = settings(max_examples=25, deadline=None)
_SUB = 4  # supersampling per axis: maps hold the area each pixel covers, like soft saliency


def _grid() -> tuple[np.ndarray, np.ndarray]:
    offsets = (np.arange(_SUB) + 0.5) / _SUB - 0.5
    fine = (np.arange(SIZE)[:, None] + offsets[None, :]).reshape(-1)
    return np.meshgrid(fine, fine)  # u, v at sub-pixel centres


def _coverage(inside: np.ndarray) -> np.ndarray:
    return inside.reshape(SIZE, _SUB, SIZE, _SUB).mean(axis=(1, 3)).astype(np.float32)


def render_ellipse(cu, cv, a, b, theta) -> np.ndarray:
    u, v = _grid()
    x, y = u - cu, v - cv
    along = x * math.cos(theta) + y * math.sin(theta)
    across = -x * math.sin(theta) + y * math.cos(theta)
    return _coverage((along / a) ** 2 + (across / b) ** 2 <= 1.0)


def render_rectangle(cu, cv, length, width, theta) -> np.ndarray:
    u, v = _grid()
    x, y = u - cu, v - cv
    along = x * math.cos(theta) + y * math.sin(theta)
    across = -x * math.sin(theta) + y * math.cos(theta)
    return _coverage((np.abs(along) <= length / 2) & (np.abs(across) <= width / 2))


def angle_gap_deg(a: float, b: float) -> float:
    """Smallest difference between two undirected angles, degrees."""
    d = (a - b + math.pi / 2) % math.pi - math.pi / 2
    return abs(math.degrees(d))


centre = st.floats(34, 62)
theta = st.floats(0, math.pi, exclude_max=True)


@SETTINGS
@given(centre, centre, st.floats(12, 28), st.floats(0.15, 0.55), theta)
def test_pca_recovers_ellipse_centre_and_angle(cu, cv, a, ratio, th):
    b = max(3.0, a * ratio)
    f = saliency_features(render_ellipse(cu, cv, a, b, th))
    assert not f.lost
    assert np.hypot(f.point[0] - cu, f.point[1] - cv) < 0.5
    assert angle_gap_deg(f.angle, th) < 1.0
    assert f.elongation > 1.5
    assert abs(f.area - math.pi * a * b) < 0.1 * math.pi * a * b + 10


@SETTINGS
@given(centre, centre, st.floats(24, 50), st.floats(0.15, 0.4), theta)
def test_pca_recovers_rotated_rectangle_centre_and_angle(cu, cv, length, ratio, th):
    width = max(5.0, length * ratio)  # thinner or squarer shapes are ill-posed at pixel resolution
    f = saliency_features(render_rectangle(cu, cv, length, width, th))
    assert not f.lost
    assert np.hypot(f.point[0] - cu, f.point[1] - cv) < 0.5
    assert angle_gap_deg(f.angle, th) < 1.0


@pytest.mark.parametrize("angle_deg", [0, 20, 45, 90, 135, 170])
def test_pca_on_cv2_rendered_ellipse(angle_deg):
    S = np.zeros((SIZE, SIZE), np.float32)
    cv2.ellipse(S, (48, 40), (30, 8), angle_deg, 0, 360, 1.0, -1)
    f = saliency_features(S)
    assert np.hypot(f.point[0] - 48, f.point[1] - 40) < 0.5
    assert angle_gap_deg(f.angle, math.radians(angle_deg)) < 1.0


@SETTINGS
@given(centre, centre, st.floats(14, 28), theta)
def test_line_and_endpoints_are_consistent(cu, cv, a, th):
    f = saliency_features(render_ellipse(cu, cv, a, a / 3, th))
    assert math.isclose(f.line[0] ** 2 + f.line[1] ** 2, 1.0)
    assert abs(homogeneous(f.point) @ f.line) < 1e-9
    for e in f.endpoints:
        assert abs(homogeneous(e) @ f.line) < 1e-9
    np.testing.assert_allclose(f.endpoints.mean(axis=0), f.point, atol=1e-9)
    # the line runs from endpoint 0 to endpoint 1, along `angle`
    d = f.endpoints[1] - f.endpoints[0]
    assert abs(math.remainder(math.atan2(d[1], d[0]) - f.angle, 2 * math.pi)) < 1e-9  # +-pi are one direction
    # +-2 sigma of an ellipse reaches its tips
    assert abs(np.linalg.norm(d) / 2 - a) < 0.1 * a + 1
    # without `previous` the direction points right (or up when vertical)
    assert -math.pi / 2 - 1e-9 <= f.angle < math.pi / 2 + 1e-9


def _features_along(theta: float) -> SaliencyFeatures:
    p = np.array([48.0, 48.0])
    d = np.array([math.cos(theta), math.sin(theta)])
    return SaliencyFeatures(
        point=p,
        line=line_from_point_direction(p, d),
        angle=math.atan2(d[1], d[0]),
        endpoints=np.stack([p - 10 * d, p + 10 * d]),
        elongation=4.0,
        area=100.0,
        confidence=1.0,
    )


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.floats(-1.2, 1.2))
def test_previous_keeps_direction_from_flipping(prev_angle, delta):
    th = prev_angle + delta
    S = render_ellipse(48, 48, 26, 7, th)
    prev = _features_along(prev_angle)
    f = saliency_features(S, previous=prev)
    assert f.direction @ prev.direction > 0
    assert angle_gap_deg(f.angle, th) < 1.0
    # the same undirected line as without `previous`, only possibly reversed
    free = saliency_features(S)
    assert angle_gap_deg(f.angle, free.angle) < 1e-6
    assert math.isclose(abs(f.line @ free.line), 1 + free.line[2] ** 2, rel_tol=1e-9)
    # a lost previous result is ignored
    assert saliency_features(S, previous=SaliencyFeatures.lost_result("x")).angle == free.angle


def test_weighted_centroid_follows_saliency():
    S = np.zeros((20, 20))
    S[10, 5] = 1.0
    S[10, 15] = 0.6
    f = saliency_features(S, threshold=0.5)
    assert math.isclose(f.point[0], (5 * 1.0 + 15 * 0.6) / 1.6)
    assert f.point[1] == 10.0
    assert math.isclose(f.confidence, 0.8)


def test_largest_component_option():
    S = np.zeros((64, 64), np.float32)
    S[10:30, 10:20] = 1.0  # 200 px
    S[45:50, 45:50] = 1.0  # 25 px
    both = saliency_features(S)
    big = saliency_features(S, largest_component=True)
    np.testing.assert_allclose(big.point, [14.5, 19.5])
    assert big.area == 200 and both.area == 225
    assert math.isclose(big.confidence, 200 / 225)
    assert both.confidence == 1.0
    assert angle_gap_deg(big.angle, math.pi / 2) < 1e-6


def test_single_pixel_and_thin_line_regions_are_defined():
    S = np.zeros((10, 10))
    S[4, 6] = 1.0
    f = saliency_features(S)
    assert not f.lost and f.area == 1 and math.isclose(f.elongation, 1.0)
    S = np.zeros((10, 10))
    S[2, 1:9] = 1.0
    f = saliency_features(S)
    assert angle_gap_deg(f.angle, 0.0) < 1e-9 and np.isfinite(f.elongation) and f.elongation > 10


@pytest.mark.parametrize(
    "S, reason",
    [
        (np.zeros((16, 16)), "threshold"),
        (np.full((16, 16), 0.49), "threshold"),
        (np.full((16, 16), np.nan), "non-finite"),
        (np.where(np.eye(16) > 0, np.inf, 0.9), "non-finite"),
        (np.zeros((0, 5)), "empty"),
    ],
)
def test_lost_target_cases(S, reason):
    f = saliency_features(S)
    assert f.lost and reason in f.reason
    assert np.all(np.isnan(f.point)) and np.all(np.isnan(f.line)) and math.isnan(f.angle)
    assert f.area == 0 and f.confidence == 0


def test_min_area_makes_specks_lost():
    S = np.zeros((16, 16))
    S[3:5, 3:5] = 1.0
    assert saliency_features(S, min_area=5).lost
    assert not saliency_features(S, min_area=4).lost


def test_bad_input_raises():
    with pytest.raises(ValueError, match="2-D"):
        saliency_features(np.zeros((3, 16, 16)))
    with pytest.raises(ValueError, match="threshold"):
        saliency_features(np.zeros((4, 4)), threshold=float("nan"))


def test_gripper_features_follow_the_paper():
    g = gripper_features(320, 240)
    np.testing.assert_allclose(g.point, [160.0, 192.0])  # (W/2, 4H/5)
    np.testing.assert_allclose(g.line, [1.0, 0.0, -160.0])  # u = W/2, pointing up
    assert math.isclose(g.angle, -math.pi / 2)
    for e in g.endpoints:
        assert e[0] == 160.0 and abs(homogeneous(e) @ g.line) < 1e-12
    assert g.endpoints[0][1] > g.endpoints[1][1]  # from f1's height upwards
    assert not g.lost and g.confidence == 1.0
    custom = gripper_features(100, 100, point=(0.4, 0.9), line_u=0.3, line_v=(0.1, 0.6))
    np.testing.assert_allclose(custom.point, [40.0, 90.0])
    np.testing.assert_allclose(custom.endpoints, [[30.0, 10.0], [30.0, 60.0]])
    assert math.isclose(custom.angle, math.pi / 2)
    with pytest.raises(ValueError, match="positive"):
        gripper_features(0, 10)


def test_features_are_read_only_and_serialisable():
    f = saliency_features(render_ellipse(48, 48, 20, 6, 0.3))
    with pytest.raises(ValueError):
        f.point[0] = 0.0
    d = f.to_dict()
    assert d["lost"] is False and len(d["line"]) == 3 and d["point"] == f.point.tolist()
    with pytest.raises(ValueError, match="shape"):
        SaliencyFeatures(point=np.zeros(3), line=np.zeros(3), angle=0.0, endpoints=np.zeros((2, 2)), elongation=1.0,
                         area=1.0, confidence=1.0)


def test_boolean_masks_work_like_binary_maps():
    # oracle perception hands over ground-truth bool masks
    S = render_ellipse(40, 50, 20, 6, 1.0) >= 0.5
    f = saliency_features(S)
    g = saliency_features(S.astype(np.float32))
    np.testing.assert_allclose(f.point, g.point)
    assert f.confidence == 1.0 and f.angle == g.angle
