"""UMD part-affordance data (Myers et al. 2015; the UMD half of UMD+GT) with enriched prompts.

Layout (``part-affordance-dataset``)::

    ROOT/tools/<instance>/<instance>_<frame>_rgb.jpg
    ROOT/tools/<instance>/<instance>_<frame>_label.mat     variable ``gt_label``: (H, W) affordance ids
    ROOT/category_split.txt | novel_split.txt              optional: "<1|2> <instance>" (1 train, 2 test)

``<instance>`` is ``<object>_<nn>`` (``knife_01``). Ids: 1 grasp, 2 cut, 3 scoop, 4 contain, 5 pound,
6 support, 7 wrap-grasp. Following CLIPUNetr, each image gives one object-oriented task ("the knife",
mask = every labelled pixel) and one affordance-enriched task per affordance present ("the handle of the
knife", "the part of the cup that contains"). Without a split file, instances are split deterministically:
every 5th instance of each object goes to test (the last one when an object has 2-4 instances).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from langservo.data.base import ReferringDataset, check_index
from langservo.data.imageio import read_rgb
from langservo.data.prompts import UMD_AFFORDANCES, affordance_prompt, object_prompt
from langservo.data.sample import ReferringSample

_FRAME_RE = re.compile(r"^(?P<inst>.+)_(?P<frame>\d+)_rgb\.(jpg|png)$")


def load_umd_label(path: str | Path) -> np.ndarray:
    """(H, W) int affordance ids from a ``*_label.mat`` (variable ``gt_label``)."""
    mat = scipy.io.loadmat(str(path))
    if "gt_label" not in mat:
        keys = [k for k in mat if not k.startswith("__")]
        raise ValueError(f"{path}: no 'gt_label' variable (found {keys})")
    return np.asarray(mat["gt_label"]).astype(np.int32)


def object_name(instance: str) -> str:
    """``knife_01`` -> ``knife``; underscores in longer names become spaces."""
    base = re.sub(r"_\d+$", "", instance)
    return base.replace("_", " ")


@dataclass(frozen=True)
class UMDTask:
    rgb: Path
    label: Path
    instance: str
    affordance: int  # 0 = the whole object


class UMDDataset(ReferringDataset):
    """Object and affordance tasks of UMD. ``split`` in {"train", "test", "all"}."""

    name = "umd"

    def __init__(self, root: str | Path, split: str = "train", split_file: str = "category_split.txt") -> None:
        self.root = Path(root)
        tools = self.root / "tools"
        if not tools.is_dir():
            raise FileNotFoundError(f"UMD: {tools} not found; --root must hold tools/<instance>/*_rgb.jpg")
        if split not in ("train", "test", "all"):
            raise ValueError(f"UMD split must be train, test or all, got {split!r}")
        instances = sorted(p.name for p in tools.iterdir() if p.is_dir())
        chosen = set(instances) if split == "all" else self._split_instances(instances, split, split_file)
        self.tasks: list[UMDTask] = []
        for inst in instances:
            if inst not in chosen:
                continue
            for rgb in sorted((tools / inst).iterdir()):
                m = _FRAME_RE.match(rgb.name)
                if not m:
                    continue
                label = rgb.with_name(f"{m['inst']}_{m['frame']}_label.mat")
                if not label.is_file():
                    raise FileNotFoundError(f"UMD: label {label} missing for {rgb}")
                ids = np.unique(load_umd_label(label))
                self.tasks.append(UMDTask(rgb, label, inst, 0))
                self.tasks.extend(UMDTask(rgb, label, inst, int(a)) for a in ids if int(a) in UMD_AFFORDANCES)
        if not self.tasks:
            raise ValueError(f"UMD: no *_rgb.jpg with labels under {tools} for split {split!r}")
        self._phrases: dict[str, set[str]] = {}
        for t in self.tasks:
            self._phrases.setdefault(str(t.rgb), set()).add(self._canonical(t))
        self._vocab = sorted({self._canonical(t) for t in self.tasks})

    def _split_instances(self, instances: list[str], split: str, split_file: str) -> set[str]:
        path = self.root / split_file
        if path.is_file():
            want = "1" if split == "train" else "2"
            out = set()
            for line in path.read_text().splitlines():
                parts = line.split()
                if len(parts) == 2 and parts[0] == want:
                    out.add(parts[1])
            return out
        by_object: dict[str, list[str]] = {}
        for inst in instances:
            by_object.setdefault(object_name(inst), []).append(inst)
        test: set[str] = set()
        for insts in by_object.values():
            picked = insts[4::5] or (insts[-1:] if len(insts) > 1 else [])
            test.update(picked)
        return test if split == "test" else set(instances) - test

    @staticmethod
    def _canonical(t: UMDTask) -> str:
        obj = object_name(t.instance)
        return object_prompt(obj) if t.affordance == 0 else affordance_prompt(UMD_AFFORDANCES[t.affordance], obj)

    def __len__(self) -> int:
        return len(self.tasks)

    def image_key(self, index: int) -> str:
        return str(self.tasks[index].rgb)

    def positive_phrases(self, index: int) -> frozenset[str]:
        return frozenset(self._phrases[str(self.tasks[index].rgb)])

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        index = check_index(index, len(self), self.name)
        t = self.tasks[index]
        image = read_rgb(t.rgb)
        label = load_umd_label(t.label)
        if label.shape != image.shape[:2]:
            raise ValueError(f"UMD: {t.label} is {label.shape}, image {t.rgb} is {image.shape[:2]}")
        obj = object_name(t.instance)
        if t.affordance == 0:
            mask, phrase, kind = label > 0, object_prompt(obj, rng), "object"
        else:
            aff = UMD_AFFORDANCES[t.affordance]
            mask, phrase, kind = label == t.affordance, affordance_prompt(aff, obj, rng), "affordance"
        return ReferringSample(
            image=image, mask=mask, phrase=phrase, task_id=f"{t.rgb.stem}/{t.affordance}",
            image_id=t.rgb.stem, kind=kind, meta={"object": obj, "affordance": t.affordance},
        )
