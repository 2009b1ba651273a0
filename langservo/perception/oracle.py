"""Oracle perception: saliency map = ground-truth mask of the phrase's object or part."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from langservo.perception.base import MaskLookup, check_prompts


@dataclass
class OraclePerception:
    """Ground-truth masks from the simulator's renderer (to test control without a model).

    `lookup(phrase)` must return the mask for the frame that was just rendered; the simulator
    keeps its last observation for that.
    """

    lookup: MaskLookup
    name: str = field(default="oracle", init=False)

    def reset(self) -> None:  # stateless
        return None

    def job(self, image: np.ndarray, prompts: Sequence[str]) -> Callable[[], np.ndarray]:
        """The masks of this frame, read now (the lookup tracks the last rendered frame), handed back later:
        the oracle as a slow segmenter (`perception.background`)."""
        maps = self.saliency(image, prompts)
        return lambda: maps

    def saliency(self, image: np.ndarray, prompts: Sequence[str]) -> np.ndarray:
        h, w = image.shape[:2]
        maps = np.zeros((len(check_prompts(prompts)), h, w), dtype=np.float32)
        for k, phrase in enumerate(prompts):
            mask = np.asarray(self.lookup(phrase), dtype=bool)
            if mask.shape != (h, w):
                raise ValueError(f"oracle mask for {phrase!r} has shape {mask.shape}, image is {(h, w)}")
            maps[k] = mask
        return maps
