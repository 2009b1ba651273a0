"""The authors' CLIPU2Net without the shared fixture: build, write their checkpoint format, convert to our
model folder and back, load through load_model / the CLI, and start training from it."""

from __future__ import annotations

import pytest
import torch

from langservo.segmentation.authors import AuthorsCLIPU2Net, AuthorsConfig
from langservo.segmentation.openai_clip import CLIPArch

ARCH = CLIPArch(embed_dim=32, image_resolution=224, vision_layers=9, vision_width=32, vision_patch_size=16,
                context_length=77, vocab_size=49408, text_width=32, text_layers=1)
S = 112  # input side for speed (the authors' is 336; test_authors_parity runs that)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A random tiny authors' model, its decoder checkpoint and its CLIP file (OpenAI names, float16)."""
    torch.manual_seed(0)
    model = AuthorsCLIPU2Net(AuthorsConfig(clip=ARCH, d_model=32, n_channels=32, mid_channels=8,
                                           fusion_layers=2)).eval()
    from langservo.segmentation.authors_io import write_authors_checkpoint

    root = tmp_path_factory.mktemp("authors")
    clip = {k: v.half() for k, v in model.clip.state_dict().items()}
    clip["visual.positional_embedding"] = torch.randn(197, 32).half()  # native resolution, as OpenAI ships it
    torch.save(clip, root / "clip.pt")
    write_authors_checkpoint(model, root / "decoder.pt")
    return root


def _outputs(model, pixels, prompts):
    with torch.no_grad():
        return model(pixels, model.encode_text(**model.tokenize(prompts))).logits


def test_convert_roundtrip(files, tmp_path):
    from langservo.segmentation import load_model
    from langservo.segmentation.authors_io import convert, load_authors_checkpoint
    from langservo.segmentation.clip_weights import read_state_file

    original = load_authors_checkpoint(files / "decoder.pt", files / "clip.pt", image_size=S)
    assert original.config.fusion_layers == 2 and original.config.d_model == 32
    pixels, prompts = torch.randn(1, 3, S, S), ["the lemon"]
    ref = _outputs(original, pixels, prompts)

    folder = convert(files / "decoder.pt", tmp_path / "ours", to="ours", clip=files / "clip.pt", image_size=S)
    assert {p.name for p in folder.iterdir()} >= {"model.safetensors", "config.json", "MODEL_CARD.md"}
    assert torch.equal(_outputs(load_model(folder), pixels, prompts), ref)

    slim = convert(files / "decoder.pt", tmp_path / "slim", to="ours", clip=files / "clip.pt", include_clip=False,
                   image_size=S)
    assert torch.equal(_outputs(load_model(slim), pixels, prompts), ref)  # CLIP re-read from its source

    back = convert(folder, tmp_path / "theirs.pt", to="authors", include_clip=False)
    theirs, before = read_state_file(back), read_state_file(files / "decoder.pt")
    assert list(theirs) == list(before) and all(torch.equal(theirs[k], before[k]) for k in before)
    full = read_state_file(convert(folder, tmp_path / "full.pt", to="authors"))
    assert list(full) == list(original.state_dict())
    assert full["clip.visual.positional_embedding"].shape == (1, (S // 16) ** 2 + 1, 32)
    assert torch.equal(_outputs(load_authors_checkpoint(tmp_path / "full.pt", image_size=S), pixels, prompts), ref)


def test_cli_convert_and_errors(files, tmp_path, capsys):
    from langservo.cli import main

    assert main(["weights", "convert", str(files / "decoder.pt"), "--clip", str(files / "clip.pt"),
                 "--out", str(tmp_path / "m")]) == 0
    assert (tmp_path / "m" / "config.json").is_file()
    assert main(["weights", "convert", str(tmp_path / "m"), "--out", str(tmp_path / "c.safetensors")]) == 0
    assert main(["weights", "convert", str(files / "decoder.pt"), "--out", str(tmp_path / "x")]) == 2
    assert "--clip" in capsys.readouterr().err  # a decoder-only file needs its CLIP


def test_mismatched_checkpoint_names_the_tensors(files, tmp_path):
    from langservo.segmentation.authors_io import load_authors_checkpoint

    state = torch.load(files / "decoder.pt", weights_only=True)
    state.pop("saliency.outconv.bias")
    state["proj.extra.weight"] = torch.zeros(1)
    torch.save(state, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"saliency\.outconv\.bias.*\n.*proj\.extra\.weight|proj\.extra"):
        load_authors_checkpoint(tmp_path / "bad.pt", files / "clip.pt")


def test_training_starts_from_an_authors_folder(files, tmp_path):
    from langservo.segmentation import load_model
    from langservo.segmentation.authors_io import convert
    from langservo.training.config import ModelSpec
    from langservo.training.loop import ReferringForward
    from langservo.training.loss import LossConfig, clipu2net_loss
    from langservo.training.model_factory import build_model

    folder = convert(files / "decoder.pt", tmp_path / "start", to="ours", clip=files / "clip.pt", include_clip=False,
                   image_size=S)
    model = build_model(ModelSpec(pretrained=str(folder))).train()
    trainable = {n for n, p in model.named_parameters() if p.requires_grad}
    assert trainable and not any(n.startswith("clip.") for n in trainable)
    tok = model.tokenize(["the lemon"])
    logits = ReferringForward(model)(torch.randn(1, 3, S, S), tok["input_ids"], tok["attention_mask"])
    loss = clipu2net_loss(logits, (torch.rand(1, 1, S, S) > 0.5).float(), LossConfig()).total
    loss.backward()
    assert model.proj["x_z"].weight.grad is not None and model.clip.visual.conv1.weight.grad is None
    from langservo.training.config import EvalSpec, TrainConfig
    from langservo.training.export import export_model

    config = TrainConfig(model=ModelSpec(pretrained=str(folder)), evaluation=EvalSpec(split=None))
    export_model(model.eval(), config, tmp_path / "after", {"step": 1, "final_loss": float(loss.detach())})
    assert (tmp_path / "after" / "model.safetensors").stat().st_size < 5e6  # decoder only: CLIP is referenced
    card = (tmp_path / "after" / "MODEL_CARD.md").read_text()
    assert "authors' CLIPU2Net" in card and "## Fine-tuning" in card and str(folder) in card
    reloaded = load_model(tmp_path / "after")
    assert torch.equal(reloaded.proj["x_z"].weight, model.proj["x_z"].weight)


def test_model_info_authors_config_counts_the_released_model(capsys):
    import json

    from langservo.cli import main

    assert main(["model-info", "--config", "authors", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trainable_params"] == 1_687_113 and summary["trainable_mb"] == 6.748
    assert summary["backbone_frozen"] and summary["image_size"] == 336


@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning", "ignore::DeprecationWarning")
def test_paper_model_from_the_weights_cache(files, tmp_path, monkeypatch):
    """--model paper end to end on stand-in files: a TorchScript ViT-B-16.pt (as OpenAI serves it) and a
    decoder checkpoint under the released names; the servo's predictor loads it like any model."""
    import shutil

    import numpy as np

    from langservo.pipeline.perception_setup import load_predictor
    from langservo.segmentation.authors_io import load_authors_checkpoint
    from langservo.segmentation.openai_clip import build_openai_clip
    from langservo.segmentation.predictor import SegmentationPredictor
    from langservo.weights.registry import AUTHORS_DECODER, OPENAI_VIT_B16

    monkeypatch.setenv("LANGSERVO_WEIGHTS", str(tmp_path))
    clip = build_openai_clip(torch.load(files / "clip.pt", weights_only=True))
    ids = torch.zeros(1, 77, dtype=torch.long)
    ids[0, :2] = torch.tensor([49406, 49407])
    torch.jit.trace_module(clip, {"encode_text": (ids,)}).save(str(tmp_path / OPENAI_VIT_B16.name))
    shutil.copy(files / "decoder.pt", tmp_path / AUTHORS_DECODER.name)

    rgb = np.random.default_rng(0).integers(0, 255, (60, 80, 3), dtype=np.uint8)
    maps = load_predictor("paper", dtype="fp32").predict(rgb, ["the lemon"])
    assert maps.shape == (1, 60, 80) and 0.0 <= maps.min() and maps.max() <= 1.0
    plain = load_authors_checkpoint(files / "decoder.pt", files / "clip.pt")
    assert np.array_equal(SegmentationPredictor(plain).predict(rgb, ["the lemon"]), maps)


def test_raw_outputs_use_the_authors_order():
    from langservo.segmentation.raw import raw_outputs

    logits = torch.arange(2 * 5 * 4, dtype=torch.float32).reshape(2, 5, 2, 2)  # channels [S_fuse, S1..S4]
    raw = raw_outputs(logits)
    assert list(raw) == [f"outputs.{i}" for i in range(5)]
    for i, channel in enumerate((4, 3, 2, 1, 0)):  # outputs.0..4 = S4, S3, S2, S1, S_fuse
        assert torch.equal(raw[f"outputs.{i}"], logits[:, channel:channel + 1])


def test_segment_refuses_clip_for_a_model_with_its_own(tmp_path, capsys):
    from PIL import Image

    from langservo.cli import main

    Image.new("RGB", (16, 16)).save(tmp_path / "p.png")
    assert main(["segment", str(tmp_path / "p.png"), "--prompt", "x", "--clip", "ViT-B-16.pt"]) == 2
    assert "--clip" in capsys.readouterr().err
