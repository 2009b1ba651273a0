"""DIS5K (Qin et al. 2022): highly accurate dichotomous segmentation, the category as the prompt.

Layout::

    ROOT/DIS-TR/{im,gt}/   ROOT/DIS-VD/{im,gt}/   ROOT/DIS-TE1..4/{im,gt}/
    im/<name>.jpg, gt/<name>.png, name = "<group>#<Group>#<k>#<Category>#<id>"
    e.g. 1#Accessories#1#Bag#2339506821_83cf9f1d22_o

Splits: train (DIS-TR), val (DIS-VD), test (DIS-TE1..4), te1..te4 (one test subset). ``ROOT`` may also be one
subset folder holding ``im/`` and ``gt/`` directly (then ``split`` is ignored).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from langservo.data.base import ReferringDataset, check_index
from langservo.data.imageio import read_mask, read_rgb
from langservo.data.prompts import apply_template
from langservo.data.sample import ReferringSample

DIS_SPLITS: dict[str, tuple[str, ...]] = {
    "train": ("DIS-TR",),
    "val": ("DIS-VD",),
    "test": ("DIS-TE1", "DIS-TE2", "DIS-TE3", "DIS-TE4"),
    "te1": ("DIS-TE1",), "te2": ("DIS-TE2",), "te3": ("DIS-TE3",), "te4": ("DIS-TE4",),
}


def category_from_name(stem: str) -> str:
    """``1#Accessories#1#Bag#2339...`` -> ``bag``; ``Cigarette-Lighter`` / ``Ferris_wheel`` -> spaced words."""
    parts = stem.split("#")
    if len(parts) < 4:
        raise ValueError(f"DIS5K file name {stem!r} is not '<g>#<Group>#<k>#<Category>#<id>'")
    cat = re.sub(r"[-_]+", " ", parts[3])
    cat = re.sub(r"(?<=[a-z])(?=[A-Z])", " ", cat)  # CamelCase -> Camel Case
    return cat.strip().lower()


class DIS5KDataset(ReferringDataset):
    """One task per image: the category name (templated in training) and the ground-truth mask."""

    name = "dis5k"

    def __init__(self, root: str | Path, split: str = "train", templates: bool = True) -> None:
        self.root = Path(root)
        self.templates = templates
        if (self.root / "im").is_dir():
            folders = [self.root]
        else:
            if split not in DIS_SPLITS:
                raise ValueError(f"unknown DIS5K split {split!r}; use one of {sorted(DIS_SPLITS)}")
            folders = [self.root / d for d in DIS_SPLITS[split]]
            missing = [str(f) for f in folders if not (f / "im").is_dir()]
            if missing:
                raise FileNotFoundError(f"DIS5K: {missing} not found; --root must hold DIS-TR, DIS-VD, DIS-TE1..4")
        self.items: list[tuple[Path, Path, str]] = []
        for folder in folders:
            for im in sorted((folder / "im").glob("*.jpg")):
                gt = folder / "gt" / f"{im.stem}.png"
                if not gt.is_file():
                    raise FileNotFoundError(f"DIS5K: ground truth {gt} missing for {im}")
                self.items.append((im, gt, category_from_name(im.stem)))
        if not self.items:
            raise ValueError(f"DIS5K: no im/*.jpg under {folders}")
        self._vocab = sorted({c for _, _, c in self.items})

    def __len__(self) -> int:
        return len(self.items)

    def image_key(self, index: int) -> str:
        return str(self.items[index][0])

    def positive_phrases(self, index: int) -> frozenset[str]:
        return frozenset({self.items[index][2]})

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        index = check_index(index, len(self), self.name)
        im, gt, cat = self.items[index]
        image = read_rgb(im)
        mask = read_mask(gt)
        if mask.shape != image.shape[:2]:
            raise ValueError(f"DIS5K: {gt} is {mask.shape}, image is {image.shape[:2]}")
        phrase = apply_template(cat, rng) if self.templates else cat
        return ReferringSample(image=image, mask=mask, phrase=phrase, task_id=im.stem, image_id=im.stem,
                               kind="category", meta={"category": cat})
