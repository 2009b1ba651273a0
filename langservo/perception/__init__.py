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

The names load on first access (see `langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "BackgroundConfig": "background", "BackgroundPerception": "background",
    "MaskLookup": "base", "Perception": "base",
    "TrackingConfig": "classical", "TrackingPerception": "classical",
    "ModelPerception": "model",
    "OraclePerception": "oracle",
    "SideFilterConfig": "sides",
    "UprightConfig": "upright",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .background import BackgroundConfig, BackgroundPerception
    from .base import MaskLookup, Perception
    from .classical import TrackingConfig, TrackingPerception
    from .model import ModelPerception
    from .oracle import OraclePerception
    from .sides import SideFilterConfig
    from .upright import UprightConfig

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
