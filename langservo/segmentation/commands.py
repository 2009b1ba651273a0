"""CLI: `langservo segment` (masks + overlay for prompts) and `langservo model-info` (size of a CLIPU2Net)."""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np  # imported inside the handlers: `langservo --help` stays light

# Overlay colours per prompt (RGB), cycled.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (255, 64, 64), (64, 160, 255), (64, 220, 96), (255, 200, 32), (200, 80, 255), (32, 220, 220),
)
USER_ERRORS = (FileNotFoundError, ValueError, OSError, TypeError)


def inference_precision(precision: str, device: str) -> str:
    """'auto' -> "bf16" where it is fast (a CUDA device with bf16, a CPU with native bf16), else "fp32"."""
    if precision != "auto":
        return precision
    from langservo.hardware import bf16_is_fast

    return "bf16" if bf16_is_fast(device) else "fp32"


def register(subparsers: argparse._SubParsersAction) -> None:
    seg = subparsers.add_parser("segment", help="segment an image for one or more referring prompts")
    seg.add_argument("image", help="image file (PNG/JPEG; grey and RGBA are converted)")
    seg.add_argument("--prompt", action="append", required=True, help="referring expression (repeatable)")
    seg.add_argument("--model", default=None, help="CLIPU2Net checkpoint folder, or 'paper' for the authors' released "
                                                   "model from the weights cache (default: the built-in model)")
    seg.add_argument("--checkpoint", default=None,
                     help="a CLIPU2Net checkpoint in the authors' format (.pt/.safetensors)")
    seg.add_argument("--clip", default=None,
                     help="CLIP weights for --checkpoint: OpenAI's ViT-B-16.pt, an OpenAI-format "
                          "state_dict, or a transformers CLIP folder / hub id")
    seg.add_argument("--raw-out", default=None, metavar="OUT.safetensors",
                     help="also write the five maps before the sigmoid at the model's input size (outputs.0..4 = "
                          "S4, S3, S2, S1, S_fuse), in fp32 unless --precision bf16")
    seg.add_argument("--backbone", default=None, help="CLIP id/folder overriding the checkpoint's backbone reference")
    seg.add_argument("--out", default=None, help="output folder (default: ./<image name>_segments)")
    seg.add_argument("--precision", choices=("auto", "bf16", "fp32"), default="auto",
                     help="bf16 autocast or fp32; auto (default): bf16 on a GPU that supports it or a CPU that "
                          "multiplies bf16 in hardware (AMX, AVX512-BF16), else fp32")
    seg.add_argument("--device", default="cpu")
    seg.set_defaults(func=run_segment)

    info = subparsers.add_parser("model-info", help="print a CLIPU2Net's trainable parameter count and size")
    info.add_argument("--model", default=None, help="checkpoint folder (default: the built-in model)")
    info.add_argument("--random-init", action="store_true",
                      help="the paper's architecture with a random ViT-B/16 (offline)")
    info.add_argument("--backbone", default=None, help="CLIP id/folder: build the paper's model on these weights")
    info.add_argument("--variant", default="full", help="architecture variant with --random-init/--backbone")
    info.add_argument("--config", choices=("authors",), default=None,
                      help="authors: the authors' released CLIPU2Net on ViT-B/16, built with random weights (offline)")
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=run_model_info)


def slug(text: str, limit: int = 40) -> str:
    """File-name-safe form of a prompt."""
    s = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    return (s or "prompt")[:limit]


def save_png_atomic(array: np.ndarray, path: Path) -> None:
    from PIL import Image

    from langservo.atomic import replace_into

    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        Image.fromarray(array).save(tmp, format="PNG")
        replace_into(tmp, path)  # the usual mode, not mkstemp's 0600
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def overlay(rgb: np.ndarray, maps: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    """(H,W,3) uint8 image and (K,H,W) saliency in [0,1] -> (H,W,3) uint8 with each map tinted in."""
    import numpy as np

    out = rgb.astype(np.float32)
    for k, s in enumerate(maps):
        colour = np.asarray(PALETTE[k % len(PALETTE)], dtype=np.float32)
        w = (alpha * s)[:, :, None]
        out = out * (1.0 - w) + colour * w
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def load_segmenter(model: str | None = None, device: str = "cpu", backbone: str | None = None,
                   precision: str = "auto"):  # noqa: ANN201 - a SegmentationPredictor (torch imported lazily)
    """A predictor for a model as `segment --model` names it (None: the built-in model; a folder; "paper"),
    at `precision`: what the web page segments with."""
    import torch

    from .loading import load_model
    from .predictor import SegmentationPredictor

    net = load_model(model, device=device, backbone=backbone)
    dtype = torch.bfloat16 if inference_precision(precision, device) == "bf16" else None
    return SegmentationPredictor(net, device=device, dtype=dtype)


def check_segment_inputs(args: argparse.Namespace) -> str | None:
    """What is wrong with `segment`'s arguments, checked before torch is imported (seconds): the image
    file, the prompts and the output folder. None when they look usable."""
    from langservo.imagefile import ImageFileError, check_image_header

    image = Path(args.image)
    if not image.is_file():
        return f"image file {str(image)!r} does not exist" + (" (it is a folder)" if image.is_dir() else "")
    try:
        check_image_header(image)
    except ImageFileError as exc:
        return str(exc)
    for i, p in enumerate(args.prompt):
        if not p.strip():
            return f"prompt {i} is empty or whitespace: give a referring expression such as 'the lemon'"
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        return f"--out {args.out} is a file, not a folder"
    return None


def check_device(device: str) -> str | None:
    """What is wrong with a torch device name on this machine (None when it can be used)."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, ValueError) as exc:
        return f"--device {device!r} is not a device name ({exc}); use cpu, cuda or cuda:N"
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            return f"--device {device}: this machine has no CUDA GPU that torch can use; use --device cpu"
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            return f"--device {device}: there are {torch.cuda.device_count()} CUDA device(s) (0-based)"
    elif dev.type not in ("cpu", "mps"):
        return f"--device {device}: only cpu and cuda are supported"
    return None


def run_segment(args: argparse.Namespace) -> int:
    problem = check_segment_inputs(args)  # before torch loads: a bad argument is reported at once
    if problem is None:
        problem = check_device(args.device)
    if problem is not None:
        print(f"langservo segment: error: {problem}", file=sys.stderr)
        return 2
    import numpy as np
    import torch

    from langservo.perception.base import check_prompts

    from .predictor import SegmentationPredictor, load_rgb
    from .raw import save_raw_outputs

    try:
        prompts = [p.strip() for p in check_prompts(args.prompt)]  # as the predictor reads them
        rgb = load_rgb(args.image)
        model = segment_model(args)
        precision = "fp32" if args.raw_out and args.precision == "auto" else args.precision
        dtype = torch.bfloat16 if inference_precision(precision, args.device) == "bf16" else None
        output = SegmentationPredictor(model, device=args.device, dtype=dtype).logits(rgb, prompts)
        maps = SegmentationPredictor.postprocess(output.fuse, rgb.shape[:2])
        if args.raw_out:
            print(save_raw_outputs(args.raw_out, output.logits, prompts))
    except USER_ERRORS as exc:
        print(f"langservo segment: error: {exc}", file=sys.stderr)
        return 2
    stem = Path(args.image).stem
    out = Path(args.out) if args.out else Path(f"{stem}_segments")
    out.mkdir(parents=True, exist_ok=True)
    for k, (prompt, s) in enumerate(zip(prompts, maps)):
        path = out / f"{stem}_mask{k}_{slug(prompt)}.png"
        save_png_atomic(np.clip(s * 255.0 + 0.5, 0, 255).astype(np.uint8), path)
        print(f"{path}  '{prompt}'  (mean saliency {float(s.mean()):.3f})")
    path = out / f"{stem}_overlay.png"
    save_png_atomic(overlay(rgb, maps), path)
    print(path)
    return 0


def segment_model(args: argparse.Namespace):
    """The model `segment` runs: --checkpoint (authors' format, CLIP from --clip or the file), else --model."""
    from .loading import load_model

    if args.checkpoint is not None:
        if args.model is not None:
            raise ValueError("give either --checkpoint (an authors' checkpoint file) or --model, not both")
        from .authors_io import load_authors_checkpoint

        return load_authors_checkpoint(args.checkpoint, args.clip, device=args.device)
    if args.clip is not None:
        from .authors_io import is_authors_folder

        if args.model is None or not is_authors_folder(args.model):
            raise ValueError("--clip gives the CLIP weights of --checkpoint FILE or of a model folder of the authors' "
                             "architecture; this model brings its own")
    return load_model(args.model, device=args.device, backbone=args.backbone, clip=args.clip)


def describe(args: argparse.Namespace) -> dict:
    """Build/load the model the options name and return its summary (plus 'path' for a folder)."""
    from .config import CLIPU2NetConfig
    from .loading import builtin_model_dir, load_model
    from .model import CLIPU2Net

    if args.config == "authors":  # the authors' released architecture on ViT-B/16, counted without weights
        import torch

        from .authors import AuthorsCLIPU2Net

        with torch.device("meta"):  # shapes only: no 150 M random CLIP values to draw
            return AuthorsCLIPU2Net().parameter_summary()
    if args.random_init:
        model = CLIPU2Net.random_init(CLIPU2NetConfig(variant=args.variant))
        return model.parameter_summary()
    if args.model is None and args.backbone is not None:
        model = CLIPU2Net(CLIPU2NetConfig(backbone=args.backbone, variant=args.variant))
        return model.parameter_summary()
    model = load_model(args.model, backbone=args.backbone)
    summary = model.parameter_summary()
    summary["path"] = str(Path(args.model).resolve() if args.model else builtin_model_dir())
    summary["builtin"] = args.model is None
    return summary


def run_model_info(args: argparse.Namespace) -> int:
    try:
        summary = describe(args)
    except USER_ERRORS as exc:
        print(f"langservo model-info: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print(f"CLIPU2Net ({summary['variant']}), backbone {summary['backbone']} "
              f"(weights: {summary['backbone_source']}), input {summary['image_size']} px")
        print(f"trainable parameters: {summary['trainable_params']:,} ({summary['trainable_mb']:.2f} MB fp32)")
        print(f"head (fusion + decoder): {summary['head_params']:,} ({summary['head_mb']:.2f} MB)")
        state = "frozen" if summary["backbone_frozen"] else "trainable"
        print(f"CLIP backbone: {summary['backbone_params']:,} ({state})")
        if "path" in summary:
            print(f"path: {summary['path']}")
    return 0
