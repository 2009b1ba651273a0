"""From a raw :class:`ReferringSample` to model tensors: resize, augment, CLIP-normalise.

Horizontal flips mirror the scene, so "the left handle" becomes the right one: a flipped sample's phrase
has its left/right words swapped (``swap_left_right``) instead of being skipped, which keeps the
augmentation for those phrases and teaches the model what the words mean.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from langservo.data.sample import ReferringSample
from langservo.pixels import REFERENCE_WIDTH

CLIP_MEAN: tuple[float, float, float] = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD: tuple[float, float, float] = (0.26862954, 0.26130258, 0.27577711)

_LR = {"left": "right", "right": "left", "leftmost": "rightmost", "rightmost": "leftmost",
       "lefthand": "righthand", "righthand": "lefthand"}
_LR_RE = re.compile(r"\b(" + "|".join(_LR) + r")\b", re.IGNORECASE)


def swap_left_right(phrase: str) -> str:
    """Swap the words left/right (and leftmost/rightmost) keeping their capitalisation."""

    def repl(m: re.Match[str]) -> str:
        word = m.group(0)
        out = _LR[word.lower()]
        return out.capitalize() if word[0].isupper() else out

    return _LR_RE.sub(repl, phrase)


def normalize_image(image: np.ndarray, mean: tuple[float, float, float] = CLIP_MEAN,
                    std: tuple[float, float, float] = CLIP_STD) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H, W) float32, normalised with ``mean``/``std`` (CLIP's by default)."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    mean = torch.tensor(mean).view(3, 1, 1)
    std = torch.tensor(std).view(3, 1, 1)
    return (x - mean) / std


def resize_pair(image: np.ndarray, mask: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Resize image (area/linear) and mask to (size, size); the mask keeps soft edges as float32 in [0, 1].

    A soft mask (fraction of each output pixel covered) is the exact target after downsampling, and the
    loss takes it as is; evaluation never goes through this path (it scores at the original size).
    """
    h, w = mask.shape
    if (h, w) == (size, size):
        return image, mask.astype(np.float32)
    img = cv2.resize(image, (size, size), interpolation=_interpolation(h, w, size))
    return img, resize_mask(mask, size)


def _interpolation(h: int, w: int, size: int) -> int:
    return cv2.INTER_AREA if size < min(h, w) else cv2.INTER_LINEAR


def resize_mask(mask: np.ndarray, size: int) -> np.ndarray:
    """(H, W) mask -> (size, size) float32 in [0, 1], resized as ``resize_pair`` does."""
    h, w = mask.shape
    if (h, w) == (size, size):
        return mask.astype(np.float32)
    m = cv2.resize(mask.astype(np.float32), (size, size), interpolation=_interpolation(h, w, size))
    return np.clip(m, 0.0, 1.0)


@dataclass(frozen=True)
class TransformConfig:
    """Input pipeline settings.

    image_size: model input side (px). flip_prob: horizontal flip probability (training only).
    jitter: max relative brightness/contrast change (training only; 0 disables).
    """

    image_size: int = REFERENCE_WIDTH
    flip_prob: float = 0.5
    jitter: float = 0.2
    mean: tuple[float, float, float] = CLIP_MEAN
    std: tuple[float, float, float] = CLIP_STD


class ReferringTransform:
    """Callable ``(sample, rng) -> dict(pixel_values (3,S,S), mask (1,S,S), phrase, negative)``.

    ``rng=None`` means no augmentation (evaluation / validation).
    """

    def __init__(self, config: TransformConfig) -> None:
        if config.image_size < 16:
            raise ValueError(f"image_size must be >= 16, got {config.image_size}")
        self.config = config

    def __call__(self, sample: ReferringSample, rng: np.random.Generator | None = None) -> dict:
        out = self.group([sample], rng)
        return {"pixel_values": out["pixel_values"], "mask": out["masks"][0], "phrase": out["phrases"][0],
                "negative": out["negatives"][0]}

    def group(self, samples: Sequence[ReferringSample], rng: np.random.Generator | None = None) -> dict:
        """Several tasks on one image, augmented alike (one flip, one jitter draw) so that they can share
        one image encoding: ``dict(pixel_values (3,S,S), masks (P,1,S,S), phrases list[str],
        negatives list[bool])``. The image is taken from ``samples[0]``."""
        if not samples:
            raise ValueError("a group needs at least one sample")
        size = self.config.image_size
        image, mask0 = resize_pair(samples[0].image, samples[0].mask, size)
        masks = [mask0] + [resize_mask(s.mask, size) for s in samples[1:]]
        phrases = [s.phrase for s in samples]
        if rng is not None:
            if rng.random() < self.config.flip_prob:
                image = image[:, ::-1]
                masks = [m[:, ::-1] for m in masks]
                phrases = [swap_left_right(p) for p in phrases]
            if self.config.jitter > 0:
                j = self.config.jitter
                gain = 1.0 + rng.uniform(-j, j)
                bias = rng.uniform(-j, j) * 64.0
                image = np.clip(image.astype(np.float32) * gain + bias, 0, 255).astype(np.uint8)
        return {
            "pixel_values": normalize_image(image, self.config.mean, self.config.std),
            "masks": torch.from_numpy(np.ascontiguousarray(np.stack(masks), dtype=np.float32))[:, None],
            "phrases": phrases,
            "negatives": [bool(s.negative) for s in samples],
        }


def collate_groups(groups: list[dict]) -> dict:
    """Stack ``ReferringTransform.group`` outputs of G images with P_g tasks each: pixel_values (G,3,S,S),
    mask (sum P_g,1,S,S), phrase list[str], negative (sum P_g,) bool, image_index (sum P_g,) long (the
    image of each task)."""
    if not groups:
        raise ValueError("cannot collate an empty batch")
    return {
        "pixel_values": torch.stack([g["pixel_values"] for g in groups]),
        "mask": torch.cat([g["masks"] for g in groups]),
        "phrase": [p for g in groups for p in g["phrases"]],
        "negative": torch.tensor([n for g in groups for n in g["negatives"]]),
        "image_index": torch.tensor([i for i, g in enumerate(groups) for _ in g["phrases"]], dtype=torch.long),
    }


def collate(items: list[dict]) -> dict:
    """Stack a list of transformed samples: pixel_values (B,3,S,S), mask (B,1,S,S), phrase list[str]."""
    if not items:
        raise ValueError("cannot collate an empty batch")
    return {
        "pixel_values": torch.stack([it["pixel_values"] for it in items]),
        "mask": torch.stack([it["mask"] for it in items]),
        "phrase": [it["phrase"] for it in items],
        "negative": torch.tensor([it["negative"] for it in items]),
    }
