"""CLIPU2Net perception through the segmentation predictor."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.perception.base import check_prompts
from langservo.perception.sides import SideFilterConfig, keep_side, named_side


@dataclass
class ModelPerception:
    """Saliency maps S_fuse from a `SegmentationPredictor` (one vision pass for all prompts).

    sides: for a phrase that names the left or the right one, keep only that side's region when the map
    splits into several (`langservo.perception.sides`); None = the model's maps as they are.
    """

    predictor: Any  # langservo.segmentation.SegmentationPredictor; typed loosely to keep torch out of imports
    sides: SideFilterConfig | None = field(default_factory=SideFilterConfig)
    name: str = field(default="model", init=False)

    def reset(self) -> None:  # the predictor's text cache is valid across scenes
        return None

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        prompts = check_prompts(prompts)
        maps = np.asarray(self.predictor.predict(image, prompts), dtype=np.float32)
        if self.sides is not None:
            for k, phrase in enumerate(prompts):
                side = named_side(phrase)
                if side is not None:
                    maps[k] = keep_side(maps[k], side, self.sides)
        return maps
