"""Constraint specifications: which base constraint, bound to which features.

A plan (see `langservo.planning`) holds a list of these; `langservo.geometry` turns them into
error vectors. Kept free of numpy so that plans can be (de)serialised anywhere.

Feature sources:
- ``"gripper"``: the heuristic gripper features (static point f1 = (W/2, 4H/5) and the vertical
  line through the image centre); used in object-gripper interaction.
- ``"carried"``: features of the object held in the gripper (prompt l1), computed once; used in
  object-object interaction.
- ``"target"``: features of the target (prompt l2), updated every frame.

Which parts of each source a constraint uses:
- ``p2p``: point of `source` -> point of `target` (e = f2 - f1, 2 values, px)
- ``p2l``: point of `source` on line of `target` (e = f1 . f34, 1 value, px)
- ``l2l``: both endpoints of the line of `source` on the line of `target` (2 values, px)
- ``par``: line of `source` parallel to line of `target` (sine of the angle, 1 value)
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Literal

ConstraintKind = Literal["p2p", "p2l", "l2l", "par"]
FeatureSource = Literal["gripper", "carried", "target"]

CONSTRAINT_KINDS: tuple[str, ...] = ("p2p", "p2l", "l2l", "par")
FEATURE_SOURCES: tuple[str, ...] = ("gripper", "carried", "target")


@dataclass(frozen=True)
class ConstraintSpec:
    """One geometric constraint with its feature bindings."""

    kind: ConstraintKind
    source: FeatureSource = "gripper"
    target: FeatureSource = "target"

    def __post_init__(self) -> None:
        if self.kind not in CONSTRAINT_KINDS:
            raise ValueError(
                f"unknown constraint kind {self.kind!r}; expected one of {', '.join(CONSTRAINT_KINDS)}"
            )
        for field_name in ("source", "target"):
            value = getattr(self, field_name)
            if value not in FEATURE_SOURCES:
                raise ValueError(
                    f"unknown feature source {field_name}={value!r}; expected one of {', '.join(FEATURE_SOURCES)}"
                )
        if self.source == self.target:
            raise ValueError(f"constraint {self.kind} binds {self.source!r} to itself")

    def to_dict(self) -> dict[str, str]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ConstraintSpec":
        if "kind" not in data:
            raise ValueError(f"constraint entry {data!r} has no 'kind'")
        return cls(kind=data["kind"], source=data.get("source", "gripper"), target=data.get("target", "target"))

    @classmethod
    def parse(cls, text: str, source: FeatureSource = "gripper") -> "ConstraintSpec":
        """From a bare kind name as written in the task table ("p2p"), with the given source."""
        return cls(kind=text.strip(), source=source)  # type: ignore[arg-type]
