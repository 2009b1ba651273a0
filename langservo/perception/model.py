"""CLIPU2Net perception through the segmentation predictor."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from langservo.perception.base import check_prompts
from langservo.perception.sides import SideFilterConfig, keep_side, named_side
from langservo.perception.upright import ImageUp, UprightConfig, quarter_turns, turn_image, unturn_maps


@dataclass
class ModelPerception:
    """Saliency maps S_fuse from a `SegmentationPredictor` (one vision pass for all prompts).

    sides: for a phrase that names the left or the right one, keep only that side's region when the map
    splits into several (`langservo.perception.sides`); None = the model's maps as they are.
    image_up: the world's up direction in the camera image, () -> (u, v) or None (a `TaskEnvironment`'s
    optional ``image_up``); with ``upright`` set, each frame is turned by the quarter turns that bring it
    nearest the right way up before the model sees it, and the maps are turned back
    (`langservo.perception.upright`). None (either): frames as the camera gives them.
    """

    predictor: Any  # langservo.segmentation.SegmentationPredictor; typed loosely to keep torch out of imports
    sides: SideFilterConfig | None = field(default_factory=SideFilterConfig)
    image_up: ImageUp | None = None
    upright: UprightConfig | None = field(default_factory=UprightConfig)
    name: str = field(default="model", init=False)
    _turns: int = field(default=0, init=False, repr=False)  # the quarter turn in use (kept with hysteresis)

    def reset(self) -> None:  # the predictor's text cache is valid across scenes
        self._turns = 0

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        return self.job(image, prompts)()

    def job(self, image: np.ndarray, prompts: Sequence[str]) -> Callable[[], np.ndarray]:
        """The model's work on `image` as a call to run later or on another thread (`perception.background`):
        what needs the environment (its ``image_up``, read from the arm) is read now, on the caller's thread."""
        prompts = check_prompts(prompts)
        if self.upright is not None and self.image_up is not None:
            self._turns = quarter_turns(self.image_up(), self.upright, self._turns)
        k = self._turns  # stays 0 without upright or image_up
        image = turn_image(np.array(image, copy=True), k)  # the caller may reuse its buffer

        def run() -> np.ndarray:
            maps = np.asarray(self.predictor.predict(image, prompts), dtype=np.float32)
            if self.sides is not None:  # in the upright frame: "left" is the left of a person facing the scene
                for i, phrase in enumerate(prompts):
                    side = named_side(phrase)
                    if side is not None:
                        maps[i] = keep_side(maps[i], side, self.sides)
            return unturn_maps(maps, k)

        return run
