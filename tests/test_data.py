"""Datasets in their real formats (tiny fixtures), transforms, negatives."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from fixtures.builders import make_dis5k, make_phrasecut, make_sim, make_umd

from langservo.data.base import WithNegatives
from langservo.data.dis5k import DIS5KDataset, category_from_name
from langservo.data.mix import MixDataset
from langservo.data.phrasecut import PhraseCutDataset, polygons_to_mask
from langservo.data.registry import DatasetSpec, build_dataset
from langservo.data.simulated import SimulatedReferringDataset, pack_masks, unpack_mask
from langservo.data.transforms import CLIP_MEAN, ReferringTransform, TransformConfig, collate, swap_left_right
from langservo.data.umd import UMDDataset, object_name


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    base = tmp_path_factory.mktemp("data")
    return {"phrasecut": make_phrasecut(base / "pc"), "umd": make_umd(base / "umd"),
            "dis5k": make_dis5k(base / "dis"), "sim": make_sim(base / "sim")}


def test_polygons_to_mask_fills_the_square():
    m = polygons_to_mask([[[2, 3], [5, 3], [5, 6], [2, 6]]], 10, 10)
    assert m.sum() == 16 and m[3:7, 2:6].all()
    assert not polygons_to_mask([[[1, 1], [2, 2]]], 4, 4).any()  # degenerate polygon ignored


def test_phrasecut_splits_tasks_and_masks(roots):
    ds = PhraseCutDataset(roots["phrasecut"], "test", templates=False)
    assert len(ds) == 4
    s = ds[0]
    assert s.phrase == "red box" and s.image.shape == (48, 64, 3)
    assert s.mask.sum() == 16 * 16 and s.mask[6:22, 4:20].all()
    blue = ds[1]
    assert blue.mask.sum() == 2 * 100  # two instances, union
    both = PhraseCutDataset(roots["phrasecut"], "val_miniv")
    assert len(both) == 8
    assert len(ds.image_groups()) == 2
    assert ds.positive_phrases(0) == {"red box", "blue boxes"}


def test_phrasecut_bad_split_and_root(roots, tmp_path):
    with pytest.raises(ValueError, match="unknown PhraseCut split"):
        PhraseCutDataset(roots["phrasecut"], "holdout")
    with pytest.raises(FileNotFoundError, match="refer_train.json"):
        PhraseCutDataset(tmp_path, "train")


def test_phrasecut_templates_only_with_rng(roots):
    ds = PhraseCutDataset(roots["phrasecut"], "train")
    assert ds.sample(0).phrase == "red box"
    phrases = {ds.sample(0, np.random.default_rng(i)).phrase for i in range(40)}
    assert len(phrases) > 2 and all("red box" in p for p in phrases)


def test_umd_object_and_affordance_tasks(roots):
    ds = UMDDataset(roots["umd"], "train")
    phrases = {ds[i].phrase for i in range(len(ds))}
    assert {"the knife", "the handle of the knife", "the blade of the knife", "the cup",
            "the part of the cup that contains", "the body of the cup"} <= phrases
    for i in range(len(ds)):
        s = ds[i]
        if s.phrase == "the handle of the knife":
            assert s.mask.sum() == 8 * 26 and s.kind == "affordance"
        if s.phrase == "the knife":
            assert s.mask.sum() == 8 * 56 and s.kind == "object"
    test = UMDDataset(roots["umd"], "test")
    assert {test[i].meta["object"] for i in range(len(test))} == {"knife", "cup"}
    assert object_name("turner_02") == "turner"


def test_dis5k_category_prompt(roots):
    ds = DIS5KDataset(roots["dis5k"], "test", templates=False)
    assert len(ds) == 8  # 2 images x 4 test subsets
    assert {ds[i].phrase for i in range(len(ds))} == {"bag", "cigarette lighter"}
    assert ds[0].mask.any()
    assert category_from_name("7#Tools#3#ScrewDriver#9") == "screw driver"
    with pytest.raises(ValueError):
        category_from_name("no-hashes")
    assert len(DIS5KDataset(roots["dis5k"] / "DIS-VD", "ignored")) == 2


def test_mix_concatenates_with_unique_keys(roots):
    mix = MixDataset([PhraseCutDataset(roots["phrasecut"], "train"), DIS5KDataset(roots["dis5k"], "train")])
    assert len(mix) == 4 + 2
    assert mix[5].task_id.startswith("dis5k:") and mix[0].task_id.startswith("phrasecut:")
    assert len({mix.image_key(i) for i in range(len(mix))}) == 4
    spec = DatasetSpec.from_dict({"name": "mix", "parts": [{"name": "umd", "root": str(roots["umd"])},
                                                             {"name": "dis5k", "root": str(roots["dis5k"])}]})
    assert len(build_dataset(spec)) == len(UMDDataset(roots["umd"], "train")) + 2


def test_negatives_replace_phrase_and_empty_mask(roots):
    base = SimulatedReferringDataset(roots["sim"], "train")
    neg = WithNegatives(base, p=0.5)
    assert neg[0].phrase == base[0].phrase  # no rng: no negatives (evaluation)
    drawn = [neg.sample(0, np.random.default_rng(i)) for i in range(30)]
    negs = [s for s in drawn if s.negative]
    assert 5 < len(negs) < 25
    assert all(not s.mask.any() and s.phrase == "the green cup" for s in negs)  # the only absent phrase
    with pytest.raises(ValueError):
        WithNegatives(base, p=1.0)


def test_simulated_reader_parts_and_negatives(roots):
    ds = SimulatedReferringDataset(roots["sim"], "train")
    assert len(ds) == 6 * 3
    part = ds[1]
    assert part.kind == "part" and part.meta["parent_mask"].sum() > part.mask.sum()
    assert (part.meta["parent_mask"] | part.mask).sum() == part.meta["parent_mask"].sum()
    with_neg = SimulatedReferringDataset(roots["sim"], "test", include_negatives=True)
    assert sum(with_neg[i].negative for i in range(len(with_neg))) == 2
    with pytest.raises(ValueError, match="unknown split"):
        SimulatedReferringDataset(roots["sim"], "holdout")
    m = np.random.default_rng(0).random((3, 7, 7)) > 0.5
    assert (unpack_mask(pack_masks(list(m), 7)[2], 7) == m[2]).all()


def test_swap_left_right():
    assert swap_left_right("the left closet handle") == "the right closet handle"
    assert swap_left_right("Right door, leftmost knob") == "Left door, rightmost knob"
    assert swap_left_right("the bright lefty") == "the bright lefty"


def test_transform_shapes_normalisation_and_flip(roots):
    ds = SimulatedReferringDataset(roots["sim"], "train")
    s = ds[0]
    s.phrase = "the left box"
    t = ReferringTransform(TransformConfig(image_size=16, flip_prob=1.0, jitter=0.0))
    plain = t(s, None)
    assert plain["pixel_values"].shape == (3, 16, 16) and plain["mask"].shape == (1, 16, 16)
    assert plain["phrase"] == "the left box"
    flipped = t(s, np.random.default_rng(0))
    assert flipped["phrase"] == "the right box"
    assert torch.allclose(flipped["mask"], plain["mask"].flip(-1))
    black = s.image * 0
    s.image = black
    x = t(s, None)["pixel_values"]
    assert torch.allclose(x[0], torch.full((16, 16), -CLIP_MEAN[0] / 0.26862954), atol=1e-5)
    batch = collate([plain, flipped])
    assert batch["pixel_values"].shape == (2, 3, 16, 16) and batch["phrase"][1] == "the right box"
