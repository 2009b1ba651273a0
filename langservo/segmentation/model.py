"""CLIPU2Net: CLIP encoders + masked multimodal fusion + U2-Net decoder (paper, "Network Architecture")."""

from __future__ import annotations

import copy
import dataclasses
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .backbone import CLIPBackbone, VisualFeatures
from .config import VIT_B16_CLIP_CONFIG, CLIPU2NetConfig
from .decoder import ACTIVE_OUTPUTS, DECODERS
from .fusion import MaskedFusion

WEIGHTS_NAME = "model.safetensors"
FORMAT = "langservo.clipu2net/1"
OUTPUT_NAMES: tuple[str, ...] = ("fuse", "S1", "S2", "S3", "S4")
TOKENIZER_FILES: tuple[str, ...] = ("vocab.json", "merges.txt", "tokenizer.json")


def _checked(tokenizer: Any, source: str) -> Any:
    """transformers v5 returns an empty tokenizer (special tokens only) when no vocabulary files are
    found; treat that as not found."""
    if len(tokenizer) <= 3:
        raise OSError(f"no tokenizer vocabulary (vocab.json + merges.txt or tokenizer.json) at {source!r}")
    return tokenizer


@dataclass
class CLIPU2NetOutput:
    """logits: (K, 5, S, S) float, channels [S_fuse, S1, S2, S3, S4]; active: which channels are distinct
    maps (the 'extreme' ablations repeat their single map)."""

    logits: torch.Tensor
    active: tuple[bool, ...]

    @property
    def fuse(self) -> torch.Tensor:
        """(K, S, S) logits of the final map S_fuse."""
        return self.logits[:, 0]

    def probabilities(self) -> torch.Tensor:
        """(K, S, S) sigmoid(S_fuse) in [0, 1]."""
        return torch.sigmoid(self.fuse.float())


class CLIPU2Net(nn.Module):
    """Referring image segmentation: (image, prompt) -> saliency logits.

    Trainable by default: fusion + decoder (the backbone is frozen). ``clip``/``tokenizer`` may be passed
    to reuse loaded objects; otherwise they come from ``cfg`` (tokenizer loaded on first use).
    """

    def __init__(self, cfg: CLIPU2NetConfig | None = None, clip: nn.Module | None = None,
                 tokenizer: Any = None) -> None:
        super().__init__()
        self.config = cfg = cfg or CLIPU2NetConfig()
        self.backbone = CLIPBackbone(cfg, clip)
        self.fusion = MaskedFusion(
            text_dim=self.backbone.text_dim,
            vision_dim=self.backbone.vision_dim,
            dim=cfg.fusion_dim,
            layers=cfg.fusion_layers,
            heads=cfg.fusion_heads,
            mlp_ratio=cfg.mlp_ratio,
            masked=cfg.masked_attention,
        )
        self.decoder = DECODERS[cfg.decoder](cfg, self.backbone.vision_dim)
        self._tokenizer = tokenizer
        self._tokenizer_dir: str | None = None  # set by from_pretrained when the checkpoint holds one
        # Where the CLIP weights came from: "pretrained" (id/folder), "random" (clip_config) or "checkpoint".
        self.backbone_source = "random" if cfg.clip_config is not None else "pretrained"

    # --- construction -----------------------------------------------------------------------
    @classmethod
    def random_init(cls, cfg: CLIPU2NetConfig | None = None, tokenizer: Any = None) -> "CLIPU2Net":
        """Build with a random backbone offline: ``cfg.clip_config`` if set, else the ViT-B/16 values."""
        cfg = cfg or CLIPU2NetConfig()
        if cfg.clip_config is None:
            cfg = dataclasses.replace(cfg, clip_config=copy.deepcopy(VIT_B16_CLIP_CONFIG))
        return cls(cfg, tokenizer=tokenizer)

    # --- text -------------------------------------------------------------------------------
    @property
    def tokenizer(self) -> Any:
        if self._tokenizer is None:
            from transformers import CLIPTokenizer

            from .backbone import hub_reachable

            source = self._tokenizer_dir or self.config.tokenizer_source
            try:
                try:  # local folder or cache first: no network round trips when offline
                    tok = _checked(CLIPTokenizer.from_pretrained(source, local_files_only=True), source)
                except (OSError, ValueError):
                    if os.path.isdir(source) or not hub_reachable():
                        raise
                    tok = _checked(CLIPTokenizer.from_pretrained(source), source)
                self._tokenizer = tok
            except (OSError, ValueError) as exc:
                raise OSError(
                    f"cannot load the CLIP tokenizer from {source!r} ({type(exc).__name__}). Pass a folder "
                    "with vocab.json + merges.txt as CLIPU2NetConfig(tokenizer=...) or build one with "
                    "langservo.segmentation.tokenizer.build_clip_tokenizer."
                ) from exc
        return self._tokenizer

    @tokenizer.setter
    def tokenizer(self, value: Any) -> None:
        self._tokenizer = value

    def tokenize(self, texts: list[str]) -> dict[str, torch.Tensor]:
        """Prompts -> dict(input_ids (K, T) long, attention_mask (K, T) long) on the model's device."""
        enc = self.tokenizer(list(texts), padding=True, truncation=True,
                             max_length=self.config.max_text_length, return_tensors="pt")
        device = self.device
        return {"input_ids": enc["input_ids"].to(device), "attention_mask": enc["attention_mask"].to(device)}

    def encode_text(self, input_ids: torch.Tensor, attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(K, T) token ids -> (K, text_dim) pooled projected CLIP text embedding."""
        return self.backbone.encode_text(input_ids, attention_mask)

    # --- image / decoding ---------------------------------------------------------------------
    def encode_image(self, pixel_values: torch.Tensor) -> VisualFeatures:
        """(B, 3, S, S) CLIP-normalised pixels -> VisualFeatures. Run once per image for any prompt count."""
        return self.backbone.encode_image(pixel_values)

    def decode(self, visual: VisualFeatures, text_embeds: torch.Tensor, image_index: torch.Tensor | None = None
               ) -> CLIPU2NetOutput:
        """VisualFeatures of B images and (K, text_dim) text embeddings -> CLIPU2NetOutput with logits
        (K, 5, S, S). Prompt k is about image ``image_index[k]`` ((K,) long, values in [0, B)); without
        ``image_index``, B == K (prompt k, image k) or B == 1 (every prompt about the one image).
        Image-only work runs once per image whichever way the prompts share the images."""
        if text_embeds.ndim != 2:
            raise ValueError(f"text_embeds must be (K, text_dim), got {tuple(text_embeds.shape)}")
        if image_index is not None:
            image_index = image_index.to(device=text_embeds.device, dtype=torch.long)
            if image_index.shape != (text_embeds.shape[0],):
                raise ValueError(f"image_index must be ({text_embeds.shape[0]},) for {text_embeds.shape[0]} prompts, "
                                 f"got {tuple(image_index.shape)}")
            if len(image_index) and not (0 <= int(image_index.min())
                                         and int(image_index.max()) < visual.batch_size):
                raise ValueError(f"image_index values must be in [0, {visual.batch_size}) "
                                 f"for {visual.batch_size} images")
        fused = self.fusion(text_embeds, visual.tokens, image_index)
        logits = self.decoder(visual, fused, image_index)
        return CLIPU2NetOutput(logits=logits, active=ACTIVE_OUTPUTS[self.config.decoder])

    def forward(self, pixel_values: torch.Tensor, text_embeds: torch.Tensor,
                image_index: torch.Tensor | None = None) -> CLIPU2NetOutput:
        return self.decode(self.encode_image(pixel_values), text_embeds, image_index)

    # --- bookkeeping ------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return next(self.fusion.parameters()).device

    def head_modules(self) -> dict[str, nn.Module]:
        """The non-CLIP parts (fusion + decoder): what the paper counts as the 6.6 MB decoder."""
        return {"fusion": self.fusion, "decoder": self.decoder}

    def parameter_summary(self) -> dict[str, Any]:
        """Counts: trainable params (and fp32 MB, 1 MB = 1e6 bytes), head (non-CLIP) and backbone params."""
        trainable = sum(p.numel() for p in self.parameters() if p.requires_grad)
        head = sum(p.numel() for m in self.head_modules().values() for p in m.parameters())
        backbone = sum(p.numel() for p in self.backbone.parameters())
        return {
            "trainable_params": trainable,
            "trainable_mb": round(trainable * 4 / 1e6, 3),
            "head_params": head,
            "head_mb": round(head * 4 / 1e6, 3),
            "backbone_params": backbone,
            "backbone_frozen": self.config.freeze_backbone,
            "backbone": self.config.backbone,
            "backbone_source": self.backbone_source,
            "variant": self.config.variant,
            "image_size": self.config.image_size,
        }

    # --- checkpoints ------------------------------------------------------------------------
    def save_pretrained(self, directory: str | os.PathLike[str], self_contained: bool | None = None) -> Path:
        """Write config.json + model.safetensors (+ tokenizer files) into ``directory`` atomically per file.

        self_contained: also store the CLIP backbone (its config and weights). None -> automatic: stored
        when it cannot be re-loaded by id (random init / built from clip_config) or was trained.
        """
        from safetensors.torch import save_file

        from .checkpoint import head_state_dict

        cfg = self.config
        if self_contained is None:
            self_contained = cfg.clip_config is not None or not cfg.freeze_backbone
        if not self_contained and not cfg.freeze_backbone:
            raise ValueError("a trained (unfrozen) backbone must be saved with self_contained=True")
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        saved_cfg = cfg
        if self_contained:
            saved_cfg = dataclasses.replace(cfg, clip_config=self.backbone.clip.config.to_dict())
            state = {k: v for k, v in self.state_dict().items()}
        else:
            state = head_state_dict(self)
        state = {k: v.detach().contiguous().cpu() for k, v in state.items()}
        with tempfile.TemporaryDirectory(dir=directory, prefix=".save.") as tmp:
            tmp_path = Path(tmp)
            save_file(state, str(tmp_path / WEIGHTS_NAME), metadata={"format": FORMAT})
            tok = self._tokenizer_or_none()
            if tok is not None:
                tok.save_pretrained(str(tmp_path / "tokenizer"))
                for f in (tmp_path / "tokenizer").iterdir():
                    os.replace(f, directory / f.name)
            os.replace(tmp_path / WEIGHTS_NAME, directory / WEIGHTS_NAME)
        saved_cfg.save(directory, extra={"format": FORMAT, "backbone_stored": bool(self_contained),
                                         "summary": self.parameter_summary()})
        return directory

    def _tokenizer_or_none(self) -> Any:
        try:
            return self.tokenizer
        except OSError:
            return None

    @classmethod
    def from_pretrained(cls, path: str | os.PathLike[str], backbone: str | None = None,
                        map_location: str | torch.device = "cpu") -> "CLIPU2Net":
        """Load a folder written by save_pretrained (or its model.safetensors path).

        backbone: override the referenced CLIP id/folder (ignored for self-contained checkpoints).
        Raises BackboneNotFoundError when a referenced backbone is unavailable offline, ValueError when
        the weights do not match the config (listing the mismatching names).
        """
        from .checkpoint import load_weights

        directory = Path(path)
        if directory.is_file():
            directory = directory.parent
        if not directory.is_dir():
            raise FileNotFoundError(f"checkpoint folder {str(path)!r} does not exist")
        cfg, extra = CLIPU2NetConfig.load(directory)
        stored = bool(extra.get("backbone_stored", False))
        if not stored and backbone is not None:
            cfg = dataclasses.replace(cfg, backbone=backbone)
        if not stored and cfg.clip_config is not None:
            raise ValueError(f"{directory}: config has clip_config but the backbone weights are not stored")
        model = cls(cfg)
        if any((directory / f).is_file() for f in TOKENIZER_FILES):
            model._tokenizer_dir = str(directory)
        load_weights(model, directory / WEIGHTS_NAME, include_backbone=stored, map_location=map_location)
        if stored:
            model.backbone_source = "checkpoint"
        return model.eval()
