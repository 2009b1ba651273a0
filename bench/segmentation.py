"""Latency of CLIPU2Net (paper architecture, random ViT-B/16 weights) at 336 px on this machine.

Prints vision-encoder, decoder (K = 1 and 4) and end-to-end times, K = 1/2/4 prompts on one image, and
transformers' CLIPSegForImageSegmentation (ViT-B/16 size, random weights, 352 px, text embedding given) as
the peer, all in one run, round-robin so that other processes' load hits every figure alike.

Precision: ``--precision auto`` (the default) uses bf16 autocast only where the CPU multiplies bf16 in
hardware (`langservo.hardware.bf16_is_fast`: AMX / AVX512-BF16 / Arm BF16) and fp32 elsewhere, where
emulated bf16 is several times slower than fp32. Both end-to-end fp32 figures (ours and the peer's) are
always printed; the peer is also timed in the precision ours runs in. The machine's own fp32 (and, where
bf16 runs, bf16) GEMM rate is measured in the same run (torch.mm on 2048 x 2048 matrices), and the vision
encoder's FLOPs (torch's FlopCounterMode) give the fraction of that limit the encoder reaches. Speed does
not depend on weight values; the fp32/bf16 mask IoU does, so it is measured (bf16 runs only) on a
structured test image.

    python bench/segmentation.py [--json] [--repeats N] [--threads T] [--precision auto|fp32|bf16]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import tempfile
import time
from collections.abc import Callable

import numpy as np
import torch

from langservo.hardware import bf16_is_fast
from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig, SegmentationPredictor, VIT_B16_CLIP_CONFIG
from langservo.segmentation.tokenizer import build_clip_tokenizer

PROMPTS = ["the yellow lemon", "the red mug", "the handle of the mug", "the blue bowl"]


def interleaved(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1) -> dict[str, float]:
    """Median wall time (ms) of each callable, running them round-robin so that load from other
    processes on a shared machine hits every measurement alike (the ratios stay comparable). Each round
    runs them in a new (seeded) random order: in a fixed cyclic order the same callable always follows
    the GEMM call, whose 2048 x 2048 operands flush the caches, and that figure alone comes out slow."""
    order = np.random.default_rng(0)
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    items = list(fns.items())
    for _ in range(repeats):
        for i in order.permutation(len(items)):
            name, fn = items[i]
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


GEMM_N = 2048  # square GEMM side: large enough for the CPU's peak, small enough for a few reps under load


def resolve_precision(name: str) -> str:
    """"auto" -> "bf16" where the CPU multiplies bf16 in hardware, else "fp32"; "fp32"/"bf16" as given."""
    if name == "auto":
        return "bf16" if bf16_is_fast("cpu") else "fp32"
    return name


def gemm_call(dtype: torch.dtype) -> Callable[[], object]:
    """One GEMM_N x GEMM_N matrix product in `dtype` (2 N^3 FLOPs)."""
    a, b = torch.randn(GEMM_N, GEMM_N).to(dtype), torch.randn(GEMM_N, GEMM_N).to(dtype)

    def run() -> None:
        with torch.inference_mode():
            torch.mm(a, b)

    return run


def gflops(ms: float) -> float:
    return 2 * GEMM_N**3 / (ms * 1e-3) / 1e9


def count_gflop(fn: Callable[[], object]) -> float:
    """Matmul/conv/attention FLOPs of one call (torch's FlopCounterMode: 2 per multiply-add), in GFLOP."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    return counter.get_total_flops() / 1e9


def attention_gflop(vision_config: dict, image_size: int) -> float:
    """The vision encoder's attention products (Q K^T and A V: 4 n^2 d FLOPs a layer for n tokens of width d),
    which torch's FlopCounterMode does not count when they run in a CPU scaled-dot-product kernel."""
    n = (image_size // vision_config["patch_size"]) ** 2 + 1
    return 4 * n * n * vision_config["hidden_size"] * vision_config["num_hidden_layers"] / 1e9


def sdpa_is_counted() -> bool:
    """Whether FlopCounterMode counts torch's scaled_dot_product_attention here."""
    q = torch.randn(1, 1, 8, 8)
    return count_gflop(lambda: torch.nn.functional.scaled_dot_product_attention(q, q, q)) > 0


def timed_calls(model: CLIPU2Net, image: np.ndarray, precision: str) -> dict[str, Callable[[], object]]:
    """What the benchmark times: ours and the peer end to end in fp32 and in `precision`, the vision
    encoder and decoder, K = 2 / 4 prompts (in `precision`), and the machine's GEMM rate."""
    fp32 = SegmentationPredictor(copy.deepcopy(model), dtype=None)
    low = precision == "bf16"
    ours = SegmentationPredictor(model, dtype=torch.bfloat16) if low else fp32  # bf16 casts the backbone
    px = fp32.preprocess(image)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=low):
        visual = model.encode_image(px) if low else fp32.model.encode_image(px)
    text1, text4 = ours.text_embeddings(PROMPTS[:1]), ours.text_embeddings(PROMPTS[:4])

    def under(enabled: bool, fn: Callable[[], object]) -> Callable[[], object]:
        def run() -> None:
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=enabled):
                fn()
        return run

    fns: dict[str, Callable[[], object]] = {
        "fp32_ms": lambda: fp32.predict(image, PROMPTS[:1]),
        "clipseg_fp32_ms": clipseg_peer(None),
        "vision_fp32_ms": under(False, lambda: fp32.model.encode_image(px)),
        "decoder_ms": under(low, lambda: ours.model.decode(visual, text1)),
        "decoder_k4_ms": under(low, lambda: ours.model.decode(visual, text4)),
        "k2_ms": lambda: ours.predict(image, PROMPTS[:2]),
        "k4_ms": lambda: ours.predict(image, PROMPTS[:4]),
        "gemm_fp32_ms": gemm_call(torch.float32),
    }
    if low:
        fns.update({
            "auto_ms": lambda: ours.predict(image, PROMPTS[:1]),
            "clipseg_auto_ms": clipseg_peer(torch.bfloat16),
            "vision_bf16_ms": under(True, lambda: model.encode_image(px)),
            "gemm_bf16_ms": gemm_call(torch.bfloat16),
        })
    return fns


def derived(res: dict[str, float | int | str | None], precision: str) -> None:
    """Ratios and rates from the timings, in place. In fp32 the "auto" figures are the fp32 ones (the same
    measurement, not a second run)."""
    if precision == "fp32":
        res["auto_ms"], res["clipseg_auto_ms"] = res["fp32_ms"], res["clipseg_fp32_ms"]
    res["k1_ms"] = res["auto_ms"]  # one prompt, end to end, in the run's precision
    res["k4_over_k1"] = res["k4_ms"] / res["k1_ms"]
    res["extra_prompt_ms"] = (res["k4_ms"] - res["k1_ms"]) / 3  # fusion + the per-prompt half of the decoder
    res["fp32_over_clipseg_fp32"] = res["fp32_ms"] / res["clipseg_fp32_ms"]
    res["auto_over_clipseg_auto"] = res["auto_ms"] / res["clipseg_auto_ms"]
    res["gemm_fp32_gflops"] = gflops(res["gemm_fp32_ms"])
    # The encoder's achieved rate over the machine's GEMM rate, both measured in this run.
    res["vision_gflops_fp32"] = res["vision_gflop"] / (res["vision_fp32_ms"] * 1e-3)
    res["vision_fraction_of_limit"] = res["vision_gflops_fp32"] / res["gemm_fp32_gflops"]
    if precision == "bf16":
        res["gemm_bf16_gflops"] = gflops(res["gemm_bf16_ms"])
        res["vision_fraction_of_limit_bf16"] = (res["vision_gflop"] / (res["vision_bf16_ms"] * 1e-3)
                                                / res["gemm_bf16_gflops"])
        res["bf16_over_fp32"] = res["auto_ms"] / res["fp32_ms"]


def bf16_agreement(model: CLIPU2Net, image: np.ndarray) -> dict[str, float | str | None]:
    """fp32 vs bf16 masks: of the built-in model where installed, else of the random one (bf16 runs only)."""
    fp32 = SegmentationPredictor(copy.deepcopy(model), dtype=None)
    bf16 = SegmentationPredictor(copy.deepcopy(model), dtype=torch.bfloat16)
    p32, p16 = fp32.predict(image, PROMPTS), bf16.predict(image, PROMPTS)
    out: dict[str, float | str | None] = {"bf16_max_abs_diff": float(np.abs(p32 - p16).max())}
    # A random model marks almost nothing above 0.5 and what it marks sits at the threshold, so the IoU at
    # 0.5 is unstable; the IoU at each fp32 map's median is the balanced version of the same check.
    out["random_iou_median"] = min(iou(a > np.median(a), b > np.median(a)) for a, b in zip(p32, p16))
    out["bf16_mask_iou"], out["bf16_mask_iou_source"] = (min(iou(a > 0.5, b > 0.5) for a, b in zip(p32, p16)),
                                                         "random ViT-B/16, threshold 0.5")
    builtin = builtin_iou()
    if builtin is not None:
        out["bf16_mask_iou"], out["bf16_mask_iou_source"] = builtin, "built-in model, threshold 0.5"
    return out


def report(res: dict[str, float | int | str | None]) -> None:
    """The human-readable summary of `res`."""
    p = res["auto_precision"]
    print(f"CLIPU2Net @ {res['image_size']} px, {res['trainable_params']:,} trainable params, "
          f"{res['threads']} threads, "
          f"median of {res['repeats']}; precision auto = {p} (native bf16: {res['native_bf16']}); "
          f"load avg {res['load_avg_1min']}")
    print(f"  vision encoder fp32       {res['vision_fp32_ms']:8.1f} ms  ({res['vision_gflop']:.1f} GFLOP, "
          f"{res['vision_gflops_fp32']:.1f} GFLOP/s = {100 * res['vision_fraction_of_limit']:.0f}% of the "
          f"machine's fp32 GEMM rate {res['gemm_fp32_gflops']:.1f} GFLOP/s)")
    if p == "bf16":
        print(f"  bf16 GEMM rate            {res['gemm_bf16_gflops']:8.1f} GFLOP/s; vision encoder bf16 "
              f"{res['vision_bf16_ms']:.1f} ms ({100 * res['vision_fraction_of_limit_bf16']:.0f}% of it)")
    print(f"  fusion + decoder ({p})    {res['decoder_ms']:8.1f} ms  (K=4 prompts: {res['decoder_k4_ms']:.1f} ms)")
    print(f"  end to end fp32           {res['fp32_ms']:8.1f} ms  "
          f"(CLIPSeg peer @ 352 fp32 {res['clipseg_fp32_ms']:.1f} ms: "
          f"{res['fp32_over_clipseg_fp32']:.2f}x; target <= 1.0)")
    print(f"  end to end {p} (auto)     {res['auto_ms']:8.1f} ms  (CLIPSeg peer {p} {res['clipseg_auto_ms']:.1f} ms: "
          f"{res['auto_over_clipseg_auto']:.2f}x)")
    if p == "bf16":
        print(f"  bf16 / fp32               {res['bf16_over_fp32']:8.2f}x; "
              f"bf16 vs fp32 mask IoU {res['bf16_mask_iou']:.3f} "
              f"(target >= 0.95; {res['bf16_mask_iou_source']})")
    print(f"  K=1 / 2 / 4 prompts {p}   {res['k1_ms']:.1f} / {res['k2_ms']:.1f} / {res['k4_ms']:.1f} ms "
          f"({res['k4_over_k1']:.2f}x; target <= 1.6; {res['extra_prompt_ms']:.1f} ms per extra prompt)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch default)")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                        help="auto (default): bf16 only where the CPU multiplies bf16 in hardware")
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    precision = resolve_precision(args.precision)

    with tempfile.TemporaryDirectory() as tmp:
        tokenizer = build_clip_tokenizer(PROMPTS * 4, tmp, vocab_size=1024)
    cfg = CLIPU2NetConfig(clip_config=copy.deepcopy(VIT_B16_CLIP_CONFIG))
    model = CLIPU2Net(cfg, tokenizer=tokenizer).eval()
    image = test_image(cfg.image_size)
    px = SegmentationPredictor(model, dtype=None).preprocess(image)
    res: dict[str, float | int | str | None] = {
        "auto_precision": precision, "requested_precision": args.precision, "native_bf16": bf16_is_fast("cpu"),
        "vision_gflop": count_gflop(lambda: model.encode_image(px)),
    }
    if not sdpa_is_counted():
        res["vision_gflop"] += attention_gflop(VIT_B16_CLIP_CONFIG["vision_config"], cfg.image_size)
    if precision == "bf16":
        res.update(bf16_agreement(model, image))
    res.update(interleaved(timed_calls(model, image, precision), args.repeats))
    derived(res, precision)
    res.update({"clipseg_precision": precision, "trainable_params": model.parameter_summary()["trainable_params"],
                "image_size": cfg.image_size, "threads": torch.get_num_threads(), "repeats": args.repeats,
                "load_avg_1min": round(os.getloadavg()[0], 2)})
    if args.json:
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in res.items()}))
    else:
        report(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
