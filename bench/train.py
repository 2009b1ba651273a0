"""Training throughput (images/s) of CLIPU2Net on this machine: the paper's default architecture (ViT-B/16
backbone, random weights, frozen, 336 px) and the built-in compact model (configs/builtin.yaml), each in fp32
and under bf16 autocast, in one run. One step = forward + loss + backward + AdamW update (the training loop's
own step: SDPA math kernel on CPU, focal + Dice over the five outputs). The built-in model is also timed
with several prompts per image (``prompts_per_image`` of the training config: the image is encoded once
for all its tasks); its figure counts (image, phrase) tasks per second.

    python bench/train.py [--json] [--steps 2] [--threads 1] [--prompts-per-image 4]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig
from langservo.training.config import load_train_config
from langservo.hardware import cpu_has_native_bf16
from langservo.training.loop import ReferringForward, attention_context, autocast_context, resolve_precision
from langservo.training.loss import clipu2net_loss

ROOT = Path(__file__).resolve().parent.parent


def builtin_config() -> CLIPU2NetConfig:
    spec = load_train_config(ROOT / "configs" / "builtin.yaml").model
    return CLIPU2NetConfig.compact(vocab_size=spec.tokenizer_vocab_size, **(spec.compact or {}))


def images_per_s(cfg: CLIPU2NetConfig, batch: int, precision: str, steps: int, prompts_per_image: int = 1) -> float:
    """Training tasks per second: ``batch`` images, each with ``prompts_per_image`` phrases."""
    torch.manual_seed(0)
    model = CLIPU2Net.random_init(cfg).train()
    fwd = ReferringForward(model)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
    s = cfg.image_size
    tasks = batch * prompts_per_image
    x = torch.randn(batch, 3, s, s)
    index = torch.arange(batch).repeat_interleave(prompts_per_image) if prompts_per_image > 1 else None
    ids = torch.randint(0, 400, (tasks, 8))
    ids[:, -1] = model.backbone.clip.config.text_config.eos_token_id
    att = torch.ones_like(ids)
    y = (torch.rand(tasks, 1, s, s) > 0.7).float()
    dev = torch.device("cpu")

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        with attention_context("auto", dev), autocast_context(precision, dev):
            logits = fwd(x, ids, att, index)
        clipu2net_loss(logits, y).total.backward()
        opt.step()

    step()  # warm-up (allocations, oneDNN kernel selection)
    t = time.perf_counter()
    for _ in range(steps):
        step()
    return tasks * steps / (time.perf_counter() - t)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--steps", type=int, default=2, help="timed steps per setting (after one warm-up)")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    ap.add_argument("--prompts-per-image", type=int, default=4,
                    help="prompts per image for the built-in model's shared-image figure")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    settings = {"default": (CLIPU2NetConfig.random_vit_b16(), 2), "builtin": (builtin_config(), 16)}
    out: dict[str, float | int | str] = {"threads": args.threads, "steps": args.steps,
                                         "cpu_native_bf16": cpu_has_native_bf16(),
                                         "auto_precision": resolve_precision("auto", torch.device("cpu"))}
    for name, (cfg, batch) in settings.items():
        for precision in ("fp32", "bf16"):
            out[f"{name}_{precision}_img_s"] = round(images_per_s(cfg, batch, precision, args.steps), 3)
        out[f"{name}_batch"] = batch
        out[f"{name}_image_size"] = cfg.image_size
        out[f"{name}_bf16_speedup"] = round(out[f"{name}_bf16_img_s"] / out[f"{name}_fp32_img_s"], 3)
    p = args.prompts_per_image
    cfg, batch = settings["builtin"]
    out["builtin_prompts_per_image"] = p
    prec = str(out["auto_precision"])  # the precision training would use here
    out["builtin_shared_tasks_s"] = round(images_per_s(cfg, batch // p or 1, prec, args.steps, p), 3)
    out["builtin_shared_speedup"] = round(out["builtin_shared_tasks_s"] / out[f"builtin_{prec}_img_s"], 3)
    if args.json:
        print(json.dumps(out))
    else:
        for name in settings:
            print(f"{name:8s} {out[f'{name}_image_size']} px, batch {out[f'{name}_batch']}: "
                  f"fp32 {out[f'{name}_fp32_img_s']:.2f} img/s, bf16 {out[f'{name}_bf16_img_s']:.2f} img/s "
                  f"(x{out[f'{name}_bf16_speedup']:.2f})")
        print(f"builtin, {p} prompts per image, {prec}: {out['builtin_shared_tasks_s']:.2f} tasks/s "
              f"(x{out['builtin_shared_speedup']:.2f} one image per task)")
        print(f"({args.threads} thread(s), {args.steps} timed steps each; a CPU shared with other jobs varies a lot)")
        print(f"native bf16 on this CPU: {out['cpu_native_bf16']}; precision 'auto' trains in {out['auto_precision']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
