"""The training loop: AdamW + cosine schedule, gradient accumulation, mixed precision, DDP, checkpoints.

Run it through ``langservo train --config FILE`` (one process) or
``torchrun --nproc_per_node N -m langservo.cli train --config FILE`` (DDP; gloo on CPU, nccl on GPU).
Re-running the same command resumes from the newest checkpoint in ``out_dir`` exactly (model, optimizer,
scheduler, step, RNG and data position).
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from langservo.data.base import ReferringDataset
from langservo.data.registry import build_dataset
from langservo.data.transforms import ReferringTransform, TransformConfig, collate, collate_groups
from langservo.hardware import bf16_is_fast
from langservo.training import checkpoint as ckpt
from langservo.training.config import TrainConfig
from langservo.training.distributed import DistContext, all_reduce_mean, barrier, init_distributed, shutdown
from langservo.training.loss import clipu2net_loss
from langservo.training.model_factory import build_model
from langservo.training.stream import GroupedTrainingView, SampleStream, TrainingView


class ReferringForward(nn.Module):
    """One module whose forward is the whole training computation, so DDP sees every parameter use:
    (pixel_values (B,3,S,S), input_ids (K,T), attention_mask (K,T), image_index (K,) or None)
    -> logits (K,5,S,S); without image_index K == B (task k on image k)."""

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor, input_ids: torch.Tensor, attention_mask: torch.Tensor,
                image_index: torch.Tensor | None = None) -> torch.Tensor:
        text = self.model.encode_text(input_ids, attention_mask)
        return self.model(pixel_values, text, image_index).logits


def cosine_lambda(max_steps: int, warmup: int, min_ratio: float):
    """LR multiplier: linear warm-up over ``warmup`` steps, then cosine annealing to ``min_ratio``."""

    def f(step: int) -> float:
        if warmup > 0 and step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, max_steps - warmup))
        return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))

    return f


def resolve_precision(precision: str, device: torch.device, capabilities: Mapping[str, Any] | None = None) -> str:
    """'auto' -> bf16 on a CPU with native bf16 (see `cpu_has_native_bf16`), else fp32; on CUDA bf16 when
    supported, else fp16. Other values are returned as given."""
    if precision != "auto":
        return precision
    if bf16_is_fast(device, capabilities):
        return "bf16"
    return "fp16" if device.type == "cuda" else "fp32"


def attention_context(choice: str, device: torch.device):
    """The SDPA backend for the training forward (see TrainConfig.attention)."""
    if choice == "math" or (choice == "auto" and device.type == "cpu"):
        from torch.nn.attention import SDPBackend, sdpa_kernel

        return sdpa_kernel([SDPBackend.MATH])
    return contextlib.nullcontext()


def autocast_context(precision: str, device: torch.device):
    if precision == "fp32":
        return contextlib.nullcontext()
    dtype = torch.bfloat16 if precision == "bf16" else torch.float16
    return torch.autocast(device_type=device.type, dtype=dtype)


@dataclass
class TrainResult:
    """What a run did: final step, wall time, the loss history [(step, loss)], where it wrote things."""

    step: int
    elapsed_s: float
    losses: list[tuple[int, float]] = field(default_factory=list)
    images_per_s: float = 0.0  # (image, phrase) tasks per second
    checkpoint: str | None = None
    samples_seen: int = 0  # (image, phrase) tasks trained on, over all ranks and resumed runs
    stopped_early: bool = False
    model: Any = None


def dataset_corpus(dataset: ReferringDataset) -> list[str]:
    """Phrases a from-scratch tokenizer is trained on."""
    return list(dataset.vocabulary())


def train(config: TrainConfig, device: str | None = None, extra_corpus: list[str] | None = None) -> TrainResult:
    """Train (or resume) according to ``config``. Returns on every rank; rank 0 writes files."""
    ctx = init_distributed(device)
    try:
        return _train(config, ctx, extra_corpus or [])
    finally:
        shutdown(ctx)


def _train(config: TrainConfig, ctx: DistContext, extra_corpus: list[str]) -> TrainResult:
    if config.torch_threads:
        torch.set_num_threads(config.torch_threads)
    out_dir = Path(config.out_dir)
    if ctx.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    barrier(ctx)
    torch.manual_seed(config.seed)  # same initial weights on every rank (DDP also broadcasts them)

    config.model.check_pretrained()  # before the data are read
    dataset = build_dataset(config.data)
    corpus = dataset_corpus(dataset) + list(extra_corpus)
    if ctx.is_main or not config.model.build_tokenizer:
        model = build_model(config.model, corpus, out_dir)
    barrier(ctx)
    if not ctx.is_main and config.model.build_tokenizer:
        model = build_model(config.model, corpus, out_dir)  # reads the tokenizer rank 0 wrote
    model.to(ctx.device)
    model.train()
    mcfg = model.config
    transform = ReferringTransform(TransformConfig(image_size=mcfg.image_size, flip_prob=config.flip_prob,
                                                   jitter=config.jitter, mean=mcfg.image_mean, std=mcfg.image_std))
    forward = ReferringForward(model)
    if ctx.enabled:
        forward = nn.parallel.DistributedDataParallel(
            forward, device_ids=[ctx.device.index] if ctx.device.type == "cuda" else None,
            find_unused_parameters=True)  # CLIP's logit_scale and unused heads get no gradient

    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=config.lr, betas=config.betas, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, cosine_lambda(config.max_steps, config.warmup_steps, config.min_lr_ratio))
    precision = resolve_precision(config.precision, ctx.device)
    scaler = torch.amp.GradScaler("cuda", enabled=(precision == "fp16" and ctx.device.type == "cuda"))

    step, elapsed_before, samples_before = 0, 0.0, 0
    resume_from = ckpt.latest_checkpoint(out_dir)
    if resume_from is not None:
        state, opt_state = ckpt.load_checkpoint(resume_from, model, ctx.rank, ctx.device)
        optimizer.load_state_dict(opt_state["optimizer"])
        scheduler.load_state_dict(opt_state["scheduler"])
        if opt_state.get("scaler"):
            scaler.load_state_dict(opt_state["scaler"])
        step, elapsed_before, samples_before = state.step, state.elapsed_s, state.samples_seen
        if ctx.is_main:
            print(f"resuming from {resume_from} (step {step})", flush=True)
    if ctx.is_main:
        (out_dir / "train_config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")

    accum = config.accumulation(ctx.world_size)
    micro = config.batch_size // ctx.world_size // accum
    if config.prompts_per_image > 1:
        view: Dataset = GroupedTrainingView(dataset, dataset.image_groups(), transform, config.seed,
                                            config.prompts_per_image)
        collate_fn = collate_groups
    else:
        view, collate_fn = TrainingView(dataset, transform, config.seed), collate
    # The stream runs over the view's entries (tasks, or images with their tasks); after s steps its
    # position is s * batch_size either way.
    stream = SampleStream(len(view), micro, config.seed, start=step * config.batch_size,
                          rank=ctx.rank, world_size=ctx.world_size)
    loader = DataLoader(view, batch_sampler=stream, collate_fn=collate_fn, num_workers=config.num_workers,
                        persistent_workers=config.num_workers > 0)
    batches = iter(loader)

    writer = None
    if ctx.is_main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out_dir / "tb"), purge_step=step if step else None)
    bar = None
    if ctx.is_main and config.progress:
        from tqdm import tqdm

        bar = tqdm(total=config.max_steps, initial=step, desc="train", unit="step", dynamic_ncols=True)

    def save(at_step: int, elapsed: float) -> str:
        if ctx.is_main:
            ckpt.begin_checkpoint(out_dir, at_step)
        barrier(ctx)
        ckpt.write_rng(ckpt.tmp_folder(out_dir, at_step), ctx.rank)
        barrier(ctx)
        path = ""
        if ctx.is_main:
            opt_state = {"optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
                         "scaler": scaler.state_dict() if scaler.is_enabled() else {}}
            path = str(ckpt.finish_checkpoint(out_dir, ckpt.tmp_folder(out_dir, at_step), model, opt_state,
                                              ckpt.TrainingState(at_step, result.samples_seen, elapsed,
                                                                 config.to_dict()), config.keep_checkpoints))
        barrier(ctx)
        return path

    result = TrainResult(step=step, elapsed_s=elapsed_before, samples_seen=samples_before)
    start = time.time()
    window_t, window_n = time.time(), 0
    last_saved = step if resume_from is not None else -1
    while step < config.max_steps:
        optimizer.zero_grad(set_to_none=True)
        loss_sum, tasks = 0.0, 0
        for k in range(accum):
            batch = next(batches)
            tok = model.tokenize(batch["phrase"])
            pixel = batch["pixel_values"].to(ctx.device, non_blocking=True)
            target = batch["mask"].to(ctx.device, non_blocking=True)
            index = batch.get("image_index")
            if index is not None:
                index = index.to(ctx.device, non_blocking=True)
            sync = ctx.enabled and k < accum - 1
            with (forward.no_sync() if sync else contextlib.nullcontext()):
                with attention_context(config.attention, ctx.device), autocast_context(precision, ctx.device):
                    logits = forward(pixel, tok["input_ids"], tok["attention_mask"], index)
                loss = clipu2net_loss(logits, target, config.loss).total / accum
                scaler.scale(loss).backward()
            loss_sum += float(loss.detach())
            tasks += target.shape[0]
        if config.grad_clip:
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(params, config.grad_clip)
        scaler.step(optimizer)
        scaler.update()
        scheduler.step()
        step += 1
        loss_mean = all_reduce_mean(loss_sum, ctx)
        step_tasks = int(round(all_reduce_mean(float(tasks), ctx) * ctx.world_size))  # over all ranks
        result.samples_seen += step_tasks
        window_n += step_tasks
        elapsed = elapsed_before + time.time() - start
        if ctx.is_main:
            result.losses.append((step, loss_mean))
            now = time.time()
            ips = window_n / max(1e-9, now - window_t)
            if writer is not None:
                writer.add_scalar("loss/train", loss_mean, step)
                writer.add_scalar("lr", scheduler.get_last_lr()[0], step)
                writer.add_scalar("throughput/img_per_s", ips, step)
            if bar is not None:
                bar.set_postfix(loss=f"{loss_mean:.4f}", img_s=f"{ips:.1f}")
                bar.update(1)
            if step % config.log_every == 0 or step == config.max_steps:
                print(json.dumps({"step": step, "loss": round(loss_mean, 5), "lr": scheduler.get_last_lr()[0],
                                  "img_per_s": round(ips, 2), "elapsed_s": round(elapsed, 1)}), flush=True)
                result.images_per_s = ips
                window_t, window_n = now, 0
        out_of_time = config.max_minutes is not None and elapsed > 60 * config.max_minutes
        if ctx.enabled:  # every rank must agree to stop
            out_of_time = all_reduce_mean(float(out_of_time), ctx) > 0
        if step % config.checkpoint_every == 0 or step == config.max_steps or out_of_time:
            result.checkpoint = save(step, elapsed)
            last_saved = step
        if out_of_time and step < config.max_steps:
            result.stopped_early = True
            if ctx.is_main:
                print(f"stopped at step {step}: time limit of {config.max_minutes} min reached; "
                      "run the same command again to resume", flush=True)
            break
    if last_saved != step:
        result.checkpoint = save(step, elapsed_before + time.time() - start)
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    result.step = step
    result.elapsed_s = elapsed_before + time.time() - start
    result.model = model
    return result
