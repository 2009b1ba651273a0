"""Finding a CLIPU2Net checkpoint: the built-in model shipped in the package, or a folder."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from langservo.weights.registry import MODELS

from .config import CONFIG_NAME
from .model import CLIPU2Net

BUILTIN_DIR = Path(__file__).resolve().parent / "builtin"
NAMED_MODELS: tuple[str, ...] = tuple(MODELS)  # --model NAME: e.g. "paper", the authors' released CLIPU2Net


class BuiltinModelMissingError(FileNotFoundError):
    """The package's built-in CLIPU2Net has not been trained / installed."""


def builtin_model_dir() -> Path:
    """Folder of the built-in model (written by the training step)."""
    return BUILTIN_DIR


def load_model(path: str | os.PathLike[str] | None = None, device: str | torch.device = "cpu",
               backbone: str | None = None, clip: str | os.PathLike[str] | None = None) -> CLIPU2Net:
    """Load a CLIPU2Net in eval mode: ``path`` (a save_pretrained folder) or, for None, the built-in model.

    ``path`` may also name a released model ("paper": the authors' CLIPU2Net from the weights cache) or be
    a folder holding the authors' architecture (``clip``: its CLIP weights when the folder has none).
    """
    from .authors_io import is_authors_folder, load_authors_folder, load_named_model

    if path is not None and str(path) in NAMED_MODELS:
        return load_named_model(str(path), device=device).eval()
    if path is not None and is_authors_folder(path):
        return load_authors_folder(path, clip=clip, device=device).eval()
    if path is None:
        if not (BUILTIN_DIR / CONFIG_NAME).is_file():
            raise BuiltinModelMissingError(
                f"the built-in CLIPU2Net model has not been trained/installed: {BUILTIN_DIR} holds no "
                f"{CONFIG_NAME}. Train it (see README: `langservo train`), or pass a checkpoint folder "
                "(--model DIR / load_model(DIR))."
            )
        path = BUILTIN_DIR
    return CLIPU2Net.from_pretrained(path, backbone=backbone).to(device).eval()
