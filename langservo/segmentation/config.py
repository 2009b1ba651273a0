"""Configuration of CLIPU2Net: one dataclass whose defaults reproduce the paper.

The paper's ablation table (PhraseCut) defines the variants by two switches:

    variant   masked attention   decoder
    full      yes                u2net    (CLIPU2Net)
    v1        no                 u2net
    v2        yes                coarse   (U-shaped transformer decoder only, no U2-Net)
    v3        no                 coarse
    bare      yes                extreme  (a single conv after the masked attention)
    vitseg    no                 extreme  (ViTSeg-like)
"""

from __future__ import annotations

import copy
import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from langservo.atomic import write_text_atomic
from langservo.pixels import REFERENCE_WIDTH

DEFAULT_BACKBONE = "openai/clip-vit-base-patch16"

# transformers CLIPConfig values of openai/clip-vit-base-patch16, kept here so that the default
# architecture can be built offline with random weights (benchmarks, model-info --random-init).
VIT_B16_CLIP_CONFIG: dict[str, Any] = {
    "projection_dim": 512,
    "logit_scale_init_value": 2.6592,
    "text_config": {
        "vocab_size": 49408,
        "hidden_size": 512,
        "intermediate_size": 2048,
        "num_attention_heads": 8,
        "num_hidden_layers": 12,
        "max_position_embeddings": 77,
        "hidden_act": "quick_gelu",
        "layer_norm_eps": 1e-5,
        "projection_dim": 512,
        "bos_token_id": 0,
        "eos_token_id": 2,
        "pad_token_id": 1,
    },
    "vision_config": {
        "hidden_size": 768,
        "intermediate_size": 3072,
        "num_attention_heads": 12,
        "num_hidden_layers": 12,
        "image_size": 224,
        "patch_size": 16,
        "num_channels": 3,
        "hidden_act": "quick_gelu",
        "layer_norm_eps": 1e-5,
        "projection_dim": 512,
    },
}

# CLIP's pixel normalisation (RGB, applied to values in [0, 1]).
CLIP_MEAN: tuple[float, float, float] = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD: tuple[float, float, float] = (0.26862954, 0.26130258, 0.27577711)

VARIANTS: dict[str, tuple[bool, str]] = {
    "full": (True, "u2net"),
    "v1": (False, "u2net"),
    "v2": (True, "coarse"),
    "v3": (False, "coarse"),
    "bare": (True, "extreme"),
    "vitseg": (False, "extreme"),
}

CONFIG_NAME = "config.json"


@dataclass
class CLIPU2NetConfig:
    """Hyper-parameters of CLIPU2Net (defaults: the paper's model).

    backbone: transformers CLIPModel id or local folder (used when ``clip_config`` is None).
    clip_config: a transformers ``CLIPConfig`` as a dict; when set, the backbone is built with random
        weights from it (offline; weights then come from a self-contained checkpoint or training).
    tokenizer: id or folder of a CLIP tokenizer; None -> the backbone's.
    image_size: square input side S in px (336 in the paper; position embeddings are interpolated).
    fusion_dim: D, the joint embedding width of fusion and decoder token maps.
    extract_layers: 1-based CLIP vision blocks whose activations feed the U-shaped decoder.
    rsu_channels / rsu_mid: RSU block output / middle widths (64 / 16 as in U2-Net-small).
    variant: one of VARIANTS (see module docstring).
    freeze_backbone: CLIP weights get no gradient (paper); False for the from-scratch model.
    """

    backbone: str = DEFAULT_BACKBONE
    clip_config: dict[str, Any] | None = None
    tokenizer: str | None = None
    image_size: int = REFERENCE_WIDTH
    fusion_dim: int = 64
    fusion_layers: int = 8
    fusion_heads: int = 8
    decoder_heads: int = 4
    mlp_ratio: float = 4.0
    extract_layers: tuple[int, ...] = (3, 6, 9)
    rsu_channels: int = 64
    rsu_mid: int = 16
    variant: str = "full"
    freeze_backbone: bool = True
    image_mean: tuple[float, float, float] = CLIP_MEAN
    image_std: tuple[float, float, float] = CLIP_STD
    max_text_length: int = 77

    def __post_init__(self) -> None:
        from langservo.validation import check_fields, check_range

        check_fields(self, "CLIPU2NetConfig")  # types and lengths, naming the field (config.json is free-form)
        check_range(self, "CLIPU2NetConfig", ("image_size", 0, None, False), ("fusion_dim", 0, None, False),
                    ("fusion_layers", 0, None, False), ("fusion_heads", 0, None, False),
                    ("decoder_heads", 0, None, False), ("mlp_ratio", 0, None, False), ("rsu_channels", 0, None, False),
                    ("rsu_mid", 0, None, False), ("max_text_length", 0, None, False))
        self.extract_layers = tuple(int(i) for i in self.extract_layers)
        self.image_mean = tuple(float(x) for x in self.image_mean)  # type: ignore[assignment]
        self.image_std = tuple(float(x) for x in self.image_std)  # type: ignore[assignment]
        if not all(0.0 <= m <= 1.0 for m in self.image_mean) or not all(s > 0 for s in self.image_std):
            raise ValueError(f"CLIPU2Net config: image_mean must be 3 numbers in [0, 1] and image_std 3 numbers > 0 "
                             f"(RGB, for pixels in [0, 1]), got {list(self.image_mean)} and {list(self.image_std)}")
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown CLIPU2Net variant {self.variant!r}; choose one of {sorted(VARIANTS)}")
        if self.fusion_dim % self.fusion_heads or self.fusion_dim % self.decoder_heads:
            raise ValueError(
                f"fusion_dim={self.fusion_dim} must be divisible by fusion_heads={self.fusion_heads} "
                f"and decoder_heads={self.decoder_heads}"
            )
        if len(self.extract_layers) != 3 or min(self.extract_layers) < 1:
            raise ValueError(f"extract_layers must be three 1-based block indices, got {self.extract_layers}")
        if self.clip_config is not None:
            patch = int(self.clip_config.get("vision_config", {}).get("patch_size", 16))
            layers = int(self.clip_config.get("vision_config", {}).get("num_hidden_layers", 12))
            if max(self.extract_layers) > layers:
                raise ValueError(f"extract_layers {self.extract_layers} exceed the {layers} vision blocks")
        else:
            patch = 16
        if self.image_size % (patch * 1) or self.image_size % 8:
            raise ValueError(f"image_size={self.image_size} must be a multiple of the patch size {patch} and of 8")

    # --- variant switches -------------------------------------------------------------------
    @property
    def masked_attention(self) -> bool:
        """Fusion uses the paper's mask M (False: plain full self-attention)."""
        return VARIANTS[self.variant][0]

    @property
    def decoder(self) -> str:
        """'u2net' (paper), 'coarse' (transformer decoder only) or 'extreme' (single conv)."""
        return VARIANTS[self.variant][1]

    @property
    def tokenizer_source(self) -> str:
        return self.tokenizer or self.backbone

    # --- constructors -----------------------------------------------------------------------
    @classmethod
    def random_vit_b16(cls, **overrides: Any) -> "CLIPU2NetConfig":
        """The paper's architecture with a randomly initialised ViT-B/16 backbone (offline)."""
        return cls(clip_config=copy.deepcopy(VIT_B16_CLIP_CONFIG), **overrides)

    @classmethod
    def compact(
        cls,
        image_size: int = 224,
        vocab_size: int = 4096,
        tokenizer: str | None = None,
        vision_width: int = 192,
        vision_layers: int = 6,
        text_width: int = 128,
        text_layers: int = 4,
        patch_size: int = 16,
        projection_dim: int = 128,
        eos_token_id: int | None = None,
        bos_token_id: int | None = None,
        **overrides: Any,
    ) -> "CLIPU2NetConfig":
        """A small from-scratch CLIPU2Net (trainable backbone) for training on simulator data on a CPU.

        The decoder keeps the paper's widths; only the CLIP encoders shrink. eos/bos ids default to the
        last two ids of the vocabulary, which is where ``build_clip_tokenizer`` puts them.
        """
        eos = vocab_size - 1 if eos_token_id is None else eos_token_id
        bos = vocab_size - 2 if bos_token_id is None else bos_token_id
        clip_config = {
            "projection_dim": projection_dim,
            "logit_scale_init_value": 2.6592,
            "text_config": {
                "vocab_size": vocab_size,
                "hidden_size": text_width,
                "intermediate_size": 4 * text_width,
                "num_attention_heads": max(1, text_width // 64),
                "num_hidden_layers": text_layers,
                "max_position_embeddings": 77,
                "hidden_act": "quick_gelu",
                "projection_dim": projection_dim,
                "bos_token_id": bos,
                "eos_token_id": eos,
                "pad_token_id": eos,
            },
            "vision_config": {
                "hidden_size": vision_width,
                "intermediate_size": 4 * vision_width,
                "num_attention_heads": max(1, vision_width // 64),
                "num_hidden_layers": vision_layers,
                "image_size": image_size,
                "patch_size": patch_size,
                "hidden_act": "quick_gelu",
                "projection_dim": projection_dim,
            },
        }
        # Same relative depths as blocks 3/6/9 of 12: a quarter, half and three quarters of the way.
        extract = tuple(max(1, round(vision_layers * k / 4 + 0.01)) for k in (1, 2, 3))
        params: dict[str, Any] = dict(
            clip_config=clip_config,
            tokenizer=tokenizer,
            image_size=image_size,
            extract_layers=extract,
            freeze_backbone=False,
            backbone="compact-from-scratch",  # a name only: weights live in the checkpoint
        )
        params.update(overrides)
        return cls(**params)

    # --- JSON -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        data = dataclasses.asdict(self)
        data["extract_layers"] = list(self.extract_layers)
        data["image_mean"] = list(self.image_mean)
        data["image_std"] = list(self.image_std)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "CLIPU2NetConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown CLIPU2NetConfig fields {unknown}; known fields: {sorted(known)}")
        return cls(**data)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "CLIPU2NetConfig":
        return cls.from_dict(json.loads(text))

    def save(self, directory: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
        """Write ``config.json`` atomically into ``directory`` (``extra`` keys go beside the config)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        data = {"clipu2net": self.to_dict(), **(extra or {})}
        path = directory / CONFIG_NAME
        write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True) + "\n")
        return path

    @classmethod
    def load(cls, directory: str | os.PathLike[str]) -> tuple["CLIPU2NetConfig", dict[str, Any]]:
        """Read ``config.json`` from a checkpoint folder -> (config, extra keys)."""
        path = Path(directory) / CONFIG_NAME
        if not path.is_file():
            raise FileNotFoundError(f"no {CONFIG_NAME} in {directory}: not a CLIPU2Net checkpoint folder")
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as exc:
            raise ValueError(f"{path} is not valid JSON ({exc}); restore the checkpoint's config.json") from None
        if not isinstance(data, dict) or not isinstance(data.get("clipu2net"), dict):
            raise ValueError(f"{path} has no 'clipu2net' section: not a CLIPU2Net checkpoint")
        try:
            cfg = cls.from_dict(data.pop("clipu2net"))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: {exc}") from None
        return cfg, data
