"""The built-in model's recipe (configs/builtin.yaml) and, once trained, its folder in the package."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from langservo.training.config import load_train_config

ROOT = Path(__file__).resolve().parent.parent
BUILTIN = ROOT / "langservo" / "segmentation" / "builtin"


def test_builtin_recipe_parses_and_its_last_stage_targets_the_package_folder():
    stages = [load_train_config(ROOT / "configs" / name)
              for name in ("builtin.yaml", "builtin-tasks.yaml", "builtin-hard.yaml")]
    # stage 1 trains from scratch; each later stage fine-tunes the previous one's export; the last one
    # exports into the package
    for before, after in zip(stages, stages[1:]):
        assert after.model.pretrained is not None and Path(after.model.pretrained) == Path(before.export_dir)
    assert Path(stages[-1].export_dir) == Path("langservo/segmentation/builtin")
    assert len({Path(c.out_dir) for c in stages}) == len(stages)  # their checkpoints must not resume each other
    for cfg in stages:
        # simulated data only: the scene dataset first (its test split gives the headline numbers)
        assert cfg.data.name == "mix" and cfg.evaluation.split == "test"
        assert [p.name for p in cfg.data.parts] == ["sim"] * len(cfg.data.parts)
        assert cfg.data.parts[0].root == "runs/sim-builtin"
        # each stage stops itself within the 3 h (the folder test checks the time all took)
        assert cfg.max_minutes is not None and cfg.max_minutes <= 180
    assert stages[0].model.compact is not None and stages[0].model.build_tokenizer
    assert stages[0].model.freeze_backbone is None  # compact() trains the backbone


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
    assert "from scratch" in card and "mIoU" in card and "## Known limits" in card
    from langservo.segmentation import load_model

    model = load_model(None)
    assert not model.config.freeze_backbone and model.config.clip_config is not None
