"""The paper's training loss: L = a_fuse l_fuse + sum_k a_side^k l_side^k, each l = focal + Dice.

All functions take logits (B, 5, S, S) ordered [fuse, S1, S2, S3, S4] (the model's output order) and
targets (B, 1, S, S) in [0, 1] (soft targets allowed: resized masks keep fractional edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

OUTPUT_NAMES: tuple[str, ...] = ("fuse", "side1", "side2", "side3", "side4")


def focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0) -> torch.Tensor:
    """Sigmoid focal loss (Lin et al.), mean over all pixels. ``alpha < 0`` disables class weighting."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    loss = ce * (1 - p_t) ** gamma
    if alpha >= 0:
        loss = (alpha * target + (1 - alpha) * (1 - target)) * loss
    return loss.mean()


def dice_loss(logits: torch.Tensor, target: torch.Tensor, smooth: float = 1.0) -> torch.Tensor:
    """1 - soft Dice per sample, averaged over the batch. ``smooth`` makes an empty target with an empty
    prediction cost ~0 (negatives) instead of 0/0."""
    p = torch.sigmoid(logits).flatten(1)
    t = target.flatten(1)
    inter = (p * t).sum(1)
    return (1 - (2 * inter + smooth) / (p.sum(1) + t.sum(1) + smooth)).mean()


@dataclass
class LossConfig:
    """Weights of the five outputs (paper: all 1) and the focal parameters."""

    weights: tuple[float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0)
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    focal_weight: float = 1.0
    dice_weight: float = 1.0

    def __post_init__(self) -> None:
        from langservo.validation import check_fields

        check_fields(self, "loss")
        self.weights = tuple(float(w) for w in self.weights)  # type: ignore[assignment]
        if len(self.weights) != len(OUTPUT_NAMES):
            raise ValueError(f"loss weights need {len(OUTPUT_NAMES)} values {OUTPUT_NAMES}, got {self.weights}")


@dataclass
class LossResult:
    total: torch.Tensor
    parts: dict[str, float] = field(default_factory=dict)


def clipu2net_loss(logits: torch.Tensor, target: torch.Tensor, config: LossConfig | None = None) -> LossResult:
    """Weighted sum over the five outputs of (focal + Dice). logits (B, 5, S, S), target (B, 1, S, S)."""
    cfg = config or LossConfig()
    if logits.ndim != 4 or logits.shape[1] != len(OUTPUT_NAMES):
        raise ValueError(f"logits must be (B, 5, S, S), got {tuple(logits.shape)}")
    if target.shape != (logits.shape[0], 1, *logits.shape[2:]):
        raise ValueError(f"target must be (B, 1, S, S) matching logits {tuple(logits.shape)}, "
                         f"got {tuple(target.shape)}")
    logits = logits.float()
    target = target.float()
    total = logits.new_zeros(())
    parts: dict[str, float] = {}
    for k, (name, w) in enumerate(zip(OUTPUT_NAMES, cfg.weights)):
        if w == 0:
            continue
        lk = logits[:, k:k + 1]
        term = cfg.focal_weight * focal_loss(lk, target, cfg.focal_alpha, cfg.focal_gamma) \
            + cfg.dice_weight * dice_loss(lk, target)
        total = total + w * term
        parts[name] = float(term.detach())
    return LossResult(total=total, parts=parts)
