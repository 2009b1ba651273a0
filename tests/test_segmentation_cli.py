"""`langservo segment` and `langservo model-info` on tiny checkpoints (and once on the full random ViT-B/16)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from langservo.cli import main
from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig
from langservo.segmentation.tokenizer import build_clip_tokenizer


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("seg_cli")
    tok = build_clip_tokenizer(["the yellow lemon", "the red mug"], root / "tok", vocab_size=560)
    cfg = CLIPU2NetConfig.compact(image_size=32, vocab_size=len(tok), tokenizer=str(root / "tok"), vision_width=32,
                                  vision_layers=3, text_width=32, text_layers=1, patch_size=8, projection_dim=16,
                                  fusion_dim=16, fusion_layers=1, fusion_heads=2, decoder_heads=2, rsu_channels=8,
                                  rsu_mid=4)
    torch.manual_seed(0)
    CLIPU2Net(cfg).save_pretrained(root / "ck")
    return root / "ck"


def test_segment_writes_masks_and_overlay(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    image = tmp_path / "scene.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (24, 40, 3), dtype=np.uint8)).save(image)
    rc = main(["segment", str(image), "--prompt", "the lemon", "--prompt", "the red mug",
               "--model", str(checkpoint), "--out", str(tmp_path / "out")])
    assert rc == 0
    files = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert files == ["scene_mask0_the_lemon.png", "scene_mask1_the_red_mug.png", "scene_overlay.png"]
    mask = np.asarray(Image.open(tmp_path / "out" / files[0]))
    assert mask.shape == (24, 40) and mask.dtype == np.uint8
    assert np.asarray(Image.open(tmp_path / "out" / files[2])).shape == (24, 40, 3)
    assert "scene_overlay.png" in capsys.readouterr().out


def test_segment_auto_precision_is_bf16_only_where_it_is_fast(monkeypatch: pytest.MonkeyPatch) -> None:
    import langservo.hardware as hw
    from langservo.segmentation.commands import inference_precision

    assert inference_precision("fp32", "cpu") == "fp32" and inference_precision("bf16", "cpu") == "bf16"
    monkeypatch.setattr(hw, "cpu_has_native_bf16", lambda capabilities=None: False)
    assert inference_precision("auto", "cpu") == "fp32"
    monkeypatch.setattr(hw, "cpu_has_native_bf16", lambda capabilities=None: True)
    assert inference_precision("auto", "cpu") == "bf16"


def test_segment_bad_input_is_a_clear_error(checkpoint: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rc = main(["segment", str(tmp_path / "missing.png"), "--prompt", "x", "--model", str(checkpoint)])
    assert rc == 2 and "does not exist" in capsys.readouterr().err
    image = tmp_path / "a.png"
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(image)
    rc = main(["segment", str(image), "--prompt", "   ", "--model", str(checkpoint)])
    assert rc == 2 and "empty or whitespace" in capsys.readouterr().err


def test_model_info_of_a_folder(checkpoint: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["model-info", "--model", str(checkpoint), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["path"] == str(checkpoint.resolve()) and info["backbone_source"] == "checkpoint"
    assert info["trainable_params"] > info["head_params"] > 0  # from-scratch: backbone trainable too
    assert info["trainable_mb"] == pytest.approx(info["trainable_params"] * 4 / 1e6, abs=1e-3)


@pytest.mark.e2e
def test_model_info_random_init_paper_architecture(capsys: pytest.CaptureFixture) -> None:
    assert main(["model-info", "--random-init", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["backbone"] == "openai/clip-vit-base-patch16" and info["backbone_source"] == "random"
    assert 1_500_000 <= info["trainable_params"] <= 1_800_000  # the paper's 6.6 MB decoder
    assert info["backbone_params"] > 140_000_000 and info["backbone_frozen"] is True
    assert info["image_size"] == 336
