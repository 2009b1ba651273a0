"""Latency of CLIPU2Net (paper architecture, random ViT-B/16 weights) at 336 px on this machine.

Prints vision-encoder, decoder and end-to-end times (fp32 and bf16 autocast), K = 1/2/4 prompts on one
image, the fp32/bf16 mask agreement, and transformers' CLIPSegForImageSegmentation (ViT-B/16 size,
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


def timed(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    """Median wall time of fn() in milliseconds after warm-up calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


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


def clipseg_peer(repeats: int, dtype: torch.dtype | None) -> float:
    """CLIPSegForImageSegmentation, ViT-B/16 sizes, random weights, 352 px, conditional embedding given."""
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

    return timed(run, repeats)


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
    fp32 = SegmentationPredictor(model, dtype=None)
    bf16 = SegmentationPredictor(model, dtype=torch.bfloat16)
    r = args.repeats

    res: dict[str, float | int | str] = {}
    # End to end per frame: preprocessing, vision encoder, fusion + decoder, resize; text embeddings cached.
    res["fp32_ms"] = timed(lambda: fp32.predict(image, PROMPTS[:1]), r)
    res["bf16_ms"] = timed(lambda: bf16.predict(image, PROMPTS[:1]), r)
    res["bf16_over_fp32"] = res["bf16_ms"] / res["fp32_ms"]
    m32 = fp32.predict(image, PROMPTS) > 0.5
    m16 = bf16.predict(image, PROMPTS) > 0.5
    res["bf16_mask_iou"] = min(iou(a, b) for a, b in zip(m32, m16))
    res["mask_fraction"] = float(m32.mean())  # how much of the image the random model marks (context for IoU)

    px = bf16.preprocess(image)
    text = bf16.text_embeddings(PROMPTS[:1])
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        res["vision_ms"] = timed(lambda: model.encode_image(px), r)
        visual = model.encode_image(px)
        res["decoder_ms"] = timed(lambda: model.decode(visual, text), r)
    for k in (1, 2, 4):
        res[f"k{k}_ms"] = timed(lambda k=k: bf16.predict(image, PROMPTS[:k]), r)
    res["k4_over_k1"] = res["k4_ms"] / res["k1_ms"]
    res["clipseg_ms"] = clipseg_peer(r, torch.bfloat16)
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
        print(f"  fusion + decoder (bf16)   {res['decoder_ms']:8.1f} ms")
        print(f"  end to end fp32           {res['fp32_ms']:8.1f} ms")
        print(f"  end to end bf16           {res['bf16_ms']:8.1f} ms  ({res['bf16_over_fp32']:.2f}x fp32; target <= 0.5)")
        print(f"  bf16 vs fp32 mask IoU     {res['bf16_mask_iou']:8.3f}     (target >= 0.95)")
        print(f"  K=1 / 2 / 4 prompts bf16  {res['k1_ms']:.1f} / {res['k2_ms']:.1f} / {res['k4_ms']:.1f} ms "
              f"({res['k4_over_k1']:.2f}x; target <= 1.6)")
        print(f"  CLIPSeg peer @ 352 bf16   {res['clipseg_ms']:8.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
