"""Raw model outputs for checking against other code: the five logit maps under the authors' key names."""

from __future__ import annotations

import os
from pathlib import Path

import torch

# outputs.i of the authors' fixtures: [S4, S3, S2, S1, S_fuse]; our logits channels are [S_fuse, S1, S2, S3, S4].
RAW_ORDER: tuple[int, ...] = (4, 3, 2, 1, 0)


def raw_outputs(logits: torch.Tensor) -> dict[str, torch.Tensor]:
    """(K, 5, S, S) logits [S_fuse, S1..S4] -> {"outputs.0": S4, ..., "outputs.4": S_fuse}, each (K, 1, S, S)
    float32."""
    if logits.ndim != 4 or logits.shape[1] != 5:
        raise ValueError(f"logits must be (K, 5, S, S), got {tuple(logits.shape)}")
    return {f"outputs.{i}": logits[:, c:c + 1].float().contiguous().cpu() for i, c in enumerate(RAW_ORDER)}


def save_raw_outputs(path: str | os.PathLike[str], logits: torch.Tensor, prompts: list[str]) -> Path:
    """Write raw_outputs(logits) as safetensors atomically (the prompts go into the metadata)."""
    import json

    from safetensors.torch import save_file

    from langservo.atomic import write_atomic_with

    tensors = raw_outputs(logits)
    meta = {"prompts": json.dumps(prompts), "order": "S4,S3,S2,S1,S_fuse"}
    return write_atomic_with(path, lambda tmp: save_file(tensors, tmp, metadata=meta))
