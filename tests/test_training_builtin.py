"""The built-in model's recipe (configs/builtin.yaml) and, once trained, its folder in the package."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langservo.training.config import load_train_config

ROOT = Path(__file__).resolve().parent.parent
BUILTIN = ROOT / "langservo" / "segmentation" / "builtin"


def test_builtin_recipe_parses_and_its_second_stage_targets_the_package_folder():
    stage1 = load_train_config(ROOT / "configs" / "builtin.yaml")
    stage2 = load_train_config(ROOT / "configs" / "builtin-tasks.yaml")
    # stage 1 trains from scratch; stage 2 fine-tunes stage 1's export into the package
    assert stage2.model.pretrained is not None and Path(stage2.model.pretrained) == Path(stage1.export_dir)
    assert Path(stage2.export_dir) == Path("langservo/segmentation/builtin")
    assert Path(stage1.out_dir) != Path(stage2.out_dir)  # their checkpoints must not resume each other
    for cfg in (stage1, stage2):
        # simulated data only: the scene dataset first (its test split gives the headline numbers), then
        # the place-stage views and the suite-task scenes
        assert cfg.data.name == "mix" and cfg.evaluation.split == "test"
        assert [p.name for p in cfg.data.parts] == ["sim"] * len(cfg.data.parts)
        assert cfg.data.parts[0].root == "runs/sim-builtin"
    assert stage1.model.compact is not None and stage1.model.build_tokenizer
    assert stage1.model.freeze_backbone is None  # compact() trains the backbone
    # each stage stops itself within the 3 h (the folder test checks the time both took)
    assert all(c.max_minutes is not None and c.max_minutes <= 180 for c in (stage1, stage2))


@pytest.mark.e2e
@pytest.mark.skipif(not (BUILTIN / "config.json").is_file(), reason="built-in model not trained yet")
def test_builtin_folder_is_complete_and_small():
    metrics = json.loads((BUILTIN / "metrics.json").read_text())
    assert 0.0 <= metrics["test_miou"] <= 1.0 and 0.0 <= metrics["test_ciou"] <= 1.0
    assert {"test_miou_object", "test_miou_part", "train_step", "train_elapsed_s"} <= set(metrics)
    assert len(metrics["test_data_sha256"]) == 64  # which test split the numbers are of
    # the training budget, over all stages
    assert metrics.get("train_total_elapsed_s", metrics["train_elapsed_s"]) <= 3 * 3600
    size = sum(f.stat().st_size for f in BUILTIN.iterdir() if f.is_file())
    assert size <= 50e6
    card = (BUILTIN / "MODEL_CARD.md").read_text()
    assert "from scratch" in card and "mIoU" in card
    from langservo.segmentation import load_model

    model = load_model(None)
    assert not model.config.freeze_backbone and model.config.clip_config is not None
