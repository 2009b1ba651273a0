"""langservo.training: the paper's loss, the training loop (AdamW, cosine, AMP, DDP, exact resume), export.

    from langservo.training import TrainConfig, load_train_config, train
    result = train(load_train_config("configs/builtin.yaml"))
"""

from langservo.training.config import EvalSpec, ModelSpec, TrainConfig, load_train_config
from langservo.training.loop import TrainResult, train
from langservo.training.loss import LossConfig, clipu2net_loss, dice_loss, focal_loss

__all__ = ["EvalSpec", "LossConfig", "ModelSpec", "TrainConfig", "TrainResult", "clipu2net_loss", "dice_loss",
           "focal_loss", "load_train_config", "train"]
