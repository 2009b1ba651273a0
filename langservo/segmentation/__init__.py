"""langservo.segmentation: CLIPU2Net referring image segmentation (model, predictor, tokenizer, CLI).

The public names are loaded on first access (PEP 562), so that importing a light submodule such as
``langservo.segmentation.commands`` (the CLI registers its arguments on every ``langservo`` call) does
not import torch and transformers. ``from langservo.segmentation import CLIPU2Net`` works as usual.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from langservo.lazy import lazy_exports

# public name -> submodule that defines it
_EXPORTS: dict[str, str] = {
    "AuthorsCLIPU2Net": "authors",
    "AuthorsConfig": "authors",
    "load_authors_checkpoint": "authors_io",
    "BackboneNotFoundError": "backbone",
    "CLIPBackbone": "backbone",
    "VisualFeatures": "backbone",
    "CLIPU2NetConfig": "config",
    "DEFAULT_BACKBONE": "config",
    "VARIANTS": "config",
    "VIT_B16_CLIP_CONFIG": "config",
    "MaskedFusion": "fusion",
    "fusion_attention_mask": "fusion",
    "BuiltinModelMissingError": "loading",
    "builtin_model_dir": "loading",
    "load_model": "loading",
    "CLIPU2Net": "model",
    "CLIPU2NetOutput": "model",
    "OUTPUT_NAMES": "model",
    "SegmentationPredictor": "predictor",
}

__all__ = sorted(_EXPORTS)

if TYPE_CHECKING:  # static analysers and IDEs see the real names
    from .authors import AuthorsCLIPU2Net, AuthorsConfig
    from .authors_io import load_authors_checkpoint
    from .backbone import BackboneNotFoundError, CLIPBackbone, VisualFeatures
    from .config import DEFAULT_BACKBONE, VARIANTS, VIT_B16_CLIP_CONFIG, CLIPU2NetConfig
    from .fusion import MaskedFusion, fusion_attention_mask
    from .loading import BuiltinModelMissingError, builtin_model_dir, load_model
    from .model import OUTPUT_NAMES, CLIPU2Net, CLIPU2NetOutput
    from .predictor import SegmentationPredictor


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
