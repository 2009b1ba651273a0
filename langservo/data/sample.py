"""The one record every referring-segmentation dataset yields.

Datasets return raw samples (uint8 image, boolean mask, phrase); turning them into tensors at the model's
input size is the transform's job (:mod:`langservo.data.transforms`), so the same dataset serves training
at any resolution and evaluation at the original resolution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class ReferringSample:
    """One (image, phrase, mask) task.

    Attributes:
        image: (H, W, 3) uint8 RGB.
        mask: (H, W) bool, pixels the phrase refers to (all False for a negative).
        phrase: the referring expression.
        task_id: stable identifier of the task (used by evaluation to group and report).
        image_id: identifier of the image; tasks sharing it share the image.
        kind: what the phrase refers to: "object", "part", "affordance", "category", "negative", ...
        negative: True when the phrase does not refer to anything in the image (CLIPSeg-style negative).
        meta: anything else a dataset wants to carry (e.g. the object name).
    """

    image: np.ndarray
    mask: np.ndarray
    phrase: str
    task_id: str
    image_id: str
    kind: str = "object"
    negative: bool = False
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.image.ndim != 3 or self.image.shape[2] != 3 or self.image.dtype != np.uint8:
            raise ValueError(f"image must be (H, W, 3) uint8, got {self.image.shape} {self.image.dtype}")
        if self.mask.shape != self.image.shape[:2]:
            raise ValueError(f"mask shape {self.mask.shape} does not match image {self.image.shape[:2]}")
        if self.mask.dtype != bool:
            self.mask = self.mask.astype(bool)
