"""CLIP backbone wrapper: text embedding and multi-level visual tokens from transformers' CLIPModel."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
from torch import nn

from .config import CLIPU2NetConfig


class BackboneNotFoundError(OSError):
    """The CLIP backbone named by a config could not be loaded (offline, not in the cache)."""


@dataclass
class VisualFeatures:
    """What the CLIP vision encoder yields for a batch of B images.

    pixel_values: (B, 3, S, S) CLIP-normalised input (the U2-Net branch reads the image too).
    tokens: (B, L, Dv) final-layer patch tokens after CLIP's post layer norm ([CLS] dropped).
    activations: per extract layer (ascending, e.g. blocks 3, 6, 9), (B, L, Dv) patch tokens.
    grid: (h, w) patch grid, L = h * w.
    """

    pixel_values: torch.Tensor
    tokens: torch.Tensor
    activations: tuple[torch.Tensor, ...]
    grid: tuple[int, int]

    @property
    def batch_size(self) -> int:
        return int(self.tokens.shape[0])

    def select(self, image_index: torch.Tensor) -> "VisualFeatures":
        """The features of images ``image_index`` (K,) in that order (repeats allowed): a batch of K."""
        return VisualFeatures(
            pixel_values=self.pixel_values.index_select(0, image_index),
            tokens=self.tokens.index_select(0, image_index),
            activations=tuple(a.index_select(0, image_index) for a in self.activations),
            grid=self.grid,
        )


def hf_cache_dir() -> str:
    """The folder where transformers looks for downloaded checkpoints."""
    from huggingface_hub import constants

    return str(constants.HF_HUB_CACHE)


def hub_reachable(timeout_s: float = 2.0) -> bool:
    """Whether the Hugging Face endpoint answers a TCP connection (skips slow download retries offline)."""
    import socket
    from urllib.parse import urlparse

    from huggingface_hub import constants

    if constants.HF_HUB_OFFLINE:
        return False
    url = urlparse(constants.ENDPOINT)
    try:
        with socket.create_connection((url.hostname, url.port or 443), timeout=timeout_s):
            return True
    except OSError:
        return False


def load_clip_model(cfg: CLIPU2NetConfig) -> nn.Module:
    """Build transformers' CLIPModel: random weights from ``cfg.clip_config``, else load ``cfg.backbone``.

    Local folder or Hugging Face cache first; a download is tried only when the hub is reachable.
    Raises BackboneNotFoundError (one message: id, cache folder, how to pass a folder) otherwise.
    """
    from transformers import CLIPConfig, CLIPModel

    if cfg.clip_config is not None:
        return CLIPModel(CLIPConfig(**cfg.clip_config)).eval()
    try:
        return CLIPModel.from_pretrained(cfg.backbone, local_files_only=True).eval()
    except (OSError, ValueError) as exc:  # OSError: not found; ValueError: malformed repo id
        local_error: Exception = exc
    if cfg.backbone.startswith(("/", ".", "~")) or os.path.exists(os.path.expanduser(cfg.backbone)):
        raise BackboneNotFoundError(
            f"cannot load the CLIP backbone from folder {cfg.backbone!r}: it does not exist or holds no "
            f"transformers CLIPModel (config.json + model.safetensors): {local_error}"
        ) from local_error
    online = hub_reachable()
    if online:
        try:
            return CLIPModel.from_pretrained(cfg.backbone).eval()
        except (OSError, ValueError) as exc:
            local_error = exc
    why = f"download failed: {local_error}" if online else "the Hugging Face hub is not reachable (offline)"
    raise BackboneNotFoundError(
        f"cannot load the CLIP backbone {cfg.backbone!r}: it is not a local folder and not in the "
        f"Hugging Face cache ({hf_cache_dir()}), and {why}. Download it once while online "
        f"(e.g. `huggingface-cli download {cfg.backbone}`), or pass a local folder holding a transformers "
        "CLIPModel (config.json + model.safetensors), "
        "e.g. `CLIPU2NetConfig(backbone='/path/to/clip-vit-base-patch16')` "
        "or `--backbone /path/to/folder`; `--random-init` builds the architecture with random weights offline."
    ) from local_error


class CLIPBackbone(nn.Module):
    """CLIP text and vision encoders, frozen unless ``cfg.freeze_backbone`` is False.

    Inputs larger than CLIP's training resolution use transformers' bicubic interpolation of the
    position embeddings (``interpolate_pos_encoding=True``), as the paper runs ViT-B/16 at 336 px.
    """

    def __init__(self, cfg: CLIPU2NetConfig, clip: nn.Module | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        self.clip = clip if clip is not None else load_clip_model(cfg)
        vision = self.clip.config.vision_config
        n_blocks = int(vision.num_hidden_layers)
        if max(cfg.extract_layers) > n_blocks:
            raise ValueError(f"extract_layers {cfg.extract_layers} exceed the backbone's {n_blocks} blocks")
        if cfg.image_size % int(vision.patch_size):
            raise ValueError(f"image_size {cfg.image_size} is not a multiple of patch size {vision.patch_size}")
        self.patch_size = int(vision.patch_size)
        self.vision_dim = int(vision.hidden_size)
        self.text_dim = int(self.clip.config.projection_dim)
        if cfg.freeze_backbone:
            self.clip.requires_grad_(False)

    def train(self, mode: bool = True) -> "CLIPBackbone":
        # A frozen backbone stays in eval mode (CLIP has no dropout/BN by default, but be explicit).
        super().train(mode)
        if self.cfg.freeze_backbone:
            self.clip.eval()
        return self

    def encode_text(self, input_ids: torch.Tensor, attention_mask: torch.Tensor | None = None) -> torch.Tensor:
        """(K, T) token ids -> (K, text_dim) pooled, projected CLIP text embedding."""
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cfg.freeze_backbone):
            out = self.clip.get_text_features(input_ids=input_ids, attention_mask=attention_mask)
        emb = out.pooler_output if hasattr(out, "pooler_output") else out
        return self._to_head_dtype(emb)

    def _to_head_dtype(self, x: torch.Tensor) -> torch.Tensor:
        # A backbone stored in bf16 (see SegmentationPredictor) still hands fp32 to the head outside autocast.
        if x.dtype != torch.float32 and not torch.is_autocast_enabled(x.device.type):
            return x.float()
        return x

    def cast_(self, dtype: torch.dtype) -> "CLIPBackbone":
        """Store the (frozen) CLIP weights in ``dtype`` in place: under autocast this skips re-casting
        ~86 M vision weights on every frame. Refused for a trainable backbone."""
        if not self.cfg.freeze_backbone:
            raise ValueError("only a frozen backbone can be stored in reduced precision")
        self.clip.to(dtype)
        return self

    def encode_image(self, pixel_values: torch.Tensor) -> VisualFeatures:
        """(B, 3, S, S) CLIP-normalised pixels -> VisualFeatures (patch tokens of the final and extract layers)."""
        if pixel_values.ndim != 4 or pixel_values.shape[1] != 3:
            raise ValueError(f"pixel_values must be (B, 3, S, S), got {tuple(pixel_values.shape)}")
        h, w = pixel_values.shape[-2] // self.patch_size, pixel_values.shape[-1] // self.patch_size
        vision = self.clip.vision_model
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self.cfg.freeze_backbone):
            out = vision(pixel_values=pixel_values, interpolate_pos_encoding=True, output_hidden_states=True)
            # hidden_states[0] is the embedding output, hidden_states[i] the output of block i (1-based).
            acts = tuple(out.hidden_states[i][:, 1:] for i in self.cfg.extract_layers)
            tokens = vision.post_layernorm(out.last_hidden_state[:, 1:])
        acts = tuple(self._to_head_dtype(a) for a in acts)
        return VisualFeatures(pixel_values=pixel_values, tokens=self._to_head_dtype(tokens), activations=acts,
                              grid=(h, w))
