"""Perception front-ends behind one interface: an RGB frame and prompts in, saliency maps out.

- `ModelPerception`: CLIPU2Net through `SegmentationPredictor` (the paper's system), on frames turned
  the right way up where the environment knows which way that is (`upright`), with the named side kept
  where a map splits in two (`sides`).
- `OraclePerception`: ground-truth masks of the phrase's object/part (tests control alone).
- `TrackingPerception`: the paper's classical comparison (Vita-style): regions annotated once on the
  first frame, then tracked with KLT optical flow, never re-detected.
- `BackgroundPerception`: any of the segmenters above it (model, oracle) run slowly in the background (a
  worker thread or a simulated latency, `latency`), KLT tracking in between, each result brought forward to
  the current frame (`background`).
"""

from langservo.perception.background import BackgroundConfig, BackgroundPerception
from langservo.perception.base import Perception, MaskLookup
from langservo.perception.classical import TrackingConfig, TrackingPerception
from langservo.perception.model import ModelPerception
from langservo.perception.oracle import OraclePerception
from langservo.perception.sides import SideFilterConfig
from langservo.perception.upright import UprightConfig

__all__ = [
    "BackgroundConfig",
    "BackgroundPerception",
    "MaskLookup",
    "ModelPerception",
    "OraclePerception",
    "Perception",
    "SideFilterConfig",
    "TrackingConfig",
    "TrackingPerception",
    "UprightConfig",
]
