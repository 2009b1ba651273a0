import pytest

from langservo.geometry import ConstraintSpec


def test_round_trip():
    spec = ConstraintSpec("par", source="carried")
    assert ConstraintSpec.from_dict(spec.to_dict()) == spec


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"kind": "p2x"}, "unknown constraint kind"),
        ({"kind": "p2p", "source": "elbow"}, "unknown feature source"),
        ({"kind": "p2p", "source": "target"}, "to itself"),
    ],
)
def test_bad_specs_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ConstraintSpec(**kwargs)
