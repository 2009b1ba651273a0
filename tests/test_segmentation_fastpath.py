"""The fast inference paths of CLIPU2Net equal the paper's layers written out directly.

The model evaluates the masked fusion attention in closed form, computes the image half of each decoder
block's first convolution once per image, and keeps bf16 side maps out of the final resize; the
references below are the plain forms (N x N masked attention; concatenate, then RSU block) on the same
weights, so a saved checkpoint gives the same masks.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig, VisualFeatures, fusion_attention_mask
from langservo.segmentation.decoder import tokens_to_map
from langservo.segmentation.fusion import MaskedFusion, TransformerLayer
from langservo.segmentation.rsu import RSU, RSU4F, ConvBNReLU

SIZE = 56  # patch 8 -> 7x7 grid; decoder maps 28, 14, 7 (odd sizes exercise the resize paths)
VISION_DIM = 32


def tiny_cfg(variant: str = "full") -> CLIPU2NetConfig:
    clip = {
        "projection_dim": 16,
        "text_config": dict(vocab_size=64, hidden_size=32, intermediate_size=64, num_attention_heads=2,
                            num_hidden_layers=1, bos_token_id=62, eos_token_id=63, pad_token_id=63),
        "vision_config": dict(hidden_size=VISION_DIM, intermediate_size=64, num_attention_heads=2,
                              num_hidden_layers=3, image_size=32, patch_size=8),
    }
    return CLIPU2NetConfig(clip_config=clip, image_size=SIZE, fusion_dim=16, fusion_layers=2, fusion_heads=4,
                           decoder_heads=2, rsu_channels=8, rsu_mid=4, extract_layers=(1, 2, 3), variant=variant)


def model_with_bn_statistics(variant: str = "full", seed: int = 0) -> CLIPU2Net:
    """A tiny model whose BatchNorms have non-trivial statistics (so that folding them matters)."""
    torch.manual_seed(seed)
    model = CLIPU2Net(tiny_cfg(variant))
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.3, 0.3)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.3, 0.3)
    return model.eval()


def random_visual(batch: int, dtype: torch.dtype = torch.float32, seed: int = 1) -> VisualFeatures:
    """VisualFeatures as the backbone yields them, without running CLIP (the head is what is tested)."""
    g = torch.Generator().manual_seed(seed)
    grid = SIZE // 8
    tokens = lambda: torch.randn(batch, grid * grid, VISION_DIM, generator=g, dtype=dtype)  # noqa: E731
    px = torch.randn(batch, 3, SIZE, SIZE, generator=g, dtype=dtype).contiguous(memory_format=torch.channels_last)
    return VisualFeatures(pixel_values=px, tokens=tokens(), activations=(tokens(), tokens(), tokens()),
                          grid=(grid, grid))


# --- references: the paper's layers, written out --------------------------------------------------
def ref_conv_bn_relu(m: ConvBNReLU, x: torch.Tensor) -> torch.Tensor:
    return F.relu(m.bn(m.conv(x)))


def ref_up(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    return F.interpolate(x, size=ref.shape[-2:], mode="bilinear", align_corners=False)


def ref_rsu(block: RSU | RSU4F, x: torch.Tensor) -> torch.Tensor:
    hx_in = ref_conv_bn_relu(block.conv_in, x)
    h, skips = hx_in, []
    for i, conv in enumerate(block.enc):
        if isinstance(block, RSU) and i > 0:
            h = F.max_pool2d(h, 2, ceil_mode=True)
        h = ref_conv_bn_relu(conv, h)
        skips.append(h)
    h = ref_conv_bn_relu(block.bottom, h)
    for i, conv in enumerate(block.dec):
        h = ref_conv_bn_relu(conv, torch.cat([ref_up(h, skips[-1 - i]), skips[-1 - i]], dim=1))
    return h + hx_in


def ref_layer(layer: TransformerLayer, x: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
    b, n, d = x.shape
    h = layer.norm1(x)
    q, k, v = layer.qkv(h).view(b, n, 3, layer.heads, d // layer.heads).permute(2, 0, 3, 1, 4)
    scores = q @ k.transpose(-1, -2) / (d // layer.heads) ** 0.5
    if allowed is not None:
        scores = scores.masked_fill(~allowed, float("-inf"))
    y = (scores.softmax(dim=-1) @ v).transpose(1, 2).reshape(b, n, d)
    x = x + layer.out(y)
    return x + layer.mlp(layer.norm2(x))


def ref_fusion(fusion: MaskedFusion, text: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
    t = fusion.proj_text(text).unsqueeze(1)
    v = fusion.proj_image(tokens).expand(text.shape[0], -1, -1)
    x = torch.cat([t, v], dim=1)
    allowed = fusion_attention_mask(x.shape[1]) if fusion.masked else None
    for layer in fusion.layers:
        x = ref_layer(layer, x, allowed)
    return fusion.norm(x)


def ref_u2net(dec: torch.nn.Module, visual: VisualFeatures, fused: torch.Tensor) -> torch.Tensor:
    """The decoder as the paper draws it: broadcast the image features to the K prompts, concatenate,
    run each RSU block on the concatenation."""
    k, size = fused.shape[0], visual.pixel_values.shape[-2:]
    t3, t6, t9 = (tokens_to_map(a, visual.grid) for a in dec.tokens(visual.activations))
    f1 = ref_rsu(dec.enc1, ref_conv_bn_relu(dec.stem, visual.pixel_values))
    f2 = ref_rsu(dec.enc2, F.max_pool2d(f1, 2, ceil_mode=True))
    f3 = ref_rsu(dec.enc3, F.max_pool2d(f2, 2, ceil_mode=True))
    e = [ref_rsu(p.block, torch.cat([ref_up(p.proj(t), f), f], dim=1))
         for p, t, f in ((dec.prup1, t3, f1), (dec.prup2, t6, f2), (dec.prup3, t9, f3))]
    e1, e2, e3 = (x.expand(k, -1, -1, -1) if x.shape[0] != k else x for x in e)
    x_l = tokens_to_map(fused[:, 1:], visual.grid)
    d3 = ref_rsu(dec.dec3, torch.cat([ref_up(x_l, e3), e3], dim=1))
    d2 = ref_rsu(dec.dec2, torch.cat([ref_up(d3, e2), e2], dim=1))
    d1 = ref_rsu(dec.dec1, torch.cat([ref_up(d2, e1), e1], dim=1))
    sides = [F.interpolate(s, size=size, mode="bilinear", align_corners=False)
             for s in (dec.side1(d1), dec.side2(d2), dec.side3(d3), dec.side4(x_l))]
    return torch.cat([dec.fuse(torch.cat(sides, dim=1)), *sides], dim=1)


def ref_decode(model: CLIPU2Net, visual: VisualFeatures, text: torch.Tensor) -> torch.Tensor:
    fused = ref_fusion(model.fusion, text, visual.tokens)
    if model.config.decoder == "u2net":
        return ref_u2net(model.decoder, visual, fused)
    return model.decoder(visual, fused)  # coarse / extreme decoders have no per-image split


# --- tests -----------------------------------------------------------------------------------
@pytest.mark.parametrize("masked", [True, False])
def test_closed_form_masked_attention_equals_n_by_n_softmax(masked: bool) -> None:
    torch.manual_seed(0)
    layer = TransformerLayer(dim=16, heads=4).eval()
    x = torch.randn(3, 10, 16)
    allowed = fusion_attention_mask(10) if masked else None
    with torch.no_grad():
        fast = layer(x, text_anchored=True) if masked else layer(x)
        ref = ref_layer(layer, x, allowed)
        assert (fast - ref).abs().max() < 1e-5
        assert (layer(x, allowed) - ref).abs().max() < 1e-5  # the general SDPA path too


@pytest.mark.parametrize("variant", ["full", "v1", "v2", "bare"])
@pytest.mark.parametrize("images", [1, 3])
def test_decode_equals_reference_fp32(variant: str, images: int) -> None:
    model = model_with_bn_statistics(variant)
    visual, text = random_visual(images), torch.randn(3, 16)
    with torch.inference_mode():
        fast = model.decode(visual, text).logits
        ref = ref_decode(model, visual, text)
    assert fast.shape == ref.shape == (3, 5, SIZE, SIZE) and fast.dtype == torch.float32
    assert ref.abs().max() > 0.1  # a non-trivial output
    assert (fast - ref).abs().max().item() < 1e-5


def test_k_prompts_in_one_call_equal_one_call_per_prompt() -> None:
    model = model_with_bn_statistics()
    visual, text = random_visual(1), torch.randn(4, 16)
    with torch.inference_mode():
        batch = model.decode(visual, text).logits
        single = torch.cat([model.decode(visual, text[i:i + 1]).logits for i in range(4)])
    assert (batch - single).abs().max().item() < 1e-5


def test_training_forward_and_gradients_equal_reference_fp64() -> None:
    """Training mode (BatchNorm batch statistics, autograd through the split convolutions and the
    closed-form attention): same values and gradients as the reference, to float64 round-off."""
    fast = model_with_bn_statistics().double().train()
    ref = model_with_bn_statistics().double().train()
    visual, text = random_visual(2, torch.float64), torch.randn(2, 16, dtype=torch.float64)
    out_fast, out_ref = fast.decode(visual, text).logits, ref_decode(ref, visual, text)
    assert (out_fast - out_ref).abs().max().item() < 1e-10
    out_fast.square().mean().backward()
    out_ref.square().mean().backward()
    ref_params = dict(ref.named_parameters())
    checked = 0
    for name, p in fast.named_parameters():
        if p.grad is None:
            continue
        g_ref = ref_params[name].grad
        assert g_ref is not None, name
        assert (p.grad - g_ref).abs().max().item() <= 1e-8 * max(1.0, g_ref.abs().max().item()), name
        checked += 1
    assert checked > 100


def test_bf16_decode_is_close_to_fp32_and_returns_float32() -> None:
    model = model_with_bn_statistics()
    visual, text = random_visual(1), torch.randn(2, 16)
    with torch.inference_mode():
        ref = model.decode(visual, text).logits
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model.decode(visual, text).logits
    assert low.dtype == torch.float32
    assert (low - ref).abs().max().item() < 0.1 * max(1.0, ref.abs().max().item())


def test_saved_checkpoint_round_trip_keeps_outputs(tmp_path) -> None:
    model = model_with_bn_statistics()
    visual, text = random_visual(1), torch.randn(2, 16)
    model.save_pretrained(tmp_path / "ck")
    loaded = CLIPU2Net.from_pretrained(tmp_path / "ck")
    with torch.inference_mode():
        assert torch.equal(model.decode(visual, text).logits, loaded.decode(visual, text).logits)
        assert (loaded.decode(visual, text).logits - ref_decode(model, visual, text)).abs().max() < 1e-5


def test_importing_the_cli_module_does_not_import_torch() -> None:
    code = ("import sys, langservo.segmentation.commands, langservo.segmentation as s; "
            "assert 'torch' not in sys.modules and 'transformers' not in sys.modules, 'eager import'; "
            "assert 'CLIPU2Net' in dir(s); "
            "from langservo.segmentation import CLIPU2Net, SegmentationPredictor; "
            "assert 'torch' in sys.modules and s.CLIPU2Net is CLIPU2Net")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_unknown_package_attribute_is_an_attribute_error() -> None:
    import langservo.segmentation as seg

    with pytest.raises(AttributeError, match="no attribute 'NoSuchThing'"):
        seg.NoSuchThing  # noqa: B018
    assert dataclasses.is_dataclass(seg.CLIPU2NetConfig)
