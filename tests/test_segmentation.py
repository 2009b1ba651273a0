"""CLIPU2Net model, tokenizer, checkpoints and predictor on tiny random CLIP backbones."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from langservo.segmentation import (
    VARIANTS,
    BackboneNotFoundError,
    BuiltinModelMissingError,
    CLIPU2Net,
    CLIPU2NetConfig,
    MaskedFusion,
    SegmentationPredictor,
    fusion_attention_mask,
    load_model,
)
from langservo.segmentation import backbone as backbone_mod
from langservo.segmentation import loading as loading_mod
from langservo.segmentation.tokenizer import build_clip_tokenizer

CORPUS = ["the yellow lemon", "the red mug", "the handle of the mug", "a blue bowl on the table"]
SIZE = 48  # not CLIP's 32 px: exercises position-embedding interpolation


@pytest.fixture(scope="module")
def tok_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("tok")
    build_clip_tokenizer(CORPUS, out, vocab_size=600)
    return out


def tiny_clip_config(vocab_size: int) -> dict:
    return {
        "projection_dim": 16,
        "text_config": dict(vocab_size=vocab_size, hidden_size=32, intermediate_size=64, num_attention_heads=2,
                            num_hidden_layers=2, bos_token_id=vocab_size - 2, eos_token_id=vocab_size - 1,
                            pad_token_id=vocab_size - 1),
        "vision_config": dict(hidden_size=32, intermediate_size=64, num_attention_heads=2, num_hidden_layers=3,
                              image_size=32, patch_size=8),
    }


def tiny_head() -> dict:
    return dict(image_size=SIZE, fusion_dim=16, fusion_layers=2, fusion_heads=2, decoder_heads=2,
                rsu_channels=8, rsu_mid=4, extract_layers=(1, 2, 3))


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory: pytest.TempPathFactory, tok_dir: Path) -> Path:
    """A tiny pretrained-style CLIPModel folder (what a downloaded backbone looks like)."""
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(0)
    n = len(json.loads((tok_dir / "vocab.json").read_text()))
    out = tmp_path_factory.mktemp("clip")
    CLIPModel(CLIPConfig(**tiny_clip_config(n))).save_pretrained(out)
    return out


@pytest.fixture()
def tiny_cfg(clip_dir: Path, tok_dir: Path) -> CLIPU2NetConfig:
    return CLIPU2NetConfig(backbone=str(clip_dir), tokenizer=str(tok_dir), **tiny_head())


def tiny_model(cfg: CLIPU2NetConfig, seed: int = 0) -> CLIPU2Net:
    torch.manual_seed(seed)
    return CLIPU2Net(cfg).eval()


# --- config ------------------------------------------------------------------------------------
def test_config_defaults_json_round_trip_and_variants() -> None:
    cfg = CLIPU2NetConfig()
    assert (cfg.backbone, cfg.image_size, cfg.fusion_dim, cfg.fusion_layers, cfg.fusion_heads) == (
        "openai/clip-vit-base-patch16", 336, 64, 8, 8)
    assert cfg.extract_layers == (3, 6, 9) and cfg.freeze_backbone and cfg.variant == "full"
    assert CLIPU2NetConfig.from_json(cfg.to_json()) == cfg
    compact = CLIPU2NetConfig.compact(image_size=224, vocab_size=1000)
    assert CLIPU2NetConfig.from_json(compact.to_json()) == compact
    assert not compact.freeze_backbone and compact.clip_config["vision_config"]["hidden_size"] == 192
    flags = {v: (CLIPU2NetConfig(variant=v).masked_attention, CLIPU2NetConfig(variant=v).decoder) for v in VARIANTS}
    assert flags == {"full": (True, "u2net"), "v1": (False, "u2net"), "v2": (True, "coarse"),
                     "v3": (False, "coarse"), "bare": (True, "extreme"), "vitseg": (False, "extreme")}
    with pytest.raises(ValueError, match="unknown CLIPU2Net variant"):
        CLIPU2NetConfig(variant="v9")
    with pytest.raises(ValueError, match="unknown CLIPU2NetConfig fields"):
        CLIPU2NetConfig.from_dict({"fusion_dimm": 3})


# --- tokenizer ---------------------------------------------------------------------------------
def test_built_tokenizer_loads_as_clip_tokenizer(tok_dir: Path) -> None:
    from transformers import CLIPTokenizer

    tok = CLIPTokenizer.from_pretrained(str(tok_dir))
    ids = tok(["The  Yellow lemon"])["input_ids"][0]
    assert ids[0] == tok.bos_token_id == len(tok) - 2 and ids[-1] == tok.eos_token_id == len(tok) - 1
    assert tok.decode(ids, skip_special_tokens=True) == "the yellow lemon"
    assert len(ids) < len("the yellow lemon") + 2  # merges were learned
    # Unseen words still tokenise (byte fallback), without unknown tokens.
    unseen = tok(["zebra 42!"])["input_ids"][0]
    assert tok.decode(unseen, skip_special_tokens=True) == "zebra 4 2 !"


# --- fusion ------------------------------------------------------------------------------------
def test_attention_mask_pattern() -> None:
    m = fusion_attention_mask(5)
    expected = torch.tensor([[1, 0, 0, 0, 0],
                             [1, 1, 0, 0, 0],
                             [1, 0, 1, 0, 0],
                             [1, 0, 0, 1, 0],
                             [1, 0, 0, 0, 1]], dtype=torch.bool)
    assert torch.equal(m, expected)


@pytest.mark.parametrize("masked", [True, False])
def test_masked_fusion_token_i_sees_only_itself_and_text(masked: bool) -> None:
    torch.manual_seed(0)
    fusion = MaskedFusion(text_dim=8, vision_dim=12, dim=16, layers=2, heads=2, masked=masked).eval()
    text, tokens = torch.randn(1, 8), torch.randn(1, 6, 12)
    base = fusion(text, tokens)
    assert base.shape == (1, 7, 16)
    poked = tokens.clone()
    poked[0, 2] += 5.0  # change image token 2 -> fused token 3
    diff = (fusion(text, poked) - base).abs().amax(dim=-1)[0]  # (7,)
    assert diff[3] > 1e-3
    others = torch.cat([diff[:3], diff[4:]])
    if masked:
        assert torch.all(others < 1e-6), others  # no image-image interaction, text token unaffected
    else:
        assert torch.all(others > 1e-6)


# --- model shapes / variants -------------------------------------------------------------------
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_output_shapes_dtypes_and_broadcast(tiny_cfg: CLIPU2NetConfig, variant: str) -> None:
    model = tiny_model(dataclasses.replace(tiny_cfg, variant=variant))
    tok = model.tokenize(["the lemon", "the red mug", "a bowl"])
    assert tok["input_ids"].dtype == torch.long and tok["input_ids"].shape[0] == 3
    with torch.no_grad():
        text = model.encode_text(**tok)
        assert text.shape == (3, 16) and text.dtype == torch.float32
        visual = model.encode_image(torch.randn(1, 3, SIZE, SIZE))
        assert visual.tokens.shape == (1, 36, 32) and visual.grid == (6, 6)
        assert [a.shape for a in visual.activations] == [(1, 36, 32)] * 3
        out = model.decode(visual, text)  # one image broadcast to three prompts
        assert out.logits.shape == (3, 5, SIZE, SIZE) and out.logits.dtype == torch.float32
        assert len(out.active) == 5 and out.active[0]
        assert out.fuse.shape == (3, SIZE, SIZE)
        p = out.probabilities()
        assert p.min() >= 0 and p.max() <= 1
        # Broadcasting equals running each prompt on its own image copy.
        single = model(visual.pixel_values.expand(3, -1, -1, -1), text).logits
        torch.testing.assert_close(out.logits, single, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_prompts_shared_over_several_images(tiny_cfg: CLIPU2NetConfig, variant: str) -> None:
    """image_index maps K prompts onto B images: the same logits as each prompt on its own image copy."""
    model = tiny_model(dataclasses.replace(tiny_cfg, variant=variant))
    pixels = torch.randn(2, 3, SIZE, SIZE)
    index = torch.tensor([1, 0, 1, 1])
    with torch.no_grad():
        text = model.encode_text(**model.tokenize(["the lemon", "the red mug", "a bowl", "the handle of the mug"]))
        shared = model(pixels, text, index).logits
        single = model(pixels[index], text).logits
        assert shared.shape == (4, 5, SIZE, SIZE)
        torch.testing.assert_close(shared, single, atol=1e-4, rtol=1e-4)
        visual = model.encode_image(pixels)
        with pytest.raises(ValueError, match="image_index must be"):
            model.decode(visual, text, torch.tensor([0, 1]))
        with pytest.raises(ValueError, match=r"values must be in \[0, 2\)"):
            model.decode(visual, text, torch.tensor([0, 1, 2, 0]))
        with pytest.raises(ValueError, match="or give image_index"):
            model.decode(model.encode_image(torch.randn(3, 3, SIZE, SIZE)), text[:2])


def test_bf16_autocast_forward(tiny_cfg: CLIPU2NetConfig) -> None:
    model = tiny_model(tiny_cfg)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(torch.randn(2, 3, SIZE, SIZE), model.encode_text(**model.tokenize(["a", "b"])))
    assert out.logits.shape == (2, 5, SIZE, SIZE) and torch.isfinite(out.logits.float()).all()


def test_gradients_reach_only_trainable_part_when_frozen(tiny_cfg: CLIPU2NetConfig) -> None:
    model = tiny_model(tiny_cfg).train()
    text = model.encode_text(**model.tokenize(["the lemon", "the mug"]))
    out = model(torch.randn(2, 3, SIZE, SIZE), text)
    out.logits.float().sigmoid().mean().backward()
    assert all(p.grad is None and not p.requires_grad for p in model.backbone.parameters())
    head = [(n, p) for n, p in model.named_parameters() if not n.startswith("backbone.")]
    missing = [n for n, p in head if p.grad is None]
    assert not missing, missing
    summary = model.parameter_summary()
    assert summary["trainable_params"] == sum(p.numel() for _, p in head) == summary["head_params"]


def test_trainable_backbone_gets_gradients(tok_dir: Path) -> None:
    n = len(json.loads((tok_dir / "vocab.json").read_text()))
    cfg = CLIPU2NetConfig(clip_config=tiny_clip_config(n), tokenizer=str(tok_dir), freeze_backbone=False, **tiny_head())
    model = tiny_model(cfg).train()
    out = model(torch.randn(1, 3, SIZE, SIZE), model.encode_text(**model.tokenize(["lemon"])))
    out.logits.mean().backward()
    assert model.backbone.clip.vision_model.embeddings.patch_embedding.weight.grad is not None
    assert model.backbone.clip.text_model.embeddings.token_embedding.weight.grad is not None


# --- checkpoints -------------------------------------------------------------------------------
def _logits(model: CLIPU2Net, image: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(image, model.encode_text(**model.tokenize(["the red mug"]))).logits


def test_save_load_round_trip_referenced_backbone(tiny_cfg: CLIPU2NetConfig, tmp_path: Path) -> None:
    from safetensors.torch import load_file

    model = tiny_model(tiny_cfg, seed=3)
    model.save_pretrained(tmp_path / "ck")
    files = {p.name for p in (tmp_path / "ck").iterdir()}
    assert {"config.json", "model.safetensors", "tokenizer.json"} <= files
    keys = load_file(str(tmp_path / "ck" / "model.safetensors")).keys()
    assert keys and not any(k.startswith("backbone.") for k in keys)  # backbone only referenced
    meta = json.loads((tmp_path / "ck" / "config.json").read_text())
    assert meta["backbone_stored"] is False and meta["clipu2net"]["backbone"] == tiny_cfg.backbone
    loaded = CLIPU2Net.from_pretrained(tmp_path / "ck")
    assert loaded.config == tiny_cfg
    x = torch.randn(1, 3, SIZE, SIZE)
    torch.testing.assert_close(_logits(loaded, x), _logits(model, x))


def test_save_load_round_trip_self_contained(tok_dir: Path, tmp_path: Path) -> None:
    n = len(json.loads((tok_dir / "vocab.json").read_text()))
    cfg = CLIPU2NetConfig.compact(image_size=SIZE, vocab_size=n, tokenizer=str(tok_dir), vision_width=32,
                                  vision_layers=4, text_width=32, text_layers=2, patch_size=8, projection_dim=16,
                                  **{k: v for k, v in tiny_head().items() if k not in ("image_size", "extract_layers")})
    model = tiny_model(cfg, seed=5)
    model.save_pretrained(tmp_path / "ck")  # automatic: clip_config -> backbone stored
    assert json.loads((tmp_path / "ck" / "config.json").read_text())["backbone_stored"] is True
    loaded = CLIPU2Net.from_pretrained(tmp_path / "ck" / "model.safetensors")
    assert loaded.backbone_source == "checkpoint" and loaded.parameter_summary()["trainable_params"] > 0
    x = torch.randn(1, 3, SIZE, SIZE)
    torch.testing.assert_close(_logits(loaded, x), _logits(model, x))


def test_shape_mismatch_is_refused_with_names(tiny_cfg: CLIPU2NetConfig, tmp_path: Path) -> None:
    tiny_model(tiny_cfg).save_pretrained(tmp_path / "ck")
    path = tmp_path / "ck" / "config.json"
    meta = json.loads(path.read_text())
    meta["clipu2net"]["rsu_mid"] = 6
    path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"does not match its config") as err:
        CLIPU2Net.from_pretrained(tmp_path / "ck")
    assert "decoder.enc1.enc.0.conv.weight" in str(err.value)
    assert "fusion." not in str(err.value)  # only the mismatching tensors are listed


def test_missing_backbone_offline_gives_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(backbone_mod, "hub_reachable", lambda timeout_s=2.0: False)
    with pytest.raises(BackboneNotFoundError) as err:
        CLIPU2Net(CLIPU2NetConfig(backbone="no-such-org/no-such-clip"))
    msg = str(err.value)
    assert "no-such-org/no-such-clip" in msg and backbone_mod.hf_cache_dir() in msg and "local folder" in msg


def test_load_model_without_builtin_says_so(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                            tiny_cfg: CLIPU2NetConfig) -> None:
    monkeypatch.setattr(loading_mod, "BUILTIN_DIR", tmp_path / "builtin")
    with pytest.raises(BuiltinModelMissingError, match="has not been trained/installed"):
        load_model(None)
    tiny_model(tiny_cfg).save_pretrained(tmp_path / "builtin")
    assert isinstance(load_model(None), CLIPU2Net)


# --- predictor ---------------------------------------------------------------------------------
@pytest.fixture()
def predictor(tiny_cfg: CLIPU2NetConfig) -> SegmentationPredictor:
    return SegmentationPredictor(tiny_model(tiny_cfg))


def test_predictor_output_and_single_vision_pass(predictor: SegmentationPredictor,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"image": 0, "text": 0}
    model = predictor.model
    enc_img, enc_txt = model.encode_image, model.encode_text

    def count_image(px):
        calls["image"] += 1
        return enc_img(px)

    def count_text(input_ids, attention_mask=None):
        calls["text"] += input_ids.shape[0]
        return enc_txt(input_ids, attention_mask)

    monkeypatch.setattr(model, "encode_image", count_image)
    monkeypatch.setattr(model, "encode_text", count_text)
    img = np.random.default_rng(0).integers(0, 256, (30, 50, 3), dtype=np.uint8)
    maps = predictor.predict(img, ["the lemon", "the mug", "the lemon"])
    assert maps.shape == (3, 30, 50) and maps.dtype == np.float32
    assert maps.min() >= 0.0 and maps.max() <= 1.0
    np.testing.assert_allclose(maps[0], maps[2], atol=1e-5)
    assert calls == {"image": 1, "text": 2}  # one vision pass; duplicate prompt embedded once
    predictor.predict(img, ["the mug"])
    assert calls == {"image": 2, "text": 2}  # cached text embedding


def test_predictor_input_kinds(predictor: SegmentationPredictor, tmp_path: Path) -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (20, 24, 3), dtype=np.uint8)
    ref = predictor.predict(rgb, "the lemon")
    assert ref.shape == (1, 20, 24)
    Image.fromarray(rgb).save(tmp_path / "a.png")
    np.testing.assert_allclose(predictor.predict(tmp_path / "a.png", ["the lemon"]), ref, atol=1e-6)
    np.testing.assert_allclose(predictor.predict(str(tmp_path / "a.png"), ["the lemon"]), ref, atol=1e-6)
    rgba = np.concatenate([rgb, np.full((20, 24, 1), 7, np.uint8)], axis=2)
    np.testing.assert_allclose(predictor.predict(rgba, ["the lemon"]), ref, atol=1e-6)
    np.testing.assert_allclose(predictor.predict(Image.fromarray(rgba), ["the lemon"]), ref, atol=1e-6)
    grey = rgb[:, :, 0]
    expected = predictor.predict(np.repeat(grey[:, :, None], 3, axis=2), ["the lemon"])
    np.testing.assert_allclose(predictor.predict(grey, ["the lemon"]), expected, atol=1e-6)
    np.testing.assert_allclose(predictor.predict(Image.fromarray(grey), ["the lemon"]), expected, atol=1e-6)


def test_predictor_bf16(tiny_cfg: CLIPU2NetConfig) -> None:
    image = np.random.default_rng(2).integers(0, 256, (16, 16, 3), dtype=np.uint8)
    ref = SegmentationPredictor(tiny_model(tiny_cfg)).predict(image, ["a bowl", "the mug"])
    model = tiny_model(tiny_cfg)
    maps = SegmentationPredictor(model, dtype=torch.bfloat16).predict(image, ["a bowl", "the mug"])
    assert maps.shape == (2, 16, 16) and maps.dtype == np.float32 and np.isfinite(maps).all()
    assert np.abs(maps - ref).max() < 0.05
    # The frozen backbone is now stored in bf16; the model still runs without autocast, in fp32 outside it.
    assert model.backbone.clip.vision_model.embeddings.patch_embedding.weight.dtype == torch.bfloat16
    with torch.no_grad():
        out = model(torch.randn(1, 3, SIZE, SIZE), model.encode_text(**model.tokenize(["a bowl"])))
    assert out.logits.dtype == torch.float32


@pytest.mark.parametrize(
    "image,prompts,error,match",
    [
        ("ok", [], ValueError, "no prompts"),
        ("ok", ["the mug", "  "], ValueError, "prompt 1 is empty"),
        ("ok", [""], ValueError, "prompt 0 is empty"),
        (np.zeros((0, 10, 3), np.uint8), ["the mug"], ValueError, "zero size"),
        (np.zeros((10, 10, 2), np.uint8), ["the mug"], ValueError, "must be"),
        (np.zeros((10, 10, 3), np.float32), ["the mug"], ValueError, "uint8"),
        ("missing", ["the mug"], FileNotFoundError, "does not exist"),
        ("garbage", ["the mug"], ValueError, "cannot read image"),
    ],
)
def test_predictor_bad_inputs(predictor: SegmentationPredictor, tmp_path: Path, image, prompts, error, match) -> None:
    if isinstance(image, str):
        if image == "ok":
            image = np.zeros((8, 8, 3), np.uint8)
        elif image == "missing":
            image = tmp_path / "nope.png"
        else:
            image = tmp_path / "garbage.png"
            image.write_bytes(b"this is not a png")
    with pytest.raises(error, match=match):
        predictor.predict(image, prompts)


def test_missing_tokenizer_is_a_clear_error(monkeypatch: pytest.MonkeyPatch, tiny_cfg: CLIPU2NetConfig) -> None:
    monkeypatch.setattr(backbone_mod, "hub_reachable", lambda timeout_s=2.0: False)
    model = tiny_model(dataclasses.replace(tiny_cfg, tokenizer="no-such-org/no-such-tokenizer"))
    with pytest.raises(OSError, match="cannot load the CLIP tokenizer from 'no-such-org/no-such-tokenizer'"):
        model.tokenize(["the lemon"])
