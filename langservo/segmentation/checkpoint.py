"""Weights I/O for CLIPU2Net: which tensors are saved, and a strict, explained load."""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

BACKBONE_PREFIX = "backbone."


def head_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """State dict without the CLIP backbone (what a checkpoint referencing the backbone stores)."""
    return {k: v for k, v in model.state_dict().items() if not k.startswith(BACKBONE_PREFIX)}


def check_state_dict(expected: dict[str, torch.Tensor], loaded: dict[str, torch.Tensor]) -> list[str]:
    """Human-readable problems: shape mismatches, missing and unexpected names (empty when compatible)."""
    problems = [
        f"{k}: checkpoint {tuple(loaded[k].shape)} vs model {tuple(v.shape)}"
        for k, v in expected.items() if k in loaded and tuple(loaded[k].shape) != tuple(v.shape)
    ]
    missing = sorted(set(expected) - set(loaded))
    unexpected = sorted(set(loaded) - set(expected))
    if missing:
        problems.append(f"missing from checkpoint: {', '.join(missing[:20])}" + (" ..." if len(missing) > 20 else ""))
    if unexpected:
        problems.append(f"not in the model: {', '.join(unexpected[:20])}" + (" ..." if len(unexpected) > 20 else ""))
    return problems


def load_weights(model: nn.Module, path: Path, include_backbone: bool,
                 map_location: str | torch.device = "cpu") -> None:
    """Load safetensors weights into ``model``; refuse (ValueError naming the tensors) on any mismatch."""
    from safetensors.torch import load_file

    if not path.is_file():
        raise FileNotFoundError(f"no weights file {path}")
    try:
        loaded = load_file(str(path), device=str(map_location))
    except Exception as exc:  # SafetensorError and friends: a truncated, random or foreign file
        raise ValueError(f"cannot read weights file {path} ({type(exc).__name__}: {exc}): it is truncated or not "
                         "a safetensors file; copy or export the checkpoint again") from None
    bad = [k for k, t in loaded.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:  # NaN/inf weights load and run, and every saliency map comes out NaN
        raise ValueError(f"weights file {path} holds non-finite values (NaN or inf) in {len(bad)} tensor(s): "
                         f"{', '.join(bad[:5])}{' ...' if len(bad) > 5 else ''}; the checkpoint is damaged "
                         "(a diverged training run?): use an earlier checkpoint")
    expected = model.state_dict() if include_backbone else head_state_dict(model)
    # Non-persistent buffers are absent from state_dict already; nothing else is optional.
    problems = check_state_dict(expected, loaded)
    if problems:
        raise ValueError(
            f"checkpoint {path} does not match its config ({len(problems)} problem(s)):\n  " + "\n  ".join(problems)
        )
    model.load_state_dict(loaded, strict=include_backbone)
