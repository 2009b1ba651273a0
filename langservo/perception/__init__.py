"""Perception front-ends behind one interface: an RGB frame and prompts in, saliency maps out.

- `ModelPerception`: CLIPU2Net through `SegmentationPredictor` (the paper's system).
- `OraclePerception`: ground-truth masks of the phrase's object/part (tests control alone).
- `TrackingPerception`: the paper's classical comparison (Vita-style): regions annotated once on the
  first frame, then tracked with KLT optical flow, never re-detected.
"""

from langservo.perception.base import Perception, MaskLookup
from langservo.perception.classical import TrackingConfig, TrackingPerception
from langservo.perception.model import ModelPerception
from langservo.perception.oracle import OraclePerception

__all__ = [
    "MaskLookup",
    "ModelPerception",
    "OraclePerception",
    "Perception",
    "TrackingConfig",
    "TrackingPerception",
]
