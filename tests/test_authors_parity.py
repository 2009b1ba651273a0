"""Exact parity with the authors' CLIPU2Net on fixtures made by running their code.

The fixture folder is ``<repo root>/../shared/fixtures/authors-format`` (CI has it); ``LANGSERVO_AUTHORS_FIXTURE``
points at another one made the same way (other widths, phrases, image). Every check reads what it
compares from the fixture: nothing here is fitted to one fixture.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
FIXTURE = Path(os.environ.get("LANGSERVO_AUTHORS_FIXTURE", REPO.parent / "shared" / "fixtures" / "authors-format"))
TOL_OUT, TOL_IN = 1e-4, 1e-5

pytestmark = [
    pytest.mark.usefixtures("one_torch_thread"),
    pytest.mark.skipif(not (FIXTURE / "expected.safetensors").is_file(),
                       reason=f"authors' parity fixture not found at {FIXTURE} (set LANGSERVO_AUTHORS_FIXTURE)"),
]


def _max_diff(a: torch.Tensor, b: torch.Tensor) -> float:
    assert tuple(a.shape) == tuple(b.shape), (tuple(a.shape), tuple(b.shape))
    return float((a.float() - b.float()).abs().max())


@pytest.fixture(scope="module")
def fx() -> dict:
    from safetensors.torch import load_file

    return {"phrases": json.loads((FIXTURE / "phrases.json").read_text()),
            "input": load_file(str(FIXTURE / "input.safetensors")),
            "expected": load_file(str(FIXTURE / "expected.safetensors"))}


@pytest.fixture(scope="module")
def model():
    from langservo.segmentation.authors_io import load_authors_checkpoint

    torch.manual_seed(0)
    return load_authors_checkpoint(FIXTURE / "clipu2net_authors.pt", FIXTURE / "clip_openai.pt")


def test_token_ids_equal_openai(fx):
    from langservo.segmentation.bpe import OpenAITokenizer

    ids = OpenAITokenizer()(fx["phrases"])
    assert ids.dtype == torch.int32
    assert torch.equal(ids, fx["input"]["input_ids"])


def test_preprocessing_matches_demo(fx, model):
    from langservo.segmentation.predictor import SegmentationPredictor, load_rgb

    x = SegmentationPredictor(model).preprocess(load_rgb(FIXTURE / "image.png"))
    assert _max_diff(x, fx["input"]["pixel_values"]) <= TOL_IN


def test_checkpoint_keys_are_the_authors(model):
    from langservo.segmentation.clip_weights import read_state_file

    decoder = read_state_file(FIXTURE / "clipu2net_authors.pt")
    missing, unexpected = model.load_state_dict(decoder, strict=False)
    assert unexpected == []
    assert missing and all(k.startswith("clip.") for k in missing)
    full = read_state_file(FIXTURE / "clipu2net_authors_full.pt")
    assert list(model.state_dict()) == list(full)  # same names, same order
    model.load_state_dict({k: v.float() for k, v in full.items()}, strict=True)


@torch.no_grad()
def test_outputs_and_intermediates(fx, model):
    exp = fx["expected"]
    pos = model.clip.visual.positional_embedding
    assert _max_diff(pos, exp["pos_embed_interp"].reshape(pos.shape)) <= TOL_IN
    visual = model.encode_image(fx["input"]["pixel_values"])
    x_z = model.encode_text(fx["input"]["input_ids"])
    stages = model.decode_stages(visual, x_z)
    assert _max_diff(x_z, exp["x_z"]) <= TOL_OUT
    assert _max_diff(visual.x_v, exp["x_v"]) <= TOL_OUT
    for i, skip in enumerate(visual.skips, 1):
        assert _max_diff(skip, exp[f"x{i}"]) <= TOL_OUT, f"x{i}"
    for name in ("multimodal", "d4", "d3", "d2", "d1"):
        assert _max_diff(stages[name][:, :1], exp[name]) <= TOL_OUT, name
    for i, out in enumerate(stages["outputs"]):
        assert _max_diff(out, exp[f"outputs.{i}"]) <= TOL_OUT, f"outputs.{i}"


def test_full_checkpoint_loads_whole():
    from langservo.segmentation.authors_io import load_authors_checkpoint

    model = load_authors_checkpoint(FIXTURE / "clipu2net_authors_full.pt")
    assert model.backbone_source == "checkpoint"
    config = json.loads((FIXTURE / "config.json").read_text())
    assert model.parameter_summary()["trainable_params"] == config["decoder"]["params"]


def test_segment_cli_raw_out_from_image_file(fx, tmp_path):
    from safetensors.torch import load_file

    from langservo.cli import main

    raw = tmp_path / "raw.safetensors"
    argv = ["segment", str(FIXTURE / "image.png"), "--checkpoint", str(FIXTURE / "clipu2net_authors.pt"),
            "--clip", str(FIXTURE / "clip_openai.pt"), "--raw-out", str(raw), "--out", str(tmp_path / "masks"),
            "--precision", "fp32"]
    for phrase in fx["phrases"]:
        argv += ["--prompt", phrase]
    assert main(argv) == 0
    got = load_file(str(raw))
    for i in range(5):
        assert _max_diff(got[f"outputs.{i}"], fx["expected"][f"outputs.{i}"]) <= TOL_OUT, f"outputs.{i}"
    assert len(list((tmp_path / "masks").glob("*_mask*.png"))) == len(fx["phrases"])


@pytest.mark.e2e
def test_bf16_predictor_stays_close(fx):
    """SegmentationPredictor in bf16 (the servo's option) on the authors' model: measured 3.3-3.9% of each
    map's scale from fp32 and a mask IoU of 0.989 on this fixture; the README there expects about 3%."""
    from langservo.segmentation.authors_io import load_authors_checkpoint
    from langservo.segmentation.predictor import SegmentationPredictor

    maps = []
    for dtype in (None, torch.bfloat16):
        model = load_authors_checkpoint(FIXTURE / "clipu2net_authors.pt", FIXTURE / "clip_openai.pt")
        maps.append(SegmentationPredictor(model, dtype=dtype).logits(FIXTURE / "image.png", fx["phrases"]).logits)
    scale = maps[0].abs().amax(dim=(0, 2, 3)).clamp(min=1.0)
    assert float(((maps[0] - maps[1]).abs().amax(dim=(0, 2, 3)) / scale).max()) < 0.08
    a, b = maps[0][:, 0] > 0, maps[1][:, 0] > 0
    assert float((a & b).sum() / (a | b).sum()) > 0.95
