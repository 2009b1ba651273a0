"""CLIPU2Net perception through the segmentation predictor."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.perception.base import check_prompts


@dataclass
class ModelPerception:
    """Saliency maps S_fuse from a `SegmentationPredictor` (one vision pass for all prompts)."""

    predictor: Any  # langservo.segmentation.SegmentationPredictor; typed loosely to keep torch out of imports
    name: str = field(default="model", init=False)

    def reset(self) -> None:  # the predictor's text cache is valid across scenes
        return None

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        return np.asarray(self.predictor.predict(image, check_prompts(prompts)), dtype=np.float32)
