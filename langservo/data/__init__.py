"""langservo.data: referring-segmentation datasets (PhraseCut, UMD+GT, DIS5K, Mix, simulated) and transforms.

    from langservo.data import build_dataset, DatasetSpec, ReferringTransform, TransformConfig
    ds = build_dataset(DatasetSpec(name="phrasecut", root="data/VGPhraseCut_v0", split="train", negative_prob=0.2))
    sample = ds.sample(0, rng)          # ReferringSample(image, mask, phrase, ...)
"""

from langservo.data.base import ReferringDataset, WithNegatives
from langservo.data.dis5k import DIS5KDataset
from langservo.data.mix import MixDataset
from langservo.data.phrasecut import PhraseCutDataset, polygons_to_mask
from langservo.data.registry import DATASET_NAMES, DatasetSpec, build_dataset
from langservo.data.sample import ReferringSample
from langservo.data.simulated import DatagenConfig, SimulatedReferringDataset, generate
from langservo.data.transforms import ReferringTransform, TransformConfig, collate, swap_left_right
from langservo.data.umd import UMDDataset

__all__ = [
    "DATASET_NAMES", "DIS5KDataset", "DatagenConfig", "DatasetSpec", "MixDataset", "PhraseCutDataset",
    "ReferringDataset", "ReferringSample", "ReferringTransform", "SimulatedReferringDataset", "TransformConfig",
    "UMDDataset", "WithNegatives", "build_dataset", "collate", "generate", "polygons_to_mask", "swap_left_right",
]
