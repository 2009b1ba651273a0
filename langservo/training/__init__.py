"""langservo.training: the paper's loss, the training loop (AdamW, cosine, AMP, DDP, exact resume), export.

    from langservo.training import TrainConfig, load_train_config, train
    result = train(load_train_config("configs/builtin.yaml"))

The names load on first access (see `langservo.lazy`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

_EXPORTS: dict[str, str] = {
    "EvalSpec": "config", "ModelSpec": "config", "TrainConfig": "config", "load_train_config": "config",
    "TrainResult": "loop", "train": "loop", "LossConfig": "loss", "clipu2net_loss": "loss", "dice_loss": "loss",
    "focal_loss": "loss",
}
__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:
    from .config import EvalSpec, ModelSpec, TrainConfig, load_train_config
    from .loop import TrainResult, train
    from .loss import LossConfig, clipu2net_loss, dice_loss, focal_loss

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
