"""Latency of CLIPU2Net (paper architecture, random ViT-B/16 weights) at 336 px on this machine.

Prints vision-encoder, decoder (K = 1 and 4) and end-to-end times (fp32 and bf16 autocast), K = 1/2/4
prompts on one image, the fp32/bf16 mask agreement, and transformers' CLIPSegForImageSegmentation (ViT-B/16 size,
random weights, 352 px, text embedding given) as the peer, all in one run. Speed does not depend on
weight values; the mask IoU does, so it is measured on a structured test image.

    python bench/segmentation.py [--json] [--repeats N] [--threads T]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch

from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig, SegmentationPredictor, VIT_B16_CLIP_CONFIG
from langservo.segmentation.tokenizer import build_clip_tokenizer

PROMPTS = ["the yellow lemon", "the red mug", "the handle of the mug", "the blue bowl"]


def interleaved(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median wall time (ms) of each callable, running them round-robin so that load from other
    processes on a shared machine hits every measurement alike (the ratios stay comparable)."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
    return {name: statistics.median(ts) for name, ts in times.items()}


def test_image(size: int = 336, seed: int = 0) -> np.ndarray:
    """Smooth background with a few coloured discs and bars (uint8 RGB)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    img = np.stack([120 + 60 * xx, 110 + 40 * yy, 100 + 30 * xx * yy], axis=-1)
    for _ in range(6):
        cx, cy, r = rng.uniform(0.15, 0.85), rng.uniform(0.15, 0.85), rng.uniform(0.05, 0.15)
        disc = (xx - cx) ** 2 + (yy - cy) ** 2 < r * r
        img[disc] = rng.uniform(0, 255, size=3)
    img[int(0.7 * size):int(0.75 * size), int(0.1 * size):int(0.6 * size)] = (30, 30, 200)
    return np.clip(img, 0, 255).astype(np.uint8)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return 1.0 if union == 0 else float(np.logical_and(a, b).sum() / union)


def clipseg_peer(dtype: torch.dtype | None) -> Callable[[], object]:
    """CLIPSegForImageSegmentation, ViT-B/16 sizes, random weights, 352 px, conditional embedding given
    (text cached, as in our predictor). Returns one inference call."""
    from transformers import CLIPSegConfig, CLIPSegForImageSegmentation

    vision = dict(VIT_B16_CLIP_CONFIG["vision_config"])
    text = dict(VIT_B16_CLIP_CONFIG["text_config"])
    cfg = CLIPSegConfig(text_config=text, vision_config=vision, projection_dim=512, reduce_dim=64,
                        extract_layers=[3, 6, 9], use_complex_transposed_convolution=True)
    model = CLIPSegForImageSegmentation(cfg).eval()
    x = torch.randn(1, 3, 352, 352)
    cond = torch.randn(1, 512)

    def run() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype is not None):
            model(pixel_values=x, conditional_embeddings=cond, interpolate_pos_encoding=True)

    return run


def builtin_iou() -> float | None:
    """fp32 vs bf16 mask IoU at 0.5 of the trained built-in model on the test image, if installed."""
    from langservo.segmentation import load_model
    from langservo.segmentation.loading import BuiltinModelMissingError

    try:
        m32, m16 = load_model(None), load_model(None)
    except BuiltinModelMissingError:
        return None
    image = test_image(m32.config.image_size)
    a = SegmentationPredictor(m32, dtype=None).predict(image, PROMPTS) > 0.5
    b = SegmentationPredictor(m16, dtype=torch.bfloat16).predict(image, PROMPTS) > 0.5
    return min(iou(x, y) for x, y in zip(a, b))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    with tempfile.TemporaryDirectory() as tmp:
        tokenizer = build_clip_tokenizer(PROMPTS * 4, tmp, vocab_size=1024)
    cfg = CLIPU2NetConfig(clip_config=copy.deepcopy(VIT_B16_CLIP_CONFIG))
    model = CLIPU2Net(cfg, tokenizer=tokenizer).eval()
    image = test_image(cfg.image_size)
    fp32 = SegmentationPredictor(copy.deepcopy(model), dtype=None)
    bf16 = SegmentationPredictor(model, dtype=torch.bfloat16)  # stores the frozen backbone in bf16
    r = args.repeats

    res: dict[str, float | int | str] = {}
    p32, p16 = fp32.predict(image, PROMPTS), bf16.predict(image, PROMPTS)
    res["bf16_max_abs_diff"] = float(np.abs(p32 - p16).max())
    # A random model marks almost nothing above 0.5 and what it marks sits at the threshold, so the IoU
    # at 0.5 is unstable; the IoU at each fp32 map's median is the balanced version of the same check.
    res["random_mask_fraction"] = float((p32 > 0.5).mean())
    res["random_iou_t05"] = min(iou(a > 0.5, b > 0.5) for a, b in zip(p32, p16))
    res["random_iou_median"] = min(iou(a > np.median(a), b > np.median(a)) for a, b in zip(p32, p16))
    res["bf16_mask_iou"], res["bf16_mask_iou_source"] = res["random_iou_t05"], "random ViT-B/16, threshold 0.5"
    builtin = builtin_iou()
    if builtin is not None:
        res["bf16_mask_iou"], res["bf16_mask_iou_source"] = builtin, "built-in model, threshold 0.5"

    px = bf16.preprocess(image)
    text = bf16.text_embeddings(PROMPTS[:1])

    def vision() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model.encode_image(px)

    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        visual = model.encode_image(px)

    def decoder() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model.decode(visual, text)

    text4 = bf16.text_embeddings(PROMPTS[:4])

    def decoder_k4() -> None:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            model.decode(visual, text4)

    # End to end per frame: preprocessing, vision encoder, fusion + decoder, resize; text embeddings cached.
    fns: dict[str, Callable[[], object]] = {
        "fp32_ms": lambda: fp32.predict(image, PROMPTS[:1]),
        "bf16_ms": lambda: bf16.predict(image, PROMPTS[:1]),
        "vision_ms": vision,
        "decoder_ms": decoder,
        "decoder_k4_ms": decoder_k4,
        "k2_ms": lambda: bf16.predict(image, PROMPTS[:2]),
        "k4_ms": lambda: bf16.predict(image, PROMPTS[:4]),
        "clipseg_ms": clipseg_peer(torch.bfloat16),
    }
    res.update(interleaved(fns, r))
    res["k1_ms"] = res["bf16_ms"]  # the same measurement: one prompt, bf16, end to end
    res["bf16_over_fp32"] = res["bf16_ms"] / res["fp32_ms"]
    res["k4_over_k1"] = res["k4_ms"] / res["k1_ms"]
    # What each prompt beyond the first adds (fusion + the per-prompt half of the decoder).
    res["extra_prompt_ms"] = (res["k4_ms"] - res["k1_ms"]) / 3
    res["clipseg_precision"] = "bf16"
    res["trainable_params"] = model.parameter_summary()["trainable_params"]
    res["image_size"] = cfg.image_size
    res["threads"] = torch.get_num_threads()
    res["repeats"] = r

    if args.json:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))
    else:
        print(f"CLIPU2Net @ {cfg.image_size} px, {res['trainable_params']:,} trainable params, "
              f"{res['threads']} threads, median of {r}")
        print(f"  vision encoder (bf16)     {res['vision_ms']:8.1f} ms")
        print(f"  fusion + decoder (bf16)   {res['decoder_ms']:8.1f} ms  (K=4 prompts: {res['decoder_k4_ms']:.1f} ms)")
        print(f"  end to end fp32           {res['fp32_ms']:8.1f} ms")
        print(f"  end to end bf16           {res['bf16_ms']:8.1f} ms  ({res['bf16_over_fp32']:.2f}x fp32; target <= 0.5)")
        print(f"  bf16 vs fp32 mask IoU     {res['bf16_mask_iou']:8.3f}     (target >= 0.95; {res['bf16_mask_iou_source']})")
        print(f"    random model: IoU@0.5 {res['random_iou_t05']:.3f} (marks {100 * res['random_mask_fraction']:.2f}% "
              f"of pixels), IoU@median {res['random_iou_median']:.3f}, max |p32 - p16| {res['bf16_max_abs_diff']:.4f}")
        print(f"  K=1 / 2 / 4 prompts bf16  {res['k1_ms']:.1f} / {res['k2_ms']:.1f} / {res['k4_ms']:.1f} ms "
              f"({res['k4_over_k1']:.2f}x; target <= 1.6; {res['extra_prompt_ms']:.1f} ms per extra prompt)")
        print(f"  CLIPSeg peer @ 352 bf16   {res['clipseg_ms']:8.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
