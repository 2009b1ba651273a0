"""The built-in model's recipe (configs/builtin.yaml) and, once trained, its folder in the package."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langservo.training.config import load_train_config

ROOT = Path(__file__).resolve().parent.parent
BUILTIN = ROOT / "langservo" / "segmentation" / "builtin"


def test_builtin_recipe_parses_and_targets_the_package_folder():
    cfg = load_train_config(ROOT / "configs" / "builtin.yaml")
    assert Path(cfg.export_dir) == Path("langservo/segmentation/builtin")
    # simulated data only: the scene dataset first (its test split gives the headline numbers), then
    # the place-stage views
    assert cfg.data.name == "mix" and cfg.evaluation.split == "test"
    assert [p.name for p in cfg.data.parts] == ["sim"] * len(cfg.data.parts)
    assert cfg.data.parts[0].root == "runs/sim-builtin"
    assert cfg.model.compact is not None and cfg.model.build_tokenizer
    assert cfg.model.freeze_backbone is None  # compact() trains the backbone
    assert cfg.max_minutes is not None and cfg.max_minutes <= 180  # the 3 h budget


@pytest.mark.e2e
@pytest.mark.skipif(not (BUILTIN / "config.json").is_file(), reason="built-in model not trained yet")
def test_builtin_folder_is_complete_and_small():
    metrics = json.loads((BUILTIN / "metrics.json").read_text())
    assert 0.0 <= metrics["test_miou"] <= 1.0 and 0.0 <= metrics["test_ciou"] <= 1.0
    assert {"test_miou_object", "test_miou_part", "train_step", "train_elapsed_s"} <= set(metrics)
    assert len(metrics["test_data_sha256"]) == 64  # which test split the numbers are of
    assert metrics["train_elapsed_s"] <= 3 * 3600  # the training budget
    size = sum(f.stat().st_size for f in BUILTIN.iterdir() if f.is_file())
    assert size <= 50e6
    card = (BUILTIN / "MODEL_CARD.md").read_text()
    assert "from scratch" in card and "mIoU" in card
    from langservo.segmentation import load_model

    model = load_model(None)
    assert not model.config.freeze_backbone and model.config.clip_config is not None
