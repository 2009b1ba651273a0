"""Your own labelled photos as referring tasks: what the COCO and Labelme loaders share.

A loader turns its files into :class:`LabelledImage` records (instances with a category, an optional parent
instance for parts, optional own phrases and a mask stored as a COCO RLE); :class:`LabelledDataset` turns
those into tasks with these phrase rules:

- an object category gives one task per image, "the <name>" (underscores become spaces, lower case), its
  mask the union of that category's instances in the image, each with its parts' pixels (so a mug body and
  its handle may be labelled as separate, non-overlapping polygons and "the mug" is both);
- a part (an instance whose ``parent`` is another instance) gives "the <part> of the <parent>", its mask
  the parts' pixels, and carries its objects' masks so that the part metrics (leak onto the rest of the
  object, IoU with the whole object) are computed;
- the phrase file (``phrases: FILE``, YAML or JSON: ``category name -> [phrase, ...]``) replaces those
  defaults; its first phrase is the one evaluation uses, the others are drawn in training. In a part's
  phrases ``{parent}`` stands for the parent's name (``handle: ["the handle of the {parent}"]``);
- an annotation's own ``"phrases"`` list adds a task for that instance alone ("the red mug on the left");
- negatives: phrases of categories absent from an image (``negatives: N`` per image for evaluation; in
  training ``negative_prob`` draws them from the vocabulary, as for the other datasets).

Splits: ``all``; or ``train`` / ``test``, images in file-name order, every ``test_every``-th (default 5th)
to test, as the UMD loader does with instances.
"""

from __future__ import annotations

import hashlib
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from langservo.data.base import ReferringDataset, check_index
from langservo.data.imageio import read_rgb
from langservo.data.prompts import apply_template
from langservo.data.sample import ReferringSample

SPLITS: tuple[str, ...] = ("all", "train", "test")


class LabelError(ValueError):
    """A label file holds something that cannot be a referring task (the message names file and annotation)."""


@dataclass(frozen=True)
class Instance:
    """One labelled object or part. ``where`` names it in messages ("annotation 17", "shape 3 'mug'");
    ``parent``: index of its object among the image's instances; ``rle``: its mask (pycocotools RLE)."""

    where: str
    category: str
    rle: dict[str, Any]
    parent: int | None = None
    phrases: tuple[str, ...] = ()


@dataclass(frozen=True)
class LabelledImage:
    """One photo: where it is (or its embedded bytes), its declared size, its instances, its label file."""

    image_id: str
    path: Path | None
    height: int
    width: int
    instances: tuple[Instance, ...]
    source: Path
    data: bytes | None = None


@dataclass(frozen=True)
class _Task:
    image: int
    phrases: tuple[str, ...]  # the first is canonical
    members: tuple[int, ...]  # instances whose full masks make the target
    kind: str  # object, part or negative
    parents: tuple[int, ...] = ()  # for parts: their objects


def decode_rle(rle: dict[str, Any]) -> np.ndarray:
    """(H, W) bool of a COCO RLE (pycocotools' decode; its numpy-2 DeprecationWarning silenced)."""
    import warnings

    from pycocotools import mask as mask_utils

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return mask_utils.decode(rle).astype(bool)


def spaced(name: str) -> str:
    """``mouse_traps`` -> ``mouse traps`` (lower case, single spaces)."""
    return " ".join(name.replace("_", " ").split()).lower()


def check_phrases(value: Any, where: str) -> tuple[str, ...]:
    """A non-empty list of non-empty strings (a single string is one phrase)."""
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(p, str) and p.strip() for p in value):
        raise LabelError(f"{where}: phrases must be a non-empty list of non-empty strings, got {value!r}")
    return tuple(p.strip() for p in value)


class PhraseBook:
    """Phrases of each category: the phrase file's, else the defaults built from the name."""

    def __init__(self, table: dict[str, tuple[str, ...]] | None = None) -> None:
        self.table = dict(table or {})

    @classmethod
    def from_file(cls, path: str | Path | None, categories: Sequence[str]) -> "PhraseBook":
        if path is None:
            return cls()
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"phrase file {p} not found")
        try:
            data = yaml.safe_load(p.read_text())  # YAML reads JSON too
        except yaml.YAMLError as exc:
            raise LabelError(f"{p}: cannot parse the phrase file: {exc}") from exc
        if not isinstance(data, dict):
            raise LabelError(f"{p}: the phrase file must map category names to lists of phrases")
        unknown = sorted(str(k) for k in data if k not in set(categories))
        if unknown:
            raise LabelError(f"{p}: unknown categories {unknown}; the labels have {sorted(set(categories))}")
        return cls({k: check_phrases(v, f"{p}: category {k!r}") for k, v in data.items()})

    def object_phrases(self, category: str) -> tuple[str, ...]:
        return self.table.get(category) or (f"the {spaced(category)}",)

    def part_phrases(self, part: str, parent: str) -> tuple[str, ...]:
        given = self.table.get(part)
        if given:
            return tuple(p.replace("{parent}", spaced(parent)) for p in given)
        return (f"the {spaced(part)} of the {spaced(parent)}",)


def select_split(names: Sequence[str], split: str, test_every: int) -> set[str]:
    """The names (sorted) of ``split``: all, or train / test with every ``test_every``-th in test."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if test_every < 2:
        raise ValueError(f"test_every must be >= 2, got {test_every}")
    ordered = sorted(names)
    if split == "all":
        return set(ordered)
    test = {n for i, n in enumerate(ordered) if i % test_every == test_every - 1}
    return test if split == "test" else set(ordered) - test


def check_parents(instances: Sequence[Instance], source: Path) -> None:
    """A parent is another instance of the same image that is not itself a part."""
    for inst in instances:
        if inst.parent is None:
            continue
        parent = instances[inst.parent]
        if parent is inst:
            raise LabelError(f"{source}: {inst.where}: its parent is itself")
        if parent.parent is not None:
            raise LabelError(f"{source}: {inst.where}: its parent ({parent.where}) is itself a part; "
                             "parts must belong to whole objects")


class LabelledDataset(ReferringDataset):
    """Tasks of labelled photos (see the module's docstring); subclasses read their format into images."""

    name = "labelled"

    def __init__(self, images: Sequence[LabelledImage], book: PhraseBook, categories: Sequence[str],
                 files: Sequence[Path], negatives: int = 0, templates: bool = True) -> None:
        if negatives < 0:
            raise ValueError(f"negatives must be >= 0, got {negatives}")
        self.images = list(images)
        self.book = book
        self.templates = templates
        self._files = list(files)
        self.tasks: list[_Task] = []
        self._positives: list[frozenset[str]] = []
        object_phrases = {c: book.object_phrases(c)[0] for c in categories}
        vocab: set[str] = {p for c in categories for p in book.object_phrases(c)}
        for k, img in enumerate(self.images):
            tasks = self._image_tasks(k, img)
            positives = frozenset(p for t in tasks for p in t.phrases)
            vocab |= positives
            absent = sorted(p for p in set(object_phrases.values()) if p not in positives)
            if negatives and absent:
                rng = np.random.default_rng(zlib.crc32(img.image_id.encode()))
                picked = rng.choice(len(absent), size=min(negatives, len(absent)), replace=False)
                tasks += [_Task(k, (absent[int(i)],), (), "negative") for i in sorted(picked)]
            self.tasks += tasks
            self._positives += [positives] * len(tasks)
        if not self.tasks:
            raise ValueError(f"{self.name}: no labelled instances in {[str(f) for f in self._files]}")
        self._vocab = sorted(vocab)
        self._cached: tuple[int, np.ndarray] | None = None

    def _image_tasks(self, k: int, img: LabelledImage) -> list[_Task]:
        """One task per distinct canonical phrase of the image (instances sharing it are one target)."""
        groups: dict[str, dict[str, Any]] = {}

        def add(phrases: tuple[str, ...], member: int, kind: str, parent: int | None) -> None:
            g = groups.setdefault(phrases[0], {"phrases": [], "members": [], "kind": kind, "parents": []})
            g["phrases"] += [p for p in phrases if p not in g["phrases"]]
            g["members"].append(member)
            if parent is not None and parent not in g["parents"]:
                g["parents"].append(parent)

        for i, inst in enumerate(img.instances):
            if inst.parent is None:
                add(self.book.object_phrases(inst.category), i, "object", None)
            else:
                parent = img.instances[inst.parent].category
                add(self.book.part_phrases(inst.category, parent), i, "part", inst.parent)
            if inst.phrases:
                add(inst.phrases, i, "object" if inst.parent is None else "part", inst.parent)
        return [_Task(k, tuple(g["phrases"]), tuple(g["members"]), g["kind"], tuple(g["parents"]))
                for g in groups.values()]

    # --- masks and images -------------------------------------------------------------------------
    def full_mask(self, image: int, members: Sequence[int]) -> np.ndarray:
        """Union of the instances' masks, each object with its parts' pixels."""
        img = self.images[image]
        wanted = set(members) | {j for j, inst in enumerate(img.instances) if inst.parent in set(members)}
        out = np.zeros((img.height, img.width), bool)
        for j in sorted(wanted):
            out |= decode_rle(img.instances[j].rle)
        return out

    def read_image(self, image: int) -> np.ndarray:
        if self._cached is not None and self._cached[0] == image:
            return self._cached[1]
        img = self.images[image]
        if img.data is not None:
            import cv2

            bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
            if bgr is None:
                raise LabelError(f"{img.source}: the embedded image (imageData) cannot be decoded")
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        else:
            rgb = read_rgb(img.path)
        if rgb.shape[:2] != (img.height, img.width):
            raise LabelError(f"{img.source}: image {img.path or '(embedded)'} is {rgb.shape[1]}x{rgb.shape[0]} "
                             f"(width x height), the labels say {img.width}x{img.height}")
        self._cached = (image, rgb)
        return rgb

    # --- ReferringDataset ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.tasks)

    def image_key(self, index: int) -> str:
        return self.images[self.tasks[index].image].image_id

    def positive_phrases(self, index: int) -> frozenset[str]:
        return self._positives[index]

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def fingerprint(self) -> str:
        """SHA-256 over the label files, then every image's bytes (your own sets are small)."""
        digest = hashlib.sha256()
        for f in self._files:
            digest.update(Path(f).read_bytes())
        for img in self.images:
            digest.update(img.data if img.data is not None else Path(img.path).read_bytes())
        return digest.hexdigest()

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        index = check_index(index, len(self), self.name)
        t = self.tasks[index]
        img = self.images[t.image]
        image = self.read_image(t.image)
        phrase = t.phrases[0] if rng is None else t.phrases[int(rng.integers(len(t.phrases)))]
        if self.templates:
            phrase = apply_template(phrase, rng)
        task_id = f"{img.image_id}/{t.phrases[0]}"
        if t.kind == "negative":
            return ReferringSample(image=image, mask=np.zeros(image.shape[:2], bool), phrase=phrase,
                                   task_id=task_id, image_id=img.image_id, kind="negative", negative=True)
        meta: dict[str, Any] = {"categories": sorted({img.instances[m].category for m in t.members}),
                                "canonical": t.phrases[0]}
        if t.parents:
            meta["parent_mask"] = self.full_mask(t.image, t.parents)
        return ReferringSample(image=image, mask=self.full_mask(t.image, t.members), phrase=phrase,
                               task_id=task_id, image_id=img.image_id, kind=t.kind, meta=meta)
