"""VGPhraseCut (Wu et al. 2020): phrases with polygon regions on Visual Genome images.

Layout (as distributed, ``data/VGPhraseCut_v0``)::

    ROOT/refer_{split}.json        list of tasks: task_id, image_id, phrase, Polygons, instance_boxes, ...
    ROOT/image_data_split.json     optional: image_id, split, width, height
    ROOT/images/{image_id}.jpg     Visual Genome images

``Polygons`` holds one entry per instance; an instance is a list of polygons; a polygon is a list of
``[x, y]`` pixel points. The task mask is the union of all polygons, rasterised with ``cv2.fillPoly``.
Splits are the dataset's: train, val, test, miniv (``val_miniv`` style joins take several).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from langservo.data.base import ReferringDataset, check_index
from langservo.data.imageio import read_rgb
from langservo.data.prompts import apply_template
from langservo.data.sample import ReferringSample

PHRASECUT_SPLITS: tuple[str, ...] = ("train", "val", "test", "miniv")


def polygons_to_mask(polygons: Sequence[Sequence[Sequence[float]]], height: int, width: int) -> np.ndarray:
    """Rasterise polygons (each a list of [x, y] points, pixels) into an (H, W) bool mask (union)."""
    mask = np.zeros((height, width), dtype=np.uint8)
    pts = [np.round(np.asarray(p, dtype=np.float64)).astype(np.int32).reshape(-1, 1, 2)
           for p in polygons if len(p) >= 3]
    if pts:
        cv2.fillPoly(mask, pts, 1)
    return mask.astype(bool)


def task_polygons(task: dict) -> list:
    """All polygons of a task, instances flattened."""
    out: list = []
    for instance in task.get("Polygons", []):
        out.extend(instance)
    return out


class PhraseCutDataset(ReferringDataset):
    """One task per phrase. ``templates=True`` wraps phrases in random CLIPSeg-style templates in training."""

    name = "phrasecut"

    def __init__(self, root: str | Path, split: str = "train", templates: bool = True) -> None:
        self.root = Path(root)
        self.templates = templates
        splits = split.split("_")
        bad = [s for s in splits if s not in PHRASECUT_SPLITS]
        if bad:
            raise ValueError(f"unknown PhraseCut split {bad}; use one of {PHRASECUT_SPLITS} (join with '_')")
        self.tasks: list[dict] = []
        for s in splits:
            path = self.root / f"refer_{s}.json"
            if not path.is_file():
                raise FileNotFoundError(
                    f"PhraseCut: {path} not found; --root must be the folder holding refer_{{split}}.json "
                    "and images/ (VGPhraseCut_v0)")
            with open(path) as f:
                tasks = json.load(f)
            if not isinstance(tasks, list):
                raise ValueError(f"{path}: expected a JSON list of tasks")
            for t in tasks:
                for key in ("image_id", "phrase", "Polygons"):
                    if key not in t:
                        raise ValueError(f"{path}: task {t.get('task_id')} lacks {key!r}")
            self.tasks.extend(tasks)
        self.image_sizes: dict[int, tuple[int, int]] = {}
        info = self.root / "image_data_split.json"
        if info.is_file():
            with open(info) as f:
                for img in json.load(f):
                    self.image_sizes[int(img["image_id"])] = (int(img["height"]), int(img["width"]))
        self._phrases_by_image: dict[int, set[str]] = {}
        for t in self.tasks:
            self._phrases_by_image.setdefault(int(t["image_id"]), set()).add(t["phrase"])
        self._vocab = sorted({t["phrase"] for t in self.tasks})

    def __len__(self) -> int:
        return len(self.tasks)

    def image_path(self, image_id: int) -> Path:
        return self.root / "images" / f"{image_id}.jpg"

    def image_key(self, index: int) -> str:
        return str(self.tasks[index]["image_id"])

    def positive_phrases(self, index: int) -> frozenset[str]:
        return frozenset(self._phrases_by_image[int(self.tasks[index]["image_id"])])

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        index = check_index(index, len(self), self.name)
        task = self.tasks[index]
        image_id = int(task["image_id"])
        image = read_rgb(self.image_path(image_id))
        h, w = image.shape[:2]
        mask = polygons_to_mask(task_polygons(task), h, w)
        phrase = apply_template(task["phrase"], rng) if self.templates else task["phrase"]
        return ReferringSample(
            image=image, mask=mask, phrase=phrase, task_id=str(task.get("task_id", index)),
            image_id=str(image_id), kind="phrase", meta={"phrase": task["phrase"]},
        )
