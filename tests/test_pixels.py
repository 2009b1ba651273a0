import pytest

from langservo.pixels import REFERENCE_WIDTH, at_width


def test_at_width_scales_linearly_from_the_reference_camera():
    assert REFERENCE_WIDTH == 336
    assert at_width(12.0, 336) == 12.0
    assert at_width(12.0, 168) == 6.0
    assert at_width(3.0, 672, reference_width=224) == 9.0


def test_at_width_rejects_nonpositive_widths():
    with pytest.raises(ValueError, match="positive"):
        at_width(1.0, 0)
