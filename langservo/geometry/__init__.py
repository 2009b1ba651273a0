"""Geometric constraints from saliency maps: homogeneous points and lines, constraint errors, PCA features.

The names load on first access (see `langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "Constraint": "constraints", "LineToLine": "constraints", "Parallel": "constraints",
    "PointToLine": "constraints", "PointToPoint": "constraints", "StackedError": "constraints",
    "TargetLostError": "constraints", "constraint_errors": "constraints", "constraint_for": "constraints",
    "error_layout": "constraints", "l2l": "constraints", "p2l": "constraints", "p2p": "constraints",
    "par": "constraints", "stack_errors": "constraints", "tolerances_for": "constraints",
    "draw_constraints": "drawing",
    "SaliencyFeatures": "features", "gripper_features": "features", "saliency_features": "features",
    "GeometryError": "homogeneous", "direction_angle": "homogeneous", "homogeneous": "homogeneous",
    "line_angle": "homogeneous", "line_direction": "homogeneous", "line_from_point_direction": "homogeneous",
    "line_through": "homogeneous", "normalize_line": "homogeneous", "project_onto_line": "homogeneous",
    "signed_distance": "homogeneous",
    "INTERACTIONS": "interaction", "FeatureConfig": "interaction", "ObjectGripperInteraction": "interaction",
    "ObjectObjectInteraction": "interaction", "interaction_for_specs": "interaction",
    "make_interaction": "interaction",
    "CONSTRAINT_KINDS": "spec", "FEATURE_SOURCES": "spec", "ConstraintSpec": "spec",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .constraints import (
        Constraint,
        LineToLine,
        Parallel,
        PointToLine,
        PointToPoint,
        StackedError,
        TargetLostError,
        constraint_errors,
        constraint_for,
        error_layout,
        l2l,
        p2l,
        p2p,
        par,
        stack_errors,
        tolerances_for,
    )
    from .drawing import draw_constraints
    from .features import SaliencyFeatures, gripper_features, saliency_features
    from .homogeneous import (
        GeometryError,
        direction_angle,
        homogeneous,
        line_angle,
        line_direction,
        line_from_point_direction,
        line_through,
        normalize_line,
        project_onto_line,
        signed_distance,
    )
    from .interaction import (
        INTERACTIONS,
        FeatureConfig,
        ObjectGripperInteraction,
        ObjectObjectInteraction,
        interaction_for_specs,
        make_interaction,
    )
    from .spec import CONSTRAINT_KINDS, FEATURE_SOURCES, ConstraintSpec

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
