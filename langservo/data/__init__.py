"""langservo.data: referring-segmentation datasets (PhraseCut, UMD+GT, DIS5K, Mix, simulated, your own COCO /
Labelme photos) and transforms.

    from langservo.data import build_dataset, DatasetSpec, ReferringTransform, TransformConfig
    ds = build_dataset(DatasetSpec(name="phrasecut", root="data/VGPhraseCut_v0", split="train", negative_prob=0.2))
    sample = ds.sample(0, rng)          # ReferringSample(image, mask, phrase, ...)

The names load on first access (see `langservo.lazy`): importing ``langservo.data.commands`` for the
CLI does not import torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "ReferringDataset": "base", "WithNegatives": "base", "DIS5KDataset": "dis5k", "MixDataset": "mix",
    "PhraseCutDataset": "phrasecut", "polygons_to_mask": "phrasecut", "DATASET_NAMES": "registry",
    "DatasetSpec": "registry", "build_dataset": "registry", "ReferringSample": "sample",
    "DatagenConfig": "simulated", "SimulatedReferringDataset": "simulated", "generate": "simulated",
    "ReferringTransform": "transforms", "TransformConfig": "transforms", "collate": "transforms",
    "swap_left_right": "transforms", "UMDDataset": "umd",
    "COCODataset": "coco", "LabelmeDataset": "labelme", "LabelledDataset": "labelled", "LabelError": "labelled",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .base import ReferringDataset, WithNegatives
    from .coco import COCODataset
    from .labelled import LabelError, LabelledDataset
    from .labelme import LabelmeDataset
    from .dis5k import DIS5KDataset
    from .mix import MixDataset
    from .phrasecut import PhraseCutDataset, polygons_to_mask
    from .registry import DATASET_NAMES, DatasetSpec, build_dataset
    from .sample import ReferringSample
    from .simulated import DatagenConfig, SimulatedReferringDataset, generate
    from .transforms import ReferringTransform, TransformConfig, collate, swap_left_right
    from .umd import UMDDataset

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
