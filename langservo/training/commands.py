"""``langservo train --config FILE``: train (or resume) CLIPU2Net; optionally export the finished model."""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train CLIPU2Net from a YAML/JSON config (resumes from the newest checkpoint)",
        description="AdamW + cosine schedule, gradient accumulation to the configured batch, bf16 autocast on "
                    "CPU / AMP on GPU, atomic checkpoints with exact resume, TensorBoard logs. For several "
                    "processes: torchrun --nproc_per_node N -m langservo.cli train --config FILE.")
    p.add_argument("--config", required=True, help="training config (.yaml/.yml or .json)")
    p.add_argument("--out-dir", default=None, help="override out_dir (checkpoints, logs)")
    p.add_argument("--max-steps", type=int, default=None, help="override max_steps")
    p.add_argument("--max-minutes", type=float, default=None, help="stop (and checkpoint) after this wall time")
    p.add_argument("--export-dir", default=None, help="override export_dir (model folder written at the end)")
    p.add_argument("--export", action="store_true",
                   help="export even if the run stopped before max_steps (e.g. on the time limit)")
    p.add_argument("--export-only", action="store_true",
                   help="do not train: export the newest checkpoint of out_dir (e.g. a snapshot of a run in progress)")
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    p.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from langservo.training.config import load_train_config
    from langservo.training.export import export_model
    from langservo.training.loop import resolve_precision, train

    overrides = {k: v for k, v in (("out_dir", args.out_dir), ("max_steps", args.max_steps),
                                   ("max_minutes", args.max_minutes), ("export_dir", args.export_dir)) if v is not None}
    if args.no_progress:
        overrides["progress"] = False
    try:
        config = load_train_config(args.config, overrides)
    except (FileNotFoundError, ValueError, TypeError) as exc:
        print(f"train: bad config: {exc}", file=sys.stderr)
        return 2
    extra = suite_prompts() if config.data.name == "sim" else []
    if args.export_only:
        return _export_only(config)
    try:
        result = train(config, device=args.device, extra_corpus=extra)
    except (FileNotFoundError, ValueError) as exc:
        print(f"train: {exc}", file=sys.stderr)
        return 2
    if int(os.environ.get("RANK", "0")) != 0:
        return 0
    print(json.dumps({"step": result.step, "elapsed_s": round(result.elapsed_s, 1), "checkpoint": result.checkpoint,
                      "stopped_early": result.stopped_early}), flush=True)
    if config.export_dir and (not result.stopped_early or args.export or config.export_on_stop):
        losses = [loss for _, loss in result.losses[-20:]]
        device = result.model.device
        info = {
            "step": result.step,
            "samples_seen": result.samples_seen,
            "elapsed_s": round(result.elapsed_s, 1),
            "images_per_s": round(result.samples_seen / max(result.elapsed_s, 1e-9), 2),
            "final_loss": sum(losses) / len(losses) if losses else None,
            "precision": resolve_precision(config.precision, device),
            "device": device.type,
            "hardware": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "stopped_early": result.stopped_early,
        }
        metrics = export_model(result.model, config, config.export_dir, info, progress=config.progress)
        shown = {k: v for k, v in metrics.items() if k.startswith("test_")}
        print(json.dumps({"exported": config.export_dir, **shown}), flush=True)
    return 0


def _export_only(config) -> int:
    """Export the newest checkpoint without training (it is copied first: the run may prune it meanwhile)."""
    import shutil
    import tempfile
    from pathlib import Path

    import safetensors.torch
    import torch

    from langservo.training import checkpoint as ckpt
    from langservo.training.export import export_model
    from langservo.training.loop import resolve_precision
    from langservo.training.model_factory import build_model

    if not config.export_dir:
        print("train: --export-only needs export_dir (config or --export-dir)", file=sys.stderr)
        return 2
    folder = ckpt.latest_checkpoint(config.out_dir)
    if folder is None:
        print(f"train: no checkpoint in {config.out_dir}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / folder.name
        shutil.copytree(folder, copy)
        state = json.loads((copy / "state.json").read_text())
        model = build_model(config.model, None, config.out_dir)  # the run's tokenizer
        safetensors.torch.load_model(model, str(copy / "model.safetensors"))
    info = {"step": state["step"], "samples_seen": state["samples_seen"], "elapsed_s": round(state["elapsed_s"], 1),
            "images_per_s": round(state["samples_seen"] / max(state["elapsed_s"], 1e-9), 2), "final_loss": None,
            "precision": resolve_precision(config.precision, torch.device("cpu")), "device": "cpu",
            "hardware": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
            "stopped_early": state["step"] < config.max_steps, "snapshot_of": str(folder)}
    metrics = export_model(model, config, config.export_dir, info, progress=config.progress)
    print(json.dumps({"exported": config.export_dir, "step": state["step"],
                      **{k: v for k, v in metrics.items() if k.startswith("test_")}}), flush=True)
    return 0


def suite_prompts() -> list[str]:
    """The task table's prompts (so a from-scratch tokenizer covers every phrase the suite will use)."""
    from langservo.tasktable import load_tasks

    out: list[str] = []
    for t in load_tasks():
        out += [p for p in (t.prompt_target, t.prompt_carried, t.task_text) if p]
    return out
