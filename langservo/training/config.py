"""Training configuration: one dataclass tree, read from YAML or JSON.

Defaults reproduce the paper's recipe (AdamW, initial lr 5e-4 with cosine annealing, batch 64, all loss
weights 1, frozen CLIP). A config file only lists what differs, e.g.::

    data: {name: sim, root: data/sim, negative_prob: 0.2}
    model: {compact: {image_size: 160}}
    max_steps: 2000
    out_dir: runs/builtin
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from langservo.data.registry import DatasetSpec
from langservo.training.loss import LossConfig
from langservo.validation import check_fields, check_range

BUILTIN_MODEL = "builtin"  # model.pretrained value naming the package's built-in model


@dataclass
class ModelSpec:
    """Which model to train (exactly one of ``pretrained``, ``config``, ``compact``, or none: paper default).

    pretrained: a CLIPU2Net folder (from_pretrained) to fine-tune, or "builtin" (the package's built-in model).
    config: CLIPU2NetConfig fields.
    compact: keyword arguments of ``CLIPU2NetConfig.compact`` (small from-scratch CLIP).
    tokenizer: a tokenizer folder; None -> the config's; with ``build_tokenizer`` a new one is built.
    build_tokenizer: build a CLIP-format BPE tokenizer from the training phrases (from-scratch models).
    tokenizer_vocab_size: its vocabulary size.
    freeze_backbone: override the config's choice (None: keep it).
    """

    pretrained: str | None = None
    config: dict[str, Any] | None = None
    compact: dict[str, Any] | None = None
    tokenizer: str | None = None
    build_tokenizer: bool = False
    tokenizer_vocab_size: int = 1024
    freeze_backbone: bool | None = None

    def __post_init__(self) -> None:
        check_fields(self, "model")
        chosen = [k for k in ("pretrained", "config", "compact") if getattr(self, k) is not None]
        if len(chosen) > 1:
            raise ValueError(f"model: give only one of pretrained/config/compact, got {chosen}")
        check_range(self, "model", ("tokenizer_vocab_size", 1, None, True))
        from langservo.segmentation.config import CLIPU2NetConfig  # light: no torch

        try:  # the model's own fields, checked now rather than after the data is set up
            if self.config is not None:
                CLIPU2NetConfig.from_dict(self.config)
            if self.compact is not None:
                CLIPU2NetConfig.compact(**self.compact)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"model.{chosen[0]}: {exc}") from None
        if self.pretrained is not None and (not isinstance(self.pretrained, str) or not self.pretrained.strip()):
            raise ValueError(f"model.pretrained must be a model folder or {BUILTIN_MODEL!r}, got {self.pretrained!r}")

    def pretrained_folder(self) -> Path | None:
        """The folder ``pretrained`` names ("builtin": the package's model), or None."""
        if self.pretrained is None:
            return None
        if self.pretrained == BUILTIN_MODEL:
            from langservo.segmentation.loading import builtin_model_dir

            return builtin_model_dir()
        return Path(self.pretrained)

    def check_pretrained(self) -> None:
        """Raise FileNotFoundError, naming what to give instead, unless ``pretrained`` is a model folder
        (checked when training starts, not when a config is read: recipes name folders made by earlier stages)."""
        folder = self.pretrained_folder()
        if folder is not None and not (folder / "config.json").is_file():
            raise FileNotFoundError(
                f"model.pretrained: {folder} is not a model folder (no config.json); give a folder written by "
                f"`langservo train` (its export_dir) or save_pretrained, or {BUILTIN_MODEL!r} for the built-in model")


@dataclass
class EvalSpec:
    """Evaluation at the end of training (written to metrics.json). split None disables it."""

    split: str | None = "test"
    limit: int | None = None
    threshold: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self, "evaluation")
        check_range(self, "evaluation", ("limit", 1, None, True), ("threshold", 0, 1, False))


@dataclass
class TrainConfig:
    """Everything a training run needs. Steps count optimizer updates of ``batch_size`` samples.

    torch_threads: intra-op threads (1 is several times faster than 2 on a CPU shared with other jobs:
    threads stop waiting on each other). attention: scaled-dot-product backend for training; "auto" = the
    plain "math" kernel on CPU, whose backward pass is faster there than the flash kernel's for these
    small heads, and PyTorch's choice on GPU. notes: lines the exported model card repeats under
    "Training" (a run's history that the settings alone do not tell).

    prompts_per_image: 1 (the paper) = each batch entry is one (image, phrase) task and ``batch_size``
    counts tasks; P > 1 = each batch entry is one image with up to P of its tasks, sharing one image
    encoding, and ``batch_size`` / ``micro_batch_size`` count images (a step then trains on up to
    ``batch_size * P`` tasks for little more than the cost of ``batch_size``).
    """

    data: DatasetSpec = field(default_factory=lambda: DatasetSpec(name="phrasecut", negative_prob=0.2))
    model: ModelSpec = field(default_factory=ModelSpec)
    loss: LossConfig = field(default_factory=LossConfig)
    evaluation: EvalSpec = field(default_factory=EvalSpec)
    out_dir: str = "runs/clipu2net"
    export_dir: str | None = None
    max_steps: int = 20000
    batch_size: int = 64
    micro_batch_size: int = 16
    lr: float = 5e-4
    min_lr_ratio: float = 0.0
    warmup_steps: int = 0
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.999)
    grad_clip: float | None = 1.0
    precision: str = "auto"
    seed: int = 0
    num_workers: int = 0
    flip_prob: float = 0.5
    jitter: float = 0.2
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    log_every: int = 10
    max_minutes: float | None = None
    export_on_stop: bool = False
    torch_threads: int | None = None
    attention: str = "auto"
    progress: bool = True
    notes: list[str] = field(default_factory=list)  # free text for the model card (e.g. how the run went)
    # What the model is known to get wrong (found after training, e.g. by the suite): the card's "Known limits".
    known_limits: list[str] = field(default_factory=list)
    prompts_per_image: int = 1
    # The file this config was read from (set by load_train_config): the model card's "reproduce" line.
    recipe: str | None = None

    def __post_init__(self) -> None:
        check_fields(self, "training config")  # every field's type, before any data or model is set up
        check_range(self, "training config", ("lr", 0, None, False), ("checkpoint_every", 1, None, True),
                    ("keep_checkpoints", 1, None, True), ("log_every", 1, None, True), ("warmup_steps", 0, None, True),
                    ("weight_decay", 0, None, True), ("min_lr_ratio", 0, 1, True), ("grad_clip", 0, None, False),
                    ("flip_prob", 0, 1, True), ("jitter", 0, None, True), ("num_workers", 0, None, True),
                    ("max_minutes", 0, None, True), ("torch_threads", 1, None, True))
        if not all(0 <= b < 1 for b in self.betas):
            raise ValueError(f"training config: betas must be 2 numbers in [0, 1), got {list(self.betas)}")
        if self.precision not in ("auto", "fp32", "bf16", "fp16"):
            raise ValueError(f"precision must be auto, fp32, bf16 or fp16, got {self.precision!r}")
        if self.attention not in ("auto", "math", "default"):
            raise ValueError(f"attention must be auto, math or default, got {self.attention!r}")
        if self.batch_size < 1 or self.micro_batch_size < 1 or self.max_steps < 1:
            raise ValueError("batch_size, micro_batch_size and max_steps must be >= 1")
        if self.prompts_per_image < 1:
            raise ValueError("prompts_per_image must be >= 1 (1 = one task per batch entry), "
                             f"got {self.prompts_per_image}")
        self.betas = tuple(float(b) for b in self.betas)  # type: ignore[assignment]

    def accumulation(self, world_size: int) -> int:
        """Micro-batches per rank per step so that world_size * micro * accum == batch_size."""
        per_rank, rem = divmod(self.batch_size, world_size)
        if rem:
            raise ValueError(f"batch_size {self.batch_size} is not divisible by the {world_size} processes")
        micro = min(self.micro_batch_size, per_rank)
        accum, rem = divmod(per_rank, micro)
        if rem:
            raise ValueError(f"per-process batch {per_rank} is not a multiple of micro_batch_size {micro}")
        return accum

    # --- (de)serialisation ------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["data"] = self.data.to_dict()
        out["betas"] = list(self.betas)
        out["loss"]["weights"] = list(self.loss.weights)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        data = dict(data)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training config keys {unknown}; known: {sorted(known)}")
        if "data" in data:
            data["data"] = DatasetSpec.from_dict(data["data"])
        for key, typ in (("model", ModelSpec), ("loss", LossConfig), ("evaluation", EvalSpec)):
            if key in data:
                sub = dict(data[key] or {})
                fields = {f.name for f in dataclasses.fields(typ)}
                bad = sorted(set(sub) - fields)
                if bad:
                    raise ValueError(f"unknown {key} keys {bad}; known: {sorted(fields)}")
                data[key] = typ(**sub)
        return cls(**data)


def load_train_config(path: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read a YAML (.yaml/.yml) or JSON config; ``overrides`` (top-level keys) replace file values."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"training config {p} not found")
    text = p.read_text()
    try:
        data = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ValueError(f"cannot parse training config {p}: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"training config {p} must be a mapping of keys to values")
    data.update(overrides or {})
    data["recipe"] = str(path)  # the file read, whatever a copied config said
    return TrainConfig.from_dict(data)
