"""Build a dataset from a small spec (used by training configs and ``langservo eval``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from langservo.data.base import ReferringDataset, WithNegatives

DATASET_NAMES: tuple[str, ...] = ("phrasecut", "umd", "dis5k", "sim", "coco", "labelme", "mix")

# Negative tasks per image when your own labelled photos are evaluated (as the simulated data stores 2).
EVAL_NEGATIVES_PER_IMAGE = 2


@dataclass
class DatasetSpec:
    """name: one of DATASET_NAMES; root: its folder; split: the dataset's split name;
    negative_prob: CLIPSeg-style negatives (training only); options: keyword arguments of the dataset class;
    parts: the datasets of a "mix"."""

    name: str
    root: str = ""
    split: str = "train"
    negative_prob: float = 0.0
    options: dict[str, Any] = field(default_factory=dict)
    parts: list["DatasetSpec"] = field(default_factory=list)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "DatasetSpec":
        data = dict(data)
        unknown = set(data) - {"name", "root", "split", "negative_prob", "options", "parts"}
        if unknown:
            raise ValueError(f"unknown dataset spec keys {sorted(unknown)}")
        parts = [cls.from_dict(p) for p in data.pop("parts", [])]
        return cls(parts=parts, **data)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "root": self.root, "split": self.split, "negative_prob": self.negative_prob,
                "options": dict(self.options), "parts": [p.to_dict() for p in self.parts]}


def build_dataset(spec: DatasetSpec, split: str | None = None, negatives: bool = True) -> ReferringDataset:
    """The dataset of ``spec`` (``split`` overrides the spec's; ``negatives=False`` skips the wrapper)."""
    split = split or spec.split
    name = spec.name.lower()
    if name == "mix":
        from langservo.data.mix import MixDataset

        if not spec.parts:
            raise ValueError("a 'mix' dataset spec needs 'parts'")
        ds: ReferringDataset = MixDataset([build_dataset(p, split, negatives=False) for p in spec.parts])
    elif not spec.root:
        raise ValueError(f"dataset {spec.name!r} needs a root folder")
    elif name == "phrasecut":
        from langservo.data.phrasecut import PhraseCutDataset

        ds = PhraseCutDataset(spec.root, split, **spec.options)
    elif name == "umd":
        from langservo.data.umd import UMDDataset

        ds = UMDDataset(spec.root, split, **spec.options)
    elif name == "dis5k":
        from langservo.data.dis5k import DIS5KDataset

        ds = DIS5KDataset(spec.root, split, **spec.options)
    elif name == "sim":
        from langservo.data.simulated import SimulatedReferringDataset

        ds = SimulatedReferringDataset(spec.root, split, **spec.options)
    elif name == "coco":
        from langservo.data.coco import COCODataset

        ds = COCODataset(spec.root, split, **spec.options)
    elif name == "labelme":
        from langservo.data.labelme import LabelmeDataset

        ds = LabelmeDataset(spec.root, split, **spec.options)
    else:
        raise ValueError(f"unknown dataset {spec.name!r}; choose one of {DATASET_NAMES}")
    if negatives and spec.negative_prob > 0:
        ds = WithNegatives(ds, spec.negative_prob)
    return ds


def evaluation_options(name: str, options: dict[str, Any]) -> dict[str, Any]:
    """The dataset options an evaluation reads it with: the canonical phrase (no training templates), and
    negative tasks where the dataset makes them (simulated: the stored ones; your own photos: phrases of
    categories absent from the image)."""
    out = dict(options)
    if name == "sim":
        out["include_negatives"] = True
    if name in ("phrasecut", "dis5k", "coco", "labelme"):
        out["templates"] = False
    if name in ("coco", "labelme"):
        out.setdefault("negatives", EVAL_NEGATIVES_PER_IMAGE)
    return out
