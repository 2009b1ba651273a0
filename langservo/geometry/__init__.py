"""Geometric constraints from saliency maps: homogeneous points and lines, constraint errors, PCA features."""

from langservo.geometry.spec import CONSTRAINT_KINDS, FEATURE_SOURCES, ConstraintSpec

__all__ = ["CONSTRAINT_KINDS", "FEATURE_SOURCES", "ConstraintSpec"]
