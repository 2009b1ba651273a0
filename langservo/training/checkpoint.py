"""Atomic training checkpoints with everything an exact resume needs.

A checkpoint is a folder ``OUT/checkpoints/step-NNNNNNN/``:

    model.safetensors   every model tensor (trainable or not; safetensors, no pickle)
    optim.pt            optimizer, scheduler and grad-scaler state (tensors and plain containers only:
                        read back with ``torch.load(weights_only=True)``, which unpickles nothing else)
    rng-rank{r}.pt      each process's torch (and CUDA) RNG state
    state.json          step, samples seen, elapsed seconds, the training config

It is written to a hidden temporary folder and renamed into place; ``OUT/checkpoints/latest`` (a text file
holding the folder name) is replaced last, so an interrupted write never leaves a half checkpoint behind.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

LATEST = "latest"


@dataclass
class TrainingState:
    step: int
    samples_seen: int
    elapsed_s: float
    config: dict[str, Any]


def checkpoint_root(out_dir: str | Path) -> Path:
    return Path(out_dir) / "checkpoints"


def _name(step: int) -> str:
    return f"step-{step:07d}"


def begin_checkpoint(out_dir: str | Path, step: int) -> Path:
    """Create (afresh) the temporary folder of checkpoint ``step`` (main process)."""
    tmp = checkpoint_root(out_dir) / f".tmp-{_name(step)}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    return tmp


def tmp_folder(out_dir: str | Path, step: int) -> Path:
    return checkpoint_root(out_dir) / f".tmp-{_name(step)}"


def write_rng(folder: Path, rank: int) -> None:
    """Each process writes its own RNG state into the temporary folder."""
    state = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state()
    torch.save(state, folder / f"rng-rank{rank}.pt")


def finish_checkpoint(out_dir: str | Path, folder: Path, model: torch.nn.Module, optim_state: dict[str, Any],
                      state: TrainingState, keep: int) -> Path:
    """Write the model, optimizer and state, rename into place, update ``latest``, prune old ones."""
    safetensors.torch.save_model(model, str(folder / "model.safetensors"))
    torch.save(optim_state, folder / "optim.pt")
    (folder / "state.json").write_text(json.dumps(
        {"step": state.step, "samples_seen": state.samples_seen, "elapsed_s": state.elapsed_s,
         "config": state.config}, indent=2) + "\n")
    root = checkpoint_root(out_dir)
    final = root / _name(state.step)
    if final.exists():
        shutil.rmtree(final)
    os.replace(folder, final)
    latest_tmp = root / f".{LATEST}.tmp"
    latest_tmp.write_text(final.name + "\n")
    os.replace(latest_tmp, root / LATEST)
    done = sorted(p for p in root.glob("step-*") if p.is_dir())
    for old in done[:-keep] if keep > 0 else []:
        if old != final:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out_dir: str | Path) -> Path | None:
    """The folder ``latest`` points at, or None when the run has none yet."""
    root = checkpoint_root(out_dir)
    pointer = root / LATEST
    if not pointer.is_file():
        return None
    folder = root / pointer.read_text().strip()
    if not (folder / "state.json").is_file():
        raise FileNotFoundError(f"{pointer} names {folder}, which is not a complete checkpoint")
    return folder


def load_checkpoint(folder: Path, model: torch.nn.Module, rank: int, device: torch.device
                    ) -> tuple[TrainingState, dict[str, Any]]:
    """Restore model weights and this rank's RNG; return the state and the optimizer-side state dicts."""
    missing, unexpected = safetensors.torch.load_model(model, str(folder / "model.safetensors"), strict=True,
                                                       device=str(device))
    if missing or unexpected:
        raise ValueError(f"checkpoint {folder} does not match the model: missing {missing}, unexpected {unexpected}")
    optim_state = torch.load(folder / "optim.pt", map_location=device, weights_only=True)
    rng_file = folder / f"rng-rank{rank}.pt"
    if rng_file.is_file():
        rng = torch.load(rng_file, weights_only=True)
        torch.set_rng_state(rng["torch"])
        if "cuda" in rng and torch.cuda.is_available():
            torch.cuda.set_rng_state(rng["cuda"])
    data = json.loads((folder / "state.json").read_text())
    return TrainingState(data["step"], data["samples_seen"], data["elapsed_s"], data["config"]), optim_state
