"""langservo.segmentation: CLIPU2Net referring image segmentation (model, predictor, tokenizer, CLI)."""

from .backbone import BackboneNotFoundError, CLIPBackbone, VisualFeatures
from .config import CLIPU2NetConfig, DEFAULT_BACKBONE, VARIANTS, VIT_B16_CLIP_CONFIG
from .fusion import MaskedFusion, fusion_attention_mask
from .model import CLIPU2Net, CLIPU2NetOutput, OUTPUT_NAMES

__all__ = [
    "BackboneNotFoundError",
    "CLIPBackbone",
    "CLIPU2Net",
    "CLIPU2NetConfig",
    "CLIPU2NetOutput",
    "DEFAULT_BACKBONE",
    "MaskedFusion",
    "OUTPUT_NAMES",
    "VARIANTS",
    "VIT_B16_CLIP_CONFIG",
    "VisualFeatures",
    "fusion_attention_mask",
]
