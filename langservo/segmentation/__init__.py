"""langservo.segmentation: CLIPU2Net referring image segmentation (model, predictor, tokenizer, CLI)."""

from .backbone import BackboneNotFoundError, CLIPBackbone, VisualFeatures
from .config import CLIPU2NetConfig, DEFAULT_BACKBONE, VARIANTS, VIT_B16_CLIP_CONFIG
from .fusion import MaskedFusion, fusion_attention_mask
from .loading import BuiltinModelMissingError, builtin_model_dir, load_model
from .model import CLIPU2Net, CLIPU2NetOutput, OUTPUT_NAMES
from .predictor import SegmentationPredictor

__all__ = [
    "BackboneNotFoundError",
    "BuiltinModelMissingError",
    "CLIPBackbone",
    "CLIPU2Net",
    "CLIPU2NetConfig",
    "CLIPU2NetOutput",
    "DEFAULT_BACKBONE",
    "MaskedFusion",
    "OUTPUT_NAMES",
    "SegmentationPredictor",
    "VARIANTS",
    "VIT_B16_CLIP_CONFIG",
    "VisualFeatures",
    "builtin_model_dir",
    "fusion_attention_mask",
    "load_model",
]
